//! Operators in a group: other users reach a robot through the daemon's operators' socket,
//! never through its shared memory.
//!
//! The shared-memory domain stays the owner's alone (`domain.rs`): iceoryx2 needs every
//! participant to write into its segments (a reader registers itself there), so sharing the
//! domain with a group would let every member corrupt it. Instead `jservod --group NAME` opens
//! a Unix stream socket, `/tmp/jservo-ops-<uid>/<tag>/control.sock` (the tag as in
//! `domain.rs`): the robot's directory has group NAME and mode `0750`, the socket `0660`, so
//! the kernel lets only the owner, root and members of NAME connect. (Their parent, shared by
//! the user's robots, is `0711`: each robot may have another group, and none may list it.) The daemon checks each peer again (`SO_PEERCRED`, the
//! peer's groups from `/proc`) and answers one request per connection:
//!
//! - status, for every member;
//! - control requests, only with `--group-may-command`, and never those that make the daemon
//!   write a file (`record`, `stats --hgrm-dir`): the daemon would write it with the owner's
//!   rights wherever the member names.
//!
//! The socket has a thread of its own, `jservo-ops` ([`OperatorsSocket::start`]), that never
//! waits on a peer: it holds at most [`MAX_PEERS`] connections, [`MAX_PER_USER`] per user,
//! hangs up on one that has not sent its whole request and got its answer within
//! [`REQUEST_TIMEOUT`], and hands whole requests to the control server, which answers them
//! between the owner's own (iceoryx2) requests. So no member, however many connections they
//! open, delays the owner's `jservo stop`.
//!
//! A member's client finds the socket with `JSERVO_OWNER=<user or uid>` (the daemon's user).
//! Frames: one byte (0 = status, 1 = control request) and, for a request, the
//! [`ControlRequest`]'s bytes; the answer is the [`Status`] or [`ControlResponse`] bytes.

use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use crate::control::{ControlRequest, ControlResponse, Status};
use crate::domain::{self, DomainError};
use crate::listen::{
    fds_left, out_of_descriptors, unix_peer_cred, Admission, ListenerStats, PeerKey, Refusal,
    Spare, Ticket,
};
use crate::pod::{bytes_of, from_bytes};

/// Environment variable naming the user whose robot a client addresses (a name or a uid).
pub const OWNER_ENV: &str = "JSERVO_OWNER";

/// How long a client waits for the daemon's answer.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

/// Frame kinds.
const OP_STATUS: u8 = 0;
const OP_REQUEST: u8 = 1;

/// The names the operators' directory of user `owner` may have: `/tmp/jservo-ops-<uid>`, and
/// if another user holds that, `.1` … `.8` (a squatted name is moved past, never used).
fn ops_dirs(owner: u32) -> impl Iterator<Item = PathBuf> {
    (0..=8).map(move |i| {
        PathBuf::from(if i == 0 {
            format!("/tmp/jservo-ops-{owner}")
        } else {
            format!("/tmp/jservo-ops-{owner}.{i}")
        })
    })
}

/// Whether `dir` is a real directory owned by `owner`.
fn owned_by(dir: &Path, owner: u32) -> bool {
    std::fs::symlink_metadata(dir).is_ok_and(|m| m.is_dir() && m.uid() == owner)
}

/// The operators' socket of `robot` (in the `JSERVO_DOMAIN` of this process) of user `owner`,
/// as a client finds it: in the first of the owner's operators' directories that is really
/// the owner's (the first name if there is none yet).
pub fn socket_path(owner: u32, robot: &str) -> Result<PathBuf, DomainError> {
    let dir = ops_dirs(owner)
        .find(|d| owned_by(d, owner))
        .unwrap_or_else(|| PathBuf::from(format!("/tmp/jservo-ops-{owner}")));
    Ok(dir.join(domain::tag_of(robot)?).join("control.sock"))
}

/// The operators' directory this user's daemon uses: the first name that is free or already
/// this user's (made private here; `shared_dir` opens it to pass-through).
fn own_ops_dir() -> Result<PathBuf, DomainError> {
    let mut squatted = Vec::new();
    for d in ops_dirs(domain::uid()) {
        match domain::private_dir(&d) {
            Ok(()) => return Ok(d),
            Err(e) => squatted.push(e.0),
        }
    }
    Err(DomainError(format!(
        "no directory for the operators' socket: {} (have root remove them)",
        squatted.join("; ")
    )))
}

