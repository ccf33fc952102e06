//! Bad input to every command: a clear error, a non-zero exit, never a panic.

use jservo_tests::{code, run, scratch, stderr};

#[test]
fn a_gain_too_high_for_the_rate_says_the_bound_and_why() {
    let o = run("jservo", &["sim", "--kp", "600"], "");
    assert_eq!(code(&o), 2);
    let err = stderr(&o);
    assert!(
        err.contains("too high for a 1000 Hz loop") && err.contains("kp <= 500"),
        "{err}"
    );
    // Twice the rate, twice the bound.
    let o = run(
        "jservo",
        &["sim", "--kp", "600", "--rate", "2000", "--duration", "0.1"],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
}

#[test]
fn kinematics_of_a_joint_beyond_its_limits_come_with_a_warning() {
    let o = run(
        "jservo-plant",
        &["kinematics"],
        "{\"q\": [0, 0, 0, 99, 0, 0, 0, 0]}\n",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(jservo_tests::stdout(&o).trim()).unwrap();
    let w = v["warnings"][0].as_str().unwrap_or_default();
    assert!(
        w.contains("arm_1") && w.contains("outside its limits"),
        "{v}"
    );
}

#[test]
fn sim_refuses_bad_values_with_usage_errors() {
    for args in [
        &["sim", "--rate", "NaN"][..],
        &["sim", "--rate", "5"],
        &["sim", "--rate", "1e9"],
        &["sim", "--duration", "-1"],
        &["sim", "--duration", "0"],
        &["sim", "--duration", "1e7"],
        &["sim", "--kp", "0"],
        &["sim", "--kp", "-3"],
        &["sim", "--kp", "inf"],
        &["sim", "--kp", "600"],
        &["sim", "--sensor-rate", "0.5"],
        &["sim", "--outlier-prob", "2"],
        &["sim", "--excite-s", "11"],
        &["sim", "--sensor-noise-m", "0"],
        &["estimator", "--set", "q-motion=-1"],
        &["sim", "--max-rate", "0"],
        &["sim", "--noise-m", "-1"],
        &["sim", "--sensor-offset", "1,2"],
        &["sim", "--sensor-yaw-deg", "nan"],
        &["sim", "--delay-steps", "100000"],
        &["sim", "--estimator", "ekf"],
        &["sim", "--filter-r", "0"],
        &["sim", "--scenario", "dance"],
        &["sim", "--singularity-band", "0.01,0.01"],
        &["sim", "--singularity-band", "0.04"],
        &["sim", "--singularity-band", "0,0"],
        &["sim", "--singularity-source", "guess"],
        &["bench", "step", "--steps", "3"],
        &["no-such-command"],
    ] {
        let o = run("jservo", args, "");
        let err = stderr(&o);
        assert_eq!(code(&o), 2, "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(err.contains("error"), "{args:?} gave no message: {err}");
    }
}

#[test]
fn unwritable_output_is_a_failure_not_a_panic() {
    let o = run(
        "jservo",
        &[
            "sim",
            "--duration",
            "0.1",
            "--out",
            "/nonexistent/dir/run.csv",
        ],
        "",
    );
    // A write that fails is a failure while running (1), and says what it could not write.
    assert_eq!(code(&o), 1);
    assert!(
        stderr(&o).contains("cannot write /nonexistent/dir/run.csv"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn plot_refuses_missing_and_malformed_files() {
    let dir = scratch("badplot");
    let o = run(
        "jservo",
        &["plot", "/nonexistent.csv", "--out", dir.to_str().unwrap()],
        "",
    );
    // An input that cannot be used, missing or malformed, is a usage error (2).
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("cannot read"), "{}", stderr(&o));
    for (name, text) in [
        ("empty.csv", ""),
        ("garbage.csv", "hello world\n1,2,3\n"),
        ("short.csv", "t,xd\n0,1\n0.1\n"),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let o = run(
            "jservo",
            &[
                "plot",
                path.to_str().unwrap(),
                "--out",
                dir.to_str().unwrap(),
            ],
            "",
        );
        assert_eq!(code(&o), 2, "{name}");
        assert!(!stderr(&o).contains("panicked"), "{name}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(name),
            "{name}: the error should name the file"
        );
    }
}

/// The fuzz campaign's corpus (`tests/fuzz/corpus/<target>/`, committed), replayed through
/// the same target bodies libFuzzer ran: every input ends without a panic and keeps what each
/// target checks. This keeps every input the fuzzers found interesting, and each hostile
/// input of the security review, a regression test.
#[test]
fn the_fuzz_corpus_replays_clean() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    for (name, target) in jservo_tests::fuzz::TARGETS {
        let dir = root.join(name);
        let mut inputs: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        inputs.sort();
        assert!(!inputs.is_empty(), "no corpus for {name}");
        for input in &inputs {
            let data = std::fs::read(input).unwrap();
            let run = std::panic::catch_unwind(|| target(&data));
            assert!(run.is_ok(), "{name}: {} fails", input.display());
        }
        println!("{name}: {} inputs", inputs.len());
    }
}

/// Numbers past any physical range are refused where they are typed, each with its bound:
/// an offset of 1e300 m (it made the status print 300-digit numbers), a benchmark of 1e300 s
/// (it ran until killed), a stream rate of 1e-20 Hz (it panicked), a goto of 1e9 m.
#[test]
fn numbers_past_any_physical_range_are_refused() {
    for (args, says) in [
        (&["sim", "--sensor-offset=1e300,0,0"][..], "1000 m"),
        (&["up", "--sensor-offset=0,0,-5000"], "1000 m"),
        (&["bench", "latency", "--duration", "1e300"], "longer than"),
        (&["stream", "--rate=1e-20"], "0.001..=100000 Hz"),
        (&["stream", "--rate=1e9"], "0.001..=100000 Hz"),
        (&["goto", "1e9", "0", "0"], "1000 m"),
        (&["goto", "1,0,1e9"], "1000 m"),
        (&["track", "circle", "--center", "0,0,1e6"], "1000 m"),
    ] {
        let o = run("jservo", args, "");
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{args:?}: {}", stderr(&o));
    }
}
