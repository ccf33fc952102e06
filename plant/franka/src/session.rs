//! The TCP command session with the robot: connect with the version check, set collision
//! behaviour, start and stop a joint-velocity motion, recover from errors. Blocking calls with
//! timeouts, for the adapter's setup and its non-real-time thread; the 1 kHz UDP exchange is
//! not here.

use std::fmt;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use crate::wire::{self, Command, Header, Reply, Request, Status, WireError, HEADER_LEN};

/// Why a session call failed.
#[derive(Debug)]
pub enum SessionError {
    /// The socket failed.
    Io(io::Error),
    /// The robot sent bytes that are not the protocol.
    Wire(WireError),
    /// The robot's server speaks another version of the protocol.
    Version {
        /// The version it said it speaks.
        server: u16,
    },
    /// The robot refused or aborted a command.
    Refused(Status),
    /// No reply within the timeout.
    Timeout(Command),
    /// The robot closed the connection.
    Closed,
}

impl fmt::Display for SessionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SessionError::Io(e) => write!(f, "the robot's command connection failed: {e}"),
            SessionError::Wire(e) => write!(f, "the robot sent {e}"),
            SessionError::Version { server } => write!(
                f,
                "the robot's server speaks FCI version {server}; jservo-plant franka speaks \
                 version {} only (the FR3 with system image 5.7 or later, libfranka 0.18+). \
                 A Franka Emika Robot (Panda, version 5) or an older FR3 image is not supported",
                wire::VERSION
            ),
            SessionError::Refused(s) => write!(f, "the robot answered {s}"),
            SessionError::Timeout(c) => write!(f, "no reply to {} in time", c.name()),
            SessionError::Closed => write!(f, "the robot closed the command connection"),
        }
    }
}

impl std::error::Error for SessionError {}

impl From<io::Error> for SessionError {
    fn from(e: io::Error) -> Self {
        SessionError::Io(e)
    }
}

impl From<WireError> for SessionError {
    fn from(e: WireError) -> Self {
        SessionError::Wire(e)
    }
}

/// An open command session.
#[derive(Debug)]
pub struct Session {
    tcp: TcpStream,
    next_id: u32,
    timeout: Duration,
    /// The running motion's `Move` request id.
    motion: Option<u32>,
    /// The final reply to the running motion's `Move`, when it came while waiting for another.
    motion_end: Option<Status>,
}

impl Session {
    /// Connects to the robot at `addr`, asks for its state on `udp_port` and checks that it
    /// speaks this version; every call after waits at most `timeout` for its reply.
    pub fn connect(
        addr: SocketAddr,
        udp_port: u16,
        timeout: Duration,
    ) -> Result<Session, SessionError> {
        let tcp = TcpStream::connect_timeout(&addr, timeout)?;
        tcp.set_nodelay(true)?;
        let mut s = Session {
            tcp,
            next_id: 0,
            timeout,
            motion: None,
            motion_end: None,
        };
        let id = s.send(|id| wire::connect(id, udp_port))?;
        let reply = s.wait(id, Command::Connect)?;
        let server = reply.version.unwrap_or(0);
        if server != wire::VERSION || reply.status.code == 1 {
            return Err(SessionError::Version { server });
        }
        if !reply.status.is_success() {
            return Err(SessionError::Refused(reply.status));
        }
        Ok(s)
    }

    /// Sets the contact and collision thresholds.
    pub fn set_collision_behavior(
        &mut self,
        t: &wire::CollisionThresholds,
    ) -> Result<(), SessionError> {
        self.call(
            |id| wire::set_collision_behavior(id, t),
            Command::SetCollisionBehavior,
        )
    }

    /// Sets the joint impedance controller's stiffness, N m/rad.
    pub fn set_joint_impedance(&mut self, k: &[f64; wire::JOINTS]) -> Result<(), SessionError> {
        self.call(
            |id| wire::set_joint_impedance(id, k),
            Command::SetJointImpedance,
        )
    }

    /// Clears a reflex or an error (the robot goes back to idle).
    pub fn recover(&mut self) -> Result<(), SessionError> {
        self.call(
            wire::automatic_error_recovery,
            Command::AutomaticErrorRecovery,
        )
    }

