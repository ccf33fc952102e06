//! Online Jacobian estimators: from executed joint rates and measured tip velocities to an
//! estimate `Ĵ` of the 3×n tip Jacobian.
//!
//! All estimators use fixed-size storage and never allocate in [`Estimator::update`]. Each one
//! skips the update when the joint rate carries no information, detects a non-finite or runaway
//! state and resets to its initial Jacobian (counted), and reports [`Diagnostics`].

mod broyden;
pub mod dense;
pub mod kalman;

use std::sync::Arc;

use jservo_model::Kinematics;
use nalgebra::{SMatrix, SVector, Vector3};

pub use broyden::Broyden;
pub use kalman::{FilterError, Kalman, KalmanConfig, Variant};

crate::named_enum! {
    /// The estimators a user can choose. The code is what the status carries on the wire.
    pub enum EstimatorKind: "estimator" {
        /// Strong Tracking Kalman Filter with bounded covariance (default).
        Stkf = 0 => "stkf",
        /// The paper's STKF: only the fixes it cannot run without, no bound on P.
        StkfPaper = 1 => "stkf-paper",
        /// Conventional Kalman filter (λ = 1, fixed Q).
        Kf = 2 => "kf",
        /// Rank-one Broyden update.
        Broyden = 3 => "broyden",
        /// No estimation: the nominal model's analytic Jacobian at the measured joints.
        Model = 4 => "model",
    }
}

/// What the robot did during one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation<const N: usize> {
    /// Joint rates actually executed (after clamping), rad/s or m/s.
    pub omega: SVector<f64, N>,
    /// Measured tip velocity `(χ(k+1) − χ(k)) / Ts`, m/s.
    pub tip_velocity: Vector3<f64>,
    /// Measured joint positions at the end of the period (for the `model` estimator).
    pub q: SVector<f64, N>,
}

impl<const N: usize> Observation<N> {
    /// Whether every number is finite.
    pub fn is_finite(&self) -> bool {
        self.omega.iter().all(|v| v.is_finite())
            && self.tip_velocity.iter().all(|v| v.is_finite())
            && self.q.iter().all(|v| v.is_finite())
    }
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The estimate was updated.
    Updated,
    /// No information in this step (or non-finite input): nothing changed.
    Skipped,
    /// The state became non-finite or ran away and was reset to the initial Jacobian.
    Reset,
}

/// Diagnostics every estimator exposes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostics {
    /// Latest innovation `Υ − Ĵ ω`, m/s.
    pub innovation: Vector3<f64>,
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
            lambda: 1.0,
            trace_p: 0.0,
            updates: 0,
            skips: 0,
            resets: 0,
        }
    }
}

/// The nominal model's analytic Jacobian at the measured joints.
pub struct ModelJacobian<const N: usize> {
    kin: Arc<dyn Kinematics<N>>,
    j: SMatrix<f64, 3, N>,
    diag: Diagnostics,
}

impl<const N: usize> ModelJacobian<N> {
    fn update(&mut self, obs: &Observation<N>) -> Outcome {
        if !obs.is_finite() {
            self.diag.skips += 1;
            return Outcome::Skipped;
        }
        self.diag.innovation = obs.tip_velocity - self.j * obs.omega;
        self.j = self.kin.jacobian(&obs.q);
        self.diag.updates += 1;
        Outcome::Updated
    }
}

/// One of the estimators, dispatched without allocation.
// The Kalman variant is far larger than the others; boxing it would put a pointer chase (and an
// allocation at every switch) on the control path, so the enum stays flat.
#[allow(clippy::large_enum_variant)]
pub enum Estimator<const N: usize> {
    /// `stkf`, `stkf-paper` or `kf`.
    Kalman(Kalman<N>),
    /// `broyden`.
    Broyden(Broyden<N>),
    /// `model`.
    Model(ModelJacobian<N>),
}

/// Everything needed to build any estimator.
#[derive(Clone)]
pub struct EstimatorSetup<const N: usize> {
    /// Filter tuning (used by the Kalman filters and for the excitation threshold).
    pub kalman: KalmanConfig,
    /// Broyden gain γ.
    pub broyden_gain: f64,
    /// The nominal model, for `model`.
    pub nominal: Arc<dyn Kinematics<N>>,
    /// Sampling time, seconds.
    pub ts: f64,
}

impl<const N: usize> Estimator<N> {
    /// Builds estimator `kind` starting from Jacobian `j0`.
    pub fn new(kind: EstimatorKind, setup: &EstimatorSetup<N>, j0: SMatrix<f64, 3, N>) -> Self {
        let kalman = |variant| Estimator::Kalman(Kalman::new(variant, setup.kalman, j0, setup.ts));
        match kind {
            EstimatorKind::Stkf => kalman(Variant::Stkf),
            EstimatorKind::StkfPaper => kalman(Variant::StkfPaper),
            EstimatorKind::Kf => kalman(Variant::Kf),
            EstimatorKind::Broyden => Estimator::Broyden(Broyden::new(
                j0,
                setup.broyden_gain,
                setup.kalman.min_excitation,
                setup.kalman.max_jacobian_entry,
            )),
            EstimatorKind::Model => Estimator::Model(ModelJacobian {
                kin: Arc::clone(&setup.nominal),
                j: j0,
                diag: Diagnostics::default(),
            }),
        }
    }

    /// Which estimator this is.
    pub fn kind(&self) -> EstimatorKind {
        match self {
            Estimator::Kalman(k) => match k.variant() {
                Variant::Stkf => EstimatorKind::Stkf,
                Variant::StkfPaper => EstimatorKind::StkfPaper,
                Variant::Kf => EstimatorKind::Kf,
            },
            Estimator::Broyden(_) => EstimatorKind::Broyden,
            Estimator::Model(_) => EstimatorKind::Model,
        }
    }

    /// One estimation step. Never allocates.
    pub fn update(&mut self, obs: &Observation<N>) -> Outcome {
        match self {
            Estimator::Kalman(k) => k.update(obs),
            Estimator::Broyden(b) => b.update(obs),
            Estimator::Model(m) => m.update(obs),
        }
    }

    /// The current estimate `Ĵ`.
    pub fn jacobian(&self) -> &SMatrix<f64, 3, N> {
        match self {
            Estimator::Kalman(k) => k.jacobian(),
            Estimator::Broyden(b) => b.jacobian(),
            Estimator::Model(m) => &m.j,
        }
    }

    /// Diagnostics of the latest step.
    pub fn diagnostics(&self) -> &Diagnostics {
        match self {
            Estimator::Kalman(k) => k.diagnostics(),
            Estimator::Broyden(b) => b.diagnostics(),
            Estimator::Model(m) => &m.diag,
        }
    }

    /// Back to the initial Jacobian (counted as a reset).
    pub fn reset(&mut self) {
        match self {
            Estimator::Kalman(k) => k.reset(),
            Estimator::Broyden(b) => b.reset(),
            Estimator::Model(m) => m.diag.resets += 1,
        }
    }
}

#[cfg(test)]
mod tests;
