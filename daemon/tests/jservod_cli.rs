//! `jservod` as a process: help teaches, bad flags are usage errors (exit 2), and a bad target
//! is refused before anything starts.

use std::process::Command;

fn jservod(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_jservod"))
        .args(args)
        .output()
        .expect("run jservod")
}

#[test]
fn help_documents_the_flags_and_exit_codes() {
    let o = jservod(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    for word in [
        "--rate",
        "--goto",
        "--track",
        "--no-rt",
        "--hgrm-dir",
        "--lost-after",
        "Exit codes",
    ] {
        assert!(text.contains(word), "--help lacks {word}");
    }
}

#[test]
fn bad_flags_exit_2_and_unreachable_targets_exit_1() {
    for args in [
        &["--rate", "5"][..],
        &["--goto", "1,2"],
        &["--kp", "nan"],
        &["--robot"],
    ] {
        let o = jservod(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
    }
    let o = jservod(&["--robot", "never-started", "--goto", "1,0,-0.5"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8(o.stderr).unwrap();
    assert!(err.contains("below the floor"), "{err}");
    let o = jservod(&["--robot", "bad/name"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8(o.stderr).unwrap().contains("robot name"));
}
