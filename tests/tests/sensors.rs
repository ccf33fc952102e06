//! The paper's method with the sensor and drives a real robot has, through `jservo sim --json`:
//! the goals of the real-sensor work that are met, and the failures the loop must report
//! rather than hide. (The goals it misses are stated, with numbers, in docs/results.md.)

use jservo_tests::{run, sim_json, stdout};

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing or not a number in {v}"))
}

/// The "camera": 100 Hz, 20 ms late, 0.5 mm noise, drives with a 20 ms lag.
const CAMERA: [&str; 8] = [
    "--sensor-rate",
    "100",
    "--sensor-latency-ms",
    "20",
    "--noise-m",
    "5e-4",
    "--actuator-tau-ms",
    "20",
];

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// `key` of `args` over seeds 1..=5.
fn over_seeds(args: &[&str], key: &str) -> Vec<f64> {
    (1..=5)
        .map(|seed| {
            let seed = seed.to_string();
            let v = sim_json(&[args, &["--seed", &seed]].concat());
            assert_eq!(v["diverged"], false, "{args:?} seed {seed} diverged");
            assert_eq!(v["estimator_health"], "ok", "{args:?} seed {seed}: {v}");
            // No false alarm of the goal-progress check on a goal that is reached (null: a
            // path, not judged).
            assert_ne!(v["converged"], false, "{args:?} seed {seed}: {v}");
            assert!(
                !v["faults"].to_string().contains("goal-not-reached"),
                "{args:?} seed {seed}: {v}"
            );
            num(&v, key)
        })
        .collect()
}

#[test]
fn through_a_camera_the_stkf_regulates_to_a_tenth_of_a_millimetre() {
    let errors = over_seeds(&CAMERA, "error_m");
    assert!(median(errors.clone()) <= 1e-4, "final errors {errors:?}");
    let times = over_seeds(&CAMERA, "time_to_1mm_s");
    assert!(
        median(times.clone()) <= 11.0,
        "within 1 mm after {times:?} s"
    );
}

#[test]
fn through_a_camera_turned_120_degrees_too_where_the_model_fails() {
    let yawed = [&CAMERA[..], &["--sensor-yaw-deg", "120"]].concat();
    let errors = over_seeds(&yawed, "error_m");
    assert!(median(errors.clone()) <= 1e-4, "final errors {errors:?}");
    let model = sim_json(&[&yawed[..], &["--estimator", "model"]].concat());
    assert_eq!(
        model["diverged"], true,
        "the exact model in the wrong frame: {model}"
    );
}

/// The exact model in a frame turned by 100° (the sensor mounted wrong) drives the tip away
/// while its own health would say nothing: the goal-progress check, which asks only the tip
/// error, reports it as not reached, names the estimator as the cause, and the run exits 4;
/// the model's predictions checked against the frames make its health say so too. The same
/// run without the turn converges with no alarm.
#[test]
fn a_goal_that_is_not_being_reached_is_reported_with_its_cause() {
    let turned = ["--estimator", "model", "--sensor-yaw-deg", "100"];
    let o = run("jservo", &[&["sim", "--json"][..], &turned].concat(), "");
    assert_eq!(jservo_tests::code(&o), 4, "{}", jservo_tests::stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["converged"], false, "{v}");
    assert!(
        v["progress"] == "diverging" || v["progress"] == "stalled",
        "{v}"
    );
    assert_eq!(v["progress_cause"], "estimator", "{v}");
    assert_eq!(v["estimator_health"], "innovations-high", "{v}");
    assert!(v["faults"].to_string().contains("goal-not-reached"), "{v}");
    let o = run("jservo", &[&["sim"][..], &turned].concat(), "");
    assert_eq!(jservo_tests::code(&o), 4);
    let text = stdout(&o);
    assert!(
        text.contains("NOT CONVERGED") && text.contains("likely cause: estimator"),
        "{text}"
    );
    let v = sim_json(&["--estimator", "model"]);
    assert_eq!(v["converged"], true, "{v}");
    assert_eq!(v["progress"], "reached", "{v}");
    assert_eq!(v["estimator_health"], "ok", "{v}");
}

