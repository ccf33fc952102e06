//! The bridge's rules, pure: what the daemon's status becomes on the graph, and what the graph's
//! messages become for the daemon, each judged first. Clocks come in as arguments: `unix` is the
//! bridge's Unix time (what ROS stamps carry), `mono` this host's CLOCK_MONOTONIC (what the
//! daemon and the plant stamp with), both read at the same instant.

use jservo_model::tip_feed::TipSampleIn;
use jservo_wire::control::Status;
pub use jservo_wire::Clocks;

use crate::msg::{
    diagnostic_level, DiagnosticArray, DiagnosticStatus, Float64MultiArray, Header, JointState,
    KeyValue, MultiArrayDimension, MultiArrayLayout, Point, PointStamped, Pose, PoseStamped,
    Quaternion, Time, TwistStamped,
};

/// MoveIt Servo's status codes (`moveit_msgs/ServoStatus`), which `~/status_code` carries.
pub mod servo_code {
    /// Not running (no plant, an e-stop, no daemon).
    pub const INVALID: i8 = -1;
    /// Moving or holding, nothing to say.
    pub const NO_WARNING: i8 = 0;
    /// Slowed near a singularity.
    pub const DECELERATE_FOR_APPROACHING_SINGULARITY: i8 = 1;
    /// Halted at a singularity.
    pub const HALT_FOR_SINGULARITY: i8 = 2;
    /// A joint at its limit.
    pub const JOINT_BOUND: i8 = 5;
}

/// The Servo-style code of `st`.
pub fn status_code(st: &Status) -> i8 {
    use jservo_core::singularity::Singularity;
    if st.state_name() != "running" || st.stopped_step().is_some() {
        return servo_code::INVALID;
    }
    match st.singularity() {
        Ok(Singularity::Halted) => servo_code::HALT_FOR_SINGULARITY,
        Ok(Singularity::Slowing) => servo_code::DECELERATE_FOR_APPROACHING_SINGULARITY,
        _ if st.joints_at_limit > 0 => servo_code::JOINT_BOUND,
        _ => servo_code::NO_WARNING,
    }
}

fn header(st: &Status, now: Clocks, frame: &str) -> Header {
    Header {
        stamp: Time::from_secs(now.unix_of_mono(st.time_ns)),
        frame_id: frame.to_owned(),
    }
}

/// The `frame_id` of the joint states the bridge republishes: `jservo/<robot>`. A joint
/// state's frame is unused in ROS; this one says the joints are jservo's echo of its plant, so
/// a plant reading `/joint_states` (`jservo-plant ros2`) never takes its own daemon's echo for
/// the robot.
pub fn echo_frame(robot: &str) -> String {
    format!("{ECHO_PREFIX}{robot}")
}

/// What [`echo_frame`] starts with.
pub const ECHO_PREFIX: &str = "jservo/";

/// `/joint_states`: the joints the daemon last measured, named by its model, stamped when the
/// status was written, in the frame [`echo_frame`].
pub fn joint_state(st: &Status, now: Clocks, robot: &str) -> JointState {
    JointState {
        header: header(st, now, &echo_frame(robot)),
        name: st.joint_names().iter().map(|s| (*s).to_owned()).collect(),
        position: st.joint_positions().to_vec(),
        velocity: st.joint_rates().to_vec(),
        effort: Vec::new(),
    }
}

/// `~/tip_pose`: where the loop believes the tip is (its orientation with the pose task, else
/// the identity), in `frame`.
pub fn tip_pose(st: &Status, now: Clocks, frame: &str) -> PoseStamped {
    let orientation = st
        .orientations()
        .map_or(Quaternion::default(), |(q, _, _)| Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        });
    PoseStamped {
        header: header(st, now, frame),
        pose: Pose {
            position: Point::of(st.tip),
            orientation,
        },
    }
}

/// The task's row names: x, y, z and, with the pose task, rx, ry, rz.
fn row_names(st: &Status) -> &'static str {
    if st.task_rows == 6 {
        "x,y,z,rx,ry,rz"
    } else {
        "x,y,z"
    }
}

