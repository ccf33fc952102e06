//! A short joint-space excitation before the task clock starts, so that the estimator has seen
//! every joint move before it has to steer.
//!
//! Why: a learning estimator knows a Jacobian column only once its joint has moved. A task that
//! starts at once moves the joints the first (possibly poor) estimate picks, so the columns of
//! the others stay at their prior, and near a singular pose (the paper's home pose is one) the
//! pseudo-inverse turns those errors into large, wrong joint rates: the arm can fold into a poor
//! posture by chance. Moving every joint first removes that chance.
//!
//! The signal, for `0 ≤ t < T`: joint `i` follows
//!
//! ```text
//! ωᵢ(t) = aᵢ sin(2π kᵢ t / T)  +  (dᵢ / T) (1 − cos(2π t / T))
//! ```
//!
//! The sines have a distinct whole number of periods `kᵢ = i + 1` per joint: whole periods
//! integrate to zero, and distinct harmonics are orthogonal over `T`, so the joint motions are
//! linearly independent and every column of the Jacobian is observed. Their amplitude is a
//! fraction of each joint's speed limit, reduced until the peak acceleration `aᵢ 2π kᵢ / T` is
//! within half the joint's acceleration limit (the unfold may take the other half); each joint moves first towards the middle of its
//! range. The second term moves joint `i` by `dᵢ` in all, starting and ending at rest: the
//! *unfold*, a step of [`UNFOLD_FRACTION`] of the way from the start pose to the robot's
//! comfortable posture. A start at a singular pose (the paper's home pose, arm upright, where
//! no joint moves the tip vertically) leaves the vertical row of the Jacobian at zero, and a
//! learned estimate's small errors there decide which way the arm folds; the unfold starts the
//! task a little away from the singularity instead.
//!
//! The exact-kinematics baseline (`model`) gets the same excitation, so comparisons stay fair.

use nalgebra::SVector;

use jservo_model::JointLimit;

/// Fraction of each joint's speed limit used as amplitude.
pub const SPEED_FRACTION: f64 = 0.2;

/// Fraction of the way to the comfortable posture the excitation moves the joints.
pub const UNFOLD_FRACTION: f64 = 0.25;

/// Longest excitation accepted, s.
pub const MAX_S: f64 = 10.0;

/// The excitation's rates over time. Pure: the caller supplies the time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Excitation<const N: usize> {
    duration_s: f64,
    amplitude: SVector<f64, N>,
    unfold: SVector<f64, N>,
}

impl<const N: usize> Excitation<N> {
    /// No excitation.
    pub fn none() -> Self {
        Excitation {
            duration_s: 0.0,
            amplitude: SVector::zeros(),
            unfold: SVector::zeros(),
        }
    }

