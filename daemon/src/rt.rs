//! The control thread `jservo-rt`: the OS side of the control loop. The loop's rules are the
//! pure [`Supervisor`]; this file only sleeps to its deadlines, moves data between shared
//! memory and the supervisor, and records timing. After warm-up it allocates nothing, takes no
//! lock and prints nothing: what the other threads should know goes through wait-free rings
//! ([`Channels`]), a few atomics ([`Live`]) and the final [`Report`].

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::mpsc::Sender;
use std::sync::Arc;

use anyhow::{anyhow, Context, Result};
use jservo_core::supervisor::{
    ControlMsg, Event, LoopState, LoopStatus, Reading, StepOutput, Supervisor,
};
use jservo_wire::connect::{self, ConnectError, Connection};
use jservo_wire::control::{joint_names_field, Status, JOINT_NAMES_LEN};
use jservo_wire::hist::SentRing;
use jservo_wire::listen::Listeners;
use jservo_wire::rt::{self, RtOptions};
use jservo_wire::{alloc_count, monotonic_ns, Command, Measurement, Names};

use crate::stats::Timing;
use jservo_core::faults::Fault;
use jservo_record::{ControlRecord, EventRecord, Step};

/// Steps after which the loop is warm and allocations are counted (the first notification to a
/// newly connected listener allocates inside iceoryx2).
pub const WARMUP_STEPS: u64 = 500;

/// What the control thread tells the main thread (wait-free, `Copy`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Note {
    /// Something the loop's rules reported.
    Loop(Event),
    /// Warm-up is over: allocations are counted from this step.
    Armed {
        /// Step index.
        step: u64,
    },
}

/// The loop's latest state for other threads: plain atomics, written every step, read whenever
/// convenient. Consistent per field, not across fields.
#[derive(Default)]
pub struct Live {
    /// Steps so far.
    pub steps: AtomicU64,
    /// Tip error norm, f64 bits.
    pub error_bits: AtomicU64,
    /// [`LoopState`] code.
    pub state: AtomicU8,
}

impl Live {
    /// Tip error norm, metres.
    pub fn error(&self) -> f64 {
        f64::from_bits(self.error_bits.load(Ordering::Relaxed))
    }

    /// The loop state.
    pub fn state(&self) -> LoopState {
        LoopState::try_from(u32::from(self.state.load(Ordering::Relaxed)))
            .unwrap_or(LoopState::WaitingForPlant)
    }
}

/// One step's timing, streamed to the control server for `jservo stats` (ns; `u64::MAX` = no
/// value this step).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sample {
    /// Wake-up latency.
    pub wake: u64,
    /// Compute time.
    pub compute: u64,
    /// Round trip completed this step.
    pub round_trip: u64,
    /// Period since the previous wake-up.
    pub period: u64,
}

/// The loop's channels to the other threads (all wait-free SPSC rings).
pub struct Channels<const N: usize> {
    /// Notes for the log.
    pub notes: rtrb::Producer<Note>,
    /// Changes from the control server.
    pub controls: rtrb::Consumer<ControlMsg>,
    /// Acknowledgements to the control server: (request id, step).
    pub acks: rtrb::Producer<(u64, u64)>,
    /// Faults with their history, for the main thread to log and write to the faults file.
    pub faults: rtrb::Producer<Fault<N>>,
    /// Timing samples to the control server.
    pub samples: rtrb::Producer<Sample>,
    /// Steps, changes and events for the recorder (pushed only while it wants them).
    pub record: jservo_record::recorder::Tx<N>,
    /// The listeners' counters, copied into the status each step (a few relaxed loads).
    pub listeners: Arc<Listeners>,
}

/// What the loop hands back when it stops.
pub struct Report<const N: usize> {
    /// Timing histograms.
    pub timing: Timing,
    /// The loop's status at the end.
    pub status: LoopStatus<N>,
    /// Allocations and frees on this thread after warm-up in steps that ran with a connected
    /// plant (None: warm-up not reached).
    pub allocations: Option<(u64, u64)>,
    /// Allocations and frees after warm-up in steps without a plant's answer (iceoryx2's
    /// notifier allocates when a plant's listener goes away or a new one appears).
    pub reconnect_allocations: (u64, u64),
}

