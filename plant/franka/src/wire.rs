//! The FCI messages as bytes (robot server version 10), from Franka's published layouts
//! (`libfranka-common`: `service_types.h`, `rbk_types.h`, `error.h`). Every structure there is
//! packed (`#pragma pack(1)`) and little-endian; the robot state carries its numbers as `f32`,
//! the command as `f64`.
//!
//! Pure and allocation-free: requests are built in a fixed buffer on the stack, the state is
//! decoded from a borrowed datagram, the command encoded into a caller's buffer.

use std::fmt;

/// The protocol version this crate speaks (the FR3's robot server, libfranka ≥ 0.18).
pub const VERSION: u16 = 10;
/// The robot's TCP command port.
pub const COMMAND_PORT: u16 = 1337;
/// The command channel's message header: command, command id, size (header included).
pub const HEADER_LEN: usize = 12;
/// A robot state datagram.
pub const STATE_LEN: usize = 1377;
/// A robot command datagram.
pub const COMMAND_LEN: usize = 371;
/// The arm's joints.
pub const JOINTS: usize = 7;
/// The robot's error and reflex flags.
pub const ERRORS: usize = 41;
/// The largest request this crate builds (set collision behaviour).
pub const MAX_REQUEST: usize = HEADER_LEN + 52 * 8;
/// The largest reply payload accepted (a robot model's URDF is the only long one: refused).
pub const MAX_REPLY_PAYLOAD: usize = 64;

/// The command channel's commands, in the protocol's order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum Command {
    Connect,
    Move,
    StopMove,
    SetCollisionBehavior,
    SetJointImpedance,
    SetCartesianImpedance,
    SetGuidingMode,
    SetEEToK,
    SetNEToEE,
    SetLoad,
    AutomaticErrorRecovery,
    GetRobotModel,
}

const COMMANDS: [Command; 12] = [
    Command::Connect,
    Command::Move,
    Command::StopMove,
    Command::SetCollisionBehavior,
    Command::SetJointImpedance,
    Command::SetCartesianImpedance,
    Command::SetGuidingMode,
    Command::SetEEToK,
    Command::SetNEToEE,
    Command::SetLoad,
    Command::AutomaticErrorRecovery,
    Command::GetRobotModel,
];

impl Command {
    /// The command with this wire number.
    pub fn from_wire(v: u32) -> Option<Command> {
        COMMANDS.get(v as usize).copied()
    }

    /// Its wire number.
    pub fn wire(self) -> u32 {
        COMMANDS.iter().position(|c| *c == self).unwrap_or(0) as u32
    }

    /// Its name in libfranka's messages.
    pub fn name(self) -> &'static str {
        match self {
            Command::Connect => "Connect",
            Command::Move => "Move",
            Command::StopMove => "Stop Move",
            Command::SetCollisionBehavior => "Set Collision Behavior",
            Command::SetJointImpedance => "Set Joint Impedance",
            Command::SetCartesianImpedance => "Set Cartesian Impedance",
            Command::SetGuidingMode => "Set Guiding Mode",
            Command::SetEEToK => "Set EE to K",
            Command::SetNEToEE => "Set NE to EE",
            Command::SetLoad => "Set Load",
            Command::AutomaticErrorRecovery => "Automatic Error Recovery",
            Command::GetRobotModel => "Get Robot Model",
        }
    }

    /// The names of its reply's status codes, by code (0 is always success).
    fn statuses(self) -> &'static [&'static str] {
        match self {
            Command::Connect => &["success", "incompatible library version"],
            Command::Move => &[
                "success",
                "motion started",
                "preempted",
                "preempted due to activated safety functions",
                "rejected due to activated safety functions",
                "not possible, rejected",
                "start at a singular pose, rejected",
                "invalid argument, rejected",
                "aborted by a reflex",
                "emergency aborted",
                "input error, aborted",
                "aborted",
            ],
            Command::StopMove => &[
                "success",
                "not possible, rejected",
                "rejected due to activated safety functions",
                "emergency aborted",
                "aborted by a reflex",
                "aborted",
            ],
            Command::AutomaticErrorRecovery => &[
                "success",
                "not possible, rejected",
                "rejected due to activated safety functions",
                "manual error recovery required, rejected",
                "aborted by a reflex",
                "emergency aborted",
                "aborted",
            ],
            Command::GetRobotModel => &[
                "success",
                "not possible, rejected",
                "rejected due to activated safety functions",
            ],
            _ => &[
                "success",
                "not possible, rejected",
                "invalid argument, rejected",
                "rejected due to activated safety functions",
            ],
        }
    }
}

