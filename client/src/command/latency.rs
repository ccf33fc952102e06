//! `jservo bench latency`: the product's timing next to baselines measured in the same run, with
//! the same real-time settings: a cyclictest-style timer loop (and Debian's `cyclictest` when
//! installed), a raw iceoryx2 ping-pong between two processes over the same blackboards and
//! wake-up events as daemon and plant, then `jservod` + `jservo-plant sim` tracking the paper's
//! path, with and without the spin wake-up. A benchmark: it measures and reports, it asserts
//! nothing.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use hdrhistogram::Histogram;
use jservo_flags::config::defaults_of;
use jservo_flags::{JservodArgs, PlantSimArgs, TrackArg};
use jservo_wire::connect::{self, Connection};
use jservo_wire::hist::{hgrm, histogram, percentiles_us, SentRing};
use jservo_wire::rt::{self, RtOptions};
use jservo_wire::{
    monotonic_ns, outln, report, wait_readable, Command as Cmd, Measurement, Mode, Names,
};
use serde_json::{json, Value};

use crate::cli::{exit, LatencyArgs, Placement, PongArgs};
use crate::command::demo::sibling;

/// Percentiles as JSON, µs, under the keys every JSON uses.
fn series_json(h: &Histogram<u64>) -> Value {
    report::series(&jservo_wire::hist::report(h))
}

/// Runs `f(deadline, period)` once per period for `duration_s` on a thread with `rt`; returns
/// the wake-up histogram and the number of missed deadlines (re-synchronised like the daemon).
fn paced<F>(
    rate: u32,
    duration_s: f64,
    rt_opts: RtOptions,
    mut f: F,
) -> Result<(Histogram<u64>, u64)>
where
    F: FnMut() + Send + 'static,
{
    let period = 1_000_000_000 / u64::from(rate);
    let steps = (duration_s * f64::from(rate)) as u64;
    std::thread::Builder::new()
        .name("jservo-bench".into())
        .spawn(move || {
            let _ = rt::setup_current_thread(&rt_opts);
            let mut h = histogram();
            let mut missed = 0;
            let mut deadline = monotonic_ns() + period;
            for _ in 0..steps {
                rt::sleep_until(deadline);
                h.saturating_record(monotonic_ns().saturating_sub(deadline));
                f();
                let (next, overran) = rt::next_deadline(deadline, period, monotonic_ns());
                deadline = next;
                missed += u64::from(overran);
            }
            (h, missed)
        })?
        .join()
        .map_err(|_| anyhow::anyhow!("benchmark thread panicked"))
}

/// Debian's cyclictest with the same rate, priority and CPU, if installed.
fn cyclictest(
    rate: u32,
    duration_s: f64,
    priority: u8,
    cpu: usize,
) -> Option<(Histogram<u64>, u64)> {
    let loops = (duration_s * f64::from(rate)) as u64;
    let out = Command::new("cyclictest")
        .args([
            "-m",
            "--laptop", // do not hold /dev/cpu_dma_latency: our loops do not either
            "-q",
            "-t",
            "1",
            "-p",
            &priority.to_string(),
            "-a",
            &cpu.to_string(),
            "-i",
            &(1_000_000 / rate).to_string(),
            "-l",
            &loops.to_string(),
            "-h",
            "20000",
        ])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let mut h = histogram();
    let mut overflow = 0;
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let mut parts = line.split_whitespace();
        if let (Some(a), Some(b)) = (parts.next(), parts.next()) {
            if let (Ok(us), Ok(n)) = (a.parse::<u64>(), b.parse::<u64>()) {
                if n > 0 {
                    h.saturating_record_n(us.max(1) * 1000, n);
                }
            }
        }
        if let Some(v) = line.strip_prefix("# Histogram Overflows:") {
            overflow = v.trim().parse().unwrap_or(0);
        }
    }
    if overflow > 0 {
        h.saturating_record_n(20_000_000, overflow);
    }
    Some((h, overflow))
}

