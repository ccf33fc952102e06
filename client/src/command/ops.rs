//! The operator's commands against a running daemon: look (`status`, `watch`, `stats`) and
//! change (`goto`, `track`, `hold`, `gains`, `estimator`, `reset-estimator`, `feedforward`).
//! Values are checked here (clap parsers) and again by the daemon, whose answer is final.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::Result;
use jservo_core::defaults;
use jservo_core::health::Health;
use jservo_core::human::{si, sig};
use jservo_core::progress::{Cause, Progress};
use jservo_core::request::PathSettings;
use jservo_core::singularity::Singularity;
use jservo_core::supervisor::GoalKind;
use jservo_wire::control::{Request, Status};
use jservo_wire::{monotonic_ns, out, outln, report};
use serde_json::json;

use crate::cli::{
    exit, EstimatorArgs, FaultsArgs, FeedforwardArgs, GainsArgs, GotoArgs, KpArg, OnOff, OnOffKeep,
    StatsArgs, StatusArgs, TrackArgs, TrackName,
};
use crate::command::link::Link;
use crate::command::{Exit, UsageError};

fn goal_name(st: &Status) -> &'static str {
    match st.goal() {
        Ok(GoalKind::Point) => "point",
        Ok(GoalKind::Paper) => "paper path",
        Ok(GoalKind::Circle) => "circle",
        Ok(GoalKind::Stream) => "stream",
        Ok(GoalKind::HoldStart) => "hold start",
        Err(_) => "?",
    }
}

fn v3(v: &[f64; 3]) -> String {
    format!("[{:>9.5}, {:>9.5}, {:>9.5}]", v[0], v[1], v[2])
}

fn joints(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:>7.3}")).collect();
    format!("[{}]", parts.join(","))
}

fn health_name(st: &Status) -> String {
    let h = st.health().map_or("?", |h| h.as_str());
    if st.exciting == 1 {
        format!("{h} (exciting the joints before the goal)")
    } else {
        h.to_owned()
    }
}

fn steady(st: &Status) -> String {
    let reached = st.progress().is_ok_and(|(p, _)| p == Progress::Reached);
    if st.goal() == Ok(GoalKind::Point) && reached {
        // The window starts 3 s after the goal: on a point that is the approach, not a
        // steady state.
        return "- (a point reached: see error)".to_owned();
    }
    match st.steady_rms_error() {
        Some(rms) => format!("{} (from {} s after the goal)", si(rms, "m"), st.settle_s),
        None => format!("- (the goal is younger than {} s)", st.settle_s),
    }
}

/// Which limit shaped the last command, for people.
fn limits_text(st: &Status) -> String {
    let mut parts = Vec::new();
    if st.rate_scale < 1.0 {
        parts.push(format!(
            "rates scaled ×{} to the drives' speed limits",
            sig(st.rate_scale, 2)
        ));
    }
    if st.joints_at_limit > 0 {
        parts.push(format!(
            "{} joint(s) held off a position limit ({})",
            st.joints_at_limit,
            st.limited_joint_names().join(", ")
        ));
    }
    match st.singularity() {
        Ok(Singularity::Clear) => {}
        Ok(s) => parts.push(format!(
            "singularity {}: motion towards it {} (σ_min {})",
            s.as_str(),
            if s == Singularity::Halted {
                "held until σ_min rises"
            } else {
                "slowed"
            },
            st.sigma_min().map_or("-".to_owned(), |v| sig(v, 2))
        )),
        Err(e) => parts.push(e.to_string()),
    }
    if parts.is_empty() {
        "none active".to_owned()
    } else {
        parts.join("; ")
    }
}

/// The pose task's line of the status (empty for the position task): the turn still to go
/// and both orientations as roll, pitch, yaw.
fn turn_text(st: &Status) -> String {
    let rpy = |q: &[f64; 4]| {
        let [r, p, y] = jservo_model::so3::rpy_from_xyzw(q);
        format!("[{}, {}, {}]", sig(r, 4), sig(p, 4), sig(y, 4))
    };
    match st.orientations() {
        Some((tip, target, angle)) => format!(
            "turn        {} rad to go   tip rpy {}   target rpy {} rad\n",
            sig(angle, 3),
            rpy(&tip),
            rpy(&target)
        ),
        None if st.task_rows == 6 => "turn        - (no frame yet)\n".to_owned(),
        None => String::new(),
    }
}

