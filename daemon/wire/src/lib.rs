//! The wire contract of jservo: the messages the daemon and the plant exchange over iceoryx2
//! shared memory, the service names they live under, and the few edge helpers every process
//! needs (connecting, a monotonic clock, a precise bounded wait, real-time setup and pacing,
//! allocation counting). This crate is edge code: it talks to the OS; the pure core lives in
//! `jservo_plant` and `jservo_daemon`.
//!
//! The exchange (see `docs/ARCHITECTURE.md`): one **blackboard per direction** (latest value
//! wins: a late or lost sample never queues up stale commands) plus one **event** service that
//! wakes the plant when a command is written. Blackboard reads and writes and event
//! notifications do not allocate in iceoryx2 0.10; publish-subscribe loans do, so they are not
//! used on the control path.
#![warn(missing_docs)]

pub mod alloc_count;
pub mod connect;
pub mod control;
pub mod domain;
pub mod exit;
pub mod fatal;
pub mod files;
pub mod hist;
pub mod listen;
pub mod operators;
pub mod pod;
pub mod report;
pub mod rt;
pub mod setpoints;
pub mod tip_lines;

use iceoryx2::prelude::ZeroCopySend;
pub use jservo_core::ids::UnknownCode;
pub use jservo_core::supervisor::Mode;
use jservo_core::supervisor::{self, Reading};

/// Joint slots in every message: robots of 1 to this many joints share one layout, and the
/// `joints` field of each message says how many slots are used (the rest are 0).
pub const MAX_JOINTS: usize = 10;

/// `a` in a message's slots (the unused ones 0).
pub fn to_slots<const N: usize>(a: &[f64; N]) -> [f64; MAX_JOINTS] {
    const { assert!(N <= MAX_JOINTS, "more joints than a message holds") };
    let mut out = [0.0; MAX_JOINTS];
    out[..N].copy_from_slice(a);
    out
}

/// The first `N` slots of a message.
pub fn from_slots<const N: usize>(a: &[f64; MAX_JOINTS]) -> [f64; N] {
    const { assert!(N <= MAX_JOINTS, "more joints than a message holds") };
    std::array::from_fn(|i| a[i])
}

/// Measurement flags.
pub mod flags {
    /// The plant's watchdog stopped the robot (no command for too long).
    pub const WATCHDOG: u32 = 1;
    /// A joint hit its limit while executing the last command.
    pub const CLAMPED: u32 = 2;
    /// The measurement comes from the simulator.
    pub const SIMULATED: u32 = 4;
    /// The frame has the tip's orientation (`tip_orientation` holds it).
    pub const ORIENTATION: u32 = 8;
    /// The plant is leaving (a clean exit): its last measurement. Its listener goes a few
    /// milliseconds later, and the daemon books the allocation iceoryx2's notifier makes then
    /// with the other steps without a plant.
    pub const LEAVING: u32 = 16;
}

/// Daemon → plant: the joint-rate command of one control period.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.Command.v4")]
pub struct Command {
    /// The writing daemon's epoch (set by [`connect::Writer`]); a new daemon has a newer one.
    pub epoch: u64,
    /// Increases by one per command; 0 = no command yet.
    pub seq: u64,
    /// The daemon's CLOCK_MONOTONIC time when the command was written, ns.
    pub time_ns: u64,
    /// The control period the rates are meant for, ns (the simulator integrates over it).
    pub period_ns: u64,
    /// [`Mode`] code.
    pub mode: u32,
    /// The daemon's joint count (a plant of another robot refuses the command).
    pub joints: u32,
    /// Joint rates, m/s or rad/s, in the model's joint order (the youBot's `[x, y, phi,
    /// q1..q5]`); slots from `joints` on are 0.
    pub omega: [f64; MAX_JOINTS],
}

impl Command {
    /// Command `seq` of an `N`-joint daemon, written at `time_ns`, meant for one `period_ns`,
    /// in `mode` with rates `omega` (the epoch is stamped by the writer).
    pub fn new<const N: usize>(
        seq: u64,
        time_ns: u64,
        period_ns: u64,
        mode: Mode,
        omega: [f64; N],
    ) -> Command {
        Command {
            seq,
            time_ns,
            period_ns,
            mode: mode.code(),
            joints: N as u32,
            omega: to_slots(&omega),
            ..Command::NONE
        }
    }

    /// The control loop's command, written at `time_ns` for one `period_ns`.
    pub fn from_loop<const N: usize>(
        c: &supervisor::Command<N>,
        time_ns: u64,
        period_ns: u64,
    ) -> Command {
        Command::new(c.seq, time_ns, period_ns, c.mode, c.omega)
    }

