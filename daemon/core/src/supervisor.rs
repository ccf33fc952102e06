//! The control loop's rules as a pure state machine: [`Supervisor::step`] takes the time, the
//! plant's newest reading and the operators' pending changes, and returns the joint-rate command;
//! what happened is told through an event callback and [`Supervisor::status`].
//!
//! Every rule of the real-time loop lives here, so that it can be driven on a fake clock by unit
//! tests: measurement validation (non-finite, jumps, answers to commands never sent), pairing
//! the executed rates only with consecutive readings, holding the last command for a few missed
//! steps and then zero rates (`plant-lost`), recovery when readings return, acknowledgements of
//! changes with the step they took effect at, overrun accounting and the next deadline. The
//! daemon's control thread (`jservod`'s `rt.rs`) keeps only what touches the OS: sleeping to
//! [`Supervisor::deadline`], reading and writing shared memory, timing statistics.
//!
//! Nothing here allocates after [`Supervisor::new`].

use std::sync::Arc;

use jservo_model::Kinematics;
use nalgebra::{SVector, Vector3};

use crate::estimator::{EstimatorKind, Outcome};
use crate::metrics::GoalStats;
use crate::pacing::next_deadline;
use crate::servo::{Servo, ServoInput};
use crate::trajectory::{Setpoint, Trajectory};

crate::named_enum! {
    /// The loop's states.
    pub enum LoopState: "loop state" {
        /// No reading from a plant yet.
        WaitingForPlant = 0 => "waiting-for-plant",
        /// Readings arrive; the controller drives the robot.
        Running = 1 => "running",
        /// Readings stopped for `lost_after` steps: zero rates are commanded.
        PlantLost = 2 => "plant-lost",
    }
}

crate::named_enum! {
    /// What a command asks of the plant.
    pub enum Mode: "command mode" {
        /// Zero rates: the plant must not move.
        Hold = 0 => "hold",
        /// Apply the rates.
        Run = 1 => "run",
    }
}

crate::named_enum! {
    /// What kind of goal the tip has.
    pub enum GoalKind: "goal" {
        /// Stay where the first reading finds the tip.
        HoldStart = 0 => "hold-start",
        /// A fixed point.
        Point = 1 => "point",
        /// The paper's tracking path.
        Paper = 2 => "paper",
        /// A circle.
        Circle = 3 => "circle",
    }
}

/// What the tip should do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// Stay where the first reading finds it.
    HoldStart,
    /// Go to a point and stay.
    Point(Vector3<f64>),
    /// Follow a path, from the step the goal was set (or the plant first answered).
    Track(Trajectory),
}

impl Goal {
    /// The goal's kind, as reported.
    pub fn kind(&self) -> GoalKind {
        match self {
            Goal::HoldStart => GoalKind::HoldStart,
            Goal::Point(_) => GoalKind::Point,
            Goal::Track(Trajectory::Paper { .. }) => GoalKind::Paper,
            Goal::Track(Trajectory::Circle { .. }) => GoalKind::Circle,
            Goal::Track(Trajectory::Point(_)) => GoalKind::Point,
        }
    }
}

/// One reading of the plant, as the wire carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading<const N: usize> {
    /// The writing plant's epoch (a restarted plant has a newer one).
    pub epoch: u64,
    /// Increases by one per reading; a gap means one was missed.
    pub seq: u64,
    /// Epoch of the daemon whose command this answers.
    pub cmd_epoch: u64,
    /// The command this answers.
    pub cmd_seq: u64,
    /// Measured tip, in the measurement frame.
    pub tip: [f64; 3],
    /// Joint positions.
    pub q: [f64; N],
    /// Joint rates executed since the previous reading.
    pub executed: [f64; N],
    /// The plant's watchdog stopped the robot.
    pub watchdog: bool,
}

impl<const N: usize> Reading<N> {
    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.tip
            .iter()
            .chain(&self.q)
            .chain(&self.executed)
            .all(|v| v.is_finite())
    }
}

