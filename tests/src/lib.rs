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

/// A unique robot name for one test: the services of parallel tests never meet.
pub fn robot(tag: &str) -> String {
    let mut name = format!("t{}-{tag}", std::process::id());
    name.truncate(32);
    name
}

/// A running project process whose output is collected line by line as it comes.
pub struct Proc {
    child: std::process::Child,
    out: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    err: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    readers: Vec<std::thread::JoinHandle<()>>,
    status: Option<std::process::ExitStatus>,
}

fn collect(
    pipe: impl std::io::Read + Send + 'static,
    into: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(pipe).lines().map_while(Result::ok) {
            into.lock().unwrap().push(line);
        }
    })
}

impl Proc {
    /// Starts `prefix... bin args...` (prefix e.g. `setpriv ...`; empty for none).
    pub fn spawn_with(prefix: &[&str], name: &str, args: &[&str]) -> Proc {
        let path = bin(name);
        let mut cmd = match prefix.split_first() {
            Some((first, rest)) => {
                let mut c = Command::new(first);
                c.args(rest).arg(&path);
                c
            }
            None => Command::new(&path),
        };
        let mut child = cmd
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        let out = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let err = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let readers = vec![
            collect(child.stdout.take().unwrap(), out.clone()),
            collect(child.stderr.take().unwrap(), err.clone()),
        ];
        Proc {
            child,
            out,
            err,
            readers,
            status: None,
        }
    }

    /// Starts `bin args...`.
    pub fn spawn(name: &str, args: &[&str]) -> Proc {
        Proc::spawn_with(&[], name, args)
    }

    /// The process id.
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Standard error so far.
    pub fn stderr(&self) -> String {
        self.err.lock().unwrap().join("\n")
    }

    /// Standard output so far.
    pub fn stdout(&self) -> String {
        self.out.lock().unwrap().join("\n")
    }

    /// Waits until a line of stdout or stderr contains `needle`. Panics after `secs`.
    pub fn expect(&self, needle: &str, secs: f64) {
        let until = std::time::Instant::now() + std::time::Duration::from_secs_f64(secs);
        loop {
            let seen = self.out.lock().unwrap().iter().any(|l| l.contains(needle))
                || self.err.lock().unwrap().iter().any(|l| l.contains(needle));
            if seen {
                return;
            }
            assert!(
                std::time::Instant::now() < until,
                "no `{needle}` within {secs} s.\nstdout:\n{}\nstderr:\n{}",
                self.stdout(),
                self.stderr()
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// Sends signal `sig` (e.g. `libc::SIGINT`).
    pub fn signal(&self, sig: i32) {
        // SAFETY: plain syscall on our own child's pid.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Waits for the exit (killing it after `secs`) and for its output to be read; returns the
    /// exit code.
    pub fn wait(&mut self, secs: f64) -> i32 {
        let until = std::time::Instant::now() + std::time::Duration::from_secs_f64(secs);
        let status = loop {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                break s;
            }
            if std::time::Instant::now() >= until {
                let _ = self.child.kill();
                panic!(
                    "still running after {secs} s.\nstdout:\n{}\nstderr:\n{}",
                    self.stdout(),
                    self.stderr()
                );
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        for r in self.readers.drain(..) {
            let _ = r.join();
        }
        self.status = Some(status);
        status
            .code()
            .unwrap_or_else(|| panic!("killed by a signal.\nstderr:\n{}", self.stderr()))
    }

    /// SIGKILL, and reap.
    pub fn kill9(&mut self) {
        self.signal(libc::SIGKILL);
        let _ = self.child.wait();
        self.status = Some(self.child.wait().expect("wait"));
    }

    /// The number after `label` in a `label   value` line of stdout (the daemon's summary).
    pub fn summary_value(&self, label: &str) -> f64 {
        let out = self.stdout();
        let line = out
            .lines()
            .find(|l| l.starts_with(label))
            .unwrap_or_else(|| panic!("no `{label}` line in:\n{out}"));
        line[label.len()..]
            .split_whitespace()
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no number in `{line}`"))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.status.is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