/// A command channel message header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// The command's wire number.
    pub command: u32,
    /// The id the client gave the request; its replies carry it back.
    pub id: u32,
    /// The whole message's size, header included.
    pub size: u32,
}

impl Header {
    /// As bytes.
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut b = [0; HEADER_LEN];
        b[0..4].copy_from_slice(&self.command.to_le_bytes());
        b[4..8].copy_from_slice(&self.id.to_le_bytes());
        b[8..12].copy_from_slice(&self.size.to_le_bytes());
        b
    }

    /// From bytes.
    pub fn decode(b: &[u8; HEADER_LEN]) -> Header {
        let word = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        Header {
            command: word(0),
            id: word(4),
            size: word(8),
        }
    }

    /// The payload's length after the header, or what is wrong with the size.
    pub fn payload_len(&self) -> Result<usize, WireError> {
        let size = self.size as usize;
        if size < HEADER_LEN {
            return Err(WireError::Size {
                what: "reply header",
                got: size,
                want: HEADER_LEN,
            });
        }
        if size - HEADER_LEN > MAX_REPLY_PAYLOAD {
            return Err(WireError::Size {
                what: "reply payload (at most)",
                got: size - HEADER_LEN,
                want: MAX_REPLY_PAYLOAD,
            });
        }
        Ok(size - HEADER_LEN)
    }
}

/// What is wrong with bytes from the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WireError {
    /// A message of the wrong size.
    Size {
        /// Which message.
        what: &'static str,
        /// Its size, bytes.
        got: usize,
        /// The size it must have.
        want: usize,
    },
    /// A command number the protocol does not have.
    UnknownCommand(u32),
    /// A status code the command's reply does not have.
    UnknownStatus(Command, u8),
}

impl fmt::Display for WireError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WireError::Size { what, got, want } => {
                write!(f, "a {what} of {got} bytes where the protocol has {want}")
            }
            WireError::UnknownCommand(c) => write!(f, "unknown command number {c}"),
            WireError::UnknownStatus(c, s) => {
                write!(f, "unknown status {s} in a {} reply", c.name())
            }
        }
    }
}

impl std::error::Error for WireError {}

/// A request, encoded on the stack.
#[derive(Clone, Copy)]
pub struct Request {
    buf: [u8; MAX_REQUEST],
    len: usize,
}

impl Request {
    fn new(command: Command, id: u32) -> Request {
        let mut r = Request {
            buf: [0; MAX_REQUEST],
            len: HEADER_LEN,
        };
        r.buf[0..4].copy_from_slice(&command.wire().to_le_bytes());
        r.buf[4..8].copy_from_slice(&id.to_le_bytes());
        r
    }

    fn put(&mut self, bytes: &[u8]) -> &mut Request {
        self.buf[self.len..self.len + bytes.len()].copy_from_slice(bytes);
        self.len += bytes.len();
        self
    }

    fn f64s(&mut self, values: &[f64]) -> &mut Request {
        for v in values {
            self.put(&v.to_le_bytes());
        }
        self
    }

    fn done(mut self) -> Request {
        let size = self.len as u32;
        self.buf[8..12].copy_from_slice(&size.to_le_bytes());
        self
    }

    /// The message as sent.
    pub fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
}

impl fmt::Debug for Request {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Request({:?})", self.bytes())
    }
}

