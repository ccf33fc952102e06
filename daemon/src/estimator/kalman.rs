//! The Kalman-filter Jacobian estimators (`stkf`, `stkf-paper`, `kf`) in one block-structured
//! implementation.
//!
//! State `x = vec_row(J)` (3n entries), measurement `Υ = H x + noise` with
//! `H = blockdiag(ωᵀ, ωᵀ, ωᵀ)`. Instead of multiplying 3n×3n matrices by a mostly-zero H, the
//! covariance is kept as a 3×3 grid of n×n blocks `P[i][j]` (row i of J against row j), and every
//! product with H becomes a block times ω:
//!
//! ```text
//! u_ij = P⁻_ij ω           (P⁻ Hᵀ, block row i, column j)
//! S_ij = ωᵀ u_ij + R δ_ij   (H P⁻ Hᵀ + R, 3×3)
//! K_i  = [u_i0 u_i1 u_i2] S⁻¹             (n×3)
//! P_ij = P⁻_ij − K_i [u_j0 u_j1 u_j2]ᵀ     (I − K H) P⁻
//! ```
//!
//! The strong-tracking parts follow `shared/stkf-notes.md`: fading factor
//! `λ = max(1, tr N / tr M)` with `N = V − H Q Hᵀ − β R`, `M = H P Hᵀ`, applied in the prediction
//! `P⁻ = λ P + Q`, and the adaptive process noise `Q = K Ĉ Kᵀ` from a window of innovations.
//!
//! **Covariance bound (`stkf`, the default).** Only 3 of the 3n directions are observed per step,
//! yet λ inflates all of them, so the paper's filter winds P up without limit. The bounded filter
//! limits the *inflation* `Δ = (λ − 1) P + Q` rather than the covariance itself:
//!
//! ```text
//! P⁻ = P + D Δ D,   D_kk = min(1, sqrt((p_max − P_kk) / Δ_kk))
//! ```
//!
//! so every diagonal entry of `P⁻` ends at most `p_max` (by default the initial `P0`), `D Δ D` stays
//! positive semi-definite, and `P⁻ ≥ P` in the Loewner order. That last property is what keeps the
//! estimate stable: for a constant Jacobian and exact measurements the prior error's norm in the
//! `P⁻⁻¹` metric can then never grow, so `‖J − Ĵ‖² ≤ tr(P⁻) · (initial value) ≤ 3n p_max · …`.
//! (Shrinking `P⁻` instead — capping it by a congruence after the prediction — breaks that, and in
//! tests the estimate then blew up whenever the rank-3 adaptive Q dominated the capped P.)
//! Because the update only shrinks P, the bound on `P⁻` bounds the posterior too, and the gain is
//! always computed from a bounded covariance (a near-zero ω can no longer produce a huge gain).

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::{Diagnostics, Observation, Outcome};

/// Most innovations the adaptive-Q window can hold.
pub const MAX_WINDOW: usize = 128;

/// Which of the three filters this is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// Strong tracking with the covariance bound (the default).
    Stkf,
    /// Strong tracking as printed, with only the fixes it cannot run without.
    StkfPaper,
    /// Conventional Kalman filter: λ = 1, fixed Q.
    Kf,
}

/// Tuning of the Kalman-filter estimators. Defaults from `shared/stkf-notes.md`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanConfig {
    /// Initial covariance `P0 = p0 · I`.
    pub p0: f64,
    /// Measurement noise `R = r · I` on the tip velocity, (m/s)².
    pub r: f64,
    /// Fixed process noise of the conventional KF per second: `Q = q_rate · Ts · I`.
    pub q_rate: f64,
    /// Forgetting factor of the innovation covariance V (paper: 0.95).
    pub rho: f64,
    /// Softening factor β on R in N.
    pub beta: f64,
    /// Innovations averaged for the adaptive Q (`Ĉ`), 1..=[`MAX_WINDOW`].
    pub window: usize,
    /// Cap on the diagonal of P for the bounded filter, as a multiple of `p0`.
    pub bound_factor: f64,
    /// Below this joint-rate norm the step carries no information and the update is skipped.
    pub min_excitation: f64,
    /// A covariance trace above this counts as runaway and resets the filter.
    pub max_trace_p: f64,
    /// A Jacobian entry larger than this (in magnitude) counts as runaway and resets the filter.
    pub max_jacobian_entry: f64,
}

impl Default for KalmanConfig {
    fn default() -> Self {
        KalmanConfig {
            p0: 1e-2,
            r: 1e-6,
            q_rate: 1e-3,
            rho: 0.95,
            beta: 1.0,
            window: 20,
            bound_factor: 1.0,
            min_excitation: 1e-6,
            max_trace_p: 1e200,
            max_jacobian_entry: 1e6,
        }
    }
}

