//! Records to JSON messages and back.
//!
//! Numbers are written with Rust's shortest round-trip form and read with serde_json's exact
//! parser, so a value read back has the bits it was written with; non-finite values (a plant
//! that lies sends them) become the strings `NaN`, `Infinity` and `-Infinity`. The writer
//! formats into a reused buffer: no `serde_json::Value` per step.

use std::fmt::Write as _;

use jservo_core::estimator::{EstimatorKind, FilterChange};
use jservo_core::faults::{robot_fault_name, robot_fault_text};
use jservo_core::supervisor::{quaternion, xyzw, Change, ControlMsg, Event, Reading};
use jservo_core::trajectory::{OrientationPath, Trajectory};
use nalgebra::Vector3;
use serde_json::Value;

use crate::channels::Topic;
use crate::{ControlRecord, EventRecord, Step};

/// Builds one JSON object into a string.
pub struct Obj<'a> {
    out: &'a mut String,
    first: bool,
}

impl<'a> Obj<'a> {
    /// Starts an object at the end of `out`.
    pub fn new(out: &'a mut String) -> Obj<'a> {
        out.push('{');
        Obj { out, first: true }
    }

    fn key(&mut self, k: &str) -> &mut String {
        if !self.first {
            self.out.push(',');
        }
        self.first = false;
        self.out.push('"');
        self.out.push_str(k);
        self.out.push_str("\":");
        self.out
    }

    /// A number.
    pub fn num(&mut self, k: &str, v: f64) -> &mut Self {
        let out = self.key(k);
        put_num(out, v);
        self
    }

    /// An integer.
    pub fn int(&mut self, k: &str, v: u64) -> &mut Self {
        let _ = write!(self.key(k), "{v}");
        self
    }

    /// An integer or null.
    pub fn opt_int(&mut self, k: &str, v: Option<u64>) -> &mut Self {
        match v {
            Some(v) => self.int(k, v),
            None => self.raw(k, "null"),
        }
    }

    /// A string (escaped).
    pub fn text(&mut self, k: &str, v: &str) -> &mut Self {
        let out = self.key(k);
        let _ = write!(out, "{}", Value::from(v));
        self
    }

    /// true / false.
    pub fn bool(&mut self, k: &str, v: bool) -> &mut Self {
        self.raw(k, if v { "true" } else { "false" })
    }

    /// An array of numbers.
    pub fn nums(&mut self, k: &str, v: &[f64]) -> &mut Self {
        let out = self.key(k);
        put_nums(out, v);
        self
    }

    /// Rows of numbers.
    pub fn rows<const N: usize>(&mut self, k: &str, m: &[[f64; N]; 3]) -> &mut Self {
        let out = self.key(k);
        out.push('[');
        for (i, row) in m.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            put_nums(out, row);
        }
        out.push(']');
        self
    }

    /// Already-formatted JSON.
    pub fn raw(&mut self, k: &str, json: &str) -> &mut Self {
        self.key(k).push_str(json);
        self
    }

    /// A nested object, built by `f`.
    pub fn obj(&mut self, k: &str, f: impl FnOnce(&mut Obj)) -> &mut Self {
        let out = self.key(k);
        let mut inner = Obj::new(out);
        f(&mut inner);
        inner.out.push('}');
        self
    }

    /// Ends the object.
    pub fn end(self) {
        self.out.push('}');
    }
}

fn put_num(out: &mut String, v: f64) {
    if v.is_finite() {
        // `{:?}` is Rust's shortest round-trip form, with an exponent for very large and very
        // small magnitudes (`1e-7`, not 0.0000001), always valid JSON for a finite value.
        let _ = write!(out, "{v:?}");
    } else if v.is_nan() {
        out.push_str("\"NaN\"");
    } else if v > 0.0 {
        out.push_str("\"Infinity\"");
    } else {
        out.push_str("\"-Infinity\"");
    }
}

