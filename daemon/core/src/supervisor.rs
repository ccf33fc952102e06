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
//! The supervisor is generic over the task's rows `M` like the servo ([`crate::task`]): with
//! `M = 6` it also charts the frames' orientations (from the first one's), keeps a target
//! orientation that every goal shares (the first frame's until an operator sets one, and the
//! tip's on a hold), and reports the orientation error. Goals, paths and the steady-state
//! statistics stay positional.
//!
//! Nothing here allocates after [`Supervisor::new`].

use std::sync::Arc;

use jservo_model::so3::{self, Chart};
use jservo_model::Kinematics;
use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

use crate::claims::Claims;
use crate::estimator::{EstimatorKind, FilterChange, Outcome};
use crate::excitation::Excitation;
use crate::faults::{Debounce, Fault, FaultKind, History, StepState, ROBOT_FAULT_LEN};
use crate::health::{Health, HealthMonitor};
use crate::metrics::GoalStats;
use crate::pacing::next_deadline;
use crate::progress::{Cause, Progress, ProgressMonitor, StepView};
use crate::servo::{Servo, ServoInput, TipFrame};
use crate::singularity::Singularity;
use crate::task::{self, Task};
use crate::trajectory::{OrientationPath, Setpoint, Trajectory};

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
        /// Setpoints streamed by a client (`jservo stream`).
        Stream = 4 => "stream",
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
    /// Follow setpoints a client streams: the latest one, its velocity fed forward, received
    /// at `at_ns`; silent for longer than the stream timeout, the loop holds where the tip is.
    Stream {
        /// Setpoint, m.
        position: Vector3<f64>,
        /// Its velocity, m/s (zero if the stream gives none).
        velocity: Vector3<f64>,
        /// When it arrived, ns.
        at_ns: u64,
    },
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
            Goal::Stream { .. } => GoalKind::Stream,
        }
    }
}

/// One reading of the plant, as the wire carries it. Times are on the loop's clock
/// (CLOCK_MONOTONIC, ns, for daemon and plant alike).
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
    /// When the plant read its encoders, ns.
    pub time_ns: u64,
    /// Joint positions from the encoders.
    pub q: [f64; N],
    /// Joint rates executed since the previous reading (encoder differences).
    pub executed: [f64; N],
    /// The sensor's newest tip frame, in the measurement frame.
    pub tip: [f64; 3],
    /// When that frame was captured, ns.
    pub tip_time_ns: u64,
    /// Its number, from 1; 0: no frame yet.
    pub tip_seq: u64,
    /// The frame's orientation of the tip, as a quaternion `[x, y, z, w]`, where the sensor
    /// measures one (the pose task needs it).
    pub tip_orientation: Option<[f64; 4]>,
    /// The plant's watchdog stopped the robot.
    pub watchdog: bool,
    /// The plant says it is leaving (a clean exit): its last reading.
    pub leaving: bool,
    /// A hardware link's share of cycles commanded in time (NaN: no such link).
    pub link_success_rate: f64,
    /// The robot's cycles the link lost so far.
    pub link_lost: u64,
    /// Faults the robot itself raised so far (a new one has a higher count).
    pub robot_faults: u64,
    /// The newest one's name, UTF-8, NUL-padded.
    pub robot_fault: [u8; ROBOT_FAULT_LEN],
    /// The plant's joint count (a reading from a plant of another robot is refused).
    pub joints: u32,
}

impl<const N: usize> Reading<N> {
    /// Whether every number is finite (the tip only once there is a frame; the orientation
    /// is the pose task's to check, [`Supervisor`] does).
    pub fn is_finite(&self) -> bool {
        let tip_ok = self.tip_seq == 0 || self.tip.as_slice().iter().all(|v| v.is_finite());
        tip_ok && self.q.iter().chain(&self.executed).all(|v| v.is_finite())
    }
}

/// The unit quaternion of `[x, y, z, w]` (normalised; None for a zero or non-finite one: a
/// NaN's norm fails the comparison).
pub fn quaternion(o: &[f64; 4]) -> Option<UnitQuaternion<f64>> {
    let q = nalgebra::Quaternion::new(o[3], o[0], o[1], o[2]);
    let n = q.norm();
    (n.is_finite() && n > 1e-6).then(|| UnitQuaternion::from_quaternion(q))
}

/// `[x, y, z, w]` of a unit quaternion.
pub fn xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

/// `a − b` in seconds, for nanosecond stamps either way round: the same number as through
/// i128 (each direction's difference is exact in u64 and rounded once), without the slow
/// 128-bit conversion.
fn signed_secs(a: u64, b: u64) -> f64 {
    if a >= b {
        (a - b) as f64 * 1e-9
    } else {
        -((b - a) as f64) * 1e-9
    }
}