/// What the control thread tells the main thread while it starts.
pub enum Setup {
    /// The robot's services are open (this is the only daemon for the robot); waiting for the
    /// go.
    Opened,
    /// Ready; the loop starts now, with the warnings of refused real-time requests and the
    /// number of dead processes whose resources were cleaned.
    Ready {
        /// One line per refusal.
        warnings: Vec<String>,
        /// Dead nodes cleaned.
        cleaned: u64,
    },
    /// Setup failed; the thread ends.
    Failed(String),
}

/// The control thread's IPC ports, created before the loop.
pub struct Ports {
    conn: Connection,
    commands: connect::Writer<Command>,
    measurements: connect::Reader<Measurement>,
    status: connect::Writer<Status>,
    notifier: connect::EventNotifier,
}

impl Ports {
    /// Opens (or creates) the robot's services; refuses if another daemon writes its commands.
    pub fn open(names: &Names) -> Result<Ports> {
        let conn = Connection::new(names, "jservod").context("connecting to iceoryx2")?;
        let cmd_bb = conn.blackboard(&names.command(), Command::NONE)?;
        let meas_bb = conn.blackboard(&names.measurement(), Measurement::NONE)?;
        let commands = match conn.writer::<Command>(&cmd_bb, &names.command()) {
            Err(ConnectError::AlreadyWritten { .. }) => {
                return Err(anyhow!(
                    "another jservod is already running for robot `{}` (stop it first, or use \
                     --robot)",
                    names.robot()
                ))
            }
            other => other?,
        };
        let measurements = conn.reader::<Measurement>(&meas_bb, &names.measurement())?;
        let status_bb = conn.blackboard(&names.status(), Status::NONE)?;
        let status = conn.writer::<Status>(&status_bb, &names.status())?;
        let event = conn.event(&names.command_event())?;
        let notifier = conn.notifier(&event)?;
        // The factories may drop: the ports keep their services alive.
        Ok(Ports {
            conn,
            commands,
            measurements,
            status,
            notifier,
        })
    }

    /// The epoch the daemon's commands carry.
    pub fn epoch(&self) -> u64 {
        self.commands.epoch()
    }
}

/// How the loop paces itself.
#[derive(Debug, Clone, Copy)]
pub struct Pacing {
    /// Real-time settings of the thread.
    pub rt: RtOptions,
    /// Sleep until this long before each deadline, then spin to it (0 = plain sleep), ns.
    pub spin_ns: u64,
}

/// Sleeps to `deadline` (or to a margin before it, then spins the rest: bounded by the
/// margin, so SCHED_FIFO throttling never bites); the time it woke.
fn pace(pacing: &Pacing, deadline: u64) -> u64 {
    if pacing.spin_ns == 0 {
        rt::sleep_until(deadline);
    } else {
        rt::sleep_until(deadline.saturating_sub(pacing.spin_ns));
        while monotonic_ns() < deadline {
            std::hint::spin_loop();
        }
    }
    monotonic_ns()
}

/// The control thread's state across steps: its ports and rings, the timing, the allocation
/// count's booking.
struct Loop<const N: usize> {
    measurements: connect::Reader<Measurement>,
    commands: connect::Writer<Command>,
    status: connect::Writer<Status>,
    notifier: connect::EventNotifier,
    ch: Channels<N>,
    live: Arc<Live>,
    epoch: u64,
    period: u64,
    sent: SentRing,
    timing: Timing,
    prev_wake: u64,
    armed: bool,
    /// Allocations and frees in steps without a plant throughout (booked apart).
    reconnect_allocs: (u64, u64),
    /// The model's joint names, as every status carries them.
    joint_names: [u8; JOINT_NAMES_LEN],
}

impl<const N: usize> Loop<N> {
    /// The newest measurement: the slot followed, or a restarted plant's slot.
    fn read<const M: usize>(&mut self, sup: &Supervisor<N, M>) -> Measurement {
        let m = self.measurements.get();
        if sup.is_new(&m.reading::<N>()) {
            m
        } else {
            self.measurements.rescan()
        }
    }

