//! The operator's side of the contract: requests a client sends to the daemon (iceoryx2
//! request-response on `jservo/<robot>/control`, answered by a non-real-time thread of the
//! daemon) and the status the control thread publishes every step (blackboard
//! `jservo/<robot>/status`, read by clients without bothering the daemon).

use iceoryx2::prelude::ZeroCopySend;
use jservo_core::estimator::EstimatorKind;
use jservo_core::health::Health;
use jservo_core::progress::{Cause, Progress};
use jservo_core::singularity::Singularity;
use jservo_core::supervisor::{GoalKind, LoopState, LoopStatus};

use crate::connect::Stamped;
use crate::listen::ListenerCounts;
use crate::{to_slots, UnknownCode, MAX_JOINTS};

pub use jservo_core::request::{Request, RequestKind, TEXT};

jservo_core::named_enum! {
    /// The daemon's verdict on a request (`ControlResponse::code`).
    pub enum Verdict: "verdict" {
        /// Done.
        Accepted = 0 => "accepted",
        /// Refused; nothing changed; `message` says why.
        Rejected = 1 => "rejected",
    }
}

/// A client's request.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.ControlRequest.v1")]
pub struct ControlRequest {
    /// A [`RequestKind`] code (any `u32` may arrive: see [`ControlRequest::kind`]).
    pub kind: u32,
    /// Padding, 0.
    pub reserved: u32,
    /// Numeric arguments.
    pub values: [f64; 8],
    /// Length of `text` in bytes.
    pub text_len: u32,
    /// Padding, 0.
    pub reserved2: u32,
    /// UTF-8 argument (estimator name, directory).
    pub text: [u8; TEXT],
}

impl Default for ControlRequest {
    fn default() -> Self {
        ControlRequest {
            kind: 0,
            reserved: 0,
            values: [0.0; 8],
            text_len: 0,
            reserved2: 0,
            text: [0; TEXT],
        }
    }
}

impl ControlRequest {
    /// `request` in its wire form, or why it has none (a text longer than [`TEXT`] bytes).
    pub fn of(request: &Request) -> Result<ControlRequest, String> {
        let w = request.encode();
        let b = w.text.as_bytes();
        if b.len() > TEXT {
            return Err(format!("the text `{}` is longer than {TEXT} bytes", w.text));
        }
        let mut r = ControlRequest {
            kind: w.kind,
            values: w.values,
            text_len: b.len() as u32,
            ..ControlRequest::default()
        };
        r.text[..b.len()].copy_from_slice(b);
        Ok(r)
    }

    /// A wire form as given, valid or not (text cut to [`TEXT`] bytes): what a test or a fuzzer
    /// sends to see it refused. Clients send [`ControlRequest::of`] a [`Request`].
    pub fn raw(kind: u32, values: &[f64], text: &str) -> ControlRequest {
        let mut r = ControlRequest {
            kind,
            ..ControlRequest::default()
        };
        let n = values.len().min(8);
        r.values[..n].copy_from_slice(&values[..n]);
        let b = &text.as_bytes()[..text.len().min(TEXT)];
        r.text[..b.len()].copy_from_slice(b);
        r.text_len = b.len() as u32;
        r
    }

    /// The request this carries, or why it carries none (whatever its bytes are).
    pub fn request(&self) -> Result<Request, String> {
        let text = self
            .text()
            .ok_or("the text is not valid UTF-8 of a valid length")?;
        Request::decode(&jservo_core::request::WireForm {
            kind: self.kind,
            values: self.values,
            text: text.to_owned(),
        })
    }

    /// What is asked for; an unknown code is an error.
    pub fn kind(&self) -> Result<RequestKind, UnknownCode> {
        RequestKind::try_from(self.kind)
    }

    /// The text argument, if it is valid UTF-8 of a valid length.
    pub fn text(&self) -> Option<&str> {
        let n = self.text_len as usize;
        if n > TEXT {
            return None;
        }
        std::str::from_utf8(&self.text[..n]).ok()
    }
}