/// The uid named by `JSERVO_OWNER`, if it is set and names another user than this one.
pub fn owner() -> Result<Option<u32>, String> {
    let Some(v) = std::env::var_os(OWNER_ENV) else {
        return Ok(None);
    };
    let v = v.to_string_lossy();
    if v.is_empty() {
        return Ok(None);
    }
    let uid = match v.parse::<u32>() {
        Ok(uid) => uid,
        Err(_) => user_id(&v).ok_or_else(|| format!("{OWNER_ENV}={v}: no such user"))?,
    };
    Ok((uid != domain::uid()).then_some(uid))
}

/// Whether the environment variables every jservo program reads are valid (`JSERVO_DOMAIN`,
/// `JSERVO_OWNER`): each program checks this first and exits with the usage code if not.
pub fn check_environment() -> Result<(), String> {
    domain::domain_name().map_err(|e| e.0)?;
    owner()?;
    Ok(())
}

fn c_name(name: &str) -> Option<std::ffi::CString> {
    std::ffi::CString::new(name).ok()
}

/// The uid of user `name` (from the system's user database).
fn user_id(name: &str) -> Option<u32> {
    let c = c_name(name)?;
    let mut buf = vec![0 as libc::c_char; 16_384];
    // SAFETY: a zeroed passwd is valid as an out-parameter; buf outlives the call.
    let mut pw: libc::passwd = unsafe { std::mem::zeroed() };
    let mut out = std::ptr::null_mut();
    let rc =
        unsafe { libc::getpwnam_r(c.as_ptr(), &mut pw, buf.as_mut_ptr(), buf.len(), &mut out) };
    (rc == 0 && !out.is_null()).then_some(pw.pw_uid)
}

/// The gid of group `name` (from the system's group database).
pub fn group_id(name: &str) -> Option<u32> {
    let c = c_name(name)?;
    let mut buf = vec![0 as libc::c_char; 65_536];
    // SAFETY: as in user_id.
    let mut gr: libc::group = unsafe { std::mem::zeroed() };
    let mut out = std::ptr::null_mut();
    let rc =
        unsafe { libc::getgrnam_r(c.as_ptr(), &mut gr, buf.as_mut_ptr(), buf.len(), &mut out) };
    (rc == 0 && !out.is_null()).then_some(gr.gr_gid)
}

/// Who is at the other end of a connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Peer {
    /// The daemon's own user, or root.
    Owner,
    /// A member of the operators' group.
    Member,
}

/// Who the process with credentials `cred` is to the daemon: the owner (its user, or root), a
/// member of group `gid` (its process's groups, read from `/proc` while it is connected), or
/// `None` for anyone else.
fn peer_of(cred: libc::ucred, gid: u32) -> Option<Peer> {
    if cred.uid == domain::uid() || cred.uid == 0 {
        return Some(Peer::Owner);
    }
    if cred.gid == gid {
        return Some(Peer::Member);
    }
    let status = std::fs::read_to_string(format!("/proc/{}/status", cred.pid)).ok()?;
    let groups = status.lines().find_map(|l| l.strip_prefix("Groups:"))?;
    groups
        .split_whitespace()
        .any(|g| g.parse() == Ok(gid))
        .then_some(Peer::Member)
}

/// The daemon's end: the listening socket and who may do what.
pub struct OperatorsSocket {
    listener: UnixListener,
    path: PathBuf,
    gid: u32,
    /// Whether members may send control requests (else: status only).
    pub may_command: bool,
}

/// A request from a peer, as the daemon gets it. (Moved once per request, on the stack: boxing
/// the large variant would only add an allocation.)
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum Asked {
    /// The status.
    Status,
    /// A control request.
    Request(ControlRequest),
}

/// What the daemon answers.
#[allow(clippy::large_enum_variant)]
pub enum Answer {
    /// The status now.
    Status(Status),
    /// The response to a control request.
    Response(ControlResponse),
}

/// One peer's whole request, waiting for the daemon's answer: the socket's thread reads it,
/// the control server answers it with [`Pending::answer`] when it gets to it, and the socket's
/// thread writes the answer. A request never answered is hung up on at its deadline.
pub struct Pending {
    /// Who asks.
    pub peer: Peer,
    /// What.
    pub asked: Asked,
    token: u64,
    reply: mpsc::Sender<(u64, Answer)>,
}

impl Pending {
    /// Sends the answer back to the socket's thread (which writes it to the peer, or drops it
    /// if the peer has gone or its deadline passed).
    pub fn answer(self, a: Answer) {
        let _ = self.reply.send((self.token, a));
    }
}

/// Connections the operators' socket holds at once, in all and per user.
pub const MAX_PEERS: usize = 32;
/// Connections one user may hold at once.
pub const MAX_PER_USER: usize = 4;
/// How long a peer has to send its whole request, and the daemon to answer it, before it is
/// hung up on.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(2);

