//! Online Jacobian estimators: from time-aligned samples (a tip frame and the joint positions at
//! the instant it was captured) to an estimate `Ĵ` of the M×n Jacobian of the task's
//! coordinates (3×n for the tip's position, 6×n for its pose; [`crate::task`]).
//!
//! `stkf` and `kf` are the anchored filters of [`anchored`] (the tip position in the state, each
//! reading used once). `stkf-paper` is the paper's filter on the velocity it measures,
//! `Υ = Δx/Δt` with `ω = Δq/Δt` over the interval between two frames ([`Pairing`]); `broyden`
//! takes the same pairs. All use fixed-size storage and never allocate in
//! [`Estimator::update`]; each one detects a non-finite or runaway state and resets to its
//! initial Jacobian (counted), and reports [`Diagnostics`].

pub mod anchored;
mod broyden;
pub mod dense;
pub mod kalman;

use std::sync::Arc;

use jservo_model::Kinematics;

use crate::task::Task;
use nalgebra::{SMatrix, SVector, Vector3};

pub use anchored::{Anchored, AnchoredConfig, AnchoredVariant};
pub use broyden::Broyden;
pub use dense::DenseAnchored;
pub use kalman::{FilterError, Kalman, KalmanConfig, Variant};

crate::named_enum! {
    /// The estimators a user can choose. The code is what the status carries on the wire.
    pub enum EstimatorKind: "estimator" {
        /// Strong Tracking Kalman Filter, tip position in the state, bounded covariance
        /// (default).
        Stkf = 0 => "stkf",
        /// The paper's STKF on measured tip velocities: only the fixes it cannot run without,
        /// no bound on P.
        StkfPaper = 1 => "stkf-paper",
        /// Conventional Kalman filter (λ = 1), tip position in the state.
        Kf = 2 => "kf",
        /// Rank-one Broyden update.
        Broyden = 3 => "broyden",
        /// No estimation: the nominal model's analytic Jacobian at the measured joints.
        Model = 4 => "model",
    }
}

/// What the robot did during one period (`M` task rows: 3 unless told otherwise; see
/// [`crate::task`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation<const N: usize, const M: usize = 3> {
    /// Joint rates actually executed (after clamping), rad/s or m/s.
    pub omega: SVector<f64, N>,
    /// Measured tip velocity `(χ(k+1) − χ(k)) / Ts`, m/s (and the orientation coordinates'
    /// rates in the pose task).
    pub tip_velocity: SVector<f64, M>,
    /// Measured joint positions at the end of the period (for the `model` estimator).
    pub q: SVector<f64, N>,
}

impl<const N: usize, const M: usize> Observation<N, M> {
    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        (self.omega.as_slice().iter())
            .chain(self.tip_velocity.as_slice())
            .chain(self.q.as_slice())
            .all(|v| v.is_finite())
    }
}

/// One time-aligned sample: a tip frame and where the joints were when it was captured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample<const N: usize, const M: usize = 3> {
    /// The measured tip in the task's coordinates, in the measurement frame.
    pub tip: SVector<f64, M>,
    /// The joint positions at the instant the tip was captured.
    pub q: SVector<f64, N>,
    /// That instant, seconds (any fixed origin).
    pub time: f64,
}

impl<const N: usize, const M: usize> Sample<N, M> {
    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.tip.iter().chain(self.q.iter()).all(|v| v.is_finite()) && self.time.is_finite()
    }
}

/// Turns samples into the velocity observations of the paper's filter and Broyden's update:
/// `Υ = Δx/Δt`, `ω = Δq/Δt` between the last sample used and a new one, taken only when the
/// joints have moved enough since that sample for the tip motion to stand above the sensor's
/// noise (`max(‖Ĵ Δq‖, ‖Δx‖) ≥ 4 σ`, and `‖Δq‖ / Δt` above the minimum rate), so pairs never
/// overlap and a slow or still robot accumulates motion instead of feeding noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pairing<const N: usize, const M: usize = 3> {
    start: Option<Sample<N, M>>,
    sigma: f64,
    min_rate: f64,
}

