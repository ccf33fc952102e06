//! Setpoints: where the tip should be at time t, and how fast that point moves.

use std::f64::consts::{FRAC_PI_4, PI};

use nalgebra::{UnitQuaternion, Vector3};

/// The paper's regulation target.
pub const PAPER_TARGET: [f64; 3] = [1.0, 0.75, 0.25];

/// A desired tip path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trajectory {
    /// Stay at one point (regulation).
    Point(Vector3<f64>),
    /// The paper's tracking path (eq. 26), two loops every `period` seconds:
    /// `xd = 0.5 sin(4π t/T)`, `yd = 0.5 cos(4π t/T)`, `zd = 0.25 |sin(4π t/T + π/4)|`.
    Paper {
        /// `T = kmax · Ts` in the paper's notation; 10 s by default.
        period: f64,
    },
    /// A horizontal circle, counter-clockwise seen from above, starting at angle 0.
    Circle {
        /// Circle centre.
        center: Vector3<f64>,
        /// Radius, metres.
        radius: f64,
        /// Time for one loop, seconds.
        period: f64,
    },
}

/// A sample of a trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Desired tip position.
    pub position: Vector3<f64>,
    /// Desired tip velocity.
    pub velocity: Vector3<f64>,
}

impl Trajectory {
    /// The paper's tracking path with its 10 s period.
    pub const PAPER: Trajectory = Trajectory::Paper { period: 10.0 };

    /// Position and velocity at time `t` seconds after the trajectory started.
    pub fn sample(&self, t: f64) -> Setpoint {
        match *self {
            Trajectory::Point(p) => Setpoint {
                position: p,
                velocity: Vector3::zeros(),
            },
            Trajectory::Paper { period } => {
                let w = 4.0 * PI / period;
                let a = w * t;
                let zs = (a + FRAC_PI_4).sin();
                let zc = (a + FRAC_PI_4).cos();
                Setpoint {
                    position: Vector3::new(0.5 * a.sin(), 0.5 * a.cos(), 0.25 * zs.abs()),
                    velocity: Vector3::new(
                        0.5 * w * a.cos(),
                        -0.5 * w * a.sin(),
                        0.25 * w * zc * zs.signum(),
                    ),
                }
            }
            Trajectory::Circle {
                center,
                radius,
                period,
            } => {
                let w = 2.0 * PI / period;
                let a = w * t;
                Setpoint {
                    position: center + Vector3::new(radius * a.cos(), radius * a.sin(), 0.0),
                    velocity: Vector3::new(-radius * w * a.sin(), radius * w * a.cos(), 0.0),
                }
            }
        }
    }
}

/// How the pose task's target orientation moves (every goal keeps its base orientation, the
/// one set last; a path may swing it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum OrientationPath {
    /// The base orientation, still.
    #[default]
    Fixed,
    /// Turned about a fixed axis of the sensor's frame by `amplitude · sin(2π t / period)`
    /// from the base orientation.
    Swing {
        /// The axis (a unit vector).
        axis: Vector3<f64>,
        /// Largest angle, rad.
        amplitude: f64,
        /// One swing there and back, seconds.
        period: f64,
    },
}

impl OrientationPath {
    /// The orientation at time `t` seconds after the path started from `base`, and its
    /// angular velocity (rad/s, the sensor's frame).
    pub fn sample(
        &self,
        t: f64,
        base: &UnitQuaternion<f64>,
    ) -> (UnitQuaternion<f64>, Vector3<f64>) {
        match *self {
            OrientationPath::Fixed => (*base, Vector3::zeros()),
            OrientationPath::Swing {
                axis,
                amplitude,
                period,
            } => {
                let w = 2.0 * PI / period;
                let angle = amplitude * (w * t).sin();
                let rate = amplitude * w * (w * t).cos();
                (
                    UnitQuaternion::from_scaled_axis(axis * angle) * base,
                    axis * rate,
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocities_are_the_derivatives() {
        let trajs = [
            Trajectory::PAPER,
            Trajectory::Circle {
                center: Vector3::new(0.5, 0.0, 0.3),
                radius: 0.2,
                period: 4.0,
            },
        ];
        for tr in trajs {
            for k in 0..200 {
                let t = 0.0137 + k as f64 * 0.05;
                let h = 1e-6;
                let fd = (tr.sample(t + h).position - tr.sample(t - h).position) / (2.0 * h);
                let v = tr.sample(t).velocity;
                // |sin| has kinks: skip samples right next to one.
                if (fd - v).norm() > 1e-5 {
                    let a = 4.0 * PI * t / 10.0 + FRAC_PI_4;
                    assert!(a.sin().abs() < 1e-4, "{tr:?} t={t} fd={fd} v={v}");
                }
            }
        }
    }

    /// A swing's angular velocity is the derivative of its orientation:
    /// `log(R(t + h) R(t − h)ᵀ) / 2h → ω`.
    #[test]
    fn a_swing_turns_at_its_angular_velocity() {
        let base = UnitQuaternion::from_euler_angles(3.0, -0.2, 0.7);
        let path = OrientationPath::Swing {
            axis: Vector3::new(0.0, 0.6, 0.8),
            amplitude: 0.3,
            period: 4.0,
        };
        for k in 0..100 {
            let t = 0.011 + k as f64 * 0.09;
            let h = 1e-6;
            let (after, before) = (path.sample(t + h, &base).0, path.sample(t - h, &base).0);
            let fd = (after * before.inverse()).scaled_axis() / (2.0 * h);
            let (r, w) = path.sample(t, &base);
            assert!((fd - w).norm() < 1e-6, "t={t}: {fd} vs {w}");
            let angle = (r * base.inverse()).angle();
            assert!(angle <= 0.3 + 1e-12, "t={t}: {angle}");
        }
        assert_eq!(
            OrientationPath::Fixed.sample(3.0, &base),
            (base, Vector3::zeros())
        );
    }

    #[test]
    fn paper_path_starts_and_loops() {
        let p = Trajectory::PAPER.sample(0.0).position;
        assert!((p - Vector3::new(0.0, 0.5, 0.25 * FRAC_PI_4.sin())).norm() < 1e-12);
        let q = Trajectory::PAPER.sample(5.0).position;
        assert!((p - q).norm() < 1e-12, "one loop every 5 s");
    }
}
