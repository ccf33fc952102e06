//! `jservo up` / `jservo down`: the daemon and the simulated plant as background processes,
//! with their logs and PID files in a run directory.
//!
//! `up` returns only when the daemon's loop runs with the plant answering *and* its control
//! service replies, so the next command works at once; a child that exits while `up` waits makes
//! `up` fail at once with that child's own last words. A PID file holds the PID and the
//! process's start time, and `down` signals a PID only while the process with that PID still has
//! that start time: a PID reused by another process is never signalled.

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use jservo_core::supervisor::LoopState;
use jservo_flags::PlantKind;
use jservo_wire::outln;

use crate::cli::{exit, DownArgs, UpArgs};
use crate::command::demo::sibling;
use crate::command::link::Link;
use crate::command::progress::Progress;
use crate::command::{Exit, UsageError};

/// How long `up` waits for daemon and plant to connect.
const START_TIMEOUT: Duration = Duration::from_secs(15);
/// How long `down` waits for a process to stop after SIGINT before it sends SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(10);

/// Where `up` keeps logs and PID files for `robot` unless told otherwise.
pub fn default_run_dir(robot: &str) -> PathBuf {
    runtime_base().join(robot)
}

/// Where run directories live: the user's base directory (`jservo_wire::domain::user_base`:
/// `/run/user/<uid>/jservo`, or a private `/tmp/jservo-<uid>` no other user holds).
fn runtime_base() -> PathBuf {
    jservo_wire::domain::user_base()
        .unwrap_or_else(|_| PathBuf::from(format!("/tmp/jservo-{}", jservo_wire::domain::uid())))
}

/// Makes `dir` and its parent private directories of the user (0700, owner checked, no
/// symlink): nobody else may plant a log symlink or swap a PID file there.
fn private_run_dir(dir: &Path) -> Result<()> {
    let private = |d: &Path| {
        jservo_wire::domain::private_dir(d)
            .map_err(|e| anyhow::Error::from(Exit::new(exit::FAILED, e.0)))
    };
    let base = runtime_base();
    if dir.starts_with(&base) {
        // The default place: the base is made private too.
        private(&base)?;
    } else if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        // A --run-dir of the user's choosing: its parent is theirs to keep as they like.
        fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    private(dir)
}

/// Opens `path` for writing, created `0600`, never through a symlink.
fn create_private(path: &Path) -> std::io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)
}

/// Reads `path`, never through a symlink.
fn read_private(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    use std::os::unix::fs::OpenOptionsExt;
    let mut text = String::new();
    fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
        .open(path)?
        .read_to_string(&mut text)?;
    Ok(text)
}

/// The processes `up` started.
#[derive(Debug)]
pub struct Started {
    /// The daemon.
    pub daemon: Child,
    /// The plant.
    pub plant: Child,
    /// The run directory.
    pub dir: PathBuf,
}

/// What `/proc` says about a PID.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Proc {
    /// No such process (or only its zombie is left).
    Gone,
    /// Alive, started at this many clock ticks after boot.
    Alive(u64),
}

fn proc_state(pid: u32) -> Proc {
    let Ok(stat) = fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return Proc::Gone;
    };
    // `pid (comm) state ppid ...`: comm may hold spaces and parentheses, so split after the
    // last `)`. The start time is field 22, the 20th after the comm.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
        return Proc::Gone;
    };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    match (fields.first(), fields.get(19).and_then(|t| t.parse().ok())) {
        (Some(&"Z") | Some(&"X") | None, _) | (_, None) => Proc::Gone,
        (_, Some(start)) => Proc::Alive(start),
    }
}

