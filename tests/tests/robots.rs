//! Other robots than the youBot, from their URDF descriptions: `jservo sim --robot-model`
//! simulates the arm at its own joint count (the loop monomorphised for it) and regulates its
//! tip with the same estimators, sensor and drive models.

use std::path::{Path, PathBuf};

use jservo_tests::{code, run, sim_json, stderr};

fn robot(file: &str) -> String {
    let p: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../plant/robots")
        .join(file);
    p.to_str().unwrap().to_owned()
}

fn f(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"))
}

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
            vec!["--tip-link", "tool0", "--scenario", "tracking"],
            "regulation",
        ),
        (vec!["--tip-link", "tool0", "--out", "x.csv"], "--out"),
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
