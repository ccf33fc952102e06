//! The control thread `jservo-rt`: a fixed-rate loop paced by absolute deadlines.
//!
//! Each step: take the newest measurement, update the estimator with the executed rates and the
//! measured tip velocity, compute ω, write the command, notify the plant. Everything the step
//! touches is created before the loop; the loop itself reads one clock, never allocates, never
//! locks and never prints: what the other threads should know goes through a wait-free ring
//! ([`Event`]) and the final [`Report`].

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::mpsc::Sender;
use std::sync::Arc;

use anyhow::{anyhow, Context, Result};
use jservo_daemon::estimator::EstimatorKind;
use jservo_daemon::servo::{Servo, ServoInput};
use jservo_daemon::trajectory::Trajectory;
use jservo_plant::{Kinematics, YOUBOT_DOF};
use jservo_wire::connect::{self, ConnectError, Connection};
use jservo_wire::control::{goal, Status};
use jservo_wire::rt::{self, RtOptions};
use jservo_wire::{alloc_count, flags, mode, monotonic_ns, Command, Measurement, Names};
use nalgebra::{SVector, Vector3};

use crate::stats::Timing;

/// Steps after which the loop is warm and allocations are counted (the first notification to a
/// newly connected listener allocates inside iceoryx2).
pub const WARMUP_STEPS: u64 = 500;
/// Fastest tip speed a measurement may imply, m/s; a faster jump is a lie and is rejected.
pub const MAX_TIP_SPEED: f64 = 20.0;
/// Command send times remembered for round-trip measurement.
const SENT_RING: usize = 64;

/// What the tip should do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// Stay where the first measurement finds it.
    HoldStart,
    /// Go to a point and stay.
    Point(Vector3<f64>),
    /// Follow a path, starting when the plant first answers.
    Track(Trajectory),
}

/// The loop's states, as reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum State {
    /// No measurement from a plant yet.
    WaitingForPlant = 0,
    /// Measurements arrive; the controller drives the robot.
    Running = 1,
    /// Measurements stopped for `lost_after` steps: zero rates are commanded.
    PlantLost = 2,
}

impl State {
    /// Name used in logs and status.
    pub fn as_str(self) -> &'static str {
        match self {
            State::WaitingForPlant => "waiting-for-plant",
            State::Running => "running",
            State::PlantLost => "plant-lost",
        }
    }
}

/// Why a measurement was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// NaN or infinite numbers.
    NotFinite,
    /// The tip moved faster than [`MAX_TIP_SPEED`].
    Jump,
    /// It claims to answer a command that was never sent.
    FutureCommand,
}

/// Things the control thread tells the others (wait-free, `Copy`, no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The first measurement arrived.
    PlantConnected {
        /// Step index.
        step: u64,
        /// The tip then.
        tip: [f64; 3],
    },
    /// Measurements stopped; zero rates commanded.
    PlantLost {
        /// Step index.
        step: u64,
    },
    /// Measurements are back after a loss.
    PlantBack {
        /// Step index.
        step: u64,
    },
    /// A measurement was refused (counted as a miss).
    Rejected {
        /// Step index.
        step: u64,
        /// Why.
        why: Rejection,
    },
    /// The plant reports that its watchdog stopped the robot.
    PlantWatchdog {
        /// Step index.
        step: u64,
    },
    /// The estimator reset itself (non-finite or runaway state).
    EstimatorReset {
        /// Resets so far.
        total: u64,
    },
    /// Warm-up is over: allocations are counted from here.
    Armed {
        /// Step index.
        step: u64,
    },
}

/// The loop's latest state for other threads: plain atomics, written every step (a few relaxed
/// stores), read whenever convenient. Values are consistent per field, not across fields.
#[derive(Default)]
pub struct Live {
    /// Steps so far.
    pub steps: AtomicU64,
    /// Tip error norm, f64 bits.
    pub error_bits: AtomicU64,
    /// `State` as u8 (0 waiting, 1 running, 2 plant-lost).
    pub state: AtomicU8,
}

impl Live {
    /// Tip error norm, metres.
    pub fn error(&self) -> f64 {
        f64::from_bits(self.error_bits.load(Ordering::Relaxed))
    }

    /// The loop state.
    pub fn state(&self) -> State {
        match self.state.load(Ordering::Relaxed) {
            1 => State::Running,
            2 => State::PlantLost,
            _ => State::WaitingForPlant,
        }
    }
}

