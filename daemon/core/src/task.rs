//! The task's coordinates: what the M rows of the estimated Jacobian are rates of.
//!
//! - **Position** (`M = 3`, the paper's task): the tip's position in the sensor's frame, m.
//! - **Pose** (`M = 6`): the position, then the tip's orientation as the rotation vector `o`
//!   from a reference orientation (the first frame's; [`jservo_model::so3::Chart`]) times a
//!   weight `w` in metres per radian. The chart makes the orientation a vector the filters can
//!   treat like a position (`z ≈ z_a + Ĵ Δq`): the Jacobian they learn is
//!   `[J_p; w J_l(o)⁻¹ J_ω]`. The weight puts the two kinds of row on one scale: the anchored
//!   filters give every row the same noise, so `w = σ_position / σ_orientation` (0.1 mm and
//!   1 mrad: 0.1 m/rad) makes that true, and the controller's inverse then trades a metre for
//!   `1/w` radians.
//!
//! The orientation error is the rotation that takes the tip onto the target, `log(R* Rᵀ)`,
//! asked of the joints as chart rates `w J_l(o)⁻¹ log(R* Rᵀ)`; it depends only on the two
//! charted orientations (`R* Rᵀ = exp(o*) exp(o)ᵀ`, whatever the reference). Everything here is
//! generic over `M` so the servo compiles once per task; any M other than 3 and 6 is refused at
//! compile time.

use jservo_model::{so3, Kinematics};
use nalgebra::{SMatrix, SVector, Vector3};

/// Rows of the pose task.
pub const POSE_ROWS: usize = 6;

crate::named_enum! {
    /// What the loop steers. The code is the task's rows.
    pub enum TaskKind: "task" {
        /// The tip's position (the paper's task).
        Position = 3 => "position",
        /// The tip's position and orientation.
        Pose = 6 => "pose",
    }
}

/// The default metres-per-radian weight of the pose task's orientation rows: a sensor of
/// 0.1 mm and 1 mrad noise, and a controller that trades 1 cm of position for 0.1 rad.
pub const DEFAULT_POSE_WEIGHT: f64 = 0.1;

/// The task's settings (only the pose task has any).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Task {
    /// Metres per radian of the orientation rows (pose task).
    pub weight: f64,
}

impl Default for Task {
    fn default() -> Task {
        Task {
            weight: DEFAULT_POSE_WEIGHT,
        }
    }
}

const fn check_rows<const M: usize>() {
    assert!(
        M == 3 || M == POSE_ROWS,
        "a task has 3 rows (position) or 6 (pose)"
    );
}

/// The position rows of task coordinates (the first three).
pub fn position<const M: usize>(z: &SVector<f64, M>) -> Vector3<f64> {
    const { check_rows::<M>() };
    Vector3::new(z[0], z[1], z[2])
}

/// The position rows of a task Jacobian (the first three).
pub fn position_rows<const M: usize, const N: usize>(j: &SMatrix<f64, M, N>) -> SMatrix<f64, 3, N> {
    const { check_rows::<M>() };
    SMatrix::from_fn(|r, c| j[(r, c)])
}

impl Task {
    /// Whether the weight is usable (finite, positive, at most 10 m/rad).
    pub fn validate(&self) -> Result<(), String> {
        if self.weight.is_finite() && self.weight > 0.0 && self.weight <= 10.0 {
            Ok(())
        } else {
            Err(format!(
                "the pose weight must be within (0, 10] m/rad, got {}",
                self.weight
            ))
        }
    }

    /// The charted orientation of task coordinates (pose task; zero for position), radians.
    pub fn orientation<const M: usize>(&self, z: &SVector<f64, M>) -> Vector3<f64> {
        const { check_rows::<M>() };
        if M == 3 {
            return Vector3::zeros();
        }
        Vector3::new(z[3], z[4], z[5]) / self.weight
    }