    /// An excitation of `duration_s` seconds for joints starting at `q0` that ends
    /// [`UNFOLD_FRACTION`] of the way to `posture` on the joints `weights` marks (non-zero),
    /// within the joints' speed, acceleration and position limits. `duration_s` outside
    /// `0..=MAX_S` (or not finite) gives none.
    pub fn new(
        duration_s: f64,
        q0: &SVector<f64, N>,
        (posture, weights): ([f64; N], [f64; N]),
        speed: &[f64; N],
        accel: &[f64; N],
        limits: &[JointLimit; N],
    ) -> Self {
        if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= MAX_S) {
            return Self::none();
        }
        let amplitude = SVector::from_fn(|i, _| {
            let w = 2.0 * std::f64::consts::PI * (i + 1) as f64 / duration_s;
            let mut a = (SPEED_FRACTION * speed[i]).min(0.5 * accel[i] / w);
            // The displacement peaks at 2a/w, in the direction of a's sign: towards the middle
            // of the range, and never past a limit.
            let l = limits[i];
            let towards_middle = if l.lower.is_finite() && l.upper.is_finite() {
                0.5 * (l.lower + l.upper) - q0[i]
            } else {
                1.0
            };
            let room = if towards_middle >= 0.0 {
                l.upper - q0[i]
            } else {
                q0[i] - l.lower
            };
            if room.is_finite() {
                a = a.min(0.5 * room.max(0.0) * w * 0.5);
            }
            if a.is_finite() && a > 0.0 {
                a.copysign(towards_middle)
            } else {
                0.0
            }
        });
        // The unfold peaks at 2d/T in speed and 2π d/T² in acceleration: each within half the
        // joint's limit, the other half being the sines'.
        let unfold = SVector::from_fn(|i, _| {
            if weights[i] == 0.0 || !posture[i].is_finite() {
                return 0.0;
            }
            let want = UNFOLD_FRACTION * (posture[i] - q0[i]);
            let cap = (0.25 * speed[i] * duration_s)
                .min(0.25 * accel[i] * duration_s * duration_s / std::f64::consts::PI);
            let d = want.clamp(-cap, cap);
            let l = limits[i];
            let end = q0[i] + d;
            if end > l.lower && end < l.upper {
                d
            } else {
                0.0
            }
        });
        Excitation {
            duration_s,
            amplitude,
            unfold,
        }
    }

    /// Where the joints end relative to where they started (the unfold).
    pub fn displacement(&self) -> SVector<f64, N> {
        self.unfold
    }

    /// How long it lasts, s (0: none).
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Whether `t` (seconds since it began) is inside it.
    pub fn active(&self, t: f64) -> bool {
        t >= 0.0 && t < self.duration_s
    }

    /// The joint rates at `t` seconds since it began (zero outside).
    pub fn rates(&self, t: f64) -> SVector<f64, N> {
        if !self.active(t) {
            return SVector::zeros();
        }
        let w1 = 2.0 * std::f64::consts::PI / self.duration_s;
        SVector::from_fn(|i, _| {
            let w = w1 * (i + 1) as f64;
            self.amplitude[i] * (w * t).sin()
                + self.unfold[i] / self.duration_s * (1.0 - (w1 * t).cos())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_model::{Kinematics, Youbot};

    fn youbot(duration: f64, q0: SVector<f64, 8>) -> Excitation<8> {
        let m = Youbot::paper();
        Excitation::new(
            duration,
            &q0,
            m.posture(),
            &m.velocity_limits(),
            &m.acceleration_limits(),
            m.limits(),
        )
    }

    #[test]
    fn whole_periods_end_at_the_unfold_within_every_limit() {
        let m = Youbot::paper();
        let e = youbot(1.0, SVector::zeros());
        let dt = 1e-4;
        let mut q = SVector::<f64, 8>::zeros();
        let mut peak = SVector::<f64, 8>::zeros();
        let mut last = SVector::<f64, 8>::zeros();
        let (speed, accel) = (m.velocity_limits(), m.acceleration_limits());
        for k in 0..10_000 {
            let w = e.rates(k as f64 * dt);
            for i in 0..8 {
                assert!(w[i].abs() <= speed[i] + 1e-12, "joint {i} too fast");
                assert!(
                    ((w[i] - last[i]) / dt).abs() <= accel[i] * 1.001,
                    "joint {i} accel"
                );
                let l = m.limits()[i];
                assert!(q[i] >= l.lower && q[i] <= l.upper, "joint {i} out of range");
            }
            last = w;
            q += w * dt;
            peak = peak.zip_map(&q, |p, v| p.max(v.abs()));
        }
        let d = e.displacement();
        assert!((q - d).norm() < 1e-9, "ends at the unfold: {q} vs {d}");
        let (posture, weights) = m.posture();
        for i in 0..8 {
            let want = UNFOLD_FRACTION * posture[i] * weights[i];
            assert!(
                d[i].abs() <= want.abs() + 1e-12 && d[i] * want >= 0.0,
                "joint {i}: {d}"
            );
        }
        assert!(d[5] > 0.1, "the elbow unfolds: {d}");
        assert!(peak.iter().all(|p| *p > 1e-3), "every joint moves: {peak}");
        assert_eq!(e.rates(1.0), SVector::<f64, 8>::zeros());
        assert_eq!(e.rates(-0.1), SVector::<f64, 8>::zeros());
    }

    #[test]
    fn a_joint_near_its_limit_moves_towards_the_middle() {
        let m = Youbot::paper();
        let mut q0 = SVector::<f64, 8>::zeros();
        q0[4] = m.limits()[4].upper - 0.01;
        let e = youbot(1.0, q0);
        assert!(e.rates(0.1)[4] < 0.0, "away from the upper stop");
        let mut q = q0;
        for k in 0..10_000 {
            q += e.rates(k as f64 * 1e-4) * 1e-4;
            assert!(q[4] <= m.limits()[4].upper + 1e-9);
        }
    }

    #[test]
    fn no_excitation_for_a_bad_duration() {
        for d in [0.0, -1.0, f64::NAN, f64::INFINITY, MAX_S + 1.0] {
            let e = youbot(d, SVector::zeros());
            assert_eq!(e.duration_s(), 0.0);
            assert!(!e.active(0.0));
        }
    }
}
