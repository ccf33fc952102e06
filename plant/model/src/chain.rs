//! A serial chain of revolute and prismatic joints, as a robot description (URDF) gives it:
//! each joint's fixed origin relative to the previous joint's frame (fixed joints folded in),
//! its axis in its own frame, and a fixed tip offset after the last joint. Forward kinematics
//! and the analytic position Jacobian for any joint count at run time; allocation-free per call
//! (the caller gives the output).
//!
//! The Jacobian is the geometric one: for a revolute joint `zᵢ × (p_tip − pᵢ)`, for a
//! prismatic joint `zᵢ`, both in the base frame; the angular rows (the tip's angular velocity
//! per unit joint rate) are `zᵢ` for a revolute joint and 0 for a prismatic one.

use nalgebra::{Isometry3, SMatrix, SVector, Translation3, Unit, UnitQuaternion, Vector3, Vector6};

use crate::kinematics::{JointLimit, Kinematics};

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, rad (a continuous joint is a revolute one without limits).
    Revolute,
    /// Translation along the axis, m.
    Prismatic,
}

impl JointKind {
    /// The unit of the joint's position: `rad` or `m`.
    pub fn unit(self) -> &'static str {
        match self {
            JointKind::Revolute => "rad",
            JointKind::Prismatic => "m",
        }
    }
}

/// One moving joint of the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainJoint {
    /// Its name in the description.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Its frame relative to the previous joint's frame (or the base) at zero position.
    pub origin: Isometry3<f64>,
    /// The axis, unit length, in the joint's own frame.
    pub axis: Unit<Vector3<f64>>,
    /// Position limits (infinite for a continuous joint).
    pub limit: JointLimit,
    /// Speed limit, rad/s or m/s.
    pub velocity: f64,
}

/// A serial chain from a base link to a tip link.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// The base link's name.
    pub base: String,
    /// The tip link's name.
    pub tip: String,
    /// The moving joints, base to tip.
    pub joints: Vec<ChainJoint>,
    /// The tip's frame relative to the last joint's frame (fixed joints after it folded in).
    pub tip_offset: Isometry3<f64>,
}

/// The rotation of roll, pitch, yaw about fixed x, y, z (URDF's `rpy`).
pub fn rpy(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(roll, pitch, yaw)
}

/// A URDF origin: translation `xyz`, then rotation `rpy`.
pub fn origin(xyz: [f64; 3], rpy_angles: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        rpy(rpy_angles[0], rpy_angles[1], rpy_angles[2]),
    )
}

