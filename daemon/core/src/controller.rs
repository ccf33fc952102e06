//! The task-space controller: `ω = Ĵ⁺ (ẋd + Kp e)` through a damped, weighted least-squares
//! inverse, with joint-rate limits.
//!
//! The inverse is `W Ĵᵀ (Ĵ W Ĵᵀ + μ² I)⁻¹` with `W = diag((limitᵢ / max limit)²)`, so that each
//! joint takes a share of the motion in proportion to the speed it can reach (the base's 0.8 m/s
//! against the arm's 1.57 rad/s), and `μ² = (1 − (σ_min/ε)²) μ_max²` when the smallest singular
//! value σ_min of `Ĵ W^½` is below ε, 0 otherwise (Nakamura / Maciejewski): away from
//! singularities it is the exact weighted pseudo-inverse, at the youBot's singular home pose it
//! stays finite. Rates are limited by scaling the whole vector, so the tip direction is kept.

use std::fmt;

use jservo_model::JointLimit;

use crate::singularity::{BandError, SigmaSource, Singularity, SingularityBand};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Largest accepted proportional gain, 1/s.
pub const MAX_KP: f64 = 1000.0;

/// Largest `Kp · Ts` the sampled loop accepts: each step then removes at most half of the
/// error. A P law on a sampled loop overshoots every step above 1 and diverges above 2; with
/// the sensor's latency and the drives' lag the real margin is smaller still.
pub const MAX_KP_TS: f64 = 0.5;

/// Whether the gains `kp` suit a loop at `rate_hz`; the error says the bound and why.
pub fn check_gain_for_rate(kp: &Vector3<f64>, rate_hz: f64) -> Result<(), String> {
    let bound = MAX_KP_TS * rate_hz;
    match kp.iter().find(|k| **k > bound) {
        Some(k) => Err(format!(
            "kp {k} is too high for a {rate_hz} Hz loop: Kp·Ts must be <= {MAX_KP_TS} (at most \
             half the error removed per step; above 1 the sampled loop overshoots every step, \
             above 2 it diverges), so kp <= {bound} 1/s at this rate"
        )),
        None => Ok(()),
    }
}
/// What a moving target without feed-forward gets told (each program adds its own remedy).
pub const TRAILING_HINT: &str = "feed-forward is off while the target moves: the P law alone \
trails it by about speed/Kp (~0.3 m on the paper's path)";

/// A joint this close to a position limit (rad or m) counts as at it.
pub const AT_LIMIT: f64 = 1e-3;

/// Controller tuning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig<const N: usize> {
    /// Proportional gain per task axis, 1/s.
    pub kp: Vector3<f64>,
    /// Add the desired tip velocity `ẋd` (the paper's law has none).
    pub feedforward: bool,
    /// Singular-value threshold ε below which damping starts.
    pub dls_epsilon: f64,
    /// Damping μ_max at an exact singularity.
    pub dls_mu_max: f64,
    /// Widens the damping band with the speed the task asks for, in the position task:
    /// `ε = max(dls_epsilon, k |v| / ω_max)` and `μ_max = max(dls_mu_max, MU_PER_EPSILON · ε)`
    /// for a task velocity `v` and the fastest joint's rate limit `ω_max` (the weighted
    /// Jacobian's σ is in metres per radian of that joint). Why: a direction whose σ is below
    /// `|v| / ω_max` cannot be followed at that speed by any drive; undamped, the inverse asks
    /// the drives for rates they clip, the command is scaled down as a whole and every
    /// direction of the tip falls behind, and a learned Ĵ that underestimates its weakest σ
    /// whips the arm. Damped, the weak direction alone gives way. At rest (`v → 0`) the band
    /// is the fixed one, so regulation converges as before. 0: the fixed band.
    pub speed_damping: f64,
    /// Largest joint rate per joint (m/s or rad/s).
    pub rate_limits: SVector<f64, N>,
    /// Gain of the posture task in the null space, 1/s (0: the paper's law, nothing else).
    pub posture_gain: f64,
    /// The posture the redundant joints drift back to.
    pub posture: SVector<f64, N>,
    /// Which joints the posture holds (0: free).
    pub posture_weights: SVector<f64, N>,
    /// Joint-limit avoidance in the null space: a joint inside the band near a position limit
    /// is pushed away at up to this fraction of its rate limit (0: off).
    pub limit_gain: f64,
    /// The drives' acceleration limits (m/s², rad/s²; infinite: unknown): a joint is taken out
    /// of the inverse once its braking distance reaches its position limit.
    pub accel_limits: SVector<f64, N>,
    /// The slow-down band and halt on σ_min for motion towards a singularity (see
    /// [`crate::singularity`]).
    pub singularity: SingularityBand,
    /// Whose σ_min the band applies to.
    pub singularity_source: SigmaSource,
}

/// Distance kept from every position limit on top of the braking distance (rad or m): the
/// drives lag their commands (20 ms at 1.57 rad/s is 0.03 rad).
pub const LIMIT_MARGIN: f64 = 0.05;

/// The damping at an exact singularity per unit of the speed-widened threshold (see
/// [`ControllerConfig::speed_damping`]): `μ_max = 0.9 ε`.
pub const MU_PER_EPSILON: f64 = 0.9;

/// The activation band of the joint-limit avoidance: this fraction of each joint's range at
/// either end.
pub const LIMIT_BAND: f64 = 0.1;

impl<const N: usize> ControllerConfig<N> {
    /// Gain `kp` on each axis, no feed-forward, and rate limits of `max_rate` on every joint.
    pub fn new(kp: f64, max_rate: f64) -> Self {
        ControllerConfig {
            kp: Vector3::repeat(kp),
            feedforward: false,
            dls_epsilon: 0.05,
            dls_mu_max: 0.05,
            speed_damping: 0.0,
            rate_limits: SVector::<f64, N>::repeat(max_rate),
            posture_gain: 0.0,
            posture: SVector::zeros(),
            posture_weights: SVector::zeros(),
            limit_gain: 0.0,
            accel_limits: SVector::repeat(f64::INFINITY),
            singularity: SingularityBand::default(),
            singularity_source: SigmaSource::Model,
        }
    }

