//! Connecting to a robot's services: nodes, blackboards and events, with stale resources of
//! killed processes cleaned first. Setup code: it allocates, and runs before any loop starts.

use std::fmt;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::reader::EntryHandle;
use iceoryx2::port::writer::WriterCreateError;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::blackboard::{BlackboardCreateError, BlackboardOpenError};
use iceoryx2::service::port_factory::blackboard::PortFactory as BlackboardFactory;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;

use crate::control::{ControlRequest, ControlResponse};
use crate::Names;

/// The daemon's control server port.
pub type ControlServer =
    iceoryx2::port::server::Server<Svc, ControlRequest, (), ControlResponse, ()>;
/// A client's port to the control server.
pub type ControlClient =
    iceoryx2::port::client::Client<Svc, ControlRequest, (), ControlResponse, ()>;

/// Clients the control service accepts at once.
pub const MAX_CLIENTS: usize = 64;

/// The iceoryx2 service flavour every jservo process uses (inter-process, single-threaded ports).
pub type Svc = ipc::Service;
/// Blackboard key type: every blackboard has one entry, key 0.
pub type Key = u64;
/// Entries (slots) per blackboard. A writer takes the first free one; see [`Writer`].
pub const SLOTS: usize = 8;

/// A value that carries its writer's epoch (the CLOCK_MONOTONIC time the writer started), so
/// that readers can tell the live writer's slot from slots left behind by killed writers.
pub trait Stamped: Copy + ZeroCopySend + fmt::Debug + 'static {
    /// The writer's epoch.
    fn epoch(&self) -> u64;
    /// Sets the writer's epoch.
    fn set_epoch(&mut self, epoch: u64);
}

/// The single live writer of a blackboard, writing into one of its [`SLOTS`] entries.
///
/// **Why it holds the entry only while writing.** In iceoryx2 0.10 a blackboard entry has a
/// "producer" flag in shared memory that is taken when an `EntryHandleMut` is created and given
/// back when it is dropped; the cleanup after a `kill -9` frees the dead writer's port but not
/// that flag (upstream issue eclipse-iceoryx/iceoryx2#2008), so a writer killed while holding an
/// entry handle blocks that entry for as long as the other side keeps the service open. This
/// writer therefore takes the entry handle for each write and drops it at once (a lookup, a
/// compare-and-swap and a store: no allocation, tens of nanoseconds), so a `kill -9` leaves the
/// entry blocked only if it lands inside one of those few nanoseconds of a period. For that rare
/// case the blackboard has [`SLOTS`] entries: a writer takes the first one it can write, stamps
/// its values with its epoch, and readers follow the newest epoch. Restarts are unlimited in
/// practice: each restart blocks a slot with probability ~1e-4, and only all eight blocked at
/// once would stop a new writer (it then says so).
///
/// The port is kept for the writer's whole life: dropping an iceoryx2 `Writer` removes its port
/// tag, and the cleanup after a `kill -9` then cannot free the port's registration.
pub struct Writer<T: Stamped> {
    port: iceoryx2::port::writer::Writer<Svc, Key>,
    key: Key,
    epoch: u64,
    _value: std::marker::PhantomData<T>,
}

impl<T: Stamped> Writer<T> {
    /// Replaces the slot's value, stamped with this writer's epoch (a seqlock write: no
    /// allocation, no waiting). False if the entry could not be taken (another handle to it
    /// exists: never while this process is its only writer).
    pub fn update_with_copy(&self, mut value: T) -> bool {
        value.set_epoch(self.epoch);
        match self.port.entry::<T>(&self.key) {
            Ok(entry) => {
                entry.update_with_copy(value);
                true
            }
            Err(_) => false,
        }
    }

    /// This writer's epoch (its start time), stamped on every value.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// The slot this writer took (0 unless an earlier writer was killed mid-write).
    pub fn slot(&self) -> usize {
        self.key as usize
    }
}

