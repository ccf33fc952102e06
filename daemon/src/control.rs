//! The control server: a non-real-time thread of `jservod` that answers clients' requests over
//! iceoryx2 request-response. It validates every request (a rejected one changes nothing),
//! hands accepted changes to the control thread through a wait-free ring, waits for the loop's
//! acknowledgement, and answers. It also keeps its own timing histograms, fed by the loop's
//! sample ring, for `jservo stats`. Everything here may allocate; nothing here runs on the
//! control thread.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context as _, Result};
use jservo_core::request::{Context, Request};
use jservo_core::supervisor::{Change, ControlMsg};
use jservo_core::workspace::Workspace;
use jservo_wire::connect::{Connection, ControlServer, Reader};
use jservo_wire::control::{ControlRequest, ControlResponse, Status, Verdict};
use jservo_wire::listen::ListenerStats;
use jservo_wire::operators::{Answer, Asked, OperatorsSocket, Peer, Pending};
use jservo_wire::Names;

use crate::rt::Sample;
use crate::stats::{self, Timing};
use jservo_core::claims::{Claims, Withdrawal};

/// `--group`'s operators' socket, as the control server sees it: whole requests from its
/// thread, and the status to answer members with.
pub struct Operators {
    asks: std::sync::mpsc::Receiver<Pending>,
    status: Reader<Status>,
    /// Whether members may command.
    pub may_command: bool,
    /// Where the socket is.
    pub path: std::path::PathBuf,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// How long a request waits for the loop to apply it.
const ACK_TIMEOUT: Duration = Duration::from_millis(500);

/// What the server needs.
pub struct Server {
    /// Service names.
    pub names: Names,
    /// Targets allowed.
    pub workspace: Workspace,
    /// The loop's rate, Hz (gains are checked against it).
    pub rate_hz: f64,
    /// The loop steers the tip's pose (it takes target orientations).
    pub pose: bool,
    /// Changes to the loop.
    pub controls: rtrb::Producer<ControlMsg>,
    /// The loop's acknowledgements: (request id, step).
    pub acks: rtrb::Consumer<(u64, u64)>,
    /// Who decides each change's fate: the loop takes it or the server withdraws it.
    pub claims: Arc<Claims>,
    /// The loop's timing samples.
    pub samples: rtrb::Consumer<Sample>,
    /// The step the e-stop latched at (None: not stopped). Only this server sends `Stop` and
    /// `Release`, so it knows from their acknowledgements; goals are refused meanwhile.
    pub stopped: Option<u64>,
    /// Set when the daemon stops.
    pub stop: Arc<AtomicBool>,
    /// Writes recordings (`jservo record`).
    pub recorder: Arc<jservo_record::recorder::Recorder>,
    /// The `/jservo/config` message of a recording of this daemon.
    pub record_config: Arc<dyn Fn() -> String + Send + Sync>,
}

impl Server {
    fn drain(&mut self, timing: &mut Timing) {
        while let Ok(s) = self.samples.pop() {
            timing.record(&s);
        }
    }

    fn stats(&mut self, timing: &mut Timing, reset: bool, dir: Option<&str>) -> ControlResponse {
        self.drain(timing);
        let mut msg = String::from("timing since start or last reset");
        if let Some(d) = dir {
            match stats::write_hgrm(timing, Path::new(d)) {
                Ok(_) => msg = format!("wrote wake, compute, round_trip, period .hgrm to {d}"),
                Err(e) => {
                    return ControlResponse::new(
                        Verdict::Rejected,
                        &format!("cannot write to {d}: {e}"),
                    )
                }
            }
        }
        let mut resp = ControlResponse::new(Verdict::Accepted, &msg);
        for (slot, (_, _, h)) in resp.stats.iter_mut().zip(timing.series()) {
            *slot = jservo_wire::hist::report(h);
        }
        if reset {
            timing.reset();
        }
        resp
    }

    /// Starts (`file`, for `seconds`, 0: until stopped) or stops (no file) a recording
    /// (`jservo record`).
    fn record(&self, file: Option<&str>, seconds: f64) -> ControlResponse {
        let reject = |why: &str| ControlResponse::new(Verdict::Rejected, why);
        let Some(path) = file else {
            return match self.recorder.stop() {
                Some(o) => ControlResponse::new(Verdict::Accepted, &o.describe()),
                None => reject("no recording is running"),
            };
        };
        let path = Path::new(path);
        let file = match jservo_record::file::create(path) {
            Ok(f) => f,
            Err(e) => return reject(&e.to_string()),
        };
        let now = jservo_wire::monotonic_ns();
        let session = jservo_record::recorder::Session {
            path: path.to_owned(),
            file,
            config: (self.record_config)(),
            start_ns: now,
            duration_ns: (seconds > 0.0).then_some((seconds * 1e9) as u64),
        };
        match self.recorder.start(session) {
            Ok(()) => ControlResponse::new(
                Verdict::Accepted,
                &format!("recording to {}", path.display()),
            ),
            Err(e) => {
                // The file this request created is empty: remove it, nothing is lost.
                let _ = std::fs::remove_file(path);
                reject(&e)
            }
        }
    }

