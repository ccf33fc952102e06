//! `jservo demo`: `up`, the paper's regulation in real time with a progress display, then its
//! tracking scenario, a summary, and `down`. The real daemon and plant processes over shared
//! memory, driven through the same control requests an operator would send.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use jservo_wire::control::{code, kind, ControlRequest, Status};

use crate::cli::{exit, DemoArgs, PlantArgs, UpArgs};
use crate::command::link::Link;
use crate::command::updown;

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
             cargo build --release --workspace",
            path.display()
        );
    }
    Ok(path)
}

fn send(link: &Link, req: ControlRequest) -> Result<()> {
    let r = link.request(req)?;
    if r.code != code::ACCEPTED {
        bail!("the daemon refused a demo step: {}", r.message());
    }
    Ok(())
}

/// Watches the status for `secs`, printing the error once a second; returns the last status.
fn phase(link: &Link, secs: f64) -> Result<Status> {
    let start = Instant::now();
    let mut next = 0.0;
    let mut st = link.status()?;
    while start.elapsed().as_secs_f64() < secs {
        st = link.status()?;
        let t = start.elapsed().as_secs_f64();
        if t >= next {
            next += 1.0;
            let bar = ((st.error_m.max(1e-6).log10() + 6.0) * 6.0).clamp(0.0, 48.0) as usize;
            println!(
                "  t = {t:5.1} s  {:<10} error {:.3e} m  {}",
                st.state_name(),
                st.error_m,
                "#".repeat(bar)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(st)
}

/// Runs the demo; returns the exit code.
pub fn run(args: &DemoArgs) -> Result<u8> {
    let up = UpArgs {
        robot: args.robot.clone(),
        rate: 1000,
        estimator: jservo_daemon::estimator::EstimatorKind::Stkf,
        goto: None,
        track_paper: false,
        kp: Some([0.7; 3]),
        feedforward: false,
        nominal_model: jservo_plant::ModelKind::YoubotPaper,
        no_rt: args.no_rt,
        watchdog_ms: 20,
        plant: PlantArgs::default(),
        seed: 1,
        run_dir: None,
    };
    println!(
        "jservo demo: jservod + jservo-plant sim as two processes over iceoryx2 shared memory"
    );
    println!(
        "  robot `{}`, 1 kHz, estimator stkf (the paper's STKF, covariance bounded)",
        args.robot
    );
    let started = updown::start(&up)?;
    println!(
        "  jservod pid {}, jservo-plant pid {}, logs in {}\n",
        started.daemon_pid,
        started.plant_pid,
        started.dir.display()
    );
    let result = (|| -> Result<(Status, Status)> {
        let link = Link::new(&args.robot)?;
        println!("== regulation: home -> [1, 0.75, 0.25], Kp 0.7 (the paper's Fig. 4-5)");
        send(&link, ControlRequest::new(kind::GOTO, &[1.0, 0.75, 0.25]))?;
        let reg = phase(&link, args.regulation_s)?;
        println!("\n== tracking: the paper's double loop, Kp 1.75, with feed-forward (Fig. 7-8)");
        send(&link, ControlRequest::new(kind::GAINS, &[1.75; 3]))?;
        send(&link, ControlRequest::new(kind::FEEDFORWARD, &[1.0]))?;
        send(&link, ControlRequest::new(kind::TRACK_PAPER, &[]))?;
        let track = phase(&link, args.tracking_s)?;
        Ok((reg, track))
    })();
    let summary = updown::stop(&started.dir)?.unwrap_or_default();
    let (reg, track) = result?;
    println!("\n== the daemon's shutdown summary\n");
    for l in summary.lines() {
        println!("  {l}");
    }
    println!("\n== summary");
    println!(
        "  regulation  final error {:.3e} m after {:.1} s",
        reg.error_m, reg.goal_age_s
    );
    println!(
        "  tracking    RMS error after the first second {:.3e} m, final error {:.3e} m",
        track.rms_error_since_goal_m, track.error_m
    );
    println!(
        "  loop        {} steps, {} overruns, {} missed measurements, {} estimator resets",
        track.steps, track.overruns, track.misses, track.resets
    );
    for l in summary.lines() {
        if l.starts_with("wake-up latency")
            || l.starts_with("cmd→meas")
            || l.starts_with("rt allocations")
        {
            println!("  {l}");
        }
    }
    println!(
        "  (timing columns: p50 p90 p99 p99.9 p99.99 max count, µs; VM figures vary run to run)"
    );
    Ok(exit::OK)
}
