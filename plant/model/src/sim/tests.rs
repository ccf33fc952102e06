//! The simulated plant: drives, clamps, the camera's rate, latency, noise and dropouts, on its own clock.

use super::*;
use crate::kinematics::{YoubotQ, YOUBOT_DOF, YOUBOT_VELOCITY_LIMITS};

fn plant(options: PlantOptions) -> SimPlant<YOUBOT_DOF> {
    SimPlant::new(Box::new(options.model.build()), YoubotQ::zeros(), &options).unwrap()
}

fn rate(joint: usize, w: f64) -> YoubotQ {
    let mut v = YoubotQ::zeros();
    v[joint] = w;
    v
}

#[test]
fn integrates_rates_and_reports_what_the_encoders_saw() {
    // 0.1 m/s within one 0.1 s step: inside the base's 1.5 m/s² acceleration limit.
    let mut p = plant(PlantOptions::default());
    let a = p.apply(&rate(0, 0.1), 0.1);
    assert!((a.executed[0] - 0.1).abs() < 1e-12);
    assert!((p.q()[0] - 0.01).abs() < 1e-12);
    assert_eq!((a.clamped_joints, a.limited_joints), (0, 0));
    // Driven into q2's upper stop: clamped there, and the executed rate says so.
    let mut p = plant(PlantOptions::default());
    let mut steps = 0;
    while p.clamps() == 0 {
        p.apply(&rate(4, 1.0), 0.01);
        steps += 1;
        assert!(steps < 1000);
    }
    assert!((p.q()[4] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    let a = p.apply(&rate(4, 1.0), 0.01);
    assert_eq!(a.clamped_joints, 1);
    assert!(a.executed[4].abs() < 1e-9, "nothing moved at the stop");
}

#[test]
fn drives_respect_speed_and_acceleration_limits() {
    let mut p = plant(PlantOptions::default());
    let acc = p.kinematics().acceleration_limits()[3];
    // A step command far above the speed limit: the joint ramps at its acceleration limit.
    let a = p.apply(&rate(3, 100.0), 0.01);
    assert_eq!(a.limited_joints, 1);
    assert!((p.qd()[3] - acc * 0.01).abs() < 1e-12, "{}", p.qd()[3]);
    for _ in 0..100 {
        p.apply(&rate(3, 100.0), 0.01);
    }
    assert!((p.qd()[3] - YOUBOT_VELOCITY_LIMITS[3]).abs() < 1e-12);
    assert_eq!(p.limited(), 101);
}

#[test]
fn a_lagging_drive_follows_its_command_with_the_time_constant() {
    let tau = 0.02;
    let mut p = plant(PlantOptions {
        actuator_tau_s: tau,
        ..PlantOptions::default()
    });
    // 0.05 rad/s on an arm joint: the lag's initial 2.5 rad/s² stays under its 6 rad/s².
    for _ in 0..20 {
        let a = p.apply(&rate(3, 0.05), 0.001);
        assert_eq!(a.limited_joints, 0);
    }
    let expected = 0.05 * (1.0 - (-0.02f64 / tau).exp());
    assert!(
        (p.qd()[3] - expected).abs() < 1e-9,
        "{} vs {expected}",
        p.qd()[3]
    );
    p.halt();
    assert_eq!(*p.qd(), YoubotQ::zeros());
}

#[test]
fn non_finite_rates_are_not_integrated() {
    let mut p = plant(PlantOptions::default());
    let mut w = YoubotQ::zeros();
    w[1] = f64::NAN;
    w[2] = f64::INFINITY;
    let a = p.apply(&w, 0.001);
    assert_eq!(a.executed, YoubotQ::zeros());
    assert_eq!(*p.q(), YoubotQ::zeros());
}

#[test]
fn sensor_frame_rotates_and_shifts() {
    let p = plant(PlantOptions {
        sensor_yaw_deg: 90.0,
        sensor_offset: [1.0, 2.0, 3.0],
        ..PlantOptions::default()
    });
    let tip = p.true_tip();
    assert!(
        (tip - Vector3::new(1.0, 2.143, 3.648)).norm() < 1e-12,
        "{tip}"
    );
    let back = p.sensor().to_world(&tip);
    assert!((back - Vector3::new(0.143, 0.0, 0.648)).norm() < 1e-12);
    // The sensor-frame Jacobian maps base-x motion onto sensor +y.
    let j = p.true_jacobian();
    assert!((j.column(0) - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
}

#[test]
fn every_step_sensor_without_latency_is_the_ideal_sensor() {
    let mut p = plant(PlantOptions::default());
    let f = p.frame();
    assert_eq!((f.seq, f.time), (1, 0.0));
    assert_eq!(f.tip, p.true_tip());
    for k in 1..=5 {
        p.apply(&rate(0, 1.0), 0.001);
        let f = p.frame();
        assert_eq!(f.seq, k + 1);
        assert!((f.time - k as f64 * 0.001).abs() < 1e-12);
        assert_eq!(f.tip, p.true_tip());
    }
}

#[test]
fn delay_steps_hold_frames_back_by_whole_steps() {
    let mut p = plant(PlantOptions {
        delay_steps: 2,
        ..PlantOptions::default()
    });
    assert_eq!(p.frame().seq, 0, "nothing delivered yet");
    let mut truth = vec![p.true_tip()];
    p.apply(&rate(0, 1.0), 0.01);
    truth.push(p.true_tip());
    assert_eq!(p.frame().seq, 0);
    p.apply(&rate(0, 1.0), 0.01);
    truth.push(p.true_tip());
    // Two steps in, the first frame (the start) arrives; then one a step, two steps old.
    assert_eq!(p.frame().seq, 1);
    assert_eq!(p.frame().tip, truth[0]);
    p.apply(&rate(0, 1.0), 0.01);
    assert_eq!(p.frame().seq, 2);
    assert_eq!(p.frame().tip, truth[1]);
    assert!((p.frame().time - 0.01).abs() < 1e-12);
    assert!(p.true_tip().x > truth[1].x, "the robot has moved on");
}

#[test]
fn a_camera_has_a_frame_rate_a_latency_and_stamps_the_capture_time() {
    let mut p = plant(PlantOptions {
        sensor_rate_hz: 100.0,
        sensor_latency_s: 0.02,
        ..PlantOptions::default()
    });
    assert_eq!(p.frame().seq, 0, "the first frame is still on its way");
    let mut seen = Vec::new();
    let mut truth = vec![(0.0, p.true_tip())];
    for _ in 0..100 {
        p.apply(&rate(0, 0.5), 0.001);
        truth.push((p.time(), p.true_tip()));
        let f = p.frame();
        if f.seq != 0 && seen.last() != Some(&f.seq) {
            seen.push(f.seq);
            // Delivered 20 ms after capture, captured every 10 ms.
            assert!(
                (p.time() - f.time - 0.02).abs() < 1.5e-3,
                "{} {}",
                p.time(),
                f.time
            );
            assert!((f.time * 100.0 - (f.seq - 1) as f64).abs() < 1e-6, "{f:?}");
            // The tip as it was when captured.
            let (_, then) = truth
                .iter()
                .find(|(t, _)| (t - f.time).abs() < 1e-9)
                .expect("captured at a step");
            assert_eq!(f.tip, *then, "{f:?}");
        }
    }
    assert_eq!(seen, (1..=9).collect::<Vec<u64>>());
}

#[test]
fn jitter_delays_frames_but_keeps_their_order() {
    let mut p = plant(PlantOptions {
        sensor_latency_s: 0.005,
        sensor_jitter_s: 0.01,
        seed: 3,
        ..PlantOptions::default()
    });
    let mut last = (0, -1.0);
    let mut lateness = Vec::new();
    for _ in 0..2000 {
        p.apply(&YoubotQ::zeros(), 0.001);
        let f = p.frame();
        if f.seq != last.0 {
            assert!(f.seq > last.0 && f.time > last.1, "in order");
            lateness.push(p.time() - f.time);
            last = (f.seq, f.time);
        }
    }
    let max = lateness.iter().copied().fold(0.0, f64::max);
    let min = lateness.iter().copied().fold(1.0, f64::min);
    assert!(min >= 0.005 - 1e-9 && max <= 0.015 + 1e-3, "{min} {max}");
    assert!(max - min > 0.005, "jitter shows: {min} {max}");
}

#[test]
fn dropouts_and_outliers_happen_at_their_rate() {
    let mut p = plant(PlantOptions {
        dropout_prob: 0.1,
        outlier_prob: 0.05,
        seed: 11,
        ..PlantOptions::default()
    });
    let mut big = 0;
    let mut last_seq = p.frame().seq;
    let mut gaps = 0;
    for _ in 0..10_000 {
        p.apply(&YoubotQ::zeros(), 0.001);
        let f = p.frame();
        if f.seq != last_seq {
            gaps += f.seq - last_seq - 1;
            last_seq = f.seq;
            let off = (f.tip - p.true_tip()).norm();
            if off > 0.0 {
                assert!((OUTLIER_M..2.0 * OUTLIER_M).contains(&off), "{off}");
                big += 1;
            }
        }
    }
    let c = p.sensor_counts();
    assert_eq!(c.captured, 10_001);
    assert!((900..1100).contains(&c.dropped), "{c:?}");
    assert_eq!(gaps, c.dropped, "a dropped frame is a gap in the sequence");
    assert!((400..600).contains(&c.outliers), "{c:?}");
    // Outliers among the dropped frames are not seen.
    assert!(big <= c.outliers && big > 350, "{big} {c:?}");
}

#[test]
fn encoders_are_noisy_the_state_is_not() {
    let mut p = plant(PlantOptions {
        encoder_noise_rad: 1e-3,
        ..PlantOptions::default()
    });
    p.apply(&YoubotQ::zeros(), 0.001);
    assert_eq!(*p.q(), YoubotQ::zeros());
    let e = p.encoders();
    assert!(e.norm() > 0.0 && e.amax() < 0.01, "{e}");
}

#[test]
fn same_seed_same_noise() {
    let opts = PlantOptions {
        noise_m: 1e-3,
        seed: 42,
        ..PlantOptions::default()
    };
    let mut a = plant(opts.clone());
    let mut b = plant(opts);
    for _ in 0..10 {
        a.apply(&YoubotQ::zeros(), 0.001);
        b.apply(&YoubotQ::zeros(), 0.001);
        assert_eq!(a.frame(), b.frame());
    }
}

#[test]
fn bad_options_are_refused() {
    let d = PlantOptions::default;
    for bad in [
        PlantOptions {
            noise_m: -1.0,
            ..d()
        },
        PlantOptions {
            noise_m: f64::NAN,
            ..d()
        },
        PlantOptions {
            sensor_yaw_deg: f64::INFINITY,
            ..d()
        },
        PlantOptions {
            sensor_offset: [0.0, f64::NAN, 0.0],
            ..d()
        },
        PlantOptions {
            delay_steps: MAX_DELAY_STEPS + 1,
            ..d()
        },
        PlantOptions {
            sensor_rate_hz: 0.5,
            ..d()
        },
        PlantOptions {
            sensor_latency_s: -0.001,
            ..d()
        },
        PlantOptions {
            sensor_latency_s: 2.0,
            ..d()
        },
        PlantOptions {
            sensor_jitter_s: f64::NAN,
            ..d()
        },
        PlantOptions {
            outlier_prob: 1.5,
            ..d()
        },
        PlantOptions {
            dropout_prob: -0.1,
            ..d()
        },
        PlantOptions {
            actuator_tau_s: 5.0,
            ..d()
        },
        PlantOptions {
            encoder_noise_rad: -1.0,
            ..d()
        },
    ] {
        assert!(bad.validate().is_err(), "{bad:?}");
        let err =
            SimPlant::<YOUBOT_DOF>::new(Box::new(bad.model.build()), YoubotQ::zeros(), &bad).err();
        assert!(err.is_some());
    }
}

/// A two-joint spatial arm (yaw, then pitch) as a chain model: it knows its orientation.
fn spatial_arm() -> crate::chain::ChainModel<2> {
    use crate::chain::{origin, Chain, ChainJoint, JointKind};
    use crate::kinematics::JointLimit;
    let joint = |name: &str, xyz: [f64; 3], axis| ChainJoint {
        name: name.into(),
        kind: JointKind::Revolute,
        origin: origin(xyz, [0.0; 3]),
        axis,
        limit: JointLimit::FREE,
        velocity: 2.0,
    };
    let chain = Chain {
        base: "base".into(),
        tip: "tip".into(),
        joints: vec![
            joint("yaw", [0.0, 0.0, 0.3], Vector3::z_axis()),
            joint("pitch", [0.0, 0.0, 0.2], Vector3::y_axis()),
        ],
        tip_offset: origin([0.4, 0.0, 0.0], [0.0; 3]),
    };
    crate::chain::ChainModel::new(chain, "spatial").unwrap()
}

#[test]
fn the_orientation_is_measured_in_the_sensor_frame_with_its_own_noise() {
    let q0 = SVector::<f64, 2>::new(0.4, -0.3);
    let exact =
        |options: &PlantOptions| SimPlant::new(Box::new(spatial_arm()), q0, options).unwrap();
    // A turned sensor: the orientation it reports is Rz(yaw) times the tip's.
    let turned = PlantOptions {
        sensor_yaw_deg: 30.0,
        ..PlantOptions::default()
    };
    let p = exact(&turned);
    let world = spatial_arm().orientation(&q0).unwrap();
    let want = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians()) * world;
    let got = p
        .frame()
        .orientation
        .expect("a chain's frame has an orientation");
    assert!(got.angle_to(&want) < 1e-12, "{got:?} vs {want:?}");
    assert_eq!(p.true_orientation(), Some(got));
    // With 2 mrad of noise per axis: each frame's rotation away from the truth has that
    // spread per axis (rotation vector), and the position is untouched by it.
    let noisy = PlantOptions {
        noise_rad: 2e-3,
        ..PlantOptions::default()
    };
    let mut p = exact(&noisy);
    let (mut sum, mut n) = (0.0, 0);
    for _ in 0..2000 {
        p.apply(&SVector::zeros(), 1e-3);
        let f = p.frame();
        let err = crate::so3::error(&f.orientation.unwrap(), &p.true_orientation().unwrap());
        sum += err.norm_squared();
        n += 3;
        assert!((f.tip - p.true_tip()).norm() < 1e-15);
    }
    let sigma = (sum / n as f64).sqrt();
    assert!((sigma - 2e-3).abs() < 1e-4, "{sigma}");
    // The youBot's closed-form model knows positions only.
    assert_eq!(plant(PlantOptions::default()).frame().orientation, None);
    let bad = PlantOptions {
        noise_rad: f64::NAN,
        ..PlantOptions::default()
    };
    assert!(bad
        .validate()
        .unwrap_err()
        .to_string()
        .contains("orientation noise"));
}
