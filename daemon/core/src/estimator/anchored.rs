//! The Jacobian estimators for real sensors (`stkf`, `kf`): a Kalman filter whose state holds
//! the tip position as well as the Jacobian, `x = [p; vec_row(J)]` (M + M·N numbers for an
//! M-row task and N joints), fed one time-aligned sample at a time: the tip `z` a frame
//! measured, and the joint positions `q` at the instant it was captured.
//!
//! ```text
//! predict   p⁻ = p + J Δq              (Δq: the joints' motion since the previous sample)
//!           J⁻ = J                      (a random walk whose noise grows with the motion)
//! measure   z  = p + noise, R = σ² I    (each reading used once, at its own time)
//! ```
//!
//! Why this form: differencing two noisy readings (`Δx/Δt`, the paper's measurement)
//! correlates consecutive measurements and doubles their variance, and its scale depends on
//! `Δt`; with the position in the state every reading is used once with its own noise, and the
//! Jacobian is learned from `Δq` over the real interval between frames, so a slow camera, a
//! late one and a jittery one are handled by construction. The prediction `p + J Δq` is also
//! what the controller steers on between frames.
//!
//! **Process noise grows with the motion**: `Q_J = q_motion · ‖Δq‖ · I` on the Jacobian (none at
//! standstill, so a still robot does not inflate P) and `(½ c ‖Δq‖²)² I` on the position for the
//! second-order term the linear prediction misses (`c`: the chain's curvature, m/rad²).
//!
//! **Strong tracking** (`stkf`): the fading factor `λ = max(1, tr N / tr M)` with
//! `N = V − H Q Hᵀ − β R`, `M = H F P Fᵀ Hᵀ` and `V` the innovations' running covariance
//! (ρ = 0.95), as in the paper, inflates the prediction, `P⁻ = F P Fᵀ + D Δ D + Q`,
//! `Δ = (λ − 1) F P Fᵀ`, where the diagonal `D` is 0 on the position (measured by every frame,
//! it needs no fading) and on the Jacobian keeps each variance at most `p_max` (the bound of
//! `docs/estimators.md`; `D Δ D` stays positive semi-definite and `P⁻ ≥ F P Fᵀ`).
//! `kf` is the same filter with `λ = 1`.
//!
//! **Outliers**: an innovation whose normalised square `νᵀ S⁻¹ ν` exceeds the chi-square gate is
//! rejected (the state keeps the prediction, and the innovation stays out of `V`); after
//! `max_rejections` in a row, a further disagreement re-anchors the position on the measurement
//! (a lasting disagreement is the position estimate's error, not an outlier).
//!
//! **Storage**: `P` as blocks: `P_pp` (M×M), `C_i = Cov(p, J_i)` (M×N per row `i` of J) and
//! `G_ab = Cov(J_a, J_b)` (N×N, upper blocks `a ≤ b`), so every product with the sparse `F` and
//! `H` is a block times `Δq` or a rank-M correction; `anchored_dense.rs` in the tests is the
//! textbook dense filter it is checked against.

// The block algebra indexes the M×M grid of blocks by row and column, as the equations do.
#![allow(clippy::needless_range_loop)]

use nalgebra::{SMatrix, SVector, Vector3};

use super::{Diagnostics, Outcome};

/// Which of the two filters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AnchoredVariant {
    /// Strong tracking with the covariance bound.
    Stkf,
    /// Conventional Kalman filter (λ = 1).
    Kf,
}

/// Tuning of the anchored filters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnchoredConfig {
    /// Initial variance of each Jacobian entry.
    pub p0: f64,
    /// Measurement noise: standard deviation of the tip per axis, metres (the starting value
    /// when `adapt_sigma` is set).
    pub sigma: f64,
    /// Estimate the measurement noise online from the innovations (`E[ννᵀ] = P_pp⁻ + R`),
    /// within [`SIGMA_RANGE`].
    pub adapt_sigma: bool,
    /// Jacobian process noise per unit of joint motion, (m/rad)² per rad: a random walk.
    pub q_motion: f64,
    /// How fast the Jacobian changes along a motion, m/rad²: its entries drift by about
    /// `j_curvature · ‖Δq‖` per sample, a variance of `(j_curvature ‖Δq‖)²`.
    pub j_curvature: f64,
    /// Curvature of the chain for the position's process noise, m/rad².
    pub curvature: f64,
    /// Forgetting factor of the innovation covariance V.
    pub rho: f64,
    /// Softening factor β on R in N.
    pub beta: f64,
    /// Cap on each Jacobian variance, as a multiple of `p0` (`stkf`).
    pub bound_factor: f64,
    /// Chi-square gate on the normalised innovation squared (0: no gate).
    pub gate: f64,
    /// Updates before the gate and the fading apply (the innovation statistics need that many).
    pub gate_after: u64,
    /// Consecutive rejections after which the next innovation is taken anyway.
    pub max_rejections: u32,
    /// A Jacobian entry larger than this counts as runaway and resets the filter.
    pub max_jacobian_entry: f64,
}

