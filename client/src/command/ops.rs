//! The operator's commands against a running daemon: look (`status`, `watch`, `stats`) and
//! change (`goto`, `track`, `hold`, `gains`, `estimator`, `reset-estimator`, `feedforward`).
//! Values are checked here (clap parsers) and again by the daemon, whose answer is final.

use std::time::{Duration, Instant};

use anyhow::Result;
use jservo_daemon::estimator::EstimatorKind;
use jservo_wire::control::{goal, kind, ControlRequest, Status};
use jservo_wire::monotonic_ns;
use serde_json::json;

use crate::cli::{
    exit, EstimatorArgs, FeedforwardArgs, GainsArgs, GotoArgs, OnOff, StatsArgs, StatusArgs,
    TrackArgs, TrackName,
};
use crate::command::link::Link;
use crate::command::{Exit, UsageError};

fn estimator_name(st: &Status) -> &'static str {
    EstimatorKind::ALL
        .get(st.estimator as usize)
        .map_or("?", |k| k.as_str())
}

fn goal_name(st: &Status) -> &'static str {
    match st.goal {
        goal::POINT => "point",
        goal::PAPER => "paper path",
        goal::CIRCLE => "circle",
        _ => "hold start",
    }
}

/// The status as the documented JSON object.
pub fn status_json(st: &Status) -> serde_json::Value {
    json!({
        "state": st.state_name(),
        "tip": st.tip,
        "target": st.target,
        "error_m": st.error_m,
        "estimator": estimator_name(st),
        "kp": st.kp,
        "feedforward": st.feedforward == 1,
        "goal": goal_name(st),
        "goal_age_s": st.goal_age_s,
        "rms_error_since_goal_m": st.rms_error_since_goal_m,
        "lambda": st.lambda,
        "trace_p": st.trace_p,
        "innovation_norm": st.innovation_norm,
        "estimator_resets": st.resets,
        "estimator_updates": st.updates,
        "steps": st.steps,
        "overruns": st.overruns,
        "misses": st.misses,
        "rejected": st.rejected,
        "plant_losses": st.losses,
        "rate_hz": st.rate_hz,
        "uptime_s": st.time_ns.saturating_sub(st.started_ns) as f64 * 1e-9,
    })
}

fn v3(v: &[f64; 3]) -> String {
    format!("[{:>9.5}, {:>9.5}, {:>9.5}]", v[0], v[1], v[2])
}

/// The status for people.
pub fn status_text(robot: &str, st: &Status) -> String {
    let uptime = st.time_ns.saturating_sub(st.started_ns) as f64 * 1e-9;
    format!(
        "robot       {robot}   state {}   uptime {uptime:.1} s   {} Hz\n\
         tip         {}\n\
         target      {}   ({}, for {:.1} s)\n\
         error       {:.4e} m   rms since goal (after 1 s) {:.4e} m\n\
         estimator   {}   λ {:.3e}   tr P {:.3e}   ‖v‖ {:.3e} m/s   resets {}\n\
         gains       kp [{}, {}, {}]   feed-forward {}\n\
         counters    steps {}   overruns {}   misses {}   rejected {}   plant losses {}",
        st.state_name(),
        st.rate_hz,
        v3(&st.tip),
        v3(&st.target),
        goal_name(st),
        st.goal_age_s,
        st.error_m,
        st.rms_error_since_goal_m,
        estimator_name(st),
        st.lambda,
        st.trace_p,
        st.innovation_norm,
        st.resets,
        st.kp[0],
        st.kp[1],
        st.kp[2],
        if st.feedforward == 1 { "on" } else { "off" },
        st.steps,
        st.overruns,
        st.misses,
        st.rejected,
        st.losses,
    )
}

/// `jservo status`.
pub fn status(args: &StatusArgs) -> Result<u8> {
    let link = Link::new(&args.robot)?;
    let st = link.status()?;
    if args.json {
        println!("{}", status_json(&st));
    } else {
        println!("{}", status_text(&args.robot, &st));
    }
    Ok(exit::OK)
}

