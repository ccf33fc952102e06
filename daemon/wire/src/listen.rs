//! Bounded listeners: what every socket a daemon listens on (the Foxglove live view's TCP port,
//! the operators' Unix socket) needs so that no peer, hostile or merely many, can take away the
//! descriptors, threads or time the control path needs.
//!
//! - [`Admission`]: a cap on connections in all and per peer: per uid where the kernel tells it
//!   (`SO_PEERCRED` on a Unix socket; for TCP from this host, the peer socket's owner through
//!   `sock_diag`, [`tcp_peer_uid`]), else per address. A connection over a cap is closed at once
//!   and counted; it never waits in the daemon.
//! - A **descriptor reserve**: a connection is refused while the process has fewer than
//!   [`FD_RESERVE`] descriptors left under its limit ([`fds_left`]), so iceoryx2 can always
//!   open what a client's request needs.
//! - [`Spare`]: one descriptor held back, so that `accept` failing with `EMFILE` (the kernel
//!   has a connection we cannot take) can still take it and close it, instead of the listener
//!   spinning or dying.
//! - [`ListenerStats`]: the counters each listener keeps (open, accepted, refused, timed out,
//!   failed), copied into the status every step; [`ListenerCounts`] is their wire form.
//!
//! Who may do what through each listener, and these bounds, are in `docs/security.md`.

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr, TcpStream};
use std::os::fd::{AsRawFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use iceoryx2::prelude::ZeroCopySend;

/// Descriptors a listener always leaves free for the control path.
pub const FD_RESERVE: u64 = 128;

/// Who a peer is, for the per-peer cap.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PeerKey {
    /// A local user (the kernel said so).
    Uid(u32),
    /// A peer the kernel cannot name a user for (another host): its address.
    Addr(IpAddr),
}

impl std::fmt::Display for PeerKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PeerKey::Uid(u) => write!(f, "uid {u}"),
            PeerKey::Addr(a) => write!(f, "{a}"),
        }
    }
}

/// Why a connection was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The listener holds its most connections already.
    Full,
    /// This peer holds its most connections already.
    PeerFull,
    /// The process is near its descriptor limit.
    NoDescriptors,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Refusal::Full => "the listener is full",
            Refusal::PeerFull => "this peer holds its most connections",
            Refusal::NoDescriptors => "the daemon keeps its last descriptors for the control path",
        })
    }
}

#[derive(Debug, Default)]
struct Held {
    total: usize,
    per_peer: HashMap<PeerKey, usize>,
}

/// The caps of one listener, shared by the thread that accepts and the connections it holds
/// (each holds a [`Ticket`] that gives its place back when dropped).
#[derive(Debug, Clone)]
pub struct Admission {
    max_total: usize,
    max_per_peer: usize,
    held: Arc<Mutex<Held>>,
    stats: Arc<ListenerStats>,
}

/// A place taken in an [`Admission`]; dropping it gives it back.
#[derive(Debug)]
pub struct Ticket {
    peer: PeerKey,
    held: Arc<Mutex<Held>>,
    stats: Arc<ListenerStats>,
}