/// A reader of a blackboard's slots that follows the newest writer (see [`Writer`]).
pub struct Reader<T: Stamped> {
    entries: Vec<EntryHandle<Svc, Key, T>>,
    current: usize,
    _port: iceoryx2::port::reader::Reader<Svc, Key>,
}

impl<T: Stamped> Reader<T> {
    /// The value in the slot of the newest writer seen so far (one entry read, no allocation).
    pub fn get(&self) -> T {
        *self.entries[self.current].get()
    }

    /// Reads every slot and follows the one with the newest epoch (a restarted writer); returns
    /// its value. [`SLOTS`] entry reads, no allocation.
    pub fn rescan(&mut self) -> T {
        let mut best = *self.entries[self.current].get();
        for (i, e) in self.entries.iter().enumerate() {
            let v = *e.get();
            if v.epoch() > best.epoch() {
                best = v;
                self.current = i;
            }
        }
        best
    }
}

/// A notifier on an event service.
pub type EventNotifier = Notifier<Svc>;
/// A listener on an event service.
pub type EventListener = Listener<Svc>;
/// A blackboard service (keep it while its reader or writer is used).
pub type Board = BlackboardFactory<Svc, Key>;
/// An event service (keep it while its notifier or listener is used).
pub type Event = EventFactory<Svc>;

/// Event id used for "new command".
pub const COMMAND_EVENT: usize = 1;
/// Largest event id the services are created with (small ids make waits cheaper).
const EVENT_ID_MAX: usize = 7;

/// Why connecting failed.
#[derive(Debug)]
pub enum ConnectError {
    /// Another process already writes this blackboard (for the command blackboard: another
    /// daemon runs for this robot).
    AlreadyWritten {
        /// The service.
        service: String,
    },
    /// Any other iceoryx2 failure, with what was being done.
    Ipc {
        /// What was being done.
        what: String,
        /// iceoryx2's error, as text.
        error: String,
    },
    /// The shared-memory domain is not safe to use (a file of another user, an open directory).
    Domain(crate::domain::DomainError),
}

