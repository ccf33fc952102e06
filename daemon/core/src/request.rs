//! What an operator asks of a running loop, typed: [`Request`]. One encoding to the wire form
//! ([`Request::encode`] → [`WireForm`]: a kind code, eight numbers and a text, which
//! `jservo_wire::control::ControlRequest` carries as plain bytes) and one decoding back
//! ([`Request::decode`]: anything a peer sends, garbage included, is a request or an error that
//! says why), and one place where a request is checked against the loop it is for and becomes
//! the loop's [`Change`] ([`Request::validate`]). The client writes requests only through
//! here; the daemon's control server reads them only through here.

use nalgebra::Vector3;

use crate::controller::{check_gain_for_rate, MAX_KP};
use crate::estimator::{EstimatorKind, FilterChange};
use crate::human::sig;
use crate::supervisor::{quaternion, Change};
use crate::trajectory::{OrientationPath, Trajectory};
use crate::workspace::Workspace;

/// Bytes of text a request or a response carries.
pub const TEXT: usize = 240;

/// Longest duration or timeout anything accepts, seconds (~116 days): a bound, so that no
/// value a user can type overflows a clock.
pub const MAX_SECONDS: f64 = 1e7;

crate::named_enum! {
    /// What a request asks for, as its wire code.
    pub enum RequestKind: "request kind" {
        /// Is anybody there? (no change)
        Ping = 1 => "ping",
        /// New setpoint `values[0..3]`.
        Goto = 2 => "goto",
        /// The paper's tracking path; gains `values[0..3]` (all 0: keep the current ones) and
        /// `text` `feedforward=on|off` (empty: keep).
        TrackPaper = 3 => "track-paper",
        /// A circle: centre `values[0..3]`, radius `values[3]`, period `values[4]`; gains
        /// `values[5..8]` and `text` as for [`RequestKind::TrackPaper`].
        TrackCircle = 4 => "track-circle",
        /// Stop where the tip is.
        Hold = 5 => "hold",
        /// Gains `values[0..3]`.
        Gains = 6 => "gains",
        /// Switch estimator to the one named in `text`.
        Estimator = 7 => "estimator",
        /// Restart the estimator from the nominal Jacobian at the current pose.
        ResetEstimator = 8 => "reset-estimator",
        /// Feed-forward on (`values[0]` = 1) or off (0).
        Feedforward = 9 => "feedforward",
        /// Timing percentiles now; `values[0]` = 1 resets them afterwards; a non-empty `text` is
        /// a directory to write `.hgrm` files into.
        Stats = 10 => "stats",
        /// One filter setting, `text` = `key=value` (see `FilterChange::parse`).
        Filter = 11 => "filter",
        /// E-stop: zero rates at once, latched until `release`.
        Stop = 12 => "stop",
        /// End an e-stop: hold where the tip is.
        Release = 13 => "release",
        /// A streamed setpoint `values[0..3]` with its velocity `values[3..6]`.
        Stream = 14 => "stream",
        /// Record every step to the new file `text` (an absolute path) for `values[0]` seconds
        /// (0: until asked to stop); an empty `text` stops the running recording.
        Record = 15 => "record",
        /// New setpoint `values[0..3]` and target orientation `values[3..7]`, a quaternion
        /// `[x, y, z, w]` in the sensor's frame (the pose task; a position daemon refuses it).
        GotoPose = 16 => "goto-pose",
        /// How the pose task's target orientation moves while a path is tracked: a swing of
        /// `values[3]` rad about the axis `values[0..3]` (sensor frame), `values[4]` seconds
        /// per swing there and back; amplitude 0: still.
        Swing = 17 => "swing",
    }
}

/// A request as it crosses the wire: its kind's code, eight numbers, a text.
#[derive(Debug, Clone, PartialEq)]
pub struct WireForm {
    /// A [`RequestKind`] code (any `u32` may arrive).
    pub kind: u32,
    /// The numbers (their meaning per kind: [`RequestKind`]).
    pub values: [f64; 8],
    /// The text (UTF-8, at most [`TEXT`] bytes).
    pub text: String,
}

/// What a path request changes besides the path, all in the step that starts it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PathSettings {
    /// New gains, 1/s (None: keep).
    pub kp: Option<[f64; 3]>,
    /// Feed-forward on or off (None: keep).
    pub feedforward: Option<bool>,
}