    /// Holds the redundant joints near `posture` (weights: which joints) with `gain`.
    pub fn with_posture(mut self, gain: f64, posture: [f64; N], weights: [f64; N]) -> Self {
        self.posture_gain = gain;
        self.posture = SVector::from(posture);
        self.posture_weights = SVector::from(weights);
        self
    }

    /// Lowers each joint's rate limit to `limits` where that is smaller (the drives' speed
    /// limits: a command the drives cannot follow bends the tip's path).
    pub fn limit_rates(&mut self, limits: &[f64; N]) {
        for (r, l) in self.rate_limits.iter_mut().zip(limits) {
            *r = r.min(*l);
        }
    }

    /// Checks every number; a controller never runs with a value it cannot use.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !self
            .kp
            .iter()
            .all(|k| k.is_finite() && *k > 0.0 && *k <= MAX_KP)
        {
            return Err(ConfigError::Gain);
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        if !(positive(self.dls_epsilon)
            && positive(self.dls_mu_max)
            && non_negative(self.speed_damping))
        {
            return Err(ConfigError::Damping);
        }
        if !self.rate_limits.iter().all(|r| r.is_finite() && *r > 0.0) {
            return Err(ConfigError::RateLimit);
        }
        if !(self.posture_gain.is_finite() && (0.0..=MAX_KP).contains(&self.posture_gain)) {
            return Err(ConfigError::Posture);
        }
        self.singularity
            .validate()
            .map_err(|e| ConfigError::Singularity(e.0))?;
        Ok(())
    }
}

/// A controller setting that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConfigError {
    /// Kp must be finite, > 0 and ≤ [`MAX_KP`].
    Gain,
    /// Damping parameters must be finite and > 0 (the speed widening >= 0).
    Damping,
    /// Rate limits must be finite and > 0.
    RateLimit,
    /// The posture gain must be finite, >= 0 and <= [`MAX_KP`].
    Posture,
    /// The singularity band is not usable (see [`SingularityBand::validate`]).
    Singularity(SingularityBand),
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Gain => write!(f, "Kp must be finite, > 0 and <= {MAX_KP} 1/s"),
            ConfigError::Damping => f.write_str(
                "damping parameters must be finite and > 0 (the speed damping finite and >= 0)",
            ),
            ConfigError::RateLimit => f.write_str("joint-rate limits must be finite and > 0"),
            ConfigError::Posture => write!(
                f,
                "the posture gain must be finite, >= 0 and <= {MAX_KP} 1/s"
            ),
            ConfigError::Singularity(b) => BandError(*b).fmt(f),
        }
    }
}

impl std::error::Error for ConfigError {}

/// What the controller produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Control<const N: usize> {
    /// Joint-rate command.
    pub omega: SVector<f64, N>,
    /// Damping μ² used (0 away from singularities).
    pub damping: f64,
    /// Factor the rates were scaled by to respect the limits (1 = not limited).
    pub rate_scale: f64,
    /// The command could not be computed from finite numbers (or there is no tip yet): zero
    /// rates were commanded.
    pub held: bool,
    /// Joints left out of the inverse because they sit at a position limit the command would
    /// push them into.
    pub blocked_joints: u32,
    /// Which: bit `i` for joint `i`.
    pub blocked_mask: u32,
    /// What the singularity guard did (set by the guard, which the servo owns).
    pub singularity: Singularity,
    /// σ_min of a Jacobian weighted as the inverse weighs it: the inverse's own from the
    /// controller, replaced by the one the singularity guard watches when it runs (the servo
    /// reports NaN with the guard off; [`control_limited_weighted`] leaves it to the guard).
    pub sigma_min: f64,
}

impl<const N: usize> Control<N> {
    /// Zero rates.
    pub fn hold() -> Control<N> {
        Control {
            omega: SVector::zeros(),
            damping: 0.0,
            rate_scale: 1.0,
            held: true,
            blocked_joints: 0,
            blocked_mask: 0,
            singularity: Singularity::Clear,
            sigma_min: f64::NAN,
        }
    }
}

