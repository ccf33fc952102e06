//! Robots from URDF: the serial chain from a base link to a tip link, as a
//! [`jservo_model::chain::Chain`].
//!
//! Joint types `revolute`, `continuous` (a revolute joint without limits), `prismatic` and
//! `fixed` (folded into the next joint's origin, or the tip's offset). Any other type on the
//! path, a link the file does not have, a link with two parents (a loop) or no path from the
//! base to the tip is an error that names the element. Joints off the path are ignored.
//!
//! Bounded, whatever the file: at most [`jservo_wire::files::URDF_MAX_BYTES`], elements nested
//! at most [`MAX_DEPTH`] deep (checked by a linear scan before the XML parser, which recurses
//! and would overflow the stack), every check linear in the file's links and joints, and every
//! number on the path finite and physical ([`MAX_OFFSET_M`], [`MAX_ANGLE_RAD`],
//! [`MAX_LIMIT`], [`MAX_SPEED`]), refused at load with the joint named.
#![warn(missing_docs)]

use std::collections::{HashMap, HashSet};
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

/// How deep elements may nest (a URDF's own depth is 4: robot, joint, limit; or link,
/// visual, geometry, mesh).
pub const MAX_DEPTH: usize = 32;
/// The farthest a joint's origin may be from its parent's frame, m.
pub const MAX_OFFSET_M: f64 = 100.0;
/// The largest angle in an origin's `rpy`, rad (±16 turns).
pub const MAX_ANGLE_RAD: f64 = 100.0;
/// The widest position limit of a joint, rad or m (a mobile base's prismatic joints span a
/// floor: the youBot's are ±1000 m).
pub const MAX_LIMIT: f64 = 1e4;
/// The largest velocity limit, rad/s or m/s.
pub const MAX_SPEED: f64 = 1000.0;

/// How deep the elements of `xml` nest, or an error at the first element deeper than
/// [`MAX_DEPTH`]. Linear, with no recursion: it skips comments, processing instructions,
/// declarations and CDATA, and reads attribute values as quoted text.
pub fn nesting_depth(xml: &str) -> Result<usize, UrdfError> {
    let b = xml.as_bytes();
    let (mut i, mut depth, mut deepest) = (0usize, 0usize, 0usize);
    let skip_to = |from: usize, end: &[u8]| -> usize {
        b[from..]
            .windows(end.len())
            .position(|w| w == end)
            .map_or(b.len(), |p| from + p + end.len())
    };
    while i < b.len() {
        if b[i] != b'<' {
            i += 1;
            continue;
        }
        let rest = &b[i..];
        if rest.starts_with(b"<!--") {
            i = skip_to(i + 4, b"-->");
        } else if rest.starts_with(b"<![CDATA[") {
            i = skip_to(i + 9, b"]]>");
        } else if rest.starts_with(b"<?") {
            i = skip_to(i + 2, b"?>");
        } else if rest.starts_with(b"<!") {
            i = skip_to(i + 2, b">");
        } else if rest.starts_with(b"</") {
            depth = depth.saturating_sub(1);
            i = skip_to(i + 2, b">");
        } else {
            // An element's start tag: to its `>`, quoted values read as text.
            let mut j = i + 1;
            let mut quote = None;
            while j < b.len() {
                match (quote, b[j]) {
                    (None, q @ (b'"' | b'\'')) => quote = Some(q),
                    (Some(q), c) if c == q => quote = None,
                    (None, b'>') => break,
                    _ => {}
                }
                j += 1;
            }
            let self_closing = j > i && b.get(j - 1) == Some(&b'/');
            if !self_closing {
                depth += 1;
                deepest = deepest.max(depth);
                if depth > MAX_DEPTH {
                    let line = 1 + b[..i].iter().filter(|c| **c == b'\n').count();
                    return Err(err(format!(
                        "elements nested more than {MAX_DEPTH} deep (line {line}): not a robot \
                         description"
                    )));
                }
            }
            i = j + 1;
        }
    }
    Ok(deepest)
}

/// The chain from `base` (None: the tree's root) to `tip` in the URDF text `xml`.
pub fn chain_from_str(xml: &str, base: Option<&str>, tip: &str) -> Result<Chain, UrdfError> {
    if xml.len() as u64 > jservo_wire::files::URDF_MAX_BYTES {
        return Err(err(format!(
            "{} is more than a robot description may be ({})",
            jservo_wire::files::bytes(xml.len() as u64),
            jservo_wire::files::bytes(jservo_wire::files::URDF_MAX_BYTES)
        )));
    }
    nesting_depth(xml)?;
    let robot = contained(|| urdf_rs::read_from_string(xml))
        .map_err(|why| err(format!("not a URDF: the XML reader failed on it ({why})")))?
        .map_err(|e| match duplicated(xml, &e.to_string()) {
            Some(why) => err(why),
            None => err(format!("not a URDF: {e}")),
        })?;
    chain_of(&robot, base, tip)
}