/// `~/jacobian`: Ĵ, row-major, the layout labelled `rows:x,y,z` and `joints:<names>`.
pub fn jacobian(st: &Status) -> Float64MultiArray {
    let rows = (st.task_rows as usize).min(6);
    let cols = st.joint_positions().len();
    let mut data = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            data.push(st.jacobian_at(r, c));
        }
    }
    Float64MultiArray {
        layout: MultiArrayLayout {
            dim: vec![
                MultiArrayDimension {
                    label: format!("rows:{}", row_names(st)),
                    size: rows as u32,
                    stride: (rows * cols) as u32,
                },
                MultiArrayDimension {
                    label: format!("joints:{}", st.joint_names().join(",")),
                    size: cols as u32,
                    stride: cols as u32,
                },
            ],
            data_offset: 0,
        },
        data,
    }
}

/// `~/joint_rates`: the rates the loop commanded in its last step, labelled with the joints.
pub fn commanded_rates(st: &Status) -> Float64MultiArray {
    let rates = st.commanded_rates();
    Float64MultiArray {
        layout: MultiArrayLayout {
            dim: vec![MultiArrayDimension {
                label: format!("joints:{}", st.joint_names().join(",")),
                size: rates.len() as u32,
                stride: rates.len() as u32,
            }],
            data_offset: 0,
        },
        data: rates.to_vec(),
    }
}

/// What the bridge counted: a name and a number per figure, for `~/status` and the summary.
pub type Figures = Vec<(&'static str, u64)>;

/// `~/status`: the loop (state, error, health, singularity, the link) and the bridge's own
/// figures, as two `DiagnosticStatus` entries.
pub fn diagnostics(st: &Status, now: Clocks, robot: &str, bridge: &Figures) -> DiagnosticArray {
    let state = st.state_name();
    let health = st.health().map_or("?", |h| h.as_str());
    let level = if state != "running" || st.stopped_step().is_some() || st.sensor_lost == 1 {
        diagnostic_level::ERROR
    } else if health != "ok" || status_code(st) > 0 || st.progress().is_ok_and(|(p, _)| p.failing())
    {
        diagnostic_level::WARN
    } else {
        diagnostic_level::OK
    };
    let kv = |key: &str, value: String| KeyValue {
        key: key.to_owned(),
        value,
    };
    let mut values = vec![
        kv("state", state.to_owned()),
        kv("goal", st.goal().map_or("?", |g| g.as_str()).to_owned()),
        kv("error_m", format!("{:e}", st.error_m)),
        kv(
            "estimator",
            st.estimator().map_or("?", |e| e.as_str()).to_owned(),
        ),
        kv("estimator_health", health.to_owned()),
        kv(
            "singularity",
            st.singularity().map_or("?", |s| s.as_str()).to_owned(),
        ),
        kv(
            "sigma_min",
            st.sigma_min().map_or("-".to_owned(), |s| s.to_string()),
        ),
        kv("joints_at_limit", st.joints_at_limit.to_string()),
        kv(
            "progress",
            st.progress().map_or("?", |(p, _)| p.as_str()).to_owned(),
        ),
        kv(
            "progress_cause",
            st.progress().map_or("?", |(_, c)| c.as_str()).to_owned(),
        ),
        kv("stopped", st.stopped_step().is_some().to_string()),
        kv("sensor_lost", (st.sensor_lost == 1).to_string()),
        kv("status_code", status_code(st).to_string()),
        kv("steps", st.steps.to_string()),
        kv("plant_losses", st.losses.to_string()),
        kv("rejected", st.rejected.to_string()),
        kv("frames_used", st.frames_used.to_string()),
    ];
    if let Some((rate, lost)) = st.link() {
        values.push(kv("link_success_rate", format!("{rate}")));
        values.push(kv("link_lost", lost.to_string()));
    }
    let message = format!(
        "{state}, {} mm from the target, estimator {health}",
        format_args!("{:.3}", st.error_m * 1e3)
    );
    DiagnosticArray {
        header: header(st, now, ""),
        status: vec![
            DiagnosticStatus {
                level,
                name: format!("jservo/{robot}: loop"),
                message,
                hardware_id: robot.to_owned(),
                values,
            },
            DiagnosticStatus {
                level: diagnostic_level::OK,
                name: format!("jservo/{robot}: bridge"),
                message: "counts of what crossed the bridge".to_owned(),
                hardware_id: robot.to_owned(),
                values: bridge.iter().map(|(k, v)| kv(k, v.to_string())).collect(),
            },
        ],
    }
}

/// Why a message from the graph was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum Refused {
    /// A number is NaN or infinite, or a quaternion is not unit.
    NotFinite,
    /// Its frame is not the task's (the bridge does no transforms).
    Frame(String),
    /// Faster than the drives could follow.
    TooFast(f64),
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refused::NotFinite => f.write_str("a number is not finite"),
            Refused::Frame(id) => write!(
                f,
                "frame_id `{id}` is not the task's frame (the bridge does no transforms)"
            ),
            Refused::TooFast(v) => write!(f, "{v} m/s is faster than {MAX_TWIST_M_S} m/s"),
        }
    }
}