/// The paper's path with feed-forward through the camera: `stkf` within 1.5× of the exact
/// model given the same start and controller, whatever the seed (max/min ≤ 1.5); and with the
/// damping band that widens with the task's speed switched off (`--speed-damping 0`, the
/// inverse of before), clearly worse: the band is what lets the weakest direction give way
/// instead of the drives clipping the whole command.
#[test]
fn through_a_camera_the_stkf_tracks_the_paper_path_like_the_exact_model() {
    let track = [&CAMERA[..], &["--scenario", "tracking", "--feedforward"]].concat();
    let stkf = over_seeds(&track, "steady_rms_error_m");
    let model = over_seeds(
        &[&track[..], &["--estimator", "model"]].concat(),
        "steady_rms_error_m",
    );
    let (s, m) = (median(stkf.clone()), median(model.clone()));
    assert!(s <= 1.5 * m, "stkf {stkf:?} against the model's {model:?}");
    let spread = stkf.iter().cloned().fold(0.0, f64::max)
        / stkf.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(spread <= 1.5, "max/min over the seeds {spread}: {stkf:?}");
    let undamped = over_seeds(
        &[&track[..], &["--speed-damping", "0"]].concat(),
        "steady_rms_error_m",
    );
    assert!(
        s < 0.8 * median(undamped.clone()),
        "with the band {stkf:?}, without {undamped:?}"
    );
}

#[test]
fn the_sensor_noise_is_learned_from_the_innovations() {
    for sigma in [1e-4, 1e-3] {
        let s = sigma.to_string();
        let v = sim_json(&["--noise-m", &s]);
        let learned = num(&v, "sensor_sigma_m");
        assert!(
            (learned / sigma - 1.0).abs() < 0.3,
            "noise {sigma}: learned {learned}"
        );
        assert!(num(&v, "error_m") < 1e-4, "noise {sigma}: {v}");
    }
}

#[test]
fn a_wrong_noise_setting_is_reported_not_hidden() {
    // Told the sensor is 100 times better than it is, the filter believes the noise and
    // wanders off; the run says so in the JSON and in words.
    let args = ["--noise-m", "1e-3", "--sensor-noise-m", "1e-5"];
    let v = sim_json(&args);
    assert_eq!(v["estimator_health"], "innovations-high", "{v}");
    assert!(num(&v, "unhealthy_s") > 1.0);
    let o = run("jservo", &[&["sim"][..], &args[..]].concat(), "");
    assert!(stdout(&o).contains("UNHEALTHY"), "{}", stdout(&o));
}

#[test]
fn outliers_are_refused_and_counted() {
    // At 1 kHz a 5 cm outlier is a jump the loop refuses before the filter sees it; at 100 Hz
    // the jump check allows 20 cm, so the filter's chi-square gate is what stops them.
    let v = sim_json(&[
        "--sensor-rate",
        "100",
        "--noise-m",
        "1e-4",
        "--outlier-prob",
        "0.05",
    ]);
    assert!(num(&v, "estimator_rejections") > 20.0, "{v}");
    assert!(num(&v, "error_m") < 1e-4, "{v}");
    let v = sim_json(&["--dropout-prob", "0.2"]);
    assert!(num(&v, "frames_dropped") > 1000.0, "{v}");
    assert!(num(&v, "error_m") < 1e-4, "{v}");
}

#[test]
fn a_camera_that_stamps_on_arrival_is_found_out() {
    // 30 ms late, and stamped when the frame arrives instead of when it was taken.
    let late = [
        "--sensor-rate",
        "100",
        "--sensor-latency-ms",
        "30",
        "--sensor-stamps-late-ms",
        "30",
    ];
    let v = sim_json(&[&late[..], &["--noise-m", "1e-4"]].concat());
    let d = num(&v, "stamp_delay_estimate_ms");
    assert!((d - 30.0).abs() < 3.0, "estimated {d} ms for 30 ms: {v}");
    // Told the error, the loop corrects it and the estimate is about zero.
    let v = sim_json(
        &[
            &late[..],
            &["--noise-m", "1e-4", "--stamp-latency-ms", "30"],
        ]
        .concat(),
    );
    let d = num(&v, "stamp_delay_estimate_ms");
    assert!(d.abs() < 3.0, "estimated {d} ms after the correction: {v}");
    assert!(num(&v, "error_m") < 1e-4, "{v}");
}

/// No joint reaches its position limit: the controller takes a joint out of the inverse once
/// its braking distance (at its drive's acceleration limit, plus a margin) reaches the limit,
/// so the simulated plant never has to clamp one. Before, the camera tracking case clamped
/// joints in 11 joint-steps over 8 seeds.
#[test]
fn the_controller_never_leaves_a_position_limit_to_the_plant() {
    for seed in ["4", "6", "9"] {
        for scenario in ["tracking", "regulation"] {
            let v = sim_json(&[&CAMERA[..], &["--scenario", scenario, "--seed", seed]].concat());
            assert_eq!(v["joint_clamps"], 0, "{scenario}, seed {seed}: {v}");
        }
    }
}