impl Default for AnchoredConfig {
    fn default() -> Self {
        AnchoredConfig {
            p0: 1e-2,
            sigma: 1e-4,
            adapt_sigma: true,
            // Scanned on the paper's scenarios (daemon/core/tests/tune.rs): the value that keeps
            // the ideal sensor's tracking within 0.03 m; see docs/estimators.md.
            q_motion: 3e-2,
            j_curvature: 0.0,
            curvature: 0.5,
            rho: 0.95,
            // β = 2: the fading starts only when the innovations exceed twice the noise plus what
            // the prediction explains; at β = 1 the running V's own sampling noise (±20 %)
            // inflates P on a constant Jacobian.
            beta: 2.0,
            bound_factor: 1.0,
            // χ²(3 degrees of freedom) at 1 − 1e-5: a Gaussian reading is refused once in
            // 100,000; a 5 cm outlier against 0.5 mm noise scores ~10⁴.
            gate: 25.9,
            gate_after: 50,
            max_rejections: 5,
            max_jacobian_entry: 1e6,
        }
    }
}

/// The range the estimated sensor noise stays in, metres.
pub const SIGMA_RANGE: (f64, f64) = (1e-6, 1e-2);
/// Innovations the noise estimate averages over (an exponential window).
const SIGMA_WINDOW: f64 = 500.0;
/// One innovation counts as at most this many times the current variance (about the gate's
/// share per axis): an outlier cannot inflate σ by itself, while a starting guess 10× too low
/// is corrected within tens of samples.
const SIGMA_STEP_CAP: f64 = 9.0;
/// The noise estimate's first window (samples): no single early innovation decides it.
const SIGMA_FIRST_WINDOW: f64 = 20.0;
/// Before `gate_after` updates the gate is this much wider: the statistics are not settled,
/// but a gross outlier (5 cm against 0.1 mm of noise scores ~10⁵) must not become the
/// filter's first impression.
const EARLY_GATE_FACTOR: f64 = 100.0;

/// The gate in force after `updates` updates (0: none).
pub(crate) fn gate_in_force(cfg: &AnchoredConfig, updates: u64) -> f64 {
    if updates >= cfg.gate_after {
        cfg.gate
    } else {
        cfg.gate * EARLY_GATE_FACTOR
    }
}

type Block<const N: usize> = SMatrix<f64, N, N>;

/// The anchored filter; see the module documentation.
#[derive(Debug, Clone)]
pub struct Anchored<const M: usize, const N: usize> {
    variant: AnchoredVariant,
    cfg: AnchoredConfig,
    j0: SMatrix<f64, M, N>,
    p: SVector<f64, M>,
    j: SMatrix<f64, M, N>,
    ppp: SMatrix<f64, M, M>,
    c: [SMatrix<f64, M, N>; M],
    g: [[Block<N>; M]; M],
    v_cov: SMatrix<f64, M, M>,
    last_q: Option<SVector<f64, N>>,
    started_v: bool,
    in_a_row: u32,
    nis: f64,
    rejections: u64,
    reanchors: u64,
    /// The measurement variance in use, m² per axis.
    r: f64,
    /// Innovations the noise estimate has averaged (its window grows to SIGMA_WINDOW).
    sigma_samples: u64,
    diag: Diagnostics,
}