/// Percentiles of one timing series in a [`ControlResponse`], µs: p50, p90, p99, p99.9, p99.99,
/// max, count.
pub type SeriesStats = [f64; 7];

/// The daemon's answer.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.ControlResponse.v1")]
pub struct ControlResponse {
    /// A [`Verdict`] code.
    pub code: u32,
    /// Length of `message`.
    pub message_len: u32,
    /// The control step at which the change took effect (0 if none).
    pub step: u64,
    /// What changed, or why nothing did.
    pub message: [u8; TEXT],
    /// For [`RequestKind::Stats`]: wake-up, compute, round trip, period.
    pub stats: [SeriesStats; 4],
}

impl Default for ControlResponse {
    fn default() -> Self {
        ControlResponse {
            code: Verdict::Rejected as u32,
            message_len: 0,
            step: 0,
            message: [0; TEXT],
            stats: [[0.0; 7]; 4],
        }
    }
}

impl ControlResponse {
    /// An answer with `verdict` and `message` (cut to [`TEXT`] bytes at a character boundary).
    pub fn new(verdict: Verdict, message: &str) -> ControlResponse {
        let mut r = ControlResponse {
            code: verdict.code(),
            ..ControlResponse::default()
        };
        let mut end = message.len().min(TEXT);
        while !message.is_char_boundary(end) {
            end -= 1;
        }
        r.message[..end].copy_from_slice(&message.as_bytes()[..end]);
        r.message_len = end as u32;
        r
    }

    /// Whether the request was accepted (an unknown code counts as rejected).
    pub fn accepted(&self) -> bool {
        self.code == Verdict::Accepted as u32
    }

    /// The message text.
    pub fn message(&self) -> &str {
        let n = (self.message_len as usize).min(TEXT);
        std::str::from_utf8(&self.message[..n]).unwrap_or("(invalid message)")
    }
}