impl<const N: usize, const M: usize> Pairing<N, M> {
    /// Pairs for a sensor of noise `sigma` (m), ignoring rates below `min_rate`.
    pub fn new(sigma: f64, min_rate: f64) -> Self {
        Pairing {
            start: None,
            sigma,
            min_rate,
        }
    }

    /// The observation from the pair start to `s` (and `s` becomes the next start), or `None`
    /// while the motion since the start is within the noise.
    pub fn observe(
        &mut self,
        s: &Sample<N, M>,
        j_hat: &SMatrix<f64, M, N>,
    ) -> Option<Observation<N, M>> {
        let Some(start) = self.start else {
            self.start = Some(*s);
            return None;
        };
        let dt = s.time - start.time;
        let dq = s.q - start.q;
        // Not forward in time (or NaN): nothing to pair.
        if dt.is_nan() || dt <= 0.0 {
            return None;
        }
        // The motion the estimate predicts, or the motion measured (an estimate that is still
        // zero predicts none).
        let motion = (j_hat * dq).norm().max((s.tip - start.tip).norm());
        if motion < 4.0 * self.sigma || dq.norm() / dt < self.min_rate {
            return None;
        }
        self.start = Some(*s);
        Some(Observation {
            omega: dq / dt,
            tip_velocity: (s.tip - start.tip) / dt,
            q: s.q,
        })
    }

    /// Forgets the pair start (after a gap).
    pub fn forget(&mut self) {
        self.start = None;
    }
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The estimate was updated.
    Updated,
    /// The sample was refused as an outlier (chi-square gate); the state kept its prediction.
    Rejected,
    /// No information in this step (or non-finite input): nothing changed.
    Skipped,
    /// The state became non-finite or ran away and was reset to the initial Jacobian.
    Reset,
}

/// Diagnostics every estimator exposes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostics {
    /// Latest innovation of the position rows: the tip's surprise, `z − (p + Ĵ Δq)` in m for
    /// the anchored filters, `Υ − Ĵ ω` in m/s for the velocity-form ones.
    pub innovation: Vector3<f64>,
    /// Normalised innovation squared of the latest sample (anchored filters; 0 otherwise).
    pub nis: f64,
    /// The sensor noise the filter works with, metres (estimated online by default).
    pub sigma: f64,
    /// Samples refused as outliers.
    pub rejections: u64,
    /// Latest fading factor λ (1 for filters without one).
    pub lambda: f64,
    /// Trace of the covariance P (0 for estimators without one).
    pub trace_p: f64,
    /// Updates applied.
    pub updates: u64,
    /// Updates skipped for lack of excitation or non-finite input.
    pub skips: u64,
    /// Resets to the initial Jacobian (runaway, non-finite state, or requested).
    pub resets: u64,
}

impl Default for Diagnostics {
    fn default() -> Self {
        Diagnostics {
            innovation: Vector3::zeros(),
            nis: 0.0,
            sigma: 0.0,
            rejections: 0,
            lambda: 1.0,
            trace_p: 0.0,
            updates: 0,
            skips: 0,
            resets: 0,
        }
    }
}

/// The nominal model's analytic Jacobian at the measured joints (of the task's coordinates,
/// [`Task::jacobian`]).
///
/// It learns nothing, but its predictions are checked against the frames as the filters'
/// are, so a wrong model or a turned sensor shows in the health as `innovations-high`: each
/// frame's innovation `Δz − ½(J(q₁) + J(q₀)) Δq` (the position rows; the mean of the two ends'
/// Jacobians leaves a third-order error) is normalised by the noise it should have, two
/// frames' sensor noise plus [`MODEL_TOLERANCE`] of the predicted motion. The sensor's noise is
/// measured from the frames alone, whatever the model: the difference of consecutive velocities
/// `(z₂ − z₁)/a − (z₁ − z₀)/b` cancels any steady motion and has variance
/// `σ² (1/a² + (1/a + 1/b)² + 1/b²)` per axis.
pub struct ModelJacobian<const N: usize, const M: usize = 3> {
    kin: Arc<dyn Kinematics<N>>,
    task: Task,
    j: SMatrix<f64, M, N>,
    last: Option<Sample<N, M>>,
    /// The frame before `last`: position and time.
    before: Option<(Vector3<f64>, f64)>,
    /// The sensor's noise variance per axis as measured, m², and the frames it is from.
    noise: (f64, u64),
    diag: Diagnostics,
}

