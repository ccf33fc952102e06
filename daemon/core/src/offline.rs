//! The offline simulator: the control loop's state machine ([`Supervisor`]) and the simulated
//! plant in one loop on simulated time, with the same rules as the real-time daemon (frame
//! alignment, frame checks, hold before the first frame). Deterministic for a given seed, much
//! faster than real time, and pure: each step is handed to an observer (the client writes it to
//! CSV), nothing here does I/O.

pub mod arm;

use std::fmt;
use std::sync::Arc;

use jservo_model::sim::PlantOptionError;
use jservo_model::{Kinematics, ModelKind, PlantOptions, SimPlant, YoubotQ, YOUBOT_DOF};
use nalgebra::{SMatrix, SVector, Vector3};

use crate::controller::{smallest_eigenvalue_psd3, smallest_eigenvalue_psd3_floor, weighted};
use crate::controller::{ConfigError, ControllerConfig};
use crate::defaults;
use crate::estimator::{AnchoredConfig, EstimatorKind, EstimatorSetup, KalmanConfig};
use crate::metrics::GoalStats;
use crate::servo::Servo;
use crate::singularity::{SigmaSource, Singularity, SingularityBand};
use crate::supervisor::{
    quaternion, xyzw, Goal, LoopStatus, Mode, Reading, StepOutput, Supervisor, SupervisorConfig,
};
use crate::task::{position_rows, Task, TaskKind, POSE_ROWS};
use crate::trajectory::{OrientationPath, Trajectory, PAPER_TARGET};

/// A run is declared diverged when the true tip error exceeds this, metres.
pub const DIVERGENCE_ERROR_M: f64 = 5.0;
/// Accepted control rates, Hz.
pub const RATE_RANGE_HZ: (f64, f64) = (10.0, 100_000.0);
/// Longest accepted simulated duration, seconds.
pub const MAX_DURATION_S: f64 = 3600.0;

/// The paper's two experiments.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    /// From home to `[1, 0.75, 0.25]`, Kp 0.7.
    Regulation,
    /// The paper's double loop (eq. 26), Kp 1.75.
    Tracking,
}

impl Scenario {
    /// The scenario's command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            Scenario::Regulation => "regulation",
            Scenario::Tracking => "tracking",
        }
    }

    /// The paper's gain for this scenario.
    pub fn default_kp(self) -> f64 {
        match self {
            Scenario::Regulation => defaults::KP_REGULATION,
            Scenario::Tracking => defaults::KP_TRACKING,
        }
    }

    /// Default simulated duration, seconds.
    pub fn default_duration(self) -> f64 {
        match self {
            Scenario::Regulation => 15.0,
            Scenario::Tracking => 10.0,
        }
    }

    /// The desired path.
    pub fn trajectory(self) -> Trajectory {
        match self {
            Scenario::Regulation => Trajectory::Point(Vector3::from(PAPER_TARGET)),
            Scenario::Tracking => Trajectory::PAPER,
        }
    }
}

