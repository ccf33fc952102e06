//! The 6-D pose task through the product's servo (`Servo<N, 6>`): the tip's pose measured in
//! a sensor frame (position, and orientation charted from the first frame's), each frame
//! paired with the joints at its capture, the estimator learning the 6×n Jacobian of those
//! coordinates, and the controller's limited, damped inverse at 6 rows, on the UR5e and the
//! Panda simulated at their exact kinematics. What it shows is that the method carries over
//! to the pose and to an uncalibrated sensor, for every estimator that learns.

use std::path::Path;
use std::sync::Arc;

use jservo_core::controller::ControllerConfig;
use jservo_core::estimator::{AnchoredConfig, EstimatorKind, EstimatorSetup, KalmanConfig};
use jservo_core::servo::{Servo, ServoInput, TipFrame};
use jservo_core::task::Task;
use jservo_model::chain::ChainModel;
use jservo_model::so3::{self, Chart};
use jservo_model::Kinematics;
use jservo_tests::{num, robot_file as robot_path};
use nalgebra::{SVector, UnitQuaternion, Vector3};

fn model<const N: usize>(file: &str, tip: &str) -> Arc<ChainModel<N>> {
    let chain = jservo_urdf::chain_from_file(Path::new(&robot_path(file)), None, tip).unwrap();
    Arc::new(ChainModel::new(chain, file).unwrap())
}

struct Outcome {
    position_error: f64,
    orientation_error: f64,
}

/// The sensor: turned `yaw_deg` about z, with Gaussian noise of `sigma_m` on the position
/// and `sigma_rad` on the orientation (a rotation vector per frame).
struct Sensor {
    yaw_deg: f64,
    sigma_m: f64,
    sigma_rad: f64,
}

const IDEAL: Sensor = Sensor {
    yaw_deg: 0.0,
    sigma_m: 0.0,
    sigma_rad: 0.0,
};

/// An ideal sensor turned 90° about z.
const TURNED: Sensor = Sensor {
    yaw_deg: 90.0,
    ..IDEAL
};

/// The Panda bent, away from its singularities.
const PANDA_BENT: [f64; 7] = [0.0, -0.3, 0.0, -2.0, 0.0, 1.9, 0.8];

