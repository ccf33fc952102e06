//! `jservod --foxglove ADDR:PORT`: the recorder's channels served live over the Foxglove
//! WebSocket protocol (subprotocol `foxglove.sdk.v1`, or the older name
//! `foxglove.websocket.v1`: JSON channels advertised with their JSON Schemas, binary message
//! data), so the Foxglove app connects with no bridge.
//!
//! The server is jservo's own, on `tungstenite`'s WebSocket framing, because the listener is a
//! door any local user can knock on and must never be able to take away the e-stop: the
//! thread `jservo-live` accepts (and sheds, when the process is out of descriptors), admits at
//! most [`MAX_CLIENTS`] connections, [`MAX_PER_PEER`] per local user (or per address for
//! another host), keeps the daemon's last descriptors for the control path
//! (`jservo_wire::listen`), and gives each client a thread that hangs up on it when its
//! handshake takes longer than [`HANDSHAKE_TIMEOUT`], when it subscribes to nothing and says
//! nothing for [`IDLE_TIMEOUT`], or when it stops reading for [`WRITE_TIMEOUT`]. A listener
//! that fails is logged and set up again. All of it is counted in the status.
//!
//! The recorder's thread hands each message to [`FoxgloveSink`], which queues it (bounded;
//! a full queue drops the message for that client and counts it) for each client subscribed
//! to its channel; the control thread is not involved beyond the copy it makes for any
//! recording.

use std::io::ErrorKind;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use jservo_record::channels::{json_schema, Topic};
use jservo_record::recorder::Sink;
use jservo_wire::listen::{
    fds_left, out_of_descriptors, tcp_peer, Admission, ListenerStats, PeerKey, Spare, Ticket,
};
use serde_json::{json, Value};
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{HandshakeError, Message, WebSocket};

/// Clients held at once, in all.
pub const MAX_CLIENTS: usize = 16;
/// Clients one local user (or one remote address) may hold at once.
pub const MAX_PER_PEER: usize = 4;
/// The WebSocket handshake must be done within this after the connection is taken.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);
/// A client subscribed to nothing that sends nothing for this long is hung up on.
pub const IDLE_TIMEOUT: Duration = Duration::from_secs(30);
/// A client that reads nothing of what it is sent for this long is hung up on.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(2);
/// Messages queued for one client (about 1 s of every channel at 1 kHz).
const QUEUE: usize = 8192;
/// The largest message a client may send (subscriptions are small).
const MAX_CLIENT_MESSAGE: usize = 64 * 1024;
/// The subprotocols spoken, the newer name first.
const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];
const TOPICS: usize = Topic::ALL.len();
/// Numbers the clients, so that each removes its own entry when it ends.
static NEXT_CLIENT: AtomicU64 = AtomicU64::new(1);

/// One connected client, as the sink sees it.
struct Client {
    /// Which connection's.
    id: u64,
    /// Per channel, the client's subscription id + 1 (0: not subscribed).
    subs: Arc<[AtomicU64; TOPICS]>,
    tx: SyncSender<Vec<u8>>,
    dropped: Arc<AtomicU64>,
}

type Clients = Arc<Mutex<Vec<Client>>>;

/// The live channels: every message goes to every client subscribed to its channel.
pub struct FoxgloveSink {
    clients: Clients,
}

impl Sink for FoxgloveSink {
    fn message(&mut self, topic: Topic, log_time: u64, json: &str) {
        let mut clients = self.clients.lock().unwrap_or_else(|p| p.into_inner());
        clients.retain(|c| {
            let sub = c.subs[topic as usize].load(Ordering::Relaxed);
            if sub == 0 {
                return true;
            }
            // Message data: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
            let mut frame = Vec::with_capacity(13 + json.len());
            frame.push(1u8);
            frame.extend_from_slice(&((sub - 1) as u32).to_le_bytes());
            frame.extend_from_slice(&log_time.to_le_bytes());
            frame.extend_from_slice(json.as_bytes());
            match c.tx.try_send(frame) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) => {
                    c.dropped.fetch_add(1, Ordering::Relaxed);
                    true
                }
                Err(TrySendError::Disconnected(_)) => false,
            }
        });
    }
}

