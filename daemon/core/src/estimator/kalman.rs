//! The Kalman-filter Jacobian estimators (`stkf`, `stkf-paper`, `kf`) in one block-structured
//! implementation.
//!
//! State `x = vec_row(J)` (3n entries), measurement `Υ = H x + noise` with
//! `H = blockdiag(ωᵀ, ωᵀ, ωᵀ)`. Instead of multiplying 3n×3n matrices by a mostly-zero H, the
//! covariance is kept as a 3×3 grid of n×n blocks `P[i][j]` (row i of J against row j; only the
//! blocks with i ≤ j are stored, P is symmetric), and every
//! product with H becomes a block times ω:
//!
//! ```text
//! u_ij = P⁻_ij ω           (P⁻ Hᵀ, block row i, column j)
//! S_ij = ωᵀ u_ij + R δ_ij   (H P⁻ Hᵀ + R, 3×3)
//! K_i  = [u_i0 u_i1 u_i2] S⁻¹             (n×3)
//! P_ij = P⁻_ij − K_i [u_j0 u_j1 u_j2]ᵀ     (I − K H) P⁻
//! ```
//!
//! **Factored process noise.** The filter stores `A = P + Q` (P the posterior, Q the process
//! noise of the next prediction) and keeps the adaptive `Q = K Ĉ Kᵀ` only as its factors K and Ĉ.
//! Then the prediction `P⁻ = λ P + Q = λ A − (λ − 1) Q` costs nothing when λ = 1 (most steps),
//! and the update plus the new Q fold into one rank-3 correction per block,
//! `A ← P⁻ − K (S − Ĉ) Kᵀ`, instead of two. This is what `jservo bench step` measures against the
//! dense textbook filter in [`super::dense`], which the tests check it against to 1e-8.
//!
//! The strong-tracking parts follow the standard strong tracking filter as `docs/estimators.md`
//! reads the paper: fading factor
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

// The block algebra indexes blocks by their row and column in the 3×3 grid, as the equations
// above do; iterator chains over several grids at once would hide that.
#![allow(clippy::needless_range_loop)]

use nalgebra::{SMatrix, SVector};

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

/// Tuning of the Kalman-filter estimators. Defaults: see `docs/estimators.md`.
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

impl KalmanConfig {
    /// Checks the settings a user can give (`--filter-*`); the filter never runs with a value
    /// it cannot use.
    pub fn validate(&self) -> Result<(), FilterError> {
        if !(self.r.is_finite() && self.r > 0.0) {
            return Err(FilterError::R(self.r));
        }
        if !(self.p0.is_finite() && self.p0 > 0.0) {
            return Err(FilterError::P0(self.p0));
        }
        if !(self.bound_factor.is_finite() && self.bound_factor >= 1.0) {
            return Err(FilterError::Bound(self.bound_factor));
        }
        Ok(())
    }
}

/// A filter setting that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FilterError {
    /// R must be finite and > 0.
    R(f64),
    /// P0 must be finite and > 0.
    P0(f64),
    /// The bound must be finite and >= 1 (a multiple of P0).
    Bound(f64),
}

impl std::fmt::Display for FilterError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FilterError::R(v) => write!(f, "filter R must be finite and > 0, got {v}"),
            FilterError::P0(v) => write!(f, "filter P0 must be finite and > 0, got {v}"),
            FilterError::Bound(v) => write!(
                f,
                "filter bound must be finite and >= 1 (a multiple of P0), got {v}"
            ),
        }
    }
}

impl std::error::Error for FilterError {}

type Block<const N: usize> = SMatrix<f64, N, N>;
type Factor<const N: usize, const M: usize> = SMatrix<f64, N, M>;
/// Upper blocks `(i, j), i ≤ j` of a symmetric Mn×Mn matrix; the lower ones are never read.
type Grid<const N: usize, const M: usize> = [[Block<N>; M]; M];

/// A Kalman-filter Jacobian estimator with fixed-size storage, for a task of `M` rows (3, the
/// tip's position, unless told otherwise; 6 for the pose task).
#[derive(Debug, Clone)]
pub struct Kalman<const N: usize, const M: usize = 3> {
    variant: Variant,
    config: KalmanConfig,
    /// Process noise per step of the conventional KF.
    q_fixed: f64,
    j0: SMatrix<f64, M, N>,
    j: SMatrix<f64, M, N>,
    /// `A = P + Q`, upper blocks.
    a: Grid<N, M>,
    /// Factors of the adaptive `Q = K Ĉ Kᵀ`: the last gain and innovation covariance.
    k: [Factor<N, M>; M],
    c_hat: SMatrix<f64, M, M>,
    /// Diagonal of Q, per block row (cached: the bound and `tr P` both need it).
    q_diag: [SVector<f64, N>; M],
    v_cov: SMatrix<f64, M, M>,
    started: bool,
    window: [SVector<f64, M>; MAX_WINDOW],
    window_len: usize,
    window_head: usize,
    diag: Diagnostics,
}

