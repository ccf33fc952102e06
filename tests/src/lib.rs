//! Helpers for the workspace-level integration tests: find the real binaries, run them as a user
//! would, and read what they print.
//!
//! The binaries are built by `cargo test --workspace` (the `plant` and `client` packages carry
//! integration tests of their own, which makes cargo build their executables before any test
//! runs); they are found next to the test executable's `deps/` directory, or in
//! `$JSERVO_BIN_DIR` when that is set.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

/// Path of one of the project's executables (`jservo`, `jservo-plant`, `jservod`).
pub fn bin(name: &str) -> PathBuf {
    let dir = match std::env::var_os("JSERVO_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => {
            let exe = std::env::current_exe().expect("test executable path");
            // target/<profile>/deps/<test> → target/<profile>
            exe.parent()
                .and_then(|deps| deps.parent())
                .expect("target directory")
                .to_path_buf()
        }
    };
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not found: run the tests with `cargo test --workspace` (it builds the binaries) \
         or point JSERVO_BIN_DIR at them",
        path.display()
    );
    path
}

/// Runs `name args...` with `stdin` as its standard input and waits for it.
pub fn run(name: &str, args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(bin(name))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(stdin.as_bytes())
        .expect("write stdin");
    child.wait_with_output().expect("wait")
}

/// Standard output as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Standard error as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The exit code (panics if the process was killed by a signal).
pub fn code(o: &Output) -> i32 {
    o.status
        .code()
        .unwrap_or_else(|| panic!("killed by a signal; stderr: {}", stderr(o)))
}

/// `jservo sim ... --json`, parsed. Asserts the run did not fail to start.
pub fn sim_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["sim", "--json"];
    all.extend_from_slice(args);
    let o = run("jservo", &all, "");
    assert!(
        code(&o) == 0 || code(&o) == 4,
        "jservo {all:?} exited {}: {}",
        code(&o),
        stderr(&o)
    );
    serde_json::from_str(stdout(&o).trim())
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", stdout(&o)))
}

/// A fresh scratch directory under the system temp dir, unique per test.
pub fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("jservo-test-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}
