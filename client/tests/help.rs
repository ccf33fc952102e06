//! `jservo --help` teaches: every subcommand is listed and the exit codes are documented.

use std::process::Command;

#[test]
fn help_lists_subcommands_and_exit_codes() {
    let o = Command::new(env!("CARGO_BIN_EXE_jservo"))
        .arg("--help")
        .output()
        .expect("run jservo");
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    for word in ["sim", "plot", "bench", "Exit codes"] {
        assert!(text.contains(word), "--help lacks {word}: {text}");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_jservo"))
        .args(["sim", "--help"])
        .output()
        .unwrap();
    let text = String::from_utf8(o.stdout).unwrap();
    for flag in [
        "--sensor-yaw-deg",
        "--feedforward",
        "--estimator",
        "--delay-steps",
    ] {
        assert!(text.contains(flag), "sim --help lacks {flag}");
    }
}