/// What the NIS mean says when it is far from a consistent filter's (nothing near it, or
/// before the first update).
fn nis_note(st: &Status) -> &'static str {
    let rows = f64::from(st.task_rows);
    let floor = jservo_core::estimator::anchored::SIGMA_RANGE.0;
    if st.updates == 0 || st.nis_mean == 0.0 {
        ""
    } else if st.nis_mean < 0.1 * rows && st.sensor_sigma_m <= floor * 1.001 {
        "\n            NIS far below consistent: the sensor is better than the smallest noise the \
         estimator assumes (σ at its 1 µm floor); nothing to do"
    } else if st.nis_mean < 0.1 * rows {
        "\n            NIS far below consistent: the estimator assumes more sensor noise than \
         there is (set it: jservo estimator --set sensor-noise-m=auto)"
    } else if st.nis_mean > 3.0 * rows {
        "\n            NIS well above consistent: the frames surprise the estimator more than its \
         noise explains"
    } else {
        ""
    }
}

/// How late the frames' stamps seem, for people: an estimate below zero within the
/// estimator's resolution is read as on time.
fn stamps_text(st: &Status) -> String {
    let resolution_ms = jservo_core::latency::STEP_S * 1e3;
    match st.stamp_delay_estimate() {
        Some(d) if d < 0.0 && -d <= resolution_ms => format!(
            "on time (estimated {}: within the estimate's {} ms resolution)",
            si(d * 1e-3, "s"),
            resolution_ms
        ),
        Some(d) if d < 0.0 => format!(
            "{} early: the frames seem captured after their stamps (a tracker's clock ahead of \
             this host's?)",
            si(-d * 1e-3, "s")
        ),
        Some(d) => format!("{} late (estimated)", si(d * 1e-3, "s")),
        None => "- (estimated once the robot moves)".to_owned(),
    }
}

/// Whether the goal is being reached, one line.
pub fn progress_text(st: &Status) -> String {
    let line = match st.progress() {
        Ok((Progress::NotJudged, _)) => "- (judged on point goals only)".to_owned(),
        Ok((Progress::Moving, _)) => "moving: the error is shrinking".to_owned(),
        Ok((Progress::Reached, _)) => "reached".to_owned(),
        Ok((p, cause)) => format!(
            "{} for {:.1} s, cause {cause}: {}",
            p.as_str().to_uppercase(),
            st.since_progress_s,
            with_joints(st, cause)
        ),
        Err(e) => format!("? ({e})"),
    };
    format!("progress    {line}\n")
}

/// What `goto --wait` says when the daemon reports that its goal is not being reached
/// (None while it is being reached).
fn not_reached(st: &Status) -> Option<String> {
    let (progress, cause) = st.progress().ok()?;
    progress.failing().then(|| {
        format!(
            "not reaching the target: the error ({}) has {} for {:.1} s; likely cause: {cause}; \
             {} (`jservo faults` has the steps before it)",
            si(st.error_m, "m"),
            if progress == Progress::Diverging {
                "grown"
            } else {
                "not shrunk"
            },
            st.since_progress_s,
            with_joints(st, cause)
        )
    })
}

/// What would help, naming the joints held at their limits when they are the cause.
fn with_joints(st: &Status, cause: Cause) -> String {
    let held = st.limited_joint_names();
    if cause == Cause::Limits && !held.is_empty() {
        format!("{} (held now: {})", cause.advice(), held.join(", "))
    } else {
        cause.advice().to_owned()
    }
}