enum Phase {
    Reading,
    Waiting,
    Writing(Vec<u8>, usize),
}

struct Conn {
    stream: UnixStream,
    peer: Peer,
    _ticket: Ticket,
    token: u64,
    buf: Vec<u8>,
    deadline: Instant,
    phase: Phase,
}

/// The frame's whole length once its first byte is known (None: not a frame).
fn frame_len(op: u8) -> Option<usize> {
    match op {
        OP_STATUS => Some(1),
        OP_REQUEST => Some(1 + std::mem::size_of::<ControlRequest>()),
        _ => None,
    }
}

fn parse_frame(b: &[u8]) -> Option<Asked> {
    match *b.first()? {
        OP_STATUS if b.len() == 1 => Some(Asked::Status),
        OP_REQUEST => from_bytes(&b[1..]).map(Asked::Request),
        _ => None,
    }
}

impl OperatorsSocket {
    /// Creates the socket of `robot` for group `group` (its directory made or checked: a real
    /// directory of this user's, mode 0750, group `group`).
    pub fn bind(robot: &str, group: &str, may_command: bool) -> Result<Self, DomainError> {
        let err = |m: String| DomainError(m);
        let gid = group_id(group).ok_or_else(|| err(format!("--group {group}: no such group")))?;
        let dir = own_ops_dir()?.join(domain::tag_of(robot)?);
        let path = dir.join("control.sock");
        shared_dir(&dir, gid)?;
        match std::fs::symlink_metadata(&path) {
            Ok(m) if m.file_type().is_symlink() || m.uid() != domain::uid() => {
                return Err(err(format!(
                    "{} is not this user's socket: remove it and start again",
                    path.display()
                )))
            }
            // A socket left by a daemon that died (a live one keeps the robot's shared
            // memory: a second daemon is refused before it gets here).
            Ok(_) => std::fs::remove_file(&path)
                .map_err(|e| err(format!("cannot remove {}: {e}", path.display())))?,
            Err(_) => {}
        }
        let listener = UnixListener::bind(&path)
            .map_err(|e| err(format!("cannot create {}: {e}", path.display())))?;
        std::os::unix::fs::chown(&path, None, Some(gid)).map_err(|e| {
            err(format!(
                "cannot give {} to group {group}: {e}",
                path.display()
            ))
        })?;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o660))
            .map_err(|e| err(format!("cannot set the mode of {}: {e}", path.display())))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| err(format!("{}: {e}", path.display())))?;
        Ok(OperatorsSocket {
            listener,
            path,
            gid,
            may_command,
        })
    }

    /// Where it listens.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Serves the socket on its own thread `jservo-ops` until `stop` is set: every peer's
    /// whole request goes to the returned receiver as a [`Pending`] for the control server to
    /// answer. Nothing a peer does (connecting and staying silent, sending garbage, not
    /// reading its answer, connecting thousands of times) makes the control server wait: the
    /// thread holds at most [`MAX_PEERS`] connections, [`MAX_PER_USER`] per user, gives each
    /// [`REQUEST_TIMEOUT`], never blocks on one, and counts all of it in `stats`.
    pub fn start(
        self,
        stats: Arc<ListenerStats>,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<(std::thread::JoinHandle<()>, mpsc::Receiver<Pending>)> {
        let (tx, rx) = mpsc::sync_channel(MAX_PEERS);
        let admission = Admission::new(MAX_PEERS, MAX_PER_USER, stats);
        let handle = std::thread::Builder::new()
            .name("jservo-ops".into())
            .spawn(move || self.serve(&admission, &tx, &stop))?;
        Ok((handle, rx))
    }

    fn serve(&self, admission: &Admission, asks: &mpsc::SyncSender<Pending>, stop: &AtomicBool) {
        let stats = Arc::clone(admission.stats());
        let (reply_tx, replies) = mpsc::channel::<(u64, Answer)>();
        let mut conns: Vec<Conn> = Vec::new();
        let mut spare = Spare::new();
        let mut next_token = 0u64;
        let mut warned = Warned::default();
        let mut fds: Vec<libc::pollfd> = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            fds.clear();
            fds.push(libc::pollfd {
                fd: self.listener.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            });
            for c in &conns {
                let events = match c.phase {
                    Phase::Reading => libc::POLLIN,
                    Phase::Waiting => 0,
                    Phase::Writing(..) => libc::POLLOUT,
                };
                fds.push(libc::pollfd {
                    fd: c.stream.as_raw_fd(),
                    events,
                    revents: 0,
                });
            }
            // Short, so that answers from the control server go out at once.
            // SAFETY: fds is a valid array of pollfd of the length given.
            unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, 2) };
            let now = Instant::now();
            // Answers the control server gave.
            while let Ok((token, answer)) = replies.try_recv() {
                if let Some(c) = conns.iter_mut().find(|c| c.token == token) {
                    let bytes = match &answer {
                        Answer::Status(s) => bytes_of(s).to_vec(),
                        Answer::Response(r) => bytes_of(r).to_vec(),
                    };
                    c.phase = Phase::Writing(bytes, 0);
                }
            }
            // Each connection, as far as it can go without waiting.
            conns.retain_mut(|c| {
                if now >= c.deadline {
                    stats.timed_out();
                    return false;
                }
                match &mut c.phase {
                    Phase::Reading => {
                        let need = c.buf.first().and_then(|op| frame_len(*op)).unwrap_or(1);
                        let mut chunk = [0u8; 512];
                        let want = (need - c.buf.len()).min(chunk.len());
                        match c.stream.read(&mut chunk[..want]) {
                            Ok(0) => return false,
                            Ok(n) => c.buf.extend_from_slice(&chunk[..n]),
                            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return true,
                            Err(_) => return false,
                        }
                        let Some(len) = frame_len(c.buf[0]) else {
                            return false;
                        };
                        if c.buf.len() < len {
                            return true;
                        }
                        let Some(asked) = parse_frame(&c.buf) else {
                            return false;
                        };
                        let p = Pending {
                            peer: c.peer,
                            asked,
                            token: c.token,
                            reply: reply_tx.clone(),
                        };
                        // The server takes at most MAX_PEERS requests waiting: more cannot be,
                        // as each connection asks once.
                        if asks.try_send(p).is_err() {
                            return false;
                        }
                        c.phase = Phase::Waiting;
                        true
                    }
                    Phase::Waiting => true,
                    Phase::Writing(bytes, done) => match c.stream.write(&bytes[*done..]) {
                        Ok(n) => {
                            *done += n;
                            *done < bytes.len()
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => true,
                        Err(_) => false,
                    },
                }
            });
            // New connections.
            loop {
                match self.listener.accept() {
                    Ok((stream, _)) => {
                        let Some(cred) = unix_peer_cred(stream.as_raw_fd()) else {
                            continue;
                        };
                        let Some(who) = peer_of(cred, self.gid) else {
                            // Neither the owner nor a member: hung up on, unanswered.
                            continue;
                        };
                        let ticket = match admission.admit(PeerKey::Uid(cred.uid), fds_left()) {
                            Ok(t) => t,
                            Err(why) => {
                                warned.refused(&self.path, why, cred.uid);
                                continue;
                            }
                        };
                        if stream.set_nonblocking(true).is_err() {
                            continue;
                        }
                        next_token += 1;
                        conns.push(Conn {
                            stream,
                            peer: who,
                            _ticket: ticket,
                            token: next_token,
                            buf: Vec::with_capacity(1 + std::mem::size_of::<ControlRequest>()),
                            deadline: now + REQUEST_TIMEOUT,
                            phase: Phase::Reading,
                        });
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) if out_of_descriptors(&e) => {
                        stats.failed();
                        warned.failed(&self.path, &e);
                        spare.shed(self.listener.as_raw_fd());
                        break;
                    }
                    Err(e) => {
                        stats.failed();
                        warned.failed(&self.path, &e);
                        break;
                    }
                }
            }
        }
    }
}