impl Chain {
    /// Joint count.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    fn motion(j: &ChainJoint, q: f64) -> Isometry3<f64> {
        match j.kind {
            JointKind::Revolute => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&j.axis, q),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(j.axis.into_inner() * q),
                UnitQuaternion::identity(),
            ),
        }
    }

    /// The tip's pose in the base frame at `q` (one entry per joint).
    pub fn pose(&self, q: &[f64]) -> Isometry3<f64> {
        assert_eq!(q.len(), self.dof(), "one position per joint");
        let mut t = Isometry3::identity();
        for (j, &qi) in self.joints.iter().zip(q) {
            t = t * j.origin * Self::motion(j, qi);
        }
        t * self.tip_offset
    }

    /// The tip's position in the base frame.
    pub fn forward(&self, q: &[f64]) -> Vector3<f64> {
        self.pose(q).translation.vector
    }

    /// The tip's orientation in the base frame.
    pub fn orientation(&self, q: &[f64]) -> UnitQuaternion<f64> {
        self.pose(q).rotation
    }

    /// Walks the chain at `q`, handing each joint's number, kind, axis and origin (in the base
    /// frame, before the joint's own motion) to `visit`.
    fn each_axis(
        &self,
        q: &[f64],
        mut visit: impl FnMut(usize, JointKind, Vector3<f64>, Vector3<f64>),
    ) {
        assert_eq!(q.len(), self.dof(), "one position per joint");
        let mut t = Isometry3::identity();
        for (i, (j, &qi)) in self.joints.iter().zip(q).enumerate() {
            let frame = t * j.origin;
            visit(
                i,
                j.kind,
                frame.rotation * j.axis.into_inner(),
                frame.translation.vector,
            );
            t = frame * Self::motion(j, qi);
        }
    }

    /// The geometric pose Jacobian at `q`: column `i` into `out[i]`, `[∂p/∂qᵢ; ωᵢ]` with `ωᵢ`
    /// the tip's angular velocity per unit rate of joint `i`, both in the base frame.
    pub fn pose_jacobian_into(&self, q: &[f64], out: &mut [Vector6<f64>]) {
        assert_eq!(out.len(), self.dof(), "one column per joint");
        let tip = self.forward(q);
        self.each_axis(q, |i, kind, z, origin| {
            let (linear, angular) = match kind {
                JointKind::Revolute => (z.cross(&(tip - origin)), z),
                JointKind::Prismatic => (z, Vector3::zeros()),
            };
            out[i].fixed_rows_mut::<3>(0).copy_from(&linear);
            out[i].fixed_rows_mut::<3>(3).copy_from(&angular);
        });
    }

    /// The position Jacobian at `q`: column `i` (∂tip/∂qᵢ) into `out[i]`.
    pub fn jacobian_into(&self, q: &[f64], out: &mut [Vector3<f64>]) {
        assert_eq!(out.len(), self.dof(), "one column per joint");
        let tip = self.forward(q);
        self.each_axis(q, |i, kind, z, origin| {
            out[i] = match kind {
                JointKind::Revolute => z.cross(&(tip - origin)),
                JointKind::Prismatic => z,
            };
        });
    }
}

/// A chain of `N` joints as a [`Kinematics<N>`] model: what the loop and the simulator, whose
/// joint count is fixed at compile time (and chosen at start from the chain's), run on.
/// Speed limits come from the description (none where it gives 0); a description has no
/// acceleration limits, so there are none.
#[derive(Debug, Clone)]
pub struct ChainModel<const N: usize> {
    chain: Chain,
    name: &'static str,
    names: [&'static str; N],
    limits: [JointLimit; N],
    velocity: [f64; N],
}

impl<const N: usize> ChainModel<N> {
    /// `chain` as a model called `name`, or None if it has not `N` joints. The names live as
    /// long as the process (the trait hands them out as `'static`): a model is made once, at
    /// start.
    pub fn new(chain: Chain, name: &str) -> Option<Self> {
        if chain.dof() != N {
            return None;
        }
        let leak = |s: &str| -> &'static str { Box::leak(s.to_owned().into_boxed_str()) };
        let names = std::array::from_fn(|i| leak(&chain.joints[i].name));
        let limits = std::array::from_fn(|i| chain.joints[i].limit);
        let velocity = std::array::from_fn(|i| {
            let v = chain.joints[i].velocity;
            if v.is_finite() && v > 0.0 {
                v
            } else {
                f64::INFINITY
            }
        });
        Some(ChainModel {
            name: leak(name),
            chain,
            names,
            limits,
            velocity,
        })
    }

