//! `jservo-plant franka`: the Franka FR3 through its own protocol (FCI, robot server version
//! 10), driven by the daemon over shared memory like the simulator.
//!
//! The robot paces the loop: it sends its state at 1 kHz over UDP and expects a command for
//! each within the cycle. Per state datagram the loop thread (`jservo-franka`):
//! 1. checks it (the size, a number newer than the last: a malformed, stale or duplicate one
//!    is counted and skipped) and decodes it;
//! 2. hands it to the plant's rules ([`PlantLoop`], as `jservo-plant sim` does: which daemon
//!    command is new, the refusals, the watchdog, the executed rates) through [`Fr3`], and
//!    writes the measurement they publish;
//! 3. turns the rates in force into the cycle's velocity command with
//!    [`VelocityLimiter`] (the FR3's velocity, acceleration and jerk limits, and its
//!    position-based velocity bounds) and sends it back under the state's number.
//!
//! A stop (the watchdog, Ctrl-C) brakes to rest within the same limits and then ends the
//! motion; a reflex or an error the robot reports ends it on the robot's side, and is named.
//! The TCP command session ([`Session`]) runs on the same thread, outside the 1 kHz part:
//! before the motion, to poll for the motion's end every few cycles without waiting, and at
//! the end.

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use jservo_franka::intake::{Intake, IntakeCounts};
use jservo_franka::motion::{Answer, Motion};
use jservo_franka::session::Session;
use jservo_franka::wire::{self, Errors, RobotMode, JOINTS, STATE_LEN};
use jservo_model::camera::SeededCamera;
use jservo_model::plant_loop::{PlantEvent, PlantLoop, Publish};
use jservo_model::robot::{Robot, RobotState};
use jservo_model::sim::{Applied, Frame, PlantOptions, SensorCounts};
use jservo_model::tip_feed::{Refusal, TipFeedCounts};
use jservo_wire::connect;
use jservo_wire::rt::{self, RtOptions};
use jservo_wire::{alloc_count, monotonic_ns, Measurement, Names, ROBOT_FAULT_LEN};
use nalgebra::{SVector, Vector3};

use crate::process::{measurement, newest_command, plant_command, DaemonLink, ExternalTip};

/// States answered before the loop counts allocations (the first publications allocate).
const WARMUP_STATES: u64 = 500;
/// No state for this long: the link to the robot is lost (the robot stops by itself after
/// 20 lost cycles).
const LINK_TIMEOUT: Duration = Duration::from_millis(100);
/// How long the TCP session waits for a reply.
const REPLY_TIMEOUT: Duration = Duration::from_secs(5);
/// Cycles between two looks at the command channel for the motion's end.
const POLL_CYCLES: u64 = 10;

/// Settings of the adapter.
pub struct FrankaOptions {
    /// Robot name (service prefix).
    pub names: Names,
    /// The robot's command address.
    pub robot: SocketAddr,
    /// Stop after this long without a daemon command, ns.
    pub watchdog_ns: u64,
    /// Real-time settings of the loop thread.
    pub rt: RtOptions,
    /// The tip is this far beyond the reported end effector along its z axis, m (0 for a
    /// robot that reports its flange or TCP; franka-sim reports link 7, 0.107 m short).
    pub flange_offset_m: f64,
    /// Where the tip comes from.
    pub tip: TipFrom,
    /// Spin this long before each state is due, ns (0: block until it comes).
    pub spin_ns: u64,
}

/// Where the adapter's tip comes from (`--tip-source`).
pub enum TipFrom {
    /// The robot's own, at every state.
    Robot,
    /// That tip through this sensor model.
    Camera(PlantOptions),
    /// An external tracker's samples on the robot's tip board.
    External,
}