/// Roughly Gaussian, unit variance (the sum of 12 uniforms), the same in every run.
fn gauss(state: &mut u64) -> f64 {
    (0..12)
        .map(|_| {
            *state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (*state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        })
        .sum()
}

/// Regulates the tip's pose from `q0` to 5 cm and 0.3 rad away, seen by `sensor`, for
/// `seconds` at 1 kHz (after 1 s of joint excitation for a learning estimator), through the
/// product's servo; the errors at the end are the true ones, in the sensor's frame. The
/// orientation rows are weighted by `σ_m / σ_rad` metres per radian (0.1 without noise), so
/// that both kinds of row have the same noise, as the anchored filters assume.
fn regulate<const N: usize>(
    robot: &Arc<ChainModel<N>>,
    q0: [f64; N],
    est: EstimatorKind,
    sensor: &Sensor,
    seconds: f64,
) -> Outcome {
    let dt = 1e-3;
    let yaw_deg = sensor.yaw_deg;
    let task = Task {
        weight: if sensor.sigma_rad > 0.0 {
            sensor.sigma_m / sensor.sigma_rad
        } else {
            0.1
        },
    };
    let frame = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
    let truth = |q: &SVector<f64, N>| {
        (
            frame * robot.forward(q),
            frame * robot.orientation(q).unwrap(),
        )
    };
    let mut rng = 99u64;
    let mut measure = |q: &SVector<f64, N>| {
        let (p, r) = truth(q);
        let dp = Vector3::from_fn(|_, _| sensor.sigma_m * gauss(&mut rng));
        let dr = Vector3::from_fn(|_, _| sensor.sigma_rad * gauss(&mut rng));
        (p + dp, so3::exp(&dr) * r)
    };
    let mut q = SVector::<f64, N>::from(q0);
    let (p0, r0) = truth(&q);
    let first = measure(&q);
    let chart = Chart::new(first.1);
    let coords = |p: &Vector3<f64>, r: &UnitQuaternion<f64>| task.coords::<6>(p, &chart.coords(r));
    let target_p = p0 + Vector3::new(0.05, 0.05, -0.05);
    let target_r = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3) * r0;
    let target = coords(&target_p, &target_r);
    let mut cfg = ControllerConfig::<N>::new(1.0, 2.0);
    cfg.limit_rates(&robot.velocity_limits());
    let nominal: Arc<dyn Kinematics<N>> = robot.clone();
    let setup = EstimatorSetup {
        anchored: AnchoredConfig {
            sigma: sensor.sigma_m.max(1e-5),
            adapt_sigma: false,
            ..AnchoredConfig::default()
        },
        kalman: KalmanConfig::default(),
        broyden_gain: 0.5,
        nominal: nominal.clone(),
        ts: dt,
        task,
    };
    let z0 = coords(&first.0, &first.1);
    let j0 = task.jacobian(nominal.as_ref(), &q, &z0).unwrap();
    let mut servo = Servo::<N, 6>::new(est, setup, cfg, j0, 0.0);
    let excite_steps = if est == EstimatorKind::Model { 0 } else { 1000 };
    let steps = excite_steps + (seconds / dt) as usize;
    for k in 0..steps {
        let (p, r) = measure(&q);
        let t = k as f64 * dt;
        let out = servo.step(&ServoInput {
            time: t,
            q,
            frame: Some(TipFrame {
                tip: coords(&p, &r),
                time: t,
                seq: k as u64 + 1,
            }),
            target,
            target_velocity: SVector::zeros(),
        });
        let omega = if k < excite_steps {
            // Whole sine periods on every joint, back to the start.
            SVector::<f64, N>::from_fn(|i, _| {
                let f = 1.0 + i as f64 * 0.37;
                0.3 * (2.0 * std::f64::consts::PI * f * t).sin()
            })
        } else {
            out.control.omega
        };
        q += omega * dt;
    }
    let (p, r) = truth(&q);
    let o = Outcome {
        position_error: (target_p - p).norm(),
        orientation_error: so3::error(&target_r, &r).norm(),
    };
    eprintln!(
        "{} {est}, sensor yaw {yaw_deg}°, noise {} m / {} rad: {:.2e} m, {:.2e} rad after \
         {seconds} s",
        robot.name(),
        sensor.sigma_m,
        sensor.sigma_rad,
        o.position_error,
        o.orientation_error
    );
    o
}

#[test]
fn the_panda_and_the_ur5e_reach_a_pose_with_stkf_and_with_the_model() {
    let panda = model::<7>("panda.urdf", "panda_link8");
    let ur5e = model::<6>("ur5e.urdf", "tool0");
    let panda_q0 = PANDA_BENT;
    let ur5e_q0 = [0.0, -1.2, 1.4, -1.8, -1.57, 0.3];
    for est in [EstimatorKind::Stkf, EstimatorKind::Model] {
        let a = regulate(&panda, panda_q0, est, &IDEAL, 15.0);
        let b = regulate(&ur5e, ur5e_q0, est, &IDEAL, 15.0);
        for (name, o) in [("panda", a), ("ur5e", b)] {
            assert!(
                o.position_error <= 1e-4 && o.orientation_error <= 1e-3,
                "{name} {est}: {} m, {} rad",
                o.position_error,
                o.orientation_error
            );
        }
    }
}

#[test]
fn through_a_sensor_turned_90_degrees_stkf_still_reaches_the_pose_and_the_model_does_not() {
    let panda = model::<7>("panda.urdf", "panda_link8");
    let q0 = PANDA_BENT;
    let turned = TURNED;
    let learnt = regulate(&panda, q0, EstimatorKind::Stkf, &turned, 15.0);
    assert!(
        learnt.position_error <= 1e-4 && learnt.orientation_error <= 1e-3,
        "stkf: {} m, {} rad",
        learnt.position_error,
        learnt.orientation_error
    );
    let model = regulate(&panda, q0, EstimatorKind::Model, &turned, 15.0);
    assert!(
        model.position_error > 1e-2 || model.orientation_error > 1e-1,
        "model: {} m, {} rad",
        model.position_error,
        model.orientation_error
    );
}

