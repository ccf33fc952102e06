//! `jservo-plant sim`: the robot as its own process, driven by the daemon's commands over
//! iceoryx2 shared memory.
//!
//! One loop thread (`jservo-plant`), I/O around the pure rules of
//! [`jservo_model::plant_loop::PlantLoop`] (which command is new, the refusals, the watchdog,
//! the executed rates): wait for the command event (or the watchdog deadline) with `ppoll`; on
//! each wake-up, run the robot up to now under the command in force (the real time since the
//! last wake-up, as real drives do), then hand the rules the newest command and write the
//! measurement they publish: the encoders now, and the sensor's newest frame with the time it
//! was captured. The robot's clock runs on CLOCK_MONOTONIC from the loop's start, so every
//! stamp is on the daemon's clock too. A hardware adapter is the same I/O around the same rules.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{anyhow, Context, Result};
use jservo_model::plant_loop::{PlantCommand, PlantCounts, PlantEvent, PlantLoop, Publish};
use jservo_model::sim::Frame;
use jservo_model::tip_feed::{Look, Refusal, TipFeed, TipFeedCounts, TipSampleIn};
use jservo_model::Robot;
use jservo_wire::connect::{self, Connection};
use jservo_wire::rt::{self, RtOptions};
use jservo_wire::{
    alloc_count, flags, monotonic_ns, wait_readable, Command, Measurement, Mode, Names, TipSample,
};

/// Commands processed before the loop counts allocations (first notifications allocate).
const WARMUP_COMMANDS: u64 = 200;

/// How long the plant keeps its listener after its goodbye measurement, ms: far longer than
/// the daemon's read-to-notify time, so the daemon has seen the goodbye before its notifier
/// finds the listener gone.
const LEAVING_GRACE_MS: u64 = 5;

/// Settings of the loop.
pub struct LoopOptions {
    /// Robot name (service prefix).
    pub names: Names,
    /// Stop the robot after this long without a command, ns.
    pub watchdog_ns: u64,
    /// Real-time settings for the loop thread.
    pub rt: RtOptions,
}

/// What the loop did, printed at exit.
#[derive(Debug, Default, Clone, Copy)]
pub struct LoopSummary {
    /// The plant's counts (commands applied and refused, watchdog stops, clamps).
    pub counts: PlantCounts,
    /// Allocations and frees on the loop thread after warm-up (None if warm-up never ended).
    pub allocations: Option<(u64, u64)>,
    /// Where the tip really was at the end (a simulation's truth; None for hardware).
    pub true_tip: Option<[f64; 3]>,
}

/// The daemon's command, as the plant's rules read it.
pub fn plant_command<const N: usize>(c: &Command) -> PlantCommand<N> {
    PlantCommand {
        epoch: c.epoch,
        seq: c.seq,
        sent_ns: c.time_ns,
        period_ns: c.period_ns,
        joints: c.joints,
        run: c.mode() == Ok(Mode::Run),
        rates: c.rates::<N>(),
    }
}

/// The newest command on the board: the daemon's the rules follow, or, when that one has
/// nothing new, a restarted daemon's slot.
pub fn newest_command<const N: usize>(
    rules: &PlantLoop<N>,
    commands: &mut connect::Reader<Command>,
) -> PlantCommand<N> {
    let cmd = plant_command::<N>(&commands.get());
    if rules.is_new(&cmd) {
        cmd
    } else {
        plant_command::<N>(&commands.rescan())
    }
}

/// The wire measurement of `p`, the loop's `seq`-th, on a clock that started at `t0` (ns).
pub fn measurement<const N: usize>(
    seq: u64,
    p: &Publish<N>,
    t0: u64,
    flag_bits: u32,
) -> Measurement {
    let ns = |t: f64| t0 + (t.max(0.0) * 1e9).round() as u64;
    let state = &p.state;
    let mut m = Measurement::NONE;
    m.seq = seq;
    (m.cmd_epoch, m.cmd_seq) = p.answers;
    m.time_ns = ns(state.time);
    let f = &state.frame;
    m.tip = [f.tip.x, f.tip.y, f.tip.z];
    let mut bits = flag_bits;
    if let Some(r) = f.orientation {
        let c = r.coords;
        m.tip_orientation = [c.x, c.y, c.z, c.w];
        bits |= flags::ORIENTATION;
    }
    if p.watchdog {
        bits |= flags::WATCHDOG;
    }
    if p.clamped {
        bits |= flags::CLAMPED;
    }
    m.tip_seq = f.seq;
    m.tip_time_ns = if f.seq == 0 { 0 } else { ns(f.time) };
    for i in 0..N.min(m.q.len()) {
        m.q[i] = state.q[i];
        m.executed[i] = p.executed[i];
    }
    m.flags = bits;
    m.joints = N as u32;
    m
}