/// What the link to the robot saw, for the exit summary.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct LinkCounts {
    /// The state port's datagrams: taken, and refused by kind.
    pub intake: IntakeCounts,
    /// Commands sent.
    pub commands: u64,
    /// The lowest `control_command_success_rate` the robot reported during the motion (its
    /// share of the last 100 cycles answered in time, from the motion's 100th cycle on).
    pub lowest_success_rate: f64,
    /// Motions the robot ended with a reflex or an error, each recovered from.
    pub reflexes: u64,
}

impl LinkCounts {
    fn of(intake: &Intake, commands: u64, motion: &Motion) -> LinkCounts {
        LinkCounts {
            intake: intake.counts(),
            commands,
            lowest_success_rate: motion.lowest_success_rate(),
            reflexes: motion.reflexes(),
        }
    }
}

/// Something the loop tells the main thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrankaNote {
    /// One of the plant's rules' events.
    Plant(PlantEvent),
    /// The robot ended the motion (its errors now and the reflex's reasons); the adapter
    /// recovers and starts a new one.
    Reflex {
        /// Errors now.
        errors: Errors,
        /// What caused the reflex.
        reasons: Errors,
    },
    /// The first external tip sample refused for this reason (the summary counts them all).
    TipRefused(Refusal),
}

/// What the loop did, printed at exit.
#[derive(Debug, Clone, Copy)]
pub struct FrankaSummary {
    /// The link's counts.
    pub link: LinkCounts,
    /// The plant rules' counts.
    pub plant: jservo_model::plant_loop::PlantCounts,
    /// Allocations and frees on the loop thread after warm-up (None: warm-up not reached).
    pub allocations: Option<(u64, u64)>,
    /// How the motion ended, as the robot said.
    pub ended: Option<wire::Status>,
    /// What the camera model did (with `--tip-source camera`).
    pub camera: Option<SensorCounts>,
    /// What the external feed did (with `--tip-source external`).
    pub feed: Option<TipFeedCounts>,
}

/// The FR3 as the plant's rules see it: the newest state, and the rates asked of it.
struct Fr3 {
    state: RobotState<JOINTS>,
    dq: SVector<f64, JOINTS>,
    target: [f64; JOINTS],
}

impl Fr3 {
    /// The arm at its first state `s`, its tip seen by `eye` at time 0, holding still.
    fn new(s: &wire::RobotState, eye: &mut TipEye) -> Fr3 {
        let mut fr3 = Fr3 {
            state: RobotState {
                frame: Frame::NONE,
                q: SVector::from(s.q),
                time: 0.0,
            },
            dq: SVector::from(s.dq),
            target: [0.0; JOINTS],
        };
        fr3.observe(s, 0.0, eye);
        fr3
    }

    /// Takes state `s`, received at `t` seconds on the process clock, its tip seen by `eye`;
    /// why a new external sample was refused, if that is the first of its kind.
    fn observe(&mut self, s: &wire::RobotState, t: f64, eye: &mut TipEye) -> Option<Refusal> {
        self.state.q = SVector::from(s.q);
        self.dq = SVector::from(s.dq);
        let refused;
        (self.state.frame, refused) = eye.see(s, t, &self.state.frame);
        refused
    }
}

/// How the tip the adapter reports is seen: the robot's own, through a camera model, or by an
/// external tracker.
enum TipEye {
    /// The reported end effector moved this far along its z axis, at every state.
    Robot(f64),
    /// That tip through a sensor model (rate, latency, noise, a turned frame, ...).
    Camera(f64, Box<SeededCamera>),
    /// Another process's samples (`--tip-source external`).
    External(Box<ExternalTip>),
}

impl TipEye {
    /// The eye `opts` ask for (for `--tip-source external`, the tip board on `link`), for a
    /// loop whose clock starts at `t0` (CLOCK_MONOTONIC ns).
    fn new(opts: &FrankaOptions, link: &DaemonLink, t0: u64) -> Result<TipEye> {
        if let TipFrom::External = opts.tip {
            let board = ExternalTip::open(link, &opts.names, t0)?;
            return Ok(TipEye::External(Box::new(board)));
        }
        Ok(match &opts.tip {
            TipFrom::Camera(o) => TipEye::Camera(
                opts.flange_offset_m,
                Box::new(SeededCamera::new(o).map_err(|e| anyhow::anyhow!("{e}"))?),
            ),
            _ => TipEye::Robot(opts.flange_offset_m),
        })
    }