/// The fastest tip velocity a twist may ask, m/s.
pub const MAX_TWIST_M_S: f64 = 2.0;

fn check_frame(id: &str, frame: &str) -> Result<(), Refused> {
    if id.is_empty() || id == frame {
        Ok(())
    } else {
        Err(Refused::Frame(id.to_owned()))
    }
}

fn finite(v: &[f64]) -> Result<(), Refused> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(Refused::NotFinite)
    }
}

/// A pose target: the point, and the orientation `[x, y, z, w]` (which the position task
/// ignores), in `frame`.
pub fn pose_target(m: &PoseStamped, frame: &str) -> Result<([f64; 3], [f64; 4]), Refused> {
    check_frame(&m.header.frame_id, frame)?;
    let (p, q) = (m.pose.position.xyz(), m.pose.orientation.xyzw());
    finite(&p)?;
    finite(&q)?;
    Ok((p, q))
}

/// A tip measurement as the plant's tip feed takes it: its stamp (Unix time, the sender's clock)
/// on this host's CLOCK_MONOTONIC, s; the plant judges it (`TipFeed`).
pub fn tip_measurement(m: &PointStamped, seq: u64, epoch: u64, now: Clocks) -> TipSampleIn {
    TipSampleIn {
        epoch,
        seq,
        time: now.mono_of_unix(m.header.stamp.secs()),
        tip: m.point.xyz(),
        orientation: None,
    }
}

/// A stream of tip velocities (`~/delta_twist_cmds`) turned into the daemon's streamed
/// setpoints: the setpoint moves at the newest twist's velocity from where the tip was when the
/// stream began; a twist older than the timeout stops it (the robot holds).
#[derive(Debug, Clone, Default)]
pub struct TwistStream {
    /// The setpoint now (None: not streaming).
    setpoint: Option<[f64; 3]>,
    /// The newest twist's velocity and when it came (monotonic s).
    newest: Option<([f64; 3], f64)>,
    /// When the setpoint was last moved (monotonic s).
    moved_at: f64,
}

/// What the twist stream asks of the daemon at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TwistAsk {
    /// Nothing (not streaming).
    Nothing,
    /// This setpoint, moving at this velocity.
    Stream([f64; 3], [f64; 3]),
    /// Hold: the twists stopped.
    Hold,
}

impl TwistStream {
    /// Takes twist `m` (in `frame`), received at `now` (monotonic s).
    pub fn take(&mut self, m: &TwistStamped, frame: &str, now: f64) -> Result<(), Refused> {
        check_frame(&m.header.frame_id, frame)?;
        let v = m.twist.linear.xyz();
        finite(&v)?;
        finite(&m.twist.angular.xyz())?;
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if speed > MAX_TWIST_M_S {
            return Err(Refused::TooFast(speed));
        }
        self.newest = Some((v, now));
        Ok(())
    }

    /// The ask at `now` (monotonic s) with the tip at `tip`, twists stale after `timeout` s.
    pub fn tick(&mut self, now: f64, tip: [f64; 3], timeout: f64) -> TwistAsk {
        let Some((v, at)) = self.newest else {
            return TwistAsk::Nothing;
        };
        if now - at > timeout {
            self.newest = None;
            return match self.setpoint.take() {
                Some(_) => TwistAsk::Hold,
                None => TwistAsk::Nothing,
            };
        }
        let p = match self.setpoint {
            None => tip,
            Some(p) => {
                let dt = (now - self.moved_at).max(0.0);
                [p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt]
            }
        };
        self.setpoint = Some(p);
        self.moved_at = now;
        TwistAsk::Stream(p, v)
    }
}

/// Why a joint state was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum JointRefusal {
    /// A joint of the model is not in it.
    Missing(String),
    /// It has fewer positions than names.
    Lengths {
        /// Names.
        names: usize,
        /// Positions.
        positions: usize,
    },
    /// A position of the model's joints is NaN or infinite.
    NotFinite(String),
}

