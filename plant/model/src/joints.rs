//! Joint counts chosen at run time, sizes fixed at compile time.
//!
//! Everything on the control path (models, estimators, controller, the loop) is generic over
//! the joint count `N`, so that its matrices live on the stack and a step allocates nothing.
//! A robot read from a file has its joint count at run time: [`at_joints`] picks the
//! instantiation for it, once, at start. Measured against one 10-slot instantiation for
//! every robot, this costs compile time and buys speed: a 6-joint filter step in 10-joint
//! storage took 2.4 times as long as in its own size (`docs/results.md`, "Joint count at run
//! time").

/// The most joints a robot may have.
pub const MAX_DOF: usize = 10;

/// Work to do at a joint count fixed at compile time (a generic closure, which Rust lacks).
pub trait AtJoints {
    /// What the work gives.
    type Output;
    /// Does the work with `N` joints.
    fn at<const N: usize>(self) -> Self::Output;
}

/// `work` at `n` joints; None if `n` is not in 1..=[`MAX_DOF`].
pub fn at_joints<W: AtJoints>(n: usize, work: W) -> Option<W::Output> {
    Some(match n {
        1 => work.at::<1>(),
        2 => work.at::<2>(),
        3 => work.at::<3>(),
        4 => work.at::<4>(),
        5 => work.at::<5>(),
        6 => work.at::<6>(),
        7 => work.at::<7>(),
        8 => work.at::<8>(),
        9 => work.at::<9>(),
        10 => work.at::<10>(),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Size;
    impl AtJoints for Size {
        type Output = usize;
        fn at<const N: usize>(self) -> usize {
            std::mem::size_of::<[f64; N]>() / 8
        }
    }

    #[test]
    fn every_count_gets_its_own_size() {
        for n in 1..=MAX_DOF {
            assert_eq!(at_joints(n, Size), Some(n));
        }
        assert_eq!(at_joints(0, Size), None);
        assert_eq!(at_joints(MAX_DOF + 1, Size), None);
    }
}