/// `Connect`: this protocol's version and the UDP port the robot is to send its state to.
pub fn connect(id: u32, udp_port: u16) -> Request {
    let mut r = Request::new(Command::Connect, id);
    r.put(&VERSION.to_le_bytes()).put(&udp_port.to_le_bytes());
    r.done()
}

/// The deviations libfranka allows a motion by default (translation m, rotation rad, elbow rad):
/// in joint-velocity mode they are not checked.
const DEFAULT_DEVIATION: [f64; 3] = [10.0, 3.12, 2.0 * std::f64::consts::PI];

/// `Move`: a joint-velocity motion under the robot's joint impedance controller.
pub fn move_joint_velocity(id: u32) -> Request {
    const JOINT_IMPEDANCE: u32 = 0;
    const JOINT_VELOCITY: u32 = 1;
    let mut r = Request::new(Command::Move, id);
    r.put(&JOINT_IMPEDANCE.to_le_bytes())
        .put(&JOINT_VELOCITY.to_le_bytes())
        .f64s(&DEFAULT_DEVIATION)
        .f64s(&DEFAULT_DEVIATION)
        // No asynchronous motion generator, so no maximum velocities.
        .put(&[0])
        .f64s(&[0.0; JOINTS]);
    r.done()
}

/// `StopMove`: end the running motion.
pub fn stop_move(id: u32) -> Request {
    Request::new(Command::StopMove, id).done()
}

/// `AutomaticErrorRecovery`: clear a reflex or an error, back to idle.
pub fn automatic_error_recovery(id: u32) -> Request {
    Request::new(Command::AutomaticErrorRecovery, id).done()
}

/// The contact thresholds of `SetCollisionBehavior`: joint torques (N m) and Cartesian forces
/// and torques (N, N m), each lower (contact) and upper (collision, a reflex), during
/// acceleration and at nominal speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionThresholds {
    /// Joint torque thresholds: lower and upper, during acceleration.
    pub torque_acceleration: ([f64; JOINTS], [f64; JOINTS]),
    /// Joint torque thresholds: lower and upper, at nominal speed.
    pub torque_nominal: ([f64; JOINTS], [f64; JOINTS]),
    /// Cartesian thresholds: lower and upper, during acceleration.
    pub force_acceleration: ([f64; 6], [f64; 6]),
    /// Cartesian thresholds: lower and upper, at nominal speed.
    pub force_nominal: ([f64; 6], [f64; 6]),
}

impl Default for CollisionThresholds {
    /// libfranka's examples' `setDefaultBehavior`: 20 N m / 20 N lower, 100 upper throughout
    /// (a reflex only on a real collision, not on the arm's own motion).
    fn default() -> Self {
        CollisionThresholds {
            torque_acceleration: ([20.0; JOINTS], [100.0; JOINTS]),
            torque_nominal: ([20.0; JOINTS], [100.0; JOINTS]),
            force_acceleration: ([20.0; 6], [100.0; 6]),
            force_nominal: ([20.0; 6], [100.0; 6]),
        }
    }
}

/// `SetCollisionBehavior`.
pub fn set_collision_behavior(id: u32, t: &CollisionThresholds) -> Request {
    let mut r = Request::new(Command::SetCollisionBehavior, id);
    r.f64s(&t.torque_acceleration.0)
        .f64s(&t.torque_acceleration.1)
        .f64s(&t.torque_nominal.0)
        .f64s(&t.torque_nominal.1)
        .f64s(&t.force_acceleration.0)
        .f64s(&t.force_acceleration.1)
        .f64s(&t.force_nominal.0)
        .f64s(&t.force_nominal.1);
    r.done()
}

/// `SetJointImpedance`: the joint impedance controller's stiffness, N m/rad.
pub fn set_joint_impedance(id: u32, stiffness: &[f64; JOINTS]) -> Request {
    let mut r = Request::new(Command::SetJointImpedance, id);
    r.f64s(stiffness);
    r.done()
}

/// A reply's status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status {
    /// The command it answers.
    pub command: Command,
    /// Its code (0: success).
    pub code: u8,
}

impl Status {
    /// Whether the command succeeded (for `Move`: the motion ended as asked).
    pub fn is_success(&self) -> bool {
        self.code == 0
    }