/// A sensor with 0.1 mm and 1 mrad of noise per frame, turned 90°: the learning filter still
/// gets the tip's pose within 0.1 mm and 1 mrad.
#[test]
fn through_a_noisy_turned_sensor_stkf_reaches_the_pose() {
    let panda = model::<7>("panda.urdf", "panda_link8");
    let q0 = PANDA_BENT;
    let noisy = Sensor {
        yaw_deg: 90.0,
        sigma_m: 1e-4,
        sigma_rad: 1e-3,
    };
    let o = regulate(&panda, q0, EstimatorKind::Stkf, &noisy, 15.0);
    assert!(
        o.position_error <= 1e-4 && o.orientation_error <= 1e-3,
        "stkf: {} m, {} rad",
        o.position_error,
        o.orientation_error
    );
}

/// Every learning estimator learns the 6×7 Jacobian through a sensor turned 90° (the paper's
/// filter and Broyden's update on velocity pairs, the conventional filter anchored like the
/// default one) and brings the Panda's tip to the pose: `kf` and `stkf-paper` within the
/// issue's 1e-4 m and 1e-3 rad; Broyden's rank-one update only within 1 mm and 10 mrad
/// (measured 2.5e-4 m and 7.3e-3 rad after 15 s, from 87 mm and 0.3 rad: it converges, more
/// slowly, as it does in the position task).
#[test]
fn every_learning_estimator_reaches_the_pose_through_a_turned_sensor() {
    let panda = model::<7>("panda.urdf", "panda_link8");
    let q0 = PANDA_BENT;
    let turned = TURNED;
    for est in [
        EstimatorKind::Kf,
        EstimatorKind::StkfPaper,
        EstimatorKind::Broyden,
    ] {
        let o = regulate(&panda, q0, est, &turned, 15.0);
        let (m, rad) = if est == EstimatorKind::Broyden {
            (1e-3, 1e-2)
        } else {
            (1e-4, 1e-3)
        };
        assert!(
            o.position_error <= m && o.orientation_error <= rad,
            "{est}: {} m, {} rad",
            o.position_error,
            o.orientation_error
        );
    }
}

/// The product's whole offline loop in the pose task, as a user runs it (the `jservo sim`
/// process: the supervisor charting the simulated sensor's orientations, the plant with its
/// drives): the UR5e and the Panda regulate to the default pose (5 cm and 0.3 rad from the
/// start) with `stkf` and with the exact model; through a camera turned 90° only `stkf`
/// does. The starts are bent (the UR5e's default, all zeros, is stretched out: singular for
/// the pose, where `jservo sim` warns).
#[test]
fn jservo_sim_regulates_the_pose_of_the_ur5e_and_the_panda() {
    for (file, tip, start) in [
        ("ur5e.urdf", "tool0", "0,-1.2,1.4,-1.8,-1.57,0.3"),
        ("panda.urdf", "panda_link8", "0,-0.3,0,-2,0,1.9,0.8"),
    ] {
        let model = robot_path(file);
        let base = [
            "--robot-model",
            &model,
            "--tip-link",
            tip,
            "--task",
            "pose",
            "--start",
            start,
        ];
        for (est, yaw) in [("stkf", "0"), ("model", "0"), ("stkf", "90")] {
            let args = [&base[..], &["--estimator", est, "--sensor-yaw-deg", yaw]].concat();
            let d = jservo_tests::sim_json(&args);
            assert_eq!(d["task"], "pose", "{d}");
            assert!(
                num(&d, "error_m") <= 1e-4 && num(&d, "orientation_error_rad") <= 1e-3,
                "{file} {est} yaw {yaw}: {d}"
            );
        }
        let d = jservo_tests::sim_json(
            &[
                &base[..],
                &["--estimator", "model", "--sensor-yaw-deg", "90"],
            ]
            .concat(),
        );
        assert!(
            num(&d, "error_m") > 1e-2 || num(&d, "orientation_error_rad") > 1e-1,
            "{file} model through a turned camera: {d}"
        );
    }
}

