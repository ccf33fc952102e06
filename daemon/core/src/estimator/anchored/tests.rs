//! The anchored filters (`stkf`, `kf`) against their dense textbook form and on simulated motion.

use std::f64::consts::PI;

use nalgebra::Vector3;

use super::*;
use crate::estimator::DenseAnchored;

const N: usize = 8;
const S: usize = 3 + 3 * N;

/// SplitMix64 in [-1, 1): the same numbers in every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    fn vec<const K: usize>(&mut self, scale: f64) -> SVector<f64, K> {
        SVector::from_fn(|_, _| scale * self.next())
    }

    /// Roughly Gaussian (the sum of 12 uniforms on [-½, ½)), unit variance.
    fn gauss(&mut self) -> f64 {
        (0..12).map(|_| self.next() * 0.5).sum::<f64>()
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn the_block_filter_equals_the_dense_filter() {
    // The position task on the youBot's 8 joints, and the pose task (6 rows) on 7.
    block_equals_dense::<3, N, S>();
    block_equals_dense::<6, 7, { 6 + 6 * 7 }>();
}

fn block_equals_dense<const M: usize, const N: usize, const S: usize>() {
    for variant in [AnchoredVariant::Stkf, AnchoredVariant::Kf] {
        let mut rng = Rng(7);
        let j_true = SMatrix::<f64, M, N>::from_fn(|_, _| rng.next());
        let j0 = SMatrix::<f64, M, N>::from_fn(|_, _| 0.3 * rng.next());
        let cfg = AnchoredConfig {
            sigma: 1e-3,
            adapt_sigma: false,
            gate_after: 20,
            ..AnchoredConfig::default()
        };
        let mut block = Anchored::<M, N>::new(variant, cfg, j0);
        let mut dense = DenseAnchored::<M, N, S>::new(variant, cfg, j0);
        let mut q = SVector::<f64, N>::zeros();
        let mut rejected = 0;
        for k in 0..300 {
            q += rng.vec::<N>(0.02);
            let mut z = j_true * q + SVector::<f64, M>::from_fn(|_, _| rng.gauss()) * 1e-3;
            if k % 37 == 36 {
                z[0] += 0.2; // an outlier now and then: the gate must agree too
            }
            let b = block.update(&z, &q);
            let d = dense.update(&z, &q);
            let same = match (b, d) {
                (Outcome::Skipped, None) => true,
                (Outcome::Updated, Some(true)) => true,
                (Outcome::Rejected, Some(false)) => {
                    rejected += 1;
                    true
                }
                _ => false,
            };
            assert!(same, "{variant:?} step {k}: {b:?} vs {d:?}");
            assert!(close(block.nis(), dense.nis, 1e-6), "{variant:?} step {k}");
            let (jb, jd) = (block.jacobian(), dense.jacobian());
            for (x, y) in jb.iter().zip(jd.iter()) {
                assert!(close(*x, *y, 1e-8), "{variant:?} step {k}: J {x} vs {y}");
            }
            let pb = block.position().unwrap();
            assert!(
                (pb - dense.position()).norm() < 1e-9,
                "{variant:?} step {k}"
            );
            // The whole covariance, rebuilt from the shared row covariance.
            let pd = dense.covariance();
            for x in 0..S {
                for y in 0..S {
                    let (b, d) = (block.covariance(x, y), pd[(x, y)]);
                    assert!(close(b, d, 1e-8), "{variant:?} P[{x},{y}] {k}: {b} vs {d}");
                }
            }
        }
        assert!(
            rejected >= 5,
            "{M}×{N} {variant:?}: the outliers were gated ({rejected})"
        );
    }
}

#[test]
fn it_learns_a_constant_jacobian_through_noise_and_finds_the_noise() {
    // The conventional filter from a wrong guess of the noise (0.1 mm for 0.5 mm), which it
    // estimates; the strong-tracking one told the noise (a wrong guess makes it fade, as
    // designed: innovations larger than expected mean a changing Jacobian to it). Both told
    // that the Jacobian barely changes (the default expects it to change along a motion).
    for (variant, adapt, tol) in [
        (AnchoredVariant::Kf, true, 0.02),
        (AnchoredVariant::Stkf, false, 0.05),
    ] {
        let mut rng = Rng(3);
        let j_true = SMatrix::<f64, 3, N>::from_fn(|_, _| rng.next());
        let cfg = AnchoredConfig {
            q_motion: 1e-5,
            adapt_sigma: adapt,
            sigma: if adapt { 1e-4 } else { 5e-4 },
            ..AnchoredConfig::default()
        };
        let mut f = Anchored::<3, N>::new(variant, cfg, SMatrix::zeros());
        let mut q = SVector::<f64, N>::zeros();
        for _ in 0..3000 {
            q += rng.vec::<N>(0.01);
            let noise = Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * 5e-4;
            f.update(&(j_true * q + noise), &q);
        }
        let err = (f.jacobian() - j_true).norm();
        assert!(err < tol, "{variant:?}: ‖J − Ĵ‖ = {err}");
        let sigma = f.sigma();
        assert!(
            (sigma / 5e-4 - 1.0).abs() < 0.2,
            "{variant:?}: σ estimated {sigma}"
        );
        // The position follows the tip within the noise (each step moves the tip ~1.5 cm, so
        // little averaging is possible here).
        let p_err = (f.position().unwrap() - j_true * q).norm();
        assert!(p_err < 1e-3, "{variant:?}: position error {p_err}");
        assert!(
            f.rejections() < 5,
            "{variant:?}: Gaussian noise is not an outlier"
        );
    }
}

/// A smooth motion with long strides between frames: `samples` joint positions at 30 Hz.
fn strides(samples: usize) -> impl Iterator<Item = SVector<f64, N>> {
    (0..samples).map(|k| {
        let t = k as f64 / 30.0;
        SVector::<f64, N>::from_fn(|i, _| 0.3 * (t * (0.7 + 0.23 * i as f64) + i as f64).sin())
    })
}

/// A 30 Hz camera on a moving arm, the default tuning: the Jacobian's uncertainty keeps the
/// prediction's variance above a noise guessed 5× too low, yet σ is learnt and the gate does
/// not refuse the frames (judged by the σ believed, σ stayed at its guess: 60 % refused).
#[test]
fn the_noise_is_learnt_while_the_arm_moves() {
    let mut rng = Rng(11);
    let j_true = SMatrix::<f64, 3, N>::from_fn(|_, _| rng.next() * 0.5);
    let mut f = Anchored::<3, N>::new(AnchoredVariant::Kf, AnchoredConfig::default(), j_true);
    for q in strides(3000) {
        let noise = Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * 5e-4;
        f.update(&(j_true * q + noise), &q);
    }
    let sigma = f.sigma();
    assert!((sigma / 5e-4 - 1.0).abs() < 0.2, "σ estimated {sigma}");
    assert!(f.rejections() < 30, "{} refused", f.rejections());
}

/// A perfect sensor seen through a frame turned 120° that the filter does not know: its
/// errors last from frame to frame, and they are not passed off as sensor noise (σ does not
/// grow from its 0.1 mm guess; it falls towards the truth).
#[test]
fn a_wrong_jacobian_is_not_taken_for_noise() {
    let mut rng = Rng(11);
    let j_true = SMatrix::<f64, 3, N>::from_fn(|_, _| rng.next() * 0.5);
    let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 2.0 * PI / 3.0);
    let mut f = Anchored::<3, N>::new(AnchoredVariant::Stkf, AnchoredConfig::default(), j_true);
    for q in strides(3000) {
        f.update(&(turn * (j_true * q)), &q);
    }
    assert!(
        f.sigma() < 0.9e-4,
        "σ estimated {} for a perfect sensor",
        f.sigma()
    );
}