    /// `Supervisor::step` with this step's changes in and its events out: acknowledgements to
    /// the server, notes to the main thread, both to the recorder while it wants them; then
    /// the faults raised to the main thread.
    fn supervise<const M: usize>(
        &mut self,
        sup: &mut Supervisor<N, M>,
        wake: u64,
        reading: &Reading<N>,
    ) -> StepOutput<N> {
        let k = sup.counters().steps;
        let ch = &mut self.ch;
        let (notes, acks, controls) = (&mut ch.notes, &mut ch.acks, &mut ch.controls);
        let recording = ch.record.on();
        let (recorded_controls, recorded_events) = (&mut ch.record.controls, &mut ch.record.events);
        // The change popped last: the supervisor says right after it whether it took it.
        let popped = std::cell::Cell::new(None);
        let out = sup.step(
            wake,
            Some(reading),
            std::iter::from_fn(|| {
                let msg = controls.pop().ok()?;
                popped.set(Some(msg));
                Some(msg)
            }),
            |e| match e {
                Event::Applied { id, step } => {
                    let _ = acks.push((id, step));
                    if let Some(msg) = popped.get().filter(|m| recording && m.id == id) {
                        recorded_controls.push(ControlRecord {
                            step: k,
                            time_ns: wake,
                            msg,
                        });
                    }
                }
                e => {
                    if recording {
                        recorded_events.push(EventRecord {
                            step: k,
                            time_ns: wake,
                            event: e,
                        });
                    }
                    let _ = notes.push(Note::Loop(e));
                }
            },
        );
        for f in sup.take_faults() {
            // A full ring drops the fault, never blocks the loop.
            let _ = ch.faults.push(f);
        }
        out
    }

    /// Writes the command and wakes the plant; the step's timing (and its round trip, if the
    /// measurement answered a command of ours).
    fn send(
        &mut self,
        out: &StepOutput<N>,
        m: &Measurement,
        deadline: u64,
        wake: u64,
    ) -> (Sample, Option<u64>) {
        let now = monotonic_ns();
        self.commands
            .update_with_copy(Command::from_loop(&out.command, now, self.period));
        // Compute time ends with the command written; the wake-up syscall is not computation.
        let compute = monotonic_ns() - wake;
        connect::notify(&self.notifier);
        self.sent.sent(out.command.seq, now);
        let rtt = if out.fresh && m.cmd_epoch == self.epoch {
            self.sent.answered(m.cmd_seq, m.time_ns)
        } else {
            None
        };
        // Statistics after the command is out: the histograms' count arrays cost cache misses
        // that do not belong in the step.
        let sample = Sample {
            wake: wake.saturating_sub(deadline),
            compute,
            round_trip: rtt.unwrap_or(u64::MAX),
            period: if self.prev_wake != 0 {
                wake - self.prev_wake
            } else {
                u64::MAX
            },
        };
        self.prev_wake = wake;
        self.timing.record(&sample);
        let _ = self.ch.samples.push(sample);
        (sample, rtt)
    }

    /// Publishes the status (with the listeners' counters and the recorder's state), the step
    /// to the recorder while it wants it, the few atomics other threads read; returns the time.
    #[allow(clippy::too_many_arguments)]
    fn publish<const M: usize>(
        &mut self,
        sup: &Supervisor<N, M>,
        out: &StepOutput<N>,
        reading: &Reading<N>,
        (sample, rtt): (Sample, Option<u64>),
        deadline: u64,
        wake: u64,
    ) -> (LoopStatus<N>, u64) {
        let st = sup.status();
        let done = monotonic_ns();
        let mut published = Status::from_loop(&st, done);
        published.live = self.ch.listeners.live.counts();
        published.operators = self.ch.listeners.operators.counts();
        published.recording = self.ch.record.state() as u32;
        published.joint_names = self.joint_names;
        published.omega[..N].copy_from_slice(&out.command.omega);
        let j = sup.servo().estimator().jacobian();
        for r in 0..M {
            for c in 0..N {
                published.jacobian[r * N + c] = j[(r, c)];
            }
        }
        self.status.update_with_copy(published);
        if self.ch.record.on() {
            let mut rec = Step::capture(
                sup,
                &st,
                out,
                Some(reading),
                self.epoch,
                deadline,
                wake,
                done,
            );
            rec.timing = Some(jservo_record::Timing {
                wake_ns: sample.wake,
                compute_ns: sample.compute,
                round_trip_ns: rtt,
                period_ns: (sample.period != u64::MAX).then_some(sample.period),
            });
            self.ch.record.steps.push(rec);
        }
        self.live.steps.store(st.counters.steps, Ordering::Relaxed);
        self.live
            .error_bits
            .store(st.error_m.to_bits(), Ordering::Relaxed);
        self.live
            .state
            .store(st.state.code() as u8, Ordering::Relaxed);
        (st, done)
    }