/// An explicit target orientation (`--target-rpy`) is reached; the position task has no
/// orientation error to report.
#[test]
fn jservo_sim_reaches_a_given_orientation() {
    let model = robot_path("panda.urdf");
    let base = ["--robot-model", &model, "--tip-link", "panda_link8"];
    // The Panda's default start has its flange pointing down (roll π about x): turned 0.2 rad
    // about z from there.
    let d = jservo_tests::sim_json(
        &[
            &base[..],
            &["--task", "pose", "--target-rpy", "3.14159,0,0.2"],
        ]
        .concat(),
    );
    assert!(
        num(&d, "error_m") <= 1e-4 && num(&d, "orientation_error_rad") <= 1e-3,
        "{d}"
    );
    let d = jservo_tests::sim_json(&base);
    assert_eq!(d["task"], "position", "{d}");
    assert!(d["orientation_error_rad"].is_null(), "{d}");
}

/// What the pose task cannot do is refused with a usage error (exit 2) naming the fix: a
/// robot without orientations (the built-in youBot, offline and live), an orientation target
/// for the position task, a weight out of range.
#[test]
fn the_pose_task_refuses_what_it_cannot_do() {
    let model = robot_path("panda.urdf");
    let cases: [(&str, Vec<&str>, &str); 4] = [
        ("jservo", vec!["sim", "--task", "pose"], "--robot-model"),
        (
            "jservo",
            vec![
                "sim",
                "--robot-model",
                &model,
                "--tip-link",
                "panda_link8",
                "--target-rpy",
                "0,0,0",
            ],
            "--task pose",
        ),
        (
            "jservo",
            vec![
                "sim",
                "--robot-model",
                &model,
                "--tip-link",
                "panda_link8",
                "--task",
                "pose",
                "--pose-weight",
                "20",
            ],
            "pose weight",
        ),
        ("jservod", vec!["--task", "pose"], "--robot-model"),
    ];
    for (bin, args, says) in cases {
        jservo_tests::assert_refused(bin, &args, says);
    }
}

