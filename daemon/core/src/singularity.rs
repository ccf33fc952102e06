//! Singularity handling: a slow-down band and a halt on the smallest singular value σ_min of
//! the Jacobian weighted by the joints' speeds (`J W^½`, the number the controller's damping
//! uses, see [`crate::controller`]), with hysteresis, for motion **towards** the singularity
//! only.
//!
//! Near a singularity some tip direction `u` costs joint rates of order `1/σ_min`. The damping
//! keeps the rates finite; this guard keeps the robot from driving itself in deeper, which
//! matters when something keeps asking for motion along `u` (a streamed or feed-forward
//! velocity, a joystick held against the top of the reach). Two parts:
//!
//! - **Before the inverse**, inside the band (`σ_min < slow`), the task velocity's component
//!   along the estimate's weak direction `u` is scaled by `√((σ_min − halt) / (slow − halt))`
//!   when it would lower σ_min, and removed below `halt`.
//! - **After the inverse**, a barrier on σ_min's rate of change `g · ω`: no faster than the
//!   drives can brake before `halt` (anywhere), no faster than `γ (σ_min − halt)` inside the
//!   band (`γ` = [`APPROACH_RATE`]), not at all below `halt`. A command that breaks it is
//!   corrected in the null space of Ĵ where the redundant joints can do it (the tip is not
//!   moved, as far as Ĵ knows), else slowed down as a whole (the tip keeps its direction).
//!
//! The halt latches until σ_min is back above `release = 2 · halt` (the hysteresis: it cannot
//! chatter). Leaving is never slowed.
//!
//! **Whose σ_min.** By default the nominal model's at the measured joints
//! ([`SigmaSource::Model`]): singular values do not change with the sensor's frame, so the
//! model knows the arm's singularities even when it knows nothing of the camera. σ_min of the
//! estimate Ĵ ([`SigmaSource::Estimate`]) is the other choice, and measured to be a poor one:
//! a learnt Ĵ loses the directions the robot has stopped moving in, so its σ_min falls where
//! the arm's does not (on the paper's tracking path to 0.0099 while the arm's stays above
//! 0.066; driving up to the top of the reach, to 0.0015 while the arm's was 0.05), and halting
//! there stalls the robot on its own estimate.
//!
//! **The gradient.** `g = ∂σ_min/∂q` is learnt from what the robot did: each time the joints
//! have moved [`LEARN_STEP`] (weighted norm) since the last update, the observed change of
//! σ_min and the joints' change correct `g` by a rank-one (Broyden) update, the way the
//! `broyden` estimator learns Ĵ. Before anything is learnt `g = 0` and nothing is corrected:
//! this is why the paper's home pose, where the youBot starts with σ_min = 0, can be left.
//! Motion away from it raises σ_min and teaches the guard which way is out.
//!
//! Pure and allocation-free; the servo owns one guard and feeds it every step.

use std::fmt;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::controller::{
    scale_to_limits, smallest_eigenvalue_psd3, symmetric_eigenvalues3, Control, Weighting,
};

crate::named_enum! {
    /// What the singularity guard did to the last command.
    pub enum Singularity: "singularity state" {
        /// Nothing: σ_min is outside the band, or the motion does not approach it.
        Clear = 0 => "clear",
        /// Motion towards the singularity is slowed (σ_min inside the band).
        Slowing = 1 => "slowing",
        /// Motion towards the singularity is stopped until σ_min is back above the release
        /// level.
        Halted = 2 => "halted",
    }
}

crate::named_enum! {
    /// Whose Jacobian's σ_min the guard watches.
    pub enum SigmaSource: "singularity source" {
        /// The nominal model's Jacobian at the measured joints: the arm's own singularities.
        Model = 0 => "model",
        /// The estimate Ĵ.
        Estimate = 1 => "estimate",
    }
}

/// The band, in units of σ_min (metres per radian for revolute joints).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SingularityBand {
    /// Below this σ_min, motion towards the singularity slows down (0: the guard is off).
    pub slow: f64,
    /// Below this σ_min, motion towards the singularity stops.
    pub halt: f64,
}

