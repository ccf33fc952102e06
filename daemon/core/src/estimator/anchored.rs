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
//! **Storage: one row's covariance for every row.** Each task row `a` is its own linear model,
//! `p_a⁻ = p_a + J_a Δq`, `z_a = p_a + noise`, and every row sees the same regressor `Δq`, the
//! same isotropic noise `R = σ² I`, the same process noise and the same prior `p0 I`. So the
//! covariance of `[p; vec_row(J)]` is `I_M ⊗ P_row` and stays so through every prediction,
//! fading (λ and the cap `D` act on each row alike) and update (`S = s I`): different rows
//! never correlate, and all share one `(N+1)×(N+1)` covariance `P_row = [P_pp, cᵀ; c, G]`.
//! The filter stores that alone: a step costs `O(N² + M N)` instead of the dense form's
//! `O((M + M N)²)` (the 3×8 position task: 1 + 8 + 64 numbers instead of 27²; the 6×7 pose
//! task: 1 + 7 + 49 instead of 48²). `dense.rs` is the textbook dense filter it is checked
//! against, in `anchored/tests.rs`, at 3×8 and 6×7 to 1e-8.

// The covariance algebra indexes joints by number, as the equations do.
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
    /// Var(p_a), the same for every row a.
    ppp: f64,
    /// Cov(p_a, J_a), the same for every row (and 0 between different rows).
    c: SVector<f64, N>,
    /// Cov(J_a, J_a), the same for every row (and 0 between different rows).
    g: Block<N>,
    /// Trace of the innovations' running covariance V.
    v_trace: f64,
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
    /// Running means over the last ~SIGMA_FIRST_WINDOW samples, every one counted (refused
    /// ones too, capped): the innovations' squared size per axis, and the prediction's
    /// variance. Their difference is the sensor's share, whatever σ is believed now.
    nu_mean: f64,
    ppp_mean: f64,
    /// Samples in those means (their window grows to SIGMA_FIRST_WINDOW).
    seen: u64,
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
            ppp: 0.0,
            c: SVector::zeros(),
            g: Block::<N>::zeros(),
            v_trace: 0.0,
            last_q: None,
            started_v: false,
            in_a_row: 0,
            nis: 0.0,
            rejections: 0,
            reanchors: 0,
            r: cfg.sigma.max(1e-9).powi(2),
            sigma_samples: 0,
            nu_mean: 0.0,
            ppp_mean: 0.0,
            seen: 0,
            diag: Diagnostics::default(),
        };
        f.restart();
        f
    }

    fn restart(&mut self) {
        self.j = self.j0;
        self.p = SVector::zeros();
        self.ppp = 0.0;
        self.c = SVector::zeros();
        self.g = Block::<N>::identity() * self.cfg.p0;
        self.v_trace = 0.0;
        self.last_q = None;
        self.started_v = false;
        self.in_a_row = 0;
        self.nu_mean = 0.0;
        self.ppp_mean = 0.0;
        self.seen = 0;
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

    /// The covariance of one row of Ĵ, Cov(J_a, J_a): the same for every row a, and rows are
    /// uncorrelated (P is `I_M ⊗ P_row`).
    pub fn jacobian_row_covariance(&self) -> SMatrix<f64, N, N> {
        self.g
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
        self.c = SVector::zeros();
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

    /// One entry of the full covariance of `[p; vec_row(J)]` (row-major J, as the dense
    /// filter orders it), rebuilt from the shared row covariance (for the tests that compare
    /// it with the dense filter's).
    #[cfg(test)]
    pub(crate) fn covariance(&self, x: usize, y: usize) -> f64 {
        // Each state entry as (task row, 0 for p or 1 + joint for J).
        let at = |k: usize| {
            if k < M {
                (k, 0)
            } else {
                ((k - M) / N, 1 + (k - M) % N)
            }
        };
        let ((ra, ka), (rb, kb)) = (at(x), at(y));
        if ra != rb {
            return 0.0;
        }
        match (ka, kb) {
            (0, 0) => self.ppp,
            (0, k) | (k, 0) => self.c[k - 1],
            (k, l) => self.g[(k - 1, l - 1)],
        }
    }

    fn trace_p(&self) -> f64 {
        M as f64 * (self.ppp + self.g.trace())
    }

    /// One sample: the tip `z` measured at the instant the joints were at `q`.
    pub fn update(&mut self, z: &SVector<f64, M>, q: &SVector<f64, N>) -> Outcome {
        if !z
            .as_slice()
            .iter()
            .chain(q.as_slice())
            .all(|v| v.is_finite())
        {
            self.diag.skips += 1;
            return Outcome::Skipped;
        }
        let Some(last_q) = self.last_q else {
            // The first sample (or the first after a gap) anchors the position; its
            // correlation with the Jacobian is unknown, so none is assumed.
            self.c = SVector::zeros();
            self.p = *z;
            self.ppp = self.r();
            self.last_q = Some(*q);
            self.diag.skips += 1;
            return Outcome::Skipped;
        };
        let dq = q - last_q;
        self.last_q = Some(*q);
        let motion = dq.norm();

        // Predict: P0 = F P Fᵀ, per row: Var(p + J Δq), Cov(p + J Δq, J), Cov(J, J).
        let p_pred = self.p + self.j * dq;
        let gdq = self.g * dq;
        let ppp0 = self.ppp + 2.0 * self.c.dot(&dq) + dq.dot(&gdq);
        let c = self.c + gdq;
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
        // reach the innovation statistics that drive the fading. S = (P_pp⁻ + R) I.
        let ppp = ppp0 + q_p;
        let s = ppp + r;
        if s.is_nan() || s <= 0.0 {
            self.diag.skips += 1;
            return Outcome::Skipped;
        }
        self.nis = nu.norm_squared() / s;
        self.diag.nis = self.nis;
        // The Jacobian's process noise, each variance capped at p_max: in the directions a
        // motion does not observe it would otherwise grow without end.
        let p_max = self.cfg.p0 * self.cfg.bound_factor;
        let mut g = self.g;
        for k in 0..N {
            let v = g[(k, k)];
            g[(k, k)] += q_j.min((p_max - v).max(0.0));
        }
        // The innovations' spread beyond what the prediction explains is the sensor's, but it
        // says so only where the sensor dominates it: while the prediction's own variance is
        // the larger (a Jacobian still uncertain, a long motion between frames) the difference
        // of the two is mostly chance, and often negative.
        //
        // "The sensor dominates" is judged on the innovations themselves, over a short window:
        // comparing the prediction's variance with the σ believed would keep a σ that started
        // too low there for good while the robot moves (at 30 Hz a moving arm's prediction
        // variance sits between the believed and the true noise: the gate then refuses most
        // frames, and nothing ever says σ is larger).
        let per_axis = nu.norm_squared() / M as f64;
        let cap = SIGMA_STEP_CAP * r.max(ppp);
        self.seen += 1;
        let w = 1.0 / (self.seen as f64).min(SIGMA_FIRST_WINDOW);
        self.nu_mean += (per_axis.min(cap) - self.nu_mean) * w;
        self.ppp_mean += (ppp - self.ppp_mean) * w;
        let sensor_dominates = ppp < r || self.nu_mean > 2.0 * self.ppp_mean;
        if self.cfg.adapt_sigma && sensor_dominates {
            let excess = (per_axis - ppp).clamp(0.0, SIGMA_STEP_CAP * r);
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
            self.ppp = r;
            self.c = SVector::zeros();
            self.g = g;
            self.reanchors += 1;
            self.diag.trace_p = self.trace_p();
            return Outcome::Skipped;
        }
        self.in_a_row = 0;

        // Fading factor from the innovations taken, applied to the Jacobian's covariance only
        // (D = 0 on the position, which every frame measures): inflating P_pp by a λ of
        // hundreds, when P_pp ≪ R, leaves P − K S Kᵀ to a catastrophic cancellation. Only
        // V's trace enters λ.
        let nn = nu.norm_squared();
        self.v_trace = if self.started_v {
            (self.v_trace * self.cfg.rho + nn) / (1.0 + self.cfg.rho)
        } else {
            self.started_v = true;
            nn
        };
        let mut lambda = 1.0;
        // Not before the statistics mean something: from a handful of innovations (and a σ
        // still being learned) V is mostly chance, and a λ of 100 on the first frames throws
        // away the prior Jacobian.
        if self.variant == AnchoredVariant::Stkf && self.diag.updates >= self.cfg.gate_after {
            let tr_n = self.v_trace - M as f64 * (q_p + self.cfg.beta * r);
            let tr_m = M as f64 * ppp0;
            if tr_m > 0.0 && tr_n > tr_m {
                lambda = tr_n / tr_m;
            }
        }
        if lambda > 1.0 {
            // D Δ D with Δ = (λ − 1) G (the prior's Jacobian blocks), D chosen so that each
            // variance, process noise included, ends at most p_max.
            let mut d = SVector::<f64, N>::repeat(1.0);
            for k in 0..N {
                let delta = (lambda - 1.0) * self.g[(k, k)];
                if delta > 0.0 {
                    let room = (p_max - g[(k, k)]).max(0.0);
                    d[k] = (room / delta).sqrt().min(1.0);
                }
            }
            for k in 0..N {
                for l in 0..N {
                    g[(k, l)] += (lambda - 1.0) * self.g[(k, l)] * d[k] * d[l];
                }
            }
        }
        self.diag.lambda = lambda;

        // Update: K = P⁻ Hᵀ S⁻¹ with H = [I 0] and S = s I: per row, the gain on p is
        // P_pp⁻ / s and on J_a it is C⁻ / s.
        self.p = p_pred + nu * (ppp / s);
        self.j += nu * (c / s).transpose();
        self.ppp = ppp - ppp * ppp / s;
        self.c = c - c * (ppp / s);
        let g_new = g - c * c.transpose() / s;
        // Kept exactly symmetric: the fading's products round differently on either side of
        // the diagonal. Without fading every term is symmetric to the bit already (c cᵀ is,
        // products commute), so the mean would change nothing.
        self.g = if lambda > 1.0 {
            (g_new + g_new.transpose()) * 0.5
        } else {
            g_new
        };
        self.diag.updates += 1;
        self.diag.trace_p = self.trace_p();
        self.diag.sigma = self.sigma();

        // One pass: an entry that is not finite, or larger than the bound.
        let max = self.cfg.max_jacobian_entry;
        let runaway = (self.j.as_slice().iter()).any(|v| !v.is_finite() || v.abs() > max)
            || !self.p.as_slice().iter().all(|v| v.is_finite())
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