/// Everything the loop needs, built before it starts.
pub struct LoopConfig {
    /// Service names.
    pub names: Names,
    /// Control period, ns.
    pub period_ns: u64,
    /// Consecutive misses before `plant-lost`.
    pub lost_after: u32,
    /// Estimator + controller.
    pub servo: Servo<YOUBOT_DOF>,
    /// The model the initial Jacobian comes from.
    pub nominal: Arc<dyn Kinematics<YOUBOT_DOF>>,
    /// Where to go.
    pub goal: Goal,
    /// Real-time settings of the thread.
    pub rt: RtOptions,
    /// Sleep until this long before each deadline, then spin to it (0 = plain sleep), ns.
    pub spin_ns: u64,
}

/// Counters of the run.
#[derive(Debug, Default, Clone, Copy)]
pub struct Counters {
    /// Steps executed.
    pub steps: u64,
    /// Steps that ended after the next deadline (the loop re-synchronised).
    pub overruns: u64,
    /// Steps without a fresh, valid measurement while a plant was connected.
    pub misses: u64,
    /// Measurements refused (also counted in `misses`).
    pub rejected: u64,
    /// Estimator updates applied.
    pub updates: u64,
    /// Estimator resets.
    pub resets: u64,
    /// Times the plant was declared lost.
    pub losses: u64,
    /// Sum of squared error norms over steps at least 1 s after the plant connected.
    pub err_sq_after_1s: f64,
    /// Steps in that sum.
    pub n_after_1s: u64,
}

impl Counters {
    /// RMS tip error from 1 s after the plant connected (None before that).
    pub fn rms_error_after_1s(&self) -> Option<f64> {
        (self.n_after_1s > 0).then(|| (self.err_sq_after_1s / self.n_after_1s as f64).sqrt())
    }
}

/// What the loop hands back when it stops.
pub struct Report {
    /// Timing histograms.
    pub timing: Timing,
    /// Counters.
    pub counters: Counters,
    /// State at the end.
    pub state: State,
    /// Last measured tip and target.
    pub tip: Vector3<f64>,
    /// Target at the end.
    pub target: Vector3<f64>,
    /// Allocations and frees on this thread after warm-up in steps that ran with a connected
    /// plant (None: warm-up not reached).
    pub allocations: Option<(u64, u64)>,
    /// Allocations and frees after warm-up in steps without a connected plant (iceoryx2's
    /// notifier allocates once when a new plant's listener appears).
    pub reconnect_allocations: (u64, u64),
}

