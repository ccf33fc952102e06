//! `jservo up` / `jservo down`: the daemon and the simulated plant as background processes,
//! with their logs and PID files in a run directory.

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

use crate::cli::{exit, UpArgs};
use crate::command::demo::sibling;
use crate::command::link::Link;
use crate::command::Exit;

/// Where `up` keeps logs and PID files for `robot` unless told otherwise.
pub fn default_run_dir(robot: &str) -> PathBuf {
    // SAFETY: plain syscall.
    let uid = unsafe { libc::getuid() };
    std::env::temp_dir()
        .join(format!("jservo-{uid}"))
        .join(robot)
}

/// The processes `up` started.
#[derive(Debug)]
pub struct Started {
    /// The daemon's PID.
    pub daemon_pid: u32,
    /// The plant's PID.
    pub plant_pid: u32,
    /// The run directory.
    pub dir: PathBuf,
}

fn alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks for existence.
    pid > 0 && unsafe { libc::kill(pid, 0) } == 0
}

fn tail(path: &Path, lines: usize) -> String {
    let text = fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

fn spawn(bin: &Path, args: &[String], log: &Path) -> Result<u32> {
    let out = File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    let child = {
        use std::os::unix::process::CommandExt;
        Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            // Its own process group: a Ctrl-C in this terminal does not reach it.
            .process_group(0)
            .spawn()
            .with_context(|| format!("cannot start {}", bin.display()))?
    };
    Ok(child.id())
}

/// Starts daemon and plant for `args`, waits until they are connected.
pub fn start(args: &UpArgs) -> Result<Started> {
    let jservod = sibling("jservod")?;
    let plant = sibling("jservo-plant")?;
    let link = Link::new(&args.robot)?;
    if link.status().is_ok() {
        return Err(Exit::new(
            exit::FAILED,
            format!(
                "a jservod already runs for robot `{}`; stop it with `jservo down --robot {}`",
                args.robot, args.robot
            ),
        )
        .into());
    }
    let dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| default_run_dir(&args.robot));
    fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;

    let mut p = vec![
        "sim".to_owned(),
        "--robot".to_owned(),
        args.robot.clone(),
        "--watchdog-ms".to_owned(),
        args.watchdog_ms.to_string(),
        "--seed".to_owned(),
        args.seed.to_string(),
    ];
    p.extend(args.plant.to_flags());
    let mut d = vec![
        "--robot".to_owned(),
        args.robot.clone(),
        "--rate".to_owned(),
        args.rate.to_string(),
        "--estimator".to_owned(),
        args.estimator.to_string(),
        "--nominal-model".to_owned(),
        args.nominal_model.to_string(),
    ];
    if let Some(g) = args.goto {
        d.push("--goto".to_owned());
        d.push(g.map(|v| v.to_string()).join(","));
    }
    if args.track_paper {
        d.extend(["--track".to_owned(), "paper".to_owned()]);
    }
    if let Some(k) = args.kp {
        d.push("--kp".to_owned());
        d.push(k.map(|v| v.to_string()).join(","));
    }
    if args.feedforward {
        d.push("--feedforward".to_owned());
    }
    if args.no_rt {
        d.push("--no-rt".to_owned());
        p.push("--no-rt".to_owned());
    }
    let daemon_log = dir.join("jservod.log");
    let plant_log = dir.join("jservo-plant.log");
    let daemon_pid = spawn(&jservod, &d, &daemon_log)?;
    let plant_pid = spawn(&plant, &p, &plant_log)?;
    fs::write(dir.join("jservod.pid"), daemon_pid.to_string())?;
    fs::write(dir.join("jservo-plant.pid"), plant_pid.to_string())?;

    let until = Instant::now() + Duration::from_secs(15);
    loop {
        for (pid, name, log) in [
            (daemon_pid, "jservod", &daemon_log),
            (plant_pid, "jservo-plant", &plant_log),
        ] {
            if !alive(pid as i32) {
                let _ = stop_pid(daemon_pid as i32, Duration::from_secs(5));
                let _ = stop_pid(plant_pid as i32, Duration::from_secs(5));
                return Err(Exit::new(
                    exit::FAILED,
                    format!(
                        "{name} exited during start-up; its log ({}):\n{}",
                        log.display(),
                        tail(log, 10)
                    ),
                )
                .into());
            }
        }
        if let Ok(st) = link.status() {
            if st.state == 1 {
                break;
            }
        }
        if Instant::now() >= until {
            let _ = stop_pid(daemon_pid as i32, Duration::from_secs(5));
            let _ = stop_pid(plant_pid as i32, Duration::from_secs(5));
            return Err(Exit::new(
                exit::FAILED,
                format!(
                    "daemon and plant did not connect within 15 s; logs in {}",
                    dir.display()
                ),
            )
            .into());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(Started {
        daemon_pid,
        plant_pid,
        dir,
    })
}

/// `jservo up`.
pub fn up(args: &UpArgs) -> Result<u8> {
    let s = start(args)?;
    println!("jservo up: robot `{}` connected", args.robot);
    println!(
        "  jservod       pid {:<8} log {}",
        s.daemon_pid,
        s.dir.join("jservod.log").display()
    );
    println!(
        "  jservo-plant  pid {:<8} log {}",
        s.plant_pid,
        s.dir.join("jservo-plant.log").display()
    );
    println!("  stop with: jservo down --robot {}", args.robot);
    Ok(exit::OK)
}

/// SIGINT, then wait for the process to go away (SIGKILL after `grace`). True if it was alive.
fn stop_pid(pid: i32, grace: Duration) -> bool {
    if !alive(pid) {
        return false;
    }
    // SAFETY: plain syscall.
    unsafe { libc::kill(pid, libc::SIGINT) };
    let until = Instant::now() + grace;
    while alive(pid) && Instant::now() < until {
        // Reap it if it is our own child (after `start` in the same process).
        // SAFETY: non-blocking waitpid on a specific pid.
        unsafe { libc::waitpid(pid, std::ptr::null_mut(), libc::WNOHANG) };
        std::thread::sleep(Duration::from_millis(20));
    }
    if alive(pid) {
        // SAFETY: plain syscall.
        unsafe { libc::kill(pid, libc::SIGKILL) };
    }
    true
}

fn read_pid(path: &Path) -> Option<i32> {
    fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// Stops what `up` started for `robot` in `dir`; returns the daemon's summary from its log.
pub fn stop(dir: &Path) -> Result<Option<String>> {
    let dpid = read_pid(&dir.join("jservod.pid"));
    let ppid = read_pid(&dir.join("jservo-plant.pid"));
    let daemon = dpid.is_some_and(|p| stop_pid(p, Duration::from_secs(10)));
    // The plant after the daemon: the daemon's last command is a hold.
    let plant = ppid.is_some_and(|p| stop_pid(p, Duration::from_secs(10)));
    let _ = fs::remove_file(dir.join("jservod.pid"));
    let _ = fs::remove_file(dir.join("jservo-plant.pid"));
    if !daemon && !plant {
        return Ok(None);
    }
    let log = fs::read_to_string(dir.join("jservod.log")).unwrap_or_default();
    let summary = log
        .lines()
        .skip_while(|l| !l.starts_with("jservod: stopped"))
        .collect::<Vec<_>>()
        .join("\n");
    Ok(Some(summary))
}

/// `jservo down`.
pub fn down(args: &crate::cli::DownArgs) -> Result<u8> {
    let robot = &args.robot;
    jservo_wire::Names::new(robot).map_err(|e| crate::command::UsageError(e.to_string()))?;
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
            println!("jservo down: robot `{robot}` stopped; the daemon's summary:\n");
            println!("{summary}");
            Ok(exit::OK)
        }
    }
}