    /// The tip frame at state `s`, received at `t` seconds, after the frame `last`; and why a
    /// new external sample was refused, if it is the first refusal of its kind (the one to
    /// log).
    fn see(&mut self, s: &wire::RobotState, t: f64, last: &Frame) -> (Frame, Option<Refusal>) {
        match self {
            TipEye::Robot(offset) => (
                Frame {
                    tip: tip_of(s, *offset),
                    orientation: None,
                    time: t,
                    seq: last.seq + 1,
                },
                None,
            ),
            TipEye::Camera(offset, camera) => {
                camera.look(t, tip_of(s, *offset), None);
                (camera.frame(), None)
            }
            TipEye::External(x) => {
                let (frame, refused) = x.look(t, last);
                let c = x.counts();
                // The first refusal of each kind is the one the log says.
                (frame, refused.filter(|why| c.of(*why) == 1))
            }
        }
    }

    /// The camera's counts (None: no camera).
    fn counts(&self) -> Option<SensorCounts> {
        match self {
            TipEye::Camera(_, c) => Some(c.counts()),
            _ => None,
        }
    }

    /// The external feed's counts (None: no feed).
    fn feed_counts(&self) -> Option<TipFeedCounts> {
        match self {
            TipEye::External(x) => Some(x.counts()),
            _ => None,
        }
    }
}

impl Robot<JOINTS> for Fr3 {
    fn read(&mut self) -> RobotState<JOINTS> {
        self.state
    }

    fn apply(&mut self, omega: &SVector<f64, JOINTS>, dt: f64) -> Applied<JOINTS> {
        // The rates become the velocity stream's target; the robot executes them over the
        // next cycles. The clock the rules run on advances with what they applied.
        self.target = omega.map(|w| if w.is_finite() { w } else { 0.0 }).into();
        self.state.time += dt;
        Applied {
            executed: self.dq,
            clamped_joints: 0,
            limited_joints: 0,
        }
    }

    fn stop(&mut self) {
        // Braked to rest by the limiter, within the limits: never a jump to zero.
        self.target = [0.0; JOINTS];
    }

    fn is_simulated(&self) -> bool {
        false
    }
}

/// The tip: the reported end effector's position moved `offset` along its z axis.
fn tip_of(s: &wire::RobotState, offset: f64) -> Vector3<f64> {
    let t = &s.o_t_ee;
    Vector3::new(t[12], t[13], t[14]) + Vector3::new(t[8], t[9], t[10]) * offset
}

/// The measurements the adapter writes: numbered, stamped on the loop's clock, with the
/// link's figures and the robot's last fault.
struct Reporter<'a> {
    writer: &'a connect::Writer<Measurement>,
    t0: u64,
    seq: u64,
    /// The robot's success rate and the cycles lost (NaN, 0 before the motion).
    link: (f64, u64),
    /// The robot's faults so far, and the newest one's name.
    fault: (u64, [u8; ROBOT_FAULT_LEN]),
}

impl Reporter<'_> {
    /// Measurements written by `writer`, on the clock that started at `t0` (ns).
    fn new(writer: &connect::Writer<Measurement>, t0: u64) -> Reporter<'_> {
        Reporter {
            writer,
            t0,
            seq: 0,
            link: (f64::NAN, 0),
            fault: (0, [0; ROBOT_FAULT_LEN]),
        }
    }

    fn publish(&mut self, p: &Publish<JOINTS>, flags: u32) {
        self.seq += 1;
        let mut m = measurement(self.seq, p, self.t0, flags);
        (m.link_success_rate, m.link_lost) = self.link;
        (m.robot_faults, m.robot_fault) = self.fault;
        self.writer.update_with_copy(m);
    }
}