/// `jservo bench pong`: the far end of the ping-pong baseline (a hidden helper process).
pub fn pong(args: &PongArgs) -> Result<u8> {
    let names = Names::new(&args.robot).map_err(|e| anyhow::anyhow!("{e}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [libc::SIGINT, libc::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let conn = Connection::new(&names, "bench-pong")?;
    let meas_bb = conn.blackboard(&names.measurement(), Measurement::NONE)?;
    let cmd_bb = conn.blackboard(&names.command(), Cmd::NONE)?;
    let writer = conn.writer::<Measurement>(&meas_bb, &names.measurement())?;
    let mut reader = conn.reader::<Cmd>(&cmd_bb, &names.command())?;
    let listener = conn.listener(&conn.event(&names.command_event())?)?;
    let fd = connect::listener_fd(&listener);
    let _ = rt::setup_current_thread(&RtOptions {
        disabled: args.no_rt,
        priority: args.priority,
        cpu: args.cpu,
    });
    outln!("ready");
    let mut last = (0, 0);
    let mut seq = 0;
    while !stop.load(Ordering::Relaxed) {
        wait_readable(fd, 20_000_000);
        connect::drain(&listener);
        let mut c = reader.get();
        if (c.epoch, c.seq) == last {
            c = reader.rescan();
        }
        if c.seq != 0 && (c.epoch, c.seq) != last {
            last = (c.epoch, c.seq);
            seq += 1;
            let mut m = Measurement::NONE;
            m.seq = seq;
            m.cmd_seq = c.seq;
            m.cmd_epoch = c.epoch;
            m.joints = c.joints;
            m.time_ns = monotonic_ns();
            writer.update_with_copy(m);
        }
    }
    Ok(exit::OK)
}

fn cpus(placement: Placement) -> (usize, usize) {
    match placement {
        Placement::SameCore => (0, 0),
        Placement::Split => (0, 1),
    }
}

/// The raw iceoryx2 round trip: command written → pong's answer time.
fn ping_pong(args: &LatencyArgs, placement: Placement, tag: &str) -> Result<(Histogram<u64>, u64)> {
    let (c0, c1) = cpus(placement);
    let robot = format!("bench{}-{tag}", std::process::id());
    let mut child = Command::new(std::env::current_exe()?)
        .args([
            "bench",
            "pong",
            "--robot",
            &robot,
            "--cpu",
            &c1.to_string(),
            "--priority",
        ])
        .arg((args.priority.saturating_sub(1)).max(1).to_string())
        .args(if args.no_rt { &["--no-rt"][..] } else { &[] })
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("starting the pong process")?;
    {
        use std::io::BufRead;
        let mut line = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap()).read_line(&mut line)?;
        if line.trim() != "ready" {
            bail!("the pong process did not start");
        }
    }
    let rate = args.rate;
    let period = 1_000_000_000 / u64::from(rate);
    let rt_opts = RtOptions {
        disabled: args.no_rt,
        priority: args.priority,
        cpu: Some(c0),
    };
    let duration = args.duration;
    let result = std::thread::spawn(move || -> Result<(Histogram<u64>, u64)> {
        let names = Names::new(&robot).map_err(|e| anyhow::anyhow!("{e}"))?;
        let conn = Connection::new(&names, "bench-ping")?;
        let cmd_bb = conn.blackboard(&names.command(), Cmd::NONE)?;
        let meas_bb = conn.blackboard(&names.measurement(), Measurement::NONE)?;
        let writer = conn.writer::<Cmd>(&cmd_bb, &names.command())?;
        let mut reader = conn.reader::<Measurement>(&meas_bb, &names.measurement())?;
        let notifier = conn.notifier(&conn.event(&names.command_event())?)?;
        let _ = rt::setup_current_thread(&rt_opts);
        let mut rtt = histogram();
        let mut sent = SentRing::default();
        let mut seq = 0u64;
        let mut deadline = monotonic_ns() + period;
        let mut missed = 0;
        for _ in 0..(duration * f64::from(rate)) as u64 {
            rt::sleep_until(deadline);
            let mut m = reader.get();
            if m.cmd_epoch != writer.epoch() {
                m = reader.rescan();
            }
            if m.cmd_epoch == writer.epoch() {
                if let Some(t) = sent.answered(m.cmd_seq, m.time_ns) {
                    rtt.saturating_record(t);
                }
            }
            seq += 1;
            let now = monotonic_ns();
            writer.update_with_copy(Cmd::new(seq, now, period, Mode::Hold, [0.0; 8]));
            connect::notify(&notifier);
            sent.sent(seq, now);
            let (next, overran) = rt::next_deadline(deadline, period, monotonic_ns());
            deadline = next;
            missed += u64::from(overran);
        }
        Ok((rtt, missed))
    })
    .join()
    .map_err(|_| anyhow::anyhow!("ping thread panicked"))?;
    // SAFETY: plain syscall on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let _ = child.wait();
    result
}

/// `jservod` + `jservo-plant sim` tracking the paper's path (recording every step to
/// `out/product-TAG.mcap` if `record`); returns jservod's summary JSON.
fn product(
    args: &LatencyArgs,
    placement: Placement,
    spin_us: u64,
    out: &Path,
    tag: &str,
    record: bool,
) -> Result<Value> {
    let (c0, c1) = cpus(placement);
    let robot = format!("bench{}-{tag}", std::process::id());
    let json_path = out.join(format!("product-{tag}.json"));
    let mut plant: PlantSimArgs = defaults_of();
    plant.shared.robot = robot.clone();
    plant.shared.no_rt = args.no_rt;
    plant.shared.description = args.description.clone();
    plant.process.plant_cpu = Some(c1);
    plant.process.plant_priority = args.priority.saturating_sub(1).max(1);
    let mut daemon: JservodArgs = defaults_of();
    daemon.shared = plant.shared.clone();
    let d = &mut daemon.daemon;
    if args.description.robot_model.is_none() {
        d.track = Some(TrackArg::Paper);
    }
    d.rate = args.rate;
    d.duration = Some(args.duration);
    d.cpu = Some(c0);
    d.priority = args.priority;
    d.spin_us = spin_us;
    d.summary_json = Some(json_path.clone());
    d.hgrm_dir = Some(out.join(format!("product-{tag}")));
    if record {
        let file = out.join(format!("product-{tag}.mcap"));
        let _ = std::fs::remove_file(&file);
        d.record = Some(file);
    }
    let mut plant = Command::new(sibling("jservo-plant")?)
        .arg("sim")
        .args(plant.to_flags())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let status = Command::new(sibling("jservod")?)
        .args(daemon.to_flags())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()?;
    // SAFETY: plain syscall on our own child.
    unsafe { libc::kill(plant.id() as i32, libc::SIGINT) };
    let _ = plant.wait();
    if !status.success() {
        bail!("jservod failed ({status}) in the {tag} run");
    }
    let text = std::fs::read_to_string(&json_path)?;
    Ok(serde_json::from_str(&text)?)
}

fn ratio(a: f64, b: f64) -> Value {
    if b > 0.0 {
        json!(a / b)
    } else {
        Value::Null
    }
}

/// One placement: every series and the ratios.
fn placement_run(args: &LatencyArgs, placement: Placement, out: &Path) -> Result<Value> {
    let name = match placement {
        Placement::SameCore => "same-core",
        Placement::Split => "split",
    };
    let (c0, _) = cpus(placement);
    eprintln!(
        "jservo bench latency: {name}: timer baseline ({} s)",
        args.duration
    );
    let (timer, timer_missed) = paced(
        args.rate,
        args.duration,
        RtOptions {
            disabled: args.no_rt,
            priority: args.priority,
            cpu: Some(c0),
        },
        || {},
    )?;
    eprintln!(
        "jservo bench latency: {name}: cyclictest, if installed ({} s)",
        args.duration
    );
    let cyc = cyclictest(args.rate, args.duration, args.priority, c0);
    eprintln!(
        "jservo bench latency: {name}: iceoryx2 ping-pong ({} s)",
        args.duration
    );
    let (ipc, ipc_missed) = ping_pong(args, placement, &format!("{name}-ipc"))?;
    eprintln!(
        "jservo bench latency: {name}: jservod + jservo-plant ({} s)",
        args.duration
    );
    let prod = product(args, placement, 0, out, name, false)?;
    eprintln!(
        "jservo bench latency: {name}: jservod + jservo-plant with --spin-us {} ({} s)",
        args.spin_us, args.duration
    );
    let spin = product(
        args,
        placement,
        args.spin_us,
        out,
        &format!("{name}-spin"),
        false,
    )?;
    eprintln!(
        "jservo bench latency: {name}: jservod + jservo-plant recording every step ({} s)",
        args.duration
    );
    let rec = product(args, placement, 0, out, &format!("{name}-record"), true)?;

    write_histograms(out, name, &timer, &ipc, cyc.as_ref().map(|(h, _)| h))?;
    let m = Measured {
        timer,
        timer_missed,
        cyc,
        ipc,
        ipc_missed,
        prod,
        spin,
        rec,
    };
    Ok(placement_json(args, name, &m))
}

/// What one placement measured: the baselines and the product's three runs.
struct Measured {
    timer: Histogram<u64>,
    timer_missed: u64,
    cyc: Option<(Histogram<u64>, u64)>,
    ipc: Histogram<u64>,
    ipc_missed: u64,
    prod: Value,
    spin: Value,
    rec: Value,
}

/// The baselines' histograms as `.hgrm` files in `out`.
fn write_histograms(
    out: &Path,
    name: &str,
    timer: &Histogram<u64>,
    ipc: &Histogram<u64>,
    cyc: Option<&Histogram<u64>>,
) -> Result<()> {
    use jservo_wire::files::write_atomically;
    let mut files = vec![("timer", timer), ("ipc", ipc)];
    files.extend(cyc.map(|h| ("cyclictest", h)));
    for (what, h) in files {
        write_atomically(
            &out.join(format!("{what}-{name}.hgrm")),
            hgrm(h).as_bytes(),
            0o644,
        )?;
    }
    Ok(())
}

/// One placement's series, ratios and goals as JSON.
fn placement_json(args: &LatencyArgs, name: &str, m: &Measured) -> Value {
    let Measured {
        timer,
        timer_missed,
        cyc,
        ipc,
        ipc_missed,
        prod,
        spin,
        rec,
    } = m;
    let timer_missed = *timer_missed;
    let p = |v: &Value, s: &str, k: &str| v["series"][s][k].as_f64().unwrap_or(0.0);
    let t = percentiles_us(timer);
    let i = percentiles_us(ipc);
    let cpu = |v: &Value| {
        100.0 * v["cpu_s"].as_f64().unwrap_or(0.0) / v["uptime_s"].as_f64().unwrap_or(1.0)
    };
    json!({
        "placement": name,
        "timer": {"wake": series_json(timer), "missed": timer_missed},
        "cyclictest": cyc.as_ref().map(|(h, over)| json!({"wake": series_json(h), "overflows": over})),
        "ipc": {"round_trip": series_json(ipc), "missed": ipc_missed},
        "product": {
            "wake": prod["series"]["wake"], "compute": prod["series"]["compute"],
            "round_trip": prod["series"]["round_trip"], "period": prod["series"]["period"],
            "overruns": prod["overruns"], "misses": prod["misses"], "steps": prod["steps"],
            "joints": prod["joints"],
            "cpu_percent": cpu(prod),
        },
        "product_spin": {
            "spin_us": args.spin_us,
            "wake": spin["series"]["wake"], "compute": spin["series"]["compute"],
            "round_trip": spin["series"]["round_trip"],
            "overruns": spin["overruns"], "misses": spin["misses"], "cpu_percent": cpu(spin),
        },
        "product_record": {
            "wake": rec["series"]["wake"], "compute": rec["series"]["compute"],
            "round_trip": rec["series"]["round_trip"],
            "overruns": rec["overruns"], "misses": rec["misses"], "cpu_percent": cpu(rec),
            "recording": rec["recording"],
        },
        "ratios": {
            "wake_p50_product_over_timer": ratio(p(prod, "wake", "p50_us"), t[0]),
            "wake_p99_product_over_timer": ratio(p(prod, "wake", "p99_us"), t[2]),
            "round_trip_p50_product_over_ipc": ratio(p(prod, "round_trip", "p50_us"), i[0]),
            "round_trip_p99_product_over_ipc": ratio(p(prod, "round_trip", "p99_us"), i[2]),
            "overruns_over_timer_missed": ratio(prod["overruns"].as_f64().unwrap_or(0.0), timer_missed as f64),
            "spin_wake_p50_over_timer": ratio(p(spin, "wake", "p50_us"), t[0]),
            "spin_wake_p99_over_timer": ratio(p(spin, "wake", "p99_us"), t[2]),
            "spin_cpu_percent_minus_plain": cpu(spin) - cpu(prod),
            "record_wake_p99_over_plain": ratio(p(rec, "wake", "p99_us"), p(prod, "wake", "p99_us")),
            "record_compute_p99_over_plain": ratio(p(rec, "compute", "p99_us"), p(prod, "compute", "p99_us")),
        },
        "goals": {
            "wake_p50_and_p99_within_1_1x_timer":
                p(prod, "wake", "p50_us") <= 1.1 * t[0] && p(prod, "wake", "p99_us") <= 1.1 * t[2],
            "spin_wake_p50_under_5us": p(spin, "wake", "p50_us") < 5.0,
            "round_trip_p50_within_1_2x_ipc": p(prod, "round_trip", "p50_us") <= 1.2 * i[0],
            "compute_p99_under_5us": p(prod, "compute", "p99_us") < 5.0,
            "overruns_within_1_1x_timer_missed":
                prod["overruns"].as_f64().unwrap_or(0.0) <= 1.1 * timer_missed as f64,
            "recording_wake_and_compute_p99_within_1_1x_plain":
                p(rec, "wake", "p99_us") <= 1.1 * p(prod, "wake", "p99_us")
                    && p(rec, "compute", "p99_us") <= 1.1 * p(prod, "compute", "p99_us"),
            "recording_drops_nothing": rec["recording"]["dropped"].as_u64() == Some(0),
        },
    })
}

fn print_table(r: &Value) -> Result<()> {
    let name = r["placement"].as_str().unwrap_or("?");
    outln!("\n== {name}");
    outln!(
        "{:<34}{:>10}{:>10}{:>10}{:>10}{:>11}{:>9}",
        "series [µs]",
        "p50",
        "p90",
        "p99",
        "p99.9",
        "max",
        "count"
    );
    let row = |label: &str, v: &Value| -> Result<()> {
        if v.is_null() {
            outln!("{label:<34}  (not available)");
            return Ok(());
        }
        let g = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        outln!(
            "{label:<34}{:>10.1}{:>10.1}{:>10.1}{:>10.1}{:>11.1}{:>9}",
            g("p50_us"),
            g("p90_us"),
            g("p99_us"),
            g("p99_9_us"),
            g("max_us"),
            g("count") as u64
        );
        Ok(())
    };
    row("timer baseline: wake-up", &r["timer"]["wake"])?;
    row("cyclictest: wake-up", &r["cyclictest"]["wake"])?;
    row("iceoryx2 ping-pong: round trip", &r["ipc"]["round_trip"])?;
    row("jservod: wake-up", &r["product"]["wake"])?;
    row("jservod: step compute", &r["product"]["compute"])?;
    row("jservod: cmd→meas round trip", &r["product"]["round_trip"])?;
    row("jservod: period", &r["product"]["period"])?;
    row(
        &format!(
            "jservod --spin-us {}: wake-up",
            r["product_spin"]["spin_us"]
        ),
        &r["product_spin"]["wake"],
    )?;
    row("jservod --record: wake-up", &r["product_record"]["wake"])?;
    row(
        "jservod --record: step compute",
        &r["product_record"]["compute"],
    )?;
    let recording = &r["product_record"]["recording"];
    outln!(
        "recording: {} steps, {} dropped, {:.1} MB, writer CPU {:.2} s",
        recording["steps"],
        recording["dropped"],
        recording["file_bytes"].as_f64().unwrap_or(0.0) / 1e6,
        recording["writer_cpu_s"].as_f64().unwrap_or(0.0)
    );
    outln!(
        "missed deadlines: timer {}, jservod {} (spin {}); missed measurements {}; \
         CPU {:.1} % plain, {:.1} % with spin",
        r["timer"]["missed"],
        r["product"]["overruns"],
        r["product_spin"]["overruns"],
        r["product"]["misses"],
        r["product"]["cpu_percent"].as_f64().unwrap_or(0.0),
        r["product_spin"]["cpu_percent"].as_f64().unwrap_or(0.0),
    );
    outln!("ratios (product ÷ baseline of this run):");
    if let Some(obj) = r["ratios"].as_object() {
        for (k, v) in obj {
            match v.as_f64() {
                Some(x) => outln!("  {k:<40} {x:.3}"),
                None => outln!("  {k:<40} -"),
            }
        }
    }
    outln!("goals:");
    if let Some(obj) = r["goals"].as_object() {
        for (k, v) in obj {
            outln!("  {k:<40} {}", if v == true { "met" } else { "missed" });
        }
    }
    Ok(())
}

/// Runs `jservo bench latency`; returns the exit code.
pub fn latency(args: &LatencyArgs) -> Result<u8> {
    let out = match &args.out {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("jservo-bench-{}", std::process::id())),
    };
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    // Held open for the whole run: the kernel keeps the request while the file is open.
    let _dma = if args.cpu_dma_latency_0 {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .context("cannot open /dev/cpu_dma_latency (needs root)")?;
        f.write_all(&0i32.to_ne_bytes())?;
        Some(f)
    } else {
        None
    };
    let placements = match args.placement {
        Some(p) => vec![p],
        None => vec![Placement::SameCore, Placement::Split],
    };
    let mut results = Vec::new();
    for p in placements {
        results.push(placement_run(args, p, &out)?);
    }
    let doc = json!({
        "duration_s": args.duration,
        "rate_hz": args.rate,
        "priority": args.priority,
        "realtime": !args.no_rt,
        "cpu_dma_latency_0": args.cpu_dma_latency_0,
        "out_dir": out.display().to_string(),
        "placements": results,
    });
    if args.out.is_some() {
        jservo_wire::files::write_atomically(
            &out.join("latency.json"),
            doc.to_string().as_bytes(),
            0o644,
        )?;
        plot(&doc, &out)?;
    }
    if args.json {
        outln!("{doc}");
    } else {
        outln!(
            "jservo bench latency: {} Hz, {} s per series, SCHED_FIFO {} {}",
            args.rate,
            args.duration,
            args.priority,
            if args.no_rt {
                "(disabled)"
            } else {
                "where allowed"
            }
        );
        for r in doc["placements"].as_array().into_iter().flatten() {
            print_table(r)?;
        }
        outln!(
            "\nfiles (.hgrm, JSON{}) in {}",
            if args.out.is_some() { ", PNG" } else { "" },
            out.display()
        );
    }
    Ok(exit::OK)
}