/// The share of the predicted motion a model may be wrong by and still count as consistent.
pub const MODEL_TOLERANCE: f64 = 0.05;
/// The sensor noise the model's check assumes at least, m.
pub const MODEL_NOISE_FLOOR_M: f64 = 1e-6;
/// Frames the measured sensor noise averages over (at most).
const MODEL_NOISE_WINDOW: f64 = 200.0;
/// Frames of noise measurement before the model's innovations are judged.
const MODEL_NOISE_FIRST: u64 = 10;

impl<const N: usize, const M: usize> ModelJacobian<N, M> {
    fn new(kin: Arc<dyn Kinematics<N>>, task: Task, j: SMatrix<f64, M, N>) -> Self {
        ModelJacobian {
            kin,
            task,
            j,
            last: None,
            before: None,
            noise: (0.0, 0),
            diag: Diagnostics::default(),
        }
    }

    /// Forgets the motion (a gap, a restart): the next frame starts the differences again.
    fn forget(&mut self) {
        self.last = None;
        self.before = None;
    }

    fn update(&mut self, s: &Sample<N, M>) -> Outcome {
        let Some(j) = self.task.jacobian(self.kin.as_ref(), &s.q, &s.tip) else {
            // A model without orientations in the pose task (refused at setup).
            self.diag.skips += 1;
            return Outcome::Skipped;
        };
        self.diag.nis = 0.0;
        if let Some(last) = self.last {
            let z = crate::task::position(&s.tip);
            let z1 = crate::task::position(&last.tip);
            let predicted = crate::task::position(&((self.j + j) * 0.5 * (s.q - last.q)));
            let innovation = (z - z1) - predicted;
            self.diag.innovation = innovation;
            let a = s.time - last.time;
            if let Some((z0, t0)) = self.before {
                let b = last.time - t0;
                if a > 0.0 && b > 0.0 {
                    let w = (z - z1) / a - (z1 - z0) / b;
                    let gain = 1.0 / (a * a) + (1.0 / a + 1.0 / b).powi(2) + 1.0 / (b * b);
                    let v = w.norm_squared() / (3.0 * gain);
                    if v.is_finite() {
                        let n = self.noise.1 + 1;
                        let window = (n as f64).min(MODEL_NOISE_WINDOW);
                        self.noise = (self.noise.0 + (v - self.noise.0) / window, n);
                    }
                }
            }
            self.before = (a > 0.0).then_some((z1, last.time));
            let var = self.noise.0.max(MODEL_NOISE_FLOOR_M * MODEL_NOISE_FLOOR_M);
            self.diag.sigma = var.sqrt();
            if self.noise.1 >= MODEL_NOISE_FIRST {
                let allowed = 2.0 * var + (MODEL_TOLERANCE * predicted.norm()).powi(2) / 3.0;
                self.diag.nis = innovation.norm_squared() / allowed;
            }
        }
        self.j = j;
        self.last = Some(*s);
        self.diag.updates += 1;
        Outcome::Updated
    }
}

/// One of the estimators, dispatched without allocation.
// The anchored filter is far larger than the others; boxing it would put a pointer chase (and an
// allocation at every switch) on the control path, so the enum stays flat.
#[allow(clippy::large_enum_variant)]
pub enum Estimator<const N: usize, const M: usize = 3> {
    /// `stkf` or `kf`.
    Anchored(Anchored<M, N>),
    /// `stkf-paper`, on velocity pairs.
    Kalman(Pairing<N, M>, Kalman<N, M>),
    /// `broyden`, on velocity pairs.
    Broyden(Pairing<N, M>, Broyden<N, M>),
    /// `model`.
    Model(ModelJacobian<N, M>),
}

