//! `jservod`: the real-time control daemon.
//!
//! Start-up order, so that "running" in the status means a client can talk to it: the control
//! thread `jservo-rt` opens the robot's services (refusing if another daemon runs), then the
//! control server `jservo-control` creates the request service, and only then does the loop
//! start. The main thread prints what the loop reports through a wait-free ring, and on
//! SIGINT/SIGTERM (or after `--duration`) stops both, prints the summary and writes the `.hgrm`
//! files.

mod control;
mod live;
mod rt;
mod stats;

use std::ffi::OsString;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use clap::Parser;
use jservo_core::faults::Fault;
use jservo_core::health::Health;
use jservo_core::human::si;
use jservo_core::supervisor::{Event, Goal, LoopState};
use jservo_flags::{JservodArgs, LoopParts, UsageError, WithLoop};
use jservo_wire::alloc_count::CountingAlloc;
use jservo_wire::control::Status;
use jservo_wire::rt::RtOptions;
use jservo_wire::{monotonic_ns, outln, report, Names};

use rt::{Note, Setup};

/// Counts the control thread's allocations after warm-up (printed in the summary).
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// The one exit-code table (for jservod: 0 is a clean stop by SIGINT, SIGTERM or --duration;
/// 1 an IPC error, another jservod for the robot, a control thread that died).
const EXIT_CODES: &str = jservo_wire::exit::TABLE;

/// jservod: the real-time task-space controller with online Jacobian estimation.
///
/// Runs a fixed-rate loop (absolute deadlines on CLOCK_MONOTONIC) that reads the plant's newest
/// tip measurement from shared memory, updates the Jacobian estimate, and writes the joint-rate
/// command, with zero heap allocations per step. Under SCHED_FIFO with locked memory where the
/// system allows it (one warning per refusal otherwise). Start a plant with `jservo-plant sim`
/// for the same --robot, or both with `jservo up`. Ctrl-C stops it cleanly and prints the
/// summary and the timing statistics.
#[derive(Debug, Parser)]
#[command(name = "jservod", version, about, long_about, after_help = EXIT_CODES)]
struct Cli {
    #[command(flatten)]
    args: JservodArgs,
}

/// CPU seconds (user + system) this process has used.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage fills a zeroed struct.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

fn print_note(n: &Note) {
    let Note::Loop(e) = *n else {
        if let Note::Armed { step } = n {
            eprintln!(
                "jservod: warm-up done at step {step}; counting control-thread allocations from \
                 here"
            );
        }
        return;
    };
    match e {
        Event::PlantConnected { step, tip } => match tip {
            Some(t) => eprintln!(
                "jservod: plant connected at step {step}, tip [{:.4}, {:.4}, {:.4}]",
                t[0], t[1], t[2]
            ),
            None => eprintln!("jservod: plant connected at step {step}, no tip frame yet"),
        },
        Event::PlantLost { step } => {
            eprintln!("jservod: plant-lost at step {step}: no measurement, commanding zero rates")
        }
        Event::PlantBack { step } => eprintln!("jservod: plant back at step {step}, resuming"),
        Event::Rejected { step, why } => {
            eprintln!("jservod: measurement rejected at step {step}: {why}")
        }
        Event::EStop { step } => {
            eprintln!("jservod: e-stop at step {step}: zero rates until `jservo release`")
        }
        Event::StreamTimeout { step } => eprintln!(
            "jservod: the setpoint stream went silent (step {step}): holding where the tip is"
        ),
        Event::SensorLost { step } => eprintln!(
            "jservod: sensor-lost at step {step}: no tip frame for the sensor timeout, \
             commanding zero rates"
        ),
        Event::SensorBack { step } => {
            eprintln!("jservod: tip frames again at step {step}, resuming")
        }
        Event::PlantWatchdog { step } => {
            eprintln!("jservod: the plant reports its watchdog stopped the robot (step {step})")
        }
        Event::RobotFault { step, name } => eprintln!(
            "jservod: the robot stopped the motion itself (step {step}): {}",
            jservo_wire::robot_fault_text(&name)
        ),
        Event::EstimatorReset { total } => {
            eprintln!("jservod: estimator reset to its initial Jacobian ({total} so far)")
        }
        Event::Health { step, health } => match health {
            Health::Ok => eprintln!("jservod: estimator healthy again at step {step}"),
            Health::InnovationsHigh => eprintln!(
                "jservod: WARNING estimator unhealthy at step {step}: the tip frames keep \
                 disagreeing with the estimate (innovations high); do not trust the tip it \
                 reports"
            ),
            Health::Singular => eprintln!(
                "jservod: WARNING estimator unhealthy at step {step}: the estimated Jacobian has \
                 lost rank short of the goal; part of the task is out of reach"
            ),
        },
        Event::Progress {
            step,
            progress,
            cause,
        } => {
            if progress.failing() {
                eprintln!(
                    "jservod: WARNING the goal is not being reached at step {step}: the tip \
                     error {} (likely cause: {cause}); {}",
                    if progress == jservo_core::progress::Progress::Diverging {
                        "grows"
                    } else {
                        "stopped shrinking"
                    },
                    cause.advice()
                )
            } else {
                eprintln!("jservod: the goal is being reached again at step {step} ({progress})")
            }
        }
        Event::Applied { .. } => {}
    }
}