/// Everything that defines one offline run.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSpec {
    /// Which experiment.
    pub scenario: Scenario,
    /// Which estimator feeds the controller.
    pub estimator: EstimatorKind,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Simulated time, seconds.
    pub duration_s: f64,
    /// Proportional gains per task axis, 1/s.
    pub kp: [f64; 3],
    /// Add the desired velocity to the command.
    pub feedforward: bool,
    /// Joint-rate limit on every joint (m/s, rad/s).
    pub max_rate: f64,
    /// How the simulated robot and its sensor really are.
    pub plant: PlantOptions,
    /// The model the controller believes in.
    pub nominal: ModelKind,
    /// Tuning of `stkf-paper`.
    pub kalman: KalmanConfig,
    /// Tuning of `stkf` and `kf` (and the sensor noise every estimator assumes).
    pub anchored: AnchoredConfig,
    /// The sensor's stamps are late by this much, seconds (the loop corrects for it).
    pub stamp_latency_s: f64,
    /// The steady-state error window starts this many seconds into the run.
    pub settle_s: f64,
    /// Gain of the null-space posture task, 1/s (0: the paper's law alone).
    pub posture_gain: f64,
    /// Joint-limit avoidance in the null space (see `controller::limit_avoidance`; 0: off).
    pub limit_gain: f64,
    /// See [`ControllerConfig::speed_damping`].
    pub speed_damping: f64,
    /// The singularity guard's band (see [`crate::singularity`]).
    pub singularity: SingularityBand,
    /// Whose σ_min the band watches.
    pub singularity_source: SigmaSource,
    /// Excite every joint for this long before the task clock starts, s (0: none; see
    /// [`crate::excitation`]). The run is this much longer; every figure counts from the task's
    /// start.
    pub excite_s: f64,
    /// The regulation's target instead of the paper's (None: the paper's `[1, 0.75, 0.25]`).
    pub target: Option<[f64; 3]>,
    /// What the loop steers: the tip's position, or its pose (run with `M = 6` rows).
    pub task: TaskKind,
    /// The pose task's settings (its metres-per-radian weight).
    pub pose: Task,
    /// The pose task's target orientation `[x, y, z, w]` in the sensor's frame (None: the
    /// first frame's).
    pub target_orientation: Option<[f64; 4]>,
    /// The tracking scenario's path instead of the paper's (another robot's).
    pub path: Option<Trajectory>,
    /// How the pose task's target orientation moves along a path.
    pub orientation_path: OrientationPath,
}

impl SimSpec {
    /// The desired path: the scenario's, with the regulation's target if one is given.
    pub fn trajectory(&self) -> Trajectory {
        match (self.scenario, self.target, self.path) {
            (Scenario::Regulation, Some(t), _) => Trajectory::Point(Vector3::from(t)),
            (Scenario::Tracking, _, Some(path)) => path,
            (s, _, _) => s.trajectory(),
        }
    }

    /// The paper's setting for `scenario` with `estimator`.
    pub fn paper(scenario: Scenario, estimator: EstimatorKind) -> SimSpec {
        SimSpec {
            scenario,
            estimator,
            rate_hz: f64::from(defaults::RATE_HZ),
            duration_s: scenario.default_duration(),
            kp: [scenario.default_kp(); 3],
            feedforward: false,
            max_rate: defaults::MAX_RATE,
            plant: PlantOptions::default(),
            nominal: defaults::MODEL,
            kalman: KalmanConfig::default(),
            anchored: AnchoredConfig::default(),
            stamp_latency_s: 0.0,
            settle_s: defaults::SETTLE_S,
            posture_gain: match scenario {
                Scenario::Regulation => defaults::POSTURE_GAIN_REGULATION,
                Scenario::Tracking => defaults::POSTURE_GAIN_TRACKING,
            },
            limit_gain: defaults::LIMIT_GAIN,
            speed_damping: defaults::SPEED_DAMPING,
            singularity: SingularityBand::default(),
            singularity_source: SigmaSource::Model,
            excite_s: defaults::EXCITE_S,
            target: None,
            task: TaskKind::Position,
            pose: Task::default(),
            target_orientation: None,
            path: None,
            orientation_path: OrientationPath::Fixed,
        }
    }
}

/// Why a run could not start.
#[derive(Debug, Clone, PartialEq)]
pub enum SimError {
    /// Rate outside [`RATE_RANGE_HZ`] or not finite.
    Rate(f64),
    /// Duration not finite, ≤ 0 or above [`MAX_DURATION_S`].
    Duration(f64),
    /// Settling time not finite or negative.
    Settle(f64),
    /// Excitation not finite, negative or above [`crate::excitation::MAX_S`].
    Excite(f64),
    /// A controller setting.
    Controller(ConfigError),
    /// Gains too high for the rate (the message says the bound).
    Gain(String),
    /// A plant option.
    Plant(PlantOptionError),
    /// The task cannot run as asked (the message says why).
    Task(String),
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::Rate(r) => write!(
                f,
                "rate must be between {} and {} Hz, got {r}",
                RATE_RANGE_HZ.0, RATE_RANGE_HZ.1
            ),
            SimError::Duration(d) => {
                write!(f, "duration must be > 0 and <= {MAX_DURATION_S} s, got {d}")
            }
            SimError::Settle(s) => write!(f, "settling time must be finite and >= 0 s, got {s}"),
            SimError::Excite(s) => write!(
                f,
                "excitation must be finite and within 0..={} s, got {s}",
                crate::excitation::MAX_S
            ),
            SimError::Controller(e) => e.fmt(f),
            SimError::Gain(e) => f.write_str(e),
            SimError::Plant(e) => e.fmt(f),
            SimError::Task(e) => f.write_str(e),
        }
    }
}