/// Connects to the robot and runs the adapter on the calling thread until `stop` is set.
pub fn run(
    opts: &FrankaOptions,
    stop: Arc<AtomicBool>,
    mut notes: rtrb::Producer<FrankaNote>,
) -> Result<FrankaSummary> {
    let link = DaemonLink::open(&opts.names)?;
    let (mut session, udp, first, from) = open_robot(opts)?;
    for w in rt::setup_current_thread(&opts.rt) {
        eprintln!("jservo-plant: warning: {w}");
    }
    let t0 = monotonic_ns();
    let mut eye = TipEye::new(opts, &link, t0)?;
    let mut commands = link.commands;
    let secs = |ns: u64| ns.saturating_sub(t0) as f64 * 1e-9;
    let mut fr3 = Fr3::new(&first, &mut eye);
    let mut rules = PlantLoop::<JOINTS>::new(opts.watchdog_ns, t0);
    rules.seen(&plant_command::<JOINTS>(&commands.rescan()));
    let mut report = Reporter::new(&link.writer, t0);
    report.publish(&rules.start(&mut fr3), 0);
    start_motion(opts, &mut session, &udp)?;
    let mut motion = Motion::new(first.dq);
    let mut intake = Intake::new(from, first.message_id);
    let (mut buf, mut out) = ([0u8; STATE_LEN + 1], [0u8; wire::COMMAND_LEN]);
    let (mut commands_sent, mut ended, mut armed) = (0, None, false);
    let inject_step = injected_step();
    let mut spin = Spin::new(opts.spin_ns);
    loop {
        spin.wait(udp.as_raw_fd());
        let Some((n, src)) = receive(&udp, &mut buf)? else {
            continue;
        };
        let Some(s) = intake.take(&buf[..n], src) else {
            continue;
        };
        let taken = intake.counts().taken;
        let now = monotonic_ns();
        spin.arrived(now);
        if let Some(why) = fr3.observe(&s, secs(now), &mut eye) {
            let _ = notes.push(FrankaNote::TipRefused(why));
        }
        rules.catch_up(&mut fr3, secs(now));
        let cmd = newest_command(&rules, &mut commands);
        report.link = (s.control_command_success_rate, intake.counts().lost);
        if let Some(p) = rules.step(now, &mut fr3, &cmd, |e| {
            let _ = notes.push(FrankaNote::Plant(e));
        }) {
            report.publish(&p, 0);
        }
        if stop.load(Ordering::Relaxed) {
            motion.stop();
        }
        match motion.answer(&s, &fr3.target) {
            Answer::Reflex {
                errors,
                reasons,
                give_up,
            } => {
                let _ = notes.push(FrankaNote::Reflex { errors, reasons });
                // Said to the daemon at once (the robot holds still), before the recovery.
                let named = if errors.is_empty() { &reasons } else { &errors };
                report.fault = (motion.reflexes(), reflex_name(named));
                report.publish(&rules.start(&mut fr3), 0);
                if give_up {
                    break;
                }
                // Over on the robot's side: clear the error, start another motion from the
                // arm's velocity now (the daemon holds meanwhile, or finds its plant lost).
                wait_for_end(&mut session, &udp, &mut intake, None)?;
                session.recover()?;
                session.start_velocity_motion()?;
                motion.restart(s.dq);
                continue;
            }
            Answer::Command { mut dq, finished } => {
                if inject_step == Some(taken) {
                    // JSERVO_FAULT: a velocity step no robot accepts, in place of this one.
                    dq[0] += 0.5;
                }
                wire::encode_velocity_command(s.message_id, &dq, finished, &mut out);
                udp.send_to(&out, src).context("sending the command")?;
                commands_sent += 1;
                if finished {
                    break;
                }
            }
        }
        if taken.is_multiple_of(POLL_CYCLES) {
            if let Some(status) = session.motion_ended()? {
                ended = Some(status);
                break;
            }
        }
        if !armed && taken >= WARMUP_STATES {
            armed = true;
            alloc_count::arm(true);
        }
    }
    alloc_count::arm(false);
    // The motion's end, as the robot says it (a reflex's reply, or the end asked for: every
    // state is answered with the last command, finished, until the robot says so, as
    // libfranka does).
    if ended.is_none() {
        ended = wait_for_end(&mut session, &udp, &mut intake, motion.last_command())?;
    }
    report.publish(&rules.goodbye(&mut fr3), jservo_wire::flags::LEAVING);
    Ok(FrankaSummary {
        link: LinkCounts::of(&intake, commands_sent, &motion),
        plant: rules.counts(),
        camera: eye.counts(),
        feed: eye.feed_counts(),
        allocations: armed.then(alloc_count::counts),
        ended,
    })
}