/// Why a reading was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// NaN or infinite numbers.
    NotFinite,
    /// The tip frame moved faster than the configured tip speed limit since the previous
    /// frame (the frame alone is refused; the joints' reading is used).
    Jump,
    /// It claims to answer a command that was never sent.
    FutureCommand,
    /// It comes from a plant with another joint count than the loop's (said once per plant
    /// epoch; its later readings are refused silently).
    JointCount {
        /// The plant's joint count.
        plant: u32,
        /// The loop's.
        daemon: u32,
    },
    /// The loop steers the tip's pose and the reading's frame has no orientation (said once
    /// per plant epoch, like [`Rejection::JointCount`]).
    NoOrientation,
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejection::NotFinite => f.write_str("NotFinite: NaN or infinite numbers"),
            Rejection::Jump => f.write_str("Jump: the tip moved faster than the speed limit"),
            Rejection::FutureCommand => {
                f.write_str("FutureCommand: it answers a command never sent")
            }
            Rejection::JointCount { plant, daemon } => write!(
                f,
                "JointCount: the plant has {plant} joints, this daemon controls {daemon}: its \
                 readings are refused (start a plant of the daemon's robot)"
            ),
            Rejection::NoOrientation => f.write_str(
                "NoOrientation: this daemon steers the tip's pose and the plant's sensor \
                 measures no orientation: its readings are refused (give the plant a robot \
                 model with orientations, or run the daemon with --task position)",
            ),
        }
    }
}

/// A change an operator asked for (validated before it gets here).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Change {
    /// New fixed target.
    Goto(Vector3<f64>),
    /// New fixed target and the orientation every goal keeps from now (the pose task; the
    /// position task ignores the orientation).
    GotoPose {
        /// Target position, m.
        position: Vector3<f64>,
        /// Target orientation, in the sensor's frame.
        orientation: UnitQuaternion<f64>,
    },
    /// Follow a path from now.
    Track(Trajectory),
    /// Follow a path from now with these gains and feed-forward (None: unchanged), all in the
    /// same step.
    TrackWith {
        /// The path.
        path: Trajectory,
        /// Proportional gains, 1/s.
        kp: Option<Vector3<f64>>,
        /// Feed-forward of the path's velocity.
        feedforward: Option<bool>,
    },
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
    /// One filter setting.
    Filter(FilterChange),
    /// A streamed setpoint and its velocity (the stream's first one starts a stream goal).
    Stream {
        /// Setpoint, m.
        position: Vector3<f64>,
        /// Its velocity, m/s.
        velocity: Vector3<f64>,
    },
    /// How the target orientation moves while a path is tracked (the pose task), from the
    /// path's start; not a goal of its own.
    Orientation(OrientationPath),
    /// E-stop: zero rates from this step on, latched until [`Change::Release`] (goals stay as
    /// they were but move nothing).
    Stop,
    /// End an e-stop: the goal becomes the tip where it is now, so nothing jumps on resume.
    Release,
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
        /// The tip then (None: the sensor has sent no frame yet).
        tip: Option<[f64; 3]>,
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
    /// A reading (or only its tip frame: `Jump`) was refused; a refused reading counts as a
    /// miss.
    Rejected {
        /// Step index.
        step: u64,
        /// Why.
        why: Rejection,
    },
    /// An operator's e-stop latched (zero rates from this step until release).
    EStop {
        /// Step index.
        step: u64,
    },
    /// The streamed setpoints stopped coming: the loop holds where the tip is.
    StreamTimeout {
        /// Step index.
        step: u64,
    },
    /// No tip frame captured for the sensor timeout: zero rates from this step until frames
    /// come again.
    SensorLost {
        /// Step index.
        step: u64,
    },
    /// Tip frames again after a [`Event::SensorLost`]: the goal goes on.
    SensorBack {
        /// Step index.
        step: u64,
    },
    /// The plant reports that its watchdog stopped the robot.
    PlantWatchdog {
        /// Step index.
        step: u64,
    },
    /// The robot itself stopped the motion, as its plant reports (a reflex, an error).
    RobotFault {
        /// Step index.
        step: u64,
        /// Its name, UTF-8, NUL-padded.
        name: [u8; ROBOT_FAULT_LEN],
    },
    /// The estimator was reset (runaway state, or on request).
    EstimatorReset {
        /// Resets so far.
        total: u64,
    },
    /// The goal stopped being reached (stalled or diverging, with its likely cause), or is
    /// being reached again (see [`crate::progress`]).
    Progress {
        /// Step index.
        step: u64,
        /// The progress now.
        progress: Progress,
        /// Its likely cause.
        cause: Cause,
    },
    /// The estimate's health changed (see [`crate::health`]).
    Health {
        /// Step index.
        step: u64,
        /// The new health.
        health: Health,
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
    /// Excite every joint for this long when the plant first answers, before the start-up
    /// goal's clock starts (0: none; see [`crate::excitation`]). Not for a hold-start goal:
    /// a loop asked for nothing does not move the robot.
    pub excite_s: f64,
    /// A streamed setpoint older than this ends the stream: the loop holds where the tip is,
    /// ns.
    pub stream_timeout_ns: u64,
    /// The newest tip frame captured longer ago than this, and the loop commands zero rates
    /// until frames come again (it would steer on its prediction alone), ns; 0: never.
    pub sensor_timeout_ns: u64,
    /// The posture task's gain on a point (`goto`, `hold`) and on a path or a stream, set at
    /// each change of goal (None: the controller's stays). A daemon started for a point that
    /// is then given a long path would otherwise let the redundant joints wander to their
    /// stops (the README's sequence did: a circle 35 mm off, then a reachable goto stalled
    /// with three joints on their limits).
    pub posture_gains: Option<(f64, f64)>,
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
    /// Readings refused (also counted in `misses`), and tip frames refused as jumps.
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
    /// The step ran with a plant from start to end: running before and after, a fresh
    /// reading, the plant not leaving. The daemon books the allocations of other steps apart
    /// (iceoryx2's notifier allocates when a plant's listener goes or comes), so the steady
    /// state is shown to allocate nothing.
    pub with_plant: bool,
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
    /// The tip now, as the loop believes it (the last frame carried forward with Ĵ).
    pub tip: [f64; 3],
    /// Current target.
    pub target: [f64; 3],
    /// ‖target − tip‖ now, m.
    pub error_m: f64,
    /// RMS error from `settle_s` after the goal was set to now, m (None before).
    pub steady_rms_error_m: Option<f64>,
    /// Start of the steady-state window, seconds after the goal was set.
    pub settle_s: f64,
    /// Seconds since the goal was set (negative while the start-up excitation runs).
    pub goal_age_s: f64,
    /// The step the current goal was set at (0: the start-up goal): a client that set a goal
    /// sees from it whether another has replaced it.
    pub goal_step: u64,
    /// The step an e-stop latched at (None: not stopped).
    pub stopped_step: Option<u64>,
    /// Which limit shaped the last command: the factor the joint rates were scaled by to stay
    /// within the drives' speed limits (1: none), and how many joints were left out at their
    /// braking distance from a position limit.
    pub rate_scale: f64,
    /// Joints out of the inverse at a position limit in the last command.
    pub joints_at_limit: u32,
    /// Which: bit `i` for joint `i`.
    pub joints_at_limit_mask: u32,
    /// What the singularity guard did to the last command.
    pub singularity: Singularity,
    /// σ_min the singularity guard watched at the last command, weighted by the joints'
    /// speeds (NaN: none yet, or the guard is off).
    pub sigma_min: f64,
    /// The task's rows: 3 (position) or 6 (pose).
    pub task_rows: u32,
    /// The tip's orientation now, `[x, y, z, w]`, as the loop believes it (pose task, after
    /// the first frame).
    pub tip_orientation: Option<[f64; 4]>,
    /// The target orientation (pose task, after the first frame).
    pub target_orientation: Option<[f64; 4]>,
    /// The angle from the tip's orientation to the target's now, rad (pose task).
    pub orientation_error_rad: Option<f64>,
    /// The start-up excitation is running (the goal waits for it).
    pub exciting: bool,
    /// Whether the goal is being reached, judged from the tip error alone (see
    /// [`crate::progress`]).
    pub progress: Progress,
    /// What most likely keeps the goal from being reached (`None` unless stalled or
    /// diverging).
    pub progress_cause: Cause,
    /// Seconds since the tip error last made progress (0 while not judged).
    pub since_progress_s: f64,
    /// Whether the estimate can be trusted.
    pub health: Health,
    /// Seconds the estimate has been unhealthy in all.
    pub unhealthy_s: f64,
    /// Running mean of the normalised innovation squared (3 when consistent; 0 for
    /// estimators without one).
    pub nis_mean: f64,
    /// The sensor noise the estimator works with, m.
    pub sensor_sigma_m: f64,
    /// Frames refused by the estimator's outlier gate.
    pub estimator_rejections: u64,
    /// Frames the estimator used.
    pub frames_used: u64,
    /// Frames that never arrived (gaps in their numbers).
    pub frames_dropped: u64,
    /// Frames older than the joint history (not paired).
    pub frames_unaligned: u64,
    /// How much earlier than stamped the frames seem to have been captured, ms (None until
    /// enough frames with motion were seen; see [`crate::latency`]).
    pub stamp_delay_estimate_ms: Option<f64>,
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
    /// No tip frame for the sensor timeout: zero rates until frames come again.
    pub sensor_lost: bool,
    /// A hardware link's share of cycles commanded in time, from the plant's last reading
    /// (NaN: no such link, or no reading yet).
    pub link_success_rate: f64,
    /// The robot's cycles the link lost so far.
    pub link_lost: u64,
}

