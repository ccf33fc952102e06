//! The offline simulator: estimator + controller + simulated plant in one loop on simulated
//! time. Deterministic for a given seed, much faster than real time, and pure: each step is
//! handed to an observer (the client writes it to CSV), nothing here does I/O.

use std::fmt;
use std::sync::Arc;

use jservo_model::sim::PlantOptionError;
use jservo_model::{Kinematics, ModelKind, PlantOptions, SimPlant, YoubotQ, YOUBOT_DOF};
use nalgebra::{SMatrix, Vector3};

use crate::controller::{ConfigError, ControllerConfig};
use crate::defaults;
use crate::estimator::{EstimatorKind, EstimatorSetup, KalmanConfig};
use crate::metrics::GoalStats;
use crate::servo::{Servo, ServoInput};
use crate::trajectory::{Trajectory, PAPER_TARGET};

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
    /// Filter tuning.
    pub kalman: KalmanConfig,
    /// The steady-state error window starts this many seconds into the run.
    pub settle_s: f64,
}

impl SimSpec {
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
            settle_s: defaults::SETTLE_S,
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
    /// A controller setting.
    Controller(ConfigError),
    /// A plant option.
    Plant(PlantOptionError),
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
            SimError::Controller(e) => e.fmt(f),
            SimError::Plant(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for SimError {}

/// One simulated step, as handed to the observer.
#[derive(Debug, Clone, Copy)]
pub struct StepRecord {
    /// Step index.
    pub k: u64,
    /// Simulated time, seconds.
    pub t: f64,
    /// Desired tip.
    pub desired: Vector3<f64>,
    /// Measured tip (what the controller saw).
    pub measured: Vector3<f64>,
    /// True error `desired − true tip` (no noise, no delay).
    pub error: Vector3<f64>,
    /// Joint positions.
    pub q: YoubotQ,
    /// Commanded joint rates.
    pub omega: YoubotQ,
    /// The estimate used for this step's command.
    pub j_hat: SMatrix<f64, 3, YOUBOT_DOF>,
    /// The plant's true Jacobian, in the measurement frame.
    pub j_true: SMatrix<f64, 3, YOUBOT_DOF>,
    /// Innovation `Υ − Ĵ ω`.
    pub innovation: Vector3<f64>,
    /// Fading factor λ.
    pub lambda: f64,
    /// Trace of P.
    pub trace_p: f64,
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
    /// Joint-steps stopped at a limit.
    pub joint_clamps: u64,
    /// Largest commanded joint rate (any joint).
    pub max_joint_rate: f64,
    /// Steps that hit the joint-rate limit.
    pub rate_limited_steps: u64,
    /// Steps simulated.
    pub steps: u64,
    /// The error grew past [`DIVERGENCE_ERROR_M`] or the command became non-finite; the run was
    /// stopped there.
    pub diverged: bool,
}

/// Runs one experiment, handing each step to `observer`. An observer error stops the run and is
/// returned as is.
pub fn run<E>(
    spec: &SimSpec,
    mut observer: impl FnMut(&StepRecord) -> Result<(), E>,
) -> Result<Result<Summary, E>, SimError> {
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
    let ts = 1.0 / spec.rate_hz;
    let mut controller = ControllerConfig::<YOUBOT_DOF>::new(spec.kp[0], spec.max_rate);
    controller.kp = Vector3::from(spec.kp);
    controller.feedforward = spec.feedforward;
    controller.validate().map_err(SimError::Controller)?;

    let q0 = YoubotQ::zeros();
    let mut plant = SimPlant::new(Box::new(spec.plant.model.build()), q0, &spec.plant)
        .map_err(SimError::Plant)?;
    let nominal: Arc<dyn Kinematics<YOUBOT_DOF>> = Arc::new(spec.nominal.build());
    let j0 = nominal.jacobian(&q0);
    let setup = EstimatorSetup {
        kalman: spec.kalman,
        broyden_gain: 1.0,
        nominal,
        ts,
    };
    let mut servo = Servo::new(spec.estimator, setup, controller, j0);
    let trajectory = spec.scenario.trajectory();

    let steps = (spec.duration_s * spec.rate_hz).round() as u64;
    let mut acc = Accumulator::default();
    let mut stats = GoalStats::new(spec.settle_s);
    let mut executed = YoubotQ::zeros();
    let mut diverged = false;
    let mut done = 0;
    for k in 0..steps {
        let t = k as f64 * ts;
        let setpoint = trajectory.sample(t);
        let measured = plant.measure();
        let out = servo.step(
            &ServoInput {
                tip: measured,
                q: *plant.q(),
                executed,
                target: setpoint.position,
                target_velocity: setpoint.velocity,
            },
            ts,
        );
        let error = setpoint.position - plant.true_tip();
        let j_hat = *servo.estimator().jacobian();
        let j_true = plant.true_jacobian();
        let diag = servo.estimator().diagnostics();
        let record = StepRecord {
            k,
            t,
            desired: setpoint.position,
            measured,
            error,
            q: *plant.q(),
            omega: out.control.omega,
            j_hat,
            j_true,
            innovation: diag.innovation,
            lambda: diag.lambda,
            trace_p: diag.trace_p,
        };
        acc.add(&record, out.control.rate_scale < 1.0);
        stats.add(t, error.norm());
        if let Err(e) = observer(&record) {
            return Ok(Err(e));
        }
        done = k + 1;
        let e = error.norm();
        if !e.is_finite() || e > DIVERGENCE_ERROR_M || out.control.held {
            diverged = true;
            break;
        }
        executed = plant.apply(&out.control.omega, ts).executed;
    }
    let t_end = done as f64 * ts;
    let final_error = (trajectory.sample(t_end).position - plant.true_tip()).norm();
    let diag = servo.estimator().diagnostics();
    let j_final = (plant.true_jacobian() - servo.estimator().jacobian()).norm();
    Ok(Ok(Summary {
        error_m: final_error,
        steady_rms_error_m: stats.steady_rms(),
        settle_s: spec.settle_s,
        time_to_1mm_s: (!diverged && final_error < 1e-3)
            .then(|| acc.last_above_1mm.map_or(0.0, |k| (k + 1) as f64 * ts)),
        rms_error_after_1s_m: (acc.sum_sq_err_after_1s / acc.n_after_1s.max(1) as f64).sqrt(),
        max_error_after_1s_m: acc.max_err_after_1s,
        jacobian_error_fro_max: acc.max_jerr,
        jacobian_error_fro_rms: (acc.sum_sq_jerr / done.max(1) as f64).sqrt(),
        jacobian_error_fro_final: j_final,
        trace_p_max: acc.max_trace_p,
        lambda_max: acc.max_lambda,
        estimator_resets: diag.resets,
        estimator_updates: diag.updates,
        estimator_skips: diag.skips,
        joint_clamps: plant.clamps(),
        max_joint_rate: acc.max_rate,
        rate_limited_steps: acc.rate_limited,
        steps: done,
        diverged,
    }))
}

#[derive(Default)]
struct Accumulator {
    last_above_1mm: Option<u64>,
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
    fn add(&mut self, r: &StepRecord, rate_limited: bool) {
        let e = r.error.norm();
        if e >= 1e-3 || e.is_nan() {
            self.last_above_1mm = Some(r.k);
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