fn put_nums(out: &mut String, v: &[f64]) {
    out.push('[');
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        put_num(out, *x);
    }
    out.push(']');
}

/// The step's messages, one per channel: calls `emit(topic, json)` for each (the buffer is
/// reused between calls).
pub fn encode_step<const N: usize>(
    s: &Step<N>,
    buf: &mut String,
    mut emit: impl FnMut(Topic, &str),
) {
    let st = &s.status;
    let t = s.wake_ns.saturating_sub(st.started_ns) as f64 * 1e-9;

    buf.clear();
    let mut o = Obj::new(buf);
    o.int("step", s.step)
        .int("epoch", s.epoch)
        .int("started_ns", st.started_ns)
        .int("deadline_ns", s.deadline_ns)
        .int("wake_ns", s.wake_ns)
        .int("done_ns", s.done_ns);
    match &s.reading {
        Some(r) => {
            o.obj("reading", |o| reading(o, r));
        }
        None => {
            o.raw("reading", "null");
        }
    }
    o.end();
    emit(Topic::Input, buf);

    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    buf.clear();
    let mut o = Obj::new(buf);
    o.int("step", s.step)
        .num("t", t)
        .nums("tip", &st.tip)
        .nums("target", &st.target)
        .nums("error", &sub(st.target, st.tip))
        .num("error_m", st.error_m);
    if let Some(truth) = &s.truth {
        o.nums("true_tip", &truth.tip)
            .nums("true_error", &sub(st.target, truth.tip));
    }
    o.end();
    emit(Topic::Tip, buf);

    buf.clear();
    let mut o = Obj::new(buf);
    o.int("step", s.step)
        .num("t", t)
        .nums("q", &st.q)
        .nums("qdot", &st.qdot)
        .nums("omega", &s.command.omega)
        .text("mode", &s.command.mode.to_string())
        .num("rate_scale", st.rate_scale)
        .int("joints_at_limit", u64::from(st.joints_at_limit))
        .text("singularity", st.singularity.as_str())
        .num("sigma_min", st.sigma_min);
    o.end();
    emit(Topic::Joints, buf);

    buf.clear();
    let mut o = Obj::new(buf);
    o.int("step", s.step)
        .num("t", t)
        .text("estimator", &st.estimator.to_string())
        .rows("j_hat", &s.j_hat);
    if let Some(truth) = &s.truth {
        o.rows("j_true", &truth.jacobian);
    }
    o.nums("innovation", &s.innovation)
        .num("trace_p", st.trace_p)
        .num("lambda", st.lambda)
        .num("nis_mean", st.nis_mean)
        .num("sigma_m", st.sensor_sigma_m)
        .text("health", &st.health.to_string())
        .int("frames_used", st.frames_used);
    o.end();
    emit(Topic::Estimate, buf);

    if let Some(tm) = &s.timing {
        buf.clear();
        let mut o = Obj::new(buf);
        o.int("step", s.step)
            .num("t", t)
            .int("wake_ns", tm.wake_ns)
            .int("compute_ns", tm.compute_ns)
            .opt_int("round_trip_ns", tm.round_trip_ns)
            .opt_int("period_ns", tm.period_ns);
        o.end();
        emit(Topic::Timing, buf);
    }

    buf.clear();
    let c = &st.counters;
    let mut o = Obj::new(buf);
    o.int("step", s.step)
        .num("t", t)
        .text("state", &st.state.to_string())
        .text("goal", &st.goal.to_string())
        .int("goal_step", st.goal_step)
        .num("goal_age_s", st.goal_age_s)
        .bool("exciting", st.exciting)
        .opt_int("stopped_step", st.stopped_step)
        .bool("feedforward", st.feedforward)
        .nums("kp", &st.kp)
        .bool("plant_watchdog", st.plant_watchdog)
        .obj("counters", |o| {
            o.int("steps", c.steps)
                .int("overruns", c.overruns)
                .int("misses", c.misses)
                .int("rejected", c.rejected)
                .int("updates", c.updates)
                .int("resets", c.resets)
                .int("losses", c.losses);
        });
    o.end();
    emit(Topic::State, buf);
}