/// The control loop's state machine. See the module documentation.
pub struct Supervisor<const N: usize, const M: usize = 3> {
    cfg: SupervisorConfig,
    ts: f64,
    servo: Servo<N, M>,
    task: Task,
    /// The orientations' chart: its reference is the first frame's orientation (pose task).
    chart: Option<Chart>,
    /// The tip's orientation as the loop believes it, and the target's (None: the tip's once
    /// the first frame shows it).
    tip_orientation: Option<UnitQuaternion<f64>>,
    target_orientation: Option<UnitQuaternion<f64>>,
    /// How a path's target orientation moves about `target_orientation`, and where it was at
    /// the last step.
    orientation_path: OrientationPath,
    target_orientation_now: Option<UnitQuaternion<f64>>,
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
    /// The last tip frame believed: tip, capture time (ns), number.
    last_frame: Option<(Vector3<f64>, u64, u64)>,
    misses: u32,
    cmd_seq: u64,
    omega: SVector<f64, N>,
    tip: Vector3<f64>,
    target: Vector3<f64>,
    q: [f64; N],
    qdot: [f64; N],
    goal_start_ns: u64,
    excitation: Excitation<N>,
    excite_start_ns: u64,
    /// The step the current goal was set at (0: the start-up goal).
    goal_step: u64,
    health: HealthMonitor,
    stats: GoalStats,
    progress: ProgressMonitor,
    plant_watchdog: bool,
    /// No tip frame for the sensor timeout (zero rates meanwhile).
    sensor_lost: bool,
    /// The last reading's link figures.
    link: (f64, u64),
    /// The plant's count of the robot's own faults at the last reading.
    robot_faults: u64,
    resets_seen: u64,
    /// The step an e-stop latched at (None: not stopped).
    stopped_step: Option<u64>,
    /// The last command's rate-limit scale (1: not limited) and joints out of the inverse at
    /// a position limit.
    rate_scale: f64,
    joints_at_limit: u32,
    joints_at_limit_mask: u32,
    /// The epoch of a plant refused for its joint count (told once).
    wrong_plant: Option<u64>,
    singularity: Singularity,
    sigma_min: f64,
    /// The last steps, for the faults to carry.
    history: History<N>,
    /// Which faults are recorded (each kind once per `DEBOUNCE_STEPS`).
    debounce: Debounce,
    /// Faults raised since the caller last took them, one slot per kind.
    raised: [Option<Fault<N>>; FaultKind::ALL.len()],
    /// Changes are applied only if the loop takes their claim (None: every change applies).
    claims: Option<Arc<Claims>>,
}