/// What the control thread publishes every step.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.Status.v13")]
pub struct Status {
    /// The daemon's epoch (set by the blackboard writer).
    pub epoch: u64,
    /// Control steps so far.
    pub steps: u64,
    /// CLOCK_MONOTONIC when written, ns.
    pub time_ns: u64,
    /// CLOCK_MONOTONIC when the loop started, ns.
    pub started_ns: u64,
    /// [`LoopState`] code.
    pub state: u32,
    /// [`EstimatorKind`] code.
    pub estimator: u32,
    /// [`GoalKind`] code.
    pub goal: u32,
    /// Feed-forward on (1) or off (0).
    pub feedforward: u32,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Measured tip.
    pub tip: [f64; 3],
    /// Current target.
    pub target: [f64; 3],
    /// ‖target − tip‖, m.
    pub error_m: f64,
    /// RMS error from `settle_s` after the goal was set to now, m; NaN before that.
    pub steady_rms_error_m: f64,
    /// Start of the steady-state window, seconds after the goal was set.
    pub settle_s: f64,
    /// Seconds since the current goal was set.
    pub goal_age_s: f64,
    /// The step the current goal was set at (0: the start-up goal).
    pub goal_step: u64,
    /// The step an e-stop latched at; [`Status::NOT_STOPPED`] when there is none.
    pub stopped_step: u64,
    /// The factor the last command's joint rates were scaled by for the drives' speed limits
    /// (1: not limited).
    pub rate_scale: f64,
    /// Joints out of the last command's inverse at their braking distance from a position
    /// limit.
    pub joints_at_limit: u32,
    /// [`Singularity`] code: what the singularity guard did to the last command.
    pub singularity: u32,
    /// Proportional gains.
    pub kp: [f64; 3],
    /// Fading factor λ.
    pub lambda: f64,
    /// Trace of P.
    pub trace_p: f64,
    /// ‖innovation‖, m/s.
    pub innovation_norm: f64,
    /// The robot's joint count: the slots of `q` and `qdot` in use.
    pub joints: u32,
    /// Joint positions last measured (slots from `joints` on are 0).
    pub q: [f64; MAX_JOINTS],
    /// Joint rates the plant last reports having executed.
    pub qdot: [f64; MAX_JOINTS],
    /// Estimator resets.
    pub resets: u64,
    /// Estimator updates.
    pub updates: u64,
    /// Overrun steps.
    pub overruns: u64,
    /// Missed measurements.
    pub misses: u64,
    /// Rejected measurements.
    pub rejected: u64,
    /// Plant losses.
    pub losses: u64,
    /// The start-up excitation is running (1) or not (0).
    pub exciting: u32,
    /// [`Health`] code.
    pub health: u32,
    /// Seconds the estimate has been unhealthy in all.
    pub unhealthy_s: f64,
    /// Running mean of the normalised innovation squared (3 when consistent).
    pub nis_mean: f64,
    /// The sensor noise the estimator works with, m.
    pub sensor_sigma_m: f64,
    /// Frames refused by the estimator's outlier gate.
    pub estimator_rejections: u64,
    /// Frames the estimator used.
    pub frames_used: u64,
    /// Frames that never arrived.
    pub frames_dropped: u64,
    /// Frames too old to pair with the joint history.
    pub frames_unaligned: u64,
    /// How much earlier than stamped the frames seem to have been captured, ms; NaN before
    /// the estimate exists.
    pub stamp_delay_estimate_ms: f64,
    /// σ_min the singularity guard watched at the last command, weighted by the joints'
    /// speeds; NaN before the first command or with the guard off.
    pub sigma_min: f64,
    /// The task's rows: 3 (the position task) or 6 (the pose task).
    pub task_rows: u32,
    /// 1 while no tip frame came for the sensor timeout (the loop commands zero rates), else 0.
    pub sensor_lost: u32,
    /// The tip's orientation `[x, y, z, w]` as the loop believes it (pose task, after the
    /// first frame; else NaN).
    pub tip_orientation: [f64; 4],
    /// The target orientation (pose task, after the first frame; else NaN).
    pub target_orientation: [f64; 4],
    /// The angle from the tip's orientation to the target's, rad (pose task; else NaN).
    pub orientation_error_rad: f64,
    /// The Foxglove live view's listener (`--foxglove`; all 0 without one).
    pub live: ListenerCounts,
    /// The operators' socket (`--group`; all 0 without one).
    pub operators: ListenerCounts,
    /// The recorder: 0 idle, 1 writing a file, 2 the last recording failed (a write error;
    /// `jservo record` says why).
    pub recording: u32,
    /// [`Progress`] code: whether the goal is being reached, from the tip error alone.
    pub progress: u32,
    /// A hardware plant's link: its share of the robot's last cycles commanded in time, 0 to
    /// 1 (NaN: the simulator, or no reading yet).
    pub link_success_rate: f64,
    /// The robot's cycles the link lost so far.
    pub link_lost: u64,
    /// [`Cause`] code: what most likely keeps the goal from being reached (0 unless
    /// stalled or diverging).
    pub progress_cause: u32,
    /// The joints out of the last command's inverse at a position limit: bit `i` for joint
    /// `i`.
    pub limited_joints: u32,
    /// Seconds since the tip error last made progress (0 while not judged).
    pub since_progress_s: f64,
    /// The estimate Ĵ, row-major: `task_rows` rows of `joints` columns (the rest 0).
    pub jacobian: [f64; JACOBIAN_SLOTS],
    /// The joint rates commanded in this step (`joints` of them).
    pub omega: [f64; MAX_JOINTS],
    /// The model's joint names, in its joint order, separated by `,` and NUL-padded (cut at
    /// [`JOINT_NAMES_LEN`] bytes, at a name's end).
    pub joint_names: [u8; JOINT_NAMES_LEN],
}

/// Slots of [`Status::jacobian`]: 6 task rows by [`MAX_JOINTS`].
pub const JACOBIAN_SLOTS: usize = 6 * MAX_JOINTS;
/// Bytes of [`Status::joint_names`].
pub const JOINT_NAMES_LEN: usize = 320;