fn reading<const N: usize>(o: &mut Obj, r: &Reading<N>) {
    o.int("epoch", r.epoch)
        .int("seq", r.seq)
        .int("cmd_epoch", r.cmd_epoch)
        .int("cmd_seq", r.cmd_seq)
        .int("time_ns", r.time_ns)
        .nums("q", &r.q)
        .nums("executed", &r.executed)
        .nums("tip", &r.tip)
        .int("tip_time_ns", r.tip_time_ns)
        .int("tip_seq", r.tip_seq);
    match &r.tip_orientation {
        Some(q) => o.nums("tip_orientation", q),
        None => o.raw("tip_orientation", "null"),
    };
    o.bool("watchdog", r.watchdog)
        .bool("leaving", r.leaving)
        .int("joints", u64::from(r.joints))
        .num("link_success_rate", r.link_success_rate)
        .int("link_lost", r.link_lost)
        .int("robot_faults", r.robot_faults)
        .text("robot_fault", robot_fault_text(&r.robot_fault));
}

fn trajectory(o: &mut Obj, t: &Trajectory) {
    match t {
        Trajectory::Point(p) => {
            o.text("kind", "point").nums("position", p.as_slice());
        }
        Trajectory::Paper { period } => {
            o.text("kind", "paper").num("period", *period);
        }
        Trajectory::Circle {
            center,
            radius,
            period,
        } => {
            o.text("kind", "circle")
                .nums("center", center.as_slice())
                .num("radius", *radius)
                .num("period", *period);
        }
    }
}

/// `key=value` as `FilterChange::parse` reads it.
pub fn filter_text(f: &FilterChange) -> String {
    match f {
        FilterChange::SensorNoise(None) => "sensor-noise-m=auto".to_owned(),
        FilterChange::SensorNoise(Some(v)) => format!("sensor-noise-m={v:?}"),
        FilterChange::OutlierGate(v) => format!("outlier-gate={v:?}"),
        FilterChange::QMotion(v) => format!("q-motion={v:?}"),
    }
}

/// The `/jservo/control` message of an applied change.
pub fn encode_control(c: &ControlRecord, buf: &mut String) {
    buf.clear();
    let mut o = Obj::new(buf);
    o.int("step", c.step).int("id", c.msg.id);
    o.obj("change", |o| match &c.msg.change {
        Change::Goto(p) => {
            o.text("op", "goto").nums("target", p.as_slice());
        }
        Change::GotoPose {
            position,
            orientation,
        } => {
            o.text("op", "goto-pose")
                .nums("target", position.as_slice())
                .nums("orientation", &xyzw(orientation));
        }
        Change::Track(path) => {
            o.text("op", "track").obj("path", |o| trajectory(o, path));
        }
        Change::TrackWith {
            path,
            kp,
            feedforward,
        } => {
            o.text("op", "track-with")
                .obj("path", |o| trajectory(o, path));
            match kp {
                Some(k) => o.nums("kp", k.as_slice()),
                None => o.raw("kp", "null"),
            };
            match feedforward {
                Some(f) => o.bool("feedforward", *f),
                None => o.raw("feedforward", "null"),
            };
        }
        Change::Hold => {
            o.text("op", "hold");
        }
        Change::Gains(k) => {
            o.text("op", "gains").nums("kp", k.as_slice());
        }
        Change::Estimator(e) => {
            o.text("op", "estimator").text("estimator", &e.to_string());
        }
        Change::ResetEstimator => {
            o.text("op", "reset-estimator");
        }
        Change::Feedforward(on) => {
            o.text("op", "feedforward").bool("on", *on);
        }
        Change::Filter(f) => {
            o.text("op", "filter").text("set", &filter_text(f));
        }
        Change::Orientation(OrientationPath::Fixed) => {
            o.text("op", "orientation").raw("swing", "null");
        }
        Change::Orientation(OrientationPath::Swing {
            axis,
            amplitude,
            period,
        }) => {
            o.text("op", "orientation").obj("swing", |o| {
                o.nums("axis", axis.as_slice())
                    .num("amplitude", *amplitude)
                    .num("period", *period);
            });
        }
        Change::Stream { position, velocity } => {
            o.text("op", "stream")
                .nums("position", position.as_slice())
                .nums("velocity", velocity.as_slice());
        }
        Change::Stop => {
            o.text("op", "stop");
        }
        Change::Release => {
            o.text("op", "release");
        }
    });
    o.end();
}

