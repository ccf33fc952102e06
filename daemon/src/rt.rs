//! The control thread `jservo-rt`: the OS side of the control loop. The loop's rules are the
//! pure [`Supervisor`]; this file only sleeps to its deadlines, moves data between shared
//! memory and the supervisor, and records timing. After warm-up it allocates nothing, takes no
//! lock and prints nothing: what the other threads should know goes through wait-free rings
//! ([`Channels`]), a few atomics ([`Live`]) and the final [`Report`].

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::mpsc::Sender;
use std::sync::Arc;

use anyhow::{anyhow, Context, Result};
use jservo_core::supervisor::{ControlMsg, Event, LoopState, LoopStatus, Supervisor};
use jservo_wire::connect::{self, ConnectError, Connection};
use jservo_wire::control::Status;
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

/// Runs the control loop on the calling thread with `ports` until `stop` is set.
pub fn run<const N: usize, const M: usize>(
    mut sup: Supervisor<N, M>,
    ports: Ports,
    pacing: Pacing,
    stop: Arc<AtomicBool>,
    live: Arc<Live>,
    mut ch: Channels<N>,
    ready: Sender<Setup>,
) -> Report<N> {
    let warnings = rt::setup_current_thread(&pacing.rt);
    let mut timing = Timing::new();
    let _ = ready.send(Setup::Ready {
        warnings,
        cleaned: ports.conn.cleaned_dead_nodes,
    });
    let Ports {
        mut measurements,
        commands,
        status,
        notifier,
        ..
    } = ports;
    let epoch = commands.epoch();
    let period = sup.status().period_ns;
    let mut sent = SentRing::default();
    let mut armed = false;
    let mut reconnect_allocs = (0u64, 0u64);
    let mut prev_wake = 0u64;

    let panic_at = jservo_wire::injected_panic_at("jservod");
    // A panic anywhere in the loop still stops the robot: the zero-rate hold below is written
    // before the panic goes on to the main thread (which reports it).
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        while !stop.load(Ordering::Relaxed) {
            let deadline = sup.deadline();
            if pacing.spin_ns == 0 {
                rt::sleep_until(deadline);
            } else {
                // Sleep to a margin before the deadline, then spin the rest: bounded by the margin,
                // so SCHED_FIFO throttling never bites.
                rt::sleep_until(deadline.saturating_sub(pacing.spin_ns));
                while monotonic_ns() < deadline {
                    std::hint::spin_loop();
                }
            }
            let wake = monotonic_ns();
            let allocs_at_wake = alloc_count::counts();

            // The newest measurement: the slot we follow, or a restarted plant's slot.
            let mut m = measurements.get();
            if !sup.is_new(&m.reading::<N>()) {
                m = measurements.rescan();
            }
            let reading = m.reading::<N>();
            let k = sup.counters().steps;
            let notes = &mut ch.notes;
            let acks = &mut ch.acks;
            let controls = &mut ch.controls;
            let recording = ch.record.on();
            let (recorded_controls, recorded_events) =
                (&mut ch.record.controls, &mut ch.record.events);
            // The change popped last: the supervisor says right after it whether it took it.
            let popped = std::cell::Cell::new(None);
            let out = sup.step(
                wake,
                Some(&reading),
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
            let now = monotonic_ns();
            commands.update_with_copy(Command::from_loop(&out.command, now, period));
            // Compute time ends with the command written; the wake-up syscall is not computation.
            let compute = monotonic_ns() - wake;
            connect::notify(&notifier);
            sent.sent(out.command.seq, now);
            let rtt = if out.fresh && m.cmd_epoch == epoch {
                sent.answered(m.cmd_seq, m.time_ns)
            } else {
                None
            };
            // Statistics after the command is out: the histograms' count arrays cost cache misses
            // that do not belong in the step.
            let sample = Sample {
                wake: wake.saturating_sub(deadline),
                compute,
                round_trip: rtt.unwrap_or(u64::MAX),
                period: if prev_wake != 0 {
                    wake - prev_wake
                } else {
                    u64::MAX
                },
            };
            prev_wake = wake;
            timing.record(&sample);
            let _ = ch.samples.push(sample);
            let st = sup.status();
            let done = monotonic_ns();
            let mut published = Status::from_loop(&st, done);
            published.live = ch.listeners.live.counts();
            published.operators = ch.listeners.operators.counts();
            published.recording = ch.record.state() as u32;
            status.update_with_copy(published);
            if recording {
                let mut rec =
                    Step::capture(&sup, &st, &out, Some(&reading), epoch, deadline, wake, done);
                rec.timing = Some(jservo_record::Timing {
                    wake_ns: sample.wake,
                    compute_ns: sample.compute,
                    round_trip_ns: rtt,
                    period_ns: (sample.period != u64::MAX).then_some(sample.period),
                });
                ch.record.steps.push(rec);
            }
            live.steps.store(st.counters.steps, Ordering::Relaxed);
            live.error_bits
                .store(st.error_m.to_bits(), Ordering::Relaxed);
            live.state.store(st.state.code() as u8, Ordering::Relaxed);

            if armed && !out.with_plant {
                // Losing and regaining a plant costs iceoryx2 allocations (its notifier drops a
                // dead listener's connection, and its first notification to a new listener
                // allocates): the supervisor's rule books those steps apart.
                let now = alloc_count::counts();
                reconnect_allocs.0 += now.0 - allocs_at_wake.0;
                reconnect_allocs.1 += now.1 - allocs_at_wake.1;
            }
            if !armed && st.counters.steps >= WARMUP_STEPS && st.state == LoopState::Running {
                armed = true;
                alloc_count::arm(true);
                let _ = ch.notes.push(Note::Armed {
                    step: st.counters.steps,
                });
            }
            sup.finish(done);
            if panic_at == Some(st.counters.steps) {
                panic!(
                    "injected fault (JSERVO_FAULT): the control loop panics at step {}",
                    st.counters.steps
                );
            }
        }
    }));
    alloc_count::arm(false);
    let allocations = armed.then(|| {
        let (a, f) = alloc_count::counts();
        (a - reconnect_allocs.0, f - reconnect_allocs.1)
    });

    // Stop the robot before leaving.
    let hold = sup.final_hold();
    commands.update_with_copy(Command::from_loop(&hold, monotonic_ns(), period));
    connect::notify(&notifier);
    if let Err(panic) = outcome {
        std::panic::resume_unwind(panic);
    }
    Report {
        timing,
        status: sup.status(),
        allocations,
        reconnect_allocations: reconnect_allocs,
    }
}