/// Latency against percentile (x: 1/(1−p) on a log axis, as HdrHistogram plots are drawn).
fn plot(doc: &Value, out: &Path) -> Result<()> {
    use plotters::prelude::*;
    crate::command::plot::register_font();
    for r in doc["placements"].as_array().into_iter().flatten() {
        let name = r["placement"].as_str().unwrap_or("?");
        let files: Vec<(String, PathBuf)> = vec![
            (
                "timer baseline wake-up".into(),
                out.join(format!("timer-{name}.hgrm")),
            ),
            (
                "jservod wake-up".into(),
                out.join(format!("product-{name}/wake.hgrm")),
            ),
            (
                "jservod wake-up (spin)".into(),
                out.join(format!("product-{name}-spin/wake.hgrm")),
            ),
            (
                "ping-pong round trip".into(),
                out.join(format!("ipc-{name}.hgrm")),
            ),
            (
                "jservod round trip".into(),
                out.join(format!("product-{name}/round_trip.hgrm")),
            ),
            (
                "jservod step compute".into(),
                out.join(format!("product-{name}/compute.hgrm")),
            ),
        ];
        let mut series = Vec::new();
        for (label, path) in files {
            let Ok(text) = std::fs::read_to_string(&path) else {
                continue;
            };
            let pts: Vec<(f64, f64)> = text
                .lines()
                .skip(2)
                .take_while(|l| !l.starts_with('#'))
                .filter_map(|l| {
                    let v: Vec<f64> = l
                        .split_whitespace()
                        .filter_map(|x| x.parse().ok())
                        .collect();
                    (v.len() >= 4 && v[1] < 1.0).then(|| (1.0 / (1.0 - v[1]), v[0].max(0.1)))
                })
                .collect();
            if !pts.is_empty() {
                series.push((label, pts));
            }
        }
        let path = out.join(format!("latency-{name}.png"));
        crate::command::plot::write_png(&path, (1100, 650), |root| {
            root.fill(&WHITE)?;
            let y_max = series
                .iter()
                .flat_map(|(_, p)| p.iter().map(|q| q.1))
                .fold(1.0, f64::max)
                * 2.0;
            // The axis ends one decade past the deepest percentile recorded, not at a fixed 99.999 %.
            let x_max = series
                .iter()
                .flat_map(|(_, p)| p.iter().map(|q| q.0))
                .fold(10.0, f64::max);
            let x_max = 10f64.powf(x_max.log10().ceil());
            let mut chart = ChartBuilder::on(root)
                .caption(
                    format!("Latency by percentile, {name} placement"),
                    ("sans-serif", 24),
                )
                .margin(15)
                .margin_right(45)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d((1.0..x_max).log_scale(), (0.1..y_max).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("percentile")
                .y_desc("latency [µs] (below 0.1 µs drawn at 0.1)")
                .x_label_formatter(&|x: &f64| {
                    let p = 100.0 * (1.0 - 1.0 / x);
                    format!("{}%", (p * 1000.0).round() / 1000.0)
                })
                .y_label_formatter(&|y: &f64| crate::command::plot::log_tick(*y))
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 16))
                .draw()?;
            let palette = [
                RGBColor(31, 119, 180),
                RGBColor(214, 39, 40),
                RGBColor(255, 127, 14),
                RGBColor(44, 160, 44),
                RGBColor(148, 103, 189),
                RGBColor(140, 86, 75),
            ];
            for (i, (label, pts)) in series.iter().enumerate() {
                let c = palette[i % palette.len()];
                chart
                    .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
                    .label(label.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
            }
            crate::command::plot::legend!(chart, SeriesLabelPosition::UpperLeft, 14);
            root.present()?;
            Ok(())
        })?;
    }
    Ok(())
}