impl std::fmt::Display for JointRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            JointRefusal::Missing(j) => write!(f, "the model's joint `{j}` is not in it"),
            JointRefusal::Lengths { names, positions } => {
                write!(f, "{names} names and {positions} positions")
            }
            JointRefusal::NotFinite(j) => write!(f, "joint `{j}`'s position is not finite"),
        }
    }
}

/// The positions of `m` in the order of `model` (names matched, not assumed: a robot's joint
/// states may list its joints in any order, and others beside them), into `out`.
pub fn joints_in_order<S: AsRef<str>>(
    model: &[S],
    m: &JointState,
    out: &mut [f64],
) -> Result<(), JointRefusal> {
    if m.position.len() < m.name.len() {
        return Err(JointRefusal::Lengths {
            names: m.name.len(),
            positions: m.position.len(),
        });
    }
    for (slot, joint) in out.iter_mut().zip(model) {
        let joint = joint.as_ref();
        let i = m
            .name
            .iter()
            .position(|n| n == joint)
            .ok_or_else(|| JointRefusal::Missing(joint.to_owned()))?;
        let v = m.position[i];
        if !v.is_finite() {
            return Err(JointRefusal::NotFinite(joint.to_owned()));
        }
        *slot = v;
    }
    Ok(())
}

/// For each of the controller's joints (`--command-joints`), its index among the model's;
/// the controller must command exactly the model's joints.
pub fn command_order<S: AsRef<str>, T: AsRef<str>>(
    model: &[S],
    controller: &[T],
) -> Result<Vec<usize>, String> {
    let model: Vec<&str> = model.iter().map(AsRef::as_ref).collect();
    let mut order = Vec::with_capacity(controller.len());
    for c in controller {
        let c = c.as_ref();
        let i = model
            .iter()
            .position(|m| *m == c)
            .ok_or_else(|| format!("`{c}` is not a joint of the model ({})", model.join(",")))?;
        if order.contains(&i) {
            return Err(format!("`{c}` is named twice"));
        }
        order.push(i);
    }
    if order.len() != model.len() {
        return Err(format!(
            "{} joints, and the model has {} ({}): the controller must command every one",
            order.len(),
            model.len(),
            model.join(",")
        ));
    }
    Ok(order)
}

