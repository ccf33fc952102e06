//! `jservo.connect`: a running daemon's client, through the CLI's own link
//! (`jservo_client::command::link::Link`: the status blackboard, the control service, the
//! operators' socket under `JSERVO_OWNER`), so its requests are checked and answered as the
//! CLI's are.

use clap::{CommandFactory, Parser};
use jservo_client::cli::TrackArgs;
use jservo_client::command::link::Link;
use jservo_client::command::ops::{track_requests, Arrival};
use jservo_client::command::recording::record_until;
use jservo_client::command::stream::hold_at_the_end;
use jservo_core::estimator::EstimatorKind;
use jservo_core::request::Request;
use jservo_wire::connect::ControlClient;
use jservo_wire::report;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::time::Duration;

/// One robot's daemon. Not shared between Python threads (iceoryx2's node is this thread's).
#[pyclass(module = "jservo._jservo", name = "Link", unsendable)]
pub struct PyLink {
    link: Link,
    robot: String,
    /// The control client a stream keeps open between its setpoints (dropped on a failure:
    /// the next setpoint opens a fresh one, so a restarted daemon is found).
    streaming: std::cell::RefCell<Option<ControlClient>>,
}

impl PyLink {
    /// Sends `req`: the daemon's message and the step it took effect at, or its refusal as
    /// `jservo.Rejected`.
    fn change(&self, req: &Request) -> PyResult<(String, u64)> {
        let resp = self.link.request(req).map_err(crate::anyhow_error)?;
        if resp.accepted() {
            Ok((resp.message().to_owned(), resp.step))
        } else {
            Err(crate::Rejected::new_err(resp.message().to_owned()))
        }
    }
}

/// `jservo track`'s arguments on their own.
#[derive(Parser)]
#[command(name = "track", no_binary_name = true)]
struct Track {
    #[command(flatten)]
    args: TrackArgs,
}

/// `jservo record`'s arguments on their own.
#[derive(Parser)]
#[command(name = "record", no_binary_name = true)]
struct Record {
    #[command(flatten)]
    args: jservo_client::cli::RecordArgs,
}

/// The keywords `Client.track` takes: `jservo track`'s flags but `--robot`.
#[pyfunction]
pub fn track_keywords() -> Vec<String> {
    let mut out = crate::sim::keywords(&Track::command());
    out.retain(|k| k != "robot");
    out
}

/// R = Rz(yaw)·Ry(pitch)·Rx(roll) as a quaternion x, y, z, w (as `goto --rpy`).
#[pyfunction]
pub fn quat_from_rpy(rpy: [f64; 3]) -> [f64; 4] {
    jservo_model::so3::xyzw_from_rpy(rpy)
}

#[pymethods]
impl PyLink {
    #[new]
    fn new(robot: &str) -> PyResult<Self> {
        Ok(PyLink {
            link: Link::new(robot).map_err(crate::anyhow_error)?,
            robot: robot.to_owned(),
            streaming: std::cell::RefCell::new(None),
        })
    }

    /// The robot's name.
    #[getter]
    fn robot(&self) -> &str {
        &self.robot
    }

    /// The status as `jservo status --json` prints it (text).
    fn status_json(&self) -> PyResult<String> {
        let st = self.link.status().map_err(crate::anyhow_error)?;
        Ok(report::status(&st).to_string())
    }

    /// Whether the daemon's control service answers now.
    fn answers(&self) -> bool {
        self.link.answers()
    }

