//! The control server: a non-real-time thread of `jservod` that answers clients' requests over
//! iceoryx2 request-response. It validates every request (a rejected one changes nothing),
//! hands accepted changes to the control thread through a wait-free ring, waits for the loop's
//! acknowledgement, and answers. It also keeps its own timing histograms, fed by the loop's
//! sample ring, for `jservo stats`. Everything here may allocate; nothing here runs on the
//! control thread.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use jservo_core::controller::{check_gain_for_rate, MAX_KP};
use jservo_core::estimator::{EstimatorKind, FilterChange};
use jservo_core::human::sig;
use jservo_core::supervisor::{quaternion, Change, ControlMsg};
use jservo_core::trajectory::{OrientationPath, Trajectory};
use jservo_core::workspace::Workspace;
use jservo_wire::connect::{Connection, ControlServer, Reader};
use jservo_wire::control::{ControlRequest, ControlResponse, RequestKind, Status, Verdict};
use jservo_wire::listen::ListenerStats;
use jservo_wire::operators::{Answer, Asked, OperatorsSocket, Peer, Pending};
use jservo_wire::Names;
use nalgebra::Vector3;

use crate::claims::{Claims, Withdrawal};
use crate::rt::Sample;
use crate::stats::{self, Timing};

/// `--group`'s operators' socket, as the control server sees it: whole requests from its
/// thread, and the status to answer members with.
pub struct Operators {
    asks: std::sync::mpsc::Receiver<Pending>,
    status: Reader<Status>,
    /// Whether members may command.
    pub may_command: bool,
    /// Where the socket is.
    pub path: std::path::PathBuf,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// How long a request waits for the loop to apply it.
const ACK_TIMEOUT: Duration = Duration::from_millis(500);

/// What the server needs.
pub struct Server {
    /// Service names.
    pub names: Names,
    /// Targets allowed.
    pub workspace: Workspace,
    /// The loop's rate, Hz (gains are checked against it).
    pub rate_hz: f64,
    /// The loop steers the tip's pose (it takes target orientations).
    pub pose: bool,
    /// Changes to the loop.
    pub controls: rtrb::Producer<ControlMsg>,
    /// The loop's acknowledgements: (request id, step).
    pub acks: rtrb::Consumer<(u64, u64)>,
    /// Who decides each change's fate: the loop takes it or the server withdraws it.
    pub claims: Arc<Claims>,
    /// The loop's timing samples.
    pub samples: rtrb::Consumer<Sample>,
    /// The step the e-stop latched at (None: not stopped). Only this server sends `Stop` and
    /// `Release`, so it knows from their acknowledgements; goals are refused meanwhile.
    pub stopped: Option<u64>,
    /// Set when the daemon stops.
    pub stop: Arc<AtomicBool>,
    /// Writes recordings (`jservo record`).
    pub recorder: Arc<jservo_record::recorder::Recorder>,
    /// The `/jservo/config` message of a recording of this daemon.
    pub record_config: Arc<dyn Fn() -> String + Send + Sync>,
}

fn fmt3(v: &Vector3<f64>) -> String {
    format!("[{}, {}, {}]", v.x, v.y, v.z)
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// A path request's change: the path alone, or with the gains `kp` (all zero: keep) and the
/// feed-forward of `req.text` (`feedforward=on|off`; empty: keep), all taking effect together.
fn with_settings(
    req: &ControlRequest,
    rate_hz: f64,
    kp: &[f64],
    path: Trajectory,
    what: String,
) -> Result<(Change, String), String> {
    let text = req.text().ok_or("the settings are not valid UTF-8")?;
    let ff = match text {
        "" => None,
        "feedforward=on" => Some(true),
        "feedforward=off" => Some(false),
        other => return Err(format!("expected feedforward=on|off, got `{other}`")),
    };
    let keep = kp.iter().all(|k| *k == 0.0);
    if keep && ff.is_none() {
        return Ok((
            Change::Track(path),
            format!("{what}; gains and feed-forward unchanged"),
        ));
    }
    let gains = Vector3::from_column_slice(kp);
    if !keep
        && !gains
            .iter()
            .all(|k| k.is_finite() && *k > 0.0 && *k <= MAX_KP)
    {
        return Err(format!(
            "gains must be finite, > 0 and <= {MAX_KP} 1/s, got {}",
            fmt3(&gains)
        ));
    }
    if !keep {
        check_gain_for_rate(&gains, rate_hz)?;
    }
    let kp_text = if keep {
        "kp unchanged".to_owned()
    } else {
        format!("kp {}", fmt3(&gains))
    };
    let ff_text = match ff {
        Some(true) => "feed-forward on",
        Some(false) => "feed-forward off",
        None => "feed-forward unchanged",
    };
    Ok((
        Change::TrackWith {
            path,
            kp: (!keep).then_some(gains),
            feedforward: ff,
        },
        format!("{what}, with {kp_text} and {ff_text}"),
    ))
}

/// Whether `kind` sets a goal that moves the robot (refused while an e-stop is latched).
fn moves(kind: RequestKind) -> bool {
    matches!(
        kind,
        RequestKind::Goto
            | RequestKind::GotoPose
            | RequestKind::TrackPaper
            | RequestKind::TrackCircle
            | RequestKind::Hold
            | RequestKind::Stream
    )
}

/// The request as a loop change, or why it is refused. `None` means: answered without the loop.
fn validate(
    ws: &Workspace,
    rate_hz: f64,
    pose: bool,
    req: &ControlRequest,
) -> Result<Option<(Change, String)>, String> {
    let v = &req.values;
    let kind = req.kind().map_err(|e| e.to_string())?;
    let change = match kind {
        RequestKind::Ping | RequestKind::Stats | RequestKind::Record => return Ok(None),
        RequestKind::Goto => {
            let p = Vector3::new(v[0], v[1], v[2]);
            ws.check(&p).map_err(|e| e.to_string())?;
            (Change::Goto(p), format!("target set to {}", fmt3(&p)))
        }
        RequestKind::GotoPose => {
            if !pose {
                return Err(
                    "this daemon steers the tip's position: a target orientation needs \
                            a daemon started with --task pose"
                        .into(),
                );
            }
            let p = Vector3::new(v[0], v[1], v[2]);
            ws.check(&p).map_err(|e| e.to_string())?;
            let o = [v[3], v[4], v[5], v[6]];
            let norm = o.iter().map(|x| x * x).sum::<f64>().sqrt();
            // `quaternion` refuses a zero or non-finite one; a unit one is asked for besides.
            let orientation = quaternion(&o)
                .filter(|_| (norm - 1.0).abs() <= 1e-3)
                .ok_or_else(|| {
                    format!(
                        "the orientation must be a unit quaternion x,y,z,w, got {o:?} \
                         (norm {norm})"
                    )
                })?;
            let rpy = orientation.euler_angles();
            (
                Change::GotoPose {
                    position: p,
                    orientation,
                },
                format!(
                    "target set to {} turned to roll {:.4}, pitch {:.4}, yaw {:.4} rad",
                    fmt3(&p),
                    rpy.0,
                    rpy.1,
                    rpy.2
                ),
            )
        }
        RequestKind::TrackPaper => with_settings(
            req,
            rate_hz,
            &v[0..3],
            Trajectory::PAPER,
            "tracking the paper's path (eq. 26, 10 s per two loops)".to_owned(),
        )?,
        RequestKind::TrackCircle => {
            if !finite(&v[..5]) {
                return Err("circle parameters must be finite numbers".into());
            }
            let (c, r, period) = (Vector3::new(v[0], v[1], v[2]), v[3], v[4]);
            if !(r > 0.0 && r <= 5.0) {
                return Err(format!("radius must be > 0 and <= 5 m, got {r}"));
            }
            // Finite (checked above), so `<=` also refuses what `!(> 0)` would.
            let speed = 2.0 * std::f64::consts::PI * r / period;
            let max = ws.max_sustained_speed;
            if period <= 0.0 || speed > max {
                let shortest = 2.0 * std::f64::consts::PI * r / max;
                return Err(format!(
                    "a circle of radius {r} m in {period} s needs {} m/s, but the robot can keep \
                     up at most {max} m/s (its base's speed limit; the arm only adds speed until \
                     it runs out of reach): use --period >= {} s or a smaller radius",
                    sig(speed, 3),
                    sig((shortest * 1000.0).ceil() / 1000.0, 4)
                ));
            }
            for corner in [Vector3::new(r, r, 0.0), Vector3::new(-r, -r, 0.0)] {
                ws.check(&(c + corner))
                    .map_err(|e| format!("the circle leaves the workspace: {e}"))?;
            }
            with_settings(
                req,
                rate_hz,
                &v[5..8],
                Trajectory::Circle {
                    center: c,
                    radius: r,
                    period,
                },
                format!(
                    "tracking a circle around {} of radius {r} m, {period} s per loop",
                    fmt3(&c)
                ),
            )?
        }
        RequestKind::Swing => {
            if !pose {
                return Err(
                    "this daemon steers the tip's position: a swinging orientation \
                            needs a daemon started with --task pose"
                        .into(),
                );
            }
            if !finite(&v[..5]) {
                return Err("swing parameters must be finite numbers".into());
            }
            let (axis, amplitude, period) = (Vector3::new(v[0], v[1], v[2]), v[3], v[4]);
            if amplitude == 0.0 {
                (
                    Change::Orientation(OrientationPath::Fixed),
                    "the target orientation stays still along paths".to_owned(),
                )
            } else {
                if axis.norm() < 1e-9 {
                    return Err("the swing's axis must not be zero".into());
                }
                if !(0.0..=1.5).contains(&amplitude) {
                    return Err(format!("a swing of 0 to 1.5 rad, got {amplitude}"));
                }
                if !(period > 0.0 && period <= 3600.0) {
                    return Err(format!(
                        "a swing's period must be > 0 and <= 3600 s, got {period}"
                    ));
                }
                let axis = axis.normalize();
                (
                    Change::Orientation(OrientationPath::Swing {
                        axis,
                        amplitude,
                        period,
                    }),
                    format!(
                        "along paths the target orientation swings ±{amplitude} rad about {} \
                         every {period} s",
                        fmt3(&axis)
                    ),
                )
            }
        }
        RequestKind::Hold => (Change::Hold, "holding the current tip position".to_owned()),
        RequestKind::Stream => {
            let (p, vel) = (
                Vector3::new(v[0], v[1], v[2]),
                Vector3::new(v[3], v[4], v[5]),
            );
            ws.check(&p).map_err(|e| e.to_string())?;
            if !finite(&v[3..6]) || vel.norm() > ws.max_sustained_speed {
                return Err(format!(
                    "setpoint velocity {} m/s: must be finite and at most {} m/s (the base's \
                     speed)",
                    fmt3(&vel),
                    ws.max_sustained_speed
                ));
            }
            (
                Change::Stream {
                    position: p,
                    velocity: vel,
                },
                "streamed setpoint".to_owned(),
            )
        }
        RequestKind::Stop => (
            Change::Stop,
            "stopped: zero rates from this step on, until `jservo release`".to_owned(),
        ),
        RequestKind::Release => (
            Change::Release,
            "released: holding where the tip is (a new goal moves it)".to_owned(),
        ),
        RequestKind::Gains => {
            let k = Vector3::new(v[0], v[1], v[2]);
            if !k.iter().all(|x| x.is_finite() && *x > 0.0 && *x <= MAX_KP) {
                return Err(format!(
                    "gains must be finite, > 0 and <= {MAX_KP} 1/s, got {}",
                    fmt3(&k)
                ));
            }
            check_gain_for_rate(&k, rate_hz)?;
            (Change::Gains(k), format!("kp set to {}", fmt3(&k)))
        }
        RequestKind::Estimator => {
            let name = req.text().ok_or("the estimator name is not valid UTF-8")?;
            let k: EstimatorKind = name.parse().map_err(|e| format!("{e}"))?;
            (Change::Estimator(k), format!("estimator switched to {k}"))
        }
        RequestKind::Filter => {
            let text = req.text().ok_or("the setting is not valid UTF-8")?;
            let f = FilterChange::parse(text)?;
            (Change::Filter(f), format!("filter setting {f}"))
        }
        RequestKind::ResetEstimator => (
            Change::ResetEstimator,
            "estimator reset to the nominal Jacobian at the current pose".to_owned(),
        ),
        RequestKind::Feedforward => {
            let on = if v[0] == 1.0 {
                true
            } else if v[0] == 0.0 {
                false
            } else {
                return Err(format!("feed-forward must be 0 or 1, got {}", v[0]));
            };
            (
                Change::Feedforward(on),
                format!("feed-forward {}", if on { "on" } else { "off" }),
            )
        }
    };
    Ok(Some(change))
}

impl Server {
    fn drain(&mut self, timing: &mut Timing) {
        while let Ok(s) = self.samples.pop() {
            timing.record(&s);
        }
    }

    fn stats(&mut self, timing: &mut Timing, req: &ControlRequest) -> ControlResponse {
        let reset = req.values[0];
        if reset != 0.0 && reset != 1.0 {
            return ControlResponse::new(Verdict::Rejected, "reset must be 0 or 1");
        }
        let dir = match req.text() {
            None => {
                return ControlResponse::new(Verdict::Rejected, "the directory is not valid UTF-8")
            }
            Some("") => None,
            Some(d) if !Path::new(d).is_absolute() => {
                return ControlResponse::new(
                    Verdict::Rejected,
                    "the directory must be an absolute path",
                )
            }
            Some(d) => Some(d.to_owned()),
        };
        self.drain(timing);
        let mut msg = String::from("timing since start or last reset");
        if let Some(d) = &dir {
            match stats::write_hgrm(timing, Path::new(d)) {
                Ok(_) => msg = format!("wrote wake, compute, round_trip, period .hgrm to {d}"),
                Err(e) => {
                    return ControlResponse::new(
                        Verdict::Rejected,
                        &format!("cannot write to {d}: {e}"),
                    )
                }
            }
        }
        let mut resp = ControlResponse::new(Verdict::Accepted, &msg);
        for (slot, (_, _, h)) in resp.stats.iter_mut().zip(timing.series()) {
            *slot = jservo_wire::hist::report(h);
        }
        if reset == 1.0 {
            timing.reset();
        }
        resp
    }

    /// Starts or stops a recording (`jservo record`).
    fn record(&self, req: &ControlRequest) -> ControlResponse {
        let reject = |why: &str| ControlResponse::new(Verdict::Rejected, why);
        let Some(path) = req.text() else {
            return reject("the file name is not UTF-8 text");
        };
        if path.is_empty() {
            return match self.recorder.stop() {
                Some(o) => ControlResponse::new(Verdict::Accepted, &o.describe()),
                None => reject("no recording is running"),
            };
        }
        let seconds = req.values[0];
        if !(seconds.is_finite() && (0.0..=jservo_flags::args::MAX_SECONDS).contains(&seconds)) {
            return reject(&format!(
                "the duration must be within 0..={} s, got {seconds}",
                jservo_flags::args::MAX_SECONDS
            ));
        }
        let path = Path::new(path);
        if !path.is_absolute() {
            return reject("the file must be an absolute path (the daemon has its own directory)");
        }
        let file = match jservo_record::file::create(path) {
            Ok(f) => f,
            Err(e) => return reject(&e.to_string()),
        };
        let now = jservo_wire::monotonic_ns();
        let session = jservo_record::recorder::Session {
            path: path.to_owned(),
            file,
            config: (self.record_config)(),
            start_ns: now,
            duration_ns: (seconds > 0.0).then_some((seconds * 1e9) as u64),
        };
        match self.recorder.start(session) {
            Ok(()) => ControlResponse::new(
                Verdict::Accepted,
                &format!("recording to {}", path.display()),
            ),
            Err(e) => {
                // The file this request created is empty: remove it, nothing is lost.
                let _ = std::fs::remove_file(path);
                reject(&e)
            }
        }
    }

    fn apply(&mut self, id: u64, change: Change, what: String) -> ControlResponse {
        self.claims.pending(id);
        if self.controls.push(ControlMsg { id, change }).is_err() {
            // Never sent; withdrawn so that the slot says so too.
            let _ = self.claims.withdraw(id);
            return ControlResponse::new(
                Verdict::Rejected,
                "the control loop is busy; nothing changed, try again",
            );
        }
        if let Some(r) = self.wait_ack(id, &what, ACK_TIMEOUT) {
            return r;
        }
        match self.claims.withdraw(id) {
            Withdrawal::Withdrawn => ControlResponse::new(
                Verdict::Rejected,
                "the control loop did not take the change within 500 ms; it was withdrawn and \
                 will not apply (nothing changed)",
            ),
            // The loop took it at the last moment: it applies it in the step that took it,
            // whose acknowledgement is on its way.
            Withdrawal::AlreadyTaken => {
                // (Step 0: not known.)
                self.wait_ack(id, &what, ACK_TIMEOUT).unwrap_or_else(|| {
                    ControlResponse::new(
                        Verdict::Accepted,
                        &format!("{what} (taken by the loop; its step number came late)"),
                    )
                })
            }
        }
    }

    /// The loop's acknowledgement of `id` within `timeout`, as the answer.
    fn wait_ack(&mut self, id: u64, what: &str, timeout: Duration) -> Option<ControlResponse> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            while let Ok((acked, step)) = self.acks.pop() {
                if acked == id {
                    let mut r = ControlResponse::new(Verdict::Accepted, what);
                    r.step = step;
                    return Some(r);
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        None
    }

    pub fn open(names: &Names) -> Result<(Connection, ControlServer)> {
        let conn = Connection::new(names, "jservod-control").context("control server node")?;
        let server = conn.control_server(&names.control())?;
        Ok((conn, server))
    }

    /// The operators' socket for `group` (`may_command`: the members may command too),
    /// served from now on by its own thread (counted in `stats`, ended by the server's stop
    /// flag), with a reader of the status its members ask for.
    pub fn operators(
        conn: &Connection,
        group: &str,
        may_command: bool,
        stats: Arc<ListenerStats>,
        stop: Arc<AtomicBool>,
    ) -> Result<Operators> {
        let names = conn.names();
        let bb = conn
            .open_blackboard(&names.status())?
            .ok_or_else(|| anyhow!("the status service is missing"))?;
        let status = conn.reader::<Status>(&bb, &names.status())?;
        let socket = OperatorsSocket::bind(names.robot(), group, may_command)
            .map_err(|e| anyhow!("--group: {e}"))?;
        let path = socket.path().to_owned();
        let (thread, asks) = socket
            .start(stats, stop)
            .context("starting the operators' socket thread")?;
        Ok(Operators {
            asks,
            status,
            may_command,
            path,
            thread: Some(thread),
        })
    }

    /// Serves on `server` (and, for `--group`, the requests the operators' socket's thread
    /// hands over, answering the status from `status`) until `stop` is set. Nothing here waits
    /// on a peer: the owner's requests, the e-stop among them, are all served first in each
    /// round, then at most one member's.
    pub fn run(mut self, server: ControlServer, mut ops: Option<Operators>) -> Result<()> {
        let mut timing = Timing::new();
        let mut next_id = 1u64;
        while !self.stop.load(Ordering::Relaxed) {
            self.drain(&mut timing);
            loop {
                let request = match server.receive() {
                    Ok(Some(r)) => r,
                    Ok(None) => break,
                    Err(e) => {
                        eprintln!("jservod: control: receive failed: {e:?}");
                        break;
                    }
                };
                let req = *request.payload();
                let resp = self.answer(&mut timing, &mut next_id, &req);
                // A client that died or gave up simply never reads this.
                let _ = request.send_copy(resp);
            }
            if let Some(ops) = &mut ops {
                // Status asks are cheap: all that wait; a member's request, one per round.
                while let Ok(p) = ops.asks.try_recv() {
                    match p.asked {
                        Asked::Status => p.answer(Answer::Status(ops.status.rescan())),
                        Asked::Request(req) => {
                            let resp = match member_refusal(p.peer, ops.may_command, &req) {
                                Some(why) => ControlResponse::new(Verdict::Rejected, &why),
                                None => self.answer(&mut timing, &mut next_id, &req),
                            };
                            p.answer(Answer::Response(resp));
                            break;
                        }
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        if let Some(thread) = ops.and_then(|mut o| o.thread.take()) {
            let _ = thread.join();
        }
        Ok(())
    }

    /// The answer to one control request, whichever way it came.
    fn answer(
        &mut self,
        timing: &mut Timing,
        next_id: &mut u64,
        req: &ControlRequest,
    ) -> ControlResponse {
        match req.kind() {
            Ok(RequestKind::Ping) => ControlResponse::new(
                Verdict::Accepted,
                &format!("jservod for robot `{}` is running", self.names.robot()),
            ),
            Ok(RequestKind::Stats) => self.stats(timing, req),
            Ok(RequestKind::Record) => self.record(req),
            Ok(kind) if moves(kind) && self.stopped.is_some() => {
                let step = self.stopped.unwrap_or_default();
                ControlResponse::new(
                    Verdict::Rejected,
                    &format!(
                        "the robot is stopped (e-stop latched at step {step}): \
                         `jservo release` first; nothing changed"
                    ),
                )
            }
            Ok(RequestKind::Release) if self.stopped.is_none() => {
                ControlResponse::new(Verdict::Accepted, "not stopped: nothing to release")
            }
            _ => match validate(&self.workspace, self.rate_hz, self.pose, req) {
                Err(why) => ControlResponse::new(Verdict::Rejected, &why),
                Ok(None) => ControlResponse::new(Verdict::Rejected, "nothing to do"),
                Ok(Some((change, what))) => {
                    *next_id += 1;
                    let r = self.apply(*next_id, change, what);
                    if r.accepted() {
                        match change {
                            Change::Stop => {
                                self.stopped.get_or_insert(r.step);
                            }
                            Change::Release => self.stopped = None,
                            _ => {}
                        }
                    }
                    r
                }
            },
        }
    }
}

/// Why a member of the operators' group may not make this request (`None`: they may). Members
/// read (a ping, the statistics); with `--group-may-command` they also command, but never make
/// the daemon write a file with its user's rights (`record`, `stats --hgrm-dir`).
fn member_refusal(peer: Peer, may_command: bool, req: &ControlRequest) -> Option<String> {
    if peer == Peer::Owner {
        return None;
    }
    let kind = req.kind().ok();
    let writes_file =
        kind == Some(RequestKind::Record) || (kind == Some(RequestKind::Stats) && req.text_len > 0);
    if writes_file {
        return Some(
            "operators of the group may not make the daemon write files (record, stats \
             --hgrm-dir): ask the robot's owner; nothing changed"
                .into(),
        );
    }
    let reads = kind == Some(RequestKind::Ping)
        || (kind == Some(RequestKind::Stats) && req.values[0] == 0.0);
    (!reads && !may_command).then(|| {
        "operators of the group may read the status only (the daemon runs without \
         --group-may-command); nothing changed"
            .into()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_model::Youbot;

    fn ws() -> Workspace {
        Workspace::for_youbot(&Youbot::paper())
    }

    #[test]
    fn bad_requests_are_refused_with_a_reason() {
        let cases: Vec<(ControlRequest, &str)> = vec![
            (
                ControlRequest::new(RequestKind::Goto, &[f64::NAN, 0.0, 0.3]),
                "finite",
            ),
            (
                ControlRequest::new(RequestKind::Goto, &[1.0, 0.0, -0.3]),
                "below the floor",
            ),
            (
                ControlRequest::new(RequestKind::Goto, &[1.0, 0.0, 2.0]),
                "above the arm",
            ),
            (
                ControlRequest::new(RequestKind::Gains, &[1.0, 0.0, 1.0]),
                "gains",
            ),
            (
                ControlRequest::new(RequestKind::Gains, &[1.0, f64::INFINITY, 1.0]),
                "gains",
            ),
            (
                ControlRequest::new(RequestKind::Feedforward, &[0.5]),
                "0 or 1",
            ),
            (
                ControlRequest::new(RequestKind::TrackCircle, &[0.0, 0.0, 0.3, 0.2, 0.1]),
                "use --period >= 1.571 s",
            ),
            (
                // 6.28 m/s: the arm could start it, the 0.8 m/s base could never keep it up.
                ControlRequest::new(RequestKind::TrackCircle, &[0.0, 0.0, 0.3, 5.0, 5.0]),
                "needs 6.28 m/s, but the robot can keep up at most 0.8 m/s",
            ),
            (
                ControlRequest::new(RequestKind::TrackCircle, &[0.0, 0.0, 0.3, -1.0, 5.0]),
                "radius",
            ),
            (
                ControlRequest::new(RequestKind::TrackCircle, &[9.9, 0.0, 0.3, 1.0, 10.0]),
                "workspace",
            ),
            (
                ControlRequest {
                    kind: 99,
                    ..ControlRequest::default()
                },
                "unknown request kind",
            ),
        ];
        for (req, want) in cases {
            let err = validate(&ws(), 1000.0, false, &req).expect_err(want);
            assert!(err.contains(want), "{err} should mention {want}");
        }
        let mut est = ControlRequest::new(RequestKind::Estimator, &[]);
        est.set_text("ekf");
        assert!(validate(&ws(), 1000.0, false, &est)
            .unwrap_err()
            .contains("unknown estimator"));
        est.text_len = 100_000;
        assert!(validate(&ws(), 1000.0, false, &est).is_err());
    }

    /// A target orientation: only a pose daemon takes one, and only a unit quaternion of
    /// finite numbers (normalised as it is taken), with its position inside the workspace.
    #[test]
    fn a_pose_target_is_checked() {
        let pose = |v: &[f64]| ControlRequest::new(RequestKind::GotoPose, v);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let good = [1.0, 0.75, 0.25, 0.0, 0.0, h, h];
        let e = validate(&ws(), 1000.0, false, &pose(&good)).unwrap_err();
        assert!(e.contains("--task pose"), "{e}");
        for (v, why) in [
            ([1.0, 0.75, 0.25, 0.0, 0.0, 0.0, 0.0], "unit quaternion"),
            ([1.0, 0.75, 0.25, 0.0, 0.0, 0.9, 0.9], "unit quaternion"),
            (
                [1.0, 0.75, 0.25, f64::NAN, 0.0, 0.0, 1.0],
                "unit quaternion",
            ),
            ([1.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0], "reach"),
        ] {
            let e = validate(&ws(), 1000.0, true, &pose(&v)).unwrap_err();
            assert!(e.contains(why), "{v:?}: {e}");
        }
        let (change, what) = validate(&ws(), 1000.0, true, &pose(&good))
            .unwrap()
            .unwrap();
        let Change::GotoPose {
            position,
            orientation,
        } = change
        else {
            panic!("{change:?}");
        };
        assert_eq!(position, Vector3::new(1.0, 0.75, 0.25));
        assert!((orientation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-7);
        assert!(what.contains("yaw 1.5708"), "{what}");
    }

    /// A swinging orientation: only for a pose daemon, a non-zero axis (normalised), 0 to
    /// 1.5 rad, a positive period; amplitude 0 keeps the orientation still.
    #[test]
    fn a_swing_is_checked() {
        let swing = |v: &[f64]| ControlRequest::new(RequestKind::Swing, v);
        let e = validate(&ws(), 1000.0, false, &swing(&[0.0, 0.0, 1.0, 0.3, 10.0])).unwrap_err();
        assert!(e.contains("--task pose"), "{e}");
        for (v, why) in [
            ([0.0, 0.0, 0.0, 0.3, 10.0], "axis"),
            ([0.0, 0.0, 1.0, 2.0, 10.0], "1.5 rad"),
            ([0.0, 0.0, 1.0, 0.3, 0.0], "period"),
            ([0.0, f64::NAN, 1.0, 0.3, 10.0], "finite"),
        ] {
            let e = validate(&ws(), 1000.0, true, &swing(&v)).unwrap_err();
            assert!(e.contains(why), "{v:?}: {e}");
        }
        let (change, _) = validate(&ws(), 1000.0, true, &swing(&[0.0, 0.0, 2.0, 0.3, 10.0]))
            .unwrap()
            .unwrap();
        assert_eq!(
            change,
            Change::Orientation(OrientationPath::Swing {
                axis: Vector3::z(),
                amplitude: 0.3,
                period: 10.0
            })
        );
        let (still, _) = validate(&ws(), 1000.0, true, &swing(&[0.0; 5]))
            .unwrap()
            .unwrap();
        assert_eq!(still, Change::Orientation(OrientationPath::Fixed));
    }

    #[test]
    fn good_requests_become_changes() {
        let r = validate(
            &ws(),
            1000.0,
            false,
            &ControlRequest::new(RequestKind::Goto, &[1.0, 0.75, 0.25]),
        )
        .unwrap()
        .unwrap();
        assert_eq!(r.0, Change::Goto(Vector3::new(1.0, 0.75, 0.25)));
        let mut est = ControlRequest::new(RequestKind::Estimator, &[]);
        est.set_text("kf");
        assert_eq!(
            validate(&ws(), 1000.0, false, &est).unwrap().unwrap().0,
            Change::Estimator(EstimatorKind::Kf)
        );
        assert!(validate(
            &ws(),
            1000.0,
            false,
            &ControlRequest::new(RequestKind::Ping, &[])
        )
        .unwrap()
        .is_none());
    }

    /// A frozen loop: the server's answer "rejected" is the truth, because the loop, when it
    /// resumes, finds the change withdrawn and drops it; a loop that takes it in time gets it.
    #[test]
    fn a_change_the_loop_did_not_take_is_withdrawn_and_never_applied() {
        let (controls, mut loop_side) = rtrb::RingBuffer::<ControlMsg>::new(64);
        let (mut acks_tx, acks) = rtrb::RingBuffer::<(u64, u64)>::new(64);
        let (_samples_tx, samples) = rtrb::RingBuffer::<Sample>::new(16);
        let claims = Arc::new(Claims::default());
        let mut server = Server {
            names: Names::new("claims-test").unwrap(),
            workspace: ws(),
            rate_hz: 1000.0,
            pose: false,
            controls,
            acks,
            claims: Arc::clone(&claims),
            samples,
            stopped: None,
            stop: Arc::new(AtomicBool::new(false)),
            recorder: Arc::new(jservo_record::recorder::Recorder::new::<8>().unwrap().0),
            record_config: Arc::new(String::new),
        };
        let target = Change::Goto(Vector3::new(1.0, 0.75, 0.25));
        let r = server.apply(1, target, "target set".into());
        assert!(!r.accepted());
        assert!(
            r.message().contains("withdrawn and will not apply"),
            "{}",
            r.message()
        );
        // The loop resumes: the change is there, but not for it.
        let msg = loop_side.pop().unwrap();
        assert!(!claims.take(msg.id), "a withdrawn change was applied");
        // A loop that takes the next one and acknowledges it: accepted, with its step.
        let loop_thread = std::thread::spawn(move || loop {
            if let Ok(m) = loop_side.pop() {
                assert!(claims.take(m.id));
                acks_tx.push((m.id, 42)).unwrap();
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        });
        let r = server.apply(2, target, "target set".into());
        loop_thread.join().unwrap();
        assert_eq!((r.accepted(), r.step), (true, 42));
    }
}