/// Eigenvalues of a symmetric 3×3 matrix, smallest first (closed form, no iteration).
pub fn symmetric_eigenvalues3(a: &Matrix3<f64>) -> [f64; 3] {
    let p1 = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let q = a.trace() / 3.0;
    if p1 <= f64::EPSILON * (a.norm_squared() + f64::MIN_POSITIVE) {
        let mut e = [a[(0, 0)], a[(1, 1)], a[(2, 2)]];
        e.sort_by(|x, y| x.total_cmp(y));
        return e;
    }
    let p2 = (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    let b = (a - Matrix3::identity() * q) / p;
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let e_max = q + 2.0 * p * phi.cos();
    let e_min = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let e_mid = 3.0 * q - e_max - e_min;
    [e_min, e_mid, e_max]
}

/// The smallest eigenvalue of a symmetric positive semi-definite 3×3 matrix (a Gram matrix
/// `J W Jᵀ`): Newton's method on the characteristic polynomial from 0, which climbs to the
/// smallest root without overshooting it (left of it the polynomial is increasing and
/// concave). Five times cheaper than [`symmetric_eigenvalues3`] (no trigonometry); NaN for a
/// non-finite matrix.
pub fn smallest_eigenvalue_psd3(a: &Matrix3<f64>) -> f64 {
    if !a.as_slice().iter().all(|v| v.is_finite()) {
        return f64::NAN;
    }
    let (tr, c2, det) = characteristic3(a);
    if det <= 0.0 || tr <= 0.0 {
        return 0.0;
    }
    let mut x = 0.0f64;
    for _ in 0..64 {
        let p = ((x - tr) * x + c2) * x - det;
        let dp = (3.0 * x - 2.0 * tr) * x + c2;
        if p >= 0.0 || dp <= 0.0 {
            break;
        }
        let step = -p / dp;
        x += step;
        if step <= 1e-16 * tr {
            break;
        }
    }
    x
}

/// A floor under [`smallest_eigenvalue_psd3`] that costs no iteration: `det / c₂` (for a
/// positive semi-definite matrix `λ₁λ₂λ₃ / (λ₁λ₂ + λ₁λ₃ + λ₂λ₃) ≤ λ₁`). It is that
/// function's first Newton step from 0, computed alike, and the steps after it only climb:
/// its result is never below this one, bit for bit. 0 where there is no such step, NaN for a
/// non-finite matrix. For a caller that needs the exact value only below some bound.
pub fn smallest_eigenvalue_psd3_floor(a: &Matrix3<f64>) -> f64 {
    if !a.as_slice().iter().all(|v| v.is_finite()) {
        return f64::NAN;
    }
    let (tr, c2, det) = characteristic3(a);
    if det <= 0.0 || tr <= 0.0 || c2 <= 0.0 {
        return 0.0;
    }
    det / c2
}

/// The coefficients of the characteristic polynomial `x³ − tr x² + c₂ x − det` of `a`.
fn characteristic3(a: &Matrix3<f64>) -> (f64, f64, f64) {
    let minor = |i: usize, j: usize| a[(i, i)] * a[(j, j)] - a[(i, j)] * a[(j, i)];
    let c2 = minor(0, 1) + minor(0, 2) + minor(1, 2);
    (a.trace(), c2, a.determinant())
}

/// Eigenvalues of a symmetric M×M matrix, unordered: cyclic Jacobi rotations until the
/// off-diagonal part is below 1e-15 of the whole (at most 50 sweeps; a 6×6 Gram matrix
/// takes 5–7). On the stack, no allocation (nalgebra's own decomposition needs type-level
/// sizes that a const generic does not give).
pub fn symmetric_eigenvalues<const M: usize>(a: &SMatrix<f64, M, M>) -> SVector<f64, M> {
    let mut a = *a;
    let scale = a.norm_squared();
    for _ in 0..50 {
        let mut off = 0.0;
        for p in 0..M {
            for q in p + 1..M {
                off += a[(p, q)] * a[(p, q)];
            }
        }
        if off <= 1e-30 * scale || off == 0.0 {
            break;
        }
        for p in 0..M {
            for q in p + 1..M {
                let apq = a[(p, q)];
                if apq == 0.0 {
                    continue;
                }
                // The rotation that zeroes a[p][q] (Golub & Van Loan, the symmetric Schur).
                let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let sn = t * c;
                for k in 0..M {
                    let (akp, akq) = (a[(k, p)], a[(k, q)]);
                    a[(k, p)] = c * akp - sn * akq;
                    a[(k, q)] = sn * akp + c * akq;
                }
                for k in 0..M {
                    let (apk, aqk) = (a[(p, k)], a[(q, k)]);
                    a[(p, k)] = c * apk - sn * aqk;
                    a[(q, k)] = sn * apk + c * aqk;
                }
            }
        }
    }
    SVector::from_fn(|i, _| a[(i, i)])
}

/// The smallest eigenvalue of a symmetric positive semi-definite M×M matrix (a Gram matrix
/// `J W Jᵀ`): [`smallest_eigenvalue_psd3`] for the position task; for another size, the
/// matrix is reduced to a tridiagonal one with the same eigenvalues (Householder reflections)
/// and Laguerre's method climbs the characteristic polynomial from left of every root to the
/// smallest (for a polynomial whose roots are all real it converges monotonically, cubically
/// near a simple root and in one step on a cluster, where Newton's method crawls), with
/// [`symmetric_eigenvalues`] as the fallback should it not settle. About 10× cheaper than
/// the Jacobi rotations at 6×6. NaN for a non-finite matrix.
pub fn smallest_eigenvalue_psd<const M: usize>(a: &SMatrix<f64, M, M>) -> f64 {
    if !a.as_slice().iter().all(|v| v.is_finite()) {
        return f64::NAN;
    }
    if M == 3 {
        return smallest_eigenvalue_psd3(&Matrix3::from_fn(|r, c| a[(r, c)]));
    }
    let scale = a.trace();
    if M == 0 || scale <= 0.0 {
        return 0.0;
    }
    let (diag, off) = tridiagonal(&(a / scale));
    match smallest_root_laguerre(&diag, &off) {
        Some(x) => (x * scale).max(0.0),
        None => symmetric_eigenvalues(a).min().max(0.0),
    }
}

/// The diagonal and the subdiagonal of a tridiagonal matrix similar to the symmetric `a`
/// (Householder reflections `H = I − 2vvᵀ` zeroing each column below its subdiagonal, applied
/// on both sides as `A − 2(v wᵀ + w vᵀ)`, `w = A v − (vᵀ A v) v`). `off[i]` couples `i` and
/// `i + 1`; `off[M − 1]` is unused.
fn tridiagonal<const M: usize>(a: &SMatrix<f64, M, M>) -> (SVector<f64, M>, SVector<f64, M>) {
    let mut a = *a;
    for k in 0..M.saturating_sub(2) {
        let mut v = SVector::<f64, M>::zeros();
        let mut norm_sq = 0.0;
        for i in k + 1..M {
            v[i] = a[(i, k)];
            norm_sq += v[i] * v[i];
        }
        let tail = norm_sq - v[k + 1] * v[k + 1];
        if tail <= 1e-300 {
            continue; // Already tridiagonal in this column.
        }
        let alpha = -v[k + 1].signum() * norm_sq.sqrt();
        v[k + 1] -= alpha;
        v /= v.norm();
        let p = a * v;
        let w = p - v * v.dot(&p);
        a -= (v * w.transpose() + w * v.transpose()) * 2.0;
    }
    (
        SVector::from_fn(|i, _| a[(i, i)]),
        SVector::from_fn(|i, _| if i + 1 < M { a[(i + 1, i)] } else { 0.0 }),
    )
}

/// The smallest eigenvalue of the symmetric tridiagonal matrix (`diag`, `off`) whose
/// eigenvalues lie in about [0, 1]: Laguerre's iteration on `det(T − xI)` (the three-term
/// recurrence gives it with its first two derivatives) from just left of 0. None if it does
/// not settle in 40 steps.
fn smallest_root_laguerre<const M: usize>(
    diag: &SVector<f64, M>,
    off: &SVector<f64, M>,
) -> Option<f64> {
    let n = M as f64;
    let mut x = -1e-12;
    for _ in 0..40 {
        // p_k = (d_k − x) p_{k−1} − e_{k−1}² p_{k−2}, and its derivatives in x.
        let (mut p, mut dp, mut ddp) = (1.0f64, 0.0f64, 0.0f64);
        let (mut p1, mut dp1, mut ddp1) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..M {
            let e2 = if k > 0 { off[k - 1] * off[k - 1] } else { 0.0 };
            let d = diag[k] - x;
            let next = d * p - e2 * p1;
            let dnext = -p + d * dp - e2 * dp1;
            let ddnext = -2.0 * dp + d * ddp - e2 * ddp1;
            (p1, dp1, ddp1) = (p, dp, ddp);
            (p, dp, ddp) = (next, dnext, ddnext);
        }
        if p == 0.0 {
            return Some(x);
        }
        let g = dp / p;
        let h = g * g - ddp / p;
        let root = ((n - 1.0) * (n * h - g * g)).max(0.0).sqrt();
        // Left of every root g < 0: the larger denominator in size steps right.
        let denom = if g < 0.0 { g - root } else { g + root };
        if denom == 0.0 || !denom.is_finite() {
            return None;
        }
        // Climbing: a step left can only be rounding at the root.
        let step = -n / denom;
        if step <= 0.0 {
            return Some(x);
        }
        x += step;
        if step <= 1e-15 * x.abs() + 1e-16 {
            return Some(x);
        }
    }
    None
}

/// `ω = Ĵ⁺ (ẋd + Kp e)` with damping and rate limits. Pure and allocation-free.
pub fn control<const N: usize>(
    config: &ControllerConfig<N>,
    j_hat: &SMatrix<f64, 3, N>,
    error: &Vector3<f64>,
    desired_velocity: &Vector3<f64>,
) -> Control<N> {
    let task = task_velocity(config, error, desired_velocity);
    control_with(config, j_hat, &task, &SVector::zeros())
}

/// The tip velocity the P law asks for, `Kp e` (plus `ẋd` with feed-forward).
pub fn task_velocity<const N: usize>(
    config: &ControllerConfig<N>,
    error: &Vector3<f64>,
    desired_velocity: &Vector3<f64>,
) -> Vector3<f64> {
    let task = config.kp.component_mul(error);
    if config.feedforward {
        task + desired_velocity
    } else {
        task
    }
}

/// A Jacobian as the inverse weighs it, computed once per step and shared by the controller
/// and the singularity guard; `M` task rows (3: the position task, 6: the pose task).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weighting<const M: usize, const N: usize> {
    /// The joint weights, `W = diag((limitᵢ / max limit)²)`: the inverse minimises
    /// `Σ (ωᵢ / limitᵢ)²`, so each joint does a share of the motion in proportion to what it
    /// can do (equal limits: W = I, the plain damped pseudo-inverse).
    pub weights: SVector<f64, N>,
    /// `J W`.
    pub j_w: SMatrix<f64, M, N>,
    /// The Gram matrix `J W Jᵀ`, whose smallest eigenvalue is `σ_min(J W^½)²`.
    pub gram: SMatrix<f64, M, M>,
}