/// A running server.
pub struct Server {
    port: u16,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl Server {
    /// The port it listens on (the one asked for, or the one the OS chose for port 0).
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Stops it: the listener at once, each client within a few milliseconds.
    pub fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}

/// What every client is told first: the server, then its channels.
struct Hello {
    server_info: String,
    advertise: String,
}

impl Hello {
    fn new(robot: &str) -> Hello {
        let channels: Vec<Value> = Topic::ALL
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let c = t.channel();
                json!({
                    "id": i + 1,
                    "topic": c.topic,
                    "encoding": "json",
                    "schemaName": c.schema,
                    "schemaEncoding": "jsonschema",
                    "schema": json_schema(c),
                })
            })
            .collect();
        Hello {
            server_info: json!({
                "op": "serverInfo",
                "name": format!("jservod {robot}"),
                "capabilities": [],
                "supportedEncodings": [],
                "metadata": {},
            })
            .to_string(),
            advertise: json!({"op": "advertise", "channels": channels}).to_string(),
        }
    }
}

/// Parses `HOST:PORT` (`[::1]:PORT` for IPv6).
fn parse_addr(addr: &str) -> Result<(String, u16)> {
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| anyhow!("--foxglove wants HOST:PORT, got `{addr}`"))?;
    let port: u16 = port
        .parse()
        .map_err(|_| anyhow!("--foxglove: `{port}` is not a port number"))?;
    Ok((
        host.trim_start_matches('[')
            .trim_end_matches(']')
            .to_owned(),
        port,
    ))
}

fn bind(host: &str, port: u16) -> std::io::Result<TcpListener> {
    let l = TcpListener::bind((host, port))?;
    l.set_nonblocking(true)?;
    Ok(l)
}

/// Starts a server on `addr` (`HOST:PORT`), counted in `stats`, and the sink that feeds it.
pub fn start(addr: &str, robot: &str, stats: Arc<ListenerStats>) -> Result<(Server, FoxgloveSink)> {
    let (host, port) = parse_addr(addr)?;
    let listener = bind(&host, port).map_err(|e| anyhow!("--foxglove {addr}: {e}"))?;
    let local = listener
        .local_addr()
        .context("--foxglove: the bound address")?;
    let stop = Arc::new(AtomicBool::new(false));
    let clients: Clients = Arc::default();
    let gate = Gate {
        listener: Some(listener),
        local,
        admission: Admission::new(MAX_CLIENTS, MAX_PER_PEER, stats),
        clients: Arc::clone(&clients),
        hello: Arc::new(Hello::new(robot)),
        stop: Arc::clone(&stop),
        spare: Spare::new(),
        warned: Warned::default(),
    };
    let thread = std::thread::Builder::new()
        .name("jservo-live".into())
        .spawn(move || gate.run())
        .context("starting the live view's thread")?;
    Ok((
        Server {
            port: local.port(),
            stop,
            thread,
        },
        FoxgloveSink { clients },
    ))
}

/// The thread that takes connections.
struct Gate {
    /// None while it is being set up again after a failure.
    listener: Option<TcpListener>,
    local: SocketAddr,
    admission: Admission,
    clients: Clients,
    hello: Arc<Hello>,
    stop: Arc<AtomicBool>,
    spare: Spare,
    warned: Warned,
}

impl Gate {
    fn run(mut self) {
        while !self.stop.load(Ordering::Relaxed) {
            let Some(listener) = &self.listener else {
                std::thread::sleep(Duration::from_millis(500));
                match bind(&self.local.ip().to_string(), self.local.port()) {
                    Ok(l) => {
                        eprintln!(
                            "jservod: the Foxglove live view listens again on {}",
                            self.local
                        );
                        self.listener = Some(l);
                    }
                    Err(e) => self.warned.failed(&self.local, &e),
                }
                continue;
            };
            let mut pfd = libc::pollfd {
                fd: listener.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd.
            unsafe { libc::poll(&mut pfd, 1, 100) };
            while let Some(listener) = &self.listener {
                match listener.accept() {
                    Ok((stream, addr)) => self.take(stream, addr),
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == ErrorKind::Interrupted => {}
                    Err(e) if e.kind() == ErrorKind::ConnectionAborted => {}
                    Err(e) if out_of_descriptors(&e) => {
                        self.admission.stats().failed();
                        self.warned.failed(&self.local, &e);
                        self.spare.shed(listener.as_raw_fd());
                        break;
                    }
                    Err(e) => {
                        // Anything else: say it, and set the listener up again.
                        self.admission.stats().failed();
                        self.warned.failed(&self.local, &e);
                        self.listener = None;
                    }
                }
            }
        }
    }

    /// A new connection: admitted and handed to a thread of its own, or closed at once.
    fn take(&mut self, stream: TcpStream, addr: SocketAddr) {
        let peer = tcp_peer(&stream).unwrap_or(PeerKey::Addr(addr.ip()));
        let ticket = match self.admission.admit(peer, fds_left()) {
            Ok(t) => t,
            Err(why) => {
                self.warned.refused(&self.local, &peer, why);
                return;
            }
        };
        let (tx, rx) = mpsc::sync_channel(QUEUE);
        let conn = Connection {
            ticket,
            stats: Arc::clone(self.admission.stats()),
            hello: Arc::clone(&self.hello),
            clients: Arc::clone(&self.clients),
            stop: Arc::clone(&self.stop),
            tx,
            rx,
        };
        let spawned = std::thread::Builder::new()
            .name("jservo-live-c".into())
            .spawn(move || conn.serve(stream));
        if let Err(e) = spawned {
            self.admission.stats().failed();
            self.warned.failed(&self.local, &e);
        }
    }
}

/// One client's thread.
struct Connection {
    ticket: Ticket,
    stats: Arc<ListenerStats>,
    hello: Arc<Hello>,
    clients: Clients,
    stop: Arc<AtomicBool>,
    tx: SyncSender<Vec<u8>>,
    rx: Receiver<Vec<u8>>,
}

/// Why a client's connection ended.
enum End {
    /// It hung up, or broke the protocol.
    Gone,
    /// A timeout: handshake, idle or not reading.
    TimedOut,
    /// The daemon stops.
    Stop,
}

fn would_block(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io)
        if matches!(io.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut))
}