/// `names` as [`Status::joint_names`] holds them: joined by `,`, cut after the last whole
/// name that fits.
pub fn joint_names_field<S: AsRef<str>>(names: &[S]) -> [u8; JOINT_NAMES_LEN] {
    let mut out = [0u8; JOINT_NAMES_LEN];
    let mut at = 0;
    for (i, n) in names.iter().enumerate() {
        let n = n.as_ref().as_bytes();
        let sep = usize::from(i > 0);
        if at + sep + n.len() > JOINT_NAMES_LEN {
            break;
        }
        if sep == 1 {
            out[at] = b',';
        }
        out[at + sep..at + sep + n.len()].copy_from_slice(n);
        at += sep + n.len();
    }
    out
}

impl Status {
    /// `stopped_step` when no e-stop is latched.
    pub const NOT_STOPPED: u64 = u64::MAX;

    /// The joint positions in use (`joints` of them; none from a status of garbage).
    pub fn joint_positions(&self) -> &[f64] {
        self.q.get(..self.joints as usize).unwrap_or(&[])
    }

    /// The executed joint rates in use.
    pub fn joint_rates(&self) -> &[f64] {
        self.qdot.get(..self.joints as usize).unwrap_or(&[])
    }

    /// The joint names the daemon's model gives (empty before the first step, or for a
    /// status of garbage that is not UTF-8).
    pub fn joint_names(&self) -> Vec<&str> {
        let end = self
            .joint_names
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(JOINT_NAMES_LEN);
        match std::str::from_utf8(&self.joint_names[..end]) {
            Ok("") | Err(_) => Vec::new(),
            Ok(s) => s.split(',').collect(),
        }
    }

    /// The joints out of the last command at a position limit, by name (by number, from 0,
    /// where the status names none).
    pub fn limited_joint_names(&self) -> Vec<String> {
        let names = self.joint_names();
        (0..self.joints.min(32))
            .filter(|i| self.limited_joints & (1 << i) != 0)
            .map(|i| {
                names
                    .get(i as usize)
                    .map_or_else(|| format!("joint {i}"), |n| (*n).to_owned())
            })
            .collect()
    }

    /// Ĵ's entry at task row `r`, joint `c` (0 outside `task_rows` × `joints`).
    pub fn jacobian_at(&self, r: usize, c: usize) -> f64 {
        // A status of garbage may give any counts: every index is checked.
        let (rows, cols) = (self.task_rows as usize, self.joints as usize);
        if r < rows.min(6) && c < cols.min(MAX_JOINTS) {
            self.jacobian.get(r * cols + c).copied().unwrap_or(0.0)
        } else {
            0.0
        }
    }

    /// The commanded joint rates in use.
    pub fn commanded_rates(&self) -> &[f64] {
        self.omega.get(..self.joints as usize).unwrap_or(&[])
    }

    /// The step the e-stop latched at, if one is.
    pub fn stopped_step(&self) -> Option<u64> {
        (self.stopped_step != Status::NOT_STOPPED).then_some(self.stopped_step)
    }