#[test]
fn outliers_are_refused_and_a_lasting_change_is_accepted() {
    let mut rng = Rng(5);
    let j_true = SMatrix::<f64, 3, N>::from_fn(|_, _| rng.next());
    let cfg = AnchoredConfig {
        sigma: 5e-4,
        adapt_sigma: false,
        ..AnchoredConfig::default()
    };
    let mut f = Anchored::<3, N>::new(AnchoredVariant::Stkf, cfg, j_true);
    let mut q = SVector::<f64, N>::zeros();
    for k in 0..400 {
        q += rng.vec::<N>(0.005);
        let mut z = j_true * q;
        // Outliers once the gate is open (after 50 updates).
        if k % 50 == 49 && k > 60 {
            z.y -= 0.07;
        }
        let o = f.update(&z, &q);
        if k % 50 == 49 && k > 60 {
            assert_eq!(o, Outcome::Rejected, "step {k}");
        }
    }
    assert_eq!(f.rejections(), 7);
    assert!((f.position().unwrap() - j_true * q).norm() < 1e-3);
    // The sensor is bumped for good: after a few refusals the position re-anchors on it.
    let bump = Vector3::new(0.0, 0.0, 0.1);
    for _ in 0..(cfg.max_rejections + 20) {
        q += rng.vec::<N>(0.005);
        f.update(&(j_true * q + bump), &q);
    }
    assert_eq!(f.reanchors(), 1);
    assert!((f.position().unwrap() - (j_true * q + bump)).norm() < 1e-3);
}

#[test]
fn a_still_robot_neither_learns_nor_inflates() {
    let cfg = AnchoredConfig::default();
    let j0 = SMatrix::<f64, 3, N>::from_element(0.1);
    let mut f = Anchored::<3, N>::new(AnchoredVariant::Stkf, cfg, j0);
    let q = SVector::<f64, N>::zeros();
    f.update(&Vector3::new(0.1, 0.2, 0.3), &q);
    let tr0 = f.trace_p();
    for _ in 0..1000 {
        f.update(&Vector3::new(0.1, 0.2, 0.3), &q);
    }
    assert_eq!(*f.jacobian(), j0);
    assert!(f.trace_p() <= tr0 + 1e-12, "{} vs {tr0}", f.trace_p());
}

#[test]
fn non_finite_samples_change_nothing_and_a_gap_re_anchors() {
    let mut f = Anchored::<3, N>::new(
        AnchoredVariant::Kf,
        AnchoredConfig::default(),
        SMatrix::zeros(),
    );
    let q = SVector::<f64, N>::repeat(0.1);
    assert_eq!(
        f.update(&Vector3::new(f64::NAN, 0.0, 0.0), &q),
        Outcome::Skipped
    );
    assert_eq!(f.position(), None);
    f.update(&Vector3::new(1.0, 2.0, 3.0), &q);
    assert_eq!(f.position(), Some(&Vector3::new(1.0, 2.0, 3.0)));
    f.forget();
    assert_eq!(f.position(), None);
    assert_eq!(f.update(&Vector3::new(5.0, 5.0, 5.0), &q), Outcome::Skipped);
    assert_eq!(f.position(), Some(&Vector3::new(5.0, 5.0, 5.0)));
}