impl Connection {
    fn serve(self, stream: TcpStream) {
        let id = NEXT_CLIENT.fetch_add(1, Ordering::Relaxed);
        let dropped = Arc::new(AtomicU64::new(0));
        let end = self.session(stream, id, &dropped);
        self.clients
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .retain(|c| c.id != id);
        if matches!(end, End::TimedOut) {
            self.stats.timed_out();
        }
        let lost = dropped.load(Ordering::Relaxed);
        if lost > 0 {
            eprintln!(
                "jservod: Foxglove live view: a client of {} read too slowly; {lost} messages \
                 were dropped for it",
                self.ticket.peer()
            );
        }
    }

    fn session(&self, stream: TcpStream, id: u64, dropped: &Arc<AtomicU64>) -> End {
        let short = Some(Duration::from_millis(5));
        if stream.set_read_timeout(short).is_err()
            || stream.set_write_timeout(Some(WRITE_TIMEOUT)).is_err()
            || stream.set_nodelay(true).is_err()
        {
            return End::Gone;
        }
        let mut ws = match self.handshake(stream) {
            Ok(ws) => ws,
            Err(end) => return end,
        };
        for hello in [&self.hello.server_info, &self.hello.advertise] {
            if ws.send(Message::text(hello.as_str())).is_err() {
                return End::Gone;
            }
        }
        let subs: Arc<[AtomicU64; TOPICS]> = Arc::new(std::array::from_fn(|_| AtomicU64::new(0)));
        self.clients
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(Client {
                id,
                subs: Arc::clone(&subs),
                tx: self.tx.clone(),
                dropped: Arc::clone(dropped),
            });
        let mut heard = Instant::now();
        loop {
            if self.stop.load(Ordering::Relaxed) {
                let _ = ws.close(None);
                let _ = ws.flush();
                return End::Stop;
            }
            let mut queued = false;
            while let Ok(frame) = self.rx.try_recv() {
                queued = true;
                match ws.write(Message::binary(frame)) {
                    Ok(()) => {}
                    Err(e) if would_block(&e) => return End::TimedOut,
                    Err(_) => return End::Gone,
                }
            }
            if queued {
                match ws.flush() {
                    Ok(()) => {}
                    Err(e) if would_block(&e) => return End::TimedOut,
                    Err(_) => return End::Gone,
                }
            }
            match ws.read() {
                Ok(Message::Text(t)) => {
                    heard = Instant::now();
                    subscriptions(&subs, t.as_str());
                }
                Ok(Message::Close(_)) => return End::Gone,
                Ok(_) => heard = Instant::now(),
                Err(e) if would_block(&e) => {}
                Err(_) => return End::Gone,
            }
            let subscribed = subs.iter().any(|s| s.load(Ordering::Relaxed) != 0);
            if !subscribed && heard.elapsed() > IDLE_TIMEOUT {
                let _ = ws.close(None);
                let _ = ws.flush();
                return End::TimedOut;
            }
        }
    }