/// One operator's request.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// Is anybody there?
    Ping,
    /// Go to a point, m.
    Goto([f64; 3]),
    /// Go to a point and turn to an orientation `[x, y, z, w]` (the pose task).
    GotoPose {
        /// The point, m.
        position: [f64; 3],
        /// The orientation, a unit quaternion `[x, y, z, w]`.
        orientation: [f64; 4],
    },
    /// Track the paper's path.
    TrackPaper(PathSettings),
    /// Track a horizontal circle.
    TrackCircle {
        /// Its centre, m.
        center: [f64; 3],
        /// Its radius, m.
        radius: f64,
        /// Seconds per loop.
        period: f64,
        /// Gains and feed-forward with it.
        settings: PathSettings,
    },
    /// How the target orientation moves along paths (the pose task).
    Swing {
        /// The axis (sensor frame).
        axis: [f64; 3],
        /// Radians either way (0: still).
        amplitude: f64,
        /// Seconds per swing there and back.
        period: f64,
    },
    /// Hold where the tip is.
    Hold,
    /// New gains, 1/s.
    Gains([f64; 3]),
    /// Switch to this estimator.
    Estimator(EstimatorKind),
    /// One filter setting, `key=value`.
    Filter(String),
    /// Restart the estimator from the nominal model.
    ResetEstimator,
    /// Feed-forward on or off.
    Feedforward(bool),
    /// The timing statistics, reset afterwards if asked, written as `.hgrm` into a directory.
    Stats {
        /// Reset after reading.
        reset: bool,
        /// An absolute directory for the `.hgrm` files.
        hgrm_dir: Option<String>,
    },
    /// E-stop.
    Stop,
    /// End an e-stop.
    Release,
    /// A streamed setpoint.
    Stream {
        /// The setpoint, m.
        position: [f64; 3],
        /// Its velocity, m/s.
        velocity: [f64; 3],
    },
    /// Record every step to a new file (absolute path) for `seconds` (0: until stopped), or
    /// (no file) stop the running recording.
    Record {
        /// The new file; None: stop.
        file: Option<String>,
        /// How long, s (0: until stopped).
        seconds: f64,
    },
}

fn xyz(v: &[f64]) -> [f64; 3] {
    [v[0], v[1], v[2]]
}

/// A switch as a number: 1 on, 0 off, anything else none.
fn flag(x: f64) -> Option<bool> {
    if x == 1.0 {
        Some(true)
    } else if x == 0.0 {
        Some(false)
    } else {
        None
    }
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

fn fmt3(v: &[f64; 3]) -> String {
    format!("[{}, {}, {}]", v[0], v[1], v[2])
}

fn fmtv(v: &Vector3<f64>) -> String {
    fmt3(&[v.x, v.y, v.z])
}

impl PathSettings {
    fn decode(kp: &[f64], text: &str) -> Result<PathSettings, String> {
        let feedforward = match text {
            "" => None,
            "feedforward=on" => Some(true),
            "feedforward=off" => Some(false),
            other => return Err(format!("expected feedforward=on|off, got `{other}`")),
        };
        let kp = if kp.iter().all(|k| *k == 0.0) {
            None
        } else {
            Some(xyz(kp))
        };
        Ok(PathSettings { kp, feedforward })
    }

    fn encode(&self, kp: &mut [f64], text: &mut String) {
        if let Some(k) = self.kp {
            kp.copy_from_slice(&k);
        }
        *text = match self.feedforward {
            None => String::new(),
            Some(true) => "feedforward=on".into(),
            Some(false) => "feedforward=off".into(),
        };
    }
}

/// Gains a loop at `rate_hz` can take: finite, > 0, at most [`MAX_KP`], and not so high for
/// the rate that the discrete loop overshoots.
fn check_gains(k: &[f64; 3], rate_hz: f64) -> Result<Vector3<f64>, String> {
    let k = Vector3::from(*k);
    if !k.iter().all(|x| x.is_finite() && *x > 0.0 && *x <= MAX_KP) {
        return Err(format!(
            "gains must be finite, > 0 and <= {MAX_KP} 1/s, got {}",
            fmt3(&[k.x, k.y, k.z])
        ));
    }
    check_gain_for_rate(&k, rate_hz)?;
    Ok(k)
}

/// What a request is checked against: the loop it is for.
#[derive(Debug, Clone, Copy)]
pub struct Context<'a> {
    /// Targets allowed.
    pub workspace: &'a Workspace,
    /// The loop's rate, Hz (gains are checked against it).
    pub rate_hz: f64,
    /// The loop steers the tip's pose (it takes target orientations).
    pub pose: bool,
}