impl Drop for Ticket {
    fn drop(&mut self) {
        let mut h = self.held.lock().unwrap_or_else(|p| p.into_inner());
        h.total = h.total.saturating_sub(1);
        if let Some(n) = h.per_peer.get_mut(&self.peer) {
            *n -= 1;
            if *n == 0 {
                h.per_peer.remove(&self.peer);
            }
        }
        self.stats.open.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Ticket {
    /// The peer it was given to.
    pub fn peer(&self) -> PeerKey {
        self.peer
    }
}

impl Admission {
    /// At most `max_total` connections, `max_per_peer` of them from one peer; counted in
    /// `stats`.
    pub fn new(max_total: usize, max_per_peer: usize, stats: Arc<ListenerStats>) -> Admission {
        stats.cap.store(max_total as u64, Ordering::Relaxed);
        stats
            .cap_per_peer
            .store(max_per_peer as u64, Ordering::Relaxed);
        Admission {
            max_total,
            max_per_peer,
            held: Arc::default(),
            stats,
        }
    }

    /// A place for a connection of `peer`, or why not (counted as refused). `fds_left` is what
    /// [`fds_left`] says now (None: unknown, not checked).
    pub fn admit(&self, peer: PeerKey, fds_left: Option<u64>) -> Result<Ticket, Refusal> {
        let refused = |r| {
            self.stats.refused.fetch_add(1, Ordering::Relaxed);
            Err(r)
        };
        if fds_left.is_some_and(|n| n < FD_RESERVE) {
            return refused(Refusal::NoDescriptors);
        }
        let mut h = self.held.lock().unwrap_or_else(|p| p.into_inner());
        if h.total >= self.max_total {
            return refused(Refusal::Full);
        }
        let n = h.per_peer.entry(peer).or_insert(0);
        if *n >= self.max_per_peer {
            return refused(Refusal::PeerFull);
        }
        *n += 1;
        h.total += 1;
        self.stats.accepted.fetch_add(1, Ordering::Relaxed);
        self.stats.open.fetch_add(1, Ordering::Relaxed);
        Ok(Ticket {
            peer,
            held: Arc::clone(&self.held),
            stats: Arc::clone(&self.stats),
        })
    }

    /// The counters.
    pub fn stats(&self) -> &Arc<ListenerStats> {
        &self.stats
    }

    /// The caps: in all, per peer.
    pub fn caps(&self) -> (usize, usize) {
        (self.max_total, self.max_per_peer)
    }
}

/// One listener's counters (relaxed atomics: read into the status every step).
#[derive(Debug, Default)]
pub struct ListenerStats {
    /// The cap in all (0: no such listener).
    pub cap: AtomicU64,
    /// The cap per peer.
    pub cap_per_peer: AtomicU64,
    /// Connections held now.
    pub open: AtomicU64,
    /// Connections taken.
    pub accepted: AtomicU64,
    /// Connections closed at once: a cap, or the descriptor reserve.
    pub refused: AtomicU64,
    /// Connections hung up on for a handshake, request or idle timeout, or a peer that did
    /// not read.
    pub timed_out: AtomicU64,
    /// Listener failures (`accept` errors such as `EMFILE`, a listener set up again).
    pub failed: AtomicU64,
}

impl ListenerStats {
    /// The counters now, in their wire form.
    pub fn counts(&self) -> ListenerCounts {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ListenerCounts {
            cap: l(&self.cap),
            cap_per_peer: l(&self.cap_per_peer),
            open: l(&self.open),
            accepted: l(&self.accepted),
            refused: l(&self.refused),
            timed_out: l(&self.timed_out),
            failed: l(&self.failed),
        }
    }

    /// Counts a timeout.
    pub fn timed_out(&self) {
        self.timed_out.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a failure.
    pub fn failed(&self) {
        self.failed.fetch_add(1, Ordering::Relaxed);
    }
}

/// A listener's counters as the status carries them (all zero: no such listener).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct ListenerCounts {
    /// The most connections in all (0: the daemon has no such listener).
    pub cap: u64,
    /// The most connections of one peer (a uid, or an address).
    pub cap_per_peer: u64,
    /// Connections held now.
    pub open: u64,
    /// Connections taken since the start.
    pub accepted: u64,
    /// Connections closed at once (a cap, or the descriptor reserve).
    pub refused: u64,
    /// Connections hung up on for a timeout.
    pub timed_out: u64,
    /// Listener failures (each logged; the listener carries on or is set up again).
    pub failed: u64,
}

impl ListenerCounts {
    /// No listener.
    pub const NONE: ListenerCounts = ListenerCounts {
        cap: 0,
        cap_per_peer: 0,
        open: 0,
        accepted: 0,
        refused: 0,
        timed_out: 0,
        failed: 0,
    };

    /// Whether the daemon has this listener.
    pub fn exists(&self) -> bool {
        self.cap > 0
    }
}

/// The listeners' counters the daemon publishes: the live view, the operators' socket.
#[derive(Debug, Default)]
pub struct Listeners {
    /// `--foxglove`'s.
    pub live: Arc<ListenerStats>,
    /// `--group`'s.
    pub operators: Arc<ListenerStats>,
}

/// How many more descriptors this process may open before its soft limit (None: unknown).
pub fn fds_left() -> Option<u64> {
    // SAFETY: getrlimit fills the struct.
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 {
        return None;
    }
    let open = std::fs::read_dir("/proc/self/fd").ok()?.count() as u64;
    Some(lim.rlim_cur.saturating_sub(open))
}

/// A descriptor held in reserve for `accept` failing with `EMFILE`/`ENFILE`.
#[derive(Debug)]
pub struct Spare(Option<OwnedFd>);

impl Spare {
    /// Takes the spare descriptor (`/dev/null`).
    pub fn new() -> Spare {
        Spare(Self::open())
    }

    fn open() -> Option<OwnedFd> {
        std::fs::File::open("/dev/null").ok().map(OwnedFd::from)
    }

    /// After `accept` on `listener` failed for want of descriptors: frees the spare, takes the
    /// waiting connection and closes it, and takes the spare again. True if one was shed.
    pub fn shed(&mut self, listener: RawFd) -> bool {
        self.0 = None;
        // SAFETY: accept4 with null address arguments; the descriptor it returns is ours to
        // close.
        let fd = unsafe {
            libc::accept4(
                listener,
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                libc::SOCK_CLOEXEC,
            )
        };
        if fd >= 0 {
            // SAFETY: fd was just returned by accept4 and is owned by nobody else.
            unsafe { libc::close(fd) };
        }
        self.0 = Self::open();
        fd >= 0
    }
}

impl Default for Spare {
    fn default() -> Self {
        Spare::new()
    }
}

/// Whether an I/O error is the process or system running out of descriptors.
pub fn out_of_descriptors(e: &std::io::Error) -> bool {
    matches!(e.raw_os_error(), Some(libc::EMFILE) | Some(libc::ENFILE))
}

/// Who is at the other end of `stream`, for the per-peer cap: the uid owning the peer socket
/// if it is on this host, else its address.
pub fn tcp_peer(stream: &TcpStream) -> Option<PeerKey> {
    let peer = stream.peer_addr().ok()?;
    let local = stream.local_addr().ok()?;
    Some(match tcp_peer_uid(peer, local) {
        Some(uid) => PeerKey::Uid(uid),
        None => PeerKey::Addr(unmapped(peer.ip())),
    })
}

fn unmapped(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V6(v6) => v6.to_ipv4_mapped().map_or(ip, IpAddr::V4),
        v4 => v4,
    }
}

// sock_diag (linux/inet_diag.h, linux/sock_diag.h): the layouts of the kernel's messages.
const SOCK_DIAG_BY_FAMILY: u16 = 20;
const INET_DIAG_NOCOOKIE: u32 = !0;

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct InetDiagSockId {
    sport: u16,
    dport: u16,
    src: [u32; 4],
    dst: [u32; 4],
    interface: u32,
    cookie: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct InetDiagReqV2 {
    family: u8,
    protocol: u8,
    ext: u8,
    pad: u8,
    states: u32,
    id: InetDiagSockId,
}

#[repr(C)]
#[derive(Clone, Copy)]
struct Request {
    header: libc::nlmsghdr,
    req: InetDiagReqV2,
}

#[repr(C)]
#[derive(Clone, Copy, Default)]
struct InetDiagMsg {
    family: u8,
    state: u8,
    timer: u8,
    retrans: u8,
    id: InetDiagSockId,
    expires: u32,
    rqueue: u32,
    wqueue: u32,
    uid: u32,
    inode: u32,
}

fn addr_words(ip: IpAddr) -> (u8, [u32; 4]) {
    match unmapped(ip) {
        IpAddr::V4(v4) => (
            libc::AF_INET as u8,
            [u32::from_ne_bytes(v4.octets()), 0, 0, 0],
        ),
        IpAddr::V6(v6) => {
            let o = v6.octets();
            let w = |i: usize| u32::from_ne_bytes([o[i], o[i + 1], o[i + 2], o[i + 3]]);
            (libc::AF_INET6 as u8, [w(0), w(4), w(8), w(12)])
        }
    }
}

/// The uid that owns the TCP socket at `peer` connected to `local`, if that socket is on this
/// host: one exact `sock_diag` query (no listing of every socket, so a flood of connections
/// costs each one the same). None for a peer on another host or when the kernel will not say.
pub fn tcp_peer_uid(peer: SocketAddr, local: SocketAddr) -> Option<u32> {
    let (family, src) = addr_words(peer.ip());
    let (local_family, dst) = addr_words(local.ip());
    if family != local_family {
        return None;
    }
    let req = Request {
        header: libc::nlmsghdr {
            nlmsg_len: std::mem::size_of::<Request>() as u32,
            nlmsg_type: SOCK_DIAG_BY_FAMILY,
            nlmsg_flags: libc::NLM_F_REQUEST as u16,
            nlmsg_seq: 1,
            nlmsg_pid: 0,
        },
        req: InetDiagReqV2 {
            family,
            protocol: libc::IPPROTO_TCP as u8,
            ext: 0,
            pad: 0,
            states: !0,
            id: InetDiagSockId {
                sport: peer.port().to_be(),
                dport: local.port().to_be(),
                src,
                dst,
                interface: 0,
                cookie: [INET_DIAG_NOCOOKIE; 2],
            },
        },
    };
    // SAFETY: a netlink socket; the descriptor is owned by `sock` from here on.
    let fd = unsafe {
        libc::socket(
            libc::AF_NETLINK,
            libc::SOCK_DGRAM | libc::SOCK_CLOEXEC,
            libc::NETLINK_SOCK_DIAG,
        )
    };
    if fd < 0 {
        return None;
    }
    // SAFETY: fd is a fresh descriptor nobody else owns.
    let sock = unsafe { <OwnedFd as std::os::fd::FromRawFd>::from_raw_fd(fd) };
    let timeout = libc::timeval {
        tv_sec: 0,
        tv_usec: 200_000,
    };
    // SAFETY: setsockopt reads a timeval; send writes from `req`, which lives across the call.
    let sent = unsafe {
        libc::setsockopt(
            sock.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVTIMEO,
            (&timeout as *const libc::timeval).cast(),
            std::mem::size_of::<libc::timeval>() as u32,
        );
        libc::send(
            sock.as_raw_fd(),
            (&req as *const Request).cast(),
            std::mem::size_of::<Request>(),
            0,
        )
    };
    if sent != std::mem::size_of::<Request>() as isize {
        return None;
    }
    let mut buf = [0u8; 1024];
    // SAFETY: recv writes at most buf.len() bytes into buf.
    let got = unsafe { libc::recv(sock.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len(), 0) };
    let header_len = std::mem::size_of::<libc::nlmsghdr>();
    if got < (header_len + std::mem::size_of::<InetDiagMsg>()) as isize {
        return None;
    }
    // SAFETY: the buffer holds at least a header and a message; read_unaligned copies them.
    let header: libc::nlmsghdr = unsafe { std::ptr::read_unaligned(buf.as_ptr().cast()) };
    if header.nlmsg_type != SOCK_DIAG_BY_FAMILY {
        return None;
    }
    let msg: InetDiagMsg = unsafe { std::ptr::read_unaligned(buf[header_len..].as_ptr().cast()) };
    (msg.id.sport == peer.port().to_be()).then_some(msg.uid)
}

/// The uid and pid of the process at the other end of a Unix socket (`SO_PEERCRED`).
pub fn unix_peer_cred(fd: RawFd) -> Option<libc::ucred> {
    let mut cred = libc::ucred {
        pid: 0,
        uid: u32::MAX,
        gid: u32::MAX,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: getsockopt writes at most `len` bytes into `cred`.
    let rc = unsafe {
        libc::getsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&mut cred as *mut libc::ucred).cast(),
            &mut len,
        )
    };
    (rc == 0).then_some(cred)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    #[test]
    fn caps_hold_in_all_and_per_peer_and_tickets_give_places_back() {
        let stats = Arc::new(ListenerStats::default());
        let a = Admission::new(3, 2, Arc::clone(&stats));
        let (u1, u2, u3) = (PeerKey::Uid(1), PeerKey::Uid(2), PeerKey::Uid(3));
        let t1 = a.admit(u1, None).unwrap();
        let _t2 = a.admit(u1, None).unwrap();
        assert_eq!(a.admit(u1, None).unwrap_err(), Refusal::PeerFull);
        let _t3 = a.admit(u2, None).unwrap();
        assert_eq!(a.admit(u3, None).unwrap_err(), Refusal::Full);
        assert_eq!(
            a.admit(u3, Some(FD_RESERVE - 1)).unwrap_err(),
            Refusal::NoDescriptors
        );
        drop(t1);
        let _t4 = a.admit(u3, Some(FD_RESERVE)).unwrap();
        let c = stats.counts();
        assert_eq!((c.open, c.accepted, c.refused), (3, 4, 3));
    }

    /// The kernel names the owner of a local peer's socket: this process's own user.
    #[test]
    fn a_local_tcp_peer_is_named_by_its_uid() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let c = TcpStream::connect(l.local_addr().unwrap()).unwrap();
        let (s, _) = l.accept().unwrap();
        // SAFETY: getuid cannot fail.
        let me = unsafe { libc::getuid() };
        assert_eq!(tcp_peer(&s), Some(PeerKey::Uid(me)));
        drop(c);
    }

    #[test]
    fn the_spare_sheds_a_waiting_connection() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let _c = TcpStream::connect(l.local_addr().unwrap()).unwrap();
        let mut spare = Spare::new();
        assert!(spare.shed(l.as_raw_fd()));
        assert!(spare.0.is_some());
        assert!(fds_left().is_some_and(|n| n > 0));
    }
}
