//! Where a target may be: a box in the measurement frame, by default what the nominal youBot
//! can reach (above the floor, below the stretched arm, within 10 m of the origin).

use std::fmt;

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
    },
}

impl fmt::Display for TargetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            TargetError::NotFinite => f.write_str("target coordinates must be finite numbers"),
            TargetError::OutOfReach { axis, value, bound } => {
                let name = ["x", "y", "z"][axis];
                let what = match (axis, value < bound) {
                    (2, true) => " (below the floor)",
                    (2, false) => " (above the arm's reach)",
                    _ => " (outside the workspace)",
                };
                let cmp = if value < bound { "<" } else { ">" };
                write!(f, "target {name} = {value} m {cmp} {bound} m{what}")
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
        }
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
                });
            }
            if v > self.max[axis] {
                return Err(TargetError::OutOfReach {
                    axis,
                    value: v,
                    bound: self.max[axis],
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
        let urdf = Workspace::for_youbot(&Youbot::urdf());
        assert!((urdf.min.z + 0.084).abs() < 1e-12 && (urdf.max.z - 0.62325).abs() < 1e-12);
    }
}