    /// The chain.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }
}

impl<const N: usize> Kinematics<N> for ChainModel<N> {
    fn name(&self) -> &'static str {
        self.name
    }
    fn joint_names(&self) -> &[&'static str; N] {
        &self.names
    }
    fn joint_units(&self) -> [&'static str; N] {
        std::array::from_fn(|i| self.chain.joints[i].kind.unit())
    }
    fn limits(&self) -> &[JointLimit; N] {
        &self.limits
    }
    fn velocity_limits(&self) -> [f64; N] {
        self.velocity
    }
    fn forward(&self, q: &SVector<f64, N>) -> Vector3<f64> {
        self.chain.forward(q.as_slice())
    }
    fn jacobian(&self, q: &SVector<f64, N>) -> SMatrix<f64, 3, N> {
        let mut cols = [Vector3::zeros(); N];
        self.chain.jacobian_into(q.as_slice(), &mut cols);
        SMatrix::from_columns(&cols)
    }
    fn orientation(&self, q: &SVector<f64, N>) -> Option<UnitQuaternion<f64>> {
        Some(self.chain.orientation(q.as_slice()))
    }
    fn angular_jacobian(&self, q: &SVector<f64, N>) -> Option<SMatrix<f64, 3, N>> {
        let mut cols = [Vector6::zeros(); N];
        self.chain.pose_jacobian_into(q.as_slice(), &mut cols);
        Some(SMatrix::from_fn(|r, c| cols[c][3 + r]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chain_model_is_the_chain() {
        let chain = planar(&[1.0, 0.5, 0.25]);
        assert!(
            ChainModel::<2>::new(chain.clone(), "p").is_none(),
            "wrong joint count"
        );
        let m = ChainModel::<3>::new(chain.clone(), "planar").unwrap();
        let q = SVector::<f64, 3>::new(0.3, -0.4, 0.9);
        assert_eq!(m.forward(&q), chain.forward(q.as_slice()));
        let mut cols = [Vector3::zeros(); 3];
        chain.jacobian_into(q.as_slice(), &mut cols);
        for (i, c) in cols.iter().enumerate() {
            assert_eq!(m.jacobian(&q).column(i), *c);
        }
        assert_eq!(m.name(), "planar");
        assert_eq!(m.joint_names(), &["j0", "j1", "j2"]);
        assert_eq!(m.velocity_limits(), [1.0; 3]);
    }

    fn planar(lengths: &[f64]) -> Chain {
        let mut joints = Vec::new();
        let mut prev = 0.0;
        for (i, l) in lengths.iter().enumerate() {
            joints.push(ChainJoint {
                name: format!("j{i}"),
                kind: JointKind::Revolute,
                origin: origin([prev, 0.0, 0.0], [0.0; 3]),
                axis: Vector3::z_axis(),
                limit: JointLimit::FREE,
                velocity: 1.0,
            });
            prev = *l;
        }
        Chain {
            base: "base".into(),
            tip: "tip".into(),
            joints,
            tip_offset: origin([prev, 0.0, 0.0], [0.0; 3]),
        }
    }

    #[test]
    fn a_planar_arm_matches_its_closed_form() {
        let c = planar(&[0.5, 0.4, 0.3]);
        let q: [f64; 3] = [0.3, -0.7, 1.1];
        let (a, b) = (q[0], q[0] + q[1]);
        let cc = b + q[2];
        let want = Vector3::new(
            0.5 * a.cos() + 0.4 * b.cos() + 0.3 * cc.cos(),
            0.5 * a.sin() + 0.4 * b.sin() + 0.3 * cc.sin(),
            0.0,
        );
        assert!((c.forward(&q) - want).norm() < 1e-15);
        let mut j = [Vector3::zeros(); 3];
        c.jacobian_into(&q, &mut j);
        let want_last = Vector3::new(-0.3 * cc.sin(), 0.3 * cc.cos(), 0.0);
        assert!((j[2] - want_last).norm() < 1e-15);
    }

    #[test]
    fn a_prismatic_joint_moves_along_its_axis_in_the_rotated_frame() {
        let c = Chain {
            base: "b".into(),
            tip: "t".into(),
            joints: vec![ChainJoint {
                name: "slide".into(),
                kind: JointKind::Prismatic,
                origin: origin([0.0, 0.0, 1.0], [0.0, 0.0, std::f64::consts::FRAC_PI_2]),
                axis: Vector3::x_axis(),
                limit: JointLimit::FREE,
                velocity: 1.0,
            }],
            tip_offset: Isometry3::identity(),
        };
        // The frame is yawed 90°: its x is the base's y.
        assert!((c.forward(&[0.25]) - Vector3::new(0.0, 0.25, 1.0)).norm() < 1e-15);
        let mut j = [Vector3::zeros()];
        c.jacobian_into(&[0.25], &mut j);
        assert!((j[0] - Vector3::y()).norm() < 1e-15);
    }
}