    /// The WebSocket handshake, within [`HANDSHAKE_TIMEOUT`]: a client must offer one of
    /// [`SUBPROTOCOLS`].
    fn handshake(&self, stream: TcpStream) -> Result<WebSocket<TcpStream>, End> {
        let until = Instant::now() + HANDSHAKE_TIMEOUT;
        let pick = |req: &Request, mut resp: Response| -> Result<Response, ErrorResponse> {
            let offered: Vec<&str> = req
                .headers()
                .get_all("sec-websocket-protocol")
                .iter()
                .filter_map(|h| h.to_str().ok())
                .flat_map(|h| h.split(','))
                .map(str::trim)
                .collect();
            let Some(p) = SUBPROTOCOLS.iter().find(|p| offered.contains(p)) else {
                let mut e = ErrorResponse::new(Some(format!(
                    "offer the WebSocket subprotocol {}",
                    SUBPROTOCOLS.join(" or ")
                )));
                *e.status_mut() = tungstenite::http::StatusCode::BAD_REQUEST;
                return Err(e);
            };
            resp.headers_mut().insert(
                "sec-websocket-protocol",
                tungstenite::http::HeaderValue::from_static(p),
            );
            Ok(resp)
        };
        let config = WebSocketConfig::default()
            .max_message_size(Some(MAX_CLIENT_MESSAGE))
            .max_frame_size(Some(MAX_CLIENT_MESSAGE));
        let mut attempt = tungstenite::accept_hdr_with_config(stream, pick, Some(config));
        loop {
            match attempt {
                Ok(ws) => return Ok(ws),
                Err(HandshakeError::Interrupted(mid)) => {
                    if self.stop.load(Ordering::Relaxed) {
                        return Err(End::Stop);
                    }
                    if Instant::now() >= until {
                        return Err(End::TimedOut);
                    }
                    attempt = mid.handshake();
                }
                Err(HandshakeError::Failure(_)) => return Err(End::Gone),
            }
        }
    }
}

/// Applies a client's `subscribe` or `unsubscribe` message (anything else is ignored).
fn subscriptions(subs: &[AtomicU64; TOPICS], text: &str) {
    let Ok(v) = serde_json::from_str::<Value>(text) else {
        return;
    };
    match v["op"].as_str() {
        Some("subscribe") => {
            for s in v["subscriptions"].as_array().into_iter().flatten() {
                let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64()) else {
                    continue;
                };
                if id <= u64::from(u32::MAX) && (1..=TOPICS as u64).contains(&ch) {
                    subs[ch as usize - 1].store(id + 1, Ordering::Relaxed);
                }
            }
        }
        Some("unsubscribe") => {
            for id in v["subscriptionIds"].as_array().into_iter().flatten() {
                let Some(id) = id.as_u64() else { continue };
                for s in subs {
                    let _ = s.compare_exchange(id + 1, 0, Ordering::Relaxed, Ordering::Relaxed);
                }
            }
        }
        _ => {}
    }
}

/// At most one line per [`WARN_EVERY`] per kind, with the count since the last one.
#[derive(Default)]
struct Warned {
    refused_at: Option<Instant>,
    refused_since: u64,
    failed_at: Option<Instant>,
    failed_since: u64,
}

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
    fn refused(&mut self, local: &SocketAddr, peer: &PeerKey, why: jservo_wire::listen::Refusal) {
        if let Some(n) = due(&mut self.refused_at, &mut self.refused_since) {
            eprintln!(
                "jservod: Foxglove live view {local}: refused a connection of {peer}: {why} \
                 ({MAX_CLIENTS} clients in all, {MAX_PER_PEER} per user; {n} refused since the \
                 last such line)"
            );
        }
    }

    fn failed(&mut self, local: &SocketAddr, e: &std::io::Error) {
        if let Some(n) = due(&mut self.failed_at, &mut self.failed_since) {
            eprintln!(
                "jservod: Foxglove live view {local}: {e} ({n} failures since the last such \
                 line); the live view goes on, the control path is not affected"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subscriptions_follow_the_client() {
        let subs: [AtomicU64; TOPICS] = std::array::from_fn(|_| AtomicU64::new(0));
        subscriptions(
            &subs,
            r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":1},{"id":8,"channelId":99}]}"#,
        );
        assert_eq!(subs[0].load(Ordering::Relaxed), 8);
        assert!(subs[1..].iter().all(|s| s.load(Ordering::Relaxed) == 0));
        subscriptions(&subs, "not json");
        subscriptions(&subs, r#"{"op":"unsubscribe","subscriptionIds":[7]}"#);
        assert_eq!(subs[0].load(Ordering::Relaxed), 0);
    }

    #[test]
    fn addresses_parse() {
        assert_eq!(
            parse_addr("127.0.0.1:8765").unwrap(),
            ("127.0.0.1".into(), 8765)
        );
        assert_eq!(parse_addr("[::1]:0").unwrap(), ("::1".into(), 0));
        assert!(parse_addr("localhost").is_err());
        assert!(parse_addr("h:99999").is_err());
    }
}