impl Request {
    /// Its kind.
    pub fn kind(&self) -> RequestKind {
        match self {
            Request::Ping => RequestKind::Ping,
            Request::Goto(_) => RequestKind::Goto,
            Request::GotoPose { .. } => RequestKind::GotoPose,
            Request::TrackPaper(_) => RequestKind::TrackPaper,
            Request::TrackCircle { .. } => RequestKind::TrackCircle,
            Request::Swing { .. } => RequestKind::Swing,
            Request::Hold => RequestKind::Hold,
            Request::Gains(_) => RequestKind::Gains,
            Request::Estimator(_) => RequestKind::Estimator,
            Request::Filter(_) => RequestKind::Filter,
            Request::ResetEstimator => RequestKind::ResetEstimator,
            Request::Feedforward(_) => RequestKind::Feedforward,
            Request::Stats { .. } => RequestKind::Stats,
            Request::Stop => RequestKind::Stop,
            Request::Release => RequestKind::Release,
            Request::Stream { .. } => RequestKind::Stream,
            Request::Record { .. } => RequestKind::Record,
        }
    }

    /// Whether it sets a goal that moves the robot (refused while an e-stop is latched).
    pub fn moves(&self) -> bool {
        matches!(
            self,
            Request::Goto(_)
                | Request::GotoPose { .. }
                | Request::TrackPaper(_)
                | Request::TrackCircle { .. }
                | Request::Hold
                | Request::Stream { .. }
        )
    }

    /// Whether the daemon would write a file for it (`record`, `stats` with a directory):
    /// never for another user.
    pub fn writes_file(&self) -> bool {
        matches!(
            self,
            Request::Record { file: Some(_), .. }
                | Request::Stats {
                    hgrm_dir: Some(_),
                    ..
                }
        )
    }

    /// Whether it only reads (a ping, the statistics without reset or files).
    pub fn reads_only(&self) -> bool {
        matches!(
            self,
            Request::Ping
                | Request::Stats {
                    reset: false,
                    hgrm_dir: None
                }
        )
    }

    /// The wire form.
    pub fn encode(&self) -> WireForm {
        let mut v = [0.0; 8];
        let mut text = String::new();
        match self {
            Request::Ping
            | Request::Hold
            | Request::ResetEstimator
            | Request::Stop
            | Request::Release => {}
            Request::Goto(p) => v[..3].copy_from_slice(p),
            Request::GotoPose {
                position,
                orientation,
            } => {
                v[..3].copy_from_slice(position);
                v[3..7].copy_from_slice(orientation);
            }
            Request::TrackPaper(s) => s.encode(&mut v[..3], &mut text),
            Request::TrackCircle {
                center,
                radius,
                period,
                settings,
            } => {
                v[..3].copy_from_slice(center);
                v[3] = *radius;
                v[4] = *period;
                settings.encode(&mut v[5..8], &mut text);
            }
            Request::Swing {
                axis,
                amplitude,
                period,
            } => {
                v[..3].copy_from_slice(axis);
                v[3] = *amplitude;
                v[4] = *period;
            }
            Request::Gains(k) => v[..3].copy_from_slice(k),
            Request::Estimator(k) => text = k.as_str().to_owned(),
            Request::Filter(f) => text.clone_from(f),
            Request::Feedforward(on) => v[0] = f64::from(u8::from(*on)),
            Request::Stats { reset, hgrm_dir } => {
                v[0] = f64::from(u8::from(*reset));
                text = hgrm_dir.clone().unwrap_or_default();
            }
            Request::Stream { position, velocity } => {
                v[..3].copy_from_slice(position);
                v[3..6].copy_from_slice(velocity);
            }
            Request::Record { file, seconds } => {
                v[0] = *seconds;
                text = file.clone().unwrap_or_default();
            }
        }
        WireForm {
            kind: self.kind().code(),
            values: v,
            text,
        }
    }

