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

use anyhow::{Context, Result};
use jservo_daemon::controller::MAX_KP;
use jservo_daemon::estimator::EstimatorKind;
use jservo_daemon::trajectory::Trajectory;
use jservo_daemon::workspace::Workspace;
use jservo_wire::connect::Connection;
use jservo_wire::control::{code, kind, ControlRequest, ControlResponse};
use jservo_wire::Names;
use nalgebra::Vector3;

use crate::rt::{Ack, Change, ControlMsg, Sample};
use crate::stats::{self, Timing};

/// How long a request waits for the loop to apply it.
const ACK_TIMEOUT: Duration = Duration::from_millis(500);
/// Fastest tip speed a circle may ask for, m/s.
const MAX_CIRCLE_SPEED: f64 = 2.0;

/// What the server needs.
pub struct Server {
    /// Service names.
    pub names: Names,
    /// Targets allowed.
    pub workspace: Workspace,
    /// Changes to the loop.
    pub controls: rtrb::Producer<ControlMsg>,
    /// The loop's acknowledgements.
    pub acks: rtrb::Consumer<Ack>,
    /// The loop's timing samples.
    pub samples: rtrb::Consumer<Sample>,
    /// Set when the daemon stops.
    pub stop: Arc<AtomicBool>,
}

fn fmt3(v: &Vector3<f64>) -> String {
    format!("[{}, {}, {}]", v.x, v.y, v.z)
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// The request as a loop change, or why it is refused. `None` means: answered without the loop.
fn validate(ws: &Workspace, req: &ControlRequest) -> Result<Option<(Change, String)>, String> {
    let v = &req.values;
    let change = match req.kind {
        kind::PING | kind::STATS => return Ok(None),
        kind::GOTO => {
            let p = Vector3::new(v[0], v[1], v[2]);
            ws.check(&p).map_err(|e| e.to_string())?;
            (Change::Goto(p), format!("target set to {}", fmt3(&p)))
        }
        kind::TRACK_PAPER => (
            Change::Track(Trajectory::PAPER),
            "tracking the paper's path (eq. 26, 10 s per two loops)".to_owned(),
        ),
        kind::TRACK_CIRCLE => {
            if !finite(&v[..5]) {
                return Err("circle parameters must be finite numbers".into());
            }
            let (c, r, period) = (Vector3::new(v[0], v[1], v[2]), v[3], v[4]);
            if !(r > 0.0 && r <= 5.0) {
                return Err(format!("radius must be > 0 and <= 5 m, got {r}"));
            }
            if !(period > 0.0) || 2.0 * std::f64::consts::PI * r / period > MAX_CIRCLE_SPEED {
                return Err(format!(
                    "period {period} s is too short for radius {r} m (tip speed limit \
                     {MAX_CIRCLE_SPEED} m/s)"
                ));
            }
            for corner in [Vector3::new(r, r, 0.0), Vector3::new(-r, -r, 0.0)] {
                ws.check(&(c + corner))
                    .map_err(|e| format!("the circle leaves the workspace: {e}"))?;
            }
            (
                Change::Track(Trajectory::Circle {
                    center: c,
                    radius: r,
                    period,
                }),
                format!(
                    "tracking a circle around {} of radius {r} m, {period} s per loop",
                    fmt3(&c)
                ),
            )
        }
        kind::HOLD => (Change::Hold, "holding the current tip position".to_owned()),
        kind::GAINS => {
            let k = Vector3::new(v[0], v[1], v[2]);
            if !k.iter().all(|x| x.is_finite() && *x > 0.0 && *x <= MAX_KP) {
                return Err(format!(
                    "gains must be finite, > 0 and <= {MAX_KP} 1/s, got {}",
                    fmt3(&k)
                ));
            }
            (Change::Gains(k), format!("kp set to {}", fmt3(&k)))
        }
        kind::ESTIMATOR => {
            let name = req.text().ok_or("the estimator name is not valid UTF-8")?;
            let k: EstimatorKind = name
                .parse()
                .map_err(|e: jservo_daemon::estimator::UnknownEstimator| e.to_string())?;
            (Change::Estimator(k), format!("estimator switched to {k}"))
        }
        kind::RESET_ESTIMATOR => (
            Change::ResetEstimator,
            "estimator reset to the nominal Jacobian at the current pose".to_owned(),
        ),
        kind::FEEDFORWARD => {
            let on = match v[0] {
                x if x == 1.0 => true,
                x if x == 0.0 => false,
                x => return Err(format!("feed-forward must be 0 or 1, got {x}")),
            };
            (
                Change::Feedforward(on),
                format!("feed-forward {}", if on { "on" } else { "off" }),
            )
        }
        other => return Err(format!("unknown request kind {other}")),
    };
    Ok(Some(change))
}

impl Server {
    fn drain(&mut self, timing: &mut Timing) {
        while let Ok(s) = self.samples.pop() {
            timing.wake.saturating_record(s.wake);
            timing.compute.saturating_record(s.compute);
            if s.round_trip != u64::MAX {
                timing.round_trip.saturating_record(s.round_trip);
            }
            if s.period != u64::MAX {
                timing.period.saturating_record(s.period);
            }
        }
    }

    fn stats(&mut self, timing: &mut Timing, req: &ControlRequest) -> ControlResponse {
        let reset = req.values[0];
        if reset != 0.0 && reset != 1.0 {
            return ControlResponse::new(code::REJECTED, "reset must be 0 or 1");
        }
        let dir = match req.text() {
            None => {
                return ControlResponse::new(code::REJECTED, "the directory is not valid UTF-8")
            }
            Some("") => None,
            Some(d) if !Path::new(d).is_absolute() => {
                return ControlResponse::new(
                    code::REJECTED,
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
                        code::REJECTED,
                        &format!("cannot write to {d}: {e}"),
                    )
                }
            }
        }
        let mut resp = ControlResponse::new(code::ACCEPTED, &msg);
        for (slot, (_, _, h)) in resp.stats.iter_mut().zip(timing.series()) {
            slot[..6].copy_from_slice(&jservo_wire::hist::percentiles_us(h));
            slot[6] = h.len() as f64;
        }
        if reset == 1.0 {
            for h in [
                &mut timing.wake,
                &mut timing.compute,
                &mut timing.round_trip,
                &mut timing.period,
            ] {
                h.reset();
            }
        }
        resp
    }

    fn apply(&mut self, id: u64, change: Change, what: String) -> ControlResponse {
        if self.controls.push(ControlMsg { id, change }).is_err() {
            return ControlResponse::new(code::REJECTED, "the control loop is busy; try again");
        }
        let until = Instant::now() + ACK_TIMEOUT;
        while Instant::now() < until {
            while let Ok(ack) = self.acks.pop() {
                if ack.id == id {
                    let mut r = ControlResponse::new(code::ACCEPTED, &what);
                    r.step = ack.step;
                    return r;
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        ControlResponse::new(
            code::REJECTED,
            "the control loop did not take the change within 500 ms (it may still apply it)",
        )
    }

    /// Serves until `stop` is set.
    pub fn run(mut self) -> Result<()> {
        let conn =
            Connection::new(&self.names, "jservod-control").context("control server node")?;
        let server = conn.control_server(&self.names.control())?;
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
                let resp = match req.kind {
                    kind::PING => ControlResponse::new(
                        code::ACCEPTED,
                        &format!("jservod for robot `{}` is running", self.names.robot()),
                    ),
                    kind::STATS => self.stats(&mut timing, &req),
                    _ => match validate(&self.workspace, &req) {
                        Err(why) => ControlResponse::new(code::REJECTED, &why),
                        Ok(None) => ControlResponse::new(code::REJECTED, "nothing to do"),
                        Ok(Some((change, what))) => {
                            next_id += 1;
                            self.apply(next_id, change, what)
                        }
                    },
                };
                // A client that died or gave up simply never reads this.
                let _ = request.send_copy(resp);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_plant::Youbot;

    fn ws() -> Workspace {
        Workspace::for_youbot(&Youbot::paper())
    }

    #[test]
    fn bad_requests_are_refused_with_a_reason() {
        let cases: Vec<(ControlRequest, &str)> = vec![
            (
                ControlRequest::new(kind::GOTO, &[f64::NAN, 0.0, 0.3]),
                "finite",
            ),
            (
                ControlRequest::new(kind::GOTO, &[1.0, 0.0, -0.3]),
                "below the floor",
            ),
            (
                ControlRequest::new(kind::GOTO, &[1.0, 0.0, 2.0]),
                "above the arm",
            ),
            (ControlRequest::new(kind::GAINS, &[1.0, 0.0, 1.0]), "gains"),
            (
                ControlRequest::new(kind::GAINS, &[1.0, f64::INFINITY, 1.0]),
                "gains",
            ),
            (ControlRequest::new(kind::FEEDFORWARD, &[0.5]), "0 or 1"),
            (
                ControlRequest::new(kind::TRACK_CIRCLE, &[0.0, 0.0, 0.3, 0.2, 0.1]),
                "too short",
            ),
            (
                ControlRequest::new(kind::TRACK_CIRCLE, &[0.0, 0.0, 0.3, -1.0, 5.0]),
                "radius",
            ),
            (
                ControlRequest::new(kind::TRACK_CIRCLE, &[9.9, 0.0, 0.3, 1.0, 10.0]),
                "workspace",
            ),
            (ControlRequest::new(99, &[]), "unknown request kind"),
        ];
        for (req, want) in cases {
            let err = validate(&ws(), &req).expect_err(want);
            assert!(err.contains(want), "{err} should mention {want}");
        }
        let mut est = ControlRequest::new(kind::ESTIMATOR, &[]);
        est.set_text("ekf");
        assert!(validate(&ws(), &est)
            .unwrap_err()
            .contains("unknown estimator"));
        est.text_len = 100_000;
        assert!(validate(&ws(), &est).is_err());
    }

    #[test]
    fn good_requests_become_changes() {
        let r = validate(&ws(), &ControlRequest::new(kind::GOTO, &[1.0, 0.75, 0.25]))
            .unwrap()
            .unwrap();
        assert_eq!(r.0, Change::Goto(Vector3::new(1.0, 0.75, 0.25)));
        let mut est = ControlRequest::new(kind::ESTIMATOR, &[]);
        est.set_text("kf");
        assert_eq!(
            validate(&ws(), &est).unwrap().unwrap().0,
            Change::Estimator(EstimatorKind::Kf)
        );
        assert!(validate(&ws(), &ControlRequest::new(kind::PING, &[]))
            .unwrap()
            .is_none());
    }
}