    /// A `Move` reply that says the motion runs (a second reply comes when it ends).
    pub fn is_motion_started(&self) -> bool {
        self.command == Command::Move && self.code == 1
    }

    /// Its name, as the protocol's status enumeration has it.
    pub fn name(&self) -> &'static str {
        self.command.statuses()[self.code as usize]
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.command.name(), self.name())
    }
}

/// A decoded reply on the command channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reply {
    /// The id of the request it answers.
    pub id: u32,
    /// Its status.
    pub status: Status,
    /// The server's protocol version (`Connect` only).
    pub version: Option<u16>,
}

/// Decodes a reply from its header and payload. The payload may be longer than its layout
/// (the status, and for `Connect` the version): libfranka reads a reply's structure from the
/// front of the size the header gives, and franka-sim pads its one-byte statuses to four.
pub fn decode_reply(header: &Header, payload: &[u8]) -> Result<Reply, WireError> {
    let command =
        Command::from_wire(header.command).ok_or(WireError::UnknownCommand(header.command))?;
    let want = match command {
        Command::Connect => 3,
        _ => 1,
    };
    if payload.len() < want {
        return Err(WireError::Size {
            what: "reply payload (at least)",
            got: payload.len(),
            want,
        });
    }
    let code = payload[0];
    if code as usize >= command.statuses().len() {
        return Err(WireError::UnknownStatus(command, code));
    }
    Ok(Reply {
        id: header.id,
        status: Status { command, code },
        version: (command == Command::Connect)
            .then(|| u16::from_le_bytes([payload[1], payload[2]])),
    })
}

/// The robot's error and reflex flags (bit i: the protocol's error i, see [`ERROR_NAMES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Errors(pub u64);

impl Errors {
    /// No flag set.
    pub fn is_empty(&self) -> bool {
        self.0 == 0
    }

    /// The names of the flags set, in the protocol's order.
    pub fn names(&self) -> impl Iterator<Item = &'static str> + '_ {
        ERROR_NAMES
            .iter()
            .enumerate()
            .filter(|(i, _)| self.0 & (1 << i) != 0)
            .map(|(_, n)| *n)
    }
}

impl fmt::Display for Errors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (k, name) in self.names().enumerate() {
            if k > 0 {
                f.write_str(", ")?;
            }
            f.write_str(name)?;
        }
        Ok(())
    }
}

/// The robot's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)]
pub enum RobotMode {
    Other,
    Idle,
    Move,
    Guiding,
    Reflex,
    UserStopped,
    AutomaticErrorRecovery,
    /// A number the protocol does not have.
    Unknown(u8),
}

impl RobotMode {
    fn from_wire(v: u8) -> RobotMode {
        match v {
            0 => RobotMode::Other,
            1 => RobotMode::Idle,
            2 => RobotMode::Move,
            3 => RobotMode::Guiding,
            4 => RobotMode::Reflex,
            5 => RobotMode::UserStopped,
            6 => RobotMode::AutomaticErrorRecovery,
            v => RobotMode::Unknown(v),
        }
    }
}

/// What the adapter reads of a robot state datagram (the rest is skipped). Numbers come as
/// `f32` on the wire; matrices are 4×4, column-major.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Its sequence number; the command answering it carries the same.
    pub message_id: u64,
    /// The end effector's pose in the base frame.
    pub o_t_ee: [f64; 16],
    /// The end effector's pose in the flange frame.
    pub f_t_ee: [f64; 16],
    /// Measured joint positions, rad.
    pub q: [f64; JOINTS],
    /// Desired joint positions, rad.
    pub q_d: [f64; JOINTS],
    /// Measured joint velocities, rad/s.
    pub dq: [f64; JOINTS],
    /// Desired joint velocities, rad/s.
    pub dq_d: [f64; JOINTS],
    /// Desired joint accelerations, rad/s².
    pub ddq_d: [f64; JOINTS],
    /// Measured joint torques, N m.
    pub tau_j: [f64; JOINTS],
    /// The motion generator running (0 idle, 2 joint velocity).
    pub motion_generator_mode: u8,
    /// The controller running (0 joint impedance).
    pub controller_mode: u8,
    /// Errors now.
    pub errors: Errors,
    /// What caused the last reflex.
    pub reflex_reason: Errors,
    /// The robot's mode.
    pub robot_mode: RobotMode,
    /// The share of the last 100 cycles whose command arrived in time, 0 to 1.
    pub control_command_success_rate: f64,
}