/// The faults file, opened to append (created `0600`), never through a planted symlink: for
/// the fault records and the crash record alike.
fn open_faults(file: &std::path::Path) -> std::io::Result<std::fs::File> {
    use std::os::unix::fs::OpenOptionsExt;
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW)
        .open(file)
}

/// Says a fault on stderr and appends it, with its history, to `file` (one JSON line).
fn record_fault<const N: usize>(f: &Fault<N>, file: &std::path::Path) {
    let at = f.history.iter().last().map_or(0, |s| s.time_ns);
    let history: Vec<serde_json::Value> = f
        .history
        .iter()
        .map(|s| {
            serde_json::json!({
                "step": s.step,
                "t_ms": (s.time_ns as f64 - at as f64) * 1e-6,
                "state": s.state.as_str(),
                "tip": s.tip,
                "target": s.target,
                "error_m": s.error_m,
                "omega": &s.omega[..],
            })
        })
        .collect();
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    let mut line = serde_json::json!({
        "time_unix_s": unix_s,
        "kind": f.kind.as_str(),
        "step": f.step,
        "recovery": f.kind.recovery(),
        "history": history,
    });
    let detail = jservo_wire::robot_fault_text(&f.detail);
    if !detail.is_empty() {
        line["detail"] = serde_json::json!(detail);
    }
    use std::io::Write;
    let written = open_faults(file).and_then(|mut fh| writeln!(fh, "{line}"));
    match written {
        Ok(()) => eprintln!(
            "jservod: FAULT {} at step {} ({}); the {} steps before it are in {}",
            f.kind,
            f.step,
            f.kind.recovery(),
            f.history.len(),
            file.display()
        ),
        Err(e) => eprintln!(
            "jservod: FAULT {} at step {} (cannot write {}: {e})",
            f.kind,
            f.step,
            file.display()
        ),
    }
}

fn describe(goal: &Goal) -> String {
    match goal {
        Goal::HoldStart => "holding the start position".to_owned(),
        Goal::Point(p) => format!("going to [{}, {}, {}]", p.x, p.y, p.z),
        Goal::Track(_) => "tracking the paper's path".to_owned(),
        Goal::Stream { .. } => "following a stream of setpoints".to_owned(),
    }
}

/// The daemon at the robot's joint count.
struct Daemon(JservodArgs);

impl WithLoop for Daemon {
    type Output = Result<()>;
    fn run<const N: usize, const M: usize>(self, parts: LoopParts<N, M>) -> Result<()> {
        run_loop(self.0, parts)
    }
}

fn run(args: JservodArgs) -> Result<()> {
    args.clone().with_loop(Daemon(args)).map_err(UsageError)?
}