impl Default for SingularityBand {
    /// `slow` 0.04, `halt` 0.01 (m/rad). The youBot's arm stretched upwards reaches
    /// σ_min = 0.04 about 0.11 rad short of straight (1.5 mm below the top of its reach) and
    /// 0.01 at 0.027 rad (0.1 mm), where a 1 cm/s tip motion along the weak direction already
    /// costs about 1 rad/s. The paper's scenarios never come near: the arm's σ_min stays above
    /// 0.066 on the tracking path and 0.15 in the regulation.
    fn default() -> Self {
        SingularityBand {
            slow: 0.04,
            halt: 0.01,
        }
    }
}

impl SingularityBand {
    /// No slow-down, no halt (the damping alone).
    pub const OFF: SingularityBand = SingularityBand {
        slow: 0.0,
        halt: 0.0,
    };

    /// Whether the guard is off.
    pub fn is_off(&self) -> bool {
        self.slow == 0.0
    }

    /// The σ_min above which a halt is released.
    pub fn release(&self) -> f64 {
        2.0 * self.halt
    }

    /// Checks the numbers: off, or `0 < halt` and `2 · halt <= slow`, all finite.
    pub fn validate(&self) -> Result<(), BandError> {
        if self.is_off() && self.halt == 0.0 {
            return Ok(());
        }
        let ok = self.slow.is_finite()
            && self.halt.is_finite()
            && self.halt > 0.0
            && self.release() <= self.slow;
        if ok {
            Ok(())
        } else {
            Err(BandError(*self))
        }
    }
}

impl fmt::Display for SingularityBand {
    /// `SLOW,HALT`, or `off`: what `--singularity-band` takes.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_off() {
            f.write_str("off")
        } else {
            write!(f, "{},{}", self.slow, self.halt)
        }
    }
}

/// A band that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandError(pub SingularityBand);

impl fmt::Display for BandError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "singularity band {},{} refused: it must be SLOW,HALT with 0 < HALT and 2·HALT <= \
             SLOW (a halt is released at 2·HALT), or off",
            self.0.slow, self.0.halt
        )
    }
}

impl std::error::Error for BandError {}

/// The unit eigenvector of the symmetric `a` for its eigenvalue `lambda`, or None when that
/// eigenvalue is (nearly) repeated and has no single direction.
fn eigenvector(a: &Matrix3<f64>, lambda: f64) -> Option<Vector3<f64>> {
    let b = a - Matrix3::identity() * lambda;
    let (r0, r1, r2) = (
        b.row(0).transpose(),
        b.row(1).transpose(),
        b.row(2).transpose(),
    );
    let best = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)]
        .into_iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
    let n = best.norm();
    let scale = b.norm_squared();
    // The rows span a plane only if the other two eigenvalues differ from `lambda`.
    (n.is_finite() && scale > 0.0 && n * n > 1e-18 * scale * scale).then(|| best / n)
}

/// How far the joints moved by `dq`, in the inverse's weights: `√(dqᵀ W dq)`.
fn moved<const N: usize>(dq: &SVector<f64, N>, weights: &SVector<f64, N>) -> f64 {
    dq.dot(&dq.component_mul(weights)).sqrt()
}

/// The barrier's correction goes through the null space of Ĵ when that still does at least
/// this share of what the unconstrained correction would (per unit of joint motion).
const NULL_SHARE: f64 = 0.1;

/// Below this multiple of the band's `slow`, σ_min is computed exactly every step.
const EXACT_BELOW: f64 = 2.0;

/// The share of σ_min's largest deceleration, `Σ |gᵢ| aᵢ` (every joint braking at its
/// drive's limit, each in the direction that stops σ_min falling), the braking bound counts on.
/// Measured (`docs/make-singularity.py`, the joystick test in `supervisor/tests.rs`): at 0.5 a
/// joystick held against the top of the reach left the tip 12 mm off its path; at 0.25 5 mm,
/// with σ_min stopped at the halt, and the paper's tracking with the exact model untouched.
const BRAKING_SHARE: f64 = 0.25;

/// `γ`, 1/s: inside the band σ_min may fall no faster than `γ (σ_min − halt)` (a time
/// constant of 0.1 s, ten times the paper's regulation gain).
pub const APPROACH_RATE: f64 = 10.0;

/// How far the joints move between two updates of the learnt gradient (weighted norm, rad or
/// m): small enough to follow the curvature of σ_min, large enough that encoder noise and
/// the estimate's own jitter do not decide.
pub const LEARN_STEP: f64 = 2e-3;