/// `jservo watch`.
pub fn watch(robot: &str) -> Result<u8> {
    let link = Link::new(robot)?;
    loop {
        let st = link.status()?;
        // Clear the screen and go home, then draw.
        print!(
            "\x1b[2J\x1b[H{}\n\n(Ctrl-C to stop)\n",
            status_text(robot, &st)
        );
        use std::io::Write;
        std::io::stdout().flush()?;
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `jservo goto`.
pub fn goto(args: &GotoArgs) -> Result<u8> {
    let link = Link::new(&args.robot)?;
    let target = [args.x, args.y, args.z];
    link.change(ControlRequest::new(kind::GOTO, &target))?;
    if !args.wait {
        return Ok(exit::OK);
    }
    let until = Instant::now() + Duration::from_secs_f64(args.timeout);
    let sent = monotonic_ns();
    loop {
        let st = link.status()?;
        let ours = st.goal == goal::POINT && st.target == target && st.time_ns > sent;
        if ours && st.error_m <= args.tolerance {
            println!(
                "arrived: error {:.3e} m <= {} m after {:.2} s",
                st.error_m, args.tolerance, st.goal_age_s
            );
            return Ok(exit::OK);
        }
        if Instant::now() >= until {
            return Err(Exit::new(
                exit::TIMEOUT,
                format!(
                    "not within {} m after {} s (error {:.3e} m, state {})",
                    args.tolerance,
                    args.timeout,
                    st.error_m,
                    st.state_name()
                ),
            )
            .into());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `jservo track`.
pub fn track(args: &TrackArgs) -> Result<u8> {
    let link = Link::new(&args.robot)?;
    let req = match args.name {
        TrackName::Paper => ControlRequest::new(kind::TRACK_PAPER, &[]),
        TrackName::Circle => {
            let c = args.center;
            ControlRequest::new(
                kind::TRACK_CIRCLE,
                &[c[0], c[1], c[2], args.radius, args.period],
            )
        }
    };
    link.change(req)?;
    Ok(exit::OK)
}

/// Commands without arguments.
pub enum Simple {
    /// `jservo hold`.
    Hold,
    /// `jservo reset-estimator`.
    ResetEstimator,
}

/// `jservo hold`, `jservo reset-estimator`.
pub fn simple(robot: &str, what: Simple) -> Result<u8> {
    let link = Link::new(robot)?;
    let k = match what {
        Simple::Hold => kind::HOLD,
        Simple::ResetEstimator => kind::RESET_ESTIMATOR,
    };
    link.change(ControlRequest::new(k, &[]))?;
    Ok(exit::OK)
}

/// `jservo gains`.
pub fn gains(args: &GainsArgs) -> Result<u8> {
    let link = Link::new(&args.robot)?;
    link.change(ControlRequest::new(kind::GAINS, &args.kp))?;
    Ok(exit::OK)
}

/// `jservo estimator`.
pub fn estimator(args: &EstimatorArgs) -> Result<u8> {
    let link = Link::new(&args.robot)?;
    let mut req = ControlRequest::new(kind::ESTIMATOR, &[]);
    req.set_text(args.kind.as_str());
    link.change(req)?;
    Ok(exit::OK)
}

/// `jservo feedforward`.
pub fn feedforward(args: &FeedforwardArgs) -> Result<u8> {
    let link = Link::new(&args.robot)?;
    let on = if args.state == OnOff::On { 1.0 } else { 0.0 };
    link.change(ControlRequest::new(kind::FEEDFORWARD, &[on]))?;
    Ok(exit::OK)
}

const SERIES: [&str; 4] = [
    "wake-up latency",
    "step compute",
    "cmd→meas round trip",
    "period",
];
const COLUMNS: [&str; 7] = ["p50", "p90", "p99", "p99.9", "p99.99", "max", "count"];

/// `jservo stats`.
pub fn stats(args: &StatsArgs) -> Result<u8> {
    let link = Link::new(&args.robot)?;
    let mut req = ControlRequest::new(kind::STATS, &[if args.reset { 1.0 } else { 0.0 }]);
    if let Some(dir) = &args.hgrm_dir {
        let abs = std::path::absolute(dir)?;
        let text = abs
            .to_str()
            .ok_or_else(|| UsageError(format!("{} is not valid UTF-8", abs.display())))?;
        if !req.set_text(text) {
            return Err(UsageError(format!("the path {text} is too long")).into());
        }
    }
    let resp = link.request(req)?;
    if resp.code != jservo_wire::control::code::ACCEPTED {
        return Err(Exit::new(exit::FAILED, format!("rejected: {}", resp.message())).into());
    }
    if args.json {
        let mut obj = serde_json::Map::new();
        for (name, s) in ["wake", "compute", "round_trip", "period"]
            .iter()
            .zip(resp.stats)
        {
            let mut series = serde_json::Map::new();
            for (col, v) in COLUMNS.iter().zip(s) {
                series.insert(
                    format!("{col}{}", if *col == "count" { "" } else { "_us" }),
                    json!(v),
                );
            }
            obj.insert(name.to_string(), series.into());
        }
        obj.insert("message".into(), json!(resp.message()));
        println!("{}", serde_json::Value::Object(obj));
        return Ok(exit::OK);
    }
    println!("{}", resp.message());
    print!("{:<22}", "series [µs]");
    for c in COLUMNS {
        print!("{c:>10}");
    }
    println!();
    for (name, s) in SERIES.iter().zip(resp.stats) {
        print!("{name:<22}");
        for (i, v) in s.iter().enumerate() {
            if i == 6 {
                print!("{:>10}", *v as u64);
            } else {
                print!("{v:>10.1}");
            }
        }
        println!();
    }
    if args.reset {
        println!("(histograms reset)");
    }
    Ok(exit::OK)
}