/// `j` weighted by `config`'s rate limits (see [`Weighting`]).
pub fn weighted<const M: usize, const N: usize>(
    config: &ControllerConfig<N>,
    j: &SMatrix<f64, M, N>,
) -> Weighting<M, N> {
    let top = config.rate_limits.max();
    let weights = config.rate_limits.map(|l| (l / top).powi(2));
    let j_w = SMatrix::<f64, M, N>::from_fn(|r, c| j[(r, c)] * weights[c]);
    Weighting {
        weights,
        j_w,
        gram: j_w * j.transpose(),
    }
}

/// Scales `omega` down as a whole so that no joint exceeds its rate limit (the tip keeps its
/// direction); returns the factor (1: not limited).
pub fn scale_to_limits<const N: usize>(
    omega: &mut SVector<f64, N>,
    rate_limits: &SVector<f64, N>,
) -> f64 {
    let scale = omega
        .iter()
        .zip(rate_limits.iter())
        .filter(|(w, l)| w.abs() > **l)
        .fold(1.0f64, |s, (w, l)| s.min(l / w.abs()));
    if scale < 1.0 {
        *omega *= scale;
    }
    scale
}

/// The joint rates for the task velocity `task` (M rows: the tip's velocity, and in the pose
/// task the rates of its orientation coordinates), plus `null`, a joint motion projected into
/// the null space of Ĵ, `(I − Ĵ⁺ Ĵ) null`, so that it moves the redundant joints without moving
/// the tip (as far as Ĵ knows). Pure and allocation-free.
pub fn control_with<const M: usize, const N: usize>(
    config: &ControllerConfig<N>,
    j_hat: &SMatrix<f64, M, N>,
    task: &SVector<f64, M>,
    null: &SVector<f64, N>,
) -> Control<N> {
    solve(
        config,
        j_hat,
        &weighted(config, j_hat),
        task,
        null,
        SigmaMin::Report,
    )
}

/// Whether a solve reports σ_min ([`Control::sigma_min`]) or leaves it NaN for a caller that
/// has its own (the singularity guard): then the eigenvalue is worked out only when the
/// damping needs it, in the position task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SigmaMin {
    Report,
    Unneeded,
}

/// The damping band `(ε, μ_max)` for the task velocity `task`: the fixed one, widened with the
/// task's speed by [`ControllerConfig::speed_damping`] in the position task (`M = 3`). A task
/// with orientation rows keeps the fixed band: their σ are in the pose weight's units, so a
/// threshold from the tip's speed in metres would damp them for good (measured: the youBot's
/// pose on the paper's path ended 0.4 rad off instead of 0.04).
pub fn damping_band<const M: usize, const N: usize>(
    config: &ControllerConfig<N>,
    task: &SVector<f64, M>,
) -> (f64, f64) {
    if M != 3 {
        return (config.dls_epsilon, config.dls_mu_max);
    }
    let wide = config.speed_damping * task.norm() / config.rate_limits.max();
    if wide > config.dls_epsilon {
        (wide, config.dls_mu_max.max(MU_PER_EPSILON * wide))
    } else {
        (config.dls_epsilon, config.dls_mu_max)
    }
}

