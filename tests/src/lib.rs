//! Helpers for the workspace-level integration tests: find the real binaries, run them as a user
//! would, and read what they print.
//!
//! The binaries are built by `cargo test --workspace` (the `plant` and `client` packages carry
//! integration tests of their own, which makes cargo build their executables before any test
//! runs); they are found next to the test executable's `deps/` directory, or in
//! `$JSERVO_BIN_DIR` when that is set.

pub mod dds;
pub mod franka_sim;
pub mod fuzz;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use jservo_wire::connect::{Connection, Reader};
use jservo_wire::control::Status;
use jservo_wire::Names;

/// How long a test waits for a condition before it fails: generous, because these VMs stall
/// for tens of milliseconds at a time and CI runs tests in parallel on two cores. A test that
/// waits this long has found a bug, not a slow machine.
pub const PATIENCE: Duration = Duration::from_secs(90);

/// Runs the installer `script` (a path in the repository) with `args`, which prints the path of
/// what it installed (a venv) on stdout; panics with its output if it fails.
pub fn install(script: &str, args: &[&str]) -> PathBuf {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(script);
    let out = Command::new(&path)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {script}: {e}"));
    assert!(
        out.status.success(),
        "{script} {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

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

/// Runs `name args...` with `stdin` as its standard input and waits for it (killing it and
/// failing the test if it runs longer than [`PATIENCE`]: a hang is a bug).
pub fn run(name: &str, args: &[&str], stdin: &str) -> Output {
    run_env(name, args, stdin, &[])
}

/// [`run`] with extra environment variables.
pub fn run_env(name: &str, args: &[&str], stdin: &str, env: &[(&str, &str)]) -> Output {
    let mut child = Command::new(bin(name))
        .args(args)
        .envs(env.iter().copied())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
    let mut input = child.stdin.take().expect("stdin");
    let text = stdin.as_bytes().to_vec();
    let feeder = std::thread::spawn(move || {
        let _ = input.write_all(&text);
    });
    let read = |mut pipe: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            let _ = pipe.read_to_end(&mut buf);
            buf
        })
    };
    let out = read(Box::new(child.stdout.take().expect("stdout")));
    let err = read(Box::new(child.stderr.take().expect("stderr")));
    let until = Instant::now() + PATIENCE;
    let status = loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            break s;
        }
        if Instant::now() >= until {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{name} {args:?} still running after {PATIENCE:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let _ = feeder.join();
    Output {
        status,
        stdout: out.join().expect("stdout reader"),
        stderr: err.join().expect("stderr reader"),
    }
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

/// `NAME ARGS...` is refused as a usage error (exit 2) whose message names `says`.
pub fn assert_refused(name: &str, args: &[&str], says: &str) {
    let o = run(name, args, "");
    assert_eq!(code(&o), 2, "{name} {args:?}: {}", stderr(&o));
    assert!(stderr(&o).contains(says), "{name} {args:?}: {}", stderr(&o));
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

/// The path of a robot description shipped in `plant/robots/`.
pub fn robot_file(file: &str) -> String {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../plant/robots")
        .join(file);
    p.to_str().expect("a UTF-8 path").to_owned()
}

/// The number `k` of a JSON summary (panics, showing it, if there is none).
pub fn num(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"))
}

/// A unique robot name for one test: the services of parallel tests never meet.
pub fn robot(tag: &str) -> String {
    let mut name = format!("t{}-{tag}", std::process::id());
    name.truncate(32);
    name
}

/// `jservo replay FILE --json EXTRA...`, which must succeed; its report.
pub fn replay(file: &str, extra: &[&str]) -> serde_json::Value {
    let o = run(
        "jservo",
        &[&["replay", file, "--json"][..], extra].concat(),
        "",
    );
    assert_eq!(
        code(&o),
        0,
        "replay {file} {extra:?}: {}{}",
        stdout(&o),
        stderr(&o)
    );
    serde_json::from_str(stdout(&o).trim())
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", stdout(&o)))
}

/// A robot for one live test: its own robot name, run directory and (if given) domain, the
/// `jservo` commands addressed to it. Dropped while up, it is brought down, so a failed
/// assertion leaves no daemon behind. The one fixture every live test uses.
pub struct Live {
    /// The robot name (the services' prefix).
    pub name: String,
    /// The run directory of `up` and `down` (a scratch directory).
    pub dir: PathBuf,
    /// `JSERVO_DOMAIN` for every command (None: the user's own domain).
    pub domain: Option<String>,
    up: std::cell::Cell<bool>,
}

impl Live {
    /// A fresh name and run directory; nothing started yet.
    pub fn new(tag: &str) -> Live {
        Live {
            name: robot(tag),
            dir: scratch(tag),
            domain: None,
            up: std::cell::Cell::new(false),
        }
    }

    /// [`Live::new`] in the domain `domain` (`JSERVO_DOMAIN`).
    pub fn in_domain(domain: &str, tag: &str) -> Live {
        let mut live = Live::new(tag);
        live.domain = Some(domain.to_owned());
        live
    }

    /// [`Live::new`], then [`Live::up`] with `args`.
    pub fn started(tag: &str, args: &[&str]) -> Live {
        let live = Live::new(tag);
        live.up(args);
        live
    }

    /// The robot was started by other means (`jservo up` inside a network namespace, with
    /// this robot's name and run directory): brought down when `self` is dropped.
    pub fn adopt(&self) {
        self.up.set(true);
    }

    /// `jservo up ARGS...`, which must succeed; its output.
    pub fn up(&self, args: &[&str]) -> String {
        let o = self.jservo(&[&["up"][..], args].concat());
        assert_eq!(code(&o), 0, "up {args:?}: {}{}", stdout(&o), stderr(&o));
        stdout(&o)
    }

    /// `jservo up ARGS...`; the daemon's and the plant's PIDs, or what went wrong.
    pub fn try_up(&self, args: &[&str]) -> Result<(i32, i32), String> {
        let o = self.jservo(&[&["up"][..], args].concat());
        if code(&o) != 0 {
            return Err(format!("up failed: {}{}", stdout(&o), stderr(&o)));
        }
        let pid = |who: &str| {
            stdout(&o)
                .lines()
                .find(|l| l.trim_start().starts_with(who))
                .and_then(|l| l.split_whitespace().nth(2))
                .and_then(|p| p.parse().ok())
                .ok_or_else(|| format!("no {who} pid in {}", stdout(&o)))
        };
        Ok((pid("jservod ")?, pid("jservo-plant ")?))
    }

    /// `jservo ARGS... --robot NAME` (and `--run-dir DIR` for `up` and `down`), in the
    /// robot's domain if it has one.
    pub fn jservo(&self, args: &[&str]) -> Output {
        self.jservo_env(args, &[])
    }

    /// [`Live::jservo`] with more environment variables (`JSERVO_FAULT`, say: `up` passes
    /// them on to both processes).
    pub fn jservo_env(&self, args: &[&str], extra: &[(&str, &str)]) -> Output {
        let dir = self.dir.to_str().expect("a UTF-8 path");
        let first = args.first().copied();
        let mut all: Vec<&str> = args.to_vec();
        all.extend(["--robot", &self.name]);
        if matches!(first, Some("up" | "down")) {
            all.extend(["--run-dir", dir]);
        }
        let mut env: Vec<(&str, &str)> = match &self.domain {
            Some(d) => vec![("JSERVO_DOMAIN", d.as_str())],
            None => Vec::new(),
        };
        env.extend_from_slice(extra);
        let o = run_env("jservo", &all, "", &env);
        match first {
            Some("up") => self.up.set(self.up.get() || code(&o) == 0),
            Some("down") => self.up.set(false),
            _ => {}
        }
        o
    }

    /// `jservo status --json`, which must answer.
    pub fn status(&self) -> serde_json::Value {
        let o = self.jservo(&["status", "--json"]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        serde_json::from_str(stdout(&o).trim())
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", stdout(&o)))
    }

    /// `jservo down`, which must succeed; its summary.
    pub fn down(&self) -> String {
        let o = self.jservo(&["down"]);
        assert_eq!(code(&o), 0, "down: {}{}", stdout(&o), stderr(&o));
        stdout(&o)
    }

    /// The log of `jservod` or `jservo-plant` in the run directory ("" before there is one).
    pub fn log(&self, program: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{program}.log"))).unwrap_or_default()
    }

    /// After `down`: neither loop allocated after warm-up (the daemon's summary, the plant's
    /// log).
    pub fn assert_no_allocations(&self, summary: &str) {
        assert!(
            summary.contains("rt allocations        0 allocs, 0 frees after warm-up"),
            "{summary}"
        );
        let log = self.log("jservo-plant");
        assert!(
            log.contains("loop allocations        0 allocs, 0 frees after warm-up"),
            "{log}"
        );
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        if self.up.get() {
            let _ = self.jservo(&["down"]);
        }
    }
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
        cmd.args(args);
        Proc::spawn_command(cmd, name)
    }

    /// Starts `cmd` (any program: a test peer), named `name` in errors.
    pub fn spawn_command(mut cmd: Command, name: &str) -> Proc {
        let mut child = cmd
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

    /// Waits until a line of stdout or stderr contains `needle` (at most [`PATIENCE`]).
    pub fn expect(&self, needle: &str) {
        let until = Instant::now() + PATIENCE;
        loop {
            let seen = self.out.lock().unwrap().iter().any(|l| l.contains(needle))
                || self.err.lock().unwrap().iter().any(|l| l.contains(needle));
            if seen {
                return;
            }
            assert!(
                Instant::now() < until,
                "no `{needle}` within {PATIENCE:?}.\nstdout:\n{}\nstderr:\n{}",
                self.stdout(),
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends signal `sig` (e.g. `libc::SIGINT`).
    pub fn signal(&self, sig: i32) {
        // SAFETY: plain syscall on our own child's pid.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Waits for the exit (killing it after [`PATIENCE`]) and for its output to be read;
    /// returns the exit code.
    pub fn wait(&mut self) -> i32 {
        let until = Instant::now() + PATIENCE;
        let status = loop {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                break s;
            }
            if Instant::now() >= until {
                let _ = self.child.kill();
                panic!(
                    "still running after {PATIENCE:?}.\nstdout:\n{}\nstderr:\n{}",
                    self.stdout(),
                    self.stderr()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        for r in self.readers.drain(..) {
            let _ = r.join();
        }
        self.status = Some(status);
        status
            .code()
            .unwrap_or_else(|| panic!("killed by a signal.\nstderr:\n{}", self.stderr()))
    }

    /// SIGINT, then wait for the exit; returns the exit code.
    pub fn stop(&mut self) -> i32 {
        self.signal(libc::SIGINT);
        self.wait()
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
        // A count (`steps 1200`) or a value with a prefixed unit (`final error 32.1 µm`), read
        // back in SI units.
        jservo_core::human::parse_si(&line[label.len()..])
            .map(|(v, _)| v)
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

/// A reader of one robot's status blackboard, as `jservo status` reads it.
pub struct StatusReader {
    conn: Connection,
    names: Names,
    reader: Option<Reader<Status>>,
}

impl StatusReader {
    /// For `robot` (nothing is opened until the daemon has created its services).
    pub fn new(robot: &str) -> StatusReader {
        let names = Names::new(robot).expect("robot name");
        let conn = Connection::new(&names, "test-status").expect("iceoryx2 node");
        StatusReader {
            conn,
            names,
            reader: None,
        }
    }

    /// The newest status, if a daemon has published one.
    pub fn get(&mut self) -> Option<Status> {
        if self.reader.is_none() {
            let bb = self.conn.open_blackboard(&self.names.status()).ok()??;
            self.reader = self.conn.reader::<Status>(&bb, &self.names.status()).ok();
        }
        let st = self.reader.as_mut()?.rescan();
        (st.steps > 0).then_some(st)
    }

    /// Polls until `cond` holds for a status newer than the call (at most [`PATIENCE`]); returns
    /// that status. Panics with the last status seen and `what`.
    pub fn wait(&mut self, what: &str, mut cond: impl FnMut(&Status) -> bool) -> Status {
        let since = jservo_wire::monotonic_ns();
        let until = Instant::now() + PATIENCE;
        let mut last = None;
        loop {
            if let Some(st) = self.get() {
                if st.time_ns > since && cond(&st) {
                    return st;
                }
                last = Some(st);
            }
            assert!(
                Instant::now() < until,
                "waited {PATIENCE:?} for {what}; last status: {last:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// Polls `cond` every 10 ms until it holds (at most [`PATIENCE`]); panics with `what`.
pub fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    let until = Instant::now() + PATIENCE;
    while !cond() {
        assert!(Instant::now() < until, "waited {PATIENCE:?} for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The recording channels `docs/recordings.md` lists, in the order the writer adds them (written
/// out here, not taken from the writer, so a renamed channel fails the tests).
pub const RECORDING_TOPICS: [&str; 9] = [
    "/jservo/config",
    "/jservo/input",
    "/jservo/tip",
    "/jservo/joints",
    "/jservo/estimate",
    "/jservo/timing",
    "/jservo/state",
    "/jservo/control",
    "/jservo/event",
];