/// The event's kind, as `/jservo/event` names it.
pub fn event_kind(e: &Event) -> &'static str {
    match e {
        Event::PlantConnected { .. } => "plant-connected",
        Event::PlantLost { .. } => "plant-lost",
        Event::PlantBack { .. } => "plant-back",
        Event::Rejected { .. } => "rejected",
        Event::EStop { .. } => "e-stop",
        Event::StreamTimeout { .. } => "stream-timeout",
        Event::PlantWatchdog { .. } => "plant-watchdog",
        Event::RobotFault { .. } => "robot-fault",
        Event::SensorLost { .. } => "sensor-lost",
        Event::SensorBack { .. } => "sensor-back",
        Event::EstimatorReset { .. } => "estimator-reset",
        Event::Health { .. } => "health",
        Event::Progress { .. } => "progress",
        Event::Applied { .. } => "applied",
    }
}

/// The `/jservo/event` message.
pub fn encode_event(e: &EventRecord, buf: &mut String) {
    buf.clear();
    let mut o = Obj::new(buf);
    o.int("step", e.step)
        .text("kind", event_kind(&e.event))
        .text("detail", &format!("{:?}", e.event));
    o.end();
}

/// The recording format's version: a reader refuses another.
pub const FORMAT: u64 = 1;

/// The `/jservo/config` message: `source` (`jservod` or `sim`) and the flags `argv` that
/// rebuild its loop, the robot, its joints and their units (`rad` or `m`), and the rate.
pub fn encode_config(
    source: &str,
    argv: &[String],
    robot: &str,
    joints: &[&str],
    units: &[&str],
    rate_hz: f64,
) -> String {
    serde_json::json!({
        "source": source,
        "argv": argv,
        "robot": robot,
        "joints": joints,
        "joint_units": units,
        "rate_hz": rate_hz,
        "version": env!("CARGO_PKG_VERSION"),
        "format": FORMAT,
    })
    .to_string()
}

/// Why a message could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodeError(pub String);

impl std::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for DecodeError {}

fn bad(what: &str) -> DecodeError {
    DecodeError(format!("missing or malformed `{what}`"))
}

/// A number as [`Obj::num`] writes it.
pub fn num(v: &Value, what: &str) -> Result<f64, DecodeError> {
    match v {
        Value::Number(n) => n.as_f64().ok_or_else(|| bad(what)),
        Value::String(s) if s == "NaN" => Ok(f64::NAN),
        Value::String(s) if s == "Infinity" => Ok(f64::INFINITY),
        Value::String(s) if s == "-Infinity" => Ok(f64::NEG_INFINITY),
        _ => Err(bad(what)),
    }
}

/// An unsigned integer.
pub fn int(v: &Value, what: &str) -> Result<u64, DecodeError> {
    v.as_u64().ok_or_else(|| bad(what))
}

/// `N` numbers.
pub fn nums<const N: usize>(v: &Value, what: &str) -> Result<[f64; N], DecodeError> {
    let a = v
        .as_array()
        .filter(|a| a.len() == N)
        .ok_or_else(|| bad(what))?;
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = num(x, what)?;
    }
    Ok(out)
}