/// A plant's side of the shared memory: the measurement it writes, the daemon's commands it
/// reads and the event that says a command was written. Every plant process opens it alike.
/// The fields drop in their order: the ports, then their services, then the connection.
pub struct DaemonLink {
    /// The measurement board's writer.
    pub writer: connect::Writer<Measurement>,
    /// The command board's reader.
    pub commands: connect::Reader<Command>,
    /// The command event's listener.
    pub listener: connect::EventListener,
    /// The services the ports belong to: the measurement and command boards, the event.
    _services: ([connect::Board; 2], connect::Event),
    /// The connection.
    conn: Connection,
}

impl DaemonLink {
    /// Opens the robot's services; refuses a second plant of the same robot by name.
    pub fn open(names: &Names) -> Result<DaemonLink> {
        let conn = Connection::new(names, "plant").context("connecting to iceoryx2")?;
        if conn.cleaned_dead_nodes > 0 {
            eprintln!(
                "jservo-plant: removed stale resources of {} dead process(es)",
                conn.cleaned_dead_nodes
            );
        }
        let meas_bb = conn.blackboard(&names.measurement(), Measurement::NONE)?;
        let cmd_bb = conn.blackboard(&names.command(), Command::NONE)?;
        let writer = match conn.writer::<Measurement>(&meas_bb, &names.measurement()) {
            Err(connect::ConnectError::AlreadyWritten { .. }) => {
                return Err(anyhow!(
                    "another jservo-plant is already running for robot `{}`",
                    names.robot()
                ))
            }
            other => other?,
        };
        let commands = conn.reader::<Command>(&cmd_bb, &names.command())?;
        let event = conn.event(&names.command_event())?;
        let listener = conn.listener(&event)?;
        Ok(DaemonLink {
            writer,
            commands,
            listener,
            _services: ([meas_bb, cmd_bb], event),
            conn,
        })
    }
}

/// The tip board an external tracker writes (`--tip-source external`: `jservo tip-feed`, the
/// ROS 2 bridge), and the rules its samples pass ([`TipFeed`]) before the plant reports one.
pub struct ExternalTip {
    reader: connect::Reader<TipSample>,
    /// The loop's clock starts here, CLOCK_MONOTONIC ns.
    t0: u64,
    feed: TipFeed,
    /// The tip board's service (kept while its reader is used).
    _board: connect::Board,
    /// A connection of its own, when it has one (dropped last).
    _conn: Option<Connection>,
}

impl ExternalTip {
    /// Opens (or creates) `names`' tip board on a connection of its own; its clock starts
    /// when [`ExternalTip::start_clock`] says.
    pub fn standalone(names: &Names) -> Result<ExternalTip> {
        let conn = Connection::new(names, "plant-tip").context("connecting to iceoryx2")?;
        let board = conn.blackboard(&names.tip(), TipSample::NONE)?;
        let reader = conn.reader(&board, &names.tip())?;
        Ok(ExternalTip {
            reader,
            t0: monotonic_ns(),
            feed: TipFeed::new(),
            _board: board,
            _conn: Some(conn),
        })
    }

    /// The loop's clock starts at `t0`, CLOCK_MONOTONIC ns.
    pub fn start_clock(&mut self, t0: u64) {
        self.t0 = t0;
    }

    /// Opens (or creates) `names`' tip board on `link`'s connection, for a loop whose clock
    /// starts at `t0` (CLOCK_MONOTONIC ns).
    pub fn open(link: &DaemonLink, names: &Names, t0: u64) -> Result<ExternalTip> {
        let board = link.conn.blackboard(&names.tip(), TipSample::NONE)?;
        let reader = link.conn.reader(&board, &names.tip())?;
        Ok(ExternalTip {
            reader,
            t0,
            feed: TipFeed::new(),
            _board: board,
            _conn: None,
        })
    }

    /// The tip frame at `t` (s on the loop's clock) after the frame `last`: the newest sample
    /// if it is new and taken, else `last`; and why a new one was refused, if it was. No
    /// allocation.
    pub fn look(&mut self, t: f64, last: &Frame) -> (Frame, Option<Refusal>) {
        let v = self.reader.rescan();
        let sample = TipSampleIn {
            epoch: v.epoch,
            seq: v.seq,
            time: (v.time_ns as i128 - self.t0 as i128) as f64 * 1e-9,
            tip: v.tip,
            orientation: (v.flags & flags::ORIENTATION != 0).then_some(v.orientation),
        };
        match self.feed.look(&sample, t) {
            Look::Nothing => (*last, None),
            Look::Taken(f) => (f, None),
            Look::Refused(why) => (*last, Some(why)),
        }
    }