impl std::error::Error for SimError {}

/// One simulated step, as handed to the observer (`N` joints; the youBot's 8 by default).
#[derive(Debug, Clone, Copy)]
pub struct StepRecord<const N: usize = YOUBOT_DOF> {
    /// Step index.
    pub k: u64,
    /// Task time, seconds (negative during the start-up excitation).
    pub t: f64,
    /// Desired tip.
    pub desired: Vector3<f64>,
    /// The tip the controller steered on (the last frame carried forward with Ĵ).
    pub measured: Vector3<f64>,
    /// True error `desired − true tip` (no noise, no delay).
    pub error: Vector3<f64>,
    /// Joint positions.
    pub q: SVector<f64, N>,
    /// Commanded joint rates.
    pub omega: SVector<f64, N>,
    /// The estimate used for this step's command (its position rows in the pose task).
    pub j_hat: SMatrix<f64, 3, N>,
    /// The plant's true Jacobian, in the measurement frame.
    pub j_true: SMatrix<f64, 3, N>,
    /// Innovation `Υ − Ĵ ω`.
    pub innovation: Vector3<f64>,
    /// Fading factor λ.
    pub lambda: f64,
    /// Trace of P.
    pub trace_p: f64,
    /// The loop's clock at this step, ns (the simulated plant's).
    pub now_ns: u64,
    /// What the loop was given.
    pub reading: Reading<N>,
    /// What it answered.
    pub output: StepOutput<N>,
    /// Its status after the step.
    pub status: LoopStatus<N>,
    /// The true tip.
    pub true_tip: Vector3<f64>,
}

/// The end-of-run figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// True tip error at the end, metres.
    pub error_m: f64,
    /// RMS of the true tip error from `settle_s` to the end (None if the run was shorter).
    pub steady_rms_error_m: Option<f64>,
    /// Start of the steady-state window, seconds.
    pub settle_s: f64,
    /// Time after which the error stayed below 1 mm to the end, seconds (None if it did not).
    pub time_to_1mm_s: Option<f64>,
    /// RMS of the error norm after the first second.
    pub rms_error_after_1s_m: f64,
    /// Largest error norm after the first second.
    pub max_error_after_1s_m: f64,
    /// Largest `‖J − Ĵ‖_F` over the run.
    pub jacobian_error_fro_max: f64,
    /// RMS of `‖J − Ĵ‖_F` over the run.
    pub jacobian_error_fro_rms: f64,
    /// `‖J − Ĵ‖_F` at the end.
    pub jacobian_error_fro_final: f64,
    /// Largest trace of P.
    pub trace_p_max: f64,
    /// Largest fading factor λ.
    pub lambda_max: f64,
    /// Estimator resets.
    pub estimator_resets: u64,
    /// Estimator updates applied.
    pub estimator_updates: u64,
    /// Estimator updates skipped.
    pub estimator_skips: u64,
    /// Frames the estimator refused as outliers.
    pub estimator_rejections: u64,
    /// Frames the sensor lost (gaps in their numbers).
    pub frames_dropped: u64,
    /// The estimate's health at the end (see [`crate::health`]).
    pub estimator_health: crate::health::Health,
    /// Seconds the estimate was unhealthy in all.
    pub unhealthy_s: f64,
    /// The sensor noise the estimator ended up working with, m.
    pub sensor_sigma_m: f64,
    /// How much earlier than stamped the frames seemed captured, ms (see [`crate::latency`]).
    pub stamp_delay_estimate_ms: Option<f64>,
    /// Joint-steps stopped at a position limit.
    pub joint_clamps: u64,
    /// The closest any joint with position limits came to one over the run, in its unit (m or
    /// rad), and which joint (None: no joint has limits).
    pub min_limit_distance: Option<(f64, usize)>,
    /// Joint-steps whose command exceeded a speed or acceleration limit of the drives.
    pub joint_limited: u64,
    /// Largest commanded joint rate (any joint).
    pub max_joint_rate: f64,
    /// Steps that hit the joint-rate limit.
    pub rate_limited_steps: u64,
    /// Steps whose motion towards a singularity of the estimate was slowed, and halted (see
    /// [`crate::singularity`]).
    pub singularity_steps: (u64, u64),
    /// The smallest σ_min the singularity guard watched over the task (the nominal model's by
    /// default, see [`crate::singularity`]; infinite, `null` in JSON, with the guard off), and of the
    /// true Jacobian (both weighted as the controller weights them).
    pub min_sigma: (f64, f64),
    /// The true angle from the tip's orientation to the target's at the end, rad (pose task).
    pub orientation_error_rad: Option<f64>,
    /// RMS of that angle from `settle_s` to the end, rad (pose task; None if the run was
    /// shorter).
    pub steady_rms_orientation_rad: Option<f64>,
    /// Steps simulated.
    pub steps: u64,
    /// The error grew past [`DIVERGENCE_ERROR_M`] or the command became non-finite; the run was
    /// stopped there.
    pub diverged: bool,
    /// Whether the goal was being reached at the end, as the loop judged it from the tip
    /// error alone (see [`crate::progress`]; not judged on a path), and the likely cause if
    /// not.
    pub progress: (crate::progress::Progress, crate::progress::Cause),
    /// The faults the loop raised, in order (the same rules as the daemon's: the
    /// [`Supervisor`]'s): kind and step.
    pub faults: Vec<(crate::faults::FaultKind, u64)>,
}