/// [`control_with`] for `j_hat` already weighted as `wt`.
fn solve<const M: usize, const N: usize>(
    config: &ControllerConfig<N>,
    j_hat: &SMatrix<f64, M, N>,
    wt: &Weighting<M, N>,
    task: &SVector<f64, M>,
    null: &SVector<f64, N>,
    sigma: SigmaMin,
) -> Control<N> {
    let held = Control::hold();
    let (jw, jjt) = (&wt.j_w, &wt.gram);
    if !task.iter().chain(jjt.iter()).all(|v| v.is_finite()) {
        return held;
    }
    let (epsilon, mu_max) = damping_band(config, task);
    let eps_sq = epsilon * epsilon;
    // Above ε the damping is 0 whatever σ_min is exactly, and the floor is enough to say so.
    let unneeded = sigma == SigmaMin::Unneeded
        && M == 3
        && smallest_eigenvalue_psd3_floor(&Matrix3::from_fn(|r, c| jjt[(r, c)])) >= eps_sq;
    let sigma_min_sq = if unneeded {
        f64::NAN
    } else {
        smallest_eigenvalue_psd(jjt).max(0.0)
    };
    let damping = if sigma_min_sq < eps_sq {
        (1.0 - sigma_min_sq / eps_sq) * mu_max * mu_max
    } else {
        0.0
    };
    let Some(chol) = (jjt + SMatrix::<f64, M, M>::identity() * damping).cholesky() else {
        return held;
    };
    let mut omega = jw.transpose() * chol.solve(task);
    if null.iter().any(|v| *v != 0.0) {
        omega += null - jw.transpose() * chol.solve(&(j_hat * null));
    }
    let rate_scale = scale_to_limits(&mut omega, &config.rate_limits);
    if !omega.as_slice().iter().all(|v| v.is_finite()) {
        return held;
    }
    Control {
        omega,
        damping,
        rate_scale,
        held: false,
        blocked_joints: 0,
        blocked_mask: 0,
        singularity: Singularity::Clear,
        sigma_min: match sigma {
            SigmaMin::Report => sigma_min_sq.sqrt(),
            SigmaMin::Unneeded => f64::NAN,
        },
    }
}

/// The null-space motion that pushes joints out of the band near their position limits
/// ([`LIMIT_BAND`] of the range): zero outside the band, growing linearly to
/// `limit_gain × rate limit` at the limit itself, away from it (ViSP's activation band).
pub fn limit_avoidance<const N: usize>(
    config: &ControllerConfig<N>,
    q: &SVector<f64, N>,
    limits: &[JointLimit; N],
) -> SVector<f64, N> {
    SVector::from_fn(|i, _| {
        let l = limits[i];
        let range = l.upper - l.lower;
        if !range.is_finite() || range <= 0.0 {
            return 0.0;
        }
        let band = LIMIT_BAND * range;
        let push = if q[i] > l.upper - band {
            -(q[i] - (l.upper - band)) / band
        } else if q[i] < l.lower + band {
            ((l.lower + band) - q[i]) / band
        } else {
            0.0
        };
        push.clamp(-1.0, 1.0) * config.limit_gain * config.rate_limits[i]
    })
}

/// [`control_with`] for the tip velocity `task` with the null-space tasks the configuration
/// turns on (posture, limit avoidance), and with the joints at a position limit that the
/// command would push further left out of the inverse (their Jacobian columns zeroed, the rest re-solved): a joint held at its
/// stop moves nothing, and leaving it in lets the other joints wait for it. Pure and
/// allocation-free.
pub fn control_limited<const M: usize, const N: usize>(
    config: &ControllerConfig<N>,
    j_hat: &SMatrix<f64, M, N>,
    task: &SVector<f64, M>,
    q: &SVector<f64, N>,
    limits: &[JointLimit; N],
) -> Control<N> {
    let wt = weighted(config, j_hat);
    limited(config, j_hat, &wt, task, q, limits, SigmaMin::Report)
}

/// [`control_limited`] for `j_hat` already weighted as `wt`, for the singularity guard's
/// servo: it weighs `j_hat` once per step for the controller and the guard, and the guard
/// reports σ_min, so this leaves [`Control::sigma_min`] NaN (and skips the eigenvalue
/// where the damping does not need it).
pub fn control_limited_weighted<const M: usize, const N: usize>(
    config: &ControllerConfig<N>,
    j_hat: &SMatrix<f64, M, N>,
    wt: &Weighting<M, N>,
    task: &SVector<f64, M>,
    q: &SVector<f64, N>,
    limits: &[JointLimit; N],
) -> Control<N> {
    limited(config, j_hat, wt, task, q, limits, SigmaMin::Unneeded)
}

