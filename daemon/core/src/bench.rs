//! The kernels of `jservo bench step`: one estimator + controller step at several joint
//! counts, the daemon's servo step, the dense filters beside them, on synthetic data that are
//! the same in every run. The caller's [`Timer`] reads the clock (this crate reads none); a
//! benchmark, not a test: nothing here asserts a time.

use std::hint::black_box;
use std::sync::Arc;

use crate::controller::{control, control_with, ControllerConfig};
use crate::estimator::dense::DenseKalman;
use crate::estimator::{
    Anchored, AnchoredConfig, AnchoredVariant, DenseAnchored, Estimator, EstimatorKind,
    EstimatorSetup, KalmanConfig, Observation, Sample, Variant,
};
use crate::servo::{command, Servo, ServoInput, TipFrame};
use crate::singularity::{SingularityBand, SingularityGuard};
use jservo_model::{Kinematics, Youbot, YOUBOT_DOF};
use nalgebra::{SMatrix, SVector, Vector3};

/// Times a step: the median ns per call of `step(k)` over batches of `steps` calls (after a
/// warm-up). The caller owns the clock.
pub trait Timer {
    /// ns per call of `step`.
    fn time(&mut self, steps: u64, step: impl FnMut(usize)) -> f64;
}

/// Distinct observations cycled through while timing (precomputed: no RNG in the timed loop).
const SAMPLES: usize = 1024;
/// Timed batches per case; the median is reported.
pub const BATCHES: usize = 5;

struct Data<const N: usize> {
    obs: Vec<Observation<N>>,
    samples: Vec<Sample<N>>,
    j_true: SMatrix<f64, 3, N>,
}