/// The daemon, phase by phase: the recorder and the live view, the domain, the control
/// thread (opens the robot's services, then waits), the control server (creates the request
/// service), the go, the watch until a signal or `--duration`, the shutdown and the summary.
fn run_loop<const N: usize, const M: usize>(
    args: JservodArgs,
    parts: LoopParts<N, M>,
) -> Result<()> {
    let JservodArgs { shared, daemon } = args;
    let names = Names::new(&shared.robot)?;
    if daemon.tracking() && !parts.feedforward {
        eprintln!(
            "jservod: hint: {}; drop `--feedforward off` to remove the lag",
            jservo_core::controller::TRAILING_HINT
        );
    }
    let (workspace, goal, model) = (parts.workspace, parts.goal, parts.nominal.name());
    let listeners = Arc::new(jservo_wire::listen::Listeners::default());
    let (recording, record_tx) = Recording::start(&shared, &daemon, &parts, &listeners)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    let faults_file = open_domain(&names)?;
    let rt_stop = Arc::new(AtomicBool::new(false));
    let (channels, ends, server_ends) = wire_up::<N>(record_tx, &listeners);
    let claims = Arc::new(jservo_core::claims::Claims::default());
    let pacing = rt::Pacing {
        rt: RtOptions {
            disabled: shared.no_rt,
            priority: daemon.priority,
            cpu: daemon.cpu,
        },
        spin_ns: daemon.spin_us * 1000,
    };
    let live = Arc::new(rt::Live::default());
    let control = ControlThread::start(&names, parts, pacing, &rt_stop, &live, channels, &claims)?;
    let server = control::Server {
        names: names.clone(),
        workspace,
        rate_hz: f64::from(daemon.rate),
        pose: M == jservo_core::task::POSE_ROWS,
        controls: server_ends.controls,
        acks: server_ends.acks,
        claims,
        samples: server_ends.samples,
        stopped: None,
        stop: Arc::clone(&rt_stop),
        recorder: Arc::clone(&recording.recorder),
        record_config: Arc::clone(&recording.config),
    };
    let group = daemon.group.clone().map(|g| (g, daemon.group_may_command));
    let server = match start_server(server, group, &listeners) {
        Ok(s) => s,
        Err(e) => {
            control.abandon();
            bail!("the control server could not start: {e}");
        }
    };
    control.go()?;
    eprintln!(
        "jservod: robot `{}` ({model}, {N} joints) at {} Hz, estimator {}, {}; waiting for the \
         plant (jservo-plant sim {})",
        names.robot(),
        daemon.rate,
        daemon.control.estimator,
        describe(&goal),
        shared.to_flags().join(" ")
    );
    let started = Instant::now();
    let mut ends = ends;
    watch(
        &daemon,
        &stop,
        &control,
        &live,
        &mut ends,
        &faults_file,
        started,
    );
    rt_stop.store(true, Ordering::Relaxed);
    match server.join() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => eprintln!("jservod: warning: the control server failed: {e:#}"),
        Err(_) => eprintln!("jservod: warning: the control server panicked"),
    }
    let report = control.join()?;
    ends.drain(&faults_file);
    let outcome = recording.shut_down();
    summary(
        &daemon,
        &report,
        outcome.as_ref(),
        started.elapsed().as_secs_f64(),
    )
}

/// The recorder, its `/jservo/config` message, the live view and `--record`'s session.
struct Recording {
    recorder: Arc<jservo_record::recorder::Recorder>,
    config: Arc<dyn Fn() -> String + Send + Sync>,
    live: Option<live::Server>,
}