/// Reads the state's fields in order.
struct Cursor<'a> {
    b: &'a [u8],
    at: usize,
}

impl Cursor<'_> {
    fn f32s<const K: usize>(&mut self) -> [f64; K] {
        let mut out = [0.0; K];
        for v in &mut out {
            let s = &self.b[self.at..self.at + 4];
            *v = f64::from(f32::from_le_bytes([s[0], s[1], s[2], s[3]]));
            self.at += 4;
        }
        out
    }

    fn skip_f32s(&mut self, k: usize) {
        self.at += 4 * k;
    }

    fn u8(&mut self) -> u8 {
        self.at += 1;
        self.b[self.at - 1]
    }

    fn flags(&mut self) -> Errors {
        let mut e = 0u64;
        for i in 0..ERRORS {
            if self.u8() != 0 {
                e |= 1 << i;
            }
        }
        Errors(e)
    }
}

/// Decodes a robot state datagram; it must be exactly [`STATE_LEN`] bytes.
pub fn decode_state(b: &[u8]) -> Result<RobotState, WireError> {
    if b.len() != STATE_LEN {
        return Err(WireError::Size {
            what: "robot state datagram",
            got: b.len(),
            want: STATE_LEN,
        });
    }
    let message_id = u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
    let mut c = Cursor { b, at: 8 };
    let o_t_ee = c.f32s::<16>();
    // O_T_EE_d
    c.skip_f32s(16);
    let f_t_ee = c.f32s::<16>();
    // EE_T_K, F_T_NE, NE_T_EE; m_ee, I_ee, F_x_Cee; m_load, I_load, F_x_Cload; elbow, elbow_d
    c.skip_f32s(16 * 3 + 1 + 9 + 3 + 1 + 9 + 3 + 2 + 2);
    let tau_j = c.f32s::<JOINTS>();
    // tau_J_d, dtau_J
    c.skip_f32s(2 * JOINTS);
    let q = c.f32s::<JOINTS>();
    let q_d = c.f32s::<JOINTS>();
    let dq = c.f32s::<JOINTS>();
    let dq_d = c.f32s::<JOINTS>();
    let ddq_d = c.f32s::<JOINTS>();
    // joint_contact, cartesian_contact, joint_collision, cartesian_collision,
    // tau_ext_hat_filtered, O_F_ext_hat_K, K_F_ext_hat_K, O_dP_EE_d, O_ddP_O, elbow_c,
    // delbow_c, ddelbow_c, O_T_EE_c, O_dP_EE_c, O_ddP_EE_c, theta, dtheta, accelerometers
    c.skip_f32s(7 + 6 + 7 + 6 + 7 + 6 + 6 + 6 + 3 + 2 + 2 + 2 + 16 + 6 + 6 + 7 + 7 + 18 + 18);
    let motion_generator_mode = c.u8();
    let controller_mode = c.u8();
    let errors = c.flags();
    let reflex_reason = c.flags();
    let robot_mode = RobotMode::from_wire(c.u8());
    let [control_command_success_rate] = c.f32s::<1>();
    debug_assert_eq!(c.at, STATE_LEN);
    Ok(RobotState {
        message_id,
        o_t_ee,
        f_t_ee,
        q,
        q_d,
        dq,
        dq_d,
        ddq_d,
        tau_j,
        motion_generator_mode,
        controller_mode,
        errors,
        reflex_reason,
        robot_mode,
        control_command_success_rate,
    })
}

