//! The classic rank-one Broyden update: `Ĵ += γ (Υ − Ĵ ω) ωᵀ / (ωᵀ ω)`.

use nalgebra::SMatrix;

use super::{Diagnostics, Observation, Outcome};

/// Broyden's Jacobian estimator.
#[derive(Debug, Clone)]
pub struct Broyden<const N: usize, const M: usize = 3> {
    j0: SMatrix<f64, M, N>,
    j: SMatrix<f64, M, N>,
    gain: f64,
    min_excitation: f64,
    max_entry: f64,
    diag: Diagnostics,
}

impl<const N: usize, const M: usize> Broyden<N, M> {
    /// Starts from `j0` with gain `gain` (1 = the classic secant update).
    pub fn new(j0: SMatrix<f64, M, N>, gain: f64, min_excitation: f64, max_entry: f64) -> Self {
        Broyden {
            j0,
            j: j0,
            gain,
            min_excitation,
            max_entry,
            diag: Diagnostics::default(),
        }
    }

    /// The current estimate.
    pub fn jacobian(&self) -> &SMatrix<f64, M, N> {
        &self.j
    }

    /// Diagnostics of the latest step.
    pub fn diagnostics(&self) -> &Diagnostics {
        &self.diag
    }

    /// Counts a sample that could not be used.
    pub fn count_skip(&mut self) {
        self.diag.skips += 1;
    }

    /// Back to the initial Jacobian (counted).
    pub fn reset(&mut self) {
        self.j = self.j0;
        self.diag.resets += 1;
    }

    /// One secant update.
    pub fn update(&mut self, obs: &Observation<N, M>) -> Outcome {
        let w = &obs.omega;
        let ww = w.norm_squared();
        if !obs.is_finite() || ww.sqrt() < self.min_excitation {
            self.diag.skips += 1;
            return Outcome::Skipped;
        }
        let v = obs.tip_velocity - self.j * w;
        self.diag.innovation = crate::task::position(&v);
        self.j += (v * w.transpose()) * (self.gain / ww);
        if self
            .j
            .iter()
            .any(|x| !x.is_finite() || x.abs() > self.max_entry)
        {
            self.reset();
            return Outcome::Reset;
        }
        self.diag.updates += 1;
        Outcome::Updated
    }
}
