//! How figures are reported, defined once: the JSON of a [`Status`] (`jservo status --json`,
//! the daemon's `--summary-json`, `jservo demo`), of a timing series (the same keys in every
//! JSON: [`crate::hist::KEYS`]), and stdout printing that ends a command quietly when its
//! reader has gone ([`outln!`](crate::outln)).

use serde_json::{json, Map, Value};

use crate::control::Status;
use crate::hist::KEYS;

/// A timing series' report (`[p50, p90, p99, p99.9, p99.99, max, count]`, see
/// [`crate::hist::report`]) as JSON: µs values, and the count as an integer.
pub fn series(values: &[f64; 7]) -> Value {
    let mut m = Map::new();
    for (key, v) in KEYS.iter().zip(values) {
        let v = if *key == "count" {
            json!(*v as u64)
        } else {
            json!(v)
        };
        m.insert((*key).to_owned(), v);
    }
    Value::Object(m)
}

/// The status as the documented JSON object; every count is an integer, a figure that does
/// not exist yet is `null`.
pub fn status(st: &Status) -> Value {
    let mut v = json!({
        "state": st.state_name(),
        "tip": st.tip,
        "target": st.target,
        "error_m": st.error_m,
        "steady_rms_error_m": st.steady_rms_error(),
        "settle_s": st.settle_s,
        "goal": st.goal().map_or("?", |g| g.as_str()),
        "goal_age_s": st.goal_age_s,
        "goal_step": st.goal_step,
        "stopped": st.stopped_step().is_some(),
        "stopped_step": st.stopped_step(),
        "rate_scale": st.rate_scale,
        "joints_at_limit": st.joints_at_limit,
        "estimator": st.estimator().map_or("?", |e| e.as_str()),
        "kp": st.kp,
        "feedforward": st.feedforward == 1,
        "joints": st.joints,
        "q": st.joint_positions(),
        "qdot": st.joint_rates(),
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
        "exciting": st.exciting == 1,
        "estimator_health": st.health().map_or("?", |h| h.as_str()),
        "unhealthy_s": st.unhealthy_s,
        "nis_mean": st.nis_mean,
        "sensor_sigma_m": st.sensor_sigma_m,
        "estimator_rejections": st.estimator_rejections,
        "frames_used": st.frames_used,
        "frames_dropped": st.frames_dropped,
        "frames_unaligned": st.frames_unaligned,
        "stamp_delay_estimate_ms": st.stamp_delay_estimate(),
        "rate_hz": st.rate_hz,
        "uptime_s": st.time_ns.saturating_sub(st.started_ns) as f64 * 1e-9,
    });
    // Past `json!`'s recursion limit in one literal.
    v["singularity"] = json!(st.singularity().map_or("?", |s| s.as_str()));
    v["sigma_min"] = json!(st.sigma_min());
    v["link_success_rate"] = json!(st.link().map(|l| l.0));
    v["link_lost"] = json!(st.link().map(|l| l.1));
    v["task"] = json!(if st.task_rows == 6 {
        "pose"
    } else {
        "position"
    });
    let o = st.orientations();
    v["tip_orientation"] = json!(o.map(|(tip, _, _)| tip));
    v["target_orientation"] = json!(o.map(|(_, target, _)| target));
    v["orientation_error_rad"] = json!(o.map(|(_, _, angle)| angle));
    v["sensor_lost"] = json!(st.sensor_lost == 1);
    v["limited_joints"] = json!(st.limited_joint_names());
    let progress = st.progress().ok();
    v["progress"] = json!(progress.map_or("?", |(p, _)| p.as_str()));
    v["progress_cause"] = json!(progress.map_or("?", |(_, c)| c.as_str()));
    v["since_progress_s"] = json!(st.since_progress_s);
    v["joint_names"] = json!(st.joint_names());
    v["omega"] = json!(st.commanded_rates());
    let rows = (st.task_rows as usize).min(6);
    let cols = (st.joints as usize).min(crate::MAX_JOINTS);
    v["jacobian"] = json!((0..rows)
        .map(|r| (0..cols).map(|c| st.jacobian_at(r, c)).collect::<Vec<_>>())
        .collect::<Vec<_>>());
    let listener = |l: &crate::listen::ListenerCounts| {
        l.exists().then(|| {
            json!({
                "cap": l.cap, "cap_per_peer": l.cap_per_peer, "open": l.open,
                "accepted": l.accepted, "refused": l.refused, "timed_out": l.timed_out,
                "failed": l.failed,
            })
        })
    };
    v["listeners"] = json!({
        "live": listener(&st.live),
        "operators": listener(&st.operators),
    });
    v
}

/// `println!` that hands the write error back (with `?`) instead of panicking, so that a closed
/// stdout (`jservo sim | head -c 10`) ends a command quietly: the binaries turn a broken pipe
/// into exit code 0.
#[macro_export]
macro_rules! outln {
    () => {{
        use ::std::io::Write as _;
        writeln!(::std::io::stdout())?
    }};
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        writeln!(::std::io::stdout(), $($arg)*)?
    }};
}

/// `print!` that hands the write error back; see [`outln!`](crate::outln).
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        write!(::std::io::stdout(), $($arg)*)?
    }};
}

/// Whether `e` (or what caused it) is a write to a closed pipe.
pub fn is_broken_pipe(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur = Some(e);
    while let Some(err) = cur {
        if let Some(io) = err.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::BrokenPipe {
                return true;
            }
        }
        cur = err.source();
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_are_integers_and_missing_figures_null() {
        let v = series(&[1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 42.0]);
        assert_eq!(v["count"], json!(42));
        assert!(v["count"].is_u64());
        assert_eq!(v["p99_9_us"], json!(4.0));
        let s = status(&Status::NONE);
        assert!(s["steady_rms_error_m"].is_null());
        assert!(s["steps"].is_u64() && s["misses"].is_u64());
        assert_eq!(s["q"].as_array().unwrap().len(), 0, "no robot yet");
        let mut st = Status::NONE;
        st.joints = 7;
        assert_eq!(status(&st)["q"].as_array().unwrap().len(), 7);
        st.joints = 4000;
        assert!(status(&st)["q"].as_array().unwrap().is_empty(), "garbage");
        assert_eq!(s["state"], "waiting-for-plant");
    }

    #[test]
    fn broken_pipes_are_recognised_through_wrappers() {
        let e = std::io::Error::new(std::io::ErrorKind::BrokenPipe, "gone");
        assert!(is_broken_pipe(&e));
        let other = std::io::Error::other("disk full");
        assert!(!is_broken_pipe(&other));
    }
}
