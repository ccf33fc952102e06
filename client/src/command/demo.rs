//! `jservo demo`: `up`, the paper's regulation in real time with a progress display, then its
//! tracking scenario, a summary, and `down`. The real daemon and plant processes over shared
//! memory, driven through the same control requests an operator would send. Ctrl-C stops both
//! processes before the demo exits.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use jservo_core::defaults;
use jservo_core::human::si;
use jservo_flags::config::defaults_of;
use jservo_wire::control::{Request, Status};
use jservo_wire::outln;
use serde_json::Value;

use crate::cli::{exit, DemoArgs, UpArgs};
use crate::command::link::Link;
use crate::command::{updown, Exit};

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

fn send(link: &Link, req: &Request) -> Result<()> {
    let r = link.request(req)?;
    if !r.accepted() {
        bail!("the daemon refused a demo step: {}", r.message());
    }
    Ok(())
}

/// Watches the status for `secs`, printing the error once a second; returns the last status.
fn phase(link: &Link, secs: f64, interrupted: &AtomicBool) -> Result<Status> {
    let start = Instant::now();
    let mut next = 0.0;
    let mut st = link.status()?;
    while start.elapsed().as_secs_f64() < secs {
        if interrupted.load(Ordering::Relaxed) {
            bail!(Exit::new(
                exit::INTERRUPTED,
                "interrupted: daemon and plant stopped"
            ));
        }
        st = link.status()?;
        let t = start.elapsed().as_secs_f64();
        if t >= next {
            next += 1.0;
            let bar = ((st.error_m.max(1e-6).log10() + 6.0) * 6.0).clamp(0.0, 48.0) as usize;
            outln!(
                "  t = {t:5.1} s  {:<10} error {:>9}  {}",
                st.state_name(),
                si(st.error_m, "m").to_string(),
                "#".repeat(bar)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(st)
}

/// The demo's settings: `jservo up`'s defaults, the paper's regulation gain, a summary file.
fn up_args(args: &DemoArgs) -> UpArgs {
    let mut up: UpArgs = defaults_of();
    up.shared.robot = args.robot.clone();
    up.shared.no_rt = args.no_rt;
    up.daemon.control.kp = Some([defaults::KP_REGULATION; 3]);
    // The daemon runs in its own directory: it gets the file's absolute name.
    up.daemon.record = args
        .record
        .as_ref()
        .map(|p| std::path::absolute(p).unwrap_or_else(|_| p.clone()));
    up
}

/// Runs the demo; returns the exit code.
pub fn run(args: &DemoArgs) -> Result<u8> {
    let interrupted = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&interrupted))
            .context("installing signal handlers")?;
    }
    let mut up = up_args(args);
    let dir = updown::default_run_dir(&args.robot);
    let summary_path = dir.join("summary.json");
    up.daemon.summary_json = Some(summary_path.clone());
    outln!("jservo demo: jservod + jservo-plant sim as two processes over iceoryx2 shared memory");
    outln!(
        "  robot `{}`, {} Hz, estimator {} (the paper's STKF, covariance bounded)",
        args.robot,
        up.daemon.rate,
        up.daemon.control.estimator
    );
    let started = updown::start(&up)?;
    outln!(
        "  jservod pid {}, jservo-plant pid {}, logs in {}\n",
        started.daemon.id(),
        started.plant.id(),
        started.dir.display()
    );
    let result = (|| -> Result<(Status, Status)> {
        let link = Link::new(&args.robot)?;
        outln!("== regulation: home -> [1, 0.75, 0.25], Kp 0.7 (the paper's Fig. 4-5)");
        send(&link, &Request::Goto(jservo_core::trajectory::PAPER_TARGET))?;
        let reg = phase(&link, args.regulation_s, &interrupted)?;
        outln!("\n== tracking: the paper's double loop, Kp 1.75, with feed-forward (Fig. 7-8)");
        // The path, its gain and the feed-forward in one change, applied in one step.
        let track = Request::TrackPaper(jservo_core::request::PathSettings {
            kp: Some([defaults::KP_TRACKING; 3]),
            feedforward: Some(true),
        });
        send(&link, &track)?;
        let track = phase(&link, args.tracking_s, &interrupted)?;
        Ok((reg, track))
    })();
    // Whatever happened, both processes stop before the demo ends.
    updown::stop(&started.dir)?;
    let (reg, track) = result?;
    let loop_json: Value = std::fs::read_to_string(&summary_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    outln!("\n== summary (figures as `jservo status` and the daemon's summary name them)");
    outln!(
        "  regulation  error_m {} after {:.1} s",
        si(reg.error_m, "m"),
        reg.goal_age_s
    );
    let steady = track
        .steady_rms_error()
        .map_or("-".to_owned(), |v| si(v, "m").to_string());
    outln!(
        "  tracking    steady_rms_error_m {steady} (from {} s after the path started to \
         {:.1} s), error_m {}",
        track.settle_s,
        track.goal_age_s,
        si(track.error_m, "m")
    );
    let n = |k: &str| {
        loop_json[k]
            .as_u64()
            .map_or("?".to_owned(), |v| v.to_string())
    };
    outln!(
        "  loop        steps {}, overruns {}, misses {}, rejected {}, estimator resets {}",
        n("steps"),
        n("overruns"),
        n("misses"),
        n("rejected"),
        n("estimator_resets")
    );
    match loop_json["rt_allocations"].as_object() {
        Some(a) => outln!(
            "  rt allocations {} allocs, {} frees after warm-up (control thread, counted)",
            a["allocs"],
            a["frees"]
        ),
        None => outln!("  rt allocations not measured"),
    }
    for (key, name) in [
        ("wake", "wake-up latency"),
        ("round_trip", "cmd→meas round trip"),
    ] {
        let s = &loop_json["series"][key];
        let p = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
        outln!(
            "  {name:<20} p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs ({} samples)",
            p("p50_us"),
            p("p99_us"),
            p("max_us"),
            s["count"]
        );
    }
    outln!("  (VM timing varies from run to run; the daemon's full summary is in its log)");
    Ok(exit::OK)
}
