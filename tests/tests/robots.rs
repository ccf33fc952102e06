//! Other robots than the youBot, from their URDF descriptions: `jservo sim --robot-model`
//! simulates the arm at its own joint count (the loop monomorphised for it) and regulates its
//! tip with the same estimators, sensor and drive models; `jservo up --robot-model` runs the
//! real daemon and plant processes for it; a daemon and a plant of different robots refuse
//! each other.

use std::path::Path;

use jservo_tests::{
    code, num as f, robot as robot_name, robot_file as robot, run, sim_json, stderr, stdout, Live,
    Proc,
};

/// The UR5e (6 joints) and the Panda (7) regulate their tip with `stkf` and with the exact
/// model; with the camera turned 90° about z only the learning estimator gets there.
#[test]
fn ur5e_and_panda_regulate_and_stkf_survives_a_turned_camera() {
    for (file, tip, joints) in [("ur5e.urdf", "tool0", 6), ("panda.urdf", "panda_link8", 7)] {
        let model = robot(file);
        let base = ["--robot-model", &model, "--tip-link", tip];
        for est in ["stkf", "model"] {
            let d = sim_json(&[&base[..], &["--estimator", est]].concat());
            assert_eq!(d["joints"].as_array().map(Vec::len), Some(joints), "{d}");
            assert!(f(&d, "error_m") < 1e-4, "{file} {est}: {d}");
            assert_eq!(d["joint_clamps"], 0, "{file} {est}: {d}");
        }
        let turned = |est: &str| {
            sim_json(&[&base[..], &["--estimator", est, "--sensor-yaw-deg", "90"]].concat())
        };
        let stkf = turned("stkf");
        assert!(f(&stkf, "error_m") < 1e-4, "{file}: {stkf}");
        let model_run = turned("model");
        assert!(f(&model_run, "error_m") > 1e-2, "{file}: {model_run}");
    }
}