    /// Before the first step.
    pub const NONE: Status = Status {
        epoch: 0,
        steps: 0,
        time_ns: 0,
        started_ns: 0,
        state: LoopState::WaitingForPlant as u32,
        estimator: 0,
        goal: GoalKind::HoldStart as u32,
        feedforward: 0,
        rate_hz: 0.0,
        tip: [0.0; 3],
        target: [0.0; 3],
        error_m: 0.0,
        steady_rms_error_m: f64::NAN,
        settle_s: 0.0,
        goal_age_s: 0.0,
        goal_step: 0,
        stopped_step: Status::NOT_STOPPED,
        rate_scale: 1.0,
        joints_at_limit: 0,
        singularity: Singularity::Clear as u32,
        kp: [0.0; 3],
        lambda: 1.0,
        trace_p: 0.0,
        innovation_norm: 0.0,
        joints: 0,
        q: [0.0; MAX_JOINTS],
        qdot: [0.0; MAX_JOINTS],
        resets: 0,
        updates: 0,
        overruns: 0,
        misses: 0,
        rejected: 0,
        losses: 0,
        exciting: 0,
        health: Health::Ok as u32,
        unhealthy_s: 0.0,
        nis_mean: 0.0,
        sensor_sigma_m: 0.0,
        estimator_rejections: 0,
        frames_used: 0,
        frames_dropped: 0,
        frames_unaligned: 0,
        stamp_delay_estimate_ms: f64::NAN,
        sigma_min: f64::NAN,
        link_success_rate: f64::NAN,
        link_lost: 0,
        jacobian: [0.0; JACOBIAN_SLOTS],
        omega: [0.0; MAX_JOINTS],
        joint_names: [0; JOINT_NAMES_LEN],
        task_rows: 3,
        sensor_lost: 0,
        tip_orientation: [f64::NAN; 4],
        target_orientation: [f64::NAN; 4],
        orientation_error_rad: f64::NAN,
        live: ListenerCounts::NONE,
        operators: ListenerCounts::NONE,
        recording: 0,
        progress: Progress::NotJudged as u32,
        progress_cause: Cause::None as u32,
        limited_joints: 0,
        since_progress_s: 0.0,
    };

    /// The control loop's status, as written at `time_ns`.
    pub fn from_loop<const N: usize>(st: &LoopStatus<N>, time_ns: u64) -> Status {
        let c = &st.counters;
        Status {
            epoch: 0,
            steps: c.steps,
            time_ns,
            started_ns: st.started_ns,
            state: st.state.code(),
            estimator: st.estimator.code(),
            goal: st.goal.code(),
            feedforward: u32::from(st.feedforward),
            rate_hz: 1e9 / st.period_ns as f64,
            tip: st.tip,
            target: st.target,
            error_m: st.error_m,
            steady_rms_error_m: st.steady_rms_error_m.unwrap_or(f64::NAN),
            settle_s: st.settle_s,
            goal_age_s: st.goal_age_s,
            goal_step: st.goal_step,
            stopped_step: st.stopped_step.unwrap_or(Status::NOT_STOPPED),
            rate_scale: st.rate_scale,
            joints_at_limit: st.joints_at_limit,
            singularity: st.singularity.code(),
            kp: st.kp,
            lambda: st.lambda,
            trace_p: st.trace_p,
            innovation_norm: st.innovation_norm,
            joints: N as u32,
            q: to_slots(&st.q),
            qdot: to_slots(&st.qdot),
            resets: c.resets,
            updates: c.updates,
            overruns: c.overruns,
            misses: c.misses,
            rejected: c.rejected,
            losses: c.losses,
            exciting: u32::from(st.exciting),
            health: st.health.code(),
            unhealthy_s: st.unhealthy_s,
            nis_mean: st.nis_mean,
            sensor_sigma_m: st.sensor_sigma_m,
            estimator_rejections: st.estimator_rejections,
            frames_used: st.frames_used,
            frames_dropped: st.frames_dropped,
            frames_unaligned: st.frames_unaligned,
            stamp_delay_estimate_ms: st.stamp_delay_estimate_ms.unwrap_or(f64::NAN),
            sigma_min: st.sigma_min,
            link_success_rate: st.link_success_rate,
            link_lost: st.link_lost,
            jacobian: [0.0; JACOBIAN_SLOTS],
            omega: [0.0; MAX_JOINTS],
            joint_names: [0; JOINT_NAMES_LEN],
            task_rows: st.task_rows,
            sensor_lost: u32::from(st.sensor_lost),
            tip_orientation: st.tip_orientation.unwrap_or([f64::NAN; 4]),
            target_orientation: st.target_orientation.unwrap_or([f64::NAN; 4]),
            orientation_error_rad: st.orientation_error_rad.unwrap_or(f64::NAN),
            live: ListenerCounts::NONE,
            operators: ListenerCounts::NONE,
            recording: 0,
            progress: st.progress.code(),
            progress_cause: st.progress_cause.code(),
            limited_joints: st.joints_at_limit_mask,
            since_progress_s: st.since_progress_s,
        }
    }

