//! `jservo demo`: the paper's two experiments in real time, on the real daemon and plant
//! processes over shared memory, with a progress display and a summary at the end.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::thread::JoinHandle;

use anyhow::{bail, Context, Result};

use crate::cli::{exit, DemoArgs};

/// `jservod` or `jservo-plant`, found next to the running `jservo`.
pub fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the jservo executable")?;
    let dir = exe
        .parent()
        .context("the jservo executable has no directory")?;
    let path = dir.join(name);
    if !path.is_file() {
        bail!(
            "{name} not found next to jservo (looked for {}); build the whole workspace: \
             cargo build --release",
            path.display()
        );
    }
    Ok(path)
}

struct Running {
    child: Child,
    stdout: Option<JoinHandle<Vec<String>>>,
}

/// Starts `path args`, echoing its stderr lines prefixed with `tag`, collecting its stdout.
fn start(path: &PathBuf, args: &[String], tag: &'static str) -> Result<Running> {
    let mut child = Command::new(path)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {}", path.display()))?;
    let err = child.stderr.take().expect("piped stderr");
    std::thread::spawn(move || {
        let prefix = format!("{tag}: ");
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            eprintln!("  [{tag}] {}", line.strip_prefix(&prefix).unwrap_or(&line));
        }
    });
    let out = child.stdout.take().expect("piped stdout");
    let stdout = Some(std::thread::spawn(move || {
        BufReader::new(out).lines().map_while(Result::ok).collect()
    }));
    Ok(Running { child, stdout })
}

impl Running {
    fn finish(&mut self) -> Result<(i32, Vec<String>)> {
        let status = self.child.wait()?;
        let out = self
            .stdout
            .take()
            .map(|h| h.join().unwrap_or_default())
            .unwrap_or_default();
        Ok((status.code().unwrap_or(-1), out))
    }

    fn interrupt(&mut self) {
        // SAFETY: plain syscall on our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn value<'a>(lines: &'a [String], label: &str) -> Option<&'a str> {
    lines
        .iter()
        .find(|l| l.starts_with(label))
        .map(|l| l[label.len()..].trim())
}

/// Runs the demo; returns the exit code.
pub fn run(args: &DemoArgs) -> Result<u8> {
    let jservod = sibling("jservod")?;
    let plant_bin = sibling("jservo-plant")?;
    let robot = args.robot.clone();
    let mut common = vec!["--robot".to_owned(), robot.clone(), "--progress".to_owned()];
    if args.no_rt {
        common.push("--no-rt".to_owned());
    }
    let mut plant_args = vec!["sim".to_owned(), "--robot".to_owned(), robot.clone()];
    if args.no_rt {
        plant_args.push("--no-rt".to_owned());
    }

    println!(
        "jservo demo: jservod + jservo-plant sim as two processes over iceoryx2 shared memory"
    );
    println!("  robot `{robot}`, 1 kHz, estimator stkf (the paper's STKF, covariance bounded)\n");
    let mut plant = start(&plant_bin, &plant_args, "jservo-plant")?;

    let phases = [
        (
            "regulation",
            "home -> [1, 0.75, 0.25], Kp 0.7 (the paper's Fig. 4-5)",
            vec![
                "--goto",
                "1,0.75,0.25",
                "--duration",
                &args.regulation_s.to_string(),
            ]
            .into_iter()
            .map(String::from)
            .collect::<Vec<_>>(),
        ),
        (
            "tracking",
            "the paper's double loop, Kp 1.75, with feed-forward (Fig. 7-8)",
            vec![
                "--track",
                "paper",
                "--duration",
                &args.tracking_s.to_string(),
            ]
            .into_iter()
            .map(String::from)
            .collect(),
        ),
    ];
    let mut results = Vec::new();
    for (name, what, extra) in &phases {
        println!("== {name}: {what}");
        let mut argv = common.clone();
        argv.extend(extra.iter().cloned());
        let mut daemon = start(&jservod, &argv, "jservod")?;
        let (code, out) = daemon.finish()?;
        if code != 0 {
            plant.interrupt();
            bail!("jservod exited with code {code} during {name}");
        }
        println!();
        for l in &out {
            println!("  {l}");
        }
        println!();
        results.push((*name, out));
    }
    plant.interrupt();
    let (_, plant_out) = plant.finish()?;

    println!("== summary");
    for (name, out) in &results {
        println!(
            "  {name:<11} final error {:>12}   rms error after 1 s {:>12}   overruns {:>4} of {} steps   misses {}",
            value(out, "final error").unwrap_or("?"),
            value(out, "rms error after 1 s").unwrap_or("?"),
            value(out, "overruns").unwrap_or("?"),
            value(out, "steps").unwrap_or("?"),
            value(out, "missed measurements").unwrap_or("?"),
        );
        if let Some(line) = out.iter().find(|l| l.starts_with("wake-up latency")) {
            println!("              {line}");
        }
        if let Some(line) = out.iter().find(|l| l.starts_with("cmd→meas round trip")) {
            println!("              {line}");
        }
        if let Some(v) = value(out, "rt allocations") {
            println!("              control-thread allocations: {v}");
        }
    }
    if let Some(v) = value(&plant_out, "  loop allocations") {
        println!("  plant loop allocations: {v}");
    }
    println!(
        "  (timing columns: p50 p90 p99 p99.9 p99.99 max count, µs; VM figures vary run to run)"
    );
    Ok(exit::OK)
}