    /// The rates of an `N`-joint robot (the caller has checked `joints`).
    pub fn rates<const N: usize>(&self) -> [f64; N] {
        from_slots(&self.omega)
    }

    /// The mode; an unknown code (a peer of another version, garbage) is an error.
    pub fn mode(&self) -> Result<Mode, UnknownCode> {
        Mode::try_from(self.mode)
    }

    /// The value the blackboard holds before the first command.
    pub const NONE: Command = Command {
        epoch: 0,
        seq: 0,
        time_ns: 0,
        period_ns: 0,
        mode: Mode::Hold as u32,
        joints: 0,
        omega: [0.0; MAX_JOINTS],
    };
}

/// Plant → daemon: what the robot did and where its tip is. Times are CLOCK_MONOTONIC, which
/// the daemon and the plant share on one host.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.Measurement.v8")]
pub struct Measurement {
    /// The writing plant's epoch (set by [`connect::Writer`]); a new plant has a newer one.
    pub epoch: u64,
    /// Increases by one per measurement; 0 = no measurement yet. A gap means one was missed.
    pub seq: u64,
    /// The command this measurement answers (0 before the first).
    pub cmd_seq: u64,
    /// The epoch of the daemon whose command it answers (0 before the first).
    pub cmd_epoch: u64,
    /// When the plant read its encoders (and wrote this), ns.
    pub time_ns: u64,
    /// The sensor's newest tip frame, in the measurement frame, metres.
    pub tip: [f64; 3],
    /// Its orientation in the measurement frame, a unit quaternion `[x, y, z, w]`, when the
    /// [`flags::ORIENTATION`] bit is set (a sensor that sees the tip's pose); else `[0, 0, 0, 1]`.
    pub tip_orientation: [f64; 4],
    /// When that frame was captured, ns.
    pub tip_time_ns: u64,
    /// Its number, from 1 (a gap: frames lost); 0 = no frame yet.
    pub tip_seq: u64,
    /// Joint positions from the encoders (slots from `joints` on are 0).
    pub q: [f64; MAX_JOINTS],
    /// Joint rates executed since the previous measurement (encoder differences).
    pub executed: [f64; MAX_JOINTS],
    /// [`flags`] bits.
    pub flags: u32,
    /// The plant's joint count (a daemon of another robot refuses its readings).
    pub joints: u32,
    /// A hardware link's share of its last cycles whose command arrived in time, 0 to 1, as
    /// the robot reports it (the FR3's `control_command_success_rate`); NaN for a plant
    /// without one (the simulator).
    pub link_success_rate: f64,
    /// The robot's states (cycles) the link lost so far.
    pub link_lost: u64,
    /// Faults the robot itself raised so far (a hardware plant's: the FR3's reflexes); a new
    /// one has a higher count.
    pub robot_faults: u64,
    /// The newest one's name, UTF-8, NUL-padded (e.g. `reflex:
    /// joint_motion_generator_acceleration_discontinuity`, cut at 96 bytes).
    pub robot_fault: [u8; ROBOT_FAULT_LEN],
}

pub use jservo_core::faults::{robot_fault_name, robot_fault_text, ROBOT_FAULT_LEN};

impl Measurement {
    /// The value the blackboard holds before the plant's first measurement.
    pub const NONE: Measurement = Measurement {
        epoch: 0,
        seq: 0,
        cmd_seq: 0,
        cmd_epoch: 0,
        time_ns: 0,
        tip: [0.0; 3],
        tip_orientation: [0.0, 0.0, 0.0, 1.0],
        tip_time_ns: 0,
        tip_seq: 0,
        q: [0.0; MAX_JOINTS],
        executed: [0.0; MAX_JOINTS],
        flags: 0,
        joints: 0,
        link_success_rate: f64::NAN,
        link_lost: 0,
        robot_faults: 0,
        robot_fault: [0; ROBOT_FAULT_LEN],
    };