/// Starts the joint-velocity motion and says the plant is ready (what `jservo up` waits for).
fn start_motion(opts: &FrankaOptions, session: &mut Session, udp: &UdpSocket) -> Result<()> {
    session.start_velocity_motion()?;
    eprintln!(
        "jservo-plant: robot `{}` {} (FR3 at {}, its states on UDP port {}, watchdog {} ms)",
        opts.names.robot(),
        jservo_wire::PLANT_READY,
        opts.robot,
        udp.local_addr()?.port(),
        opts.watchdog_ns / 1_000_000
    );
    Ok(())
}

/// Connects to the robot: the command session (version checked, collision thresholds set)
/// and the state port; reads the first state, and recovers from an error it reports.
fn open_robot(opts: &FrankaOptions) -> Result<(Session, UdpSocket, wire::RobotState, SocketAddr)> {
    let udp = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).context("opening the UDP port")?;
    udp.set_read_timeout(Some(LINK_TIMEOUT))?;
    let port = udp.local_addr()?.port();
    let mut session = Session::connect(opts.robot, port, REPLY_TIMEOUT)
        .with_context(|| format!("connecting to the robot at {}", opts.robot))?;
    session.set_collision_behavior(&wire::CollisionThresholds::default())?;
    let mut buf = [0u8; STATE_LEN + 1];
    let (first, from) = first_state(&udp, &mut buf)?;
    if first.robot_mode == RobotMode::Reflex || !first.errors.is_empty() {
        eprintln!(
            "jservo-plant: the robot reports {} (mode {:?}): recovering",
            first.errors, first.robot_mode
        );
        session.recover()?;
    }
    Ok((session, udp, first, from))
}

/// The wait for the next state, spun for its last part (`--state-spin-us`): a state is due a
/// period after the last one arrived.
struct Spin {
    spin_ns: u64,
    /// When the next state is due (0: not known yet).
    due_ns: u64,
}

impl Spin {
    /// The robot's state period.
    const PERIOD_NS: u64 = 1_000_000;

    fn new(spin_ns: u64) -> Spin {
        Spin { spin_ns, due_ns: 0 }
    }

    /// Returns when a datagram is readable on `fd`, or at once without a spin; sleeps until
    /// `spin_ns` before the state is due, then polls without sleeping until it comes (or as
    /// long again after it was due: a late state is then waited for as without a spin).
    fn wait(&self, fd: std::os::fd::RawFd) {
        if self.spin_ns == 0 || self.due_ns == 0 {
            return;
        }
        let now = monotonic_ns();
        let wake = self.due_ns.saturating_sub(self.spin_ns);
        if now < wake && jservo_wire::wait_readable(fd, wake - now) {
            return;
        }
        let give_up = self.due_ns + self.spin_ns;
        while monotonic_ns() < give_up {
            if jservo_wire::wait_readable(fd, 0) {
                return;
            }
            std::hint::spin_loop();
        }
    }

    /// A state arrived at `now_ns`.
    fn arrived(&mut self, now_ns: u64) {
        self.due_ns = now_ns + Self::PERIOD_NS;
    }
}