fn scaled_identity<const N: usize, const M: usize>(s: f64) -> Grid<N, M> {
    let mut g = [[Block::<N>::zeros(); M]; M];
    for (i, row) in g.iter_mut().enumerate() {
        row[i] = Block::<N>::identity() * s;
    }
    g
}

/// `p = beta · p + alpha · a bᵀ` for n×M factors, on the column-major storage (vectorises).
fn rank_update<const N: usize, const M: usize>(
    p: &mut Block<N>,
    alpha: f64,
    a: &Factor<N, M>,
    b: &Factor<N, M>,
    beta: f64,
) {
    let a = a.as_slice();
    for (c, col) in p.as_mut_slice().chunks_exact_mut(N).enumerate() {
        for r in 0..N {
            col[r] *= beta;
        }
        for m in 0..M {
            let cm = alpha * b[(c, m)];
            let am = &a[m * N..(m + 1) * N];
            for r in 0..N {
                col[r] += cm * am[r];
            }
        }
    }
}

/// `[G_i0 ω, G_i1 ω, …]` for each block row i of a symmetric grid (upper blocks stored;
/// `G_ij ω = G_jiᵀ ω` below the diagonal). Written on the raw column-major storage.
fn grid_mul<const N: usize, const M: usize>(
    g: &Grid<N, M>,
    w: &SVector<f64, N>,
) -> [Factor<N, M>; M] {
    let mut u = [Factor::<N, M>::zeros(); M];
    for i in 0..M {
        for jj in 0..M {
            let out = &mut u[i].as_mut_slice()[jj * N..(jj + 1) * N];
            if i <= jj {
                // G_ij ω: a sum of columns.
                for (c, col) in g[i][jj].as_slice().chunks_exact(N).enumerate() {
                    let wc = w[c];
                    for r in 0..N {
                        out[r] += col[r] * wc;
                    }
                }
            } else {
                // G_jiᵀ ω: one dot product per column.
                for (c, col) in g[jj][i].as_slice().chunks_exact(N).enumerate() {
                    out[c] = col.iter().zip(w.iter()).map(|(a, b)| a * b).sum();
                }
            }
        }
    }
    u
}

/// Diagonal of `K_i Ĉ K_iᵀ`.
/// `S⁻¹` for the symmetric positive definite innovation covariance `S ≥ R > 0`: the closed
/// form at 3×3 (exact enough there and far cheaper), Cholesky otherwise; None if `S` is not
/// positive definite (a broken covariance).
fn inverse_spd<const M: usize>(s: &SMatrix<f64, M, M>) -> Option<SMatrix<f64, M, M>> {
    if M == 3 {
        let s3 = nalgebra::Matrix3::from_fn(|r, c| s[(r, c)]);
        let inv = s3.try_inverse().filter(|_| s3.determinant() > 0.0)?;
        return Some(SMatrix::from_fn(|r, c| inv[(r, c)]));
    }
    s.cholesky().map(|c| c.inverse())
}

fn q_diagonal<const N: usize, const M: usize>(
    k: &Factor<N, M>,
    c: &SMatrix<f64, M, M>,
) -> SVector<f64, N> {
    let kc = k * c;
    SVector::<f64, N>::from_fn(|r, _| kc.row(r).dot(&k.row(r)))
}