/// The velocity command of a forward_command_controller: `rates` (the model's order) in the
/// controller's `order`. Its one layout dimension is labelled `velocity seq=<n> sent_ns=<t>`:
/// the plant's `n`-th command, which the daemon wrote at `t` on its CLOCK_MONOTONIC (a
/// forward controller reads only `data`; the label lets the far side count losses and
/// reorderings, and time the link on the same host).
pub fn velocity_command(
    rates: &[f64],
    order: &[usize],
    seq: u64,
    sent_ns: u64,
) -> Float64MultiArray {
    let n = order.len() as u32;
    Float64MultiArray {
        layout: MultiArrayLayout {
            dim: vec![MultiArrayDimension {
                label: format!("velocity seq={seq} sent_ns={sent_ns}"),
                size: n,
                stride: n,
            }],
            data_offset: 0,
        },
        data: order.iter().map(|&i| rates[i]).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Twist;

    #[test]
    fn times_cross_between_the_clocks() {
        let now = Clocks {
            unix: 1000.0,
            mono_ns: 50_000_000_000,
        };
        assert!((now.unix_of_mono(49_980_000_000) - 999.98).abs() < 1e-9);
        let t = Time::from_secs(999.98);
        assert_eq!(t.sec, 999);
        assert!((t.secs() - 999.98).abs() < 1e-6);
        let m = PointStamped {
            header: Header {
                stamp: t,
                frame_id: String::new(),
            },
            point: Point::of([0.1, 0.2, 0.3]),
        };
        let s = tip_measurement(&m, 4, 9, now);
        assert!((s.time - 49.98).abs() < 1e-6, "{s:?}");
        assert_eq!((s.seq, s.epoch, s.tip), (4, 9, [0.1, 0.2, 0.3]));
    }

    #[test]
    fn a_status_becomes_labelled_messages() {
        let mut st = Status::NONE;
        st.joints = 2;
        st.steps = 5;
        st.q[..2].copy_from_slice(&[0.5, -0.25]);
        st.joint_names = jservo_wire::control::joint_names_field(&["a", "b"]);
        st.jacobian[..6].copy_from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let now = Clocks {
            unix: 10.0,
            mono_ns: 0,
        };
        let js = joint_state(&st, now, "r");
        assert_eq!(js.header.frame_id, "jservo/r");
        assert_eq!(
            (js.name, js.position),
            (vec!["a".into(), "b".into()], vec![0.5, -0.25])
        );
        let j = jacobian(&st);
        assert_eq!(j.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(j.layout.dim[0].label, "rows:x,y,z");
        assert_eq!(j.layout.dim[1].label, "joints:a,b");
        assert_eq!((j.layout.dim[0].stride, j.layout.dim[1].size), (6, 2));
        assert_eq!(status_code(&st), servo_code::INVALID, "not running");
        let d = diagnostics(&st, now, "r", &vec![("tip_measurements", 3)]);
        assert_eq!(d.status[0].level, diagnostic_level::ERROR);
        assert_eq!(d.status[1].values[0].value, "3");
    }

    #[test]
    fn joint_states_are_matched_by_name_and_commands_go_in_the_controllers_order() {
        let model = ["a", "b", "c"];
        let m = JointState {
            name: vec!["gripper".into(), "c".into(), "a".into(), "b".into()],
            position: vec![9.0, 3.0, 1.0, 2.0],
            ..JointState::default()
        };
        let mut q = [0.0; 3];
        joints_in_order(&model, &m, &mut q).unwrap();
        assert_eq!(q, [1.0, 2.0, 3.0]);
        let mut missing = m.clone();
        missing.name[1] = "d".into();
        assert_eq!(
            joints_in_order(&model, &missing, &mut q),
            Err(JointRefusal::Missing("c".into()))
        );
        let mut short = m.clone();
        short.position.pop();
        assert!(matches!(
            joints_in_order(&model, &short, &mut q),
            Err(JointRefusal::Lengths {
                names: 4,
                positions: 3
            })
        ));
        let mut nan = m.clone();
        nan.position[2] = f64::NAN;
        assert_eq!(
            joints_in_order(&model, &nan, &mut q),
            Err(JointRefusal::NotFinite("a".into()))
        );
        let order = command_order(&model, &["c", "a", "b"]).unwrap();
        let c = velocity_command(&[0.1, 0.2, 0.3], &order, 7, 123);
        assert_eq!(c.data, vec![0.3, 0.1, 0.2]);
        assert_eq!(c.layout.dim[0].label, "velocity seq=7 sent_ns=123");
        assert_eq!((c.layout.dim[0].size, c.layout.dim[0].stride), (3, 3));
        for (bad, why) in [
            (vec!["a", "b"], "2 joints"),
            (vec!["a", "b", "x"], "`x` is not"),
            (vec!["a", "a", "b"], "named twice"),
        ] {
            assert!(
                command_order(&model, &bad).unwrap_err().contains(why),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn twists_move_the_setpoint_and_a_silence_holds() {
        let mut s = TwistStream::default();
        let twist = |v: [f64; 3], frame: &str| TwistStamped {
            header: Header {
                stamp: Time::default(),
                frame_id: frame.into(),
            },
            twist: Twist {
                linear: Point::of(v),
                angular: Point::default(),
            },
        };
        assert_eq!(s.tick(0.0, [0.0; 3], 0.1), TwistAsk::Nothing);
        s.take(&twist([0.1, 0.0, 0.0], ""), "base", 1.0).unwrap();
        assert_eq!(
            s.tick(1.0, [0.5, 0.0, 0.2], 0.1),
            TwistAsk::Stream([0.5, 0.0, 0.2], [0.1, 0.0, 0.0])
        );
        let TwistAsk::Stream(p, _) = s.tick(1.05, [9.0; 3], 0.1) else {
            panic!("streaming")
        };
        assert!((p[0] - 0.505).abs() < 1e-12, "{p:?}");
        assert_eq!(s.tick(1.2, [9.0; 3], 0.1), TwistAsk::Hold);
        assert_eq!(s.tick(1.3, [9.0; 3], 0.1), TwistAsk::Nothing);
        for (bad, why) in [
            (twist([f64::NAN, 0.0, 0.0], ""), Refused::NotFinite),
            (twist([0.0; 3], "camera"), Refused::Frame("camera".into())),
            (twist([3.0, 0.0, 0.0], ""), Refused::TooFast(3.0)),
        ] {
            assert_eq!(s.take(&bad, "base", 2.0), Err(why));
        }
        assert_eq!(
            s.tick(2.0, [0.0; 3], 0.1),
            TwistAsk::Nothing,
            "nothing taken"
        );
    }
}