impl Recording {
    fn start<const N: usize, const M: usize>(
        shared: &jservo_flags::SharedArgs,
        daemon: &jservo_flags::DaemonArgs,
        parts: &LoopParts<N, M>,
        listeners: &jservo_wire::listen::Listeners,
    ) -> Result<(Recording, jservo_record::recorder::Tx<N>)> {
        let (recorder, record_tx) =
            jservo_record::recorder::Recorder::new::<N>().context("starting the recorder")?;
        let recorder = Arc::new(recorder);
        let config: Arc<dyn Fn() -> String + Send + Sync> = {
            let argv = JservodArgs {
                shared: shared.clone(),
                daemon: daemon.clone(),
            }
            .to_flags();
            let joints = parts.nominal.joint_names().to_vec();
            let units = parts.nominal.joint_units().to_vec();
            let (robot, rate) = (shared.robot.clone(), f64::from(daemon.rate));
            Arc::new(move || {
                jservo_record::codec::encode_config("jservod", &argv, &robot, &joints, &units, rate)
            })
        };
        let live = match &daemon.foxglove {
            Some(addr) => {
                let (server, sink) = live::start(addr, &shared.robot, Arc::clone(&listeners.live))?;
                recorder.add_sink(Box::new(sink));
                let host = addr.rsplit_once(':').map_or(addr.as_str(), |(h, _)| h);
                eprintln!(
                    "jservod: Foxglove live view on ws://{host}:{} (open it in the Foxglove app: \
                     Open connection → Foxglove WebSocket; at most {} clients, {} per user)",
                    server.port(),
                    live::MAX_CLIENTS,
                    live::MAX_PER_PEER,
                );
                Some(server)
            }
            None => None,
        };
        if let Some(path) = &daemon.record {
            let file = jservo_record::file::create(path).map_err(|e| anyhow!("--record: {e}"))?;
            recorder
                .start(jservo_record::recorder::Session {
                    path: path.clone(),
                    file,
                    config: config(),
                    start_ns: monotonic_ns(),
                    duration_ns: None,
                })
                .map_err(|e| {
                    // The file this start created holds nothing: it goes.
                    let _ = std::fs::remove_file(path);
                    anyhow!("--record: {e}")
                })?;
        }
        let recording = Recording {
            recorder,
            config,
            live,
        };
        Ok((recording, record_tx))
    }

    /// Ends the recording and the live view; what the recording holds.
    fn shut_down(self) -> Option<jservo_record::recorder::Outcome> {
        let outcome = self.recorder.shutdown();
        if let Some(server) = self.live {
            server.stop();
        }
        outcome
    }
}

/// Opens the robot's domain (clearing what dead processes left) and installs the last words
/// for a fatal signal, with their crash record in the faults file; returns that file.
fn open_domain(names: &Names) -> Result<std::path::PathBuf> {
    let robot = names.robot();
    let domain = jservo_wire::domain::domain(names).map_err(|e| anyhow!("{e}"))?;
    if domain.cleared() > 0 {
        eprintln!(
            "jservod: removed {} shared-memory files of robot `{robot}` that processes no \
             longer running had left",
            domain.cleared(),
        );
    }
    let faults_file = domain.faults_file();
    let record = open_faults(&faults_file);
    let recovery = format!(
        "none: the daemon died; the plant's watchdog stopped the robot. Restart with `jservo \
         up --robot {robot}`"
    );
    jservo_wire::fatal::install(
        "jservod",
        &format!(
            "the control loop is gone; the plant's watchdog stops the robot. Restart with \
             `jservo up --robot {robot}` (the stale shared memory is cleared by itself; \
             `jservo faults` keeps this crash)"
        ),
        record.ok().map(|f| (f, recovery.as_str())),
    );
    Ok(faults_file)
}

/// The main thread's ends of the control thread's rings.
struct MainEnds<const N: usize> {
    notes: rtrb::Consumer<Note>,
    faults: rtrb::Consumer<Fault<N>>,
}

impl<const N: usize> MainEnds<N> {
    /// Prints what the loop said and writes the faults it raised.
    fn drain(&mut self, faults_file: &std::path::Path) {
        while let Ok(n) = self.notes.pop() {
            print_note(&n);
        }
        while let Ok(f) = self.faults.pop() {
            record_fault(&f, faults_file);
        }
    }
}

/// The control server's ends.
struct ServerEnds {
    controls: rtrb::Producer<jservo_core::supervisor::ControlMsg>,
    acks: rtrb::Consumer<(u64, u64)>,
    samples: rtrb::Consumer<rt::Sample>,
}