/// The guard's memory. See the module documentation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SingularityGuard<const N: usize> {
    /// The learnt `∂σ_min/∂q`.
    gradient: SVector<f64, N>,
    /// Joints and σ_min at the last update (None: not seen).
    reference: Option<(SVector<f64, N>, f64)>,
    latched: bool,
    /// σ_min of the watched Jacobian this step (NaN: not seen).
    sigma: f64,
    /// What was done this step so far.
    state: Singularity,
}

impl<const N: usize> Default for SingularityGuard<N> {
    fn default() -> Self {
        SingularityGuard {
            gradient: SVector::zeros(),
            reference: None,
            latched: false,
            sigma: f64::NAN,
            state: Singularity::Clear,
        }
    }
}

impl<const N: usize> SingularityGuard<N> {
    /// Forgets what was learnt (a gap in the readings, another plant).
    pub fn forget(&mut self) {
        *self = SingularityGuard::default();
    }

    /// The learnt gradient `∂σ_min/∂q`.
    pub fn gradient(&self) -> &SVector<f64, N> {
        &self.gradient
    }

    /// First half of a step, before the inverse: learns from the joints `q` and σ_min of the
    /// watched Jacobian (its weighted Gram matrix `watched`), then scales the component of
    /// the tip velocity `task` along the estimate's weak direction when that component
    /// approaches the singularity. `est` is the estimate as the inverse weighs it.
    pub fn shape(
        &mut self,
        band: &SingularityBand,
        watched: impl FnOnce() -> Matrix3<f64>,
        est: &Weighting<3, N>,
        q: &SVector<f64, N>,
        task: &Vector3<f64>,
    ) -> Vector3<f64> {
        self.state = Singularity::Clear;
        if band.is_off() {
            self.sigma = f64::NAN;
            return *task;
        }
        // σ_min from the watched Jacobian where it matters, else carried forward with the
        // learnt gradient (first-order, over less than LEARN_STEP of motion): the exact
        // value costs a Jacobian and an eigenvalue, and is taken near the band, at every
        // learning step, and whenever the joints have moved LEARN_STEP.
        let predicted = self.reference.map(|(q_ref, sigma_ref)| {
            let dq = q - q_ref;
            (moved(&dq, &est.weights), sigma_ref + self.gradient.dot(&dq))
        });
        let sigma = match predicted {
            Some((moved, p)) if moved < LEARN_STEP && p >= EXACT_BELOW * band.slow => p,
            _ => {
                let exact = smallest_eigenvalue_psd3(&watched()).max(0.0).sqrt();
                if exact.is_finite() {
                    self.learn(q, exact, &est.weights);
                }
                exact
            }
        };
        self.sigma = sigma;
        if !sigma.is_finite() {
            return *task;
        }
        if self.latched && sigma >= band.release() {
            self.latched = false;
        }
        if sigma >= band.slow {
            return *task;
        }
        let ev = symmetric_eigenvalues3(&est.gram);
        let Some(u) = eigenvector(&est.gram, ev[0]) else {
            return *task;
        };
        // The joints' motion for a tip velocity along u (up to a positive factor), and what
        // it does to σ_min as far as the guard has learnt.
        let c = u.dot(task);
        let falls = self.gradient.dot(&(est.j_w.transpose() * u)) * c;
        if falls >= 0.0 {
            return *task;
        }
        if sigma <= band.halt {
            self.latched = true;
        }
        let keep = if self.latched {
            0.0
        } else {
            ((sigma - band.halt) / (band.slow - band.halt))
                .clamp(0.0, 1.0)
                .sqrt()
        };
        self.state = if self.latched {
            Singularity::Halted
        } else {
            Singularity::Slowing
        };
        task - u * ((1.0 - keep) * c)
    }