impl<const N: usize, const M: usize> Supervisor<N, M> {
    /// A loop that starts at `start_ns` (its first deadline one period later), commands with
    /// `epoch`, and pursues `goal` once a plant answers. `servo`'s estimator is restarted from
    /// the nominal Jacobian at the first measured pose.
    pub fn new(
        cfg: SupervisorConfig,
        servo: Servo<N, M>,
        nominal: Arc<dyn Kinematics<N>>,
        goal: Goal,
        epoch: u64,
        start_ns: u64,
    ) -> Supervisor<N, M> {
        Supervisor {
            cfg,
            ts: cfg.period_ns as f64 * 1e-9,
            task: servo.task(),
            chart: None,
            tip_orientation: None,
            target_orientation: None,
            orientation_path: OrientationPath::Fixed,
            target_orientation_now: None,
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
            last_frame: None,
            misses: 0,
            cmd_seq: 0,
            omega: SVector::zeros(),
            tip: Vector3::zeros(),
            target: Vector3::zeros(),
            q: [0.0; N],
            qdot: [0.0; N],
            goal_start_ns: start_ns,
            excitation: Excitation::none(),
            excite_start_ns: start_ns,
            goal_step: 0,
            stopped_step: None,
            rate_scale: 1.0,
            joints_at_limit: 0,
            joints_at_limit_mask: 0,
            wrong_plant: None,
            singularity: Singularity::Clear,
            sigma_min: f64::NAN,
            health: HealthMonitor::for_rows(M),
            stats: GoalStats::new(cfg.settle_s),
            progress: ProgressMonitor::default(),
            plant_watchdog: false,
            sensor_lost: false,
            link: (f64::NAN, 0),
            robot_faults: 0,
            resets_seen: 0,
            history: History::default(),
            debounce: Debounce::default(),
            raised: [None; FaultKind::ALL.len()],
            claims: None,
        }
    }

    /// The loop with `orientation` as the target orientation from the start (the pose task;
    /// without it, the first frame's), e.g. an offline run's.
    pub fn with_target_orientation(mut self, orientation: UnitQuaternion<f64>) -> Self {
        self.target_orientation = Some(orientation);
        self
    }