/// The control loop of the run `spec` (checked), as `run` drives it: epoch 1, started at 0 on
/// the simulated clock. `jservo replay` rebuilds a recorded simulation's loop here.
pub fn supervisor(spec: &SimSpec) -> Result<Supervisor<YOUBOT_DOF>, SimError> {
    let nominal: Arc<dyn Kinematics<YOUBOT_DOF>> = Arc::new(spec.nominal.build());
    supervisor_for(spec, nominal, &YoubotQ::zeros())
}

/// [`supervisor`] for any robot: `nominal` is the model the controller believes in (it gives
/// the limits, the posture and the start's Jacobian), `q0` the start. `spec.nominal` is not
/// used.
pub fn supervisor_for<const N: usize, const M: usize>(
    spec: &SimSpec,
    nominal: Arc<dyn Kinematics<N>>,
    q0: &SVector<f64, N>,
) -> Result<Supervisor<N, M>, SimError> {
    if spec.task.code() as usize != M {
        return Err(SimError::Task(format!(
            "the {} task has {} rows, this loop {M}",
            spec.task,
            spec.task.code()
        )));
    }
    if M == POSE_ROWS && nominal.orientation(q0).is_none() {
        return Err(SimError::Task(format!(
            "the pose task needs a robot model with orientations, and {} has none (give \
             --robot-model FILE.urdf)",
            nominal.name()
        )));
    }
    spec.pose.validate().map_err(SimError::Task)?;
    let target_orientation = match spec.target_orientation {
        Some(o) => Some(quaternion(&o).ok_or_else(|| {
            SimError::Task(format!("the target orientation {o:?} is not a rotation"))
        })?),
        None => None,
    };
    if !(spec.rate_hz.is_finite()
        && spec.rate_hz >= RATE_RANGE_HZ.0
        && spec.rate_hz <= RATE_RANGE_HZ.1)
    {
        return Err(SimError::Rate(spec.rate_hz));
    }
    if !(spec.duration_s.is_finite() && spec.duration_s > 0.0 && spec.duration_s <= MAX_DURATION_S)
    {
        return Err(SimError::Duration(spec.duration_s));
    }
    if !(spec.settle_s.is_finite() && spec.settle_s >= 0.0) {
        return Err(SimError::Settle(spec.settle_s));
    }
    if !(spec.excite_s.is_finite() && (0.0..=crate::excitation::MAX_S).contains(&spec.excite_s)) {
        return Err(SimError::Excite(spec.excite_s));
    }
    let period_ns = (1e9 / spec.rate_hz).round() as u64;
    let ts = period_ns as f64 * 1e-9;
    let mut controller = ControllerConfig::<N>::new(spec.kp[0], spec.max_rate);
    controller.kp = Vector3::from(spec.kp);
    controller.feedforward = spec.feedforward;
    controller.limit_rates(&nominal.velocity_limits());
    let (posture, weights) = nominal.posture();
    let mut controller = controller.with_posture(spec.posture_gain, posture, weights);
    controller.limit_gain = spec.limit_gain;
    controller.speed_damping = spec.speed_damping;
    controller.singularity = spec.singularity;
    controller.singularity_source = spec.singularity_source;
    controller.accel_limits = nominal.acceleration_limits().into();
    controller.validate().map_err(SimError::Controller)?;
    crate::controller::check_gain_for_rate(&controller.kp, spec.rate_hz).map_err(SimError::Gain)?;

    // The first frame is the orientations' chart origin: the start's coordinates are zero.
    let j0 = spec
        .pose
        .jacobian(nominal.as_ref(), q0, &SVector::<f64, M>::zeros())
        .unwrap_or_else(SMatrix::zeros);
    let setup = EstimatorSetup {
        anchored: spec.anchored,
        kalman: spec.kalman,
        broyden_gain: 1.0,
        nominal: Arc::clone(&nominal),
        ts,
        task: spec.pose,
    };
    let servo = Servo::new(spec.estimator, setup, controller, j0, spec.stamp_latency_s);
    let trajectory = spec.trajectory();
    let goal = match trajectory {
        Trajectory::Point(p) => Goal::Point(p),
        path => Goal::Track(path),
    };
    let cfg = SupervisorConfig {
        period_ns,
        lost_after: defaults::LOST_AFTER,
        max_tip_speed: defaults::MAX_TIP_SPEED,
        settle_s: spec.settle_s,
        excite_s: spec.excite_s,
        stream_timeout_ns: defaults::STREAM_TIMEOUT_MS * 1_000_000,
        sensor_timeout_ns: defaults::SENSOR_TIMEOUT_MS * 1_000_000,
        // One goal per run: the spec's gain stays.
        posture_gains: None,
    };
    // The loop's clock is the plant's: both start at 0.
    let sup = Supervisor::new(cfg, servo, nominal, goal, 1, 0)
        .with_orientation_path(spec.orientation_path);
    Ok(match target_orientation {
        Some(o) => sup.with_target_orientation(o),
        None => sup,
    })
}