/// Every ring between the control thread and the others.
fn wire_up<const N: usize>(
    record: jservo_record::recorder::Tx<N>,
    listeners: &Arc<jservo_wire::listen::Listeners>,
) -> (rt::Channels<N>, MainEnds<N>, ServerEnds) {
    let (notes_tx, notes) = rtrb::RingBuffer::<Note>::new(1024);
    // Faults are rare and large (their history): a short ring, drained with the notes.
    let (faults_tx, faults) = rtrb::RingBuffer::<Fault<N>>::new(16);
    let (controls_tx, controls_rx) = rtrb::RingBuffer::new(64);
    let (acks_tx, acks_rx) = rtrb::RingBuffer::new(64);
    // 16 s of samples at 1 kHz: the server drains every millisecond.
    let (samples_tx, samples_rx) = rtrb::RingBuffer::<rt::Sample>::new(16_384);
    let channels = rt::Channels {
        notes: notes_tx,
        controls: controls_rx,
        acks: acks_tx,
        faults: faults_tx,
        samples: samples_tx,
        record,
        listeners: Arc::clone(listeners),
    };
    let server = ServerEnds {
        controls: controls_tx,
        acks: acks_rx,
        samples: samples_rx,
    };
    (channels, MainEnds { notes, faults }, server)
}

/// The control thread `jservo-rt`, from opening the robot's services to its report.
struct ControlThread<const N: usize> {
    handle: std::thread::JoinHandle<Option<rt::Report<N>>>,
    setup: mpsc::Receiver<Setup>,
    go: mpsc::Sender<bool>,
}

impl<const N: usize> ControlThread<N> {
    /// Starts it: it opens the robot's services (refusing if another daemon runs), says so,
    /// and waits for the go.
    fn start<const M: usize>(
        names: &Names,
        parts: LoopParts<N, M>,
        pacing: rt::Pacing,
        stop: &Arc<AtomicBool>,
        live: &Arc<rt::Live>,
        channels: rt::Channels<N>,
        claims: &Arc<jservo_core::claims::Claims>,
    ) -> Result<ControlThread<N>> {
        let (setup_tx, setup) = mpsc::channel();
        let (go, go_rx) = mpsc::channel::<bool>();
        let (names, stop, live) = (names.clone(), Arc::clone(stop), Arc::clone(live));
        let claims = Arc::clone(claims);
        let handle = std::thread::Builder::new()
            .name("jservo-rt".into())
            .spawn(move || {
                let ports = match rt::Ports::open(&names) {
                    Ok(p) => p,
                    Err(e) => {
                        let _ = setup_tx.send(Setup::Failed(format!("{e:#}")));
                        return None;
                    }
                };
                let _ = setup_tx.send(Setup::Opened);
                if go_rx.recv() != Ok(true) {
                    return None;
                }
                let sup = parts
                    .supervisor(ports.epoch(), monotonic_ns())
                    .with_claims(claims);
                Some(rt::run(sup, ports, pacing, stop, live, channels, setup_tx))
            })
            .context("starting the control thread")?;
        match setup.recv() {
            Ok(Setup::Opened) => Ok(ControlThread { handle, setup, go }),
            Ok(Setup::Failed(e)) => {
                let _ = handle.join();
                bail!("{e}");
            }
            _ => bail!("the control thread died during setup"),
        }
    }

    /// Starts the loop; says what its real-time setup refused.
    fn go(&self) -> Result<()> {
        let _ = self.go.send(true);
        match self.setup.recv() {
            Ok(Setup::Ready { warnings, cleaned }) => {
                if cleaned > 0 {
                    eprintln!("jservod: removed stale resources of {cleaned} dead process(es)");
                }
                for w in warnings {
                    eprintln!("jservod: warning: {w}");
                }
                Ok(())
            }
            _ => bail!("the control thread died during setup"),
        }
    }

    /// Ends it before it started the loop.
    fn abandon(self) {
        let _ = self.go.send(false);
        let _ = self.handle.join();
    }