/// The next datagram on the state port and its sender; None when a signal (the stop itself)
/// interrupted the wait. No datagram for [`LINK_TIMEOUT`] is the link lost.
fn receive(udp: &UdpSocket, buf: &mut [u8; STATE_LEN + 1]) -> Result<Option<(usize, SocketAddr)>> {
    use std::io::ErrorKind;
    match udp.recv_from(buf) {
        Ok(got) => Ok(Some(got)),
        Err(e) if e.kind() == ErrorKind::Interrupted => Ok(None),
        Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => bail!(
            "no state from the robot for {LINK_TIMEOUT:?}: the link is lost (the robot stops \
             by itself)"
        ),
        Err(e) => Err(e).context("reading the robot's state"),
    }
}

/// `reflex: <names>` as a measurement carries it, cut to its room; allocation-free.
fn reflex_name(errors: &Errors) -> [u8; ROBOT_FAULT_LEN] {
    struct Room([u8; ROBOT_FAULT_LEN], usize);
    impl std::fmt::Write for Room {
        fn write_str(&mut self, s: &str) -> std::fmt::Result {
            let take = s.len().min(ROBOT_FAULT_LEN - self.1);
            self.0[self.1..self.1 + take].copy_from_slice(&s.as_bytes()[..take]);
            self.1 += take;
            Ok(())
        }
    }
    let mut room = Room([0; ROBOT_FAULT_LEN], 0);
    let _ = std::fmt::Write::write_fmt(&mut room, format_args!("reflex: {errors}"));
    // The error names are ASCII: a cut never splits a character.
    room.0
}

/// Fault injection for the tests of a reflex: `JSERVO_FAULT=jservo-plant-step-at=N` makes
/// the adapter follow its N-th state's command with a velocity step of 0.5 rad/s on joint 1
/// (answering the next state early), which the robot refuses with a reflex. Read once.
fn injected_step() -> Option<u64> {
    let spec = std::env::var("JSERVO_FAULT").ok()?;
    spec.strip_prefix("jservo-plant-step-at=")?.parse().ok()
}

/// The first state datagram, and where it came from.
fn first_state(
    udp: &UdpSocket,
    buf: &mut [u8; STATE_LEN + 1],
) -> Result<(wire::RobotState, SocketAddr)> {
    let (n, from) = udp
        .recv_from(buf)
        .context("waiting for the robot's first state")?;
    let s = wire::decode_state(&buf[..n]).context("the robot's first state")?;
    Ok((s, from))
}

/// Waits until the robot says how the motion ended, answering each of its states with the
/// command `finished` (the last one, with `motion_generation_finished`) when there is one.
fn wait_for_end(
    session: &mut Session,
    udp: &UdpSocket,
    intake: &mut Intake,
    finished: Option<[f64; JOINTS]>,
) -> Result<Option<wire::Status>> {
    let until = std::time::Instant::now() + REPLY_TIMEOUT;
    let mut buf = [0u8; STATE_LEN + 1];
    let mut out = [0u8; wire::COMMAND_LEN];
    while std::time::Instant::now() < until {
        if let Some(s) = session.motion_ended()? {
            return Ok(Some(s));
        }
        let Ok((n, src)) = udp.recv_from(&mut buf) else {
            continue;
        };
        if let (Some(s), Some(dq)) = (intake.take(&buf[..n], src), finished) {
            wire::encode_velocity_command(s.message_id, &dq, true, &mut out);
            udp.send_to(&out, src).context("sending the last command")?;
        }
    }
    Ok(None)
}

/// The line a note is, for the log.
pub fn describe(n: &FrankaNote) -> String {
    match n {
        FrankaNote::Plant(e) => crate::process::describe(e, JOINTS),
        FrankaNote::Reflex { errors, reasons } => format!(
            "jservo-plant: the robot stopped the motion: errors [{errors}], reflex reasons \
             [{reasons}]"
        ),
        FrankaNote::TipRefused(why) => format!(
            "jservo-plant: an external tip sample refused: {} (the first of its kind; the \
             summary counts them)",
            why.describe()
        ),
    }
}