/// SplitMix64, so the data are the same in every run.
fn unit(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

fn data<const N: usize>() -> Data<N> {
    let mut s = 0x5eed;
    let j_true = SMatrix::<f64, 3, N>::from_fn(|_, _| unit(&mut s));
    let obs = (0..SAMPLES)
        .map(|_| {
            let omega = SVector::<f64, N>::from_fn(|_, _| 0.3 * unit(&mut s));
            let noise = Vector3::from_fn(|_, _| 1e-3 * unit(&mut s));
            Observation {
                omega,
                tip_velocity: j_true * omega + noise,
                q: SVector::<f64, N>::from_fn(|_, _| 0.5 * unit(&mut s)),
            }
        })
        .collect();
    // A random walk of the joints seen by a 0.1 mm sensor, one sample per millisecond.
    let mut q = SVector::<f64, N>::zeros();
    let samples = (0..SAMPLES)
        .map(|k| {
            q += SVector::<f64, N>::from_fn(|_, _| 3e-4 * unit(&mut s));
            let noise = Vector3::from_fn(|_, _| 1e-4 * unit(&mut s));
            Sample {
                tip: j_true * q + noise,
                q,
                time: k as f64 * 1e-3,
            }
        })
        .collect();
    Data {
        obs,
        samples,
        j_true,
    }
}

fn error_of<const N: usize>(j: &SMatrix<f64, 3, N>, d: &Data<N>, k: usize) -> Vector3<f64> {
    (d.j_true - j) * d.obs[k % SAMPLES].omega * 0.01 + Vector3::new(0.1, -0.05, 0.02)
}

/// The samples, replayed forever: each pass moves the joints back to the start in one sample
/// (a large Δq the filter takes in its stride), so the filter never runs out of data.
fn sample_at<const N: usize>(d: &Data<N>, k: usize) -> Sample<N> {
    let mut s = d.samples[k % SAMPLES];
    s.time += (k / SAMPLES) as f64 * SAMPLES as f64 * 1e-3;
    s
}

/// The default estimator settings with `nominal` at 1 kHz, for the task `task`.
fn plain_setup<const N: usize>(
    nominal: Arc<dyn Kinematics<N>>,
    task: crate::task::Task,
) -> EstimatorSetup<N> {
    EstimatorSetup {
        anchored: AnchoredConfig::default(),
        kalman: KalmanConfig::default(),
        broyden_gain: 1.0,
        nominal,
        ts: 1e-3,
        task,
    }
}

/// One full step (update + controller) of estimator `kind` at N joints, ns.
fn structured<const N: usize>(
    t: &mut impl Timer,
    kind: EstimatorKind,
    steps: u64,
    nominal: Arc<dyn Kinematics<N>>,
) -> f64 {
    let d = data::<N>();
    let setup = plain_setup(nominal, Default::default());
    let cfg = ControllerConfig::<N>::new(0.7, 5.0);
    let mut est = Estimator::new(kind, &setup, SMatrix::zeros());
    t.time(steps, |k| {
        black_box(est.update(black_box(&sample_at(&d, k))));
        let e = error_of(est.jacobian(), &d, k);
        black_box(control(&cfg, est.jacobian(), &e, &Vector3::zeros()));
    })
}

/// The youBot as the daemon runs it: the estimator setup with the nominal model, and the
/// controller with its speed and acceleration limits, the posture and limit-avoidance tasks,
/// and the singularity guard `band`.
fn daemon_like(
    band: SingularityBand,
) -> (EstimatorSetup<YOUBOT_DOF>, ControllerConfig<YOUBOT_DOF>) {
    let youbot = Youbot::paper();
    let (posture, weights) = youbot.posture();
    let mut cfg = ControllerConfig::<YOUBOT_DOF>::new(0.7, 5.0).with_posture(1.0, posture, weights);
    cfg.limit_rates(&youbot.velocity_limits());
    cfg.accel_limits = youbot.acceleration_limits().into();
    cfg.limit_gain = 0.5;
    cfg.speed_damping = crate::defaults::SPEED_DAMPING;
    cfg.singularity = band;
    let setup = EstimatorSetup {
        anchored: AnchoredConfig::default(),
        kalman: KalmanConfig::default(),
        broyden_gain: 1.0,
        nominal: Arc::new(youbot),
        ts: 1e-3,
        task: Default::default(),
    };
    (setup, cfg)
}

/// The stkf update and the whole command path at 8 joints (`servo::command`: position
/// limits, posture and limit avoidance in the null space, the singularity guard on the
/// nominal model's Jacobian, rate limits), ns, with the joints wandering about `q0`.
fn command_path(
    t: &mut impl Timer,
    steps: u64,
    band: SingularityBand,
    q0: &SVector<f64, YOUBOT_DOF>,
) -> f64 {
    let mut d = data::<YOUBOT_DOF>();
    for s in &mut d.samples {
        s.q += q0;
    }
    let (setup, cfg) = daemon_like(band);
    let mut est = Estimator::new(EstimatorKind::Stkf, &setup, SMatrix::zeros());
    let mut guard = SingularityGuard::default();
    let target = Vector3::new(1.0, 0.75, 0.25);
    t.time(steps, |k| {
        let s = sample_at(&d, k);
        black_box(est.update(black_box(&s)));
        let error = target - est.position().unwrap_or(s.tip);
        black_box(command(
            &cfg,
            &mut guard,
            setup.nominal.as_ref(),
            est.jacobian(),
            &s.q,
            &error,
            &Vector3::zeros(),
        ));
    })
}

/// The daemon's whole servo step at 8 joints, ns: [`command_path`] plus pairing each frame
/// with the joints at its capture time, the stamp-delay estimator's bank of filters, and the
/// tip predicted between frames.
fn servo_step(t: &mut impl Timer, steps: u64, q0: &SVector<f64, YOUBOT_DOF>) -> f64 {
    let mut d = data::<YOUBOT_DOF>();
    for s in &mut d.samples {
        s.q += q0;
    }
    let (setup, cfg) = daemon_like(SingularityBand::default());
    let mut servo = Servo::new(EstimatorKind::Stkf, setup, cfg, SMatrix::zeros(), 0.0);
    let target = Vector3::new(1.0, 0.75, 0.25);
    // Frames must be new and time must run on across the batches (`time` restarts its k), or
    // the servo would skip the estimator: a step counter of its own.
    let mut n = 0;
    t.time(steps, |_| {
        n += 1;
        let s = sample_at(&d, n);
        let input = ServoInput {
            time: s.time,
            q: s.q,
            frame: Some(TipFrame {
                tip: s.tip,
                time: s.time,
                seq: n as u64,
            }),
            target,
            target_velocity: Vector3::zeros(),
        };
        black_box(servo.step(black_box(&input)));
    })
}

/// The same step with the dense textbook anchored filter (`S = 3 + 3N` states), ns.
fn dense<const N: usize, const S: usize>(t: &mut impl Timer, steps: u64) -> f64 {
    let d = data::<N>();
    let cfg = ControllerConfig::<N>::new(0.7, 5.0);
    let mut f = DenseAnchored::<3, N, S>::new(
        AnchoredVariant::Stkf,
        AnchoredConfig::default(),
        SMatrix::zeros(),
    );
    t.time(steps, |k| {
        let s = sample_at(&d, k);
        black_box(f.update(black_box(&s.tip), black_box(&s.q)));
        let j = f.jacobian();
        let e = error_of(&j, &d, k);
        black_box(control(&cfg, &j, &e, &Vector3::zeros()));
    })
}

/// The paper's velocity-form filter, block-structured and dense (`M = 3N` states), on the same
/// velocity observations: ns per step of each.
fn velocity_form<const N: usize, const M: usize>(t: &mut impl Timer, steps: u64) -> (f64, f64) {
    let d = data::<N>();
    let cfg = ControllerConfig::<N>::new(0.7, 5.0);
    let mut block = crate::estimator::Kalman::<N>::new(
        Variant::StkfPaper,
        KalmanConfig::default(),
        SMatrix::zeros(),
        1e-3,
    );
    let b = t.time(steps, |k| {
        black_box(block.update(black_box(&d.obs[k % SAMPLES])));
        let e = error_of(block.jacobian(), &d, k);
        black_box(control(&cfg, block.jacobian(), &e, &Vector3::zeros()));
    });
    let mut dense = DenseKalman::<3, N, M>::new(
        Variant::StkfPaper,
        KalmanConfig::default(),
        SMatrix::zeros(),
        1e-3,
    );
    let dn = t.time(steps, |k| {
        let o = &d.obs[k % SAMPLES];
        black_box(dense.update(black_box(&o.omega), black_box(&o.tip_velocity)));
        let j = dense.jacobian();
        let e = error_of(&j, &d, k);
        black_box(control(&cfg, &j, &e, &Vector3::zeros()));
    });
    (b, dn)
}

/// The filter half of the 6×7 pose task (issue 11): the stkf `Anchored<6, 7>` and the dense
/// textbook form of the same filter (`S` = 6 + 42 = 48 states) on the same samples
/// ([`pose_samples`]), each followed by the controller's inverse at 6 rows (`control_with`:
/// weighted, damped, rate-limited), ns per step of each ([`pose_servo_step`] times the whole
/// servo step).
fn pose_filter<const S: usize>(t: &mut impl Timer, steps: u64) -> (f64, f64) {
    const N: usize = 7;
    let samples = pose_samples::<N>();
    let target = SVector::<f64, 6>::from_fn(|i, _| 0.1 * (i as f64 - 2.5));
    let ctl = ControllerConfig::<N>::new(0.7, 5.0);
    let cfg = AnchoredConfig::default();
    let mut block = Anchored::<6, N>::new(AnchoredVariant::Stkf, cfg, SMatrix::zeros());
    let b = t.time(steps, |k| {
        let (z, q) = &samples[k % SAMPLES];
        black_box(block.update(black_box(z), black_box(q)));
        let e = target - block.position().copied().unwrap_or(*z);
        black_box(control_with(&ctl, block.jacobian(), &e, &SVector::zeros()));
    });
    let mut dense = DenseAnchored::<6, N, S>::new(AnchoredVariant::Stkf, cfg, SMatrix::zeros());
    let d = t.time(steps, |k| {
        let (z, q) = &samples[k % SAMPLES];
        black_box(dense.update(black_box(z), black_box(q)));
        let e = target - dense.position();
        black_box(control_with(&ctl, &dense.jacobian(), &e, &SVector::zeros()));
    });
    (b, d)
}

/// Pose frames for the 6×N benches: a random walk of N joints seen through a random 6×N
/// Jacobian with 0.1 mm / 0.1 mrad noise (weight 1).
fn pose_samples<const N: usize>() -> Vec<(SVector<f64, 6>, SVector<f64, N>)> {
    let mut s = 0x5eed;
    let j_true = SMatrix::<f64, 6, N>::from_fn(|_, _| unit(&mut s));
    let mut q = SVector::<f64, N>::zeros();
    (0..SAMPLES)
        .map(|_| {
            q += SVector::<f64, N>::from_fn(|_, _| 3e-4 * unit(&mut s));
            let noise = SVector::<f64, 6>::from_fn(|_, _| 1e-4 * unit(&mut s));
            (j_true * q + noise, q)
        })
        .collect()
}

/// The daemon's whole servo step in the pose task at 7 joints (`Servo<7, 6>`), ns: each frame
/// paired with the joints at its capture time, the stkf's update, the stamp-delay estimator on
/// the position rows, the orientation error through the chart, and the controller's limited
/// inverse at 6 rows with limit avoidance in the null space and the joints' rate limits.
fn pose_servo_step(t: &mut impl Timer, steps: u64) -> f64 {
    const N: usize = 7;
    let samples = pose_samples::<N>();
    let limit = jservo_model::JointLimit {
        lower: -2.8,
        upper: 2.8,
    };
    let nominal: Arc<dyn Kinematics<N>> = Arc::new(Planar(["joint"; N], [limit; N]));
    let mut cfg = ControllerConfig::<N>::new(0.7, 2.0);
    cfg.limit_gain = 0.5;
    let setup = plain_setup(nominal, crate::task::Task { weight: 1.0 });
    let mut servo = Servo::<N, 6>::new(EstimatorKind::Stkf, setup, cfg, SMatrix::zeros(), 0.0);
    let target = SVector::<f64, 6>::from_fn(|i, _| 0.1 * (i as f64 - 2.5));
    let mut n = 0;
    t.time(steps, |_| {
        n += 1;
        let (z, q) = samples[n % SAMPLES];
        let t = n as f64 * 1e-3;
        let input = ServoInput {
            time: t,
            q,
            frame: Some(TipFrame {
                tip: z,
                time: t,
                seq: n as u64,
            }),
            target,
            target_velocity: SVector::zeros(),
        };
        black_box(servo.step(black_box(&input)));
    })
}

/// A planar chain of N unit links, so `model` can be timed at any joint count.
struct Planar<const N: usize>([&'static str; N], [jservo_model::JointLimit; N]);

impl<const N: usize> Kinematics<N> for Planar<N> {
    fn name(&self) -> &'static str {
        "planar"
    }
    fn joint_names(&self) -> &[&'static str; N] {
        &self.0
    }
    fn limits(&self) -> &[jservo_model::JointLimit; N] {
        &self.1
    }
    fn forward(&self, q: &SVector<f64, N>) -> Vector3<f64> {
        let mut a = 0.0;
        let mut p = Vector3::zeros();
        for i in 0..N {
            a += q[i];
            p += Vector3::new(a.cos(), a.sin(), 0.0) / N as f64;
        }
        p
    }
    fn jacobian(&self, q: &SVector<f64, N>) -> SMatrix<f64, 3, N> {
        let mut j = SMatrix::<f64, 3, N>::zeros();
        let mut a = 0.0;
        for i in 0..N {
            a += q[i];
            let (s, c) = a.sin_cos();
            for k in 0..=i {
                j[(0, k)] -= s / N as f64;
                j[(1, k)] += c / N as f64;
            }
        }
        j
    }
}

fn planar<const N: usize>() -> Arc<dyn Kinematics<N>> {
    Arc::new(Planar(["joint"; N], [jservo_model::JointLimit::FREE; N]))
}

/// What `jservo bench step` measured, ns per step.
pub struct StepFigures {
    /// The joints of the estimator figures (the youBot's).
    pub joints: usize,
    /// Steps per timed batch.
    pub steps: u64,
    /// Each estimator at the youBot's 8 joints.
    pub at8: Vec<(&'static str, f64)>,
    /// stkf + the whole command path, far from singularities.
    pub path_ns: f64,
    /// The same without the singularity guard.
    pub path_no_guard_ns: f64,
    /// The same at the singular home pose, where the guard works every step.
    pub path_singular_ns: f64,
    /// The daemon's whole servo step (stkf).
    pub servo_ns: f64,
    /// The dense 27-state stkf with the controller.
    pub dense8: f64,
    /// The structured stkf with the controller (the first of `at8`).
    pub stkf8: f64,
    /// The paper's velocity-form filter, block-structured.
    pub paper_block8: f64,
    /// The same, dense (24 states).
    pub paper_dense8: f64,
    /// The 6×7 pose task's filter with the controller's inverse at 6 rows.
    pub pose_block: f64,
    /// The same, dense (48 states).
    pub pose_dense: f64,
    /// The servo step in the pose task, `Servo<7, 6>`.
    pub pose_servo_ns: f64,
    /// (joints, stkf, dense) at 4, 6, 8, 10 and 16 joints.
    pub scaling: [(usize, f64, f64); 5],
}

/// Times every stage with `t`, telling `progress` the share done and the stage's name.
pub fn measure(t: &mut impl Timer, steps: u64, mut progress: impl FnMut(f64, &str)) -> StepFigures {
    let youbot: Arc<dyn Kinematics<YOUBOT_DOF>> = Arc::new(Youbot::paper());
    // Five estimators, then the dense and velocity-form comparisons, then the scaling runs.
    let stages = EstimatorKind::ALL.len() as f64 + 14.0;
    let mut done = 0.0;
    let mut stage = |what: &str| {
        progress(done / stages, what);
        done += 1.0;
    };
    let mut at8 = Vec::new();
    for kind in EstimatorKind::ALL {
        stage(kind.as_str());
        at8.push((
            kind.as_str(),
            structured::<YOUBOT_DOF>(t, kind, steps, Arc::clone(&youbot)),
        ));
    }
    // Far from singularities (about the comfortable posture), and at the singular home pose,
    // where the guard works every step.
    let posture = SVector::from(Youbot::paper().posture().0);
    stage("command path");
    let path_ns = command_path(t, steps, SingularityBand::default(), &posture);
    stage("command path, no guard");
    let path_no_guard_ns = command_path(t, steps, SingularityBand::OFF, &posture);
    stage("command path, singular");
    let path_singular_ns = command_path(t, steps, SingularityBand::default(), &SVector::zeros());
    stage("servo step");
    let servo_ns = servo_step(t, steps, &posture);
    stage("dense STKF");
    let dense8 = dense::<8, 27>(t, steps);
    let stkf8 = at8[0].1;
    stage("velocity form");
    let (paper_block8, paper_dense8) = velocity_form::<8, 24>(t, steps);
    stage("6×7 pose filter");
    let (pose_block, pose_dense) = pose_filter::<48>(t, steps / 2);
    stage("6×7 pose servo step");
    let pose_servo_ns = pose_servo_step(t, steps);
    stage("4 joints");
    let four = (
        structured::<4>(t, EstimatorKind::Stkf, steps, planar::<4>()),
        dense::<4, 15>(t, steps),
    );
    // 6 and 10: a UR5e compiled for its own joint count, against the same arm in storage for
    // the 10 joints `--robot-model` allows (the fixed-capacity alternative).
    stage("6 joints");
    let six = (
        structured::<6>(t, EstimatorKind::Stkf, steps, planar::<6>()),
        dense::<6, 21>(t, steps),
    );
    stage("10 joints");
    let ten = (
        structured::<10>(t, EstimatorKind::Stkf, steps, planar::<10>()),
        dense::<10, 33>(t, steps / 2),
    );
    stage("16 joints");
    let sixteen = (
        structured::<16>(t, EstimatorKind::Stkf, steps, planar::<16>()),
        dense::<16, 51>(t, steps / 4),
    );
    let scaling = [
        (4, four.0, four.1),
        (6, six.0, six.1),
        (8, stkf8, dense8),
        (10, ten.0, ten.1),
        (16, sixteen.0, sixteen.1),
    ];
    StepFigures {
        joints: YOUBOT_DOF,
        steps,
        at8,
        path_ns,
        path_no_guard_ns,
        path_singular_ns,
        servo_ns,
        dense8,
        stkf8,
        paper_block8,
        paper_dense8,
        pose_block,
        pose_dense,
        pose_servo_ns,
        scaling,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planar_jacobian_matches_differences() {
        let m = Planar::<4>(["j"; 4], [jservo_model::JointLimit::FREE; 4]);
        let q = SVector::<f64, 4>::new(0.3, -0.2, 0.5, 0.1);
        let j = m.jacobian(&q);
        for c in 0..4 {
            let mut qp = q;
            let mut qm = q;
            qp[c] += 1e-6;
            qm[c] -= 1e-6;
            let fd = (m.forward(&qp) - m.forward(&qm)) / 2e-6;
            assert!((fd - j.column(c)).norm() < 1e-8);
        }
    }
}