    /// Books the step's allocations: steps without a plant throughout apart (losing and
    /// regaining a plant costs iceoryx2 allocations: its notifier drops a dead listener's
    /// connection, and its first notification to a new listener allocates); arms the count
    /// after warm-up.
    fn book(&mut self, out: &StepOutput<N>, st: &LoopStatus<N>, at_wake: (u64, u64)) {
        if self.armed && !out.with_plant {
            let now = alloc_count::counts();
            self.reconnect_allocs.0 += now.0 - at_wake.0;
            self.reconnect_allocs.1 += now.1 - at_wake.1;
        }
        if !self.armed && st.counters.steps >= WARMUP_STEPS && st.state == LoopState::Running {
            self.armed = true;
            alloc_count::arm(true);
            let _ = self.ch.notes.push(Note::Armed {
                step: st.counters.steps,
            });
        }
    }

    /// One step: pace, read, supervise, send, publish, book.
    fn step<const M: usize>(&mut self, sup: &mut Supervisor<N, M>, pacing: &Pacing) -> u64 {
        let deadline = sup.deadline();
        let wake = pace(pacing, deadline);
        let at_wake = alloc_count::counts();
        let m = self.read(sup);
        let reading = m.reading::<N>();
        let out = self.supervise(sup, wake, &reading);
        let timing = self.send(&out, &m, deadline, wake);
        let (st, done) = self.publish(sup, &out, &reading, timing, deadline, wake);
        self.book(&out, &st, at_wake);
        sup.finish(done);
        st.counters.steps
    }
}

/// Runs the control loop on the calling thread with `ports` until `stop` is set.
pub fn run<const N: usize, const M: usize>(
    mut sup: Supervisor<N, M>,
    ports: Ports,
    pacing: Pacing,
    stop: Arc<AtomicBool>,
    live: Arc<Live>,
    ch: Channels<N>,
    ready: Sender<Setup>,
) -> Report<N> {
    let warnings = rt::setup_current_thread(&pacing.rt);
    let _ = ready.send(Setup::Ready {
        warnings,
        cleaned: ports.conn.cleaned_dead_nodes,
    });
    let Ports {
        measurements,
        commands,
        status,
        notifier,
        ..
    } = ports;
    let mut lp = Loop {
        epoch: commands.epoch(),
        period: sup.status().period_ns,
        measurements,
        commands,
        status,
        notifier,
        ch,
        live,
        sent: SentRing::default(),
        timing: Timing::new(),
        prev_wake: 0,
        armed: false,
        reconnect_allocs: (0, 0),
        joint_names: joint_names_field(sup.nominal().joint_names()),
    };
    let panic_at = jservo_wire::injected_panic_at("jservod");
    // A panic anywhere in the loop still stops the robot: the zero-rate hold below is written
    // before the panic goes on to the main thread (which reports it).
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        while !stop.load(Ordering::Relaxed) {
            let steps = lp.step(&mut sup, &pacing);
            if panic_at == Some(steps) {
                panic!("injected fault (JSERVO_FAULT): the control loop panics at step {steps}");
            }
        }
    }));
    alloc_count::arm(false);
    let allocations = lp.armed.then(|| {
        let (a, f) = alloc_count::counts();
        (a - lp.reconnect_allocs.0, f - lp.reconnect_allocs.1)
    });

    // Stop the robot before leaving.
    let hold = sup.final_hold();
    lp.commands
        .update_with_copy(Command::from_loop(&hold, monotonic_ns(), lp.period));
    connect::notify(&lp.notifier);
    if let Err(panic) = outcome {
        std::panic::resume_unwind(panic);
    }
    let reconnect_allocs = lp.reconnect_allocs;
    let timing = lp.timing;
    Report {
        timing,
        status: sup.status(),
        allocations,
        reconnect_allocations: reconnect_allocs,
    }
}