/// Why a reading was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// NaN or infinite numbers.
    NotFinite,
    /// The tip moved faster than the configured tip speed limit.
    Jump,
    /// It claims to answer a command that was never sent.
    FutureCommand,
}

/// A change an operator asked for (validated before it gets here).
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

/// What happened in a step (handed to the caller's callback; `Copy`, no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The first reading arrived.
    PlantConnected {
        /// Step index.
        step: u64,
        /// The tip then.
        tip: [f64; 3],
    },
    /// Readings stopped for `lost_after` steps; zero rates commanded from this step.
    PlantLost {
        /// Step index.
        step: u64,
    },
    /// Readings are back after a loss.
    PlantBack {
        /// Step index.
        step: u64,
    },
    /// A reading was refused (and counted as a miss).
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
    /// The estimator was reset (runaway state, or on request).
    EstimatorReset {
        /// Resets so far.
        total: u64,
    },
    /// Change `id` took effect at `step`.
    Applied {
        /// Request id.
        id: u64,
        /// Step index.
        step: u64,
    },
}

/// Settings of the loop's rules.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorConfig {
    /// Control period, ns.
    pub period_ns: u64,
    /// Consecutive misses before `plant-lost`.
    pub lost_after: u32,
    /// Fastest tip speed a reading may imply, m/s.
    pub max_tip_speed: f64,
    /// Steady-state statistics start this long after a goal is set, s.
    pub settle_s: f64,
}

/// Counters of the run.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Counters {
    /// Steps executed.
    pub steps: u64,
    /// Steps that ended after the next deadline (the loop re-synchronised).
    pub overruns: u64,
    /// Steps without a fresh, valid reading while a plant was connected.
    pub misses: u64,
    /// Readings refused (also counted in `misses`).
    pub rejected: u64,
    /// Estimator updates applied.
    pub updates: u64,
    /// Estimator resets.
    pub resets: u64,
    /// Times the plant was declared lost.
    pub losses: u64,
}

/// The joint-rate command of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command<const N: usize> {
    /// Increases by one per command, from 1.
    pub seq: u64,
    /// Run or hold.
    pub mode: Mode,
    /// Joint rates (zero when holding).
    pub omega: [f64; N],
}

/// What a step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput<const N: usize> {
    /// The command to send now.
    pub command: Command<N>,
    /// A fresh, valid reading was used in this step.
    pub fresh: bool,
}

/// Everything an operator or a log wants to know, as of the last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopStatus<const N: usize> {
    /// Counters.
    pub counters: Counters,
    /// Time the loop started, ns (the caller's clock).
    pub started_ns: u64,
    /// Time of the last step, ns.
    pub now_ns: u64,
    /// Control period, ns.
    pub period_ns: u64,
    /// State.
    pub state: LoopState,
    /// Estimator in use.
    pub estimator: EstimatorKind,
    /// Kind of goal.
    pub goal: GoalKind,
    /// Feed-forward on.
    pub feedforward: bool,
    /// Proportional gains, 1/s.
    pub kp: [f64; 3],
    /// Last measured tip.
    pub tip: [f64; 3],
    /// Current target.
    pub target: [f64; 3],
    /// ‖target − tip‖ now, m.
    pub error_m: f64,
    /// RMS error from `settle_s` after the goal was set to now, m (None before).
    pub steady_rms_error_m: Option<f64>,
    /// Start of the steady-state window, seconds after the goal was set.
    pub settle_s: f64,
    /// Seconds since the goal was set.
    pub goal_age_s: f64,
    /// Last measured joint positions.
    pub q: [f64; N],
    /// Joint rates the plant last reports having executed.
    pub qdot: [f64; N],
    /// Fading factor λ.
    pub lambda: f64,
    /// Trace of P.
    pub trace_p: f64,
    /// ‖innovation‖, m/s.
    pub innovation_norm: f64,
    /// The plant's watchdog has stopped the robot.
    pub plant_watchdog: bool,
}