impl<const M: usize, const N: usize> Anchored<M, N> {
    /// A filter starting from Jacobian `j0`; the position starts at the first sample.
    pub fn new(variant: AnchoredVariant, cfg: AnchoredConfig, j0: SMatrix<f64, M, N>) -> Self {
        let mut f = Anchored {
            variant,
            cfg,
            j0,
            p: SVector::zeros(),
            j: j0,
            ppp: SMatrix::zeros(),
            c: [SMatrix::zeros(); M],
            g: [[Block::<N>::zeros(); M]; M],
            v_cov: SMatrix::zeros(),
            last_q: None,
            started_v: false,
            in_a_row: 0,
            nis: 0.0,
            rejections: 0,
            reanchors: 0,
            r: cfg.sigma.max(1e-9).powi(2),
            sigma_samples: 0,
            diag: Diagnostics::default(),
        };
        f.restart();
        f
    }

    fn restart(&mut self) {
        self.j = self.j0;
        self.p = SVector::zeros();
        self.ppp = SMatrix::zeros();
        self.c = [SMatrix::zeros(); M];
        self.g = [[Block::<N>::zeros(); M]; M];
        for a in 0..M {
            self.g[a][a] = Block::<N>::identity() * self.cfg.p0;
        }
        self.v_cov = SMatrix::zeros();
        self.last_q = None;
        self.started_v = false;
        self.in_a_row = 0;
    }

    /// Which filter this is.
    pub fn variant(&self) -> AnchoredVariant {
        self.variant
    }

    /// The Jacobian estimate.
    pub fn jacobian(&self) -> &SMatrix<f64, M, N> {
        &self.j
    }

    /// The tip position estimate at the last sample (None before the first).
    pub fn position(&self) -> Option<&SVector<f64, M>> {
        self.last_q.is_some().then_some(&self.p)
    }

    /// Diagnostics of the last update (`innovation` in metres).
    pub fn diagnostics(&self) -> &Diagnostics {
        &self.diag
    }

    /// Normalised innovation squared of the last sample.
    pub fn nis(&self) -> f64 {
        self.nis
    }

    /// Samples refused by the gate.
    pub fn rejections(&self) -> u64 {
        self.rejections
    }

    /// Times the position was re-anchored on a measurement after `max_rejections` in a row.
    pub fn reanchors(&self) -> u64 {
        self.reanchors
    }

    /// Back to the initial Jacobian (counted as a reset).
    pub fn reset(&mut self) {
        self.restart();
        self.diag.resets += 1;
    }

    /// Forgets the last sample (after a gap): the next one re-anchors the position, the
    /// Jacobian and its covariance are kept.
    pub fn forget(&mut self) {
        self.last_q = None;
        self.c = [SMatrix::zeros(); M];
        self.in_a_row = 0;
    }

    fn r(&self) -> f64 {
        self.r
    }

    /// The sensor noise in use (estimated, or as configured), metres.
    pub fn sigma(&self) -> f64 {
        self.r.sqrt()
    }

    /// The settings in force.
    pub fn config(&self) -> &AnchoredConfig {
        &self.cfg
    }

    /// New settings from the next sample on, the state kept. A changed `sigma` or
    /// `adapt_sigma` restarts the noise estimate from the new `sigma`.
    pub fn set_config(&mut self, cfg: AnchoredConfig) {
        if cfg.sigma != self.cfg.sigma || cfg.adapt_sigma != self.cfg.adapt_sigma {
            self.r = cfg.sigma.max(1e-9).powi(2);
            self.sigma_samples = 0;
        }
        self.cfg = cfg;
    }

    fn g_at(&self, a: usize, b: usize) -> Block<N> {
        if a <= b {
            self.g[a][b]
        } else {
            self.g[b][a].transpose()
        }
    }

    fn trace_p(&self) -> f64 {
        self.ppp.trace() + (0..M).map(|a| self.g[a][a].trace()).sum::<f64>()
    }