type Block<const N: usize> = SMatrix<f64, N, N>;
type Grid<const N: usize> = [[Block<N>; 3]; 3];

/// A Kalman-filter Jacobian estimator with fixed-size storage.
#[derive(Debug, Clone)]
pub struct Kalman<const N: usize> {
    variant: Variant,
    config: KalmanConfig,
    /// Process noise per step of the conventional KF.
    q_fixed: f64,
    j0: SMatrix<f64, 3, N>,
    j: SMatrix<f64, 3, N>,
    p: Grid<N>,
    q: Grid<N>,
    v_cov: Matrix3<f64>,
    started: bool,
    window: [Vector3<f64>; MAX_WINDOW],
    window_len: usize,
    window_head: usize,
    diag: Diagnostics,
}

fn scaled_identity<const N: usize>(s: f64) -> Grid<N> {
    let mut g = [[Block::<N>::zeros(); 3]; 3];
    for (i, row) in g.iter_mut().enumerate() {
        row[i] = Block::<N>::identity() * s;
    }
    g
}

fn grid_trace<const N: usize>(g: &Grid<N>) -> f64 {
    (0..3).map(|i| g[i][i].trace()).sum()
}

impl<const N: usize> Kalman<N> {
    /// A filter starting from the Jacobian estimate `j0`; `ts` is the sampling time in seconds.
    pub fn new(variant: Variant, config: KalmanConfig, j0: SMatrix<f64, 3, N>, ts: f64) -> Self {
        let mut k = Kalman {
            variant,
            config: KalmanConfig {
                window: config.window.clamp(1, MAX_WINDOW),
                ..config
            },
            q_fixed: config.q_rate * ts,
            j0,
            j: j0,
            p: scaled_identity(config.p0),
            q: [[Block::<N>::zeros(); 3]; 3],
            v_cov: Matrix3::zeros(),
            started: false,
            window: [Vector3::zeros(); MAX_WINDOW],
            window_len: 0,
            window_head: 0,
            diag: Diagnostics::default(),
        };
        k.restart();
        k
    }

    /// Back to the initial estimate and covariance (counters are kept).
    fn restart(&mut self) {
        self.j = self.j0;
        self.p = scaled_identity(self.config.p0);
        self.q = match self.variant {
            Variant::Kf => scaled_identity(self.q_fixed),
            Variant::Stkf | Variant::StkfPaper => [[Block::<N>::zeros(); 3]; 3],
        };
        self.v_cov = Matrix3::zeros();
        self.started = false;
        self.window_len = 0;
        self.window_head = 0;
        self.diag.lambda = 1.0;
        self.diag.trace_p = grid_trace(&self.p);
    }

    /// Resets to the initial estimate on request (counted as a reset).
    pub fn reset(&mut self) {
        self.restart();
        self.diag.resets += 1;
    }

    /// Which filter this is.
    pub fn variant(&self) -> Variant {
        self.variant
    }

    /// The current estimate.
    pub fn jacobian(&self) -> &SMatrix<f64, 3, N> {
        &self.j
    }

    /// Diagnostics of the latest step.
    pub fn diagnostics(&self) -> &Diagnostics {
        &self.diag
    }

    /// The covariance, as a 3×3 grid of n×n blocks.
    pub fn covariance(&self) -> &[[SMatrix<f64, N, N>; 3]; 3] {
        &self.p
    }

    fn adaptive(&self) -> bool {
        self.variant != Variant::Kf
    }