/// The control loop's state machine. See the module documentation.
pub struct Supervisor<const N: usize> {
    cfg: SupervisorConfig,
    ts: f64,
    servo: Servo<N>,
    nominal: Arc<dyn Kinematics<N>>,
    /// This daemon's command epoch: readings answering it are ours.
    epoch: u64,
    state: LoopState,
    goal: Goal,
    counters: Counters,
    deadline: u64,
    started_ns: u64,
    now_ns: u64,
    /// (epoch, seq) of the last reading consumed (used or refused).
    last_reading: (u64, u64),
    last_tip: Option<Vector3<f64>>,
    misses: u32,
    cmd_seq: u64,
    omega: SVector<f64, N>,
    tip: Vector3<f64>,
    target: Vector3<f64>,
    q: [f64; N],
    qdot: [f64; N],
    goal_start_ns: u64,
    stats: GoalStats,
    plant_watchdog: bool,
    resets_seen: u64,
}

impl<const N: usize> Supervisor<N> {
    /// A loop that starts at `start_ns` (its first deadline one period later), commands with
    /// `epoch`, and pursues `goal` once a plant answers. `servo`'s estimator is restarted from
    /// the nominal Jacobian at the first measured pose.
    pub fn new(
        cfg: SupervisorConfig,
        servo: Servo<N>,
        nominal: Arc<dyn Kinematics<N>>,
        goal: Goal,
        epoch: u64,
        start_ns: u64,
    ) -> Supervisor<N> {
        Supervisor {
            cfg,
            ts: cfg.period_ns as f64 * 1e-9,
            servo,
            nominal,
            epoch,
            state: LoopState::WaitingForPlant,
            goal,
            counters: Counters::default(),
            deadline: start_ns + cfg.period_ns,
            started_ns: start_ns,
            now_ns: start_ns,
            last_reading: (0, 0),
            last_tip: None,
            misses: 0,
            cmd_seq: 0,
            omega: SVector::zeros(),
            tip: Vector3::zeros(),
            target: Vector3::zeros(),
            q: [0.0; N],
            qdot: [0.0; N],
            goal_start_ns: start_ns,
            stats: GoalStats::new(cfg.settle_s),
            plant_watchdog: false,
            resets_seen: 0,
        }
    }

    /// When the next step is due, ns.
    pub fn deadline(&self) -> u64 {
        self.deadline
    }

    /// The state now.
    pub fn state(&self) -> LoopState {
        self.state
    }

    /// The counters now.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The servo (estimator and controller).
    pub fn servo(&self) -> &Servo<N> {
        &self.servo
    }

    /// The goal now.
    pub fn goal(&self) -> &Goal {
        &self.goal
    }

    /// Whether `r` is a reading the loop has not consumed yet (the edge asks before it looks
    /// elsewhere for a restarted plant's readings).
    pub fn is_new(&self, r: &Reading<N>) -> bool {
        r.seq != 0 && (r.epoch, r.seq) != self.last_reading
    }

    fn apply(&mut self, change: Change) {
        let mut ctl = *self.servo.controller();
        match change {
            Change::Goto(p) => self.goal = Goal::Point(p),
            Change::Track(tr) => self.goal = Goal::Track(tr),
            Change::Hold => {
                self.goal = if self.state == LoopState::WaitingForPlant {
                    Goal::HoldStart
                } else {
                    Goal::Point(self.tip)
                }
            }
            Change::Gains(kp) => {
                ctl.kp = kp;
                self.servo.set_controller(ctl);
            }
            Change::Feedforward(on) => {
                ctl.feedforward = on;
                self.servo.set_controller(ctl);
            }
            Change::Estimator(kind) => self.servo.switch_estimator(kind),
            Change::ResetEstimator => {
                let q = SVector::<f64, N>::from_column_slice(&self.q);
                self.servo.restart_estimator(self.nominal.jacobian(&q));
            }
        }
        if matches!(change, Change::Goto(_) | Change::Track(_) | Change::Hold) {
            self.goal_start_ns = self.now_ns;
            self.stats.reset();
        }
    }