    /// Waits for its end; its report.
    fn join(self) -> Result<rt::Report<N>> {
        self.handle
            .join()
            .map_err(|_| {
                anyhow!(
                    "the control thread panicked (its message is above); it sent the robot a \
                     final zero-rate hold first"
                )
            })?
            .ok_or_else(|| anyhow!("the control thread ended without a report"))
    }
}

/// Starts the control server thread `jservo-control`: it creates the request service (and
/// `--group`'s operators' socket) and serves until the stop flag; the error if it cannot start.
fn start_server(
    server: control::Server,
    group: Option<(String, bool)>,
    listeners: &Arc<jservo_wire::listen::Listeners>,
) -> Result<std::thread::JoinHandle<Result<()>>, String> {
    let (started_tx, started) = mpsc::channel();
    let listeners = Arc::clone(listeners);
    let thread = std::thread::Builder::new()
        .name("jservo-control".into())
        .spawn(move || -> Result<()> {
            let (conn, port) = match control::Server::open(&server.names) {
                Ok(p) => p,
                Err(e) => {
                    let _ = started_tx.send(Err(format!("{e:#}")));
                    return Ok(());
                }
            };
            let ops = match &group {
                None => None,
                Some((g, may_command)) => {
                    let stats = Arc::clone(&listeners.operators);
                    let stop = Arc::clone(&server.stop);
                    match control::Server::operators(&conn, g, *may_command, stats, stop) {
                        Ok(o) => Some(o),
                        Err(e) => {
                            let _ = started_tx.send(Err(format!("{e:#}")));
                            return Ok(());
                        }
                    }
                }
            };
            if let (Some(o), Some((g, _))) = (&ops, &group) {
                eprintln!(
                    "jservod: operators of group {g} may {} through {} (JSERVO_OWNER={} jservo \
                     status --robot {}; at most {} connections, {} per user)",
                    if o.may_command {
                        "read the status and command"
                    } else {
                        "read the status"
                    },
                    o.path.display(),
                    jservo_wire::domain::uid(),
                    server.names.robot(),
                    jservo_wire::operators::MAX_PEERS,
                    jservo_wire::operators::MAX_PER_USER,
                );
            }
            let _ = started_tx.send(Ok(()));
            let _conn = conn;
            server.run(port, ops)
        })
        .map_err(|e| format!("cannot start its thread: {e}"))?;
    match started.recv() {
        Ok(Ok(())) => Ok(thread),
        failed => {
            let _ = thread.join();
            Err(failed.map_or_else(|_| "it died".to_owned(), |r| r.unwrap_err()))
        }
    }
}