    /// One filter step with the executed joint rates and the measured tip velocity.
    pub fn update(&mut self, obs: &Observation<N>) -> Outcome {
        let w = &obs.omega;
        if !obs.is_finite() || w.norm() < self.config.min_excitation {
            self.diag.skips += 1;
            return Outcome::Skipped;
        }
        let r = self.config.r;
        let v = obs.tip_velocity - self.j * w;
        self.diag.innovation = v;

        // Prediction: P⁻ = λ P + Q (strong tracking) or P + Q (conventional).
        let lambda = if self.adaptive() {
            self.push_innovation(&v);
            let vv = v * v.transpose();
            self.v_cov = if self.started {
                (self.v_cov * self.config.rho + vv) / (1.0 + self.config.rho)
            } else {
                vv
            };
            self.started = true;
            let tr_m: f64 = (0..3).map(|i| w.dot(&(self.p[i][i] * w))).sum();
            let tr_hqh: f64 = (0..3).map(|i| w.dot(&(self.q[i][i] * w))).sum();
            let tr_n = self.v_cov.trace() - tr_hqh - self.config.beta * 3.0 * r;
            if tr_m > f64::MIN_POSITIVE {
                (tr_n / tr_m).max(1.0)
            } else {
                1.0
            }
        } else {
            1.0
        };
        self.diag.lambda = lambda;
        self.inflate(lambda);

        // Gain: K_i = [u_i0 u_i1 u_i2] S⁻¹ with u_ij = P⁻_ij ω.
        let mut u = [[SVector::<f64, N>::zeros(); 3]; 3];
        let mut s = Matrix3::<f64>::identity() * r;
        for i in 0..3 {
            for jj in 0..3 {
                u[i][jj] = self.p[i][jj] * w;
            }
        }
        for i in 0..3 {
            for jj in i..3 {
                let sij = w.dot(&u[i][jj]);
                s[(i, jj)] += sij;
                if i != jj {
                    s[(jj, i)] += sij;
                }
            }
        }
        let Some(s_inv) = s.cholesky().map(|c| c.inverse()) else {
            // S ≥ R > 0 in exact arithmetic; only a broken covariance gets here.
            self.runaway();
            return Outcome::Reset;
        };
        let mut gain = [SMatrix::<f64, N, 3>::zeros(); 3];
        for (i, k) in gain.iter_mut().enumerate() {
            let ui = SMatrix::<f64, N, 3>::from_columns(&u[i]);
            *k = ui * s_inv;
        }

        // State and covariance update.
        for (i, k) in gain.iter().enumerate() {
            let dx = k * v;
            for c in 0..N {
                self.j[(i, c)] += dx[c];
            }
        }
        for i in 0..3 {
            for jj in i..3 {
                let uj = SMatrix::<f64, N, 3>::from_columns(&u[jj]);
                let mut pij = self.p[i][jj] - gain[i] * uj.transpose();
                if i == jj {
                    pij = (pij + pij.transpose()) * 0.5;
                } else {
                    self.p[jj][i] = pij.transpose();
                }
                self.p[i][jj] = pij;
            }
        }

        // Adaptive process noise for the next step: Q = K Ĉ Kᵀ.
        if self.adaptive() {
            let c_hat = self.innovation_covariance();
            for i in 0..3 {
                let kc = gain[i] * c_hat;
                for jj in i..3 {
                    let qij = kc * gain[jj].transpose();
                    if i != jj {
                        self.q[jj][i] = qij.transpose();
                    }
                    self.q[i][jj] = qij;
                }
            }
        }

        self.diag.trace_p = grid_trace(&self.p);
        if self.is_runaway() {
            self.runaway();
            return Outcome::Reset;
        }
        self.diag.updates += 1;
        Outcome::Updated
    }

    fn push_innovation(&mut self, v: &Vector3<f64>) {
        self.window[self.window_head] = *v;
        self.window_head = (self.window_head + 1) % self.config.window;
        self.window_len = (self.window_len + 1).min(self.config.window);
    }

    fn innovation_covariance(&self) -> Matrix3<f64> {
        let mut c = Matrix3::zeros();
        for v in &self.window[..self.window_len] {
            c += v * v.transpose();
        }
        c / self.window_len.max(1) as f64
    }

    /// Prediction `P⁻ = P + D Δ D` with `Δ = (λ − 1) P + Q`; `D = I` unless the filter is bounded.
    fn inflate(&mut self, lambda: f64) {
        let mut d = [SVector::<f64, N>::repeat(1.0); 3];
        if self.variant == Variant::Stkf {
            let p_max = self.config.p0 * self.config.bound_factor;
            for (i, di) in d.iter_mut().enumerate() {
                for k in 0..N {
                    let pkk = self.p[i][i][(k, k)];
                    let dkk = (lambda - 1.0) * pkk + self.q[i][i][(k, k)];
                    if dkk > 0.0 && pkk + dkk > p_max {
                        di[k] = ((p_max - pkk).max(0.0) / dkk).sqrt();
                    }
                }
            }
        }
        for i in 0..3 {
            for jj in 0..3 {
                let (p, q) = (&mut self.p[i][jj], &self.q[i][jj]);
                for c in 0..N {
                    for r in 0..N {
                        let delta = (lambda - 1.0) * p[(r, c)] + q[(r, c)];
                        p[(r, c)] += d[i][r] * delta * d[jj][c];
                    }
                }
            }
        }
    }

    fn is_runaway(&self) -> bool {
        let tr = self.diag.trace_p;
        !tr.is_finite()
            || tr > self.config.max_trace_p
            || self
                .j
                .iter()
                .any(|v| !v.is_finite() || v.abs() > self.config.max_jacobian_entry)
    }

    fn runaway(&mut self) {
        self.restart();
        self.diag.resets += 1;
    }
}