    /// The request a wire form carries, or why it carries none (an unknown kind, numbers that
    /// are not finite or not in range, text that is not what the kind takes). Whether the loop
    /// can do it is [`Request::validate`]'s to say.
    pub fn decode(w: &WireForm) -> Result<Request, String> {
        let kind = RequestKind::try_from(w.kind).map_err(|e| e.to_string())?;
        let v = &w.values;
        let text = w.text.as_str();
        if text.len() > TEXT {
            return Err(format!("the text is longer than {TEXT} bytes"));
        }
        let no_text = |r: Request| {
            if text.is_empty() {
                Ok(r)
            } else {
                Err(format!("a {kind} request takes no text"))
            }
        };
        Ok(match kind {
            RequestKind::Ping => no_text(Request::Ping)?,
            RequestKind::Hold => no_text(Request::Hold)?,
            RequestKind::ResetEstimator => no_text(Request::ResetEstimator)?,
            RequestKind::Stop => no_text(Request::Stop)?,
            RequestKind::Release => no_text(Request::Release)?,
            RequestKind::Goto => Request::Goto(xyz(v)),
            RequestKind::GotoPose => Request::GotoPose {
                position: xyz(v),
                orientation: [v[3], v[4], v[5], v[6]],
            },
            RequestKind::TrackPaper => Request::TrackPaper(PathSettings::decode(&v[..3], text)?),
            RequestKind::TrackCircle => {
                if !finite(&v[..5]) {
                    return Err("circle parameters must be finite numbers".into());
                }
                Request::TrackCircle {
                    center: xyz(v),
                    radius: v[3],
                    period: v[4],
                    settings: PathSettings::decode(&v[5..8], text)?,
                }
            }
            RequestKind::Swing => {
                if !finite(&v[..5]) {
                    return Err("swing parameters must be finite numbers".into());
                }
                Request::Swing {
                    axis: xyz(v),
                    amplitude: v[3],
                    period: v[4],
                }
            }
            RequestKind::Gains => Request::Gains(xyz(v)),
            RequestKind::Estimator => Request::Estimator(text.parse().map_err(|e| format!("{e}"))?),
            RequestKind::Filter => {
                FilterChange::parse(text)?;
                Request::Filter(text.to_owned())
            }
            RequestKind::Feedforward => Request::Feedforward(
                flag(v[0]).ok_or_else(|| format!("feed-forward must be 0 or 1, got {}", v[0]))?,
            ),
            RequestKind::Stats => {
                let reset = flag(v[0]).ok_or("reset must be 0 or 1")?;
                let hgrm_dir = match text {
                    "" => None,
                    d if !d.starts_with('/') => {
                        return Err("the directory must be an absolute path".into())
                    }
                    d => Some(d.to_owned()),
                };
                Request::Stats { reset, hgrm_dir }
            }
            RequestKind::Stream => Request::Stream {
                position: xyz(v),
                velocity: [v[3], v[4], v[5]],
            },
            RequestKind::Record => {
                let seconds = v[0];
                if !(seconds.is_finite() && (0.0..=MAX_SECONDS).contains(&seconds)) {
                    return Err(format!(
                        "the duration must be within 0..={MAX_SECONDS} s, got {seconds}"
                    ));
                }
                let file =
                    match text {
                        "" => None,
                        f if !f.starts_with('/') => return Err(
                            "the file must be an absolute path (the daemon has its own directory)"
                                .into(),
                        ),
                        f => Some(f.to_owned()),
                    };
                Request::Record { file, seconds }
            }
        })
    }