impl fmt::Display for ConnectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConnectError::AlreadyWritten { service } => {
                write!(f, "`{service}` already has a live writer")
            }
            ConnectError::Ipc { what, error } => write!(f, "{what}: {error}"),
            ConnectError::Domain(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for ConnectError {}

/// How long one step of connecting (a node, a service, a port) may take. iceoryx2 waits without
/// end for a segment that never looks initialised (one truncated to 0 bytes made `jservo status`
/// loop on open/fstat/sleep for ever); the longest legitimate wait is the 2 s retry below.
pub const OPEN_DEADLINE: Duration = Duration::from_secs(15);

/// Steps of connecting in progress in this process: id, deadline, what and robot.
type Pending = Vec<(u64, std::time::Instant, String, String)>;
static PENDING: std::sync::Mutex<Pending> = std::sync::Mutex::new(Vec::new());

/// Marks a step of connecting until dropped; a watchdog thread (one per process, started on
/// first use) ends the process with a one-line error (exit 1) when a step outlives
/// [`OPEN_DEADLINE`]. Setup only: it allocates.
struct Deadline(u64);

impl Deadline {
    fn start(robot: &str, what: impl Into<String>) -> Deadline {
        static WATCHDOG: std::sync::Once = std::sync::Once::new();
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        WATCHDOG.call_once(|| {
            // (If the thread cannot start, connecting goes on without the bound.)
            let _ = std::thread::Builder::new()
                .name("jservo-open-watchdog".into())
                .spawn(watch_pending);
        });
        let id = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        pending().push((
            id,
            std::time::Instant::now() + OPEN_DEADLINE,
            what.into(),
            robot.to_owned(),
        ));
        Deadline(id)
    }
}

impl Drop for Deadline {
    fn drop(&mut self) {
        pending().retain(|p| p.0 != self.0);
    }
}

fn pending() -> std::sync::MutexGuard<'static, Pending> {
    PENDING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn watch_pending() {
    loop {
        std::thread::sleep(Duration::from_millis(100));
        let late = pending()
            .iter()
            .find(|p| std::time::Instant::now() > p.1)
            .map(|p| (p.2.clone(), p.3.clone()));
        if let Some((what, robot)) = late {
            let program = std::env::args()
                .next()
                .map(|a| a.rsplit('/').next().unwrap_or("jservo").to_owned())
                .unwrap_or_else(|| "jservo".into());
            eprintln!(
                "{program}: error: {what} for robot `{robot}` has not finished in {} s: a \
                 shared-memory file of the robot is likely corrupt. Stop what runs for it \
                 (`jservo down --robot {robot}`) and start again: the first process to start \
                 clears the robot's shared memory",
                OPEN_DEADLINE.as_secs()
            );
            // Not `exit`: its handlers (iceoryx2's among them) may wait on a lock the wedged
            // open holds, and the process would hang in its own exit (seen: a `jservo status`
            // on a truncated segment ran past 90 s).
            // SAFETY: `_exit` ends the process at once; nothing is left to run.
            unsafe { libc::_exit(1) };
        }
    }
}

fn ipc_err(what: impl Into<String>, error: impl fmt::Debug) -> ConnectError {
    ConnectError::Ipc {
        what: what.into(),
        error: format!("{error:?}"),
    }
}

/// The connections of one process to one robot.
pub struct Connection {
    node: Node<Svc>,
    names: Names,
    /// Dead nodes whose stale resources were removed when connecting.
    pub cleaned_dead_nodes: u64,
}

impl Connection {
    /// A node named `<role>-<robot>`, after removing what killed processes left behind.
    pub fn new(names: &Names, role: &str) -> Result<Connection, ConnectError> {
        // iceoryx2's own diagnostics: warnings by default, more with IOX2_LOG_LEVEL=debug.
        set_log_level_from_env_or(LogLevel::Warn);
        // The user's own domain (files checked; iceoryx2's global configuration pinned to it,
        // so nothing is read from the working directory).
        let domain = crate::domain::domain(names).map_err(ConnectError::Domain)?;
        let _deadline = Deadline::start(names.robot(), "creating the iceoryx2 node");
        let name = NodeName::new(&names.node(role)).map_err(|e| ipc_err("node name", e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&domain.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| ipc_err("creating the iceoryx2 node", e))?;
        let cleaned = node.try_cleanup_dead_nodes().cleanups;
        // The node may just have created iceoryx2's management segment, `rw-rw-rw-`: close it.
        domain.check_files().map_err(ConnectError::Domain)?;
        Ok(Connection {
            node,
            names: names.clone(),
            cleaned_dead_nodes: cleaned,
        })
    }

    /// The robot's service names.
    pub fn names(&self) -> &Names {
        &self.names
    }

    /// The node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// Opens the blackboard `service`, creating it with `initial` if nobody has yet.
    pub fn blackboard<T>(
        &self,
        service: &str,
        initial: T,
    ) -> Result<BlackboardFactory<Svc, Key>, ConnectError>
    where
        T: ZeroCopySend + Copy + fmt::Debug + 'static,
    {
        let _deadline = Deadline::start(self.names.robot(), format!("opening {service}"));
        let name: ServiceName = service
            .try_into()
            .map_err(|e| ipc_err(format!("service name {service}"), e))?;
        let (mut last_open, mut last_create) = (String::new(), String::new());
        for _ in 0..400 {
            match self
                .node
                .service_builder(&name)
                .blackboard_opener::<Key>()
                .open()
            {
                Ok(f) => return Ok(f),
                Err(BlackboardOpenError::DoesNotExist) => {}
                // Transient while another process is creating or removing the service (both
                // sides start at once): retry, within the 2 s bound below.
                Err(
                    e @ (BlackboardOpenError::HangsInCreation
                    | BlackboardOpenError::IsMarkedForDestruction
                    | BlackboardOpenError::ServiceInCorruptedState
                    | BlackboardOpenError::InternalFailure),
                ) => last_open = format!("{e:?}"),
                Err(e) => return Err(ipc_err(format!("opening {service}"), e)),
            }
            // Many operators' clients may read the status at once (the defaults are 8 readers
            // and 20 nodes).
            let mut creator = self
                .node
                .service_builder(&name)
                .blackboard_creator::<Key>()
                .max_readers(MAX_CLIENTS)
                .max_nodes(2 * MAX_CLIENTS);
            for slot in 0..SLOTS as Key {
                creator = creator.add::<T>(slot, initial);
            }
            match creator.create() {
                Ok(f) => return Ok(f),
                Err(
                    e @ (BlackboardCreateError::AlreadyExists
                    | BlackboardCreateError::IsBeingCreatedByAnotherInstance
                    | BlackboardCreateError::ServiceInCorruptedState
                    | BlackboardCreateError::HangsInCreation),
                ) => last_create = format!("{e:?}"),
                Err(e) => return Err(ipc_err(format!("creating {service}"), e)),
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Err(ipc_err(
            format!("opening or creating {service} (2 s)"),
            format!("open: {last_open}, create: {last_create}"),
        ))
    }

    /// The single live writer of blackboard `service`, on the first free slot.
    pub fn writer<T: Stamped>(
        &self,
        factory: &BlackboardFactory<Svc, Key>,
        service: &str,
    ) -> Result<Writer<T>, ConnectError> {
        let _deadline = Deadline::start(self.names.robot(), format!("the writer of {service}"));
        let port = match factory.writer_builder().create() {
            Ok(w) => w,
            Err(WriterCreateError::ExceedsMaxSupportedWriters) => {
                return Err(ConnectError::AlreadyWritten {
                    service: service.to_owned(),
                })
            }
            Err(e) => return Err(ipc_err(format!("writer of {service}"), e)),
        };
        for key in 0..SLOTS as Key {
            // Taken and given back at once: only a writer killed mid-write keeps one.
            if port.entry::<T>(&key).is_ok() {
                return Ok(Writer {
                    port,
                    key,
                    epoch: crate::monotonic_ns(),
                    _value: std::marker::PhantomData,
                });
            }
        }
        Err(ipc_err(
            format!("writer of {service}"),
            format!(
                "all {SLOTS} slots are held by writers killed while writing; stop every jservo \
                 process of this robot once to reset the service"
            ),
        ))
    }

    /// A reader of blackboard `service`, following its newest writer.
    pub fn reader<T: Stamped>(
        &self,
        factory: &BlackboardFactory<Svc, Key>,
        service: &str,
    ) -> Result<Reader<T>, ConnectError> {
        let _deadline = Deadline::start(self.names.robot(), format!("the reader of {service}"));
        let port = factory
            .reader_builder()
            .create()
            .map_err(|e| ipc_err(format!("reader of {service}"), e))?;
        let entries = (0..SLOTS as Key)
            .map(|slot| port.entry::<T>(&slot))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| ipc_err(format!("entry of {service}"), e))?;
        let mut reader = Reader {
            entries,
            current: 0,
            _port: port,
        };
        reader.rescan();
        Ok(reader)
    }

    /// Opens blackboard `service` only if it exists (clients never create the daemon's
    /// services): `Ok(None)` when nobody has created it.
    pub fn open_blackboard(
        &self,
        service: &str,
    ) -> Result<Option<BlackboardFactory<Svc, Key>>, ConnectError> {
        let _deadline = Deadline::start(self.names.robot(), format!("opening {service}"));
        let name: ServiceName = service
            .try_into()
            .map_err(|e| ipc_err(format!("service name {service}"), e))?;
        match self
            .node
            .service_builder(&name)
            .blackboard_opener::<Key>()
            .open()
        {
            Ok(f) => Ok(Some(f)),
            Err(BlackboardOpenError::DoesNotExist) => Ok(None),
            Err(e) => Err(ipc_err(format!("opening {service}"), e)),
        }
    }

    /// The daemon's control server on `service` (creating the service).
    pub fn control_server(&self, service: &str) -> Result<ControlServer, ConnectError> {
        let _deadline = Deadline::start(self.names.robot(), format!("opening {service}"));
        let name: ServiceName = service
            .try_into()
            .map_err(|e| ipc_err(format!("service name {service}"), e))?;
        let factory = self
            .node
            .service_builder(&name)
            .request_response::<ControlRequest, ControlResponse>()
            .max_clients(MAX_CLIENTS)
            .max_nodes(2 * MAX_CLIENTS)
            .max_active_requests_per_client(4)
            .open_or_create()
            .map_err(|e| ipc_err(format!("creating {service}"), e))?;
        factory
            .server_builder()
            .create()
            .map_err(|e| ipc_err(format!("server of {service}"), e))
    }

    /// A client of the control server on `service`; `Ok(None)` when no daemon created it.
    pub fn control_client(&self, service: &str) -> Result<Option<ControlClient>, ConnectError> {
        let _deadline = Deadline::start(self.names.robot(), format!("opening {service}"));
        use iceoryx2::service::builder::request_response::RequestResponseOpenError;
        let name: ServiceName = service
            .try_into()
            .map_err(|e| ipc_err(format!("service name {service}"), e))?;
        let factory = match self
            .node
            .service_builder(&name)
            .request_response::<ControlRequest, ControlResponse>()
            .open()
        {
            Ok(f) => f,
            Err(RequestResponseOpenError::DoesNotExist) => return Ok(None),
            Err(e) => return Err(ipc_err(format!("opening {service}"), e)),
        };
        factory
            .client_builder()
            .create()
            .map(Some)
            .map_err(|e| ipc_err(format!("client of {service}"), e))
    }

    /// The event service `service`, opened or created.
    pub fn event(&self, service: &str) -> Result<EventFactory<Svc>, ConnectError> {
        let _deadline = Deadline::start(self.names.robot(), format!("opening {service}"));
        let name: ServiceName = service
            .try_into()
            .map_err(|e| ipc_err(format!("service name {service}"), e))?;
        let mut last = String::new();
        for _ in 0..400 {
            match self
                .node
                .service_builder(&name)
                .event()
                .event_id_max_value(EVENT_ID_MAX)
                .open_or_create()
            {
                Ok(f) => return Ok(f),
                Err(e) => last = format!("{e:?}"),
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Err(ipc_err(
            format!("opening or creating {service} (2 s)"),
            last,
        ))
    }

    /// A notifier on event service `factory`.
    pub fn notifier(&self, factory: &EventFactory<Svc>) -> Result<Notifier<Svc>, ConnectError> {
        let _deadline = Deadline::start(self.names.robot(), "creating a notifier");
        factory
            .notifier_builder()
            .create()
            .map_err(|e| ipc_err("creating a notifier", e))
    }

    /// A listener on event service `factory`.
    pub fn listener(&self, factory: &EventFactory<Svc>) -> Result<Listener<Svc>, ConnectError> {
        let _deadline = Deadline::start(self.names.robot(), "creating a listener");
        factory
            .listener_builder()
            .create()
            .map_err(|e| ipc_err("creating a listener", e))
    }
}

/// Wakes the listener(s) of a command event. Does not allocate after the first call per
/// connected listener.
pub fn notify(notifier: &Notifier<Svc>) {
    let _ = notifier.notify_with_custom_event_id(EventId::new(COMMAND_EVENT));
}

/// The listener's file descriptor, for [`crate::wait_readable`].
pub fn listener_fd(listener: &Listener<Svc>) -> i32 {
    // SAFETY: the descriptor is only polled, never closed, and only while the listener lives.
    unsafe { listener.file_descriptor().native_handle() }
}

/// Drains pending notifications without blocking.
pub fn drain(listener: &Listener<Svc>) {
    let _ = listener.try_wait(|_| {});
}