    /// The measurement as the control loop of an `N`-joint robot reads it (its first `N`
    /// slots; the loop refuses a reading whose `joints` is not `N`).
    pub fn reading<const N: usize>(&self) -> Reading<N> {
        Reading {
            epoch: self.epoch,
            seq: self.seq,
            cmd_epoch: self.cmd_epoch,
            cmd_seq: self.cmd_seq,
            time_ns: self.time_ns,
            q: from_slots(&self.q),
            executed: from_slots(&self.executed),
            tip: self.tip,
            tip_time_ns: self.tip_time_ns,
            tip_seq: self.tip_seq,
            tip_orientation: (self.flags & flags::ORIENTATION != 0).then_some(self.tip_orientation),
            watchdog: self.flags & flags::WATCHDOG != 0,
            leaving: self.flags & flags::LEAVING != 0,
            link_success_rate: self.link_success_rate,
            link_lost: self.link_lost,
            robot_faults: self.robot_faults,
            robot_fault: self.robot_fault,
            joints: self.joints,
        }
    }
}

impl connect::Stamped for Command {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn set_epoch(&mut self, epoch: u64) {
        self.epoch = epoch;
    }
}

impl connect::Stamped for Measurement {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn set_epoch(&mut self, epoch: u64) {
        self.epoch = epoch;
    }
}

/// A tracker → the plant: one external measurement of the tip (a hardware plant with
/// `--tip-source external` reads them; `jservo tip-feed` and `jservo ros2` write them). The
/// plant judges each sample (`jservo_model::tip_feed`) before it reports it as its tip frame.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.TipSample.v1")]
pub struct TipSample {
    /// The writing feeder's epoch (set by [`connect::Writer`]); a restarted feeder has a newer
    /// one.
    pub epoch: u64,
    /// Increases by one per sample; 0 = no sample yet.
    pub seq: u64,
    /// When the tip was captured, CLOCK_MONOTONIC ns of this host (the clock the plant and the
    /// daemon stamp with; a feeder converts its tracker's stamps to it).
    pub time_ns: u64,
    /// The tip, in the tracker's frame, metres.
    pub tip: [f64; 3],
    /// Its orientation, a unit quaternion `[x, y, z, w]`, when [`flags::ORIENTATION`] is set.
    pub orientation: [f64; 4],
    /// [`flags`] bits (only [`flags::ORIENTATION`] is read).
    pub flags: u32,
    /// Explicit padding.
    pub _pad: u32,
}

impl TipSample {
    /// The value the blackboard holds before the first sample.
    pub const NONE: TipSample = TipSample {
        epoch: 0,
        seq: 0,
        time_ns: 0,
        tip: [0.0; 3],
        orientation: [0.0, 0.0, 0.0, 1.0],
        flags: 0,
        _pad: 0,
    };
}

impl connect::Stamped for TipSample {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn set_epoch(&mut self, epoch: u64) {
        self.epoch = epoch;
    }
}

/// Why a robot name cannot be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BadRobotName(pub String);

impl std::fmt::Display for BadRobotName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "robot name `{}` must be 1..=32 characters of A-Z, a-z, 0-9, `-` or `_`",
            self.0
        )
    }
}

impl std::error::Error for BadRobotName {}

/// The iceoryx2 service names of one robot: `jservo/<robot>/...`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Names {
    robot: String,
}

impl Names {
    /// Names for `robot`, which must be a short identifier.
    pub fn new(robot: &str) -> Result<Names, BadRobotName> {
        let ok = !robot.is_empty()
            && robot.len() <= 32
            && robot
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
        if ok {
            Ok(Names {
                robot: robot.to_owned(),
            })
        } else {
            Err(BadRobotName(robot.to_owned()))
        }
    }

    /// The robot name.
    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// Blackboard holding the latest [`Command`] (key 0).
    pub fn command(&self) -> String {
        format!("jservo/{}/command", self.robot)
    }

    /// Blackboard holding the latest [`Measurement`] (key 0).
    pub fn measurement(&self) -> String {
        format!("jservo/{}/measurement", self.robot)
    }

    /// Event service: "a new command was written" (daemon → plant).
    pub fn command_event(&self) -> String {
        format!("jservo/{}/command-event", self.robot)
    }

    /// Request-response service of the daemon's control server.
    pub fn control(&self) -> String {
        format!("jservo/{}/control", self.robot)
    }

    /// Blackboard holding the newest external [`TipSample`] (a tracker's, for `jservo-plant
    /// franka --tip-source external`).
    pub fn tip(&self) -> String {
        format!("jservo/{}/tip", self.robot)
    }

    /// Blackboard holding the daemon's latest [`control::Status`].
    pub fn status(&self) -> String {
        format!("jservo/{}/status", self.robot)
    }

    /// iceoryx2 node name of a process with role `role` (`jservod`, `plant`, ...).
    pub fn node(&self, role: &str) -> String {
        format!("{role}-{}", self.robot)
    }
}