    fn apply(&mut self, id: u64, change: Change, what: String) -> ControlResponse {
        self.claims.pending(id);
        if self.controls.push(ControlMsg { id, change }).is_err() {
            // Never sent; withdrawn so that the slot says so too.
            let _ = self.claims.withdraw(id);
            return ControlResponse::new(
                Verdict::Rejected,
                "the control loop is busy; nothing changed, try again",
            );
        }
        if let Some(r) = self.wait_ack(id, &what, ACK_TIMEOUT) {
            return r;
        }
        match self.claims.withdraw(id) {
            Withdrawal::Withdrawn => ControlResponse::new(
                Verdict::Rejected,
                "the control loop did not take the change within 500 ms; it was withdrawn and \
                 will not apply (nothing changed)",
            ),
            // The loop took it at the last moment: it applies it in the step that took it,
            // whose acknowledgement is on its way.
            Withdrawal::AlreadyTaken => {
                // (Step 0: not known.)
                self.wait_ack(id, &what, ACK_TIMEOUT).unwrap_or_else(|| {
                    ControlResponse::new(
                        Verdict::Accepted,
                        &format!("{what} (taken by the loop; its step number came late)"),
                    )
                })
            }
        }
    }

    /// The loop's acknowledgement of `id` within `timeout`, as the answer.
    fn wait_ack(&mut self, id: u64, what: &str, timeout: Duration) -> Option<ControlResponse> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            while let Ok((acked, step)) = self.acks.pop() {
                if acked == id {
                    let mut r = ControlResponse::new(Verdict::Accepted, what);
                    r.step = step;
                    return Some(r);
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        None
    }

    pub fn open(names: &Names) -> Result<(Connection, ControlServer)> {
        let conn = Connection::new(names, "jservod-control").context("control server node")?;
        let server = conn.control_server(&names.control())?;
        Ok((conn, server))
    }

    /// The operators' socket for `group` (`may_command`: the members may command too),
    /// served from now on by its own thread (counted in `stats`, ended by the server's stop
    /// flag), with a reader of the status its members ask for.
    pub fn operators(
        conn: &Connection,
        group: &str,
        may_command: bool,
        stats: Arc<ListenerStats>,
        stop: Arc<AtomicBool>,
    ) -> Result<Operators> {
        let names = conn.names();
        let bb = conn
            .open_blackboard(&names.status())?
            .ok_or_else(|| anyhow!("the status service is missing"))?;
        let status = conn.reader::<Status>(&bb, &names.status())?;
        let socket = OperatorsSocket::bind(names.robot(), group, may_command)
            .map_err(|e| anyhow!("--group: {e}"))?;
        let path = socket.path().to_owned();
        let (thread, asks) = socket
            .start(stats, stop)
            .context("starting the operators' socket thread")?;
        Ok(Operators {
            asks,
            status,
            may_command,
            path,
            thread: Some(thread),
        })
    }

    /// Serves on `server` (and, for `--group`, the requests the operators' socket's thread
    /// hands over, answering the status from `status`) until `stop` is set. Nothing here waits
    /// on a peer: the owner's requests, the e-stop among them, are all served first in each
    /// round, then at most one member's.
    pub fn run(mut self, server: ControlServer, mut ops: Option<Operators>) -> Result<()> {
        let mut timing = Timing::new();
        let mut next_id = 1u64;
        while !self.stop.load(Ordering::Relaxed) {
            self.drain(&mut timing);
            loop {
                let request = match server.receive() {
                    Ok(Some(r)) => r,
                    Ok(None) => break,
                    Err(e) => {
                        eprintln!("jservod: control: receive failed: {e:?}");
                        break;
                    }
                };
                let req = *request.payload();
                let resp = self.answer(&mut timing, &mut next_id, &req);
                // A client that died or gave up simply never reads this.
                let _ = request.send_copy(resp);
            }
            if let Some(ops) = &mut ops {
                // Status asks are cheap: all that wait; a member's request, one per round.
                while let Ok(p) = ops.asks.try_recv() {
                    match p.asked {
                        Asked::Status => p.answer(Answer::Status(ops.status.rescan())),
                        Asked::Request(req) => {
                            let resp = match member_refusal(p.peer, ops.may_command, &req) {
                                Some(why) => ControlResponse::new(Verdict::Rejected, &why),
                                None => self.answer(&mut timing, &mut next_id, &req),
                            };
                            p.answer(Answer::Response(resp));
                            break;
                        }
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        if let Some(thread) = ops.and_then(|mut o| o.thread.take()) {
            let _ = thread.join();
        }
        Ok(())
    }

    /// The answer to one control request, whichever way it came.
    fn answer(
        &mut self,
        timing: &mut Timing,
        next_id: &mut u64,
        req: &ControlRequest,
    ) -> ControlResponse {
        match req.request() {
            Ok(r) => self.answer_request(timing, next_id, &r),
            Err(why) => ControlResponse::new(Verdict::Rejected, &why),
        }
    }

    fn answer_request(
        &mut self,
        timing: &mut Timing,
        next_id: &mut u64,
        req: &Request,
    ) -> ControlResponse {
        match req {
            Request::Ping => {
                return ControlResponse::new(
                    Verdict::Accepted,
                    &format!("jservod for robot `{}` is running", self.names.robot()),
                )
            }
            Request::Stats { reset, hgrm_dir } => {
                return self.stats(timing, *reset, hgrm_dir.as_deref())
            }
            Request::Record { file, seconds } => return self.record(file.as_deref(), *seconds),
            r if r.moves() && self.stopped.is_some() => {
                let step = self.stopped.unwrap_or_default();
                return ControlResponse::new(
                    Verdict::Rejected,
                    &format!(
                        "the robot is stopped (e-stop latched at step {step}): \
                         `jservo release` first; nothing changed"
                    ),
                );
            }
            Request::Release if self.stopped.is_none() => {
                return ControlResponse::new(Verdict::Accepted, "not stopped: nothing to release")
            }
            _ => {}
        }
        let ctx = Context {
            workspace: &self.workspace,
            rate_hz: self.rate_hz,
            pose: self.pose,
        };
        match req.validate(&ctx) {
            Err(why) => ControlResponse::new(Verdict::Rejected, &why),
            Ok(None) => ControlResponse::new(Verdict::Rejected, "nothing to do"),
            Ok(Some((change, what))) => {
                *next_id += 1;
                let r = self.apply(*next_id, change, what);
                if r.accepted() {
                    match change {
                        Change::Stop => {
                            self.stopped.get_or_insert(r.step);
                        }
                        Change::Release => self.stopped = None,
                        _ => {}
                    }
                }
                r
            }
        }
    }
}

/// Why a member of the operators' group may not make this request (`None`: they may). Members
/// read (a ping, the statistics); with `--group-may-command` they also command, but never make
/// the daemon write a file with its user's rights (`record`, `stats --hgrm-dir`).
fn member_refusal(peer: Peer, may_command: bool, req: &ControlRequest) -> Option<String> {
    if peer == Peer::Owner {
        return None;
    }
    // A request that does not decode is refused on its own merits by `answer`.
    let r = req.request().ok()?;
    if r.writes_file() {
        return Some(
            "operators of the group may not make the daemon write files (record, stats \
             --hgrm-dir): ask the robot's owner; nothing changed"
                .into(),
        );
    }
    (!r.reads_only() && !may_command).then(|| {
        "operators of the group may read the status only (the daemon runs without \
         --group-may-command); nothing changed"
            .into()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_model::Youbot;
    use nalgebra::Vector3;

    fn ws() -> Workspace {
        Workspace::for_youbot(&Youbot::paper())
    }

    /// A frozen loop: the server's answer "rejected" is the truth, because the loop, when it
    /// resumes, finds the change withdrawn and drops it; a loop that takes it in time gets it.
    #[test]
    fn a_change_the_loop_did_not_take_is_withdrawn_and_never_applied() {
        let (controls, mut loop_side) = rtrb::RingBuffer::<ControlMsg>::new(64);
        let (mut acks_tx, acks) = rtrb::RingBuffer::<(u64, u64)>::new(64);
        let (_samples_tx, samples) = rtrb::RingBuffer::<Sample>::new(16);
        let claims = Arc::new(Claims::default());
        let mut server = Server {
            names: Names::new("claims-test").unwrap(),
            workspace: ws(),
            rate_hz: 1000.0,
            pose: false,
            controls,
            acks,
            claims: Arc::clone(&claims),
            samples,
            stopped: None,
            stop: Arc::new(AtomicBool::new(false)),
            recorder: Arc::new(jservo_record::recorder::Recorder::new::<8>().unwrap().0),
            record_config: Arc::new(String::new),
        };
        let target = Change::Goto(Vector3::new(1.0, 0.75, 0.25));
        let r = server.apply(1, target, "target set".into());
        assert!(!r.accepted());
        assert!(
            r.message().contains("withdrawn and will not apply"),
            "{}",
            r.message()
        );
        // The loop resumes: the change is there, but not for it.
        let msg = loop_side.pop().unwrap();
        assert!(!claims.take(msg.id), "a withdrawn change was applied");
        // A loop that takes the next one and acknowledges it: accepted, with its step.
        let loop_thread = std::thread::spawn(move || loop {
            if let Ok(m) = loop_side.pop() {
                assert!(claims.take(m.id));
                acks_tx.push((m.id, 42)).unwrap();
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        });
        let r = server.apply(2, target, "target set".into());
        loop_thread.join().unwrap();
        assert_eq!((r.accepted(), r.step), (true, 42));
    }
}