/// For the reader's "duplicate field `X`": which element has two `<X>`, and what to do. (The
/// maker's youBot description, expanded from its xacro, gives its wheel joints two `<limit>`
/// elements.) A linear scan of the joints and links.
fn duplicated(xml: &str, error: &str) -> Option<String> {
    let field = error.split("duplicate field `").nth(1)?.split('`').next()?;
    let open = format!("<{field}");
    for kind in ["joint", "link"] {
        let start_tag = format!("<{kind} ");
        let end_tag = format!("</{kind}>");
        let mut rest = xml;
        while let Some(at) = rest.find(&start_tag) {
            let body = &rest[at..];
            let end = body
                .find(&end_tag)
                .map_or(body.len(), |e| e + end_tag.len());
            let element = &body[..end];
            let count = element
                .match_indices(&open)
                .filter(|(i, _)| element[i + open.len()..].starts_with([' ', '/', '>', '\t', '\n']))
                .count();
            if count > 1 {
                let name = element
                    .split("name=\"")
                    .nth(1)
                    .and_then(|n| n.split('"').next())
                    .unwrap_or("?");
                return Some(format!(
                    "{kind} `{name}` has {count} <{field}> elements, and a URDF allows one: \
                     keep one (the maker's youBot description, expanded from its xacro, gives \
                     its wheel joints two <limit>s; they are off the arm's chain, so either \
                     may go)"
                ));
            }
            rest = &body[end..];
        }
    }
    None
}

std::thread_local! {
    /// Set while [`contained`] runs: the panic hook stays quiet on this thread.
    static QUIET: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f`, a call into the XML reader, turning a panic of the reader's into an error. The
/// reader (RustyXML, inside urdf-rs) panics on some malformed namespaces (`No namespace prefix
/// bound`, found by fuzzing); a description must never take a process down. While `f` runs,
/// the panic hook says nothing on this thread (the error says it instead).
fn contained<T>(f: impl FnOnce() -> T + std::panic::UnwindSafe) -> Result<T, String> {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(std::cell::Cell::get) {
                previous(info);
            }
        }));
    });
    QUIET.with(|q| q.set(true));
    let outcome = std::panic::catch_unwind(f);
    QUIET.with(|q| q.set(false));
    outcome.map_err(|p| {
        p.downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic".to_owned())
    })
}

/// The chain from `base` (None: the tree's root) to `tip` in the URDF file `path` (a regular
/// file of at most [`jservo_wire::files::URDF_MAX_BYTES`]).
pub fn chain_from_file(path: &Path, base: Option<&str>, tip: &str) -> Result<Chain, UrdfError> {
    let xml = jservo_wire::files::read_text_bounded(
        path,
        jservo_wire::files::URDF_MAX_BYTES,
        "a robot description",
    )
    .map_err(|e| err(e.to_string()))?;
    chain_from_str(&xml, base, tip).map_err(|e| err(format!("{}: {e}", path.display())))
}

/// Checks that a joint's numbers are finite and physical, naming the joint and the element.
fn check_numbers(j: &urdf_rs::Joint) -> Result<(), UrdfError> {
    let bad = |what: &str, v: String, why: String| {
        Err(err(format!("joint `{}`: {what} {v}: {why}", j.name)))
    };
    let (xyz, rpy, axis) = (j.origin.xyz.0, j.origin.rpy.0, j.axis.xyz.0);
    if !xyz.iter().all(|v| v.is_finite() && v.abs() <= MAX_OFFSET_M) {
        return bad(
            "<origin xyz>",
            format!("{xyz:?}"),
            format!("each must be finite, within ±{MAX_OFFSET_M} m"),
        );
    }
    if !rpy
        .iter()
        .all(|v| v.is_finite() && v.abs() <= MAX_ANGLE_RAD)
    {
        return bad(
            "<origin rpy>",
            format!("{rpy:?}"),
            format!("each must be finite, within ±{MAX_ANGLE_RAD} rad"),
        );
    }
    if !axis.iter().all(|v| v.is_finite() && v.abs() <= 1e6) {
        return bad(
            "<axis xyz>",
            format!("{axis:?}"),
            "each must be a finite number".into(),
        );
    }
    let (l, range) = (&j.limit, MAX_LIMIT);
    let moving = matches!(
        j.joint_type,
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Prismatic
    );
    if moving && !(l.lower.abs() <= range && l.upper.abs() <= range) {
        return bad(
            "<limit lower upper>",
            format!("[{}, {}]", l.lower, l.upper),
            format!("each must be finite, within ±{range}"),
        );
    }
    if j.joint_type != urdf_rs::JointType::Fixed
        && !(l.velocity.is_finite() && l.velocity.abs() <= MAX_SPEED)
    {
        return bad(
            "<limit velocity>",
            l.velocity.to_string(),
            format!("it must be finite, at most {MAX_SPEED}"),
        );
    }
    Ok(())
}

fn chain_of(robot: &urdf_rs::Robot, base: Option<&str>, tip: &str) -> Result<Chain, UrdfError> {
    let links: Vec<&str> = robot.links.iter().map(|l| l.name.as_str()).collect();
    let set: HashSet<&str> = links.iter().copied().collect();
    let known = |name: &str, what: &str| -> Result<(), UrdfError> {
        if set.contains(name) {
            Ok(())
        } else {
            // At most 20 names: a file of thousands of links gives a readable error.
            let mut some: Vec<&str> = links.iter().copied().take(20).collect();
            if links.len() > 20 {
                some.push("…");
            }
            Err(err(format!(
                "{what} link `{name}` is not in robot `{}` (its links: {})",
                robot.name,
                some.join(", ")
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
                        roots
                            .iter()
                            .take(20)
                            .copied()
                            .collect::<Vec<_>>()
                            .join(", ")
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
    for j in &path {
        check_numbers(j)?;
    }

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