/// The status for people.
pub fn status_text(robot: &str, st: &Status) -> String {
    let uptime = st.time_ns.saturating_sub(st.started_ns) as f64 * 1e-9;
    format!(
        "robot       {robot}   state {}{}   uptime {uptime:.1} s   {} Hz\n\
         tip         {}\n\
         target      {}   ({}, for {:.1} s)\n\
         error       {}   steady rms {}\n{}{}\
         joints q    {}\n\
         joints q̇    {}\n\
         estimator   {}   λ {}   tr P {}   ‖ν‖ {}   resets {}\n\
         health      {}   NIS mean {} ({} = consistent)   σ {}   unhealthy {:.1} s{}\n\
         frames      used {}   never seen {}   unaligned {}   refused as outliers {}   stamps {}\n\
         gains       kp [{}, {}, {}] 1/s   feed-forward {}\n\
         limits      {}\n\
         counters    steps {}   overruns {}   misses {}   rejected {}   plant losses {}\n{}{}\
         (what λ, tr P, ‖ν‖, NIS and σ mean: jservo status --help)",
        st.state_name(),
        match (st.stopped_step(), st.sensor_lost == 1) {
            (Some(step), _) =>
                format!(" STOPPED (e-stop at step {step}; `jservo release` resumes)"),
            (None, true) => " HOLDING (no tip frame for the sensor timeout: sensor-lost)".into(),
            (None, false) => String::new(),
        },
        st.rate_hz,
        if st.frames_used == 0 {
            "- (no tip frame yet)".to_owned()
        } else {
            format!("{} m", v3(&st.tip))
        },
        if st.frames_used == 0 && st.goal() == Ok(GoalKind::HoldStart) {
            "- (the hold starts where the first frame finds the tip)".to_owned()
        } else {
            format!("{} m", v3(&st.target))
        },
        goal_name(st),
        st.goal_age_s,
        si(st.error_m, "m"),
        steady(st),
        progress_text(st),
        turn_text(st),
        joints(st.joint_positions()),
        joints(st.joint_rates()),
        st.estimator().map_or("?", |e| e.as_str()),
        sig(st.lambda, 3),
        sig(st.trace_p, 3),
        si(st.innovation_norm, "m"),
        st.resets,
        health_name(st),
        sig(st.nis_mean, 2),
        st.task_rows,
        si(st.sensor_sigma_m, "m"),
        st.unhealthy_s,
        nis_note(st),
        st.frames_used,
        st.frames_dropped,
        st.frames_unaligned,
        st.estimator_rejections,
        stamps_text(st),
        sig(st.kp[0], 3),
        sig(st.kp[1], 3),
        sig(st.kp[2], 3),
        if st.feedforward == 1 { "on" } else { "off" },
        limits_text(st),
        st.steps,
        st.overruns,
        st.misses,
        st.rejected,
        st.losses,
        link_text(st),
        listeners_text(st),
    )
}

/// A hardware plant's link to its robot (nothing for the simulator).
fn link_text(st: &Status) -> String {
    match st.link() {
        Some((rate, lost)) => format!(
            "robot link  commands in time {:.1} % of the last 100 cycles   cycles lost {lost}\n",
            rate * 100.0
        ),
        None => String::new(),
    }
}

/// The daemon's listeners, one line each (none without `--foxglove` or `--group`).
fn listeners_text(st: &Status) -> String {
    let mut out = String::new();
    for (name, l) in [("live view", &st.live), ("operators", &st.operators)] {
        if l.exists() {
            out += &format!(
                "{name:<11} {} open (at most {}, {} per user)   {} taken   {} refused   {} timed \
                 out   {} failures\n",
                l.open, l.cap, l.cap_per_peer, l.accepted, l.refused, l.timed_out, l.failed
            );
        }
    }
    out
}

/// One line of the status, for a log or a pipe.
pub fn status_line(st: &Status) -> String {
    format!(
        "step {} {} error {} tip [{:.5}, {:.5}, {:.5}] target [{:.5}, {:.5}, {:.5}] {}{}",
        st.steps,
        st.state_name(),
        si(st.error_m, "m"),
        st.tip[0],
        st.tip[1],
        st.tip[2],
        st.target[0],
        st.target[1],
        st.target[2],
        goal_name(st),
        match (st.stopped_step(), st.health()) {
            (Some(step), _) => format!(" STOPPED at step {step}"),
            (None, Ok(Health::Ok)) => String::new(),
            (None, Ok(h)) => format!(" UNHEALTHY {h}"),
            (None, Err(_)) => " health ?".to_owned(),
        },
    )
}

/// `jservo status`.
pub fn status(args: &StatusArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    let st = link.status()?;
    if args.json {
        outln!("{}", report::status(&st));
    } else {
        outln!("{}", status_text(&args.robot.robot, &st));
    }
    Ok(exit::OK)
}