/// Another arm's offline run writes its CSV (`--out`) and its recording (`--record`) with
/// its own joints; the recording replays bit for bit on the loop rebuilt from its flags (the
/// UR5e in the position task, the Panda in the pose task along a swinging path, and with
/// another estimator), and both files plot.
#[test]
fn another_arms_sim_writes_files_that_replay_and_plot() {
    let dir = jservo_tests::scratch("arm-files");
    let file = |n: &str| dir.join(n).to_str().unwrap().to_owned();
    let (ur5e, panda) = (robot("ur5e.urdf"), robot("panda.urdf"));
    let runs: [(&str, Vec<&str>); 2] = [
        (
            "ur5e",
            vec![
                "--robot-model",
                &ur5e,
                "--tip-link",
                "tool0",
                "--duration",
                "3",
            ],
        ),
        (
            "panda",
            vec![
                "--robot-model",
                &panda,
                "--tip-link",
                "panda_link8",
                "--task",
                "pose",
                "--scenario",
                "tracking",
                "--swing-rad",
                "0.3",
                "--duration",
                "3",
            ],
        ),
    ];
    for (name, flags) in runs {
        let (csv, mcap) = (file(&format!("{name}.csv")), file(&format!("{name}.mcap")));
        let args = [&["sim"][..], &flags, &["--out", &csv, "--record", &mcap]].concat();
        let o = run("jservo", &args, "");
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
        let header = std::fs::read_to_string(&csv).unwrap();
        let header = header.lines().next().unwrap().to_owned();
        let joint = if name == "ur5e" {
            "q_wrist_3_joint_rad"
        } else {
            "q_panda_joint7_rad"
        };
        assert!(header.split(',').any(|c| c == joint), "{name}: {header}");
        for extra in [&[][..], &["--estimator", "broyden"]] {
            let v = jservo_tests::replay(&mcap, extra);
            let steps = v["steps"].as_u64().unwrap_or_default();
            assert!(steps > 3000, "{name}: {v}");
            if extra.is_empty() {
                assert_eq!(v["bit_exact_steps"].as_u64(), Some(steps), "{name}: {v}");
            } else {
                assert!(f(&v["j_difference_fro"], "rms") > 0.0, "{name}: {v}");
            }
        }
        for input in [&csv, &mcap] {
            let out = file(&format!("{name}-plots"));
            let o = run("jservo", &["plot", input, "--out", &out], "");
            assert_eq!(code(&o), 0, "{input}: {}", stderr(&o));
            assert!(Path::new(&out).join("jacobian.png").exists(), "{input}");
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// A camera at 30 Hz, 30 ms late, 0.5 mm noisy: the UR5e still gets within a millimetre.
#[test]
fn a_real_camera_on_the_ur5e() {
    let model = robot("ur5e.urdf");
    let d = sim_json(&[
        "--robot-model",
        &model,
        "--tip-link",
        "tool0",
        "--sensor-rate",
        "30",
        "--sensor-latency-ms",
        "30",
        "--noise-m",
        "5e-4",
    ]);
    assert!(f(&d, "error_m") < 1e-3, "{d}");
}

/// A planar arm cannot move its tip off its plane: the run says so, the default target stays
/// in the plane, and from a bent start the tip gets there. Its default start (every joint in
/// the middle of its limits) is stretched out, and the run warns of that.
#[test]
fn a_planar_arm_is_told_and_its_default_target_is_in_its_plane() {
    let model = robot("planar3r.urdf");
    let sim = |extra: &[&str]| {
        let base = [
            "sim",
            "--json",
            "--robot-model",
            &model,
            "--tip-link",
            "tool",
        ];
        let o = run("jservo", &[&base[..], extra].concat(), "");
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let d: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        (d, stderr(&o))
    };
    let (d, err) = sim(&["--start", "0.3,0.6,0.6"]);
    assert!(err.contains("2 directions only"), "{err}");
    assert!(!err.contains("near a singularity"), "{err}");
    assert!(f(&d, "error_m") < 1e-4, "{d}");
    let (_, err) = sim(&["--duration", "1"]);
    assert!(err.contains("near a singularity"), "{err}");
}

#[test]
fn bad_robot_flags_are_usage_errors_that_say_what_to_do() {
    let model = robot("ur5e.urdf");
    for (args, needle) in [
        (vec!["--tip-link", "hand"], "tool0"),
        (vec!["--tip-link", "tool0", "--start", "0,0"], "6 joints"),
        (
            vec!["--tip-link", "tool0", "--start", "0,0,9,0,0,0"],
            "outside its limits",
        ),
        (
            vec![
                "--tip-link",
                "tool0",
                "--scenario",
                "tracking",
                "--target",
                "0.3,0,0.5",
            ],
            "regulation's",
        ),
        (
            vec!["--tip-link", "tool0", "--path", "circle"],
            "tracking's",
        ),
        (
            vec!["--tip-link", "tool0", "--swing-rad", "0.3"],
            "--task pose",
        ),
    ] {
        let o = run(
            "jservo",
            &[&["sim", "--robot-model", &model][..], &args].concat(),
            "",
        );
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
    let o = run("jservo", &["sim", "--robot-model", &model], "");
    assert_eq!(code(&o), 2, "--tip-link is required: {}", stderr(&o));
}

/// `jservo up --robot-model` for the Panda: the daemon and the plant run at 7 joints, the
/// status says so, `goto --wait` arrives, and the loop allocates nothing after warm-up.
#[test]
fn the_panda_runs_live_at_seven_joints() {
    let model = robot("panda.urdf");
    let live = Live::new("panda");
    let name = &live.name;
    let recording = live.dir.join("panda.mcap").to_str().unwrap().to_owned();
    let up = |args: &[&str]| live.jservo(args);
    live.up(&[
        "--robot-model",
        &model,
        "--tip-link",
        "panda_link8",
        "--kp",
        "2",
        "--record",
        &recording,
    ]);
    let status = || live.status();
    let st = status();
    assert_eq!(st["joints"], 7, "{st}");
    assert_eq!(st["q"].as_array().map(Vec::len), Some(7), "{st}");
    // A simulated plant has no link to a robot to report on.
    assert!(
        st["link_success_rate"].is_null() && st["link_lost"].is_null(),
        "{st}"
    );
    // From the start (the middle of the limits, tip at [0.582, 0, 0.655]) to 7 cm away.
    let o = up(&[
        "goto",
        "0.54",
        "0.04",
        "0.62",
        "--wait",
        "--tolerance",
        "0.001",
        "--timeout",
        "60",
    ]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("arrived"), "{}", stdout(&o));
    // Out of the arm's reach: refused, and the target stays.
    let o = up(&["goto", "3", "0", "0.5"]);
    assert_eq!(code(&o), 1, "{}", stdout(&o));
    assert!(
        stderr(&o).contains("outside the arm's reach"),
        "{}",
        stderr(&o)
    );
    // A target orientation needs a pose daemon: refused, and the target stays; so is a
    // swinging one, before the path it would go with.
    let o = up(&["goto", "0.54", "0.04", "0.62", "--rpy", "3.1,0,0"]);
    assert_eq!(code(&o), 1, "{}", stdout(&o));
    assert!(stderr(&o).contains("--task pose"), "{}", stderr(&o));
    let o = up(&["track", "circle", "--swing-rad", "0.3"]);
    assert_eq!(code(&o), 1, "{}", stdout(&o));
    assert!(stderr(&o).contains("--task pose"), "{}", stderr(&o));
    let st = status();
    assert_eq!(st["target"], serde_json::json!([0.54, 0.04, 0.62]), "{st}");
    assert_eq!(st["task"], "position", "{st}");
    assert!(st["orientation_error_rad"].is_null(), "{st}");
    // The plant measures the tip's pose: the orientation it publishes is the arm's at the
    // joints it reports (an ideal sensor, not turned).
    {
        use jservo_model::Kinematics;
        use jservo_wire::{connect::Connection, flags, Measurement, Names};
        let names = Names::new(name).unwrap();
        let conn = Connection::new(&names, "test-measurement").unwrap();
        let bb = conn
            .open_blackboard(&names.measurement())
            .unwrap()
            .expect("the plant's board");
        let mut reader = conn
            .reader::<Measurement>(&bb, &names.measurement())
            .unwrap();
        let m = reader.rescan();
        assert_ne!(m.flags & flags::ORIENTATION, 0, "{m:?}");
        let chain = jservo_urdf::chain_from_file(Path::new(&model), None, "panda_link8").unwrap();
        let arm = jservo_model::chain::ChainModel::<7>::new(chain, "panda").unwrap();
        let q = nalgebra::SVector::<f64, 7>::from_fn(|i, _| m.q[i]);
        let want = arm.orientation(&q).unwrap();
        let [x, y, z, w] = m.tip_orientation;
        let got = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        // The frame and the encoders are read at the same instant by an ideal sensor.
        assert!(got.angle_to(&want) < 1e-6, "{got:?} vs {want:?}");
    }
    let summary = live.down();
    let steps: u64 = summary
        .lines()
        .find_map(|l| l.strip_prefix("steps"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(steps > 2000, "{summary}");
    live.assert_no_allocations(&summary);
    // Its recording replays bit for bit on the rebuilt 7-joint loop, and plots.
    let v = jservo_tests::replay(&recording, &[]);
    let replayed = v["steps"].as_u64().unwrap_or_default();
    assert!(replayed > 2000, "{v}");
    assert_eq!(v["bit_exact_steps"].as_u64(), Some(replayed), "{v}");
    let plots = live.dir.join("plots");
    let o = run(
        "jservo",
        &["plot", &recording, "--out", plots.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    for png in ["joints.png", "rates.png", "jacobian.png"] {
        let len = std::fs::metadata(plots.join(png)).map_or(0, |m| m.len());
        assert!(len > 10_000, "{png}: {len} bytes");
    }
    // The plant ran the Panda.
    let log = live.log("jservo-plant");
    assert!(log.contains("panda (7 joints: panda_joint1,"), "{log}");
}

/// A youBot daemon and a UR5e plant under one robot name: each refuses the other's messages
/// and says why, once; nothing moves.
#[test]
fn a_daemon_and_a_plant_of_different_robots_refuse_each_other() {
    let model = robot("ur5e.urdf");
    let name = robot_name("mixed");
    let mut daemon = Proc::spawn(
        "jservod",
        &["--robot", &name, "--no-rt", "--goto", "1,0.75,0.25"],
    );
    daemon.expect("waiting for the plant");
    let mut plant = Proc::spawn(
        "jservo-plant",
        &[
            "sim",
            "--robot",
            &name,
            "--no-rt",
            "--robot-model",
            &model,
            "--tip-link",
            "tool0",
        ],
    );
    daemon.expect("the plant has 6 joints, this daemon controls 8");
    plant.expect("commands for 8 joints refused: this plant has 6");
    assert_eq!(plant.stop(), 0, "{}", plant.stderr());
    let out = plant.stdout();
    assert!(out.contains("commands applied        0\n"), "{out}");
    assert!(!out.contains("commands refused        0\n"), "{out}");
    assert_eq!(daemon.stop(), 0, "{}", daemon.stderr());
    assert_eq!(
        daemon.stderr().matches("the plant has 6 joints").count(),
        1,
        "told once: {}",
        daemon.stderr()
    );
}

/// Robot flags the daemon and the plant cannot use are usage errors (exit 2) naming what is
/// wrong, before anything starts.
#[test]
fn the_processes_refuse_bad_robot_descriptions() {
    let model = robot("ur5e.urdf");
    let name = robot_name("badurdf");
    for (bin, args, needle) in [
        ("jservod", vec!["--tip-link", "hand"], "tool0"),
        (
            "jservod",
            vec!["--tip-link", "tool0", "--track", "paper"],
            "youBot's path",
        ),
        (
            "jservod",
            vec!["--tip-link", "tool0", "--goto", "5,0,0"],
            "outside the arm's reach",
        ),
        ("jservo-plant", vec!["--tip-link", "hand"], "tool0"),
        (
            "jservo-plant",
            vec!["--tip-link", "tool0", "--start", "1,2"],
            "6 joints",
        ),
        (
            "jservo",
            vec!["--tip-link", "tool0", "--start", "0,0,9,0,0,0"],
            "outside its limits",
        ),
    ] {
        let lead: &[&str] = match bin {
            "jservo-plant" => &["sim"],
            "jservo" => &["up"],
            _ => &[],
        };
        let o = run(
            bin,
            &[
                lead,
                &["--robot", &name, "--no-rt", "--robot-model", &model],
                &args,
            ]
            .concat(),
            "",
        );
        assert_eq!(code(&o), 2, "{bin} {args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(needle),
            "{bin} {args:?}: {}",
            stderr(&o)
        );
    }
}

/// Another robot's tracking scenario is a 5 cm circle in 10 s around the start's tip: the
/// UR5e follows it in the position task with `stkf` as with its exact model.
#[test]
fn the_ur5e_tracks_a_circle() {
    let model = robot("ur5e.urdf");
    for est in ["stkf", "model"] {
        let d = sim_json(&[
            "--robot-model",
            &model,
            "--tip-link",
            "tool0",
            "--start",
            "0,-1.2,1.4,-1.8,-1.57,0.3",
            "--scenario",
            "tracking",
            "--estimator",
            est,
        ]);
        assert_eq!(d["scenario"], "tracking", "{d}");
        assert!(f(&d, "steady_rms_error_m") < 1e-3, "{est}: {d}");
    }
}