    /// One sample: the tip `z` measured at the instant the joints were at `q`.
    pub fn update(&mut self, z: &SVector<f64, M>, q: &SVector<f64, N>) -> Outcome {
        if !z.iter().chain(q.iter()).all(|v| v.is_finite()) {
            self.diag.skips += 1;
            return Outcome::Skipped;
        }
        let Some(last_q) = self.last_q else {
            // The first sample (or the first after a gap) anchors the position; its
            // correlation with the Jacobian is unknown, so none is assumed.
            self.c = [SMatrix::zeros(); M];
            // The first sample anchors the position.
            self.p = *z;
            self.ppp = SMatrix::identity() * self.r();
            self.last_q = Some(*q);
            self.diag.skips += 1;
            return Outcome::Skipped;
        };
        let dq = q - last_q;
        self.last_q = Some(*q);
        let motion = dq.norm();

        // Predict: P0 = F P Fᵀ.
        let p_pred = self.p + self.j * dq;
        let mut gdq = [[SVector::<f64, N>::zeros(); M]; M]; // G_ab Δq
        for a in 0..M {
            for b in 0..M {
                gdq[a][b] = self.g_at(a, b) * dq;
            }
        }
        let mut cdq = [SVector::<f64, M>::zeros(); M]; // C_b Δq
        for b in 0..M {
            cdq[b] = self.c[b] * dq;
        }
        let mut ppp0 = self.ppp;
        for a in 0..M {
            for b in 0..M {
                ppp0[(a, b)] += cdq[b][a] + cdq[a][b] + dq.dot(&gdq[a][b]);
            }
        }
        let mut c0 = self.c;
        for i in 0..M {
            for a in 0..M {
                // Cov(J_a Δq, J_i) = (G_ai)ᵀ Δq = G_ia Δq.
                let add = gdq[i][a];
                for k in 0..N {
                    c0[i][(a, k)] += add[k];
                }
            }
        }
        // Process noise.
        let q_j = self.cfg.q_motion * motion + (self.cfg.j_curvature * motion).powi(2);
        let q_p = (0.5 * self.cfg.curvature * motion * motion).powi(2);

        let r = self.r();
        let nu = z - p_pred;
        self.diag.innovation = Vector3::zeros();
        for k in 0..M.min(3) {
            self.diag.innovation[k] = nu[k];
        }

        // Gate first, on the un-faded prediction: an outlier must neither move the state nor
        // reach the innovation statistics that drive the fading.
        let mut ppp = ppp0;
        for a in 0..M {
            ppp[(a, a)] += q_p;
        }
        let s0 = ppp + SMatrix::<f64, M, M>::identity() * r;
        let Some(chol0) = s0.cholesky() else {
            self.diag.skips += 1;
            return Outcome::Skipped;
        };
        self.nis = nu.dot(&chol0.solve(&nu));
        self.diag.nis = self.nis;
        // The Jacobian's process noise, each variance capped at p_max: in the directions a
        // motion does not observe it would otherwise grow without end.
        let p_max = self.cfg.p0 * self.cfg.bound_factor;
        let mut g = self.g;
        for a in 0..M {
            for k in 0..N {
                let v = g[a][a][(k, k)];
                g[a][a][(k, k)] += q_j.min((p_max - v).max(0.0));
            }
        }
        let c = c0;
        // The innovations' spread beyond what the prediction explains is the sensor's, but it
        // says so only where the sensor dominates it: while the prediction's own variance is
        // the larger (a Jacobian still uncertain, a long motion between frames) the difference
        // of the two is mostly chance, and often negative.
        if self.cfg.adapt_sigma && ppp.trace() < M as f64 * r {
            let excess =
                ((nu.norm_squared() - ppp.trace()) / M as f64).clamp(0.0, SIGMA_STEP_CAP * r);
            let (lo, hi) = SIGMA_RANGE;
            // A short window at first, then a long one: the starting guess is forgotten within
            // tens of samples, later ones move it slowly. Every innovation counts, a refused
            // one too (capped, it is an outlier's or a too-small σ's sign): otherwise a σ that
            // fell too low would refuse every frame and never learn otherwise.
            self.sigma_samples += 1;
            let window = (self.sigma_samples as f64).clamp(SIGMA_FIRST_WINDOW, SIGMA_WINDOW);
            self.r = (self.r + (excess - self.r) / window).clamp(lo * lo, hi * hi);
        }
        let gate = gate_in_force(&self.cfg, self.diag.updates);
        let gated = gate > 0.0 && self.nis > gate && self.in_a_row < self.cfg.max_rejections;
        if gated {
            // Keep the prediction; the reading is not believed.
            self.in_a_row += 1;
            self.rejections += 1;
            self.diag.rejections = self.rejections;
            self.diag.lambda = 1.0;
            self.p = p_pred;
            self.ppp = ppp;
            self.c = c;
            self.g = g;
            self.diag.trace_p = self.trace_p();
            return Outcome::Rejected;
        }
        if gate > 0.0 && self.in_a_row >= self.cfg.max_rejections && self.nis > gate {
            // A lasting disagreement: the position estimate is what is wrong (the sensor was
            // moved, or an early outlier got in). Re-anchor it on the measurement; keep the
            // Jacobian.
            self.in_a_row = 0;
            self.p = *z;
            self.ppp = SMatrix::identity() * r;
            self.c = [SMatrix::zeros(); M];
            self.g = g;
            self.reanchors += 1;
            self.diag.trace_p = self.trace_p();
            return Outcome::Skipped;
        }
        self.in_a_row = 0;

        // Fading factor from the innovations taken, applied to the Jacobian's covariance only
        // (D = 0 on the position, which every frame measures): inflating P_pp by a λ of
        // hundreds, when P_pp ≪ R, leaves P − K S Kᵀ to a catastrophic cancellation.
        let nnt = nu * nu.transpose();
        self.v_cov = if self.started_v {
            (self.v_cov * self.cfg.rho + nnt) / (1.0 + self.cfg.rho)
        } else {
            self.started_v = true;
            nnt
        };
        let mut lambda = 1.0;
        // Not before the statistics mean something: from a handful of innovations (and a σ
        // still being learned) V is mostly chance, and a λ of 100 on the first frames throws
        // away the prior Jacobian.
        if self.variant == AnchoredVariant::Stkf && self.diag.updates >= self.cfg.gate_after {
            let tr_n = self.v_cov.trace() - M as f64 * (q_p + self.cfg.beta * r);
            let tr_m = ppp0.trace();
            if tr_m > 0.0 && tr_n > tr_m {
                lambda = tr_n / tr_m;
            }
        }
        if lambda > 1.0 {
            // D Δ D with Δ = (λ − 1) G (the prior's Jacobian blocks), D chosen so that each
            // variance, process noise included, ends at most p_max.
            let mut d = [SVector::<f64, N>::repeat(1.0); M];
            for a in 0..M {
                for k in 0..N {
                    let delta = (lambda - 1.0) * self.g[a][a][(k, k)];
                    if delta > 0.0 {
                        let room = (p_max - g[a][a][(k, k)]).max(0.0);
                        d[a][k] = (room / delta).sqrt().min(1.0);
                    }
                }
            }
            for a in 0..M {
                for b in a..M {
                    for k in 0..N {
                        for l in 0..N {
                            g[a][b][(k, l)] +=
                                (lambda - 1.0) * self.g[a][b][(k, l)] * d[a][k] * d[b][l];
                        }
                    }
                }
            }
        }
        self.diag.lambda = lambda;
        let s = ppp + SMatrix::<f64, M, M>::identity() * r;
        let Some(chol) = s.cholesky() else {
            self.diag.skips += 1;
            return Outcome::Skipped;
        };
        let s_inv_nu = chol.solve(&nu);

        // Update: K = P⁻ Hᵀ S⁻¹, with H = [I 0].
        let s_inv_ppp = chol.solve(&ppp); // S⁻¹ P_pp⁻
        let mut s_inv_c = [SMatrix::<f64, M, N>::zeros(); M]; // S⁻¹ C_i⁻
        for i in 0..M {
            s_inv_c[i] = chol.solve(&c[i]);
        }
        self.p = p_pred + ppp * s_inv_nu;
        for i in 0..M {
            // J_i += (K_Ji ν)ᵀ = (C_iᵀ S⁻¹ ν)ᵀ.
            let dj = c[i].transpose() * s_inv_nu;
            for k in 0..N {
                self.j[(i, k)] += dj[k];
            }
        }
        let ppp_new = ppp - ppp * s_inv_ppp;
        self.ppp = (ppp_new + ppp_new.transpose()) * 0.5;
        for i in 0..M {
            self.c[i] = c[i] - ppp * s_inv_c[i];
        }
        for a in 0..M {
            for b in a..M {
                self.g[a][b] = g[a][b] - c[a].transpose() * s_inv_c[b];
            }
            // Stored whole, so kept exactly symmetric (round-off would otherwise accumulate).
            self.g[a][a] = (self.g[a][a] + self.g[a][a].transpose()) * 0.5;
        }
        self.diag.updates += 1;
        self.diag.trace_p = self.trace_p();
        self.diag.sigma = self.sigma();

        let runaway = !self.j.iter().chain(self.p.iter()).all(|v| v.is_finite())
            || self.j.amax() > self.cfg.max_jacobian_entry
            || !self.diag.trace_p.is_finite();
        if runaway {
            self.reset();
            return Outcome::Reset;
        }
        Outcome::Updated
    }
}

#[cfg(test)]
mod tests;