/// Encodes a joint-velocity command answering state `message_id` into `out`: the rates
/// `dq_c` (rad/s), and `finished` on the last one of a motion. The other fields of the
/// datagram (positions, poses, torques) are zero: the robot reads only what the running
/// motion generator uses.
pub fn encode_velocity_command(
    message_id: u64,
    dq_c: &[f64; JOINTS],
    finished: bool,
    out: &mut [u8; COMMAND_LEN],
) {
    out.fill(0);
    out[0..8].copy_from_slice(&message_id.to_le_bytes());
    // q_c comes first, then dq_c.
    let at = 8 + JOINTS * 8;
    for (i, v) in dq_c.iter().enumerate() {
        out[at + 8 * i..at + 8 * i + 8].copy_from_slice(&v.to_le_bytes());
    }
    // After q_c, dq_c, O_T_EE_c (16), O_dP_EE_c (6), elbow_c (2): valid_elbow, then finished.
    let flags = 8 + (JOINTS + JOINTS + 16 + 6 + 2) * 8;
    out[flags + 1] = u8::from(finished);
}

/// The robot's errors by their bit, with libfranka's names for them.
pub const ERROR_NAMES: [&str; ERRORS] = [
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "force_controller_desired_force_tolerance_violation",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame_flag",
    "controller_torque_discontinuity",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_J_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "base_acceleration_initialization_timeout",
    "base_acceleration_invalid_reading",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_have_the_layouts_sizes() {
        let c = connect(7, 40001);
        assert_eq!(c.bytes().len(), 16);
        let h = Header::decode(c.bytes()[..HEADER_LEN].try_into().unwrap());
        assert_eq!((h.command, h.id, h.size), (0, 7, 16));
        assert_eq!(&c.bytes()[12..], &[10, 0, 0x41, 0x9c]);
        // Two u32 modes, two deviations of three f64, a bool, seven f64.
        let m = move_joint_velocity(8);
        assert_eq!(m.bytes().len(), HEADER_LEN + 4 + 4 + 48 + 1 + 56);
        assert_eq!(&m.bytes()[12..20], &[0, 0, 0, 0, 1, 0, 0, 0]);
        assert_eq!(stop_move(9).bytes().len(), HEADER_LEN);
        assert_eq!(automatic_error_recovery(9).bytes()[0], 10);
        let s = set_collision_behavior(10, &CollisionThresholds::default());
        assert_eq!(s.bytes().len(), HEADER_LEN + 52 * 8);
        assert_eq!(
            set_joint_impedance(11, &[1.0; 7]).bytes().len(),
            HEADER_LEN + 56
        );
        let h = Header::decode(s.bytes()[..HEADER_LEN].try_into().unwrap());
        assert_eq!(h.size as usize, s.bytes().len());
    }

    /// A state datagram with the fields at the offsets worked out by hand from rbk_types.h.
    fn state_bytes() -> Vec<u8> {
        let mut b = vec![0u8; STATE_LEN];
        b[0..8].copy_from_slice(&42u64.to_le_bytes());
        let f =
            |b: &mut Vec<u8>, at: usize, v: f32| b[at..at + 4].copy_from_slice(&v.to_le_bytes());
        // O_T_EE's translation: elements 12..15 of the first matrix.
        f(&mut b, 8 + 4 * 12, 0.3);
        f(&mut b, 8 + 4 * 14, 0.5);
        // q: 8 + 4 · (6·16 + 1 + 9 + 3 + 1 + 9 + 3 + 2 + 2 + 3·7) = 596; dq two arrays later.
        for i in 0..7 {
            f(&mut b, 596 + 4 * i, i as f32 * 0.25);
            f(&mut b, 652 + 4 * i, -(i as f32));
        }
        // 320 floats in all: the modes at 1288, 1289, the errors at 1290, the reflex
        // reasons at 1331, the robot mode at 1372, the success rate at 1373.
        b[1288] = 2;
        b[1290 + 15] = 1;
        b[1331 + 25] = 1;
        b[1372] = 4;
        f(&mut b, 1373, 0.99);
        b
    }

    #[test]
    fn the_state_decodes_at_the_layouts_offsets() {
        let s = decode_state(&state_bytes()).unwrap();
        assert_eq!(s.message_id, 42);
        assert_eq!(s.o_t_ee[12], f64::from(0.3f32));
        assert_eq!(s.o_t_ee[14], f64::from(0.5f32));
        assert_eq!(s.q, [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5]);
        assert_eq!(s.dq, [0.0, -1.0, -2.0, -3.0, -4.0, -5.0, -6.0]);
        assert_eq!(s.motion_generator_mode, 2);
        assert_eq!(
            s.errors.to_string(),
            "joint_motion_generator_acceleration_discontinuity"
        );
        assert_eq!(
            s.reflex_reason.to_string(),
            "communication_constraints_violation"
        );
        assert_eq!(s.robot_mode, RobotMode::Reflex);
        assert_eq!(s.control_command_success_rate, f64::from(0.99f32));
    }

    #[test]
    fn a_state_of_another_size_is_refused() {
        let b = state_bytes();
        for len in [0, 1, STATE_LEN - 1] {
            let e = decode_state(&b[..len]).unwrap_err();
            assert_eq!(
                e,
                WireError::Size {
                    what: "robot state datagram",
                    got: len,
                    want: STATE_LEN
                }
            );
        }
        let mut long = b.clone();
        long.push(0);
        assert!(decode_state(&long).is_err());
        assert!(decode_state(&b).is_ok());
    }

    #[test]
    fn the_command_has_the_layouts_offsets() {
        let mut out = [0xffu8; COMMAND_LEN];
        let dq = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7];
        encode_velocity_command(99, &dq, true, &mut out);
        assert_eq!(&out[0..8], &99u64.to_le_bytes());
        // dq_c after the message id and q_c.
        for (i, v) in dq.iter().enumerate() {
            let at = 64 + 8 * i;
            assert_eq!(f64::from_le_bytes(out[at..at + 8].try_into().unwrap()), *v);
        }
        // valid_elbow at 8 + 38 · 8 = 312, motion_generation_finished at 313; the torque
        // command after it is zero, as is the rest.
        assert_eq!((out[312], out[313]), (0, 1));
        assert!(out[314..].iter().all(|b| *b == 0));
        encode_velocity_command(100, &dq, false, &mut out);
        assert_eq!(out[313], 0);
    }

    #[test]
    fn replies_decode_and_bad_ones_are_named() {
        let h = |command, size| Header {
            command,
            id: 5,
            size,
        };
        let r = decode_reply(&h(0, 15), &[0, 10, 0]).unwrap();
        assert_eq!(
            (r.id, r.version, r.status.is_success()),
            (5, Some(10), true)
        );
        let r = decode_reply(&h(1, 13), &[1]).unwrap();
        assert!(r.status.is_motion_started());
        let r = decode_reply(&h(1, 16), &[8, 0, 0, 0]).unwrap();
        assert_eq!(r.status.to_string(), "Move: aborted by a reflex");
        assert_eq!(
            decode_reply(&h(1, 13), &[12]),
            Err(WireError::UnknownStatus(Command::Move, 12))
        );
        assert_eq!(
            decode_reply(&h(99, 13), &[0]),
            Err(WireError::UnknownCommand(99))
        );
        assert!(decode_reply(&h(0, 13), &[0]).is_err());
        assert!(decode_reply(&h(2, 12), &[]).is_err());
        assert!(h(0, 11).payload_len().is_err());
        assert!(h(0, 12 + MAX_REPLY_PAYLOAD as u32 + 1)
            .payload_len()
            .is_err());
        assert_eq!(h(0, 15).payload_len(), Ok(3));
    }

    #[test]
    fn every_error_has_one_name() {
        let mut names = ERROR_NAMES.to_vec();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), ERRORS);
        assert_eq!(Errors((1 << ERRORS) - 1).names().count(), ERRORS);
        assert!(Errors::default().is_empty());
        for c in COMMANDS {
            assert_eq!(Command::from_wire(c.wire()), Some(c));
        }
    }
}