/// Runs one experiment, handing each step to `observer`. An observer error stops the run and is
/// returned as is.
pub fn run<E>(
    spec: &SimSpec,
    observer: impl FnMut(&StepRecord) -> Result<(), E>,
) -> Result<Result<Summary, E>, SimError> {
    let nominal: Arc<dyn Kinematics<YOUBOT_DOF>> = Arc::new(spec.nominal.build());
    let plant = Box::new(spec.plant.model.build());
    run_for::<YOUBOT_DOF, 3, E>(spec, plant, nominal, &YoubotQ::zeros(), observer)
}

/// [`run`] for any robot: `plant` is the simulated robot (`spec.plant.model` is not used, its
/// other options are), `nominal` the model the controller believes in, `q0` the start.
///
/// `M` is the task's rows (3: position, 6: pose), as `spec.task` says.
pub fn run_for<const N: usize, const M: usize, E>(
    spec: &SimSpec,
    plant: Box<dyn Kinematics<N>>,
    nominal: Arc<dyn Kinematics<N>>,
    q0: &SVector<f64, N>,
    mut observer: impl FnMut(&StepRecord<N>) -> Result<(), E>,
) -> Result<Result<Summary, E>, SimError> {
    let mut sup = supervisor_for::<N, M>(spec, nominal, q0)?;
    let trajectory = spec.trajectory();
    let ts = sup.status().period_ns as f64 * 1e-9;
    let period_ns = sup.status().period_ns;
    let limits = *plant.limits();
    let mut plant = SimPlant::new(plant, *q0, &spec.plant).map_err(SimError::Plant)?;
    // Its true Jacobian is read at every step.
    plant.keep_jacobian();
    let mut min_limit_distance: Option<(f64, usize)> = None;
    let mut singularity_steps = (0, 0);
    let mut min_sigma = (f64::INFINITY, f64::INFINITY);
    let steps = ((spec.excite_s + spec.duration_s) * spec.rate_hz).round() as u64;
    let mut acc = Accumulator::default();
    let mut stats = GoalStats::new(spec.settle_s);
    let mut turn_stats = GoalStats::new(spec.settle_s);
    let mut executed = SVector::<f64, N>::zeros();
    let mut last_cmd = 0;
    let mut diverged = false;
    // Room for the faults of a long run, so that raising one allocates nothing (the loop is
    // proven allocation-free through this function).
    let mut faults = Vec::with_capacity(1024);
    let mut done = 0;
    let ns = |t: f64| (t * 1e9).round().max(0.0) as u64;
    for k in 0..steps {
        let now = k * period_ns;
        // Task time: negative while the excitation runs.
        let t = k as f64 * ts - spec.excite_s;
        let frame = plant.frame();
        let mut q = [0.0; N];
        q.copy_from_slice(plant.encoders().as_slice());
        let mut rates = [0.0; N];
        rates.copy_from_slice(executed.as_slice());
        let reading = Reading {
            epoch: 1,
            seq: k + 1,
            cmd_epoch: u64::from(last_cmd != 0),
            cmd_seq: last_cmd,
            time_ns: ns(plant.time()),
            q,
            executed: rates,
            tip: frame.tip.into(),
            tip_time_ns: ns(frame.time),
            tip_seq: frame.seq,
            tip_orientation: frame.orientation.as_ref().map(xyzw),
            watchdog: false,
            leaving: false,
            link_success_rate: f64::NAN,
            link_lost: 0,
            robot_faults: 0,
            robot_fault: [0; crate::faults::ROBOT_FAULT_LEN],
            joints: N as u32,
        };
        let out = sup.step(now, Some(&reading), [], |_| {});
        faults.extend(sup.take_faults().map(|f| (f.kind, f.step)));
        sup.finish(now);
        last_cmd = out.command.seq;
        let st = sup.status();
        let desired = Vector3::from(st.target);
        let true_tip = plant.true_tip();
        let error = desired - true_tip;
        let estimator = sup.servo().estimator();
        let diag = estimator.diagnostics();
        let omega = if out.command.mode == Mode::Run {
            SVector::from(out.command.omega)
        } else {
            SVector::zeros()
        };
        let record = StepRecord {
            k,
            t,
            desired,
            measured: Vector3::from(st.tip),
            error,
            q: *plant.q(),
            omega,
            j_hat: position_rows(estimator.jacobian()),
            j_true: plant.true_jacobian(),
            innovation: diag.innovation,
            lambda: diag.lambda,
            trace_p: diag.trace_p,
            now_ns: now,
            reading,
            output: out,
            status: st,
            true_tip,
        };
        let rate_limited = omega
            .iter()
            .zip(sup.servo().controller().rate_limits.iter())
            .any(|(w, lim)| w.abs() >= lim * (1.0 - 1e-12));
        if t >= 0.0 {
            acc.add(&record, rate_limited);
            stats.add(t, error.norm());
            if let (Some(tip), Some(target)) = (
                plant.true_orientation(),
                st.target_orientation.as_ref().and_then(quaternion),
            ) {
                turn_stats.add(t, jservo_model::so3::error(&target, &tip).norm());
            }
            match st.singularity {
                Singularity::Clear => {}
                Singularity::Slowing => singularity_steps.0 += 1,
                Singularity::Halted => singularity_steps.1 += 1,
            }
            let gram = weighted(sup.servo().controller(), &record.j_true).gram;
            // The exact σ_min only where it could be a new lowest (it never falls below the
            // floor; a non-finite matrix has neither): its iteration cost 5% of a run.
            if smallest_eigenvalue_psd3_floor(&gram).sqrt() < min_sigma.1 {
                let true_sigma = smallest_eigenvalue_psd3(&gram).max(0.0).sqrt();
                min_sigma.1 = min_sigma.1.min(true_sigma);
            }
            min_sigma.0 = min_sigma.0.min(st.sigma_min);
        }
        if let Err(e) = observer(&record) {
            return Ok(Err(e));
        }
        done = k + 1;
        let e = error.norm();
        if !e.is_finite() || e > DIVERGENCE_ERROR_M {
            diverged = true;
            break;
        }
        executed = plant.apply(&omega, ts).executed;
        for (i, l) in limits.iter().enumerate() {
            let q = plant.q()[i];
            let d = (q - l.lower).min(l.upper - q);
            if d.is_finite() && min_limit_distance.is_none_or(|(m, _)| d < m) {
                min_limit_distance = Some((d, i));
            }
        }
    }
    let t_end = done as f64 * ts - spec.excite_s;
    let final_error = (trajectory.sample(t_end).position - plant.true_tip()).norm();
    let estimator = sup.servo().estimator();
    let diag = estimator.diagnostics();
    let frames = sup.servo().frames();
    let j_final = (plant.true_jacobian() - position_rows(estimator.jacobian())).norm();
    let orientation_error_rad = match (
        plant.true_orientation(),
        sup.status()
            .target_orientation
            .as_ref()
            .and_then(quaternion),
    ) {
        (Some(tip), Some(target)) if M == POSE_ROWS => {
            Some(jservo_model::so3::error(&target, &tip).norm())
        }
        _ => None,
    };
    Ok(Ok(Summary {
        error_m: final_error,
        steady_rms_error_m: stats.steady_rms(),
        settle_s: spec.settle_s,
        time_to_1mm_s: (!diverged && final_error < 1e-3)
            .then(|| acc.last_above_1mm.map_or(0.0, |t| t + ts)),
        rms_error_after_1s_m: (acc.sum_sq_err_after_1s / acc.n_after_1s.max(1) as f64).sqrt(),
        max_error_after_1s_m: acc.max_err_after_1s,
        jacobian_error_fro_max: acc.max_jerr,
        jacobian_error_fro_rms: (acc.sum_sq_jerr / done.max(1) as f64).sqrt(),
        jacobian_error_fro_final: j_final,
        trace_p_max: acc.max_trace_p,
        lambda_max: acc.max_lambda,
        estimator_resets: sup.servo().resets(),
        estimator_updates: diag.updates,
        estimator_skips: diag.skips,
        estimator_rejections: frames.rejected,
        frames_dropped: frames.dropped,
        estimator_health: sup.status().health,
        unhealthy_s: sup.status().unhealthy_s,
        sensor_sigma_m: diag.sigma,
        stamp_delay_estimate_ms: sup.status().stamp_delay_estimate_ms,
        joint_clamps: plant.clamps(),
        min_limit_distance,
        joint_limited: plant.limited(),
        max_joint_rate: acc.max_rate,
        rate_limited_steps: acc.rate_limited,
        singularity_steps,
        min_sigma,
        orientation_error_rad,
        steady_rms_orientation_rad: if M == POSE_ROWS {
            turn_stats.steady_rms()
        } else {
            None
        },
        steps: done,
        diverged,
        progress: (sup.status().progress, sup.status().progress_cause),
        faults,
    }))
}

