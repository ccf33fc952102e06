//! The paper's experiments through `jservo sim --json`, as a user would run them: what the
//! estimators achieve, and where the paper's filter misbehaves.

use jservo_tests::sim_json;

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing or not a number in {v}"))
}

#[test]
fn regulation_reaches_the_target_for_stkf_kf_and_model() {
    for est in ["stkf", "kf", "model"] {
        let v = sim_json(&["--estimator", est]);
        assert_eq!(v["diverged"], false, "{est}");
        let e = num(&v, "error_m");
        assert!(e < 1e-4, "{est}: final error {e}");
        assert!(
            v["time_to_1mm_s"].as_f64().is_some(),
            "{est} never within 1 mm"
        );
        // 1 s of start-up excitation, then the paper's 15 s.
        assert_eq!(num(&v, "excite_s"), 1.0);
        assert_eq!(num(&v, "steps"), 16_000.0);
        assert_eq!(num(&v, "estimator_resets"), 0.0);
    }
}

#[test]
fn json_has_every_documented_key() {
    let v = sim_json(&["--duration", "0.5"]);
    for key in [
        "error_m",
        "steady_rms_error_m",
        "settle_s",
        "time_to_1mm_s",
        "rms_error_after_1s_m",
        "max_error_after_1s_m",
        "jacobian_error_fro_max",
        "jacobian_error_fro_rms",
        "trace_p_max",
        "estimator_resets",
        "joint_clamps",
        "min_limit_distance",
        "min_limit_joint",
        "max_joint_rate",
        "steps",
        "diverged",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert!(
        v["time_to_1mm_s"].is_null(),
        "0.5 s is not enough to reach 1 mm"
    );
}

/// The paper's idealised robot: drives that follow any rate at once.
const IDEAL: [&str; 1] = ["--ideal-drives"];

#[test]
fn tracking_with_feedforward_follows_the_paper_path() {
    let v = sim_json(&[&IDEAL[..], &["--scenario", "tracking", "--feedforward"]].concat());
    assert_eq!(
        num(&v, "joint_limited"),
        0.0,
        "ideal drives are never limited"
    );
    // The goal is 0.03 m (what the paper's velocity filter reached before the real-sensor
    // work); the anchored filter's median is ~0.031 m, the exact model's 0.024 m: missed by a
    // few per cent, stated in docs/results.md. The bound here is the measured median plus the
    // seed-to-seed spread, so a regression shows.
    let rms = median_over_seeds(
        &[&IDEAL[..], &["--scenario", "tracking", "--feedforward"]].concat(),
        "rms_error_after_1s_m",
    );
    assert!(rms < 0.035, "stkf tracking RMS after 1 s: median {rms}");
    // Without feed-forward the P law lags the circle whatever the estimator (~0.29 m).
    let lag = num(
        &sim_json(
            &[
                &IDEAL[..],
                &["--scenario", "tracking", "--feedforward", "off"],
            ]
            .concat(),
        ),
        "rms_error_after_1s_m",
    );
    assert!(lag > 5.0 * rms, "lag {lag} vs feed-forward {rms}");
}

/// Real drives cannot follow the paper's path: its height `0.25 |sin|` turns back sharply
/// twice a loop, and no finite acceleration follows that. It costs every controller, the exact
/// model's too, and the drives' limits show in the counts.
#[test]
fn real_drives_cannot_follow_the_paths_kinks() {
    let real = sim_json(&[
        "--scenario",
        "tracking",
        "--feedforward",
        "--estimator",
        "model",
    ]);
    let ideal = sim_json(
        &[
            &IDEAL[..],
            &[
                "--scenario",
                "tracking",
                "--feedforward",
                "--estimator",
                "model",
            ],
        ]
        .concat(),
    );
    assert!(num(&real, "joint_limited") > 1000.0, "{real}");
    let (r, i) = (
        num(&real, "rms_error_after_1s_m"),
        num(&ideal, "rms_error_after_1s_m"),
    );
    assert!(r > 1.2 * i, "real drives {r} vs ideal {i}");
    // Regulation needs nothing the drives cannot give: the same 1e-4 m either way.
    for e in ["stkf", "model"] {
        let v = sim_json(&["--estimator", e]);
        assert!(num(&v, "error_m") < 1e-4, "{e}: {v}");
    }
}

#[test]
fn the_bound_keeps_the_covariance_and_the_estimate_in_check() {
    // As the paper runs it: the task at once, no excitation.
    let bounded = sim_json(&["--estimator", "stkf", "--excite-s", "0"]);
    let paper = sim_json(&["--estimator", "stkf-paper", "--excite-s", "0"]);
    // The default filter's covariance stays at or below its bound: tr P <= 3n p0 = 0.24.
    assert!(num(&bounded, "trace_p_max") <= 0.24 + 1e-9);
    // The paper's filter winds its covariance up by many orders of magnitude...
    assert!(
        num(&paper, "trace_p_max") > 1e10,
        "{}",
        paper["trace_p_max"]
    );
    // ...and its estimate strays further from the true Jacobian.
    assert!(
        num(&paper, "jacobian_error_fro_max") > num(&bounded, "jacobian_error_fro_max"),
        "paper {} vs bounded {}",
        paper["jacobian_error_fro_max"],
        bounded["jacobian_error_fro_max"]
    );
    assert!(num(&bounded, "jacobian_error_fro_max") < 5.0);
}

/// Median of `key` over runs that differ only in a 0.1 µm measurement noise seed. Single runs
/// of these hard cases are sensitive to round-off (bimodal: some runs settle at ~0.02 m RMS,
/// others at ~0.05 m), so claims about them are made on the median of several.
fn median_over_seeds(args: &[&str], key: &str) -> f64 {
    let mut values: Vec<f64> = (1..=7)
        .map(|seed| {
            let seed = seed.to_string();
            let run = [args, &["--noise-m", "1e-7", "--seed", &seed]].concat();
            let v = sim_json(&run);
            assert_eq!(v["diverged"], false, "{run:?} diverged");
            num(&v, key)
        })
        .collect();
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

#[test]
fn an_uncalibrated_sensor_defeats_the_model_but_not_the_stkf() {
    let yaw = ["--sensor-yaw-deg", "120"];
    let model = sim_json(&[&yaw[..], &["--estimator", "model"]].concat());
    assert_eq!(
        model["diverged"], true,
        "a 120° frame error should defeat the model"
    );
    let reg = median_over_seeds(&[&yaw[..], &["--estimator", "stkf"]].concat(), "error_m");
    assert!(
        reg < 1e-4,
        "stkf regulation with a 120° sensor frame: median final error {reg}"
    );
    // And both anchored filters track the paper's path (with the paper's ideal drives). Which
    // of the two does better is chance here: with β = 2 and 50 samples of warm-up the fading
    // rarely acts, and single runs differ by ±30 % with the seed (docs/results.md).
    let track = [
        "--scenario",
        "tracking",
        "--feedforward",
        "--sensor-yaw-deg",
        "120",
        "--ideal-drives",
    ];
    let s = median_over_seeds(
        &[&track[..], &["--estimator", "stkf"]].concat(),
        "rms_error_after_1s_m",
    );
    let k = median_over_seeds(
        &[&track[..], &["--estimator", "kf"]].concat(),
        "rms_error_after_1s_m",
    );
    // The bound has the seeds' spread as its margin: over seeds 1–15 `stkf`'s RMS here has a
    // median of 0.050–0.051 m and ranges 0.038–0.10 m (2026-12-14), so a 7-seed median is
    // 0.047–0.053 m by chance, and a bound of 0.05 was a coin flip. The exact model in this
    // frame is metres off.
    assert!(
        s < 0.065 && k < 0.065,
        "median tracking RMS: stkf {s} vs kf {k}"
    );
}

#[test]
fn same_seed_same_run() {
    let args = ["--noise-m", "1e-5", "--seed", "7", "--duration", "2"];
    let a = sim_json(&args);
    let b = sim_json(&args);
    assert_eq!(a, b);
    let c = sim_json(&["--noise-m", "1e-5", "--seed", "8", "--duration", "2"]);
    assert_ne!(a["error_m"], c["error_m"]);
}

#[test]
fn a_diverging_run_stops_safely_and_says_so() {
    let o = jservo_tests::run(
        "jservo",
        &["sim", "--estimator", "model", "--sensor-yaw-deg", "120"],
        "",
    );
    assert_eq!(jservo_tests::code(&o), 4);
    let out = jservo_tests::stdout(&o);
    assert!(out.contains("DIVERGED"), "{out}");
    assert!(!jservo_tests::stderr(&o).contains("panicked"));
}

/// `steady_rms_error_m` means the same as in `jservo status` and the daemon's summary: the RMS
/// error from `settle_s` after the goal was set (the start of a simulated run) to the end.
#[test]
fn the_steady_state_window_is_stated_and_honoured() {
    let v = sim_json(&[&IDEAL[..], &["--scenario", "tracking", "--feedforward"]].concat());
    assert_eq!(num(&v, "settle_s"), 3.0);
    let steady = num(&v, "steady_rms_error_m");
    let after_1s = num(&v, "rms_error_after_1s_m");
    assert!(steady > 0.0 && steady < 0.03, "steady RMS {steady}");
    assert!(
        steady <= after_1s,
        "the later window leaves the approach out: {steady} vs {after_1s}"
    );
    let short = sim_json(&["--duration", "2"]);
    assert!(
        short["steady_rms_error_m"].is_null(),
        "a 2 s run has no steady state: {short}"
    );
    let early = sim_json(&["--duration", "2", "--settle-s", "1"]);
    assert!(num(&early, "steady_rms_error_m") > 0.0);
}

/// The paper's tracking path drives an arm joint towards its stop; the braking-distance rule
/// keeps every joint at least the margin away, and a regulation to any target reaches it.
#[test]
fn no_joint_reaches_its_limit_and_any_reachable_target_is_regulated() {
    let v = sim_json(&["--scenario", "tracking"]);
    assert_eq!(v["joint_clamps"], 0, "{v}");
    let d = num(&v, "min_limit_distance");
    assert!(d > 0.04, "a joint came within {d} rad of its limit: {v}");
    let v = sim_json(&["--target=-0.6,0.8,0.3", "--duration", "20"]);
    assert!(num(&v, "error_m") < 1e-3, "{v}");
    assert_eq!(v["joint_clamps"], 0, "{v}");
    for bad in [
        &["--target", "1,2"][..],
        &["--target", "1,0,9"],
        &["--scenario", "tracking", "--target", "1,0,0.3"],
    ] {
        let o = jservo_tests::run("jservo", &[&["sim"][..], bad].concat(), "");
        assert_eq!(
            jservo_tests::code(&o),
            2,
            "{bad:?}: {}",
            jservo_tests::stderr(&o)
        );
    }
}