/// The main thread while the loop runs: prints the loop's notes and writes its faults, says
/// the progress once a second with `--progress`, until a signal, `--duration` or the loop's
/// end.
fn watch<const N: usize>(
    daemon: &jservo_flags::DaemonArgs,
    stop: &AtomicBool,
    control: &ControlThread<N>,
    live: &rt::Live,
    ends: &mut MainEnds<N>,
    faults_file: &std::path::Path,
    started: Instant,
) {
    let limit = daemon.duration.map(Duration::from_secs_f64);
    let mut next_progress = 1.0;
    while !stop.load(Ordering::Relaxed) && !control.handle.is_finished() {
        ends.drain(faults_file);
        let t = started.elapsed().as_secs_f64();
        if daemon.progress && t >= next_progress {
            next_progress += 1.0;
            let state = live.state();
            if state == LoopState::WaitingForPlant {
                eprintln!("jservod: t = {t:5.1} s  {state}");
            } else {
                eprintln!(
                    "jservod: t = {t:5.1} s  {:<17} error {}",
                    state.as_str(),
                    si(live.error(), "m")
                );
            }
        }
        if limit.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The shutdown summary on stdout, and the JSON and `.hgrm` files if asked for.
fn summary<const N: usize>(
    daemon: &jservo_flags::DaemonArgs,
    report: &rt::Report<N>,
    recording: Option<&jservo_record::recorder::Outcome>,
    uptime: f64,
) -> Result<()> {
    let st = Status::from_loop(&report.status, monotonic_ns());
    print_summary(&st, report, recording, uptime)?;
    let cpu = cpu_seconds();
    outln!(
        "cpu use               {:.1} % of one core ({cpu:.2} s)",
        100.0 * cpu / uptime
    );
    summary_files(daemon, &st, report, recording, uptime, cpu)
}

/// The summary for people.
fn print_summary<const N: usize>(
    st: &Status,
    report: &rt::Report<N>,
    recording: Option<&jservo_record::recorder::Outcome>,
    uptime: f64,
) -> Result<()> {
    let c = &report.status.counters;
    outln!(
        "jservod: stopped after {uptime:.1} s, {}{} with goal {} ({:.1} s old); the robot was \
         sent a final zero-rate hold",
        st.state_name(),
        st.stopped_step().map_or(String::new(), |s| format!(
            " (e-stop latched since step {s})"
        )),
        st.goal().map_or("?", |g| g.as_str()),
        st.goal_age_s
    );
    outln!();
    jservo_wire::out!("{}", stats::table(&report.timing));
    outln!();
    outln!("steps                 {}", c.steps);
    outln!("overruns              {}", c.overruns);
    outln!("missed measurements   {}", c.misses);
    outln!("rejected measurements {}", c.rejected);
    outln!("plant losses          {}", c.losses);
    outln!("estimator updates     {}", c.updates);
    outln!("estimator resets      {}", c.resets);
    outln!(
        "estimator rejections  {} (frames refused as outliers)",
        st.estimator_rejections
    );
    outln!(
        "frames                {} used, {} dropped, {} unaligned",
        st.frames_used,
        st.frames_dropped,
        st.frames_unaligned
    );
    outln!(
        "sensor noise σ        {} (as the estimator works with it)",
        si(st.sensor_sigma_m, "m")
    );
    let health = st.health().unwrap_or(Health::Ok);
    if health == Health::Ok && st.unhealthy_s == 0.0 {
        outln!("estimator health      ok");
    } else {
        outln!(
            "estimator health      {}{health} ({:.1} s unhealthy in all)",
            if health == Health::Ok {
                ""
            } else {
                "UNHEALTHY "
            },
            st.unhealthy_s
        );
    }
    outln!("final state           {}", st.state_name());
    outln!(
        "goal                  {} for {:.1} s",
        st.goal().map_or("?", |g| g.as_str()),
        st.goal_age_s
    );
    let v3 = |v: &[f64; 3]| format!("[{:.5}, {:.5}, {:.5}]", v[0], v[1], v[2]);
    outln!("final tip             {}", v3(&st.tip));
    outln!("final target          {}", v3(&st.target));
    outln!("final error           {}", si(st.error_m, "m"));
    if let Some((_, _, angle)) = st.orientations() {
        outln!("final turn error      {angle:.3e} rad (the pose task's orientation)");
    }
    match st.steady_rms_error() {
        Some(rms) => outln!(
            "steady rms error      {} (from {} s after the goal was set)",
            si(rms, "m"),
            st.settle_s
        ),
        None => outln!(
            "steady rms error      - (the goal is younger than {} s)",
            st.settle_s
        ),
    }
    match report.allocations {
        Some((a, f)) => {
            outln!("rt allocations        {a} allocs, {f} frees after warm-up");
            let (ra, rf) = report.reconnect_allocations;
            if ra + rf > 0 {
                outln!(
                    "                      ({ra} allocs, {rf} frees more in steps without a \
                     plant's answer: iceoryx2's notifier dropping or adding a listener)"
                );
            }
        }
        None => outln!("rt allocations        not measured (warm-up not reached)"),
    }
    if let Some(o) = recording {
        outln!("recording             {}", o.describe());
    }
    Ok(())
}

/// `--summary-json` and `--hgrm-dir`.
fn summary_files<const N: usize>(
    daemon: &jservo_flags::DaemonArgs,
    st: &Status,
    report: &rt::Report<N>,
    recording: Option<&jservo_record::recorder::Outcome>,
    uptime: f64,
    cpu: f64,
) -> Result<()> {
    if let Some(path) = &daemon.summary_json {
        let series: serde_json::Map<String, serde_json::Value> = report
            .timing
            .series()
            .iter()
            .map(|(file, _, h)| {
                (
                    file.to_string(),
                    report::series(&jservo_wire::hist::report(h)),
                )
            })
            .collect();
        let mut doc = report::status(st);
        let extra = serde_json::json!({
            "series": series,
            "rt_allocations": report.allocations.map(|(a, f)| serde_json::json!({"allocs": a, "frees": f})),
            "rt_reconnect_allocations": {"allocs": report.reconnect_allocations.0, "frees": report.reconnect_allocations.1},
            "uptime_s": uptime,
            "cpu_s": cpu,
            "spin_us": daemon.spin_us,
            "recording": recording.map(|o| serde_json::json!({
                "path": o.path, "steps": o.steps, "dropped": o.dropped,
                "file_bytes": o.file_bytes, "json_bytes": o.json_bytes,
                "writer_cpu_s": o.writer_cpu_s, "error": o.error,
            })),
        });
        for (k, v) in extra.as_object().expect("an object") {
            doc[k] = v.clone();
        }
        jservo_wire::files::write_atomically(path, doc.to_string().as_bytes(), 0o644)?;
    }
    if let Some(dir) = &daemon.hgrm_dir {
        let files = stats::write_hgrm(&report.timing, dir)
            .with_context(|| format!("writing histograms to {}", dir.display()))?;
        for f in files {
            outln!("wrote {}", f.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    use jservo_wire::exit;
    let mut cli = Cli::parse();
    if let Err(e) = jservo_wire::operators::check_environment() {
        eprintln!("jservod: error: {e}");
        return ExitCode::from(exit::USAGE);
    }
    if let Some(file) = cli.args.shared.config.clone() {
        let tail: Vec<OsString> = std::env::args_os().skip(1).collect();
        cli.args = jservo_flags::config::parse_with_file("jservod", &tail, &file)
            .unwrap_or_else(|e| e.exit());
    }
    jservo_flags::exit_code("jservod", run(cli.args))
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_core::defaults;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("jservod").chain(args.iter().copied()))
    }

    #[test]
    fn defaults_and_flags() {
        let c = parse(&[]).unwrap().args;
        assert_eq!(
            (c.daemon.rate, c.daemon.priority, c.daemon.lost_after),
            (1000, 80, 20)
        );
        assert_eq!(c.daemon.control.estimator, defaults::ESTIMATOR);
        let c = parse(&["--goto", "1,0.75,0.25", "--kp", "1,2,3", "--robot", "r1"])
            .unwrap()
            .args;
        assert_eq!(c.daemon.goto, Some([1.0, 0.75, 0.25]));
        assert_eq!(c.daemon.control.kp, Some([1.0, 2.0, 3.0]));
        assert_eq!(
            parse(&["--kp", "0.5"]).unwrap().args.daemon.control.kp,
            Some([0.5; 3])
        );
        assert!(parse(&["--track", "paper"]).unwrap().args.daemon.tracking());
    }

    #[test]
    fn bad_flags_are_refused() {
        for args in [
            &["--rate", "10"][..],
            &["--rate", "20000"],
            &["--priority", "0"],
            &["--priority", "100"],
            &["--goto", "1,2"],
            &["--goto", "nan,0,0"],
            &["--kp", "-1"],
            &["--kp", "1,inf,1"],
            &["--estimator", "ekf"],
            &["--goto", "1,0,0.3", "--track", "paper"],
            &["--max-rate", "0"],
            &["--lost-after", "0"],
            &["--duration", "1e300"],
            &["--robot", "bad/name"],
            &["--filter-bound", "0.5"],
        ] {
            assert!(parse(args).is_err(), "{args:?}");
        }
    }
}