    /// Second half of a step, after the inverse: corrects `control` (unless it holds) to the
    /// band's bound on σ_min's rate of change, by a change of the rates in the null space of
    /// the estimate `j_hat` (weighted as `est`) where the redundant joints can do it (the tip
    /// is not moved, as far as Ĵ knows), else by slowing the whole command down; within
    /// `rate_limits`. Records σ_min and what was done in `control`.
    pub fn constrain(
        &mut self,
        band: &SingularityBand,
        j_hat: &SMatrix<f64, 3, N>,
        est: &Weighting<3, N>,
        rate_limits: &SVector<f64, N>,
        accel_limits: &SVector<f64, N>,
        control: &mut Control<N>,
    ) {
        let sigma = self.sigma;
        control.sigma_min = sigma;
        control.singularity = self.state;
        if band.is_off() || !sigma.is_finite() || control.held {
            return;
        }
        let rate = self.gradient.dot(&control.omega);
        let bound = if self.latched || sigma <= band.halt {
            0.0
        } else {
            // Inside the band, ever more slowly; anywhere, no faster than the drives can brake
            // before the halt.
            let decel: f64 = BRAKING_SHARE
                * self
                    .gradient
                    .iter()
                    .zip(accel_limits.iter())
                    .map(|(g, a)| g.abs() * a)
                    .sum::<f64>();
            let d = sigma - band.halt;
            let braking = (decel * d).sqrt();
            if sigma < band.slow {
                -(APPROACH_RATE * d).min(braking)
            } else {
                -braking
            }
        };
        if rate < bound {
            if sigma <= band.halt {
                self.latched = true;
            }
            let wg = self.gradient.component_mul(&est.weights);
            let gwg = self.gradient.dot(&wg);
            // The part of W g that leaves the tip where it is (the damped projection the
            // controller's null-space tasks use).
            let damped = est.gram + Matrix3::identity() * control.damping;
            let null = damped
                .cholesky()
                .map(|c| wg - est.j_w.transpose() * c.solve(&(j_hat * wg)));
            match null {
                Some(n) if self.gradient.dot(&n) > NULL_SHARE * gwg => {
                    control.omega += n * ((bound - rate) / self.gradient.dot(&n));
                    control.rate_scale *= scale_to_limits(&mut control.omega, rate_limits);
                }
                // The redundancy cannot help: the whole command slows down, so the tip keeps
                // its direction (as at the drives' speed limits).
                _ => {
                    let s = (bound / rate).clamp(0.0, 1.0);
                    control.omega *= s;
                    control.rate_scale *= s;
                }
            }
            if control.singularity == Singularity::Clear {
                control.singularity = Singularity::Slowing;
            }
        }
        if self.latched {
            control.singularity = Singularity::Halted;
        }
    }

