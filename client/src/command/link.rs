//! The client's connection to a running daemon: the status blackboard (read directly, the
//! daemon is not involved) and the control service (request, then wait for the answer).

use std::time::{Duration, Instant};

use anyhow::Result;
use jservo_wire::connect::{Connection, ControlClient};
use jservo_wire::control::{ControlRequest, ControlResponse, Request, Status};
use jservo_wire::operators::{self, OperatorsClient, OpsError};
use jservo_wire::{monotonic_ns, outln, Names};

use crate::cli::exit;
use crate::command::{Exit, UsageError};

/// How long a request may take before the daemon counts as not answering.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);
/// A status older than this means the daemon is not running its loop.
const STALE_NS: u64 = 2_000_000_000;

/// A client's link to the daemon of one robot: its shared memory (the robot's own user), or
/// the daemon's operators' socket (`JSERVO_OWNER` names another user: a member of its group).
pub struct Link {
    conn: Option<Connection>,
    remote: Option<OperatorsClient>,
    names: Names,
}

fn ops_error(e: OpsError) -> anyhow::Error {
    match e {
        OpsError::NoDaemon(m) => Exit::new(exit::NO_DAEMON, m).into(),
        OpsError::Failed(m) => Exit::new(exit::FAILED, m).into(),
    }
}

fn no_daemon(names: &Names, why: &str) -> anyhow::Error {
    Exit::new(
        exit::NO_DAEMON,
        format!(
            "{why} for robot `{}`; start one with `jservo up --robot {}`",
            names.robot(),
            names.robot()
        ),
    )
    .into()
}

impl Link {
    /// Connects to iceoryx2 for `robot` (cheap; finds out nothing about the daemon yet).
    pub fn new(robot: &str) -> Result<Link> {
        let names = Names::new(robot).map_err(|e| UsageError(e.to_string()))?;
        if let Some(owner) = operators::owner().map_err(UsageError)? {
            let remote = OperatorsClient::new(owner, robot).map_err(|e| anyhow::anyhow!("{e}"))?;
            return Ok(Link {
                conn: None,
                remote: Some(remote),
                names,
            });
        }
        let conn = Connection::new(&names, "jservo")?;
        Ok(Link {
            conn: Some(conn),
            remote: None,
            names,
        })
    }

    /// The shared-memory connection, or why a member cannot have it.
    fn conn(&self) -> Result<&Connection> {
        self.conn.as_ref().ok_or_else(|| {
            Exit::new(
                exit::FAILED,
                format!(
                    "this command needs the robot's own shared memory, which only its user has \
                     ({} is set: you are an operator of another user's robot)",
                    operators::OWNER_ENV
                ),
            )
            .into()
        })
    }

    /// The daemon's latest status, or exit code 3 if there is no live daemon.
    pub fn status(&self) -> Result<Status> {
        let st = match &self.remote {
            Some(remote) => remote.status().map_err(ops_error)?,
            None => {
                let conn = self.conn()?;
                let Some(bb) = conn.open_blackboard(&self.names.status())? else {
                    return Err(no_daemon(&self.names, "no jservod is running"));
                };
                let mut reader = conn.reader::<Status>(&bb, &self.names.status())?;
                reader.rescan()
            }
        };
        if st.steps == 0 {
            return Err(no_daemon(&self.names, "jservod has not started its loop"));
        }
        let age = monotonic_ns().saturating_sub(st.time_ns);
        if age > STALE_NS {
            return Err(no_daemon(
                &self.names,
                &format!(
                    "jservod is not running its loop (last status {:.1} s ago)",
                    age as f64 * 1e-9
                ),
            ));
        }
        Ok(st)
    }

    /// Sends `req` and waits for the answer; exit code 3 if nobody answers.
    pub fn request(&self, req: &Request) -> Result<ControlResponse> {
        let wire = ControlRequest::of(req).map_err(UsageError)?;
        if let Some(remote) = &self.remote {
            return remote.request(&wire).map_err(ops_error);
        }
        let client = self.requester()?;
        self.ask_wire(&client, wire, Duration::from_millis(1))
    }

    /// Sends `req` on `client` and waits for the answer, looking every `poll`; no answer
    /// within 2 s is the "no daemon" error.
    pub fn ask(
        &self,
        client: &ControlClient,
        req: &Request,
        poll: Duration,
    ) -> Result<ControlResponse> {
        let wire = ControlRequest::of(req).map_err(UsageError)?;
        self.ask_wire(client, wire, poll)
    }

    fn ask_wire(
        &self,
        client: &ControlClient,
        req: ControlRequest,
        poll: Duration,
    ) -> Result<ControlResponse> {
        let pending = client
            .send_copy(req)
            .map_err(|e| anyhow::anyhow!("cannot send the request: {e:?}"))?;
        let until = Instant::now() + ANSWER_TIMEOUT;
        loop {
            if let Some(resp) = pending
                .receive()
                .map_err(|e| anyhow::anyhow!("cannot receive the answer: {e:?}"))?
            {
                return Ok(*resp.payload());
            }
            if Instant::now() >= until {
                return Err(no_daemon(&self.names, "jservod did not answer within 2 s"));
            }
            std::thread::sleep(poll);
        }
    }

    /// A requester that keeps its client open (for many requests in a row: `jservo stream`).
    pub fn requester(&self) -> Result<ControlClient> {
        self.conn()?
            .control_client(&self.names.control())?
            .ok_or_else(|| no_daemon(&self.names, "no jservod is running"))
    }

    /// Whether the daemon's control service answers a ping now.
    pub fn answers(&self) -> bool {
        self.request(&Request::Ping).is_ok_and(|r| r.accepted())
    }

    /// Sends `req`; prints the daemon's "accepted" message, or turns a rejection into exit 1.
    pub fn change(&self, req: &Request) -> Result<ControlResponse> {
        let resp = self.request(req)?;
        if resp.accepted() {
            outln!("accepted: {} (from step {})", resp.message(), resp.step);
            Ok(resp)
        } else {
            Err(Exit::new(exit::FAILED, format!("rejected: {}", resp.message())).into())
        }
    }
}