    /// The coordinates of a tip at `position` whose orientation is `orientation` on the
    /// chart (ignored by the position task).
    pub fn coords<const M: usize>(
        &self,
        position: &Vector3<f64>,
        orientation: &Vector3<f64>,
    ) -> SVector<f64, M> {
        const { check_rows::<M>() };
        let o = orientation * self.weight;
        SVector::from_fn(|i, _| if i < 3 { position[i] } else { o[i - 3] })
    }

    /// What the controller steers on: `target − tip` for the position rows, and the rotation
    /// from the tip's orientation to the target's as chart rates (see the module).
    pub fn error<const M: usize>(
        &self,
        target: &SVector<f64, M>,
        tip: &SVector<f64, M>,
    ) -> SVector<f64, M> {
        const { check_rows::<M>() };
        if M == 3 {
            return target - tip;
        }
        let (o_target, o_tip) = (self.orientation(target), self.orientation(tip));
        let turn = so3::error(&so3::exp(&o_target), &so3::exp(&o_tip));
        let rates = so3::left_jacobian_inverse(&o_tip) * turn;
        self.coords(&(position(target) - position(tip)), &rates)
    }

    /// The size of an error in each kind of row: metres, and radians (0 for the position task).
    pub fn error_norms<const M: usize>(&self, error: &SVector<f64, M>) -> (f64, f64) {
        (position(error).norm(), self.orientation(error).norm())
    }

    /// The nominal model's Jacobian of the task coordinates at `q`, with the tip charted at
    /// `tip` (the pose task needs its orientation for `J_l(o)⁻¹`); None if the model has no
    /// orientation and the task needs one.
    pub fn jacobian<const M: usize, const N: usize>(
        &self,
        kin: &dyn Kinematics<N>,
        q: &SVector<f64, N>,
        tip: &SVector<f64, M>,
    ) -> Option<SMatrix<f64, M, N>> {
        const { check_rows::<M>() };
        let jp = kin.jacobian(q);
        if M == 3 {
            return Some(SMatrix::from_fn(|r, c| jp[(r, c)]));
        }
        let jo = so3::left_jacobian_inverse(&self.orientation(tip))
            * kin.angular_jacobian(q)?
            * self.weight;
        Some(SMatrix::from_fn(|r, c| {
            if r < 3 {
                jp[(r, c)]
            } else {
                jo[(r - 3, c)]
            }
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    /// The pose error is the rotation that takes the tip onto the target, in chart rates:
    /// following it for a short time turns the tip towards the target by that rotation.
    #[test]
    fn the_pose_error_turns_the_tip_onto_the_target() {
        let task = Task { weight: 0.2 };
        let reference = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let tip_r = UnitQuaternion::from_euler_angles(0.1, 0.4, -0.3) * reference;
        let target_r = UnitQuaternion::from_euler_angles(-0.2, 0.1, 0.5) * reference;
        let coords = |r: &UnitQuaternion<f64>, p: Vector3<f64>| {
            task.coords::<6>(&p, &so3::Chart::new(reference).coords(r))
        };
        let tip = coords(&tip_r, Vector3::new(0.1, 0.2, 0.3));
        let target = coords(&target_r, Vector3::new(0.2, 0.2, 0.1));
        let e = task.error(&target, &tip);
        assert!((position(&e) - Vector3::new(0.1, 0.0, -0.2)).norm() < 1e-15);
        // A small step along the error, as chart rates, turns the tip by h · log(R* Rᵀ).
        let h = 1e-6;
        let stepped = task.orientation(&(tip + e * h));
        let turned = so3::exp(&stepped) * reference;
        let want = so3::error(&target_r, &tip_r) * h;
        let got = so3::error(&turned, &tip_r);
        assert!(
            (got - want).norm() < 1e-10 * want.norm().max(1.0),
            "{got} vs {want}"
        );
        // The position task ignores orientations.
        let e3 = Task::default().error(&position(&target), &position(&tip));
        assert_eq!(e3, position(&target) - position(&tip));
    }

    #[test]
    fn weights_outside_the_range_are_refused() {
        for w in [0.0, -1.0, f64::NAN, f64::INFINITY, 11.0] {
            assert!(Task { weight: w }.validate().is_err(), "{w}");
        }
        assert!(Task::default().validate().is_ok());
    }
}
