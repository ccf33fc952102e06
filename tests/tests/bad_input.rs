//! Bad input to every command: a clear error, a non-zero exit, never a panic.

use jservo_tests::{code, run, scratch, stderr};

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
        &["sim", "--max-rate", "0"],
        &["sim", "--noise-m", "-1"],
        &["sim", "--sensor-offset", "1,2"],
        &["sim", "--sensor-yaw-deg", "nan"],
        &["sim", "--delay-steps", "100000"],
        &["sim", "--estimator", "ekf"],
        &["sim", "--filter-r", "0"],
        &["sim", "--scenario", "dance"],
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
    assert_eq!(code(&o), 1);
    assert!(stderr(&o).contains("cannot create"), "{}", stderr(&o));
}

#[test]
fn plot_refuses_missing_and_malformed_files() {
    let dir = scratch("badplot");
    let o = run(
        "jservo",
        &["plot", "/nonexistent.csv", "--out", dir.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 1);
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
        assert_eq!(code(&o), 1, "{name}");
        assert!(!stderr(&o).contains("panicked"), "{name}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(name),
            "{name}: the error should name the file"
        );
    }
}