    /// The loop with the target orientation moving along `path` while a path is tracked (the
    /// pose task; a point goal keeps the orientation still).
    pub fn with_orientation_path(mut self, path: OrientationPath) -> Self {
        self.orientation_path = path;
        self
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

    /// The nominal model the loop was built with (its joint names, limits, σ_min).
    pub fn nominal(&self) -> &dyn Kinematics<N> {
        self.nominal.as_ref()
    }

    /// The servo (estimator and controller).
    pub fn servo(&self) -> &Servo<N, M> {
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

    /// Whether `change` starts a new goal (a stream starts with its first setpoint; the ones
    /// after it continue it).
    fn starts_goal(&self, change: &Change) -> bool {
        match change {
            Change::Goto(_)
            | Change::GotoPose { .. }
            | Change::Track(_)
            | Change::TrackWith { .. }
            | Change::Hold => true,
            Change::Stream { .. } => !matches!(self.goal, Goal::Stream { .. }),
            // Ending an e-stop starts a hold where the robot stopped.
            Change::Release => self.stopped_step.is_some(),
            _ => false,
        }
    }

    /// Stay where the tip is (where the first frame finds it, before there is one), turned
    /// as it is.
    fn hold_goal(&mut self) -> Goal {
        self.target_orientation = self.tip_orientation;
        if self.state == LoopState::WaitingForPlant {
            Goal::HoldStart
        } else {
            Goal::Point(self.tip)
        }
    }

    /// The nominal model's Jacobian of the task's coordinates at `q`, the tip as now believed
    /// (zero for a model without orientations in the pose task, which setup refuses).
    fn nominal_jacobian(&self, q: &SVector<f64, N>) -> SMatrix<f64, M, N> {
        let o = match (&self.chart, &self.tip_orientation) {
            (Some(c), Some(r)) => c.coords(r),
            _ => Vector3::zeros(),
        };
        let z = self.task.coords::<M>(&self.tip, &o);
        self.task
            .jacobian(self.nominal.as_ref(), q, &z)
            .unwrap_or_else(SMatrix::zeros)
    }

    fn apply(&mut self, change: Change, step: u64) {
        let starts = self.starts_goal(&change);
        let goal_before = self.goal;
        let mut ctl = *self.servo.controller();
        match change {
            Change::Stop => {
                self.stopped_step.get_or_insert(step);
            }
            Change::Release => {
                if self.stopped_step.take().is_some() {
                    // Resume from where the robot stopped, not from the goal it had.
                    self.goal = self.hold_goal();
                }
            }
            Change::Goto(p) => self.goal = Goal::Point(p),
            Change::GotoPose {
                position,
                orientation,
            } => {
                self.goal = Goal::Point(position);
                if M == task::POSE_ROWS {
                    self.target_orientation = Some(orientation);
                }
            }
            Change::Stream { position, velocity } => {
                self.goal = Goal::Stream {
                    position,
                    velocity,
                    at_ns: self.now_ns,
                }
            }
            Change::Track(tr) => self.goal = Goal::Track(tr),
            Change::TrackWith {
                path,
                kp,
                feedforward,
            } => {
                self.goal = Goal::Track(path);
                ctl.kp = kp.unwrap_or(ctl.kp);
                ctl.feedforward = feedforward.unwrap_or(ctl.feedforward);
                self.servo.set_controller(ctl);
            }
            Change::Hold => self.goal = self.hold_goal(),
            Change::Gains(kp) => {
                ctl.kp = kp;
                self.servo.set_controller(ctl);
            }
            Change::Feedforward(on) => {
                ctl.feedforward = on;
                self.servo.set_controller(ctl);
            }
            Change::Filter(f) => self.servo.set_filter(f),
            Change::Orientation(path) => self.orientation_path = path,
            Change::Estimator(kind) => {
                self.servo.switch_estimator(kind);
                self.health.reset();
            }
            Change::ResetEstimator => {
                let q = SVector::<f64, N>::from_column_slice(&self.q);
                self.servo.restart_estimator(self.nominal_jacobian(&q));
                self.health.reset();
            }
        }
        if starts {
            // An operator's goal starts now, ending any start-up excitation.
            self.goal_step = step;
            self.excitation = Excitation::none();
            self.goal_start_ns = self.now_ns;
            self.stats.reset();
        }
        if starts || self.goal != goal_before {
            self.progress.reset();
            if let Some((point, path)) = self.cfg.posture_gains {
                let mut ctl = *self.servo.controller();
                let gain = match self.goal {
                    Goal::HoldStart | Goal::Point(_) => point,
                    Goal::Track(_) | Goal::Stream { .. } => path,
                };
                if ctl.posture_gain != gain {
                    ctl.posture_gain = gain;
                    self.servo.set_controller(ctl);
                }
            }
        }
    }

    fn validate(&self, r: &Reading<N>) -> Option<Rejection> {
        if r.joints as usize != N {
            return Some(Rejection::JointCount {
                plant: r.joints,
                daemon: N as u32,
            });
        }
        if !r.is_finite() {
            return Some(Rejection::NotFinite);
        }
        // The pose task needs each frame's orientation, and a rotation (the position task
        // ignores it, garbage included).
        if M == task::POSE_ROWS && r.tip_seq != 0 {
            match &r.tip_orientation {
                None => return Some(Rejection::NoOrientation),
                Some(o) if quaternion(o).is_none() => return Some(Rejection::NotFinite),
                Some(_) => {}
            }
        }
        if r.cmd_epoch == self.epoch && r.cmd_seq > self.cmd_seq {
            return Some(Rejection::FutureCommand);
        }
        None
    }

    /// The reading's frame if it is new and believable (`Err`: it jumped).
    fn frame(&self, r: &Reading<N>) -> Result<Option<TipFrame<M>>, Rejection> {
        if r.tip_seq == 0 {
            return Ok(None);
        }
        let tip = Vector3::from(r.tip);
        if let Some((prev, t, seq)) = self.last_frame {
            if r.tip_seq > seq {
                let dt = (r.tip_time_ns.saturating_sub(t) as f64 * 1e-9).max(self.ts);
                if (tip - prev).norm() > self.cfg.max_tip_speed * dt {
                    return Err(Rejection::Jump);
                }
            }
        }
        // Charted in the pose task only (a position loop does no work for it).
        let o = match (&self.chart, &r.tip_orientation) {
            (Some(c), Some(rot)) if M == task::POSE_ROWS => {
                quaternion(rot).map_or(Vector3::zeros(), |rot| c.coords(&rot))
            }
            _ => Vector3::zeros(),
        };
        Ok(Some(TipFrame {
            tip: self.task.coords(&tip, &o),
            time: self.secs(r.tip_time_ns),
            seq: r.tip_seq,
        }))
    }

    /// The target orientation now (moved along the orientation path while a path is tracked)
    /// and its angular velocity, as the chart's coordinates and their rates (the chart's
    /// origin and zero until there is a chart and a target).
    fn target_orientation_at(&mut self, now: u64) -> (Vector3<f64>, Vector3<f64>) {
        let (Some(chart), Some(base)) = (&self.chart, &self.target_orientation) else {
            self.target_orientation_now = self.target_orientation;
            return (Vector3::zeros(), Vector3::zeros());
        };
        let (r, w) = match self.goal {
            Goal::Track(_) => {
                let t = now.saturating_sub(self.goal_start_ns) as f64 * 1e-9;
                self.orientation_path.sample(t, base)
            }
            _ => (*base, Vector3::zeros()),
        };
        self.target_orientation_now = Some(r);
        let o = chart.coords(&r);
        (o, so3::left_jacobian_inverse(&o) * w)
    }

    /// A time on the loop's clock as seconds since the loop started.
    fn secs(&self, ns: u64) -> f64 {
        signed_secs(ns, self.started_ns)
    }

    fn setpoint(&self, now: u64) -> Setpoint {
        match self.goal {
            Goal::Point(p) => Setpoint {
                position: p,
                velocity: Vector3::zeros(),
            },
            Goal::Track(tr) => tr.sample(now.saturating_sub(self.goal_start_ns) as f64 * 1e-9),
            // The latest setpoint, carried forward along its velocity until the next one.
            Goal::Stream {
                position,
                velocity,
                at_ns,
            } => Setpoint {
                position: position + velocity * (now.saturating_sub(at_ns) as f64 * 1e-9),
                velocity,
            },
            // Replaced by the tip at the first frame; until then the command holds.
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
        let was_running = self.state == LoopState::Running;

        // 0. Operators' changes, in the order they came; one the server has withdrawn (it
        // answered "rejected") is dropped here.
        for msg in changes {
            if self.claims.as_ref().is_some_and(|c| !c.take(msg.id)) {
                continue;
            }
            let was_stopped = self.stopped_step.is_some();
            self.apply(msg.change, step);
            self.emit(Event::Applied { id: msg.id, step }, &mut events);
            if !was_stopped && self.stopped_step.is_some() {
                self.emit(Event::EStop { step }, &mut events);
            }
        }
        // A stream that went silent: hold where the tip is (the drives slow down within their
        // acceleration limits).
        if let Goal::Stream { at_ns, .. } = self.goal {
            if now.saturating_sub(at_ns) > self.cfg.stream_timeout_ns {
                self.apply(Change::Hold, step);
                self.emit(Event::StreamTimeout { step }, &mut events);
            }
        }

        // 1. The reading, if it is new and believable.
        let mut fresh = None;
        if let Some(r) = reading.filter(|r| self.is_new(r)) {
            match self.validate(r) {
                Some(why) => {
                    self.counters.rejected += 1;
                    self.last_reading = (r.epoch, r.seq);
                    // A plant of another robot is told once, not at every reading.
                    let told = matches!(why, Rejection::JointCount { .. })
                        && self.wrong_plant.replace(r.epoch) == Some(r.epoch);
                    if !told {
                        self.emit(Event::Rejected { step, why }, &mut events);
                    }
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
                        self.last_frame = None;
                        self.counters.losses += 1;
                        self.emit(Event::PlantLost { step }, &mut events);
                    } else {
                        // Hold the last safe command for a few steps.
                        mode = Mode::Run;
                    }
                }
                if mode == Mode::Hold {
                    self.omega = SVector::zeros();
                }
                if self.state == LoopState::PlantLost {
                    // No plant, no progress to judge: the clock restarts when it is back.
                    self.progress.pause();
                }
            }
        }

        // An e-stop overrides everything: zero rates in this very step.
        if self.stopped_step.is_some() {
            self.omega = SVector::zeros();
            mode = Mode::Hold;
        }

        // 3. The command.
        self.cmd_seq += 1;
        self.counters.steps += 1;
        let mut omega = [0.0; N];
        omega.copy_from_slice(self.omega.as_slice());
        let with_plant =
            was_running && self.state == LoopState::Running && fresh.is_some_and(|r| !r.leaving);
        self.history.push(StepState {
            step,
            time_ns: now,
            state: self.state,
            tip: self.tip.into(),
            target: self.target.into(),
            error_m: (self.target - self.tip).norm(),
            omega,
        });
        StepOutput {
            command: Command {
                seq: self.cmd_seq,
                mode,
                omega,
            },
            fresh: fresh.is_some(),
            with_plant,
        }
    }

    /// Hands `e` to the caller's `events`, and raises the fault it is (if it is one and the
    /// debounce admits it), with the steps before it.
    fn emit(&mut self, e: Event, events: &mut impl FnMut(Event)) {
        if let Some((kind, at)) = FaultKind::of(&e) {
            if self.debounce.admit(kind, at) {
                self.raised[kind.index()] = Some(Fault {
                    kind,
                    step: at,
                    history: self.history,
                    detail: match e {
                        Event::RobotFault { name, .. } => name,
                        Event::Progress {
                            progress, cause, ..
                        } => {
                            crate::faults::detail(&[progress.as_str(), ", cause: ", cause.as_str()])
                        }
                        _ => [0; ROBOT_FAULT_LEN],
                    },
                });
            }
        }
        events(e);
    }

    /// The faults raised since the last call, each with the steps before it (at most one per
    /// kind per step; call after every step). Allocation-free.
    pub fn take_faults(&mut self) -> impl Iterator<Item = Fault<N>> + '_ {
        self.raised.iter_mut().filter_map(Option::take)
    }

    /// From now on a change applies only if this loop takes its claim first (the daemon's
    /// control server withdraws a change the loop did not take in time, and answers
    /// "rejected": such a change must never apply).
    pub fn with_claims(mut self, claims: Arc<Claims>) -> Supervisor<N, M> {
        self.claims = Some(claims);
        self
    }

    /// Estimate and control with a fresh reading; returns the command mode.
    fn run(&mut self, now: u64, step: u64, r: &Reading<N>, events: &mut impl FnMut(Event)) -> Mode {
        // Joint motion pairs with tip motion only across consecutive readings that answer
        // this daemon's commands.
        let gap = (r.epoch, r.seq) != (self.last_reading.0, self.last_reading.1.wrapping_add(1))
            || r.cmd_epoch != self.epoch;
        self.last_reading = (r.epoch, r.seq);
        self.q = r.q;
        self.qdot = r.executed;
        let q = SVector::<f64, N>::from_column_slice(&r.q);
        if r.watchdog && !self.plant_watchdog {
            self.emit(Event::PlantWatchdog { step }, events);
        }
        // A count that moves is a new fault (a restarted plant counts from 0 again).
        if r.robot_faults != self.robot_faults && r.robot_faults != 0 {
            let name = r.robot_fault;
            self.emit(Event::RobotFault { step, name }, events);
        }
        self.robot_faults = r.robot_faults;
        self.plant_watchdog = r.watchdog;
        self.link = (r.link_success_rate, r.link_lost);
        match self.state {
            LoopState::WaitingForPlant => {
                self.servo.start_estimator(self.nominal_jacobian(&q));
                self.goal_start_ns = now;
                if self.goal != Goal::HoldStart {
                    let m = &self.nominal;
                    self.excitation = Excitation::new(
                        self.cfg.excite_s,
                        &q,
                        m.posture(),
                        &m.velocity_limits(),
                        &m.acceleration_limits(),
                        m.limits(),
                    );
                    self.excite_start_ns = now;
                    self.goal_start_ns = now + (self.excitation.duration_s() * 1e9).round() as u64;
                }
                self.stats.reset();
                self.emit(
                    Event::PlantConnected {
                        step,
                        tip: (r.tip_seq != 0).then_some(r.tip),
                    },
                    events,
                );
            }
            LoopState::PlantLost => {
                self.servo.forget_motion();
                self.emit(Event::PlantBack { step }, events);
            }
            LoopState::Running if gap => self.servo.forget_motion(),
            LoopState::Running => {}
        }
        self.state = LoopState::Running;
        self.misses = 0;
        if M == task::POSE_ROWS && self.chart.is_none() && r.tip_seq != 0 {
            // The first frame's orientation is the chart's origin (validated: there is one).
            self.chart = r
                .tip_orientation
                .as_ref()
                .and_then(quaternion)
                .map(Chart::new);
        }
        let frame = match self.frame(r) {
            Ok(f) => f,
            Err(why) => {
                self.counters.rejected += 1;
                self.emit(Event::Rejected { step, why }, events);
                None
            }
        };
        if let Some(f) = frame {
            if self.last_frame.is_none_or(|(_, _, seq)| f.seq > seq) {
                self.last_frame = Some((task::position(&f.tip), r.tip_time_ns, f.seq));
            }
        }
        let hold_start = self.goal == Goal::HoldStart;
        let sp = self.setpoint(now);
        let (o_target, o_rate) = self.target_orientation_at(now);
        let out = self.servo.step(&ServoInput {
            time: self.secs(r.time_ns),
            q,
            frame,
            target: self.task.coords(&sp.position, &o_target),
            target_velocity: self.task.coords(&sp.velocity, &o_rate),
        });
        if let Some(z) = out.tip {
            self.tip = task::position(&z);
            if let Some(c) = &self.chart {
                self.tip_orientation = Some(c.orientation(&self.task.orientation(&z)));
                // The first frame's orientation until an operator sets one.
                self.target_orientation.get_or_insert(c.reference);
            }
            if self.goal == Goal::HoldStart {
                // Where the first frame finds the tip.
                self.goal = Goal::Point(self.tip);
            }
        }
        self.target = if hold_start || self.goal == Goal::HoldStart {
            // Hold-start resolves to the tip the first frame shows (or stays where it is).
            self.tip
        } else {
            sp.position
        };
        let excite_t = now.saturating_sub(self.excite_start_ns) as f64 * 1e-9;
        let exciting = self.excitation.active(excite_t) && now < self.goal_start_ns;
        if out.tip.is_some() && !exciting {
            let age = now.saturating_sub(self.goal_start_ns) as f64 * 1e-9;
            self.stats.add(age, (self.target - self.tip).norm());
        }
        if out.outcome == Outcome::Updated {
            self.counters.updates += 1;
        }
        let before = self.health.health();
        let (nis, pinned) =
            crate::health::step_evidence(out.outcome, self.servo.estimator().diagnostics());
        let j_hat = *self.servo.estimator().jacobian();
        let err = if exciting {
            0.0
        } else {
            (self.target - self.tip).norm()
        };
        let health = self.health.update(
            self.secs(now),
            nis,
            pinned,
            &task::position_rows(&j_hat),
            err,
        );
        if health != before {
            self.emit(Event::Health { step, health }, events);
        }
        let resets = self.servo.resets();
        if resets != self.resets_seen {
            self.resets_seen = resets;
            self.counters.resets = resets;
            self.emit(Event::EstimatorReset { total: resets }, events);
        }
        self.rate_scale = out.control.rate_scale;
        self.joints_at_limit = out.control.blocked_joints;
        self.joints_at_limit_mask = out.control.blocked_mask;
        self.singularity = out.control.singularity;
        self.sigma_min = out.control.sigma_min;
        // Frames stopped (a camera unplugged, a tracker gone): the tip is only predicted, and
        // the prediction drifts with every step of motion; hold still until frames come again.
        let silent = self.cfg.sensor_timeout_ns > 0
            && self
                .last_frame
                .is_some_and(|(_, t, _)| now.saturating_sub(t) > self.cfg.sensor_timeout_ns);
        if silent != self.sensor_lost {
            self.sensor_lost = silent;
            let e = if silent {
                Event::SensorLost { step }
            } else {
                Event::SensorBack { step }
            };
            self.emit(e, events);
        }
        let judged = matches!(self.goal, Goal::Point(_))
            && out.tip.is_some()
            && !(silent || exciting || hold_start || out.control.held)
            && self.stopped_step.is_none();
        self.judge_progress(now, step, judged, err, events);
        if silent {
            self.omega = SVector::zeros();
            Mode::Hold
        } else if out.control.held || hold_start {
            // No command before the goal is known (the first frame sets a hold-start goal).
            self.omega = SVector::zeros();
            Mode::Hold
        } else if exciting {
            self.omega = self.excitation.rates(excite_t);
            Mode::Run
        } else {
            self.omega = out.control.omega;
            Mode::Run
        }
    }

    /// Judges the goal's progress this step (or pauses the judgement) and tells a change in
    /// whether it is being reached.
    fn judge_progress(
        &mut self,
        now: u64,
        step: u64,
        judged: bool,
        error_m: f64,
        events: &mut impl FnMut(Event),
    ) {
        let before = (self.progress.progress(), self.progress.cause());
        if judged {
            self.progress.update(&StepView {
                t: self.secs(now),
                error_m,
                sensor_sigma_m: self.servo.estimator().diagnostics().sigma,
                frames_used: self.servo.frames().used,
                joints_at_limit: self.joints_at_limit,
                singular: self.singularity != Singularity::Clear,
                target_further_out: self.target.norm() > self.tip.norm(),
            });
        } else {
            self.progress.pause();
        }
        let now_is = (self.progress.progress(), self.progress.cause());
        // Told when it starts or stops failing (or fails another way); a pause is not news.
        let failing = |(p, c): (Progress, Cause)| p.failing().then_some((p, c));
        if failing(before) != failing(now_is) && now_is.0 != Progress::NotJudged {
            let (progress, cause) = now_is;
            self.emit(
                Event::Progress {
                    step,
                    progress,
                    cause,
                },
                events,
            );
        }
    }

    /// A loop rebuilt to replay a recording that joined a running loop at `step`, whose first
    /// reading answers command `cmd_seq`: its steps and its commands are numbered on from
    /// there, as the recorded loop's were.
    pub fn join(&mut self, step: u64, cmd_seq: u64) {
        self.counters.steps = step;
        self.cmd_seq = cmd_seq;
    }

    /// Starts the estimator again from `position_rows` as its tip Jacobian (the other rows of
    /// the pose task from the nominal model at the measured joints), its covariance from the
    /// start, without counting a reset: a replay that joins a running loop starts from the
    /// estimate recorded at its first step. Does not allocate.
    pub fn seed_estimator(&mut self, position_rows: &SMatrix<f64, 3, N>) {
        let q = SVector::<f64, N>::from_column_slice(&self.q);
        let mut j = self.nominal_jacobian(&q);
        j.fixed_rows_mut::<3>(0).copy_from(position_rows);
        self.servo.start_estimator(j);
        self.health.reset();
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
        let frames = self.servo.frames();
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
            goal_age_s: signed_secs(self.now_ns, self.goal_start_ns),
            goal_step: self.goal_step,
            stopped_step: self.stopped_step,
            rate_scale: self.rate_scale,
            joints_at_limit: self.joints_at_limit,
            joints_at_limit_mask: self.joints_at_limit_mask,
            singularity: self.singularity,
            sigma_min: self.sigma_min,
            task_rows: M as u32,
            tip_orientation: self.tip_orientation.as_ref().map(xyzw),
            target_orientation: self.target_orientation_now.as_ref().map(xyzw),
            orientation_error_rad: match (&self.tip_orientation, &self.target_orientation_now) {
                (Some(tip), Some(target)) => Some(so3::error(target, tip).norm()),
                _ => None,
            },
            exciting: self.now_ns < self.goal_start_ns
                && self
                    .excitation
                    .active(self.now_ns.saturating_sub(self.excite_start_ns) as f64 * 1e-9),
            q: self.q,
            qdot: self.qdot,
            lambda: diag.lambda,
            trace_p: diag.trace_p,
            innovation_norm: diag.innovation.norm(),
            plant_watchdog: self.plant_watchdog,
            sensor_lost: self.sensor_lost,
            link_success_rate: self.link.0,
            link_lost: self.link.1,
            progress: self.progress.progress(),
            progress_cause: self.progress.cause(),
            since_progress_s: self.progress.since_progress_s(self.secs(self.now_ns)),
            health: self.health.health(),
            unhealthy_s: self.health.unhealthy_s(),
            nis_mean: self.health.nis_mean(),
            sensor_sigma_m: diag.sigma,
            estimator_rejections: frames.rejected,
            frames_used: frames.used,
            frames_dropped: frames.dropped,
            frames_unaligned: frames.unaligned,
            stamp_delay_estimate_ms: self.servo.stamp_delay_estimate_s().map(|s| s * 1e3),
        }
    }
}

#[cfg(test)]
mod tests;