    fn validate(&self, r: &Reading<N>) -> Option<Rejection> {
        if !r.is_finite() {
            return Some(Rejection::NotFinite);
        }
        if r.cmd_epoch == self.epoch && r.cmd_seq > self.cmd_seq {
            return Some(Rejection::FutureCommand);
        }
        let allowed = self.cfg.max_tip_speed * self.ts * f64::from(1 + self.misses);
        match self.last_tip {
            Some(prev) if (Vector3::from(r.tip) - prev).norm() > allowed => Some(Rejection::Jump),
            _ => None,
        }
    }

    fn setpoint(&self, now: u64) -> Setpoint {
        match self.goal {
            Goal::Point(p) => Setpoint {
                position: p,
                velocity: Vector3::zeros(),
            },
            Goal::Track(tr) => tr.sample(now.saturating_sub(self.goal_start_ns) as f64 * 1e-9),
            // Replaced by the tip at the first reading; never sampled before it.
            Goal::HoldStart => Setpoint {
                position: self.tip,
                velocity: Vector3::zeros(),
            },
        }
    }

    /// One control step at time `now` (ns, the caller's clock): applies `changes`, consumes
    /// `reading` if it is new, and returns the command to send. Events go to `events`.
    pub fn step(
        &mut self,
        now: u64,
        reading: Option<&Reading<N>>,
        changes: impl IntoIterator<Item = ControlMsg>,
        mut events: impl FnMut(Event),
    ) -> StepOutput<N> {
        self.now_ns = now;
        let step = self.counters.steps;

        // 0. Operators' changes, in the order they came.
        for msg in changes {
            self.apply(msg.change);
            events(Event::Applied { id: msg.id, step });
        }

        // 1. The reading, if it is new and believable.
        let mut fresh = None;
        if let Some(r) = reading.filter(|r| self.is_new(r)) {
            match self.validate(r) {
                Some(why) => {
                    self.counters.rejected += 1;
                    self.last_reading = (r.epoch, r.seq);
                    events(Event::Rejected { step, why });
                }
                None => fresh = Some(r),
            }
        }

        // 2. Estimate and control, or hold.
        let mut mode = Mode::Hold;
        match fresh {
            Some(r) => {
                mode = self.run(now, step, r, &mut events);
            }
            None => {
                if self.state == LoopState::Running {
                    self.counters.misses += 1;
                    self.misses += 1;
                    if self.misses >= self.cfg.lost_after {
                        self.state = LoopState::PlantLost;
                        // A plant that comes back may start anywhere: no jump check then.
                        self.last_tip = None;
                        self.counters.losses += 1;
                        events(Event::PlantLost { step });
                    } else {
                        // Hold the last safe command for a few steps.
                        mode = Mode::Run;
                    }
                }
                if mode == Mode::Hold {
                    self.omega = SVector::zeros();
                }
            }
        }

        // 3. The command.
        self.cmd_seq += 1;
        self.counters.steps += 1;
        let mut omega = [0.0; N];
        omega.copy_from_slice(self.omega.as_slice());
        StepOutput {
            command: Command {
                seq: self.cmd_seq,
                mode,
                omega,
            },
            fresh: fresh.is_some(),
        }
    }

