//! Estimator unit tests: the block filter against the dense textbook one, skips, resets.

use super::dense::DenseKalman;
use super::*;
use jservo_model::{Youbot, YoubotQ, YOUBOT_DOF};
use nalgebra::{SMatrix, SVector, Vector3};

/// Deterministic pseudo-random numbers in [-1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn vec<const N: usize>(&mut self, scale: f64) -> SVector<f64, N> {
        SVector::from_fn(|_, _| self.next() * scale)
    }
}

/// Default tuning, an almost noise-free sensor, the paper model as nominal, 1 kHz.
fn setup() -> EstimatorSetup<YOUBOT_DOF> {
    EstimatorSetup {
        anchored: AnchoredConfig {
            sigma: 1e-6,
            ..AnchoredConfig::default()
        },
        kalman: KalmanConfig::default(),
        broyden_gain: 1.0,
        nominal: std::sync::Arc::new(Youbot::paper()),
        ts: 1e-3,
        task: Default::default(),
    }
}

fn sample(tip: Vector3<f64>, q: YoubotQ, time: f64) -> Sample<YOUBOT_DOF> {
    Sample { tip, q, time }
}

fn obs(omega: YoubotQ, v: Vector3<f64>) -> Observation<YOUBOT_DOF> {
    Observation {
        omega,
        tip_velocity: v,
        q: YoubotQ::zeros(),
    }
}

#[test]
fn block_filter_equals_dense_filter() {
    for variant in [Variant::Stkf, Variant::StkfPaper, Variant::Kf] {
        let mut rng = Lcg(3);
        let j_true = SMatrix::<f64, 3, YOUBOT_DOF>::from_fn(|_, _| rng.next());
        let j0 = SMatrix::<f64, 3, YOUBOT_DOF>::zeros();
        let cfg = KalmanConfig::default();
        let mut block = Kalman::new(variant, cfg, j0, 1e-3);
        let mut dense = DenseKalman::<3, YOUBOT_DOF, 24>::new(variant, cfg, j0, 1e-3);
        for step in 0..300 {
            let w: YoubotQ = rng.vec(1.0);
            let y = j_true * w + rng.vec::<3>(1e-3);
            assert_eq!(block.update(&obs(w, y)), Outcome::Updated);
            assert!(dense.update(&w, &y));
            let d = (block.jacobian() - dense.jacobian()).norm();
            assert!(d < 1e-8, "{variant:?} step {step}: estimates differ by {d}");
            assert!((block.diagnostics().lambda - dense.lambda).abs() < 1e-6 * dense.lambda);
            for i in 0..3 {
                for j in 0..3 {
                    let dp = block.covariance_block(i, j)
                        - dense
                            .covariance()
                            .fixed_view::<YOUBOT_DOF, YOUBOT_DOF>(i * YOUBOT_DOF, j * YOUBOT_DOF);
                    let scale = dense.covariance().norm().max(1.0);
                    assert!(dp.norm() < 1e-9 * scale, "{variant:?} P[{i}][{j}]");
                }
            }
        }
    }
}