    /// The rank-one update of the gradient once the joints have moved [`LEARN_STEP`].
    fn learn(&mut self, q: &SVector<f64, N>, sigma: f64, weights: &SVector<f64, N>) {
        let Some((q_ref, sigma_ref)) = self.reference else {
            self.reference = Some((*q, sigma));
            return;
        };
        let dq = q - q_ref;
        let moved = moved(&dq, weights);
        if !moved.is_finite() {
            self.forget();
            return;
        }
        if moved < LEARN_STEP {
            return;
        }
        let surprise = (sigma - sigma_ref) - self.gradient.dot(&dq);
        self.gradient += dq * (surprise / dq.norm_squared());
        self.reference = Some((*q, sigma));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::{control_with, weighted, ControllerConfig};

    type Q = SVector<f64, 3>;

    /// An elbow arm: yaw, then two unit links pitching in the vertical plane. Singular when
    /// stretched (q₂ = 0), its weak direction then along the arm.
    fn forward(q: &Q) -> Vector3<f64> {
        let (a1, a12) = (q[1], q[1] + q[2]);
        let r = a1.cos() + a12.cos();
        Vector3::new(r * q[0].cos(), r * q[0].sin(), a1.sin() + a12.sin())
    }

    fn jacobian(q: &Q) -> SMatrix<f64, 3, 3> {
        let (a1, a12) = (q[1], q[1] + q[2]);
        let r = a1.cos() + a12.cos();
        let (s0, c0) = q[0].sin_cos();
        let (dr1, dh1) = (-a1.sin() - a12.sin(), a1.cos() + a12.cos());
        let (dr2, dh2) = (-a12.sin(), a12.cos());
        SMatrix::<f64, 3, 3>::new(
            -r * s0,
            dr1 * c0,
            dr2 * c0,
            r * c0,
            dr1 * s0,
            dr2 * s0,
            0.0,
            dh1,
            dh2,
        )
    }

    /// A P law (gain 2) through the damped inverse and the guard, 1 ms steps: the final
    /// joints and every step's command.
    fn drive(
        band: SingularityBand,
        guard: &mut SingularityGuard<3>,
        mut q: Q,
        target: Vector3<f64>,
        steps: usize,
    ) -> (Q, Vec<Control<3>>) {
        let mut cfg = ControllerConfig::<3>::new(2.0, 5.0);
        cfg.singularity = band;
        let mut seen = Vec::new();
        for _ in 0..steps {
            let j = jacobian(&q);
            let task = (target - forward(&q)) * 2.0;
            let est = weighted(&cfg, &j);
            let gram = est.gram;
            let task = guard.shape(&band, || gram, &est, &q, &task);
            let mut c = control_with(&cfg, &j, &task, &Q::zeros());
            guard.constrain(&band, &j, &est, &cfg.rate_limits, &cfg.accel_limits, &mut c);
            // The arm's σ_min, also when the guard is off (and reports none).
            c.sigma_min = smallest_eigenvalue_psd3(&gram).sqrt();
            q += c.omega * 1e-3;
            seen.push(c);
        }
        (q, seen)
    }

    fn lowest(seen: &[Control<3>]) -> f64 {
        seen.iter()
            .map(|c| c.sigma_min)
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn driving_into_the_stretched_arm_slows_then_halts_and_leaving_works() {
        let band = SingularityBand::default();
        let mut guard = SingularityGuard::default();
        // Bent at the elbow, asked for a point beyond reach.
        let q0 = Q::new(0.1, 0.2, 0.9);
        let beyond = Vector3::new(2.0, 0.4, 0.6);
        let (q, seen) = drive(band, &mut guard, q0, beyond, 10_000);
        let states: Vec<Singularity> = seen.iter().map(|c| c.singularity).collect();
        assert!(states.contains(&Singularity::Slowing), "no slow-down");
        assert_ne!(*states.last().unwrap(), Singularity::Clear);
        // Stopped at the halt: braked before it, not through it.
        let low = lowest(&seen);
        assert!(
            low > 0.95 * band.halt && low < 1.5 * band.halt,
            "σ_min went down to {low}, the halt is at {}",
            band.halt
        );
        // The tip still went as far as it could: the direction it could not go was held.
        let reach = forward(&q);
        assert!(
            reach.norm() > 1.99 && reach.norm() < 2.0,
            "{}",
            reach.norm()
        );
        // Off, the same drive goes deep into the singularity.
        let (_, seen_off) = drive(
            SingularityBand::OFF,
            &mut SingularityGuard::default(),
            q0,
            beyond,
            10_000,
        );
        assert!(
            lowest(&seen_off) < band.halt / 10.0,
            "{}",
            lowest(&seen_off)
        );
        // A target back inside: the halt lets go once σ_min has risen, and the tip gets there.
        let inside = Vector3::new(1.2, 0.2, 0.6);
        let (q, seen) = drive(band, &mut guard, q, inside, 10_000);
        assert_eq!(seen.last().unwrap().singularity, Singularity::Clear);
        assert!((forward(&q) - inside).norm() < 1e-4, "{}", forward(&q));
    }

    #[test]
    fn leaving_the_singular_pose_from_rest_is_not_slowed() {
        let band = SingularityBand::default();
        let mut guard = SingularityGuard::default();
        // Stretched exactly: σ_min is 0 and the guard knows nothing yet.
        let target = Vector3::new(1.0, 0.3, 0.9);
        let (q, seen) = drive(band, &mut guard, Q::new(0.0, 0.3, 0.0), target, 10_000);
        assert!(lowest(&seen) < 1e-9);
        assert!(
            seen.iter().all(|c| c.singularity == Singularity::Clear),
            "leaving was slowed"
        );
        assert!((forward(&q) - target).norm() < 1e-4);
        assert!(guard.gradient().norm() > 0.0, "nothing was learnt");
    }

    #[test]
    fn bad_bands_are_refused() {
        assert!(SingularityBand::default().validate().is_ok());
        assert!(SingularityBand::OFF.validate().is_ok());
        for (slow, halt) in [(0.01, 0.01), (0.04, 0.0), (f64::NAN, 0.01), (0.0, 0.01)] {
            assert!(SingularityBand { slow, halt }.validate().is_err());
        }
    }
}