/// Everything needed to build any estimator.
#[derive(Clone)]
pub struct EstimatorSetup<const N: usize> {
    /// Tuning of `stkf` and `kf` (its `sigma` is the sensor noise every estimator assumes).
    pub anchored: AnchoredConfig,
    /// Tuning of `stkf-paper` (and the minimum joint rate of the velocity pairs).
    pub kalman: KalmanConfig,
    /// Broyden gain γ.
    pub broyden_gain: f64,
    /// The nominal model, for `model`.
    pub nominal: Arc<dyn Kinematics<N>>,
    /// Nominal sampling time, seconds (the paper's filter's process noise is per step).
    pub ts: f64,
    /// The task's settings (the pose task's weight), for `model`'s Jacobian.
    pub task: Task,
}

/// A live change of one filter setting (`jservo estimator --set key=value`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FilterChange {
    /// The sensor's noise, m (None: estimate it online).
    SensorNoise(Option<f64>),
    /// The chi-square gate (0: none).
    OutlierGate(f64),
    /// Jacobian process noise per unit of joint motion.
    QMotion(f64),
}

/// The keys `FilterChange::parse` knows, for messages and `--help`.
pub const FILTER_KEYS: &str = "sensor-noise-m (metres or auto), outlier-gate (chi-square, 0 = \
                               none), q-motion ((m/rad)^2 per rad)";

impl FilterChange {
    /// `key=value`, checked: a value the filter cannot use is an error naming the key.
    pub fn parse(text: &str) -> Result<FilterChange, String> {
        let (key, value) = text
            .split_once('=')
            .ok_or_else(|| format!("expected key=value, got `{text}`; keys: {FILTER_KEYS}"))?;
        let (key, value) = (key.trim(), value.trim());
        let number = |lo: f64, hi: f64| -> Result<f64, String> {
            let v: f64 = value
                .parse()
                .map_err(|_| format!("{key}: `{value}` is not a number"))?;
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(v)
            } else {
                Err(format!("{key} must be within {lo}..={hi}, got {value}"))
            }
        };
        match key {
            "sensor-noise-m" if value == "auto" => Ok(FilterChange::SensorNoise(None)),
            "sensor-noise-m" => {
                let (lo, hi) = anchored::SIGMA_RANGE;
                number(lo, hi).map(|v| FilterChange::SensorNoise(Some(v)))
            }
            "outlier-gate" => number(0.0, 1e9).map(FilterChange::OutlierGate),
            "q-motion" => number(0.0, 100.0).map(FilterChange::QMotion),
            _ => Err(format!(
                "unknown filter setting `{key}`; keys: {FILTER_KEYS}"
            )),
        }
    }

    /// The settings after the change.
    pub fn apply(self, cfg: &AnchoredConfig) -> AnchoredConfig {
        let mut c = *cfg;
        match self {
            FilterChange::SensorNoise(Some(s)) => {
                c.sigma = s;
                c.adapt_sigma = false;
            }
            FilterChange::SensorNoise(None) => c.adapt_sigma = true,
            FilterChange::OutlierGate(g) => c.gate = g,
            FilterChange::QMotion(q) => c.q_motion = q,
        }
        c
    }
}

impl std::fmt::Display for FilterChange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FilterChange::SensorNoise(Some(s)) => write!(f, "sensor-noise-m = {s} m"),
            FilterChange::SensorNoise(None) => write!(f, "sensor-noise-m = auto (estimated)"),
            FilterChange::OutlierGate(g) => write!(f, "outlier-gate = {g}"),
            FilterChange::QMotion(q) => write!(f, "q-motion = {q}"),
        }
    }
}

