//! `jservod` as a process: help teaches, bad flags are usage errors (exit 2), and so is a bad
//! target, refused before anything starts.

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
fn bad_flags_and_unreachable_targets_are_usage_errors() {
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
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8(o.stderr).unwrap();
    assert!(err.contains("below the floor"), "{err}");
    let o = jservod(&["--robot", "bad/name"]);
    assert_eq!(o.status.code(), Some(2), "a bad name is a usage error");
    assert!(String::from_utf8(o.stderr).unwrap().contains("robot name"));
}

#[test]
fn a_config_file_is_read_and_its_mistakes_are_usage_errors() {
    let dir = std::env::temp_dir().join(format!("jservod-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    for (text, want) in [
        ("rate = 500\nnosie-m = 1\n", "unknown key `nosie-m`"),
        ("rate = 5\n", "key `rate`"),
        ("goto = [1, 0, -0.5]\n", "below the floor"),
    ] {
        std::fs::write(&file, text).unwrap();
        let o = jservod(&[
            "--config",
            file.to_str().unwrap(),
            "--robot",
            "never-started",
        ]);
        let err = String::from_utf8(o.stderr).unwrap();
        assert_eq!(o.status.code(), Some(2), "{text}: {err}");
        assert!(err.contains(want), "{text}: {err}");
        if want != "below the floor" {
            assert!(err.contains("bad.toml"), "names the file: {err}");
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}