/// Both clocks, read at one instant: Unix time (what ROS stamps and most trackers use) and
/// CLOCK_MONOTONIC (what every jservo process stamps with); their difference then moves a stamp
/// from one onto the other.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clocks {
    /// Unix time, s.
    pub unix: f64,
    /// CLOCK_MONOTONIC, ns.
    pub mono_ns: u64,
}

impl Clocks {
    /// Both clocks now.
    pub fn now() -> Clocks {
        let unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        Clocks {
            unix,
            mono_ns: monotonic_ns(),
        }
    }

    /// CLOCK_MONOTONIC then, s.
    pub fn mono_s(&self) -> f64 {
        self.mono_ns as f64 * 1e-9
    }

    /// The CLOCK_MONOTONIC time, s, of the Unix time `unix_s`.
    pub fn mono_of_unix(&self, unix_s: f64) -> f64 {
        self.mono_s() - (self.unix - unix_s)
    }

    /// The Unix time, s, of the CLOCK_MONOTONIC instant `mono_ns`.
    pub fn unix_of_mono(&self, mono_ns: u64) -> f64 {
        self.unix - (self.mono_ns as f64 - mono_ns as f64) * 1e-9
    }
}

/// CLOCK_MONOTONIC now, in nanoseconds. Does not allocate.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Waits until `fd` is readable or `timeout_ns` has passed, with nanosecond resolution (iceoryx2's
/// own `timed_wait` rounds to kernel ticks). Returns true if the descriptor became readable.
pub fn wait_readable(fd: i32, timeout_ns: u64) -> bool {
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
    let n = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
    n > 0 && (pfd.revents & libc::POLLIN) != 0
}

/// What `jservo-plant` prints on stderr once it serves the robot (`jservo up` waits for it in
/// the plant's log).
pub const PLANT_READY: &str = "ready, waiting for commands";

/// Fault injection for the tests of what a crash leaves behind: `JSERVO_FAULT=<process>-panic-at=<N>`
/// (`jservod-panic-at=500`, `jservo-plant-panic-at=300`) makes that process's loop panic at its
/// N-th step. Read once at start; unset, it costs one comparison per step.
pub fn injected_panic_at(process: &str) -> Option<u64> {
    let spec = std::env::var("JSERVO_FAULT").ok()?;
    let n = spec.strip_prefix(process)?.strip_prefix("-panic-at=")?;
    n.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_validated_and_scoped_by_robot() {
        let n = Names::new("youbot-2").unwrap();
        assert_eq!(n.command(), "jservo/youbot-2/command");
        assert_eq!(n.measurement(), "jservo/youbot-2/measurement");
        assert_eq!(n.node("jservod"), "jservod-youbot-2");
        for bad in ["", "a/b", "x y", "ü", &"r".repeat(33)] {
            assert!(Names::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn messages_have_a_stable_layout() {
        assert_eq!(std::mem::size_of::<Command>(), 8 * 4 + 8 + 8 * MAX_JOINTS);
        assert_eq!(
            std::mem::size_of::<Measurement>(),
            8 * 5 + 8 * 3 + 8 * 4 + 8 * 2 + 16 * MAX_JOINTS + 8 + 8 * 3 + ROBOT_FAULT_LEN
        );
        let name = robot_fault_name("reflex: é");
        assert_eq!(robot_fault_text(&name), "reflex: é");
        // Cut on a character boundary, never inside one.
        let long = "é".repeat(60);
        assert_eq!(robot_fault_text(&robot_fault_name(&long)), "é".repeat(48));
        let mut m = Measurement::NONE;
        assert!(m.reading::<8>().is_finite());
        m.tip[0] = f64::NAN;
        assert!(
            m.reading::<8>().is_finite(),
            "no frame yet: its tip is not looked at"
        );
        m.tip_seq = 1;
        assert!(!m.reading::<8>().is_finite());
        m.tip[0] = 0.0;
        m.q[3] = f64::NAN;
        m.flags = flags::WATCHDOG;
        assert!(!m.reading::<8>().is_finite() && m.reading::<8>().watchdog);
        // A 3-joint loop reads only the first three slots.
        assert!(m.reading::<3>().is_finite());
        let mut c = Command::new(3, 0, 1, Mode::Run, [1.0; 6]);
        assert_eq!(c.joints, 6);
        assert_eq!(c.omega, [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(c.rates::<6>(), [1.0; 6]);
        assert_eq!(c.mode(), Ok(Mode::Run));
        c.mode = 7;
        assert!(c.mode().is_err());
    }

    #[test]
    fn the_clock_moves_forward() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(b >= a && a > 0);
    }
}