/// The same at the pose task's 6 rows and the Panda's 7 joints (42 states): the block filter
/// generalised to six blocks of n is still the textbook filter. (At 5 joints, where 30 states
/// are all observed after five steps, the unbounded `stkf-paper` is so ill-conditioned that the
/// two forms drift apart by up to 4e-6 through rounding alone; with the bound (`stkf`) they
/// still agree within 1e-8 there, and at 7 joints every variant does.)
#[test]
fn block_filter_equals_dense_filter_at_six_rows() {
    const N: usize = 7;
    for variant in [Variant::Stkf, Variant::StkfPaper, Variant::Kf] {
        let mut rng = Lcg(5);
        let j_true = SMatrix::<f64, 6, N>::from_fn(|_, _| rng.next());
        let j0 = SMatrix::<f64, 6, N>::zeros();
        let cfg = KalmanConfig::default();
        let mut block = Kalman::<N, 6>::new(variant, cfg, j0, 1e-3);
        let mut dense = DenseKalman::<6, N, 42>::new(variant, cfg, j0, 1e-3);
        for step in 0..300 {
            let w: SVector<f64, N> = rng.vec(1.0);
            let y = j_true * w + rng.vec::<6>(1e-3);
            let o = Observation {
                omega: w,
                tip_velocity: y,
                q: SVector::zeros(),
            };
            assert_eq!(block.update(&o), Outcome::Updated);
            assert!(dense.update(&w, &y));
            let d = (block.jacobian() - dense.jacobian()).norm();
            assert!(d < 1e-8, "{variant:?} step {step}: estimates differ by {d}");
            assert!((block.diagnostics().lambda - dense.lambda).abs() < 1e-6 * dense.lambda);
            for i in 0..6 {
                for j in 0..6 {
                    let dp = block.covariance_block(i, j)
                        - dense.covariance().fixed_view::<N, N>(i * N, j * N);
                    let scale = dense.covariance().norm().max(1.0);
                    assert!(dp.norm() < 1e-9 * scale, "{variant:?} P[{i}][{j}]");
                }
            }
        }
    }
}

#[test]
fn every_learning_estimator_learns_a_constant_jacobian_from_samples() {
    // (Not `stkf-paper`: its unbounded covariance winds up, docs/results.md.)
    for kind in [
        EstimatorKind::Stkf,
        EstimatorKind::Kf,
        EstimatorKind::Broyden,
    ] {
        let mut rng = Lcg(9);
        let j_true = SMatrix::<f64, 3, YOUBOT_DOF>::from_fn(|_, _| rng.next());
        let setup = setup();
        let mut e = Estimator::new(kind, &setup, SMatrix::zeros());
        let mut q = YoubotQ::zeros();
        for k in 0..3000 {
            q += rng.vec::<YOUBOT_DOF>(1e-3);
            e.update(&sample(j_true * q, q, k as f64 * 1e-3));
        }
        let err = (e.jacobian() - j_true).norm();
        assert!(err < 1e-2, "{kind}: ‖J − Ĵ‖ = {err}");
        assert_eq!(e.diagnostics().resets, 0);
        assert_eq!(e.kind(), kind);
    }
}

#[test]
fn velocity_pairs_wait_for_motion_above_the_noise() {
    let mut setup = setup();
    setup.anchored.sigma = 1e-3;
    for kind in [EstimatorKind::StkfPaper, EstimatorKind::Broyden] {
        let j0 = Youbot::paper().jacobian(&YoubotQ::zeros());
        let mut e = Estimator::new(kind, &setup, j0);
        let mut q = YoubotQ::zeros();
        let tip = Vector3::new(0.143, 0.0, 0.648);
        assert_eq!(e.update(&sample(tip, q, 0.0)), Outcome::Skipped, "{kind}");
        // 0.11 mm of base motion per sample: under 4σ = 4 mm until the 37th sample.
        let mut first = None;
        for k in 1..100 {
            q[0] += 1.1e-4;
            let o = e.update(&sample(tip + Vector3::x() * q[0], q, k as f64 * 1e-3));
            if o == Outcome::Updated && first.is_none() {
                first = Some(k);
            }
        }
        assert_eq!(first, Some(37), "{kind}");
        assert!(e.jacobian().iter().all(|v| v.is_finite()));
    }
}

#[test]
fn non_finite_input_is_skipped_for_every_estimator() {
    let setup = setup();
    for kind in EstimatorKind::ALL {
        let mut e = Estimator::new(kind, &setup, SMatrix::from_element(0.1));
        let mut q = YoubotQ::repeat(0.1);
        e.update(&sample(Vector3::zeros(), q, 0.0));
        q[2] = f64::NAN;
        assert_eq!(
            e.update(&sample(Vector3::zeros(), q, 1e-3)),
            Outcome::Skipped
        );
        let o = e.update(&sample(
            Vector3::new(f64::INFINITY, 0.0, 0.0),
            YoubotQ::repeat(0.2),
            2e-3,
        ));
        assert_eq!(o, Outcome::Skipped, "{kind}");
        assert!(e.jacobian().iter().all(|v| v.is_finite()));
    }
}