    /// Starts a joint-velocity motion; from the robot's "motion started" on, it expects a
    /// velocity command for every state it sends.
    pub fn start_velocity_motion(&mut self) -> Result<(), SessionError> {
        let id = self.send(wire::move_joint_velocity)?;
        let reply = self.wait(id, Command::Move)?;
        if !reply.status.is_motion_started() {
            return Err(SessionError::Refused(reply.status));
        }
        self.motion = Some(id);
        self.motion_end = None;
        Ok(())
    }

    /// How the running motion ended, if the robot has said so (a reflex, or the end the
    /// adapter asked for), without waiting.
    pub fn motion_ended(&mut self) -> Result<Option<Status>, SessionError> {
        if let Some(s) = self.motion_end.take() {
            self.motion = None;
            return Ok(Some(s));
        }
        let Some(id) = self.motion else {
            return Ok(None);
        };
        self.tcp.set_nonblocking(true)?;
        let got = self.read_reply(Instant::now());
        self.tcp.set_nonblocking(false)?;
        match got {
            Ok(r) if r.id == id => {
                self.motion = None;
                Ok(Some(r.status))
            }
            Ok(_) => Ok(None),
            Err(SessionError::Io(e)) if e.kind() == io::ErrorKind::WouldBlock => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Whether a motion runs (as far as the robot's replies tell).
    pub fn in_motion(&self) -> bool {
        self.motion.is_some()
    }

    /// Ends the running motion at once (the robot then holds; a motion ended by the
    /// adapter's own last command needs no stop).
    pub fn stop_motion(&mut self) -> Result<(), SessionError> {
        self.call(wire::stop_move, Command::StopMove)?;
        self.motion = None;
        Ok(())
    }

    fn call(
        &mut self,
        build: impl FnOnce(u32) -> Request,
        command: Command,
    ) -> Result<(), SessionError> {
        let id = self.send(build)?;
        let reply = self.wait(id, command)?;
        if reply.status.is_success() {
            Ok(())
        } else {
            Err(SessionError::Refused(reply.status))
        }
    }

    fn send(&mut self, build: impl FnOnce(u32) -> Request) -> Result<u32, SessionError> {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        self.tcp.write_all(build(id).bytes())?;
        Ok(id)
    }

    /// The reply to request `id`; a final reply to the running motion that comes first is
    /// kept for [`Session::motion_ended`], any other reply is a protocol error.
    fn wait(&mut self, id: u32, command: Command) -> Result<Reply, SessionError> {
        let deadline = Instant::now() + self.timeout;
        loop {
            let r = match self.read_reply(deadline) {
                Err(SessionError::Io(e))
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    return Err(SessionError::Timeout(command));
                }
                other => other?,
            };
            if r.id == id {
                return Ok(r);
            }
            if Some(r.id) == self.motion {
                self.motion_end = Some(r.status);
            }
        }
    }

    fn read_reply(&mut self, deadline: Instant) -> Result<Reply, SessionError> {
        let mut head = [0u8; HEADER_LEN];
        self.read_exact(&mut head, deadline)?;
        let header = Header::decode(&head);
        let mut payload = [0u8; wire::MAX_REPLY_PAYLOAD];
        let n = header.payload_len()?;
        self.read_exact(&mut payload[..n], deadline)?;
        Ok(wire::decode_reply(&header, &payload[..n])?)
    }

    fn read_exact(&mut self, buf: &mut [u8], deadline: Instant) -> Result<(), SessionError> {
        let mut got = 0;
        while got < buf.len() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() && got > 0 {
                return Err(io::Error::from(io::ErrorKind::TimedOut).into());
            }
            // A message begun is read to its end (within the deadline) even when polling.
            if got > 0 {
                self.tcp.set_nonblocking(false)?;
            }
            self.tcp
                .set_read_timeout(Some(left.max(Duration::from_millis(1))))?;
            match self.tcp.read(&mut buf[got..]) {
                Ok(0) => return Err(SessionError::Closed),
                Ok(n) => got += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }
}
