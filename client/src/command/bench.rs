//! `jservo bench step`: the cost of one estimator + controller step, next to a dense Kalman
//! filter measured in the same run. A benchmark, not a test: nothing here asserts a time.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use jservo_core::controller::{control, control_with, ControllerConfig};
use jservo_core::estimator::dense::DenseKalman;
use jservo_core::estimator::{
    Anchored, AnchoredConfig, AnchoredVariant, DenseAnchored, Estimator, EstimatorKind,
    EstimatorSetup, KalmanConfig, Observation, Sample, Variant,
};
use jservo_core::servo::{command, Servo, ServoInput, TipFrame};
use jservo_core::singularity::{SingularityBand, SingularityGuard};
use jservo_model::{Kinematics, Youbot, YOUBOT_DOF};
use jservo_wire::outln;

use crate::command::progress::Progress;
use nalgebra::{SMatrix, SVector, Vector3};
use serde_json::json;

use crate::cli::{exit, BenchStepArgs};

/// Distinct observations cycled through while timing (precomputed: no RNG in the timed loop).
const SAMPLES: usize = 1024;
/// Timed batches per case; the median is reported.
const BATCHES: usize = 5;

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

/// Median ns per call of `step(k)` over [`BATCHES`] batches of `steps` calls.
fn time(steps: u64, mut step: impl FnMut(usize)) -> f64 {
    for k in 0..(steps / 10) as usize {
        step(k);
    }
    let mut batches = [0.0; BATCHES];
    for b in &mut batches {
        let start = Instant::now();
        for k in 0..steps as usize {
            step(k);
        }
        *b = start.elapsed().as_nanos() as f64 / steps as f64;
    }
    batches.sort_by(f64::total_cmp);
    batches[BATCHES / 2]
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
    task: jservo_core::task::Task,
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
    kind: EstimatorKind,
    steps: u64,
    nominal: Arc<dyn Kinematics<N>>,
) -> f64 {
    let d = data::<N>();
    let setup = plain_setup(nominal, Default::default());
    let cfg = ControllerConfig::<N>::new(0.7, 5.0);
    let mut est = Estimator::new(kind, &setup, SMatrix::zeros());
    time(steps, |k| {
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
    cfg.speed_damping = jservo_core::defaults::SPEED_DAMPING;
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
fn command_path(steps: u64, band: SingularityBand, q0: &SVector<f64, YOUBOT_DOF>) -> f64 {
    let mut d = data::<YOUBOT_DOF>();
    for s in &mut d.samples {
        s.q += q0;
    }
    let (setup, cfg) = daemon_like(band);
    let mut est = Estimator::new(EstimatorKind::Stkf, &setup, SMatrix::zeros());
    let mut guard = SingularityGuard::default();
    let target = Vector3::new(1.0, 0.75, 0.25);
    time(steps, |k| {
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
fn servo_step(steps: u64, q0: &SVector<f64, YOUBOT_DOF>) -> f64 {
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
    time(steps, |_| {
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
fn dense<const N: usize, const S: usize>(steps: u64) -> f64 {
    let d = data::<N>();
    let cfg = ControllerConfig::<N>::new(0.7, 5.0);
    let mut f = DenseAnchored::<3, N, S>::new(
        AnchoredVariant::Stkf,
        AnchoredConfig::default(),
        SMatrix::zeros(),
    );
    time(steps, |k| {
        let s = sample_at(&d, k);
        black_box(f.update(black_box(&s.tip), black_box(&s.q)));
        let j = f.jacobian();
        let e = error_of(&j, &d, k);
        black_box(control(&cfg, &j, &e, &Vector3::zeros()));
    })
}

/// The paper's velocity-form filter, block-structured and dense (`M = 3N` states), on the same
/// velocity observations: ns per step of each.
fn velocity_form<const N: usize, const M: usize>(steps: u64) -> (f64, f64) {
    let d = data::<N>();
    let cfg = ControllerConfig::<N>::new(0.7, 5.0);
    let mut block = jservo_core::estimator::Kalman::<N>::new(
        Variant::StkfPaper,
        KalmanConfig::default(),
        SMatrix::zeros(),
        1e-3,
    );
    let b = time(steps, |k| {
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
    let dn = time(steps, |k| {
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
fn pose_filter<const S: usize>(steps: u64) -> (f64, f64) {
    const N: usize = 7;
    let samples = pose_samples::<N>();
    let target = SVector::<f64, 6>::from_fn(|i, _| 0.1 * (i as f64 - 2.5));
    let ctl = ControllerConfig::<N>::new(0.7, 5.0);
    let cfg = AnchoredConfig::default();
    let mut block = Anchored::<6, N>::new(AnchoredVariant::Stkf, cfg, SMatrix::zeros());
    let b = time(steps, |k| {
        let (z, q) = &samples[k % SAMPLES];
        black_box(block.update(black_box(z), black_box(q)));
        let e = target - block.position().copied().unwrap_or(*z);
        black_box(control_with(&ctl, block.jacobian(), &e, &SVector::zeros()));
    });
    let mut dense = DenseAnchored::<6, N, S>::new(AnchoredVariant::Stkf, cfg, SMatrix::zeros());
    let d = time(steps, |k| {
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
fn pose_servo_step(steps: u64) -> f64 {
    const N: usize = 7;
    let samples = pose_samples::<N>();
    let limit = jservo_model::JointLimit {
        lower: -2.8,
        upper: 2.8,
    };
    let nominal: Arc<dyn Kinematics<N>> = Arc::new(Planar(["joint"; N], [limit; N]));
    let mut cfg = ControllerConfig::<N>::new(0.7, 2.0);
    cfg.limit_gain = 0.5;
    let setup = plain_setup(nominal, jservo_core::task::Task { weight: 1.0 });
    let mut servo = Servo::<N, 6>::new(EstimatorKind::Stkf, setup, cfg, SMatrix::zeros(), 0.0);
    let target = SVector::<f64, 6>::from_fn(|i, _| 0.1 * (i as f64 - 2.5));
    let mut n = 0;
    time(steps, |_| {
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
struct StepFigures {
    steps: u64,
    /// Each estimator at the youBot's 8 joints.
    at8: Vec<(&'static str, f64)>,
    path_ns: f64,
    path_no_guard_ns: f64,
    path_singular_ns: f64,
    servo_ns: f64,
    dense8: f64,
    stkf8: f64,
    paper_block8: f64,
    paper_dense8: f64,
    pose_block: f64,
    pose_dense: f64,
    pose_servo_ns: f64,
    /// (joints, stkf, dense) at 4, 6, 8, 10 and 16 joints.
    scaling: [(usize, f64, f64); 5],
}

/// Runs `jservo bench step`; returns the exit code.
pub fn step(args: &BenchStepArgs) -> Result<u8> {
    let f = measure_steps(args.steps);
    if args.json {
        outln!("{}", step_json(&f));
    } else {
        print_steps(&f)?;
    }
    Ok(exit::OK)
}

/// Times every stage, with progress on stderr.
fn measure_steps(steps: u64) -> StepFigures {
    let youbot: Arc<dyn Kinematics<YOUBOT_DOF>> = Arc::new(Youbot::paper());
    // Five estimators, then the dense and velocity-form comparisons, then the scaling runs.
    let stages = EstimatorKind::ALL.len() as f64 + 14.0;
    let mut progress = Progress::start("jservo bench step");
    let mut done = 0.0;
    let mut stage = |p: &mut Progress, what: &str| {
        p.tick(Some(done / stages), what);
        done += 1.0;
    };
    let mut at8 = Vec::new();
    for kind in EstimatorKind::ALL {
        stage(&mut progress, kind.as_str());
        at8.push((
            kind.as_str(),
            structured::<YOUBOT_DOF>(kind, steps, Arc::clone(&youbot)),
        ));
    }
    // Far from singularities (about the comfortable posture), and at the singular home pose,
    // where the guard works every step.
    let posture = SVector::from(Youbot::paper().posture().0);
    stage(&mut progress, "command path");
    let path_ns = command_path(steps, SingularityBand::default(), &posture);
    stage(&mut progress, "command path, no guard");
    let path_no_guard_ns = command_path(steps, SingularityBand::OFF, &posture);
    stage(&mut progress, "command path, singular");
    let path_singular_ns = command_path(steps, SingularityBand::default(), &SVector::zeros());
    stage(&mut progress, "servo step");
    let servo_ns = servo_step(steps, &posture);
    stage(&mut progress, "dense STKF");
    let dense8 = dense::<8, 27>(steps);
    let stkf8 = at8[0].1;
    stage(&mut progress, "velocity form");
    let (paper_block8, paper_dense8) = velocity_form::<8, 24>(steps);
    stage(&mut progress, "6×7 pose filter");
    let (pose_block, pose_dense) = pose_filter::<48>(steps / 2);
    stage(&mut progress, "6×7 pose servo step");
    let pose_servo_ns = pose_servo_step(steps);
    stage(&mut progress, "4 joints");
    let four = (
        structured::<4>(EstimatorKind::Stkf, steps, planar::<4>()),
        dense::<4, 15>(steps),
    );
    // 6 and 10: a UR5e compiled for its own joint count, against the same arm in storage for
    // the 10 joints `--robot-model` allows (the fixed-capacity alternative).
    stage(&mut progress, "6 joints");
    let six = (
        structured::<6>(EstimatorKind::Stkf, steps, planar::<6>()),
        dense::<6, 21>(steps),
    );
    stage(&mut progress, "10 joints");
    let ten = (
        structured::<10>(EstimatorKind::Stkf, steps, planar::<10>()),
        dense::<10, 33>(steps / 2),
    );
    stage(&mut progress, "16 joints");
    let sixteen = (
        structured::<16>(EstimatorKind::Stkf, steps, planar::<16>()),
        dense::<16, 51>(steps / 4),
    );
    progress.finish();
    let scaling = [
        (4, four.0, four.1),
        (6, six.0, six.1),
        (8, stkf8, dense8),
        (10, ten.0, ten.1),
        (16, sixteen.0, sixteen.1),
    ];
    StepFigures {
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

/// The figures as the documented JSON object.
fn step_json(f: &StepFigures) -> serde_json::Value {
    let per: serde_json::Map<String, serde_json::Value> = f
        .at8
        .iter()
        .map(|(k, ns)| (k.to_string(), json!(ns)))
        .collect();
    json!({
        "joints": YOUBOT_DOF,
        "steps": f.steps,
        "ns_per_step": per,
        "command_path_ns": f.path_ns,
        "command_path_no_singularity_guard_ns": f.path_no_guard_ns,
        "command_path_at_a_singularity_ns": f.path_singular_ns,
        "servo_step_ns": f.servo_ns,
        "dense_stkf_ns": f.dense8,
        "dense_over_stkf": f.dense8 / f.stkf8,
        "velocity_form": {"block_ns": f.paper_block8, "dense_ns": f.paper_dense8,
                          "dense_over_block": f.paper_dense8 / f.paper_block8},
        "pose_6x7_filter": {"stkf_ns": f.pose_block, "dense_ns": f.pose_dense,
                            "dense_over_stkf": f.pose_dense / f.pose_block},
        "pose_6x7_servo_step_ns": f.pose_servo_ns,
        "scaling": f.scaling.iter().map(|(n, s, d)| json!({
            "joints": n, "stkf_ns": s, "dense_ns": d, "dense_over_stkf": d / s,
        })).collect::<Vec<_>>(),
    })
}

/// The figures for a human.
fn print_steps(f: &StepFigures) -> Result<()> {
    outln!("One step = estimator update + controller (DLS pseudo-inverse, rate limits).");
    outln!(
        "Median of {BATCHES} batches of {} steps; absolute figures vary with the machine.\n",
        f.steps
    );
    outln!("{:<22} {:>10}", "estimator (8 DOF)", "ns/step");
    for (kind, ns) in &f.at8 {
        outln!("{kind:<22} {ns:>10.0}");
    }
    outln!(
        "{:<22} {:>10.0}   (stkf + the whole command path: position limits, posture and limit \
         avoidance in the null space, singularity guard; {:.0} without the guard, {:.0} at the \
         singular home pose where the guard works every step)",
        "stkf + command path",
        f.path_ns,
        f.path_no_guard_ns,
        f.path_singular_ns
    );
    outln!(
        "{:<22} {:>10.0}   (the daemon's servo step: the above on a frame paired with the joints \
         at its capture time, plus the stamp-delay estimator)",
        "servo step (stkf)",
        f.servo_ns
    );
    outln!(
        "{:<22} {:>10.0}   ({:.1}x the stkf, which stores one row's covariance for every row)",
        "dense 27-state stkf",
        f.dense8,
        f.dense8 / f.stkf8
    );
    outln!(
        "{:<22} {:>10.0}   (the paper's velocity form: block {:.0} ns, dense {:.1}x)",
        "dense 24-state paper",
        f.paper_dense8,
        f.paper_block8,
        f.paper_dense8 / f.paper_block8
    );
    outln!(
        "{:<22} {:>10.0}   (the 6×7 pose task's filter, Anchored<6, 7>, + the controller's \
         inverse at 6 rows; the dense 48-state form: {:.0} ns, {:.1}x)",
        "stkf 6×7 pose filter",
        f.pose_block,
        f.pose_dense,
        f.pose_dense / f.pose_block
    );
    outln!(
        "{:<22} {:>10.0}   (the servo step in the pose task, Servo<7, 6>: the above on a frame \
         paired with the joints at its capture time, the orientation error through the chart, \
         limit avoidance, the stamp-delay estimator)",
        "pose servo step (stkf)",
        f.pose_servo_ns
    );
    outln!(
        "\n{:<8} {:>12} {:>12} {:>8}",
        "joints",
        "stkf ns",
        "dense ns",
        "ratio"
    );
    for (n, s, d) in f.scaling {
        outln!("{n:<8} {s:>12.0} {d:>12.0} {:>8.1}", d / s);
    }
    Ok(())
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
