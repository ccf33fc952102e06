//! Robots from URDF: the serial chain from a base link to a tip link, as a
//! [`jservo_model::chain::Chain`].
//!
//! Joint types `revolute`, `continuous` (a revolute joint without limits), `prismatic` and
//! `fixed` (folded into the next joint's origin, or the tip's offset). Any other type on the
//! path, a link the file does not have, a link with two parents (a loop) or no path from the
//! base to the tip is an error that names the element. Joints off the path are ignored.
#![warn(missing_docs)]

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use jservo_model::chain::{origin, Chain, ChainJoint, JointKind};
use jservo_model::JointLimit;
use nalgebra::{Isometry3, Unit, Vector3};

/// Why a description cannot be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UrdfError(pub String);

impl fmt::Display for UrdfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UrdfError {}

fn err(msg: String) -> UrdfError {
    UrdfError(msg)
}

/// The chain from `base` (None: the tree's root) to `tip` in the URDF text `xml`.
pub fn chain_from_str(xml: &str, base: Option<&str>, tip: &str) -> Result<Chain, UrdfError> {
    let robot = urdf_rs::read_from_string(xml).map_err(|e| err(format!("not a URDF: {e}")))?;
    chain_of(&robot, base, tip)
}

/// The chain from `base` (None: the tree's root) to `tip` in the URDF file `path`.
pub fn chain_from_file(path: &Path, base: Option<&str>, tip: &str) -> Result<Chain, UrdfError> {
    let xml = std::fs::read_to_string(path)
        .map_err(|e| err(format!("cannot read {}: {e}", path.display())))?;
    chain_from_str(&xml, base, tip).map_err(|e| err(format!("{}: {e}", path.display())))
}

fn chain_of(robot: &urdf_rs::Robot, base: Option<&str>, tip: &str) -> Result<Chain, UrdfError> {
    let links: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
    let known = |name: &str, what: &str| -> Result<(), UrdfError> {
        if links.contains(&name) {
            Ok(())
        } else {
            Err(err(format!(
                "{what} link `{name}` is not in robot `{}` (its links: {})",
                robot.name,
                links.join(", ")
            )))
        }
    };
    known(tip, "tip")?;
    // Each link's parent joint; a second one is a loop.
    let mut parent: HashMap<&str, &urdf_rs::Joint> = HashMap::new();
    for j in &robot.joints {
        known(&j.parent.link, &format!("joint `{}`'s parent", j.name))?;
        known(&j.child.link, &format!("joint `{}`'s child", j.name))?;
        if let Some(first) = parent.insert(j.child.link.as_str(), j) {
            return Err(err(format!(
                "link `{}` is the child of both joint `{}` and joint `{}`: a kinematic loop \
                 (jservo needs a tree)",
                j.child.link, first.name, j.name
            )));
        }
    }
    let root = match base {
        Some(b) => {
            known(b, "base")?;
            b
        }
        None => {
            let roots: Vec<&str> = links
                .iter()
                .copied()
                .filter(|l| !parent.contains_key(l))
                .collect();
            match roots.as_slice() {
                [one] => *one,
                _ => {
                    return Err(err(format!(
                        "robot `{}` has {} root links ({}): name the base link",
                        robot.name,
                        roots.len(),
                        roots.join(", ")
                    )))
                }
            }
        }
    };
    // Walk up from the tip to the base.
    let mut path = Vec::new();
    let mut link = tip;
    while link != root {
        let Some(j) = parent.get(link) else {
            return Err(err(format!(
                "no chain from base link `{root}` to tip link `{tip}`: `{link}` has no parent \
                 joint on the way"
            )));
        };
        if path.len() > robot.joints.len() {
            return Err(err(format!("a kinematic loop through link `{link}`")));
        }
        path.push(*j);
        link = &j.parent.link;
    }
    path.reverse();

    let mut joints = Vec::new();
    // The fixed transforms since the last moving joint.
    let mut pending = Isometry3::identity();
    for j in path {
        let o = origin(j.origin.xyz.0, j.origin.rpy.0);
        let kind = match &j.joint_type {
            urdf_rs::JointType::Fixed => {
                pending *= o;
                continue;
            }
            urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => JointKind::Revolute,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic,
            other => {
                return Err(err(format!(
                    "joint `{}` is {:?}: jservo's chains take revolute, continuous, prismatic \
                     and fixed joints",
                    j.name, other
                )))
            }
        };
        let axis = Vector3::from(j.axis.xyz.0);
        let axis = Unit::try_new(axis, 1e-12)
            .ok_or_else(|| err(format!("joint `{}` has a zero axis", j.name)))?;
        let limit = if j.joint_type == urdf_rs::JointType::Continuous {
            JointLimit::FREE
        } else {
            let (lo, hi) = (j.limit.lower, j.limit.upper);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(err(format!(
                    "joint `{}` has limits [{lo}, {hi}]: a {} joint needs lower < upper",
                    j.name,
                    if kind == JointKind::Prismatic {
                        "prismatic"
                    } else {
                        "revolute"
                    }
                )));
            }
            JointLimit {
                lower: lo,
                upper: hi,
            }
        };
        if !(j.limit.velocity.is_finite() && j.limit.velocity > 0.0) {
            return Err(err(format!(
                "joint `{}` has velocity limit {}: it must be > 0",
                j.name, j.limit.velocity
            )));
        }
        joints.push(ChainJoint {
            name: j.name.clone(),
            kind,
            origin: pending * o,
            axis,
            limit,
            velocity: j.limit.velocity,
        });
        pending = Isometry3::identity();
    }
    if joints.is_empty() {
        return Err(err(format!(
            "the chain from `{root}` to `{tip}` has no moving joint"
        )));
    }
    Ok(Chain {
        base: root.to_owned(),
        tip: tip.to_owned(),
        joints,
        tip_offset: pending,
    })
}