impl<const N: usize, const M: usize> Kalman<N, M> {
    /// A filter starting from the Jacobian estimate `j0`; `ts` is the sampling time in seconds.
    pub fn new(variant: Variant, config: KalmanConfig, j0: SMatrix<f64, M, N>, ts: f64) -> Self {
        let mut k = Kalman {
            variant,
            config: KalmanConfig {
                window: config.window.clamp(1, MAX_WINDOW),
                ..config
            },
            q_fixed: config.q_rate * ts,
            j0,
            j: j0,
            a: scaled_identity(config.p0),
            k: [Factor::<N, M>::zeros(); M],
            c_hat: SMatrix::zeros(),
            q_diag: [SVector::<f64, N>::zeros(); M],
            v_cov: SMatrix::zeros(),
            started: false,
            window: [SVector::zeros(); MAX_WINDOW],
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
        let q0 = if self.adaptive() { 0.0 } else { self.q_fixed };
        self.a = scaled_identity(self.config.p0 + q0);
        self.k = [Factor::<N, M>::zeros(); M];
        self.c_hat = SMatrix::zeros();
        self.q_diag = [SVector::<f64, N>::zeros(); M];
        self.v_cov = SMatrix::zeros();
        self.started = false;
        self.window_len = 0;
        self.window_head = 0;
        self.diag.lambda = 1.0;
        self.diag.trace_p = self.trace_p();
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

    /// Block (i, j) of the posterior covariance P: row i of J against row j.
    pub fn covariance_block(&self, i: usize, j: usize) -> SMatrix<f64, N, N> {
        let a = if i <= j {
            self.a[i][j]
        } else {
            self.a[j][i].transpose()
        };
        if self.adaptive() {
            a - self.k[i] * self.c_hat * self.k[j].transpose()
        } else if i == j {
            a - Block::<N>::identity() * self.q_fixed
        } else {
            a
        }
    }

    fn adaptive(&self) -> bool {
        self.variant != Variant::Kf
    }

    /// `tr P = tr A − tr Q`.
    fn trace_p(&self) -> f64 {
        let tr_a: f64 = (0..M).map(|i| self.a[i][i].trace()).sum();
        let tr_q: f64 = if self.adaptive() {
            self.q_diag.iter().map(|d| d.sum()).sum()
        } else {
            (M * N) as f64 * self.q_fixed
        };
        tr_a - tr_q
    }

    /// One filter step with the executed joint rates and the measured tip velocity.
    pub fn update(&mut self, obs: &Observation<N, M>) -> Outcome {
        let w = &obs.omega;
        if !obs.is_finite() || w.norm() < self.config.min_excitation {
            self.diag.skips += 1;
            return Outcome::Skipped;
        }
        let r = self.config.r;
        let v = obs.tip_velocity - self.j * w;
        self.diag.innovation = crate::task::position(&v);

        // A ω, the basis of every product with H below.
        let mut u = grid_mul(&self.a, w);
        let (lambda, c_new) = if self.adaptive() {
            self.push_innovation(&v);
            let vv = v * v.transpose();
            self.v_cov = if self.started {
                (self.v_cov * self.config.rho + vv) / (1.0 + self.config.rho)
            } else {
                vv
            };
            self.started = true;
            // tr(H Q Hᵀ) = Σ (K_iᵀω)ᵀ Ĉ (K_iᵀω);  tr M = tr(H A Hᵀ) − tr(H Q Hᵀ).
            let kw: [SVector<f64, M>; M] = std::array::from_fn(|i| self.k[i].tr_mul(w));
            let tr_hqh: f64 = kw.iter().map(|a| a.dot(&(self.c_hat * a))).sum();
            let tr_ha: f64 = (0..M).map(|i| w.dot(&u[i].column(i))).sum();
            let tr_m = tr_ha - tr_hqh;
            let tr_n = self.v_cov.trace() - tr_hqh - self.config.beta * M as f64 * r;
            let lambda = if tr_m > f64::MIN_POSITIVE {
                (tr_n / tr_m).max(1.0)
            } else {
                1.0
            };
            self.predict(lambda, w, &kw, &mut u);
            (lambda, self.innovation_covariance())
        } else {
            (1.0, SMatrix::zeros())
        };
        self.diag.lambda = lambda;

        // Gain K_i = U_i S⁻¹ with S = H P⁻ Hᵀ + R, row i of S = ωᵀ U_i.
        let s = SMatrix::<f64, M, M>::from_fn(|i, j| w.dot(&u[i].column(j)))
            + SMatrix::<f64, M, M>::identity() * r;
        let s = (s + s.transpose()) * 0.5;
        let Some(s_inv) = inverse_spd(&s) else {
            // S ≥ R > 0 in exact arithmetic; only a broken covariance gets here.
            self.runaway();
            return Outcome::Reset;
        };
        let gain: [Factor<N, M>; M] = std::array::from_fn(|i| u[i] * s_inv);
        for (i, k) in gain.iter().enumerate() {
            let dx = k * v;
            for c in 0..N {
                self.j[(i, c)] += dx[c];
            }
        }

        // A ← P⁻ − K S Kᵀ + Q_new: one rank-3 correction per block.
        //   adaptive: Q_new = K Ĉ Kᵀ, so A ← P⁻ − K (S − Ĉ) Kᵀ;  KF: A ← P⁻ − K Uᵀ + q I.
        if self.adaptive() {
            let m = s - c_new;
            let km: [Factor<N, M>; M] = std::array::from_fn(|i| gain[i] * m);
            for i in 0..M {
                for jj in i..M {
                    rank_update(&mut self.a[i][jj], -1.0, &gain[i], &km[jj], 1.0);
                }
            }
            self.k = gain;
            self.c_hat = c_new;
            for i in 0..M {
                self.q_diag[i] = q_diagonal(&self.k[i], &self.c_hat);
            }
        } else {
            for i in 0..M {
                for jj in i..M {
                    rank_update(&mut self.a[i][jj], -1.0, &gain[i], &u[jj], 1.0);
                }
                for d in 0..N {
                    self.a[i][i][(d, d)] += self.q_fixed;
                }
            }
        }
        for i in 0..M {
            let d = &mut self.a[i][i];
            *d = (*d + d.transpose()) * 0.5;
        }

        self.diag.trace_p = self.trace_p();
        if self.is_runaway() {
            self.runaway();
            return Outcome::Reset;
        }
        self.diag.updates += 1;
        Outcome::Updated
    }

    /// Turns `A = P + Q` into the prediction `P⁻` and `u` into `P⁻ ω`.
    ///
    /// `P⁻ = P + D Δ D` with `Δ = (λ − 1) P + Q`, where `D = I` unless the bounded filter caps
    /// the inflation. With `D = I`: `P⁻ = λ A − (λ − 1) Q`, free when λ = 1.
    fn predict(
        &mut self,
        lambda: f64,
        w: &SVector<f64, N>,
        kw: &[SVector<f64, M>; M],
        u: &mut [Factor<N, M>; M],
    ) {
        let mut d = [SVector::<f64, N>::repeat(1.0); M];
        let mut bounded = false;
        if self.variant == Variant::Stkf {
            let p_max = self.config.p0 * self.config.bound_factor;
            for (i, di) in d.iter_mut().enumerate() {
                let qd = &self.q_diag[i];
                for k in 0..N {
                    let pkk = self.a[i][i][(k, k)] - qd[k];
                    let delta = (lambda - 1.0) * pkk + qd[k];
                    if delta > 0.0 && pkk + delta > p_max {
                        di[k] = ((p_max - pkk).max(0.0) / delta).sqrt();
                        bounded = true;
                    }
                }
            }
        }
        if !bounded {
            if lambda == 1.0 {
                return;
            }
            // u = λ A ω − (λ − 1) K Ĉ Kᵀ ω;  A ← λ A − (λ − 1) K Ĉ Kᵀ.
            let kc: [Factor<N, M>; M] = std::array::from_fn(|i| self.k[i] * self.c_hat);
            for i in 0..M {
                for jj in 0..M {
                    let col = u[i].column(jj) * lambda - kc[i] * kw[jj] * (lambda - 1.0);
                    u[i].set_column(jj, &col);
                }
                for jj in i..M {
                    rank_update(
                        &mut self.a[i][jj],
                        1.0 - lambda,
                        &kc[i],
                        &self.k[jj],
                        lambda,
                    );
                }
            }
            return;
        }
        // Bounded: P⁻_ij = P_ij + D_i ((λ−1) P_ij + Q_ij) D_j elementwise, with P = A − Q and
        // Q_ij = (K_i Ĉ) K_jᵀ formed on the fly, column by column.
        let lm1 = lambda - 1.0;
        for i in 0..M {
            let kc = self.k[i] * self.c_hat;
            let kc = kc.as_slice();
            let di = d[i].as_slice();
            for jj in i..M {
                let kj = &self.k[jj];
                let dj = &d[jj];
                for (c, col) in self.a[i][jj].as_mut_slice().chunks_exact_mut(N).enumerate() {
                    let dc = dj[c];
                    for r in 0..N {
                        let q: f64 = (0..M).map(|m| kc[m * N + r] * kj[(c, m)]).sum();
                        let p = col[r] - q;
                        col[r] = p + di[r] * dc * (lm1 * p + q);
                    }
                }
            }
        }
        *u = grid_mul(&self.a, w);
    }

    fn push_innovation(&mut self, v: &SVector<f64, M>) {
        self.window[self.window_head] = *v;
        self.window_head = (self.window_head + 1) % self.config.window;
        self.window_len = (self.window_len + 1).min(self.config.window);
    }

    fn innovation_covariance(&self) -> SMatrix<f64, M, M> {
        let mut c = SMatrix::<f64, M, M>::zeros();
        for v in &self.window[..self.window_len] {
            c += v * v.transpose();
        }
        c / self.window_len.max(1) as f64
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