#[test]
fn runaway_resets_to_the_initial_jacobian() {
    let cfg = KalmanConfig {
        max_jacobian_entry: 10.0,
        ..KalmanConfig::default()
    };
    let j0 = SMatrix::<f64, 3, YOUBOT_DOF>::from_element(0.2);
    let mut k = Kalman::new(Variant::StkfPaper, cfg, j0, 1e-3);
    // A lying sensor: absurd velocities drive the estimate past the runaway bound.
    let mut w = YoubotQ::zeros();
    w[0] = 1e-3;
    let mut resets = 0;
    for _ in 0..50 {
        if k.update(&obs(w, Vector3::new(1e6, 0.0, 0.0))) == Outcome::Reset {
            resets += 1;
            assert_eq!(*k.jacobian(), j0);
        }
    }
    assert!(resets > 0);
    assert_eq!(k.diagnostics().resets, resets);
    let mut b = Broyden::new(j0, 1.0, 1e-6, 10.0);
    assert_eq!(
        b.update(&obs(w, Vector3::new(1e6, 0.0, 0.0))),
        Outcome::Reset
    );
    assert_eq!(*b.jacobian(), j0);
}

#[test]
fn bounded_filter_keeps_its_covariance_bounded() {
    let cfg = KalmanConfig::default();
    let mut rng = Lcg(21);
    let mut bounded = Kalman::new(Variant::Stkf, cfg, SMatrix::zeros(), 1e-3);
    let mut paper = Kalman::new(Variant::StkfPaper, cfg, SMatrix::zeros(), 1e-3);
    // A Jacobian that jumps every 100 steps keeps λ above 1.
    let mut j_true = SMatrix::<f64, 3, YOUBOT_DOF>::zeros();
    let mut max_bounded: f64 = 0.0;
    for step in 0..3000 {
        if step % 100 == 0 {
            j_true = SMatrix::from_fn(|_, _| rng.next());
        }
        let w: YoubotQ = rng.vec(0.05);
        let y = j_true * w;
        bounded.update(&obs(w, y));
        paper.update(&obs(w, y));
        max_bounded = max_bounded.max(bounded.diagnostics().trace_p);
        for i in 0..3 {
            for d in bounded.covariance_block(i, i).diagonal().iter() {
                assert!(*d <= cfg.p0 * (1.0 + 1e-12), "diagonal {d} above the bound");
            }
        }
    }
    assert!(max_bounded <= 24.0 * cfg.p0 * (1.0 + 1e-12));
    // Both still follow the jumping Jacobian.
    let w: YoubotQ = rng.vec(0.05);
    let y = j_true * w;
    assert!((bounded.jacobian() * w - y).norm() < 1e-3 * y.norm().max(1e-3));
    assert!((paper.jacobian() * w - y).norm() < 1e-3 * y.norm().max(1e-3));
}

#[test]
fn model_estimator_follows_the_nominal_jacobian() {
    let m = Youbot::paper();
    let setup = setup();
    let mut e = Estimator::new(EstimatorKind::Model, &setup, SMatrix::zeros());
    let mut q = YoubotQ::zeros();
    q[4] = 0.4;
    e.update(&sample(m.forward(&q), q, 0.0));
    assert_eq!(*e.jacobian(), m.jacobian(&q));
}

#[test]
fn names_round_trip() {
    for k in EstimatorKind::ALL {
        assert_eq!(k.as_str().parse::<EstimatorKind>().unwrap(), k);
    }
    let err = "ekf".parse::<EstimatorKind>().unwrap_err().to_string();
    assert!(err.contains("stkf-paper"), "{err}");
}