    /// A goal at `position` (m), turned to `orientation` (a unit quaternion x, y, z, w) in the
    /// pose task. With `wait` = (tolerance m, turn tolerance rad, timeout s), checked before
    /// anything is sent, it waits as `goto --wait` does: the "arrived" line, or
    /// `jservo.Overtaken`, `jservo.NotReached`, `TimeoutError`, `ConnectionError`; else the acknowledgement.
    #[pyo3(signature = (position, orientation=None, wait=None))]
    fn goto(
        &self,
        position: [f64; 3],
        orientation: Option<[f64; 4]>,
        wait: Option<(f64, f64, f64)>,
    ) -> PyResult<String> {
        if let Some((tolerance, turn_tolerance, timeout)) = wait {
            for (name, v) in [
                ("tolerance", tolerance),
                ("turn_tolerance", turn_tolerance),
                ("timeout", timeout),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(PyValueError::new_err(format!(
                        "{name} must be a positive number, got {v}"
                    )));
                }
            }
        }
        let (message, step) = self.change(&match orientation {
            Some(o) => Request::GotoPose {
                position,
                orientation: o,
            },
            None => Request::Goto(position),
        })?;
        let Some((tolerance, turn_tolerance, timeout)) = wait else {
            return Ok(message);
        };
        let arrival = Arrival {
            target: position,
            orientation,
            tolerance,
            turn_tolerance,
            timeout,
        };
        // The wait keeps the interpreter (the link belongs to this thread, so it cannot be
        // handed to a detached closure): Ctrl-C is seen when it returns.
        arrival.wait(&self.link, step).map_err(crate::anyhow_error)
    }

    /// `jservo track`'s requests for its arguments `flags` (the path's name, then
    /// `--name=value` words; `--robot` is this link's): the last acknowledgement.
    fn track(&self, flags: Vec<String>) -> PyResult<(String, u64)> {
        let mut words = flags;
        words.push(format!("--robot={}", self.robot));
        let parsed = Track::try_parse_from(&words).map_err(crate::clap_error)?;
        let mut last = None;
        for req in track_requests(&parsed.args) {
            last = Some(self.change(&req)?);
        }
        Ok(last.expect("a path request at least"))
    }

    /// New gains, 1/s per axis.
    fn gains(&self, kp: [f64; 3]) -> PyResult<(String, u64)> {
        self.change(&Request::Gains(kp))
    }

    /// Switch the estimator.
    fn estimator(&self, kind: &str) -> PyResult<(String, u64)> {
        let kind = kind
            .parse::<EstimatorKind>()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        self.change(&Request::Estimator(kind))
    }

    /// One live filter setting, `key=value` (as `jservo estimator --set`).
    fn filter(&self, setting: &str) -> PyResult<(String, u64)> {
        self.change(&Request::Filter(setting.to_owned()))
    }

    /// Feed-forward on or off.
    fn feedforward(&self, on: bool) -> PyResult<(String, u64)> {
        self.change(&Request::Feedforward(on))
    }

    /// Hold where the tip is.
    fn hold(&self) -> PyResult<(String, u64)> {
        self.change(&Request::Hold)
    }

    /// E-stop: zero rates in the step that acknowledges it; goals refused until `release`.
    fn stop(&self) -> PyResult<(String, u64)> {
        self.change(&Request::Stop)
    }

    /// End an e-stop: hold where the tip stopped.
    fn release(&self) -> PyResult<(String, u64)> {
        self.change(&Request::Release)
    }

    /// Restart the estimator from the nominal model.
    fn reset_estimator(&self) -> PyResult<(String, u64)> {
        self.change(&Request::ResetEstimator)
    }

    /// `jservo record FILE --duration SECONDS`: the finished file's report (text, as
    /// `--json` prints it).
    fn record(&self, path: std::path::PathBuf, seconds: f64) -> PyResult<String> {
        let args = Record::try_parse_from([
            path.as_os_str().to_owned(),
            format!("--duration={seconds}").into(),
            format!("--robot={}", self.robot).into(),
        ])
        .map_err(crate::clap_error)?;
        let never = std::sync::atomic::AtomicBool::new(false);
        let done =
            record_until(&self.link, &args.args, &never, false).map_err(crate::anyhow_error)?;
        Ok(done.json().to_string())
    }

    /// The end of a stream of which `applied` setpoints were taken: the hold `jservo stream`
    /// asks for at the end of its input, if the loop still follows the stream (None if not).
    fn stream_end(&self, applied: u64) -> PyResult<Option<String>> {
        let open = self.streaming.borrow_mut().take();
        let Some(client) = open else {
            return Ok(None);
        };
        hold_at_the_end(&self.link, &client, applied).map_err(crate::anyhow_error)
    }

    /// One streamed setpoint (m) with its velocity (m/s), as `jservo stream` sends each line:
    /// on a control client kept open between setpoints, its answer polled every 50 µs.
    fn stream_point(&self, position: [f64; 3], velocity: [f64; 3]) -> PyResult<(String, u64)> {
        let req = Request::Stream { position, velocity };
        let mut open = self.streaming.borrow_mut();
        if open.is_none() {
            *open = Some(self.link.requester().map_err(crate::anyhow_error)?);
        }
        let client = open.as_ref().expect("opened above");
        let resp = match self.link.ask(client, &req, Duration::from_micros(50)) {
            Ok(r) => r,
            Err(e) => {
                *open = None;
                return Err(crate::anyhow_error(e));
            }
        };
        if resp.accepted() {
            Ok((resp.message().to_owned(), resp.step))
        } else {
            Err(crate::Rejected::new_err(resp.message().to_owned()))
        }
    }
}