/// `n` numbers, `n` known only at run time (a reader of any arm).
pub fn numbers(v: &Value, n: usize, what: &str) -> Result<Vec<f64>, DecodeError> {
    let a = v
        .as_array()
        .filter(|a| a.len() == n)
        .ok_or_else(|| bad(what))?;
    a.iter().map(|x| num(x, what)).collect()
}

/// Three rows of `n` numbers, `n` known only at run time.
pub fn number_rows(v: &Value, n: usize, what: &str) -> Result<[Vec<f64>; 3], DecodeError> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 3)
        .ok_or_else(|| bad(what))?;
    Ok([
        numbers(&a[0], n, what)?,
        numbers(&a[1], n, what)?,
        numbers(&a[2], n, what)?,
    ])
}

/// Three rows of `N` numbers.
pub fn rows<const N: usize>(v: &Value, what: &str) -> Result<[[f64; N]; 3], DecodeError> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 3)
        .ok_or_else(|| bad(what))?;
    Ok([nums(&a[0], what)?, nums(&a[1], what)?, nums(&a[2], what)?])
}

fn text<'v>(v: &'v Value, what: &str) -> Result<&'v str, DecodeError> {
    v.as_str().ok_or_else(|| bad(what))
}

/// A recorded unit quaternion `[x, y, z, w]` as it was (bit for bit, when it is one), else
/// normalised; None for a zero or non-finite one.
fn unit(o: &[f64; 4]) -> Option<nalgebra::UnitQuaternion<f64>> {
    let q = nalgebra::Quaternion::new(o[3], o[0], o[1], o[2]);
    if (q.norm() - 1.0).abs() < 1e-12 {
        Some(nalgebra::UnitQuaternion::new_unchecked(q))
    } else {
        quaternion(o)
    }
}

fn vec3(v: &Value, what: &str) -> Result<Vector3<f64>, DecodeError> {
    nums::<3>(v, what).map(Vector3::from)
}

/// One `/jservo/input` message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Input<const N: usize> {
    /// Step index.
    pub step: u64,
    /// The daemon's command epoch.
    pub epoch: u64,
    /// When the loop started, ns.
    pub started_ns: u64,
    /// The step's deadline, ns.
    pub deadline_ns: u64,
    /// When it ran, ns.
    pub wake_ns: u64,
    /// When its work was done, ns.
    pub done_ns: u64,
    /// What it was given.
    pub reading: Option<Reading<N>>,
}

/// Reads a `/jservo/input` message.
pub fn decode_input<const N: usize>(v: &Value) -> Result<Input<N>, DecodeError> {
    let r = &v["reading"];
    let reading = if r.is_null() {
        None
    } else {
        Some(Reading {
            epoch: int(&r["epoch"], "reading.epoch")?,
            seq: int(&r["seq"], "reading.seq")?,
            cmd_epoch: int(&r["cmd_epoch"], "reading.cmd_epoch")?,
            cmd_seq: int(&r["cmd_seq"], "reading.cmd_seq")?,
            time_ns: int(&r["time_ns"], "reading.time_ns")?,
            q: nums(&r["q"], "reading.q")?,
            executed: nums(&r["executed"], "reading.executed")?,
            tip: nums(&r["tip"], "reading.tip")?,
            tip_time_ns: int(&r["tip_time_ns"], "reading.tip_time_ns")?,
            tip_seq: int(&r["tip_seq"], "reading.tip_seq")?,
            // Recordings from before the wire carried it have none.
            tip_orientation: match &r["tip_orientation"] {
                Value::Null => None,
                o => Some(nums(o, "reading.tip_orientation")?),
            },
            watchdog: r["watchdog"]
                .as_bool()
                .ok_or_else(|| bad("reading.watchdog"))?,
            // Recordings from before the plant said goodbye have none.
            leaving: r["leaving"].as_bool().unwrap_or(false),
            // Recordings from before the wire carried it: the recorded loop's own.
            joints: match &r["joints"] {
                Value::Null => N as u32,
                j => u32::try_from(int(j, "reading.joints")?).map_err(|_| bad("reading.joints"))?,
            },
            // Recordings from before plants reported a link: none.
            link_success_rate: match &r["link_success_rate"] {
                Value::Null => f64::NAN,
                v => num(v, "reading.link_success_rate")?,
            },
            link_lost: match &r["link_lost"] {
                Value::Null => 0,
                v => int(v, "reading.link_lost")?,
            },
            robot_faults: match &r["robot_faults"] {
                Value::Null => 0,
                v => int(v, "reading.robot_faults")?,
            },
            robot_fault: robot_fault_name(r["robot_fault"].as_str().unwrap_or("")),
        })
    };
    Ok(Input {
        step: int(&v["step"], "step")?,
        epoch: int(&v["epoch"], "epoch")?,
        started_ns: int(&v["started_ns"], "started_ns")?,
        deadline_ns: int(&v["deadline_ns"], "deadline_ns")?,
        wake_ns: int(&v["wake_ns"], "wake_ns")?,
        done_ns: int(&v["done_ns"], "done_ns")?,
        reading,
    })
}