/// `jservo watch`: a redrawn screen on a terminal, one plain line per update elsewhere.
pub fn watch(robot: &str) -> Result<u8> {
    let link = Link::new(robot)?;
    let tty = std::io::stdout().is_terminal();
    loop {
        let st = link.status()?;
        if tty {
            // Clear the screen and go home, then draw.
            out!(
                "\x1b[2J\x1b[H{}\n\n(Ctrl-C to stop)\n",
                status_text(robot, &st)
            );
        } else {
            outln!("{}", status_line(&st));
        }
        use std::io::Write;
        std::io::stdout().flush()?;
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `jservo goto`.
pub fn goto(args: &GotoArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    let target = args.target().map_err(UsageError)?;
    let orientation = args.orientation();
    let request = match orientation {
        Some(o) => Request::GotoPose {
            position: target,
            orientation: o,
        },
        None => Request::Goto(target),
    };
    let ack = link.change(&request)?;
    if !args.wait {
        return Ok(exit::OK);
    }
    let arrival = Arrival {
        target,
        orientation,
        tolerance: args.tolerance,
        turn_tolerance: args.turn_tolerance,
        timeout: args.timeout,
    };
    outln!("{}", arrival.wait(&link, ack.step)?);
    Ok(exit::OK)
}

/// What `goto --wait` waits for: the tip within `tolerance` (m) of `target` and, with an
/// `orientation` (a unit quaternion x, y, z, w), turned to within `turn_tolerance` (rad).
pub struct Arrival {
    /// The point asked for.
    pub target: [f64; 3],
    /// The orientation asked for, if any.
    pub orientation: Option<[f64; 4]>,
    /// Metres.
    pub tolerance: f64,
    /// Radians.
    pub turn_tolerance: f64,
    /// Seconds.
    pub timeout: f64,
}

impl Arrival {
    /// Waits until the goal acknowledged at step `ack_step` is reached: the "arrived" line,
    /// or an [`Exit`] with the code `goto --wait` exits with (overtaken, timeout, no daemon).
    pub fn wait(&self, link: &Link, ack_step: u64) -> Result<String> {
        let (target, orientation) = (self.target, self.orientation);
        // The angle still to turn (0 when no orientation was asked for), once the status
        // shows our target orientation.
        let turn_left = |st: &Status| -> Option<f64> {
            let Some(want) = orientation else {
                return Some(0.0);
            };
            let (_, target, angle) = st.orientations()?;
            let dot: f64 = want.iter().zip(&target).map(|(a, b)| a * b).sum();
            (dot.abs() > 1.0 - 1e-9).then_some(angle)
        };
        let until = Instant::now() + Duration::from_secs_f64(self.timeout);
        let sent = monotonic_ns();
        loop {
            let st = link.status()?;
            if st.goal_step > ack_step {
                return Err(Exit::new(
                    exit::OVERTAKEN,
                    format!(
                        "overtaken: another command set a new goal ({} {}) at step {}, before \
                         the tip was within {} of [{}, {}, {}] (error then {})",
                        goal_name(&st),
                        v3(&st.target).trim(),
                        st.goal_step,
                        si(self.tolerance, "m"),
                        target[0],
                        target[1],
                        target[2],
                        si(st.error_m, "m")
                    ),
                )
                .into());
            }
            let ours = st.goal() == Ok(GoalKind::Point) && st.target == target && st.time_ns > sent;
            let turned = turn_left(&st).filter(|a| *a <= self.turn_tolerance);
            if ours && st.error_m <= self.tolerance && turned.is_some() {
                let turn = match (orientation, turned) {
                    (Some(_), Some(a)) => {
                        format!(", turn {} rad <= {} rad", sig(a, 2), self.turn_tolerance)
                    }
                    _ => String::new(),
                };
                return Ok(format!(
                    "arrived: error {} <= {}{turn} after {:.2} s",
                    si(st.error_m, "m"),
                    si(self.tolerance, "m"),
                    st.goal_age_s
                ));
            }
            if let Some(step) = st.stopped_step().filter(|_| st.time_ns > sent) {
                return Err(Exit::new(
                    exit::E_STOPPED,
                    format!(
                        "e-stop at step {step} before the tip arrived (error {}); `jservo \
                         release` holds where it stopped",
                        si(st.error_m, "m")
                    ),
                )
                .into());
            }
            if let Some(message) = ours.then(|| not_reached(&st)).flatten() {
                return Err(Exit::new(exit::NOT_REACHED, message).into());
            }
            if Instant::now() >= until {
                return Err(Exit::new(
                    exit::TIMEOUT,
                    format!(
                        "not within {} after {} s (error {}{}, state {})",
                        si(self.tolerance, "m"),
                        self.timeout,
                        si(st.error_m, "m"),
                        match st.orientations() {
                            Some((_, _, a)) if orientation.is_some() =>
                                format!(", turn {} rad", sig(a, 2)),
                            _ => String::new(),
                        },
                        st.state_name()
                    ),
                )
                .into());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// `jservo track`.
pub fn track(args: &TrackArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    let mut last = None;
    for req in track_requests(args) {
        last = Some(link.change(&req)?);
    }
    let ack = last.expect("a path request at least");
    hint_if_trailing(&link, ack.step)?;
    Ok(exit::OK)
}

/// The requests `jservo track` sends, in order: the swing of the orientation if asked for,
/// then the path.
pub fn track_requests(args: &TrackArgs) -> Vec<Request> {
    let settings = PathSettings {
        kp: match args.kp {
            None => Some([defaults::KP_TRACKING; 3]),
            Some(KpArg::Gains(k)) => Some(k),
            Some(KpArg::Keep) => None,
        },
        feedforward: match args.feedforward {
            OnOffKeep::On => Some(true),
            OnOffKeep::Off => Some(false),
            OnOffKeep::Keep => None,
        },
    };
    let path = match args.name {
        TrackName::Paper => Request::TrackPaper(settings),
        TrackName::Circle => Request::TrackCircle {
            center: args.center,
            radius: args.radius,
            period: args.period,
            settings,
        },
    };
    let mut out = Vec::new();
    if let Some(amplitude) = args.swing_rad {
        let period = args.swing_period.unwrap_or(match args.name {
            TrackName::Paper => 10.0,
            TrackName::Circle => args.period,
        });
        out.push(Request::Swing {
            axis: args.swing_axis,
            amplitude,
            period,
        });
    }
    out.push(path);
    out
}

/// Prints the trailing hint if, once the change of step `step` shows in the status, the goal is
/// a path and feed-forward is off.
fn hint_if_trailing(link: &Link, step: u64) -> Result<()> {
    let until = Instant::now() + Duration::from_secs(1);
    loop {
        let st = link.status()?;
        if st.steps > step || Instant::now() >= until {
            let moving = matches!(st.goal(), Ok(GoalKind::Paper | GoalKind::Circle));
            if moving && st.feedforward == 0 {
                eprintln!(
                    "hint: {}; `jservo feedforward on` removes the lag",
                    jservo_core::controller::TRAILING_HINT
                );
            }
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// `jservo hold`, `stop`, `release`, `reset-estimator`: requests without arguments.
pub fn simple(robot: &str, request: Request) -> Result<u8> {
    let link = Link::new(robot)?;
    link.change(&request)?;
    Ok(exit::OK)
}

/// `jservo gains`.
pub fn gains(args: &GainsArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    link.change(&Request::Gains(args.kp))?;
    Ok(exit::OK)
}

/// `jservo estimator`.
pub fn estimator(args: &EstimatorArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    if args.kind.is_none() && args.set.is_empty() {
        let st = link.status()?;
        outln!(
            "estimator   {}   health {}   NIS mean {} ({} = consistent){}\n\
             sensor σ    {} (as the estimator works with it now)\n\
             fading λ    {}   tr P {}   updates {}   resets {}   outliers refused {}\n\
             (switch: jservo estimator KIND; change a setting: jservo estimator --set \
             KEY=VALUE, the keys in `jservo estimator --help`)",
            st.estimator().map_or("?", |e| e.as_str()),
            health_name(&st),
            sig(st.nis_mean, 2),
            st.task_rows,
            nis_note(&st),
            if st.updates == 0 {
                "- (before the first update)".to_owned()
            } else {
                si(st.sensor_sigma_m, "m").to_string()
            },
            sig(st.lambda, 3),
            sig(st.trace_p, 3),
            st.updates,
            st.resets,
            st.estimator_rejections
        );
        return Ok(exit::OK);
    }
    if let Some(kind) = args.kind {
        link.change(&Request::Estimator(kind))?;
    }
    for setting in &args.set {
        link.change(&Request::Filter(setting.clone()))?;
    }
    Ok(exit::OK)
}

/// `jservo feedforward`.
pub fn feedforward(args: &FeedforwardArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    let ack = link.change(&Request::Feedforward(args.state == OnOff::On))?;
    hint_if_trailing(&link, ack.step)?;
    Ok(exit::OK)
}

/// The series of `jservo stats`: JSON name and display name.
const SERIES: [(&str, &str); 4] = [
    ("wake", "wake-up latency"),
    ("compute", "step compute"),
    ("round_trip", "cmd→meas round trip"),
    ("period", "period"),
];

/// `jservo faults`: what the daemon wrote to the robot's faults file.
pub fn faults(args: &FaultsArgs) -> Result<u8> {
    let robot = &args.robot.robot;
    if jservo_wire::operators::owner()
        .map_err(UsageError)?
        .is_some()
    {
        return Err(Exit::new(
            exit::FAILED,
            format!(
                "the faults of robot `{robot}` are in its user's private directory, which \
                 operators of the group cannot read: ask that user for `jservo faults`"
            ),
        )
        .into());
    }
    let names = jservo_wire::Names::new(robot)?;
    let file = jservo_wire::domain::domain(&names)
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .faults_file();
    let text = std::fs::read_to_string(&file).unwrap_or_default();
    let faults: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    if args.json {
        outln!("{}", serde_json::Value::Array(faults));
        return Ok(exit::OK);
    }
    if faults.is_empty() {
        outln!(
            "no faults recorded for robot `{robot}` ({})",
            file.display()
        );
        return Ok(exit::OK);
    }
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    for f in &faults {
        let history = f["history"].as_array().cloned().unwrap_or_default();
        let errors: Vec<f64> = history
            .iter()
            .filter_map(|s| s["error_m"].as_f64())
            .collect();
        let mut states: Vec<&str> = Vec::new();
        for s in &history {
            if let Some(st) = s["state"].as_str() {
                if states.last() != Some(&st) {
                    states.push(st);
                }
            }
        }
        let ago = now - f["time_unix_s"].as_f64().unwrap_or(now);
        outln!(
            "{:>8} ago  step {:<8} {:<21} {}",
            format!("{}", si(ago, "s")),
            f["step"].as_u64().unwrap_or(0),
            f["kind"].as_str().unwrap_or("?"),
            f["recovery"].as_str().unwrap_or("")
        );
        if let Some(d) = f["detail"].as_str() {
            if f["kind"] == "robot-fault" {
                outln!("                 the robot says: {d}");
            } else {
                outln!("                 {d}");
            }
        }
        if let (Some(lo), Some(hi)) = (
            errors.iter().copied().reduce(f64::min),
            errors.iter().copied().reduce(f64::max),
        ) {
            outln!(
                "                 before it: {} steps, state {}, error {} to {}",
                history.len(),
                states.join(" → "),
                si(lo, "m"),
                si(hi, "m")
            );
        }
    }
    outln!(
        "({} faults; full histories: jservo faults --json; file {})",
        faults.len(),
        file.display()
    );
    Ok(exit::OK)
}

/// `jservo stats`.
pub fn stats(args: &StatsArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    let hgrm_dir = match &args.hgrm_dir {
        Some(dir) => {
            let abs = std::path::absolute(dir)?;
            let text = abs
                .to_str()
                .ok_or_else(|| UsageError(format!("{} is not valid UTF-8", abs.display())))?;
            Some(text.to_owned())
        }
        None => None,
    };
    let resp = link.request(&Request::Stats {
        reset: args.reset,
        hgrm_dir,
    })?;
    if !resp.accepted() {
        return Err(Exit::new(exit::FAILED, format!("rejected: {}", resp.message())).into());
    }
    if args.json {
        let mut obj = serde_json::Map::new();
        for ((name, _), s) in SERIES.iter().zip(&resp.stats) {
            obj.insert(name.to_string(), report::series(s));
        }
        obj.insert("message".into(), json!(resp.message()));
        outln!("{}", serde_json::Value::Object(obj));
        return Ok(exit::OK);
    }
    outln!("{}", resp.message());
    out!("{:<22}", "series [µs]");
    for key in jservo_wire::hist::KEYS {
        out!("{:>10}", key.trim_end_matches("_us").replace('_', "."));
    }
    outln!();
    for ((_, name), s) in SERIES.iter().zip(resp.stats) {
        out!("{name:<22}");
        for (i, v) in s.iter().enumerate() {
            if i == 6 {
                out!("{:>10}", *v as u64);
            } else {
                out!("{v:>10.1}");
            }
        }
        outln!();
    }
    if args.reset {
        outln!("(histograms reset)");
    }
    Ok(exit::OK)
}