#[derive(Default)]
struct Accumulator {
    /// Task time of the last step 1 mm or more off.
    last_above_1mm: Option<f64>,
    sum_sq_err_after_1s: f64,
    n_after_1s: u64,
    max_err_after_1s: f64,
    max_jerr: f64,
    sum_sq_jerr: f64,
    max_trace_p: f64,
    max_lambda: f64,
    max_rate: f64,
    rate_limited: u64,
}

impl Accumulator {
    fn add<const N: usize>(&mut self, r: &StepRecord<N>, rate_limited: bool) {
        let e = r.error.norm();
        if e >= 1e-3 || e.is_nan() {
            self.last_above_1mm = Some(r.t);
        }
        if r.t >= 1.0 {
            self.sum_sq_err_after_1s += e * e;
            self.n_after_1s += 1;
            self.max_err_after_1s = self.max_err_after_1s.max(e);
        }
        let je = (r.j_true - r.j_hat).norm();
        self.max_jerr = self.max_jerr.max(je);
        self.sum_sq_jerr += je * je;
        self.max_trace_p = self.max_trace_p.max(r.trace_p);
        self.max_lambda = self.max_lambda.max(r.lambda);
        self.max_rate = self.max_rate.max(r.omega.amax());
        self.rate_limited += u64::from(rate_limited);
    }
}