/// Says what a listener refused or what failed, at most once per [`WARN_EVERY`] per kind, with
/// the number since the last line (a flood writes a few lines, not one per connection).
#[derive(Default)]
struct Warned {
    refused_at: Option<Instant>,
    refused_since: u64,
    failed_at: Option<Instant>,
    failed_since: u64,
}

/// The shortest time between two warnings of one kind.
const WARN_EVERY: Duration = Duration::from_secs(10);

fn due(at: &mut Option<Instant>, since: &mut u64) -> Option<u64> {
    *since += 1;
    let now = Instant::now();
    if at.is_some_and(|t| now.duration_since(t) < WARN_EVERY) {
        return None;
    }
    *at = Some(now);
    Some(std::mem::take(since))
}

impl Warned {
    fn refused(&mut self, path: &Path, why: Refusal, uid: u32) {
        if let Some(n) = due(&mut self.refused_at, &mut self.refused_since) {
            eprintln!(
                "jservod: operators' socket {}: refused a connection of uid {uid}: {why} \
                 ({MAX_PEERS} in all, {MAX_PER_USER} per user; {n} refused since the last \
                 such line)",
                path.display()
            );
        }
    }

    fn failed(&mut self, path: &Path, e: &std::io::Error) {
        if let Some(n) = due(&mut self.failed_at, &mut self.failed_since) {
            eprintln!(
                "jservod: operators' socket {}: accept failed: {e} ({n} failures since the \
                 last such line); it goes on serving",
                path.display()
            );
        }
    }
}