    /// Estimate and control with a fresh reading; returns the command mode.
    fn run(&mut self, now: u64, step: u64, r: &Reading<N>, events: &mut impl FnMut(Event)) -> Mode {
        // The executed rates pair with the tip change only for consecutive readings that
        // answer this daemon's commands.
        let gap = (r.epoch, r.seq) != (self.last_reading.0, self.last_reading.1 + 1)
            || r.cmd_epoch != self.epoch;
        self.last_reading = (r.epoch, r.seq);
        self.tip = Vector3::from(r.tip);
        self.q = r.q;
        self.qdot = r.executed;
        let q = SVector::<f64, N>::from_column_slice(&r.q);
        if r.watchdog && !self.plant_watchdog {
            events(Event::PlantWatchdog { step });
        }
        self.plant_watchdog = r.watchdog;
        match self.state {
            LoopState::WaitingForPlant => {
                self.servo.start_estimator(self.nominal.jacobian(&q));
                if self.goal == Goal::HoldStart {
                    self.goal = Goal::Point(self.tip);
                }
                self.goal_start_ns = now;
                self.stats.reset();
                events(Event::PlantConnected { step, tip: r.tip });
            }
            LoopState::PlantLost => {
                self.servo.forget_motion();
                events(Event::PlantBack { step });
            }
            LoopState::Running if gap => self.servo.forget_motion(),
            LoopState::Running => {}
        }
        self.state = LoopState::Running;
        self.misses = 0;
        self.last_tip = Some(self.tip);
        let sp = self.setpoint(now);
        self.target = sp.position;
        let age = now.saturating_sub(self.goal_start_ns) as f64 * 1e-9;
        self.stats.add(age, (self.target - self.tip).norm());
        let out = self.servo.step(
            &ServoInput {
                tip: self.tip,
                q,
                executed: SVector::from_column_slice(&r.executed),
                target: sp.position,
                target_velocity: sp.velocity,
            },
            self.ts,
        );
        if out.outcome == Outcome::Updated {
            self.counters.updates += 1;
        }
        let resets = self.servo.resets();
        if resets != self.resets_seen {
            self.resets_seen = resets;
            self.counters.resets = resets;
            events(Event::EstimatorReset { total: resets });
        }
        self.omega = out.control.omega;
        if out.control.held {
            Mode::Hold
        } else {
            Mode::Run
        }
    }

    /// Ends the step that finished at `done` (ns): counts an overrun and moves the deadline to
    /// the next one still ahead. Returns whether the step overran.
    pub fn finish(&mut self, done: u64) -> bool {
        let (next, overran) = next_deadline(self.deadline, self.cfg.period_ns, done);
        self.deadline = next;
        self.counters.overruns += u64::from(overran);
        overran
    }

    /// The command that stops the robot when the loop ends (zero rates, the next sequence
    /// number).
    pub fn final_hold(&mut self) -> Command<N> {
        self.cmd_seq += 1;
        self.omega = SVector::zeros();
        Command {
            seq: self.cmd_seq,
            mode: Mode::Hold,
            omega: [0.0; N],
        }
    }

    /// Everything reportable, as of the last step.
    pub fn status(&self) -> LoopStatus<N> {
        let diag = self.servo.estimator().diagnostics();
        let ctl = self.servo.controller();
        LoopStatus {
            counters: self.counters,
            started_ns: self.started_ns,
            now_ns: self.now_ns,
            period_ns: self.cfg.period_ns,
            state: self.state,
            estimator: self.servo.estimator().kind(),
            goal: self.goal.kind(),
            feedforward: ctl.feedforward,
            kp: [ctl.kp.x, ctl.kp.y, ctl.kp.z],
            tip: self.tip.into(),
            target: self.target.into(),
            error_m: (self.target - self.tip).norm(),
            steady_rms_error_m: self.stats.steady_rms(),
            settle_s: self.stats.settle_s(),
            goal_age_s: self.now_ns.saturating_sub(self.goal_start_ns) as f64 * 1e-9,
            q: self.q,
            qdot: self.qdot,
            lambda: diag.lambda,
            trace_p: diag.trace_p,
            innovation_norm: diag.innovation.norm(),
            plant_watchdog: self.plant_watchdog,
        }
    }
}

#[cfg(test)]
mod tests;