/// The pose task live: `jservo up --task pose` runs the real daemon and plant processes for
/// the Panda over shared memory; the status reports the task and both orientations; `goto
/// --rpy --wait` turns and moves the tip there (waiting on the status, not on time); a
/// quaternion that is not a unit one is a usage error; both loops allocate nothing per step.
#[test]
fn the_pose_task_runs_live_on_the_panda() {
    use jservo_tests::{code, stderr, stdout, Live};
    let model = robot_path("panda.urdf");
    let live = Live::new("pose");
    let recording = live.dir.join("pose.mcap").to_str().unwrap().to_owned();
    let with = |args: &[&str]| live.jservo(args);
    live.up(&[
        "--record",
        &recording,
        "--robot-model",
        &model,
        "--tip-link",
        "panda_link8",
        "--task",
        "pose",
        "--start",
        "0,-0.3,0,-2,0,1.9,0.8",
        "--kp",
        "2",
    ]);
    let status = || live.status();
    jservo_tests::wait_until("the first frame's orientation in the status", || {
        !status()["tip_orientation"].is_null()
    });
    let st = status();
    assert_eq!(st["task"], "pose", "{st}");
    // Held where the first frame found the tip, turned as it was.
    assert_eq!(st["tip_orientation"], st["target_orientation"], "{st}");
    // 4 cm and about 0.2 rad from the start (tip at [0.484, 0, 0.604], rpy
    // [-2.997, -0.139, -0.810]).
    let o = with(&[
        "goto",
        "0.52",
        "0.03",
        "0.58",
        "--rpy=-2.8,-0.1,-0.8",
        "--wait",
        "--tolerance",
        "0.001",
        "--turn-tolerance",
        "0.005",
        "--timeout",
        "60",
    ]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(
        stdout(&o).contains("arrived") && stdout(&o).contains("turn"),
        "{}",
        stdout(&o)
    );
    let st = status();
    let angle = st["orientation_error_rad"].as_f64().unwrap();
    assert!(angle < 0.01, "{st}");
    let o = with(&["goto", "0.52", "0.03", "0.58", "--quat", "0,0,0,2"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    // A circle with the orientation swinging ±0.3 rad about z once per loop: once the target
    // has turned 0.2 rad from where it started, the tip has turned with it (the swing's rate
    // fed forward; without it the lag would be ~0.07 rad there).
    let start = st["target_orientation"].clone();
    let o = with(&[
        "track",
        "circle",
        "--center",
        "0.52,0.03,0.58",
        "--radius",
        "0.03",
        "--period",
        "10",
        "--kp",
        "2",
        "--swing-rad",
        "0.3",
    ]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("swings"), "{}", stdout(&o));
    let quat = |v: &serde_json::Value| {
        let q: Vec<f64> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]))
    };
    let base = quat(&start);
    let mut turned = serde_json::Value::Null;
    jservo_tests::wait_until("the swing to turn the target 0.2 rad", || {
        turned = status();
        turned["target_orientation"].is_array()
            && quat(&turned["target_orientation"]).angle_to(&base) > 0.2
    });
    let lag = turned["orientation_error_rad"].as_f64().unwrap();
    eprintln!("live swing: the tip {lag:.2e} rad from the target turned 0.2 rad");
    assert!(lag < 0.03, "{turned}");
    let summary = live.down();
    assert!(summary.contains("final turn error"), "{summary}");
    live.assert_no_allocations(&summary);
    // Its recording replays bit for bit on the rebuilt 7-joint, 6-row loop (turns, swing and
    // all), and plots.
    let v = jservo_tests::replay(&recording, &[]);
    let replayed = v["steps"].as_u64().unwrap_or_default();
    assert!(replayed > 2000, "{v}");
    assert_eq!(v["bit_exact_steps"].as_u64(), Some(replayed), "{v}");
    let plots = live.dir.join("plots");
    let o = jservo_tests::run(
        "jservo",
        &["plot", &recording, "--out", plots.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(plots.join("jacobian.png").exists(), "{}", stdout(&o));
}

/// Tracking in the pose task (`jservo sim --scenario tracking` on another robot: a 5 cm circle
/// in 10 s): with the target orientation swinging ±0.3 rad about the sensor's z axis once per
/// loop, the Panda follows both with `stkf` and with the exact model (steady RMS under 1 mm
/// and 1 mrad, through a turned camera for `stkf`); without feed-forward the swing leaves the
/// lag `A ω / Kp` (0.3 · 0.63 / 1.75 ≈ 0.1 rad at its peak), which shows the orientation
/// really moved.
#[test]
fn jservo_sim_tracks_a_circle_with_a_swinging_orientation() {
    let model = robot_path("panda.urdf");
    let base = [
        "--robot-model",
        &model,
        "--tip-link",
        "panda_link8",
        "--start",
        "0,-0.3,0,-2,0,1.9,0.8",
        "--task",
        "pose",
        "--scenario",
        "tracking",
        "--swing-rad",
        "0.3",
    ];
    for (est, yaw) in [("stkf", "0"), ("model", "0"), ("stkf", "90")] {
        let d = jservo_tests::sim_json(
            &[&base[..], &["--estimator", est, "--sensor-yaw-deg", yaw]].concat(),
        );
        assert!(
            num(&d, "steady_rms_error_m") < 1e-3 && num(&d, "steady_rms_orientation_rad") < 1e-3,
            "{est} yaw {yaw}: {d}"
        );
    }
    let lagging = jservo_tests::sim_json(&[&base[..], &["--feedforward", "off"]].concat());
    assert!(
        num(&lagging, "steady_rms_orientation_rad") > 0.03,
        "{lagging}"
    );
    // The swing needs the pose task and a path.
    jservo_tests::assert_refused(
        "jservo",
        &[
            "sim",
            "--robot-model",
            &model,
            "--tip-link",
            "panda_link8",
            "--swing-rad",
            "0.3",
        ],
        "--task pose",
    );
}

/// A youBot start with its tip on the paper's path where it begins (`[0, 0.5, 0.177]`, the
/// base 0.51 m behind it) and the gripper pitched 47° below the horizontal: there the 5-DOF
/// arm on its planar base can turn the tip about every axis (pointing straight down, no joint
/// turns it about the arm's horizontal), and its shoulder and elbow keep the leverage to follow
/// the path's 0.31 m/s up and down within their 1.57 rad/s (a start with the arm folded or
/// the tool level saturates them: 2–5 cm off for the exact model).
const YOUBOT_ON_PATH: &str = "-0.5093,0.5,0,0,0.5903,1.1179,0.6918,0";

/// The paper's tracking path in the pose task (issue 11): the youBot from its URDF follows
/// eq. 26 (two loops of 0.5 m in 10 s, the tip going up and down 0.25 m) while holding its
/// orientation, or while it swings ±0.3 rad about the vertical once per loop. The exact model
/// stays within 3 mm and 5 mrad RMS; `stkf` learns the 6×8 Jacobian on the way and follows
/// within 2 cm and 0.1 rad (its figures, and how they fail with sensor noise, are in
/// docs/results.md).
#[test]
fn jservo_sim_follows_the_papers_path_in_the_pose_task() {
    let model = robot_path("youbot.urdf");
    let start = format!("--start={YOUBOT_ON_PATH}");
    let base = [
        "--robot-model",
        &model,
        "--tip-link",
        "tip_link",
        &start,
        "--task",
        "pose",
        "--scenario",
        "tracking",
        "--path",
        "paper",
    ];
    for swing in [&[][..], &["--swing-rad", "0.3"]] {
        for (est, metres, radians) in [("model", 3e-3, 5e-3), ("stkf", 2e-2, 0.1)] {
            let d = jservo_tests::sim_json(&[&base[..], swing, &["--estimator", est]].concat());
            assert!(
                num(&d, "steady_rms_error_m") < metres
                    && num(&d, "steady_rms_orientation_rad") < radians,
                "{est} {swing:?}: {d}"
            );
        }
    }
    // The path really goes round: the tip's start is on it, and without feed-forward the
    // exact model lags a path this fast by centimetres.
    let lagging = jservo_tests::sim_json(
        &[&base[..], &["--estimator", "model", "--feedforward", "off"]].concat(),
    );
    assert!(num(&lagging, "steady_rms_error_m") > 0.05, "{lagging}");
    // --path belongs to the tracking, and the built-in youBot follows the paper's only.
    for (args, says) in [
        (
            vec![
                "sim",
                "--robot-model",
                &model,
                "--tip-link",
                "tip_link",
                "--path",
                "paper",
            ],
            "--scenario tracking",
        ),
        (
            vec!["sim", "--scenario", "tracking", "--path", "circle"],
            "--robot-model",
        ),
    ] {
        jservo_tests::assert_refused("jservo", &args, says);
    }
}

/// The same path live: `jservo up` with the youBot's URDF in the pose task (the real daemon and
/// plant over shared memory), then `jservo track paper`: once the path has run 5 s the exact
/// model has kept the tip on it (steady RMS from 3 s) and turned as the target is. The bound is
/// loose (2 cm against the ~1 mm measured by hand) for the VM's stalls, during which the
/// plant's watchdog stops a robot going 0.6 m/s; a lost track is tens of centimetres off.
#[test]
fn the_papers_path_runs_live_in_the_pose_task() {
    use jservo_tests::{code, stderr, stdout, Live};
    let model = robot_path("youbot.urdf");
    let live = Live::new("posepath");
    live.up(&[
        "--robot-model",
        &model,
        "--tip-link",
        "tip_link",
        "--task",
        "pose",
        "--estimator",
        "model",
        &format!("--start={YOUBOT_ON_PATH}"),
    ]);
    jservo_tests::wait_until("the first frame's orientation in the status", || {
        !live.status()["tip_orientation"].is_null()
    });
    let o = live.jservo(&["track", "paper", "--swing-rad", "0.3"]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    let mut st = serde_json::Value::Null;
    jservo_tests::wait_until("the paper's path to run 5 s", || {
        st = live.status();
        st["goal"] == "paper" && st["goal_age_s"].as_f64().unwrap_or(0.0) > 5.0
    });
    live.down();
    let rms = num(&st, "steady_rms_error_m");
    eprintln!("live paper path, pose task: steady RMS {rms:.2e} m, {st}");
    assert!(rms < 0.02, "{st}");
    assert!(num(&st, "orientation_error_rad") < 0.05, "{st}");
}
