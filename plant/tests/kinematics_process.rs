//! `jservo-plant kinematics` as a process: JSON lines in, answers out, exit codes.

use std::io::Write;
use std::process::{Command, Stdio};

fn run(args: &[&str], input: &str) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_jservo-plant"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn jservo-plant");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let o = child.wait_with_output().unwrap();
    (
        o.status.code().expect("exit code"),
        String::from_utf8(o.stdout).unwrap(),
        String::from_utf8(o.stderr).unwrap(),
    )
}

#[test]
fn answers_every_line_and_fails_if_any_failed() {
    let (code, out, _) = run(&["kinematics"], "{\"q\":[0,0,0,0,0,0,0,0]}\n");
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["tip"][2].as_f64().unwrap(), 0.648);

    let (code, out, err) = run(
        &["kinematics", "--model", "youbot"],
        "{\"q\":[0,0,0,0,0,0,0,0]}\n{\"q\":[1]}\n{\"q\":[0,0,0,0,0,0,0,0]}\n",
    );
    assert_eq!(code, 1, "a failed line means exit 1");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    assert!((lines[0]["tip"][0].as_f64().unwrap() - 0.198).abs() < 1e-12);
    assert_eq!(lines[1]["line"], 2);
    assert!(lines[2]["jacobian"].is_array());
    assert!(err.contains("1 of 3 lines failed"), "{err}");
    assert!(!err.contains("panicked"));
}

#[test]
fn unknown_model_is_a_usage_error() {
    let (code, _, err) = run(&["kinematics", "--model", "ur5"], "");
    assert_eq!(code, 2);
    assert!(err.contains("youbot-paper"), "{err}");
}

#[test]
fn a_urdf_chain_answers_with_its_own_joint_count() {
    let ur5e = concat!(env!("CARGO_MANIFEST_DIR"), "/robots/ur5e.urdf");
    let (code, out, err) = run(
        &["kinematics", "--robot-model", ur5e, "--tip-link", "tool0"],
        "{\"q\":[0,0,0,0,0,0]}\n{\"q\":[0,0,0,0,0,0,0,0]}\n",
    );
    assert_eq!(code, 1, "the second line has 8 numbers: {err}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // UR5e's zero pose: tool0 at (a2 + a3, −(d4 + d6), d1 − d5).
    let tip: Vec<f64> = serde_json::from_value(lines[0]["tip"].clone()).unwrap();
    for (got, want) in tip.iter().zip([-0.8172, -0.2329, 0.0628]) {
        assert!((got - want).abs() < 1e-12, "{tip:?}");
    }
    assert_eq!(lines[0]["jacobian"][0].as_array().unwrap().len(), 6);
    let e = lines[1]["error"].as_str().unwrap();
    assert!(e.contains("6 numbers [shoulder_pan_joint"), "{e}");

    let (code, _, err) = run(
        &["kinematics", "--robot-model", ur5e, "--tip-link", "tool9"],
        "",
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("tip link `tool9`") && err.contains("tool0"),
        "{err}"
    );
    let (code, _, err) = run(&["kinematics", "--robot-model", ur5e], "");
    assert_eq!(code, 2, "--tip-link is required with --robot-model: {err}");
}