/// Sent once from the control thread when setup is done (or failed).
pub enum Setup {
    /// Ready; the loop starts now. Carries the warnings of refused real-time requests and the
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
struct Ports {
    conn: Connection,
    commands: connect::Writer<Command>,
    measurements: connect::Reader<Measurement>,
    status: connect::Writer<Status>,
    notifier: connect::EventNotifier,
}

fn setup(names: &Names) -> Result<Ports> {
    let conn = Connection::new(names, "jservod").context("connecting to iceoryx2")?;
    let cmd_bb = conn.blackboard(&names.command(), Command::NONE)?;
    let meas_bb = conn.blackboard(&names.measurement(), Measurement::NONE)?;
    let commands = match conn.writer::<Command>(&cmd_bb, &names.command()) {
        Err(ConnectError::AlreadyWritten { .. }) => {
            return Err(anyhow!(
                "another jservod is already running for robot `{}` (stop it first, or use --robot)",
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
    // The factories may drop: entry handles and ports keep their services alive.
    Ok(Ports {
        conn,
        commands,
        measurements,
        status,
        notifier,
    })
}

/// A change an operator asked for, validated by the control server, applied by the loop at the
/// start of its next step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Change {
    /// New fixed target.
    Goto(Vector3<f64>),
    /// Follow a path from now.
    Track(Trajectory),
    /// Stay where the tip is.
    Hold,
    /// New proportional gains.
    Gains(Vector3<f64>),
    /// Another estimator, starting from the current estimate.
    Estimator(EstimatorKind),
    /// The estimator restarted from the nominal Jacobian at the current pose.
    ResetEstimator,
    /// Feed-forward on or off.
    Feedforward(bool),
}

/// A change with the id its acknowledgement carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlMsg {
    /// Request id.
    pub id: u64,
    /// What to change.
    pub change: Change,
}

/// The loop applied change `id` at `step`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    /// Request id.
    pub id: u64,
    /// Step at which it took effect.
    pub step: u64,
}

/// One step's timing, streamed to the control server for `jservo stats` (ns; `u64::MAX` =
/// no value this step).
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
pub struct Channels {
    /// Events to log.
    pub events: rtrb::Producer<Event>,
    /// Changes from the control server.
    pub controls: rtrb::Consumer<ControlMsg>,
    /// Acknowledgements to the control server.
    pub acks: rtrb::Producer<Ack>,
    /// Timing samples to the control server.
    pub samples: rtrb::Producer<Sample>,
}

/// Runs the control loop on the calling thread until `stop` is set.
pub fn run(
    mut cfg: LoopConfig,
    stop: Arc<AtomicBool>,
    live: Arc<Live>,
    mut ch: Channels,
    ready: Sender<Setup>,
) -> Option<Report> {
    let mut ports = match setup(&cfg.names) {
        Ok(parts) => parts,
        Err(e) => {
            let _ = ready.send(Setup::Failed(format!("{e:#}")));
            return None;
        }
    };
    let warnings = rt::setup_current_thread(&cfg.rt);
    let mut timing = Timing::new();
    let _ = ready.send(Setup::Ready {
        warnings,
        cleaned: ports.conn.cleaned_dead_nodes,
    });
    let events = &mut ch.events;

    let period = cfg.period_ns;
    let ts = period as f64 * 1e-9;
    let mut counters = Counters::default();
    let mut state = State::WaitingForPlant;
    let epoch = ports.commands.epoch();
    let first = ports.measurements.rescan();
    let mut last_meas = (first.epoch, first.seq);
    let mut last_tip: Option<Vector3<f64>> = None;
    let mut misses: u32 = 0;
    let mut cmd_seq = 0u64;
    let mut sent = [(0u64, 0u64); SENT_RING];
    let mut rtt_seq = 0u64;
    let mut omega = SVector::<f64, YOUBOT_DOF>::zeros();
    let mut tip = Vector3::zeros();
    let mut target = Vector3::zeros();
    let mut goal = cfg.goal;
    let mut track_start_ns = 0u64;
    let mut connected_ns = 0u64;
    let mut goal_err = (0.0f64, 0u64);
    let mut last_q = SVector::<f64, YOUBOT_DOF>::zeros();
    let started_ns = monotonic_ns();
    let mut plant_watchdog = false;
    let mut armed = false;
    let mut resets_seen = 0u64;
    let mut reconnect_allocs = (0u64, 0u64);

    let mut deadline = monotonic_ns() + period;
    let mut prev_wake = 0u64;
    while !stop.load(Ordering::Relaxed) {
        if cfg.spin_ns == 0 {
            rt::sleep_until(deadline);
        } else {
            // Sleep to a margin before the deadline, then spin the rest: bounded by the margin,
            // so SCHED_FIFO throttling never bites.
            rt::sleep_until(deadline.saturating_sub(cfg.spin_ns));
            while monotonic_ns() < deadline {
                std::hint::spin_loop();
            }
        }
        let wake = monotonic_ns();
        let period_sample = if prev_wake != 0 {
            wake - prev_wake
        } else {
            u64::MAX
        };
        prev_wake = wake;
        let step = counters.steps;
        let state_at_wake = state;
        let allocs_at_wake = alloc_count::counts();
        let mut rtt_sample = u64::MAX;

        // 0. Operators' changes, validated by the control server.
        while let Ok(msg) = ch.controls.pop() {
            match msg.change {
                Change::Goto(p) => goal = Goal::Point(p),
                Change::Track(tr) => goal = Goal::Track(tr),
                Change::Hold => {
                    goal = if state == State::WaitingForPlant {
                        Goal::HoldStart
                    } else {
                        Goal::Point(tip)
                    }
                }
                Change::Gains(kp) => {
                    let mut c = *cfg.servo.controller();
                    c.kp = kp;
                    cfg.servo.set_controller(c);
                }
                Change::Estimator(kind) => cfg.servo.switch_estimator(kind),
                Change::ResetEstimator => {
                    cfg.servo.restart_estimator(cfg.nominal.jacobian(&last_q))
                }
                Change::Feedforward(on) => {
                    let mut c = *cfg.servo.controller();
                    c.feedforward = on;
                    cfg.servo.set_controller(c);
                }
            }
            if matches!(
                msg.change,
                Change::Goto(_) | Change::Track(_) | Change::Hold
            ) {
                track_start_ns = wake;
                goal_err = (0.0, 0);
            }
            let _ = ch.acks.push(Ack { id: msg.id, step });
        }

        // 1. The newest measurement, if it is new and believable.
        let is_new = |m: &Measurement| m.seq != 0 && (m.epoch, m.seq) != last_meas;
        let mut m = ports.measurements.get();
        if !is_new(&m) {
            // Nothing new in the slot we follow: a restarted plant writes another one.
            m = ports.measurements.rescan();
        }
        let mut fresh = None;
        if is_new(&m) {
            let ours = m.cmd_epoch == epoch;
            let why = if !m.is_finite() {
                Some(Rejection::NotFinite)
            } else if ours && m.cmd_seq > cmd_seq {
                Some(Rejection::FutureCommand)
            } else {
                let t = Vector3::from(m.tip);
                let allowed = MAX_TIP_SPEED * ts * (1 + misses) as f64;
                match last_tip {
                    Some(prev) if (t - prev).norm() > allowed => Some(Rejection::Jump),
                    _ => None,
                }
            };
            match why {
                Some(why) => {
                    counters.rejected += 1;
                    let _ = events.push(Event::Rejected { step, why });
                    last_meas = (m.epoch, m.seq);
                }
                None => fresh = Some(m),
            }
        }

        // 2. Estimate and control, or hold.
        let got_measurement = fresh.is_some();
        let mut run_mode = mode::HOLD;
        match fresh {
            Some(m) => {
                // The executed rates pair with the tip change only for consecutive measurements
                // that answer this daemon's commands.
                let gap =
                    (m.epoch, m.seq) != (last_meas.0, last_meas.1 + 1) || m.cmd_epoch != epoch;
                last_meas = (m.epoch, m.seq);
                tip = Vector3::from(m.tip);
                let q = SVector::<f64, YOUBOT_DOF>::from_column_slice(&m.q);
                last_q = q;
                let watchdog = m.flags & flags::WATCHDOG != 0;
                if watchdog && !plant_watchdog {
                    let _ = events.push(Event::PlantWatchdog { step });
                }
                plant_watchdog = watchdog;
                if m.cmd_epoch == epoch && m.cmd_seq > rtt_seq {
                    let (seq, t) = sent[(m.cmd_seq % SENT_RING as u64) as usize];
                    if seq == m.cmd_seq {
                        rtt_sample = m.time_ns.saturating_sub(t);
                    }
                    rtt_seq = m.cmd_seq;
                }
                match state {
                    State::WaitingForPlant => {
                        cfg.servo.start_estimator(cfg.nominal.jacobian(&q));
                        if goal == Goal::HoldStart {
                            goal = Goal::Point(tip);
                        }
                        track_start_ns = wake;
                        connected_ns = wake;
                        let _ = events.push(Event::PlantConnected { step, tip: m.tip });
                    }
                    State::PlantLost => {
                        cfg.servo.forget_motion();
                        let _ = events.push(Event::PlantBack { step });
                    }
                    State::Running if gap => cfg.servo.forget_motion(),
                    State::Running => {}
                }
                state = State::Running;
                misses = 0;
                last_tip = Some(tip);
                let setpoint = match goal {
                    Goal::Point(p) => jservo_daemon::trajectory::Setpoint {
                        position: p,
                        velocity: Vector3::zeros(),
                    },
                    Goal::Track(tr) => tr.sample((wake - track_start_ns) as f64 * 1e-9),
                    Goal::HoldStart => unreachable!("replaced at connection"),
                };
                target = setpoint.position;
                if wake - connected_ns >= 1_000_000_000 {
                    let e = (target - tip).norm_squared();
                    counters.err_sq_after_1s += e;
                    counters.n_after_1s += 1;
                }
                if wake - track_start_ns >= 1_000_000_000 {
                    goal_err.0 += (target - tip).norm_squared();
                    goal_err.1 += 1;
                }
                let out = cfg.servo.step(
                    &ServoInput {
                        tip,
                        q,
                        executed: SVector::from_column_slice(&m.executed),
                        target: setpoint.position,
                        target_velocity: setpoint.velocity,
                    },
                    ts,
                );
                if out.outcome == jservo_daemon::estimator::Outcome::Updated {
                    counters.updates += 1;
                }
                let resets = cfg.servo.resets();
                if resets != resets_seen {
                    resets_seen = resets;
                    counters.resets = resets;
                    let _ = events.push(Event::EstimatorReset { total: resets });
                }
                omega = out.control.omega;
                run_mode = if out.control.held {
                    mode::HOLD
                } else {
                    mode::RUN
                };
            }
            None => {
                if state == State::Running {
                    counters.misses += 1;
                    misses += 1;
                    if misses >= cfg.lost_after {
                        state = State::PlantLost;
                        // A plant that comes back may start anywhere: no jump check then.
                        last_tip = None;
                        counters.losses += 1;
                        let _ = events.push(Event::PlantLost { step });
                    } else {
                        // Hold the last safe command for a few steps.
                        run_mode = mode::RUN;
                    }
                }
                if run_mode == mode::HOLD {
                    omega = SVector::zeros();
                }
            }
        }

        // 3. The command.
        cmd_seq += 1;
        let now = monotonic_ns();
        let mut rates = [0.0; YOUBOT_DOF];
        rates.copy_from_slice(omega.as_slice());
        ports
            .commands
            .update_with_copy(Command::new(cmd_seq, now, period, run_mode, rates));
        // Compute time ends with the command written; the wake-up syscall is not computation.
        let compute = monotonic_ns() - wake;
        connect::notify(&ports.notifier);
        // Statistics after the command is out: the histograms' large count arrays cost cache
        // misses that do not belong in the step.
        timing.wake.saturating_record(wake.saturating_sub(deadline));
        if period_sample != u64::MAX {
            timing.period.saturating_record(period_sample);
        }
        if rtt_sample != u64::MAX {
            timing.round_trip.saturating_record(rtt_sample);
        }
        timing.compute.saturating_record(compute);
        sent[(cmd_seq % SENT_RING as u64) as usize] = (cmd_seq, now);
        let done = monotonic_ns();
        counters.steps += 1;
        live.steps.store(counters.steps, Ordering::Relaxed);
        live.error_bits
            .store((target - tip).norm().to_bits(), Ordering::Relaxed);
        live.state.store(state as u8, Ordering::Relaxed);
        let _ = ch.samples.push(Sample {
            wake: wake.saturating_sub(deadline),
            compute,
            round_trip: rtt_sample,
            period: period_sample,
        });
        let diag = cfg.servo.estimator().diagnostics();
        let ctl = cfg.servo.controller();
        let mut st = Status::NONE;
        st.steps = counters.steps;
        st.time_ns = done;
        st.started_ns = started_ns;
        st.state = state as u32;
        st.estimator = EstimatorKind::ALL
            .iter()
            .position(|k| *k == cfg.servo.estimator().kind())
            .unwrap_or(0) as u32;
        st.goal = match goal {
            Goal::HoldStart => goal::NONE,
            Goal::Point(_) => goal::POINT,
            Goal::Track(Trajectory::Paper { .. }) => goal::PAPER,
            Goal::Track(_) => goal::CIRCLE,
        };
        st.feedforward = u32::from(ctl.feedforward);
        st.rate_hz = 1e9 / period as f64;
        st.tip = [tip.x, tip.y, tip.z];
        st.target = [target.x, target.y, target.z];
        st.error_m = (target - tip).norm();
        st.rms_error_since_goal_m = if goal_err.1 > 0 {
            (goal_err.0 / goal_err.1 as f64).sqrt()
        } else {
            0.0
        };
        st.goal_age_s = wake.saturating_sub(track_start_ns) as f64 * 1e-9;
        st.kp = [ctl.kp.x, ctl.kp.y, ctl.kp.z];
        st.lambda = diag.lambda;
        st.trace_p = diag.trace_p;
        st.innovation_norm = diag.innovation.norm();
        st.resets = cfg.servo.resets();
        st.updates = counters.updates;
        st.overruns = counters.overruns;
        st.misses = counters.misses;
        st.rejected = counters.rejected;
        st.losses = counters.losses;
        ports.status.update_with_copy(st);

        if armed && (state_at_wake != State::Running || state != State::Running || !got_measurement)
        {
            // Losing and regaining a plant costs iceoryx2 allocations (its notifier drops a dead
            // listener's connection, and its first notification to a new listener allocates):
            // book steps without a plant's answer apart from the steady state.
            let now = alloc_count::counts();
            reconnect_allocs.0 += now.0 - allocs_at_wake.0;
            reconnect_allocs.1 += now.1 - allocs_at_wake.1;
        }
        if !armed && counters.steps >= WARMUP_STEPS && state == State::Running {
            armed = true;
            alloc_count::arm(true);
            let _ = events.push(Event::Armed { step });
        }

        // 4. The next deadline: fixed period; after an overrun, the next one still ahead.
        let (next, overran) = rt::next_deadline(deadline, period, done);
        deadline = next;
        counters.overruns += u64::from(overran);
    }
    alloc_count::arm(false);
    let allocations = armed.then(|| {
        let (a, f) = alloc_count::counts();
        (a - reconnect_allocs.0, f - reconnect_allocs.1)
    });

    // Stop the robot before leaving.
    cmd_seq += 1;
    let hold = Command::new(
        cmd_seq,
        monotonic_ns(),
        period,
        mode::HOLD,
        [0.0; YOUBOT_DOF],
    );
    ports.commands.update_with_copy(hold);
    connect::notify(&ports.notifier);
    Some(Report {
        timing,
        counters,
        state,
        tip,
        target,
        allocations,
        reconnect_allocations: reconnect_allocs,
    })
}