    /// What the feed did so far.
    pub fn counts(&self) -> TipFeedCounts {
        self.feed.counts()
    }
}

/// Runs the plant loop on the calling thread until `stop` is set: I/O around the pure
/// [`PlantLoop`] (wait for the command event or the watchdog's deadline, run the robot up to
/// now, hand the loop the newest command, publish what it says). What the loop has to say
/// goes to `notes` (a wait-free ring the main thread prints), never to a log from here.
pub fn run<const N: usize>(
    robot: &mut dyn Robot<N>,
    opts: &LoopOptions,
    stop: Arc<AtomicBool>,
    mut notes: rtrb::Producer<PlantEvent>,
) -> Result<LoopSummary> {
    let names = &opts.names;
    let link = DaemonLink::open(names)?;
    let (writer, mut commands, listener) = (&link.writer, link.commands, &link.listener);
    let fd = connect::listener_fd(listener);

    for w in rt::setup_current_thread(&opts.rt) {
        eprintln!("jservo-plant: warning: {w}");
    }
    let simulated = if robot.is_simulated() {
        flags::SIMULATED
    } else {
        0
    };
    // The robot's clock, seconds since it started, maps onto CLOCK_MONOTONIC from here.
    let t0 = monotonic_ns().saturating_sub((robot.read().time * 1e9) as u64);
    let mut rules = PlantLoop::<N>::new(opts.watchdog_ns, monotonic_ns());
    // Whatever the board holds now is old: a new command (epoch, seq) starts the run.
    rules.seen(&plant_command::<N>(&commands.rescan()));
    let mut seq = 1;
    writer.update_with_copy(measurement(seq, &rules.start(robot), t0, simulated));
    eprintln!(
        "jservo-plant: robot `{}` {} (watchdog {} ms)",
        names.robot(),
        jservo_wire::PLANT_READY,
        opts.watchdog_ns / 1_000_000
    );
    let mut armed = false;
    let panic_at = jservo_wire::injected_panic_at("jservo-plant");
    let mut wakes = 0u64;
    // A panic anywhere in the loop stops the robot first: its last act is a zero command.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        while !stop.load(Ordering::Relaxed) {
            wakes += 1;
            if panic_at == Some(wakes) {
                panic!("injected fault (JSERVO_FAULT): the plant's loop panics at step {wakes}");
            }
            wait_readable(fd, rules.wait_ns(monotonic_ns()));
            connect::drain(listener);
            let now = monotonic_ns();
            rules.catch_up(robot, now.saturating_sub(t0) as f64 * 1e-9);
            let cmd = newest_command(&rules, &mut commands);
            let published = rules.step(now, robot, &cmd, |e| {
                // A full ring drops the note, never blocks the loop.
                let _ = notes.push(e);
            });
            if let (Some(p), true) = (published, robot.available()) {
                seq += 1;
                writer.update_with_copy(measurement(seq, &p, t0, simulated));
            }
            if !armed && rules.counts().commands >= WARMUP_COMMANDS {
                armed = true;
                alloc_count::arm(true);
            }
        }
    }));
    alloc_count::arm(false);
    robot.stop();
    if outcome.is_ok() {
        // Goodbye: the last measurement says the plant is leaving, and the listener stays a
        // little longer, so that the daemon has read it before its notifier finds the
        // listener gone (which allocates inside iceoryx2: booked apart when it knows).
        seq += 1;
        let bye = rules.goodbye(robot);
        writer.update_with_copy(measurement(seq, &bye, t0, simulated | flags::LEAVING));
        std::thread::sleep(std::time::Duration::from_millis(LEAVING_GRACE_MS));
    }
    if let Err(panic) = outcome {
        eprintln!("jservo-plant: the loop panicked (the message is above); the robot was stopped");
        std::panic::resume_unwind(panic);
    }
    Ok(LoopSummary {
        counts: rules.counts(),
        allocations: armed.then(alloc_count::counts),
        true_tip: robot.true_tip().map(Into::into),
    })
}

/// The line a plant event is, for the log.
pub fn describe(e: &PlantEvent, joints: usize) -> String {
    match e {
        PlantEvent::CommandsResumed => "jservo-plant: commands resumed".to_owned(),
        PlantEvent::WatchdogStopped { after_ns } => format!(
            "jservo-plant: watchdog: no command for {} ms, robot stopped",
            after_ns / 1_000_000
        ),
        PlantEvent::WrongJointCount { daemon } => format!(
            "jservo-plant: commands for {daemon} joints refused: this plant has {joints} (start \
             a daemon of this robot); the joints are held still"
        ),
    }
}