impl<const N: usize, const M: usize> Estimator<N, M> {
    /// Builds estimator `kind` starting from Jacobian `j0`.
    pub fn new(kind: EstimatorKind, setup: &EstimatorSetup<N>, j0: SMatrix<f64, M, N>) -> Self {
        let pairing = || Pairing::new(setup.anchored.sigma, setup.kalman.min_excitation);
        match kind {
            EstimatorKind::Stkf => {
                Estimator::Anchored(Anchored::new(AnchoredVariant::Stkf, setup.anchored, j0))
            }
            EstimatorKind::Kf => {
                Estimator::Anchored(Anchored::new(AnchoredVariant::Kf, setup.anchored, j0))
            }
            EstimatorKind::StkfPaper => Estimator::Kalman(
                pairing(),
                Kalman::new(Variant::StkfPaper, setup.kalman, j0, setup.ts),
            ),
            EstimatorKind::Broyden => Estimator::Broyden(
                pairing(),
                Broyden::new(
                    j0,
                    setup.broyden_gain,
                    setup.kalman.min_excitation,
                    setup.kalman.max_jacobian_entry,
                ),
            ),
            EstimatorKind::Model => Estimator::Model(ModelJacobian::new(
                Arc::clone(&setup.nominal),
                setup.task,
                j0,
            )),
        }
    }

    /// Which estimator this is.
    pub fn kind(&self) -> EstimatorKind {
        match self {
            Estimator::Anchored(a) => match a.variant() {
                AnchoredVariant::Stkf => EstimatorKind::Stkf,
                AnchoredVariant::Kf => EstimatorKind::Kf,
            },
            Estimator::Kalman(..) => EstimatorKind::StkfPaper,
            Estimator::Broyden(..) => EstimatorKind::Broyden,
            Estimator::Model(_) => EstimatorKind::Model,
        }
    }

    /// One time-aligned sample. Never allocates.
    pub fn update(&mut self, s: &Sample<N, M>) -> Outcome {
        if !s.is_finite() {
            self.skip();
            return Outcome::Skipped;
        }
        match self {
            Estimator::Anchored(a) => a.update(&s.tip, &s.q),
            Estimator::Kalman(pairs, k) => match pairs.observe(s, k.jacobian()) {
                Some(obs) => k.update(&obs),
                None => Outcome::Skipped,
            },
            Estimator::Broyden(pairs, b) => match pairs.observe(s, b.jacobian()) {
                Some(obs) => b.update(&obs),
                None => Outcome::Skipped,
            },
            Estimator::Model(m) => m.update(s),
        }
    }

    fn skip(&mut self) {
        match self {
            Estimator::Anchored(_) => {}
            Estimator::Kalman(_, k) => k.count_skip(),
            Estimator::Broyden(_, b) => b.count_skip(),
            Estimator::Model(m) => m.diag.skips += 1,
        }
    }

    /// Forgets the last sample (after a gap in the readings): the next one starts afresh.
    pub fn forget(&mut self) {
        match self {
            Estimator::Anchored(a) => a.forget(),
            Estimator::Kalman(pairs, _) | Estimator::Broyden(pairs, _) => pairs.forget(),
            Estimator::Model(m) => m.forget(),
        }
    }

    /// The filtered tip position at the last sample, where the estimator keeps one.
    pub fn position(&self) -> Option<SVector<f64, M>> {
        match self {
            Estimator::Anchored(a) => a.position().copied(),
            _ => None,
        }
    }

    /// The current estimate `Ĵ`.
    pub fn jacobian(&self) -> &SMatrix<f64, M, N> {
        match self {
            Estimator::Anchored(a) => a.jacobian(),
            Estimator::Kalman(_, k) => k.jacobian(),
            Estimator::Broyden(_, b) => b.jacobian(),
            Estimator::Model(m) => &m.j,
        }
    }

    /// Diagnostics of the latest step.
    pub fn diagnostics(&self) -> &Diagnostics {
        match self {
            Estimator::Anchored(a) => a.diagnostics(),
            Estimator::Kalman(_, k) => k.diagnostics(),
            Estimator::Broyden(_, b) => b.diagnostics(),
            Estimator::Model(m) => &m.diag,
        }
    }

    /// Back to the initial Jacobian (counted as a reset).
    pub fn reset(&mut self) {
        match self {
            Estimator::Anchored(a) => a.reset(),
            Estimator::Kalman(_, k) => k.reset(),
            Estimator::Broyden(_, b) => b.reset(),
            Estimator::Model(m) => m.diag.resets += 1,
        }
    }
}

#[cfg(test)]
mod tests;