    /// The loop's change for this request, with what it does in words, or why the loop `ctx`
    /// cannot do it. `Ok(None)`: the request is answered without the loop (a ping, the
    /// statistics, a recording).
    pub fn validate(&self, ctx: &Context) -> Result<Option<(Change, String)>, String> {
        let ws = ctx.workspace;
        let pose_only = |what: &str| {
            format!(
                "this daemon steers the tip's position: {what} needs a daemon started with \
                 --task pose"
            )
        };
        let path = |path: Trajectory, s: &PathSettings, what: String| {
            path_change(path, s, what, ctx.rate_hz)
        };
        let change = match self {
            Request::Ping | Request::Stats { .. } | Request::Record { .. } => return Ok(None),
            Request::Goto(p) => {
                let p = Vector3::from(*p);
                ws.check(&p).map_err(|e| e.to_string())?;
                (Change::Goto(p), format!("target set to {}", fmtv(&p)))
            }
            Request::GotoPose {
                position,
                orientation: o,
            } => {
                if !ctx.pose {
                    return Err(pose_only("a target orientation"));
                }
                let p = Vector3::from(*position);
                ws.check(&p).map_err(|e| e.to_string())?;
                let norm = o.iter().map(|x| x * x).sum::<f64>().sqrt();
                // `quaternion` refuses a zero or non-finite one; a unit one is asked for besides.
                let orientation = quaternion(o)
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
                        fmt3(position),
                        rpy.0,
                        rpy.1,
                        rpy.2
                    ),
                )
            }
            Request::TrackPaper(s) => path(
                Trajectory::PAPER,
                s,
                "tracking the paper's path (eq. 26, 10 s per two loops)".to_owned(),
            )?,
            Request::TrackCircle {
                center,
                radius: r,
                period,
                settings,
            } => {
                let (c, r, period) = (Vector3::from(*center), *r, *period);
                if !(r > 0.0 && r <= 5.0) {
                    return Err(format!("radius must be > 0 and <= 5 m, got {r}"));
                }
                // Finite (decoded so), so `<=` also refuses what `!(> 0)` would.
                let speed = 2.0 * std::f64::consts::PI * r / period;
                let max = ws.max_sustained_speed;
                if period <= 0.0 || speed > max {
                    let shortest = 2.0 * std::f64::consts::PI * r / max;
                    return Err(format!(
                        "a circle of radius {r} m in {period} s needs {} m/s, but the robot can \
                         keep up at most {max} m/s (its base's speed limit; the arm only adds \
                         speed until it runs out of reach): use --period >= {} s or a smaller \
                         radius",
                        sig(speed, 3),
                        sig((shortest * 1000.0).ceil() / 1000.0, 4)
                    ));
                }
                for corner in [Vector3::new(r, r, 0.0), Vector3::new(-r, -r, 0.0)] {
                    ws.check(&(c + corner))
                        .map_err(|e| format!("the circle leaves the workspace: {e}"))?;
                }
                path(
                    Trajectory::Circle {
                        center: c,
                        radius: r,
                        period,
                    },
                    settings,
                    format!(
                        "tracking a circle around {} of radius {r} m, {period} s per loop",
                        fmt3(center)
                    ),
                )?
            }
            Request::Swing {
                axis,
                amplitude,
                period,
            } => {
                if !ctx.pose {
                    return Err(pose_only("a swinging orientation"));
                }
                let (axis, amplitude, period) = (Vector3::from(*axis), *amplitude, *period);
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
                            "along paths the target orientation swings ±{amplitude} rad about \
                             {} every {period} s",
                            fmtv(&axis)
                        ),
                    )
                }
            }
            Request::Hold => (Change::Hold, "holding the current tip position".to_owned()),
            Request::Stream { position, velocity } => {
                let p = Vector3::from(*position);
                ws.check(&p).map_err(|e| e.to_string())?;
                let vel = Vector3::from(*velocity);
                if !finite(velocity) || vel.norm() > ws.max_sustained_speed {
                    return Err(format!(
                        "setpoint velocity {} m/s: must be finite and at most {} m/s (the \
                         base's speed)",
                        fmt3(velocity),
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
            Request::Stop => (
                Change::Stop,
                "stopped: zero rates from this step on, until `jservo release`".to_owned(),
            ),
            Request::Release => (
                Change::Release,
                "released: holding where the tip is (a new goal moves it)".to_owned(),
            ),
            Request::Gains(k) => {
                let k = check_gains(k, ctx.rate_hz)?;
                (Change::Gains(k), format!("kp set to {}", fmtv(&k)))
            }
            Request::Estimator(k) => (Change::Estimator(*k), format!("estimator switched to {k}")),
            Request::Filter(text) => {
                let f = FilterChange::parse(text)?;
                (Change::Filter(f), format!("filter setting {f}"))
            }
            Request::ResetEstimator => (
                Change::ResetEstimator,
                "estimator reset to the nominal Jacobian at the current pose".to_owned(),
            ),
            Request::Feedforward(on) => (
                Change::Feedforward(*on),
                format!("feed-forward {}", if *on { "on" } else { "off" }),
            ),
        };
        Ok(Some(change))
    }
}

/// A path's change: the path alone, or with new gains and feed-forward, all taking effect
/// together.
fn path_change(
    path: Trajectory,
    s: &PathSettings,
    what: String,
    rate_hz: f64,
) -> Result<(Change, String), String> {
    if *s == PathSettings::default() {
        return Ok((
            Change::Track(path),
            format!("{what}; gains and feed-forward unchanged"),
        ));
    }
    let kp = s.kp.map(|k| check_gains(&k, rate_hz)).transpose()?;
    let kp_text = kp.map_or("kp unchanged".to_owned(), |k| format!("kp {}", fmtv(&k)));
    let ff_text = match s.feedforward {
        Some(true) => "feed-forward on",
        Some(false) => "feed-forward off",
        None => "feed-forward unchanged",
    };
    Ok((
        Change::TrackWith {
            path,
            kp,
            feedforward: s.feedforward,
        },
        format!("{what}, with {kp_text} and {ff_text}"),
    ))
}

#[cfg(test)]
mod tests;