fn decode_trajectory(v: &Value) -> Result<Trajectory, DecodeError> {
    match text(&v["kind"], "path.kind")? {
        "point" => Ok(Trajectory::Point(vec3(&v["position"], "path.position")?)),
        "paper" => Ok(Trajectory::Paper {
            period: num(&v["period"], "path.period")?,
        }),
        "circle" => Ok(Trajectory::Circle {
            center: vec3(&v["center"], "path.center")?,
            radius: num(&v["radius"], "path.radius")?,
            period: num(&v["period"], "path.period")?,
        }),
        other => Err(DecodeError(format!("unknown path kind `{other}`"))),
    }
}

/// Reads a `/jservo/control` message.
pub fn decode_control(v: &Value) -> Result<ControlRecord, DecodeError> {
    let c = &v["change"];
    let opt = |x: &Value, what: &str| -> Result<Option<Vector3<f64>>, DecodeError> {
        if x.is_null() {
            Ok(None)
        } else {
            vec3(x, what).map(Some)
        }
    };
    let change = match text(&c["op"], "change.op")? {
        "goto" => Change::Goto(vec3(&c["target"], "target")?),
        "goto-pose" => Change::GotoPose {
            position: vec3(&c["target"], "target")?,
            orientation: unit(&nums::<4>(&c["orientation"], "orientation")?)
                .ok_or_else(|| bad("orientation"))?,
        },
        "track" => Change::Track(decode_trajectory(&c["path"])?),
        "track-with" => Change::TrackWith {
            path: decode_trajectory(&c["path"])?,
            kp: opt(&c["kp"], "kp")?,
            feedforward: c["feedforward"].as_bool(),
        },
        "hold" => Change::Hold,
        "gains" => Change::Gains(vec3(&c["kp"], "kp")?),
        "estimator" => Change::Estimator(
            text(&c["estimator"], "estimator")?
                .parse::<EstimatorKind>()
                .map_err(|e| DecodeError(e.to_string()))?,
        ),
        "reset-estimator" => Change::ResetEstimator,
        "feedforward" => Change::Feedforward(c["on"].as_bool().ok_or_else(|| bad("on"))?),
        "filter" => {
            Change::Filter(FilterChange::parse(text(&c["set"], "set")?).map_err(DecodeError)?)
        }
        "orientation" => Change::Orientation(match &c["swing"] {
            Value::Null => OrientationPath::Fixed,
            w => OrientationPath::Swing {
                axis: vec3(&w["axis"], "swing.axis")?,
                amplitude: num(&w["amplitude"], "swing.amplitude")?,
                period: num(&w["period"], "swing.period")?,
            },
        }),
        "stream" => Change::Stream {
            position: vec3(&c["position"], "position")?,
            velocity: vec3(&c["velocity"], "velocity")?,
        },
        "stop" => Change::Stop,
        "release" => Change::Release,
        other => return Err(DecodeError(format!("unknown change `{other}`"))),
    };
    Ok(ControlRecord {
        step: int(&v["step"], "step")?,
        time_ns: 0,
        msg: ControlMsg {
            id: int(&v["id"], "id")?,
            change,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Value {
        serde_json::from_str(s).expect("valid JSON")
    }

    #[test]
    fn numbers_come_back_bit_for_bit() {
        let values = [
            0.1,
            -0.0,
            1e-300,
            5e-324,
            f64::MAX,
            f64::MIN_POSITIVE,
            1.0 / 3.0,
            123456.789e10,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        let mut s = String::new();
        let mut o = Obj::new(&mut s);
        o.nums("v", &values);
        o.end();
        let back: [f64; 11] = nums(&parse(&s)["v"], "v").unwrap();
        for (a, b) in values.iter().zip(&back) {
            assert!(
                a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                "{a} vs {b}"
            );
        }
        // Pseudo-random bit patterns too.
        let mut x = 0x9e37_79b9_7f4a_7c15_u64;
        for _ in 0..20_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let v = f64::from_bits(x);
            if !v.is_finite() {
                continue;
            }
            let mut s = String::new();
            let mut o = Obj::new(&mut s);
            o.num("v", v);
            o.end();
            assert_eq!(
                num(&parse(&s)["v"], "v").unwrap().to_bits(),
                v.to_bits(),
                "{s}"
            );
        }
    }

    #[test]
    fn every_change_round_trips() {
        let v = Vector3::new(0.5, -0.25, 1e-9);
        let changes = [
            Change::Goto(v),
            Change::GotoPose {
                position: v,
                orientation: nalgebra::UnitQuaternion::from_euler_angles(3.0, -0.1, 0.7),
            },
            Change::Orientation(OrientationPath::Fixed),
            Change::Orientation(OrientationPath::Swing {
                axis: Vector3::new(0.0, 0.6, 0.8),
                amplitude: 0.3,
                period: 10.0,
            }),
            Change::Track(Trajectory::PAPER),
            Change::Track(Trajectory::Circle {
                center: v,
                radius: 0.2,
                period: 7.5,
            }),
            Change::TrackWith {
                path: Trajectory::Point(v),
                kp: Some(v),
                feedforward: Some(false),
            },
            Change::TrackWith {
                path: Trajectory::PAPER,
                kp: None,
                feedforward: None,
            },
            Change::Hold,
            Change::Gains(v),
            Change::Estimator(EstimatorKind::Kf),
            Change::ResetEstimator,
            Change::Feedforward(true),
            Change::Filter(FilterChange::SensorNoise(None)),
            Change::Filter(FilterChange::SensorNoise(Some(1.5e-4))),
            Change::Filter(FilterChange::OutlierGate(11.34)),
            Change::Filter(FilterChange::QMotion(0.1)),
            Change::Stream {
                position: v,
                velocity: -v,
            },
            Change::Stop,
            Change::Release,
        ];
        for (i, change) in changes.into_iter().enumerate() {
            let rec = ControlRecord {
                step: 100 + i as u64,
                time_ns: 0,
                msg: ControlMsg {
                    id: 7 * i as u64,
                    change,
                },
            };
            let mut s = String::new();
            encode_control(&rec, &mut s);
            assert_eq!(decode_control(&parse(&s)).unwrap(), rec, "{s}");
        }
    }

    #[test]
    fn malformed_messages_are_errors_that_name_the_field() {
        let e = decode_control(&parse(r#"{"step":1,"id":2,"change":{"op":"goto"}}"#));
        assert_eq!(e.unwrap_err().to_string(), "missing or malformed `target`");
        let e = decode_control(&parse(r#"{"step":1,"id":2,"change":{"op":"fly"}}"#));
        assert!(e.unwrap_err().to_string().contains("fly"));
        let e = decode_input::<8>(&parse(r#"{"step":1,"reading":{"q":[1]}}"#));
        assert!(e.is_err());
    }
}