impl Drop for OperatorsSocket {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Makes the robot's socket directory `dir` and its parent (if missing) and checks them as the
/// private directories are checked (real directories of this user's, not symlinks); then the
/// parent may be passed through by anyone (`0711`: not listed) and `dir` is opened to group
/// `gid` (`0750`).
fn shared_dir(dir: &Path, gid: u32) -> Result<(), DomainError> {
    let err = |m: String| DomainError(m);
    let parent = dir
        .parent()
        .expect("the robot's directory is in the user's");
    domain::private_dir(parent)?;
    std::fs::set_permissions(parent, std::fs::Permissions::from_mode(0o711))
        .map_err(|e| err(format!("cannot set the mode of {}: {e}", parent.display())))?;
    domain::private_dir(dir)?;
    std::os::unix::fs::chown(dir, None, Some(gid))
        .map_err(|e| err(format!("cannot give {} to the group: {e}", dir.display())))?;
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o750))
        .map_err(|e| err(format!("cannot set the mode of {}: {e}", dir.display())))
}

/// Why a member's client got no answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OpsError {
    /// No daemon of the robot serves operators (none runs, or it runs without `--group`).
    NoDaemon(String),
    /// Refused or broken: not a member, the daemon hung up, a short answer.
    Failed(String),
}

impl std::fmt::Display for OpsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OpsError::NoDaemon(m) | OpsError::Failed(m) => f.write_str(m),
        }
    }
}

/// A member's (or the owner's) client: one request per connection.
pub struct OperatorsClient {
    path: PathBuf,
    robot: String,
    owner: u32,
}

impl OperatorsClient {
    /// The client of `owner`'s robot `robot`.
    pub fn new(owner: u32, robot: &str) -> Result<Self, DomainError> {
        Ok(OperatorsClient {
            path: socket_path(owner, robot)?,
            robot: robot.to_owned(),
            owner,
        })
    }

    fn ask(&self, frame: &[u8], answer_len: usize) -> Result<Vec<u8>, OpsError> {
        let at = |why: String| {
            format!(
                "robot `{}` of uid {}: {why} ({})",
                self.robot,
                self.owner,
                self.path.display()
            )
        };
        let mut s = UnixStream::connect(&self.path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound | std::io::ErrorKind::ConnectionRefused => {
                OpsError::NoDaemon(at(
                    "no daemon of this robot serves its operators (is it running, with \
                     --group?)"
                        .into(),
                ))
            }
            std::io::ErrorKind::PermissionDenied => OpsError::Failed(at(format!(
                "permission denied: only members of the daemon's --group may connect (`id` \
                 lists your groups; uid {} owns the robot)",
                self.owner
            ))),
            _ => OpsError::Failed(at(e.to_string())),
        })?;
        s.set_read_timeout(Some(ANSWER_TIMEOUT))
            .and_then(|()| s.set_write_timeout(Some(ANSWER_TIMEOUT)))
            .and_then(|()| s.write_all(frame))
            .map_err(|e| OpsError::Failed(at(format!("cannot send: {e}"))))?;
        let mut b = vec![0u8; answer_len];
        s.read_exact(&mut b).map_err(|e| {
            OpsError::Failed(at(format!(
                "the daemon hung up without an answer ({e}): it does not count this user \
                 among its operators"
            )))
        })?;
        Ok(b)
    }

    /// The daemon's status now.
    pub fn status(&self) -> Result<Status, OpsError> {
        let b = self.ask(&[OP_STATUS], std::mem::size_of::<Status>())?;
        from_bytes(&b).ok_or_else(|| OpsError::Failed("a short status".into()))
    }

    /// Sends a control request and returns the daemon's response.
    pub fn request(&self, req: &ControlRequest) -> Result<ControlResponse, OpsError> {
        let mut frame = vec![OP_REQUEST];
        frame.extend_from_slice(bytes_of(req));
        let b = self.ask(&frame, std::mem::size_of::<ControlResponse>())?;
        from_bytes(&b).ok_or_else(|| OpsError::Failed("a short response".into()))
    }
}
