//! Orientations as three numbers, for the pose task.
//!
//! The **orientation error** is the rotation vector of `R_target · R_tipᵀ` ([`error`]): its
//! direction the axis, its length the angle (rad) of the rotation that takes the tip onto the
//! target, in the world frame.
//!
//! An estimator learns the Jacobian of coordinates that are a smooth function of the joints;
//! an orientation is not a vector, so it is charted ([`Chart`]): `o = log(R · R_refᵀ)`, the
//! rotation vector from a fixed reference orientation (the first frame's). The chart is smooth
//! for rotations of less than π from the reference. Its Jacobian is `∂o/∂q = J_l(o)⁻¹ J_ω(q)`,
//! with `J_ω` the geometric angular rows (`ω = J_ω q̇`) and `J_l` the left Jacobian of SO(3)
//! (`ω = J_l(o) ȯ`). A controller turns the error into the chart's rates the same way:
//! `ȯ = J_l(o)⁻¹ ω`.

use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

/// Below this angle (rad) the series forms are used (the closed forms lose digits).
const SMALL: f64 = 1e-4;

/// The orientation of roll, pitch, yaw `[r, p, y]` (rad, about the fixed x, y, z axes in that
/// order, as URDF writes them) as a unit quaternion `[x, y, z, w]`.
pub fn xyzw_from_rpy([r, p, y]: [f64; 3]) -> [f64; 4] {
    let q = UnitQuaternion::from_euler_angles(r, p, y);
    [q.i, q.j, q.k, q.w]
}

/// Roll, pitch, yaw (rad) of the quaternion `[x, y, z, w]` (normalised first).
pub fn rpy_from_xyzw(q: &[f64; 4]) -> [f64; 3] {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
    let (r, p, y) = q.euler_angles();
    [r, p, y]
}

/// The rotation vector of `r` (axis × angle, the angle in [0, π]).
pub fn log(r: &UnitQuaternion<f64>) -> Vector3<f64> {
    r.scaled_axis()
}

/// The rotation whose rotation vector is `v`.
pub fn exp(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*v)
}

/// The orientation error: the rotation vector of `target · tip⁻¹`, world frame, rad.
pub fn error(target: &UnitQuaternion<f64>, tip: &UnitQuaternion<f64>) -> Vector3<f64> {
    log(&(target * tip.inverse()))
}

/// `v×` as a matrix: `hat(v) w = v × w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    v.cross_matrix()
}

/// The left Jacobian of SO(3) at `phi`: the angular velocity of `exp(phi)` is
/// `J_l(phi) · phi_dot`.
pub fn left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t = phi.norm();
    let k = hat(phi);
    let (a, b) = if t < SMALL {
        (0.5 - t * t / 24.0, 1.0 / 6.0 - t * t / 120.0)
    } else {
        ((1.0 - t.cos()) / (t * t), (t - t.sin()) / (t * t * t))
    };
    Matrix3::identity() + k * a + k * k * b
}

/// The inverse of [`left_jacobian`]; it grows without bound as the angle nears π (the edge
/// of the chart).
pub fn left_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t = phi.norm();
    let k = hat(phi);
    let c = if t < SMALL {
        1.0 / 12.0 + t * t / 720.0
    } else {
        1.0 / (t * t) - (1.0 + t.cos()) / (2.0 * t * t.sin())
    };
    Matrix3::identity() - k * 0.5 + k * k * c
}

/// Orientation coordinates: the rotation vector from a reference orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chart {
    /// The orientation at the chart's origin.
    pub reference: UnitQuaternion<f64>,
}

impl Chart {
    /// The chart about `reference`.
    pub fn new(reference: UnitQuaternion<f64>) -> Chart {
        Chart { reference }
    }

    /// The coordinates of orientation `r`.
    pub fn coords(&self, r: &UnitQuaternion<f64>) -> Vector3<f64> {
        log(&(r * self.reference.inverse()))
    }

    /// The orientation at coordinates `o`.
    pub fn orientation(&self, o: &Vector3<f64>) -> UnitQuaternion<f64> {
        exp(o) * self.reference
    }

    /// `∂o/∂q` at coordinates `o` from the geometric angular rows `j_omega`.
    pub fn jacobian<const N: usize>(
        &self,
        o: &Vector3<f64>,
        j_omega: &SMatrix<f64, 3, N>,
    ) -> SMatrix<f64, 3, N> {
        left_jacobian_inverse(o) * j_omega
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vectors() -> Vec<Vector3<f64>> {
        let mut s = 11u64;
        let mut u = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        (0..200)
            .map(|k| {
                let v = Vector3::new(u(), u(), u()).normalize();
                // Angles from 1e-7 rad up to 3 rad: both branches of every formula.
                let angle = if k % 4 == 0 {
                    1e-7 * (k + 1) as f64
                } else {
                    3.0 * u().abs()
                };
                v * angle
            })
            .collect()
    }

    #[test]
    fn the_left_jacobian_maps_chart_rates_to_angular_velocity() {
        for phi in vectors() {
            let jl = left_jacobian(&phi);
            let inv = left_jacobian_inverse(&phi);
            assert!((jl * inv - Matrix3::identity()).norm() < 1e-9, "{phi:?}");
            // ω of exp(phi + t v), by central differences, is J_l(phi) v.
            let v = Vector3::new(0.3, -0.2, 0.5);
            let h = 1e-6;
            let omega = log(&(exp(&(phi + v * h)) * exp(&(phi - v * h)).inverse())) / (2.0 * h);
            assert!((omega - jl * v).norm() < 1e-8, "{phi:?}: {omega:?}");
        }
    }

    #[test]
    fn the_chart_and_the_error_round_trip() {
        let reference = exp(&Vector3::new(0.4, -1.0, 2.0));
        let chart = Chart::new(reference);
        for o in vectors() {
            let r = chart.orientation(&o);
            assert!((chart.coords(&r) - o).norm() < 1e-9, "{o:?}");
            // The error from r to the reference is minus the coordinates.
            assert!((error(&reference, &r) + o).norm() < 1e-9);
        }
        assert!(error(&reference, &reference).norm() < 1e-15);
    }
}