    /// The pose task's orientations and error, once the loop has them: tip, target, angle.
    pub fn orientations(&self) -> Option<([f64; 4], [f64; 4], f64)> {
        let finite = self
            .tip_orientation
            .iter()
            .chain(&self.target_orientation)
            .chain([&self.orientation_error_rad])
            .all(|v| v.is_finite());
        (self.task_rows == 6 && finite).then_some((
            self.tip_orientation,
            self.target_orientation,
            self.orientation_error_rad,
        ))
    }

    /// The stamp-delay estimate, ms, once it exists.
    pub fn stamp_delay_estimate(&self) -> Option<f64> {
        self.stamp_delay_estimate_ms
            .is_finite()
            .then_some(self.stamp_delay_estimate_ms)
    }

    /// What the singularity guard did (an unknown code is an error).
    pub fn singularity(&self) -> Result<Singularity, UnknownCode> {
        Singularity::try_from(self.singularity)
    }

    /// σ_min at the last command, once there was one.
    pub fn sigma_min(&self) -> Option<f64> {
        self.sigma_min.is_finite().then_some(self.sigma_min)
    }

    /// A hardware plant's link: its success rate and the cycles lost (None: no such link).
    pub fn link(&self) -> Option<(f64, u64)> {
        self.link_success_rate
            .is_finite()
            .then_some((self.link_success_rate, self.link_lost))
    }

    /// The estimate's health (an unknown code is an error).
    pub fn health(&self) -> Result<Health, UnknownCode> {
        Health::try_from(self.health)
    }

    /// Whether the goal is being reached, and what most likely keeps it from being reached
    /// (an unknown code is an error).
    pub fn progress(&self) -> Result<(Progress, Cause), UnknownCode> {
        Ok((
            Progress::try_from(self.progress)?,
            Cause::try_from(self.progress_cause)?,
        ))
    }

    /// The loop state (an unknown code is an error: a daemon of another version, or garbage).
    pub fn state(&self) -> Result<LoopState, UnknownCode> {
        LoopState::try_from(self.state)
    }

    /// The estimator.
    pub fn estimator(&self) -> Result<EstimatorKind, UnknownCode> {
        EstimatorKind::try_from(self.estimator)
    }

    /// The kind of goal.
    pub fn goal(&self) -> Result<GoalKind, UnknownCode> {
        GoalKind::try_from(self.goal)
    }

    /// The steady-state RMS error, if the window has started.
    pub fn steady_rms_error(&self) -> Option<f64> {
        self.steady_rms_error_m
            .is_finite()
            .then_some(self.steady_rms_error_m)
    }

    /// The state's name (`?` for an unknown code).
    pub fn state_name(&self) -> &'static str {
        self.state().map_or("?", LoopState::as_str)
    }
}

impl Stamped for Status {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn set_epoch(&mut self, epoch: u64) {
        self.epoch = epoch;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_round_trips_and_is_bounded() {
        let est = Request::Estimator(jservo_core::estimator::EstimatorKind::StkfPaper);
        let mut r = ControlRequest::of(&est).unwrap();
        assert_eq!(r.text(), Some("stkf-paper"));
        assert_eq!(r.request(), Ok(est));
        let long = Request::Filter("x".repeat(TEXT + 1));
        assert!(ControlRequest::of(&long).is_err());
        r.text_len = 10_000;
        assert_eq!(r.text(), None);
        assert!(r.request().is_err());
        r.text_len = 2;
        r.text[0] = 0xff;
        assert_eq!(r.text(), None, "invalid UTF-8 is no text");
        let resp = ControlResponse::new(Verdict::Rejected, &"é".repeat(200));
        assert!(resp.message().len() <= TEXT && resp.message().starts_with('é'));
        assert!(!resp.accepted());
        r.kind = 99;
        assert!(r.kind().is_err());
        let st = Status::NONE;
        assert_eq!(st.state(), Ok(LoopState::WaitingForPlant));
        assert_eq!(st.steady_rms_error(), None);
    }
}