fn tail(path: &Path, lines: usize) -> String {
    let text = read_private(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

fn spawn(bin: &Path, args: &[String], log: &Path) -> Result<Child> {
    let out = create_private(log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    use std::os::unix::process::CommandExt;
    Command::new(bin)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        // Its own process group: a Ctrl-C in this terminal does not reach it.
        .process_group(0)
        .spawn()
        .with_context(|| format!("cannot start {}", bin.display()))
}

fn write_pid(path: &Path, child: &Child) -> Result<()> {
    let start = match proc_state(child.id()) {
        Proc::Alive(s) => s,
        Proc::Gone => 0,
    };
    use std::io::Write;
    create_private(path)
        .and_then(|mut f| f.write_all(format!("{} {start}\n", child.id()).as_bytes()))
        .with_context(|| format!("cannot write {}", path.display()))
}

/// Stops `child` (our own: SIGINT, then SIGKILL after `grace`) and reaps it.
fn stop_child(child: &mut Child, grace: Duration) {
    if child.try_wait().ok().flatten().is_some() {
        return;
    }
    // SAFETY: plain syscall on our own child, which has not been reaped.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let until = Instant::now() + grace;
    while Instant::now() < until {
        if child.try_wait().ok().flatten().is_some() {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// Starts daemon and plant for `args` and waits until they are connected and the control
/// service answers.
pub fn start(args: &UpArgs) -> Result<Started> {
    let dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| default_run_dir(&args.shared.robot));
    let kind = args.plant_kind;
    let args = &match kind {
        PlantKind::Franka => franka_up(args, &dir)?,
        // (Its tip source is checked with its flags below.)
        PlantKind::Ros2 => args.clone(),
        PlantKind::Sim => args.clone(),
    };
    // Everything either program would refuse, refused now (usage error, nothing started).
    args.jservod().check().map_err(UsageError)?;
    let described = args.shared.description.load().map_err(UsageError)?;
    if kind == PlantKind::Sim {
        match described {
            Some(robot) => robot
                .start_pose(args.plant.start.as_ref())
                .map(drop)
                .map_err(UsageError)?,
            None => args.plant.youbot_start().map_err(UsageError)?,
        }
        args.plant
            .options()
            .validate()
            .map_err(|e| UsageError(e.to_string()))?;
    }
    let robot = &args.shared.robot;
    let jservod = sibling("jservod")?;
    let plant_bin = sibling("jservo-plant")?;
    let link = Link::new(robot)?;
    if link.status().is_ok() {
        return Err(Exit::new(
            exit::FAILED,
            format!(
                "a jservod already runs for robot `{robot}`; stop it with `jservo down --robot \
                 {robot}`"
            ),
        )
        .into());
    }
    private_run_dir(&dir)?;

    let daemon_log = dir.join("jservod.log");
    let plant_log = dir.join("jservo-plant.log");
    let plant_args = match kind {
        PlantKind::Franka => [vec!["franka".to_owned()], args.plant_franka().to_flags()].concat(),
        PlantKind::Ros2 => {
            let ros2 = args.plant_ros2().map_err(UsageError)?;
            [vec!["ros2".to_owned()], ros2.to_flags()].concat()
        }
        PlantKind::Sim => [vec!["sim".to_owned()], args.plant_sim().to_flags()].concat(),
    };
    let mut started = Started {
        daemon: spawn(&jservod, &args.jservod().to_flags(), &daemon_log)?,
        plant: spawn(&plant_bin, &plant_args, &plant_log)?,
        dir: dir.clone(),
    };
    write_pid(&dir.join("jservod.pid"), &started.daemon)?;
    write_pid(&dir.join("jservo-plant.pid"), &started.plant)?;

    let until = Instant::now() + START_TIMEOUT;
    let mut progress = Progress::start("jservo up");
    loop {
        progress.tick(None, "waiting for daemon and plant to connect");
        for (name, log, exited) in [
            ("jservod", &daemon_log, started.daemon.try_wait()?),
            ("jservo-plant", &plant_log, started.plant.try_wait()?),
        ] {
            if let Some(status) = exited {
                stop_child(&mut started.daemon, STOP_GRACE);
                stop_child(&mut started.plant, STOP_GRACE);
                return Err(Exit::new(
                    exit::FAILED,
                    format!(
                        "{name} exited during start-up ({status}); its log ({}):\n{}",
                        log.display(),
                        tail(log, 10)
                    ),
                )
                .into());
            }
        }
        let running = link
            .status()
            .is_ok_and(|st| st.state() == Ok(LoopState::Running));
        // Our own plant must have said it is ready: a daemon running with some other plant of
        // the robot (ours exiting because that one exists) is no success.
        let ours_ready =
            read_private(&plant_log).is_ok_and(|l| l.contains(jservo_wire::PLANT_READY));
        if running && ours_ready && link.answers() {
            return Ok(started);
        }
        if Instant::now() >= until {
            stop_child(&mut started.daemon, STOP_GRACE);
            stop_child(&mut started.plant, STOP_GRACE);
            return Err(Exit::new(
                exit::FAILED,
                format!(
                    "daemon and plant did not connect within {} s; logs in {}:\n{}\n{}",
                    START_TIMEOUT.as_secs(),
                    dir.display(),
                    tail(&daemon_log, 5),
                    tail(&plant_log, 5)
                ),
            )
            .into());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// `jservo up --plant franka`'s flags for both processes: the FR3's address is needed, and
/// without a --robot-model the daemon runs the shipped FR3 (written into the run directory).
fn franka_up(args: &UpArgs, dir: &Path) -> Result<UpArgs> {
    if args.franka.robot_ip.is_none() {
        return Err(UsageError(
            "--plant franka needs --robot-ip HOST[:PORT], the FR3's address".to_owned(),
        )
        .into());
    }
    args.plant_franka().check().map_err(UsageError)?;
    let mut args = args.clone();
    if args.shared.description.robot_model.is_none() {
        private_run_dir(dir)?;
        let urdf = dir.join("fr3.urdf");
        let mut f = create_private(&urdf)
            .with_context(|| format!("writing the FR3's model to {}", urdf.display()))?;
        std::io::Write::write_all(&mut f, jservo_flags::FR3_URDF.as_bytes())?;
        args.shared.description.robot_model = Some(urdf);
        args.shared.description.tip_link = Some(jservo_flags::FR3_TIP_LINK.to_owned());
    }
    Ok(args)
}

/// `jservo up`.
pub fn up(args: &UpArgs) -> Result<u8> {
    let s = start(args)?;
    let robot = &args.shared.robot;
    outln!("jservo up: robot `{robot}` connected");
    outln!(
        "  jservod       pid {:<8} log {}",
        s.daemon.id(),
        s.dir.join("jservod.log").display()
    );
    outln!(
        "  jservo-plant  pid {:<8} log {}",
        s.plant.id(),
        s.dir.join("jservo-plant.log").display()
    );
    if args.daemon.foxglove.is_some() {
        // The daemon says where it listens (port 0 picks one) before its loop starts.
        let log = std::fs::read_to_string(s.dir.join("jservod.log")).unwrap_or_default();
        if let Some(url) = log
            .lines()
            .find_map(|l| l.split_once("Foxglove live view on ").map(|(_, rest)| rest))
            .and_then(|rest| rest.split_whitespace().next())
        {
            outln!("  live view     {url} (Foxglove: Open connection → Foxglove WebSocket)");
        }
    }
    outln!("  stop with: jservo down --robot {robot}");
    Ok(exit::OK)
}

/// What a PID file leads to.
enum Target {
    /// No PID file, or its process is gone.
    Nothing,
    /// The process `up` started, still running.
    Ours(i32),
}

fn target(path: &Path) -> Result<Target> {
    let text = match read_private(path) {
        Ok(t) => t,
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => {
            return Err(Exit::new(
                exit::FAILED,
                format!(
                    "{} is a symlink, not a PID file of `jservo up`; not signalling anything",
                    path.display()
                ),
            )
            .into())
        }
        Err(_) => return Ok(Target::Nothing),
    };
    let mut words = text.split_whitespace();
    let (Some(Ok(pid)), Some(Ok(start))) = (
        words.next().map(str::parse::<u32>),
        words.next().map(str::parse::<u64>),
    ) else {
        return Err(Exit::new(
            exit::FAILED,
            format!(
                "{} is not a PID file of `jservo up` (expected `PID START-TIME`); not \
                 signalling anything",
                path.display()
            ),
        )
        .into());
    };
    match proc_state(pid) {
        Proc::Gone => Ok(Target::Nothing),
        Proc::Alive(s) if s == start && pid > 1 => Ok(Target::Ours(pid as i32)),
        Proc::Alive(_) => Err(Exit::new(
            exit::FAILED,
            format!(
                "pid {pid} in {} is no longer the process `jservo up` started (that one \
                 exited and the PID was reused); not signalling it",
                path.display()
            ),
        )
        .into()),
    }
}

/// SIGINT, then wait for the process to go away (SIGKILL after `grace`, said on stderr);
/// true if it had to be killed.
fn stop_pid(pid: i32, grace: Duration, progress: &mut Progress, name: &str) -> bool {
    // SAFETY: plain syscall; `pid` was checked to be the process `up` started.
    unsafe { libc::kill(pid, libc::SIGINT) };
    let until = Instant::now() + grace;
    let doing = format!("waiting for {name} (pid {pid}) to stop");
    while proc_state(pid as u32) != Proc::Gone {
        progress.tick(None, &doing);
        if Instant::now() >= until {
            // SAFETY: as above.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            progress.clear();
            eprintln!(
                "jservo down: {name} (pid {pid}) did not stop within {} s of SIGINT (frozen or \
                 stopped?): killed it with SIGKILL{}",
                grace.as_secs(),
                if name == "jservod" {
                    "; the plant's watchdog stopped the robot"
                } else {
                    ""
                }
            );
            return true;
        }
        // Reap it if it is our own child (after `start` in the same process).
        // SAFETY: non-blocking waitpid on a specific pid.
        unsafe { libc::waitpid(pid, std::ptr::null_mut(), libc::WNOHANG) };
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

/// Stops what `up` started in `dir`; returns the daemon's summary from its log (None: nothing
/// was running).
pub fn stop(dir: &Path) -> Result<Option<String>> {
    let daemon = target(&dir.join("jservod.pid"))?;
    let plant = target(&dir.join("jservo-plant.pid"))?;
    let mut any = false;
    let mut progress = Progress::start("jservo down");
    // The plant after the daemon: the daemon's last command is a hold.
    for (t, name) in [(daemon, "jservod"), (plant, "jservo-plant")] {
        if let Target::Ours(pid) = t {
            let _ = stop_pid(pid, STOP_GRACE, &mut progress, name);
            any = true;
        }
    }
    progress.finish();
    let _ = fs::remove_file(dir.join("jservod.pid"));
    let _ = fs::remove_file(dir.join("jservo-plant.pid"));
    if !any {
        return Ok(None);
    }
    let log_file = dir.join("jservod.log");
    let log = read_private(&log_file).unwrap_or_default();
    let summary = log
        .lines()
        .skip_while(|l| !l.starts_with("jservod: stopped"))
        .collect::<Vec<_>>()
        .join("\n");
    if summary.is_empty() {
        // It died (a fatal signal, an error) or was killed: what it said last.
        let lines: Vec<&str> = log.lines().collect();
        let tail = lines[lines.len().saturating_sub(3)..].join("\n");
        return Ok(Some(format!(
            "(none: the daemon did not stop normally; the end of {}:)\n{tail}",
            log_file.display()
        )));
    }
    Ok(Some(summary))
}

/// `jservo down`.
pub fn down(args: &DownArgs) -> Result<u8> {
    let robot = &args.robot.robot;
    let dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| default_run_dir(robot));
    match stop(&dir)? {
        None => Err(Exit::new(
            exit::NO_DAEMON,
            format!(
                "nothing `jservo up` started is running for robot `{robot}` (looked in {})",
                dir.display()
            ),
        )
        .into()),
        Some(summary) => {
            outln!("jservo down: robot `{robot}` stopped; the daemon's summary:\n");
            outln!("{summary}");
            Ok(exit::OK)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proc_knows_this_process_and_not_a_dead_one() {
        let me = std::process::id();
        let Proc::Alive(start) = proc_state(me) else {
            panic!("this process is alive")
        };
        assert!(start > 0);
        let mut child = Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        assert_eq!(proc_state(pid), Proc::Gone);
    }

    #[test]
    fn a_reused_or_garbled_pid_file_is_never_signalled() {
        let dir = std::env::temp_dir().join(format!("jservo-pidtest-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let f = dir.join("x.pid");
        // This test process, but with another start time: a reused PID.
        fs::write(&f, format!("{} 1\n", std::process::id())).unwrap();
        let e = target(&f).err().expect("refused").to_string();
        assert!(e.contains("no longer the process"), "{e}");
        fs::write(&f, "garbage\n").unwrap();
        assert!(target(&f).is_err());
        fs::write(&f, "4000000 5\n").unwrap();
        assert!(matches!(target(&f), Ok(Target::Nothing)));
        let Proc::Alive(start) = proc_state(std::process::id()) else {
            panic!()
        };
        fs::write(&f, format!("{} {start}\n", std::process::id())).unwrap();
        assert!(matches!(target(&f), Ok(Target::Ours(_))));
        let _ = fs::remove_dir_all(dir);
    }
}