/// [`control_limited`] and [`control_limited_weighted`], which differ only in whether the
/// solve reports σ_min.
fn limited<const M: usize, const N: usize>(
    config: &ControllerConfig<N>,
    j_hat: &SMatrix<f64, M, N>,
    wt: &Weighting<M, N>,
    task: &SVector<f64, M>,
    q: &SVector<f64, N>,
    limits: &[JointLimit; N],
    sigma: SigmaMin,
) -> Control<N> {
    let mut null = if config.posture_gain > 0.0 {
        (config.posture - q).component_mul(&config.posture_weights) * config.posture_gain
    } else {
        SVector::zeros()
    };
    if config.limit_gain > 0.0 {
        null += limit_avoidance(config, q, limits);
    }
    let first = solve(config, j_hat, wt, task, &null, sigma);
    if first.held {
        return first;
    }
    let mut j = *j_hat;
    let (mut blocked, mut mask) = (0, 0u32);
    for i in 0..N {
        // Out of the inverse before the stop, not at it: once the joint could no longer brake
        // (within its drive's acceleration) short of the limit less the margin.
        let (w, a) = (first.omega[i], config.accel_limits[i]);
        let braking = if a.is_finite() && a > 0.0 {
            w * w / (2.0 * a)
        } else {
            0.0
        };
        let keep = AT_LIMIT.max(LIMIT_MARGIN) + braking;
        let low = q[i] <= limits[i].lower + keep && w < 0.0;
        let high = q[i] >= limits[i].upper - keep && w > 0.0;
        if low || high {
            j.column_mut(i).fill(0.0);
            blocked += 1;
            mask |= 1 << i;
        }
    }
    if blocked == 0 {
        return first;
    }
    let mut c = solve(config, &j, &weighted(config, &j), task, &null, sigma);
    c.blocked_joints = blocked;
    c.blocked_mask = mask;
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_model::{Kinematics, Youbot, YoubotQ};

    #[test]
    fn eigenvalues_match_nalgebra() {
        let mats = [
            Matrix3::new(2.0, 0.3, 0.1, 0.3, 1.0, -0.2, 0.1, -0.2, 0.5),
            Matrix3::new(1.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 2.0),
            Matrix3::new(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
        ];
        for a in mats {
            let mut want: Vec<f64> = a.symmetric_eigenvalues().iter().copied().collect();
            want.sort_by(|x, y| x.total_cmp(y));
            let got = symmetric_eigenvalues3(&a);
            for k in 0..3 {
                assert!((got[k] - want[k]).abs() < 1e-12, "{got:?} vs {want:?}");
            }
        }
    }

    /// Uniform numbers in [-1, 1) from a linear congruential generator: the same in every run.
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    #[test]
    fn jacobi_eigenvalues_match_the_closed_form_and_a_6x6_gram() {
        let mut unit = uniform(3);
        for k in 0..500 {
            let j = SMatrix::<f64, 3, 8>::from_fn(|_, _| unit());
            let a = j * j.transpose();
            let mut got: Vec<f64> = symmetric_eigenvalues(&a).iter().copied().collect();
            got.sort_by(f64::total_cmp);
            let want = symmetric_eigenvalues3(&a);
            for i in 0..3 {
                assert!(
                    (got[i] - want[i]).abs() < 1e-12 * a.trace(),
                    "{k}: {got:?} {want:?}"
                );
            }
            // A 6×7 pose Jacobian's Gram matrix, made singular in one direction every third
            // time: the eigenvalues multiply to the determinant and add up to the trace, and
            // the smallest is the Gram's minimum of vᵀ G v over unit v (checked against the
            // vector nalgebra's SVD gives for the smallest singular value).
            let mut j6 = SMatrix::<f64, 6, 7>::from_fn(|_, _| unit());
            if k % 3 == 0 {
                let r = j6.row(0).into_owned() * 0.7 - j6.row(1) * 0.2;
                j6.set_row(5, &r);
            }
            let g = j6 * j6.transpose();
            let ev = symmetric_eigenvalues(&g);
            assert!((ev.sum() - g.trace()).abs() < 1e-12 * g.trace());
            assert!((ev.product() - g.determinant()).abs() < 1e-9 * g.trace().powi(6));
            let sv = j6.singular_values().min();
            assert!((smallest_eigenvalue_psd(&g) - sv * sv).abs() < 1e-12 * g.trace());
        }
    }

    /// The tridiagonal reduction and Laguerre's iteration (the path of every size but 3)
    /// against the Jacobi rotations and nalgebra's SVD, on the matrices that trouble root
    /// finders: well-conditioned, rank-deficient, nearly singular (σ down to 1e-7 of the
    /// largest), eigenvalues in a cluster and all equal, at 4, 6 and 10 rows; and with the
    /// fallback never needed.
    #[test]
    fn the_smallest_eigenvalue_by_laguerre_matches_the_rotations_and_the_svd() {
        fn check<const M: usize, const N: usize>(unit: &mut impl FnMut() -> f64, k: usize) {
            let mut j = SMatrix::<f64, M, N>::from_fn(|_, _| unit());
            match k % 5 {
                // Rank-deficient (N > M: one row a mix of two others).
                1 => {
                    let r = j.row(0).into_owned() * 0.7 - j.row(1) * 0.2;
                    j.set_row(M - 1, &r);
                }
                // Nearly singular: a row off a mix by 1e-7.
                2 => {
                    let r = j.row(0).into_owned() * unit() + j.row(1) * unit();
                    let r = r + j.row(M - 1) * 1e-7;
                    j.set_row(M - 1, &r);
                }
                // Orthogonal rows of equal length (all eigenvalues equal), slightly perturbed
                // in one case out of two.
                3 => {
                    let q = nalgebra::DMatrix::<f64>::from_fn(N, N, |_, _| unit())
                        .qr()
                        .q();
                    let tilt = if k.is_multiple_of(2) { 0.0 } else { 1e-6 };
                    j = SMatrix::<f64, M, N>::from_fn(|r, c| q[(c, r)] * (1.0 + tilt * r as f64));
                }
                _ => {}
            }
            let g = j * j.transpose();
            let (d, e) = tridiagonal(&(g / g.trace()));
            let got = smallest_root_laguerre(&d, &e)
                .unwrap_or_else(|| panic!("{M}×{N} case {k} does not settle: {d:?} {e:?}"))
                * g.trace();
            let sv = nalgebra::DMatrix::from_iterator(M, N, j.iter().copied())
                .singular_values()
                .min();
            let jacobi = symmetric_eigenvalues(&g).min();
            assert!(
                (got - sv * sv).abs() < 1e-12 * g.trace(),
                "{M}×{N} case {k}: {got:e} vs σ² {:e}",
                sv * sv
            );
            assert!(
                (got - jacobi).abs() < 1e-12 * g.trace(),
                "{got:e} vs {jacobi:e}"
            );
            assert!((smallest_eigenvalue_psd(&g) - got.max(0.0)).abs() == 0.0);
        }
        let mut unit = uniform(11);
        for k in 0..600 {
            check::<4, 5>(&mut unit, k);
            check::<6, 7>(&mut unit, k);
            check::<6, 6>(&mut unit, k);
            check::<10, 10>(&mut unit, k);
        }
    }

    #[test]
    fn the_smallest_eigenvalue_by_newton_matches_the_closed_form() {
        let mut unit = uniform(7);
        for k in 0..2000 {
            // Gram matrices of random 3×8 Jacobians, some of them nearly singular.
            let mut j = SMatrix::<f64, 3, 8>::from_fn(|_, _| unit());
            if k % 3 == 0 {
                let r = j.row(0).into_owned() * unit() + j.row(1) * unit();
                j.set_row(2, &(r + j.row(2) * 1e-4));
            }
            let a = j * j.transpose();
            let want = symmetric_eigenvalues3(&a)[0].max(0.0);
            let got = smallest_eigenvalue_psd3(&a);
            assert!(
                (got - want).abs() <= 1e-12 * a.trace(),
                "{got} vs {want} for {a}"
            );
            // The floor the callers skip the iteration on is never above it, bit for bit.
            let floor = smallest_eigenvalue_psd3_floor(&a);
            assert!(floor <= got, "floor {floor} above {got} for {a}");
        }
        assert_eq!(smallest_eigenvalue_psd3(&Matrix3::zeros()), 0.0);
        assert_eq!(smallest_eigenvalue_psd3_floor(&Matrix3::zeros()), 0.0);
        let j = Youbot::paper().jacobian(&YoubotQ::zeros());
        assert!(smallest_eigenvalue_psd3(&(j * j.transpose())) < 1e-15);
        let mut bad = Matrix3::identity();
        bad[(1, 2)] = f64::NAN;
        assert!(smallest_eigenvalue_psd3(&bad).is_nan());
        assert!(smallest_eigenvalue_psd3_floor(&bad).is_nan());
    }

    #[test]
    fn exact_pseudo_inverse_away_from_singularity() {
        let m = Youbot::paper();
        let mut q = YoubotQ::zeros();
        q[4] = 0.6;
        q[5] = 0.4;
        let j = m.jacobian(&q);
        let cfg = ControllerConfig::new(0.7, 100.0);
        let e = Vector3::new(0.1, -0.2, 0.05);
        let c = control(&cfg, &j, &e, &Vector3::zeros());
        assert_eq!(c.damping, 0.0);
        assert!(!c.held);
        // J ω reproduces Kp e exactly.
        assert!((j * c.omega - e * 0.7).norm() < 1e-12);
    }

    #[test]
    fn damped_and_finite_at_the_singular_home_pose() {
        let j = Youbot::paper().jacobian(&YoubotQ::zeros());
        let cfg = ControllerConfig::new(0.7, 100.0);
        let c = control(
            &cfg,
            &j,
            &Vector3::new(0.857, 0.75, -0.398),
            &Vector3::zeros(),
        );
        assert!(c.damping > 0.0 && !c.held);
        assert!(c.omega.iter().all(|v| v.is_finite()));
        // x and y are still driven; nothing can be done about z at home.
        let v = j * c.omega;
        assert!(v.x > 0.0 && v.y > 0.0 && v.z.abs() < 1e-12);
    }

    #[test]
    fn feedforward_and_rate_limits() {
        let m = Youbot::paper();
        let mut q = YoubotQ::zeros();
        q[4] = 0.6;
        let j = m.jacobian(&q);
        let mut cfg = ControllerConfig::new(1.0, 100.0);
        cfg.feedforward = true;
        let xd = Vector3::new(0.2, 0.0, 0.0);
        let c = control(&cfg, &j, &Vector3::zeros(), &xd);
        assert!((j * c.omega - xd).norm() < 1e-12);
        cfg.rate_limits = SVector::repeat(1e-3);
        let c2 = control(&cfg, &j, &Vector3::zeros(), &xd);
        assert!(c2.rate_scale < 1.0);
        assert!(c2.omega.amax() <= 1e-3 + 1e-15);
        // Scaling keeps the direction.
        assert!((c2.omega.normalize() - c.omega.normalize()).norm() < 1e-12);
    }

    #[test]
    fn non_finite_inputs_hold() {
        let j = Youbot::paper().jacobian(&YoubotQ::zeros());
        let cfg = ControllerConfig::new(0.7, 1.0);
        let c = control(
            &cfg,
            &j,
            &Vector3::new(f64::NAN, 0.0, 0.0),
            &Vector3::zeros(),
        );
        assert!(c.held && c.omega == YoubotQ::zeros());
        let mut bad = j;
        bad[(0, 0)] = f64::INFINITY;
        assert!(control(&cfg, &bad, &Vector3::x(), &Vector3::zeros()).held);
    }

    #[test]
    fn the_guards_solve_commands_the_same_without_reporting_sigma() {
        let m = Youbot::paper();
        let mut unit = uniform(11);
        let mut damped = 0;
        for k in 0..500 {
            let q = YoubotQ::from_fn(|_, _| unit() * 1.5);
            let mut j = m.jacobian(&q);
            if k % 2 == 0 {
                // Nearly singular: the damping is on, and the exact σ_min decides it.
                let r = j.row(0).into_owned() * unit();
                j.set_row(2, &(r + j.row(2) * 1e-3));
            }
            let cfg = ControllerConfig::new(0.7, 1.0);
            let e = Vector3::new(unit(), unit(), unit()) * 0.1;
            let told = control_limited(&cfg, &j, &e, &q, m.limits());
            let quiet = control_limited_weighted(&cfg, &j, &weighted(&cfg, &j), &e, &q, m.limits());
            assert!(quiet.sigma_min.is_nan());
            assert_eq!(
                Control {
                    sigma_min: told.sigma_min,
                    ..quiet
                },
                told
            );
            damped += usize::from(told.damping > 0.0);
        }
        assert!(damped > 100, "only {damped} damped steps");
    }

    #[test]
    fn a_joint_at_its_stop_leaves_the_inverse() {
        let m = Youbot::paper();
        let mut q = YoubotQ::zeros();
        q[4] = 0.6;
        q[5] = 0.4;
        let j = m.jacobian(&q);
        let cfg = ControllerConfig::new(1.0, 100.0);
        let e = Vector3::new(0.1, -0.2, 0.05);
        let free = control_limited(&cfg, &j, &e, &q, m.limits());
        assert_eq!(free.blocked_joints, 0);
        assert_eq!(free, control(&cfg, &j, &e, &Vector3::zeros()));
        // Put q2 at its upper stop, in the direction the free command drives it.
        let i = 4;
        let lim = m.limits()[i];
        q[i] = if free.omega[i] > 0.0 {
            lim.upper
        } else {
            lim.lower
        };
        let j = m.jacobian(&q);
        let c = control_limited(&cfg, &j, &e, &q, m.limits());
        if control(&cfg, &j, &e, &Vector3::zeros()).omega[i].signum() == free.omega[i].signum() {
            assert_eq!(c.blocked_joints, 1);
            assert_eq!(c.omega[i], 0.0);
            // The others still make the tip move as asked.
            assert!((j * c.omega - e).norm() < 1e-9, "{}", j * c.omega);
        }
    }

    #[test]
    fn bad_configs_are_refused() {
        let good = ControllerConfig::<8>::new(0.7, 1.0);
        assert!(good.validate().is_ok());
        for kp in [0.0, -1.0, f64::NAN, f64::INFINITY, 2.0 * MAX_KP] {
            let mut c = good;
            c.kp = Vector3::new(1.0, kp, 1.0);
            assert_eq!(c.validate(), Err(ConfigError::Gain));
        }
        let mut c = good;
        c.rate_limits[3] = 0.0;
        assert_eq!(c.validate(), Err(ConfigError::RateLimit));
        for k in [-0.1, f64::NAN, f64::INFINITY] {
            let mut c = good;
            c.speed_damping = k;
            assert_eq!(c.validate(), Err(ConfigError::Damping));
        }
    }

    #[test]
    fn the_damping_band_widens_with_the_speed_asked_and_only_then() {
        let mut cfg = ControllerConfig::<8>::new(1.0, 2.0);
        let fixed = (cfg.dls_epsilon, cfg.dls_mu_max);
        let fast = Vector3::new(0.3, 0.0, 0.4); // 0.5 m/s
        assert_eq!(damping_band(&cfg, &fast), fixed, "0: the fixed band");
        cfg.speed_damping = 0.4;
        // ε = 0.4 · 0.5 m/s / 2 rad/s, μ_max = 0.9 ε.
        let (eps, mu) = damping_band(&cfg, &fast);
        assert!((eps - 0.1).abs() < 1e-15 && (mu - 0.09).abs() < 1e-15);
        // Slower than ε_fixed · ω_max / k: the fixed band.
        assert_eq!(damping_band(&cfg, &(fast * 0.2)), fixed);
        assert_eq!(damping_band(&cfg, &Vector3::zeros()), fixed);
    }

    /// A Jacobian whose z direction is weak (σ = 0.06 m/rad) and drives of 1.5 rad/s: a task
    /// asking 0.4 m/s in x and 0.3 m/s in z needs 5 rad/s for z. Undamped, the rate limit
    /// scales the whole command down and x falls behind with z; with the speed-widened band z
    /// gives way and x keeps its speed. A slow task (regulation near its goal) is solved the
    /// same either way.
    #[test]
    fn a_weak_direction_gives_way_instead_of_the_whole_command() {
        let mut j = SMatrix::<f64, 3, 8>::zeros();
        j[(0, 0)] = 1.0;
        j[(1, 1)] = 1.0;
        j[(2, 2)] = 0.06;
        let mut cfg = ControllerConfig::<8>::new(1.0, 1.5);
        cfg.feedforward = true;
        let v = Vector3::new(0.4, 0.0, 0.3);
        let plain = control(&cfg, &j, &Vector3::zeros(), &v);
        cfg.speed_damping = 0.4;
        let wide = control(&cfg, &j, &Vector3::zeros(), &v);
        assert_eq!(plain.damping, 0.0);
        assert!(plain.rate_scale < 0.5, "{}", plain.rate_scale);
        assert!(wide.damping > 0.0);
        let (vp, vw) = (j * plain.omega, j * wide.omega);
        assert!(vp.x < 0.2, "undamped, x is scaled down with z: {vp}");
        assert!(vw.x > 0.39, "damped, x keeps its speed: {vw}");
        assert!(vw.z > 0.0 && vw.z < v.z);
        assert!(wide.omega.iter().all(|w| w.abs() <= 1.5 + 1e-12));
        let slow = Vector3::new(0.004, 0.0, 0.003);
        let mut fixed = cfg;
        fixed.speed_damping = 0.0;
        assert_eq!(
            control(&cfg, &j, &Vector3::zeros(), &slow),
            control(&fixed, &j, &Vector3::zeros(), &slow)
        );
    }
}

#[cfg(test)]
mod limit_avoidance_tests {
    use super::*;

    #[test]
    fn the_push_is_zero_outside_the_band_and_away_from_the_limit_inside_it() {
        let mut cfg = ControllerConfig::<2>::new(1.0, 2.0);
        cfg.limit_gain = 0.5;
        let top = std::f64::consts::FRAC_PI_2;
        let limits = [
            JointLimit {
                lower: -top,
                upper: top,
            },
            JointLimit::FREE,
        ];
        let at = |q0: f64| limit_avoidance(&cfg, &SVector::from([q0, 100.0]), &limits);
        assert_eq!(
            at(0.0),
            SVector::<f64, 2>::zeros(),
            "mid-range and a free joint: nothing"
        );
        let near_top = at(top - 0.01);
        assert!(
            near_top[0] < 0.0 && near_top[0] > -1.0,
            "pushed down: {near_top}"
        );
        assert!(
            (at(top)[0] + 1.0).abs() < 1e-12,
            "at the limit: gain × rate limit"
        );
        assert!(at(-top + 0.01)[0] > 0.0, "pushed up from the lower limit");
        assert!(
            (at(top + 1.0)[0] + 1.0).abs() < 1e-12,
            "beyond it: no more than at it"
        );
        assert_eq!(at(top)[1], 0.0);
    }
}
