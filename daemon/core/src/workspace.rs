//! Where a target may be: a box in the measurement frame, by default what the nominal youBot
//! can reach (above the floor, below the stretched arm, within 10 m of the origin), or for an
//! arm from a description the cube its links can span around its base.

use std::fmt;

use jservo_model::chain::{Chain, JointKind};
use jservo_model::{Kinematics, Youbot, YoubotQ};
use nalgebra::Vector3;

/// Largest default distance from the origin along x and y, metres (the base is mobile).
pub const DEFAULT_HORIZONTAL_M: f64 = 10.0;

/// An axis-aligned box of allowed targets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workspace {
    /// Lowest corner.
    pub min: Vector3<f64>,
    /// Highest corner.
    pub max: Vector3<f64>,
    /// Fastest horizontal tip speed the robot can keep up indefinitely, m/s: what a path that
    /// never stops (a circle) may ask for. The arm can add speed only until it runs out of
    /// reach, so for a mobile robot this is the base's own speed limit.
    pub max_sustained_speed: f64,
    /// The lowest z is the floor (the youBot's), not just the end of the arm's reach.
    pub floor: bool,
}

/// Why a target was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TargetError {
    /// NaN or infinite coordinate.
    NotFinite,
    /// Outside the box: axis (0 = x) and the violated bound.
    OutOfReach {
        /// 0, 1, 2 for x, y, z.
        axis: usize,
        /// The requested coordinate.
        value: f64,
        /// The bound it crosses.
        bound: f64,
        /// The lowest z is the floor.
        floor: bool,
    },
}

impl fmt::Display for TargetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            TargetError::NotFinite => f.write_str("target coordinates must be finite numbers"),
            TargetError::OutOfReach {
                axis,
                value,
                bound,
                floor,
            } => {
                let name = ["x", "y", "z"][axis];
                let what = match (axis, value < bound, floor) {
                    (2, true, true) => " (below the floor)",
                    (2, false, _) => " (above the arm's reach)",
                    (_, _, true) => " (outside the workspace)",
                    _ => " (outside the arm's reach)",
                };
                let cmp = if value < bound { "<" } else { ">" };
                // Four decimals, rounded towards the allowed side (so the comparison shown
                // stays true), without trailing zeros.
                let shown = if value < bound {
                    (bound * 1e4).ceil() / 1e4
                } else {
                    (bound * 1e4).floor() / 1e4
                };
                write!(f, "target {name} = {value} m {cmp} {shown} m{what}")
            }
        }
    }
}

impl std::error::Error for TargetError {}

impl Workspace {
    /// The default box for a youBot model: z from the floor to the stretched arm's tip.
    pub fn for_youbot(model: &Youbot) -> Workspace {
        let top = model.forward(&YoubotQ::zeros()).z;
        // The floor is 0.084 m below the base frame; `base_h` is the base's height above z = 0.
        let floor = model.params.base_h - 0.084;
        let v = model.velocity_limits();
        Workspace {
            min: Vector3::new(-DEFAULT_HORIZONTAL_M, -DEFAULT_HORIZONTAL_M, floor),
            max: Vector3::new(DEFAULT_HORIZONTAL_M, DEFAULT_HORIZONTAL_M, top),
            // A circle needs every horizontal direction in turn: the slower base axis bounds it.
            max_sustained_speed: v[0].min(v[1]),
            floor: true,
        }
    }

    /// The cube around `chain`'s base that its links can span: half its side is the sum of
    /// the links' lengths (each joint origin's offset and the tip's) plus each prismatic
    /// joint's longest travel. A box, so it also holds points no pose reaches (the controller
    /// then stops where the arm is stretched towards them); what it refuses no pose reaches.
    /// A circle may ask for the tip speed of the slowest joint at that reach.
    pub fn for_chain(chain: &Chain) -> Workspace {
        let travel = |j: &jservo_model::chain::ChainJoint| match j.kind {
            JointKind::Revolute => 0.0,
            JointKind::Prismatic => {
                let t = j.limit.lower.abs().max(j.limit.upper.abs());
                if t.is_finite() {
                    t
                } else {
                    DEFAULT_HORIZONTAL_M
                }
            }
        };
        let reach: f64 = chain
            .joints
            .iter()
            .map(|j| j.origin.translation.vector.norm() + travel(j))
            .sum::<f64>()
            + chain.tip_offset.translation.vector.norm();
        let slowest = chain
            .joints
            .iter()
            .map(|j| match j.kind {
                JointKind::Revolute => j.velocity * reach,
                JointKind::Prismatic => j.velocity,
            })
            .filter(|v| v.is_finite() && *v > 0.0)
            .fold(f64::INFINITY, f64::min);
        Workspace {
            min: Vector3::repeat(-reach),
            max: Vector3::repeat(reach),
            max_sustained_speed: if slowest.is_finite() { slowest } else { 1.0 },
            floor: false,
        }
    }

    /// [`Workspace::check`] of `[x, y, z]`.
    pub fn check_point(&self, target: [f64; 3]) -> Result<(), TargetError> {
        self.check(&Vector3::from(target))
    }

    /// Accepts `target` or says why not.
    pub fn check(&self, target: &Vector3<f64>) -> Result<(), TargetError> {
        if !target.iter().all(|v| v.is_finite()) {
            return Err(TargetError::NotFinite);
        }
        for axis in 0..3 {
            let v = target[axis];
            if v < self.min[axis] {
                return Err(TargetError::OutOfReach {
                    axis,
                    value: v,
                    bound: self.min[axis],
                    floor: self.floor,
                });
            }
            if v > self.max[axis] {
                return Err(TargetError::OutOfReach {
                    axis,
                    value: v,
                    bound: self.max[axis],
                    floor: self.floor,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_target_is_reachable_and_the_floor_is_not_crossed() {
        let w = Workspace::for_youbot(&Youbot::paper());
        assert!(w.check(&Vector3::new(1.0, 0.75, 0.25)).is_ok());
        assert!(w.check(&Vector3::new(0.143, 0.0, 0.648)).is_ok());
        let below = w.check(&Vector3::new(1.0, 0.0, -0.1)).unwrap_err();
        assert!(below.to_string().contains("below the floor"), "{below}");
        let above = w.check(&Vector3::new(1.0, 0.0, 0.7)).unwrap_err();
        assert!(
            above.to_string().contains("above the arm's reach"),
            "{above}"
        );
        assert!(w.check(&Vector3::new(50.0, 0.0, 0.3)).is_err());
        assert_eq!(
            w.check(&Vector3::new(f64::NAN, 0.0, 0.3)),
            Err(TargetError::NotFinite)
        );
        let mut near = w;
        near.max.z = 0.62325;
        let e = near.check(&Vector3::new(1.0, 0.0, 0.62326)).unwrap_err();
        assert!(e.to_string().contains("0.62326 m > 0.6232 m"), "{e}");
        let urdf = Workspace::for_youbot(&Youbot::urdf());
        assert!((urdf.min.z + 0.084).abs() < 1e-12 && (urdf.max.z - 0.581).abs() < 1e-12);
    }
}
