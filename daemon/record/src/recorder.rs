//! The recorder: the control thread copies each step into a preallocated wait-free ring
//! ([`Tx`]); the thread `jservo-record` drains the rings, encodes and writes the file, and
//! hands every message to live sinks (the Foxglove server). A full ring drops the record and
//! counts it, never blocks the loop.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use crate::channels::Topic;
use crate::codec::{encode_control, encode_event, encode_step};
use crate::file::Writer;
use crate::{ControlRecord, EventRecord, Step};

/// Steps the ring holds: 8 s at 1 kHz, far more than the writer ever falls behind.
pub const STEP_RING: usize = 8192;
/// Changes and events the rings hold.
pub const SMALL_RING: usize = 512;

#[derive(Default)]
struct Shared {
    /// Whether the loop should push records (a session or a live sink wants them).
    on: AtomicBool,
    /// Records the loop could not push (ring full) since the session started.
    dropped: AtomicU64,
    /// The [`RecorderState`] code.
    state: AtomicU8,
}

/// What the recorder is doing, as the status shows it (`jservo record` watches it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecorderState {
    /// No recording (none yet, or the last one ended well).
    Idle = 0,
    /// Writing a file.
    Writing = 1,
    /// The last recording ended because a write failed (a full disk, an I/O error); what
    /// the file holds was counted from the file itself.
    Failed = 2,
}

impl RecorderState {
    /// From its code (an unknown code is `Idle`).
    pub fn from_code(c: u32) -> RecorderState {
        match c {
            1 => RecorderState::Writing,
            2 => RecorderState::Failed,
            _ => RecorderState::Idle,
        }
    }
}

/// One ring of the control thread's end: a push never blocks; a full ring drops the record
/// and counts it.
pub struct Lane<T> {
    ring: rtrb::Producer<T>,
    shared: Arc<Shared>,
}

impl<T> Lane<T> {
    /// Pushes `v` (counted as dropped if the ring is full).
    pub fn push(&mut self, v: T) {
        if self.ring.push(v).is_err() {
            self.shared.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The control thread's end: pushes without allocating, locking or blocking. The lanes are
/// separate fields so that one step can push changes and events from different closures.
pub struct Tx<const N: usize> {
    /// Steps.
    pub steps: Lane<Step<N>>,
    /// Applied changes.
    pub controls: Lane<ControlRecord>,
    /// Events.
    pub events: Lane<EventRecord>,
    shared: Arc<Shared>,
}

impl<const N: usize> Tx<N> {
    /// Whether anybody wants records now (one relaxed load).
    #[inline]
    pub fn on(&self) -> bool {
        self.shared.on.load(Ordering::Relaxed)
    }

    /// What the recorder is doing (one relaxed load), for the status.
    #[inline]
    pub fn state(&self) -> RecorderState {
        RecorderState::from_code(u32::from(self.shared.state.load(Ordering::Relaxed)))
    }
}

/// Where the messages of every step go besides the file (e.g. a Foxglove server). Called on
/// the recorder's thread.
pub trait Sink: Send {
    /// One message.
    fn message(&mut self, topic: Topic, log_time: u64, json: &str);
}

/// One recording to a file.
pub struct Session {
    /// Where (for the report).
    pub path: PathBuf,
    /// The file, created by the caller.
    pub file: File,
    /// The `/jservo/config` message.
    pub config: String,
    /// Its time: now on the loop's clock, ns.
    pub start_ns: u64,
    /// Record this long from the moment the file is ready, ns (None: until shutdown or
    /// [`Recorder::stop`]); the recording ends with the first step that ran after it.
    pub duration_ns: Option<u64>,
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// The file.
    pub path: PathBuf,
    /// Steps written.
    pub steps: u64,
    /// First and last step written.
    pub first_step: Option<u64>,
    /// Last step written.
    pub last_step: Option<u64>,
    /// Records lost to a full ring.
    pub dropped: u64,
    /// Changes and events written.
    pub controls: u64,
    /// Events written.
    pub events: u64,
    /// JSON bytes before compression.
    pub json_bytes: u64,
    /// File size.
    pub file_bytes: u64,
    /// CPU time the writer thread spent on this recording, s.
    pub writer_cpu_s: f64,
    /// Why the file could not be written to the end (None: it was).
    pub error: Option<String>,
}

impl Outcome {
    /// The summary metadata of the file.
    fn metadata(&self) -> BTreeMap<String, String> {
        let opt = |v: Option<u64>| v.map_or_else(|| "none".to_owned(), |v| v.to_string());
        BTreeMap::from([
            ("steps".to_owned(), self.steps.to_string()),
            ("first_step".to_owned(), opt(self.first_step)),
            ("last_step".to_owned(), opt(self.last_step)),
            ("dropped".to_owned(), self.dropped.to_string()),
            ("controls".to_owned(), self.controls.to_string()),
            ("events".to_owned(), self.events.to_string()),
            ("json_bytes".to_owned(), self.json_bytes.to_string()),
            (
                "writer_cpu_s".to_owned(),
                format!("{:.3}", self.writer_cpu_s),
            ),
        ])
    }

    /// One line for a log.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "recorded {} steps to {} ({:.1} MB, {} records dropped, writer CPU {:.2} s)",
            self.steps,
            self.path.display(),
            self.file_bytes as f64 / 1e6,
            self.dropped,
            self.writer_cpu_s
        );
        if let Some(e) = &self.error {
            s.push_str(&format!("; the file is incomplete: {e}"));
        }
        s
    }
}

enum Cmd {
    Start(Session, mpsc::Sender<Result<(), String>>),
    Stop(mpsc::Sender<Option<Outcome>>),
    Sink(Box<dyn Sink>),
    Quit(mpsc::Sender<Option<Outcome>>),
}

/// The non-real-time side: owns the writer thread.
pub struct Recorder {
    cmds: mpsc::Sender<Cmd>,
    thread: std::sync::Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// CLOCK_REALTIME − CLOCK_MONOTONIC now, ns.
fn wall_minus_monotonic_ns() -> u64 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    wall.saturating_sub(jservo_wire::monotonic_ns())
}

fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to fill; the clock id is a constant the kernel knows.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

struct Active {
    writer: Option<Writer>,
    outcome: Outcome,
    until_ns: Option<u64>,
    cpu_at_start: f64,
    error: Option<String>,
}

impl Active {
    fn write(&mut self, topic: Topic, t: u64, json: &str) {
        if let Some(w) = self.writer.as_mut() {
            if let Err(e) = w.write(topic, t, json) {
                self.error = Some(e.to_string());
                self.writer = None;
            }
        }
    }

    fn finish(mut self, dropped: u64) -> Outcome {
        let mut o = std::mem::replace(&mut self.outcome, empty_outcome(PathBuf::new()));
        o.dropped = dropped;
        o.writer_cpu_s = thread_cpu_s() - self.cpu_at_start;
        if let Some(w) = self.writer.take() {
            o.json_bytes = w.json_bytes;
            if let Err(e) = w.finish(o.metadata()) {
                self.error = Some(e.to_string());
            }
        }
        o.file_bytes = std::fs::metadata(&o.path).map_or(0, |m| m.len());
        if let Some(e) = self.error {
            // What is on disk, counted from the file itself (steps handed to the writer
            // after the last chunk that reached the disk are not there).
            let (steps, first, last) = steps_in(&o.path);
            o.steps = steps;
            o.first_step = first;
            o.last_step = last;
            if steps == 0 {
                // Nothing of use reached the disk: the file goes.
                let _ = std::fs::remove_file(&o.path);
                o.error = Some(format!(
                    "{e}; nothing reached the disk, so the file was removed"
                ));
                o.file_bytes = 0;
            } else {
                o.error = Some(e);
            }
        }
        o
    }
}

/// How many steps the recording at `path` holds, read back from the file (a file cut short is
/// read to its last whole chunk), with the first and last.
fn steps_in(path: &std::path::Path) -> (u64, Option<u64>, Option<u64>) {
    let Ok(rec) = crate::file::Recording::open(path) else {
        return (0, None, None);
    };
    let (mut n, mut first, mut last) = (0u64, None, None);
    let _ = rec.for_each(|topic, _, v| -> Result<(), crate::file::FileError> {
        if topic == Topic::State {
            n += 1;
            let step = v["step"].as_u64();
            if first.is_none() {
                first = step;
            }
            last = step.or(last);
        }
        Ok(())
    });
    (n, first, last)
}

fn empty_outcome(path: PathBuf) -> Outcome {
    Outcome {
        path,
        steps: 0,
        first_step: None,
        last_step: None,
        dropped: 0,
        controls: 0,
        events: 0,
        json_bytes: 0,
        file_bytes: 0,
        writer_cpu_s: 0.0,
        error: None,
    }
}

impl Recorder {
    /// A recorder and the control thread's end of its rings (allocated here, once).
    pub fn new<const N: usize>() -> std::io::Result<(Recorder, Tx<N>)> {
        let (steps_tx, steps) = rtrb::RingBuffer::<Step<N>>::new(STEP_RING);
        let (controls_tx, controls) = rtrb::RingBuffer::<ControlRecord>::new(SMALL_RING);
        let (events_tx, events) = rtrb::RingBuffer::<EventRecord>::new(SMALL_RING);
        let shared = Arc::new(Shared::default());
        let (cmds, rx) = mpsc::channel::<Cmd>();
        let mut worker = Worker {
            steps,
            controls,
            events,
            active: None,
            sinks: Vec::new(),
            buf: String::with_capacity(4096),
            // Message times are wall-clock (what Foxglove shows); the messages keep the
            // loop's CLOCK_MONOTONIC stamps.
            offset: wall_minus_monotonic_ns(),
            shared: Arc::clone(&shared),
            ended: None,
        };
        let thread = std::thread::Builder::new()
            .name("jservo-record".into())
            .spawn(move || worker.run(&rx))?;
        Ok((
            Recorder {
                cmds,
                thread: std::sync::Mutex::new(Some(thread)),
            },
            Tx {
                steps: Lane {
                    ring: steps_tx,
                    shared: Arc::clone(&shared),
                },
                controls: Lane {
                    ring: controls_tx,
                    shared: Arc::clone(&shared),
                },
                events: Lane {
                    ring: events_tx,
                    shared: Arc::clone(&shared),
                },
                shared,
            },
        ))
    }

    /// Starts writing `session`; refused while another recording runs.
    pub fn start(&self, session: Session) -> Result<(), String> {
        let (tx, rx) = mpsc::channel();
        self.cmds
            .send(Cmd::Start(session, tx))
            .map_err(|_| "the recorder thread has stopped".to_owned())?;
        rx.recv()
            .map_err(|_| "the recorder thread has stopped".to_owned())?
    }

    /// Adds a live sink: every step's messages go to it from now on.
    pub fn add_sink(&self, sink: Box<dyn Sink>) {
        let _ = self.cmds.send(Cmd::Sink(sink));
    }

    /// Ends the current recording (after writing what the rings hold) and says what it holds.
    pub fn stop(&self) -> Option<Outcome> {
        let (tx, rx) = mpsc::channel();
        self.cmds.send(Cmd::Stop(tx)).ok()?;
        rx.recv().ok().flatten()
    }

    /// Ends the recording and the thread.
    pub fn shutdown(&self) -> Option<Outcome> {
        let (tx, rx) = mpsc::channel();
        let out = match self.cmds.send(Cmd::Quit(tx)) {
            Ok(()) => rx.recv().ok().flatten(),
            Err(_) => None,
        };
        let thread = self.thread.lock().ok().and_then(|mut t| t.take());
        if let Some(t) = thread {
            let _ = t.join();
        }
        out
    }
}

/// The recorder thread's state: the rings' consuming ends, the recording being written, the
/// live sinks.
struct Worker<const N: usize> {
    steps: rtrb::Consumer<Step<N>>,
    controls: rtrb::Consumer<ControlRecord>,
    events: rtrb::Consumer<EventRecord>,
    active: Option<Active>,
    sinks: Vec<Box<dyn Sink>>,
    buf: String,
    /// CLOCK_REALTIME − CLOCK_MONOTONIC, ns: added to message times.
    offset: u64,
    shared: Arc<Shared>,
    /// A recording that ended by itself (its duration, or a failed write), until someone
    /// asks ([`Recorder::stop`]).
    ended: Option<Outcome>,
}

impl<const N: usize> Worker<N> {
    /// Serves `cmds` and drains the rings until told to quit (or the recorder is dropped).
    fn run(&mut self, cmds: &mpsc::Receiver<Cmd>) {
        loop {
            match cmds.try_recv() {
                Ok(Cmd::Start(s, reply)) => {
                    let _ = reply.send(self.start(s));
                    continue;
                }
                Ok(Cmd::Stop(reply)) => {
                    self.set_on(!self.sinks.is_empty());
                    self.drain();
                    let _ = reply.send(self.finish());
                    continue;
                }
                Ok(Cmd::Sink(s)) => {
                    self.sinks.push(s);
                    self.set_on(true);
                    continue;
                }
                Ok(Cmd::Quit(reply)) => {
                    self.set_on(false);
                    self.drain();
                    let _ = reply.send(self.finish());
                    return;
                }
                Err(mpsc::TryRecvError::Disconnected) => {
                    let _ = self.finish();
                    return;
                }
                Err(mpsc::TryRecvError::Empty) => {}
            }
            let n = self.drain();
            if self.active.as_ref().is_some_and(|a| a.until_ns == Some(0)) {
                // The session reached its end time.
                self.set_on(!self.sinks.is_empty());
                self.ended = self.finish();
            }
            if self.active.as_ref().is_some_and(|a| a.error.is_some()) {
                // A write failed: the recording ends now, and says so at once.
                self.set_on(!self.sinks.is_empty());
                if let Some(o) = self.finish() {
                    eprintln!("jservod: recording failed: {}", o.describe());
                    self.ended = Some(o);
                }
            }
            if n == 0 {
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    }

    fn set_on(&self, on: bool) {
        self.shared.on.store(on, Ordering::Relaxed);
    }

    fn start(&mut self, s: Session) -> Result<(), String> {
        if self.active.is_some() {
            return Err("a recording is already running".into());
        }
        // Records pushed for the live sinks before the session are written to it too; stale
        // ones from an earlier session are not.
        if self.sinks.is_empty() {
            while self.steps.pop().is_ok() {}
            while self.controls.pop().is_ok() {}
            while self.events.pop().is_ok() {}
        }
        self.shared.dropped.store(0, Ordering::Relaxed);
        self.ended = None;
        let w = Writer::create(s.file, &s.config, s.start_ns + self.offset)
            .map_err(|e| e.to_string())?;
        self.shared
            .state
            .store(RecorderState::Writing as u8, Ordering::Relaxed);
        self.active = Some(Active {
            writer: Some(w),
            outcome: empty_outcome(s.path),
            until_ns: s
                .duration_ns
                .map(|d| jservo_wire::monotonic_ns() + d.max(1)),
            cpu_at_start: thread_cpu_s(),
            error: None,
        });
        self.set_on(true);
        Ok(())
    }

    /// Ends the running recording, if any; or hands over the one that ended by itself.
    fn finish(&mut self) -> Option<Outcome> {
        let dropped = self.shared.dropped.swap(0, Ordering::Relaxed);
        let Some(a) = self.active.take() else {
            return self.ended.take();
        };
        let o = a.finish(dropped);
        let state = if o.error.is_some() {
            RecorderState::Failed
        } else {
            RecorderState::Idle
        };
        self.shared.state.store(state as u8, Ordering::Relaxed);
        Some(o)
    }

    /// Writes what the rings hold; returns how many records it took.
    fn drain(&mut self) -> usize {
        let Worker {
            steps,
            controls,
            events,
            active,
            sinks,
            buf,
            offset,
            ..
        } = self;
        let offset = *offset;
        let mut n = 0;
        // Changes first: each took effect in a step that is in the step ring or already
        // written.
        // One encoded change or event to the file (counted) and to every sink.
        let mut deliver = |topic: Topic,
                           t: u64,
                           buf: &str,
                           active: &mut Option<Active>,
                           count: fn(&mut Outcome) -> &mut u64| {
            if let Some(a) = active.as_mut() {
                *count(&mut a.outcome) += 1;
                a.write(topic, t, buf);
            }
            for s in sinks.iter_mut() {
                s.message(topic, t, buf);
            }
        };
        while let Ok(c) = controls.pop() {
            n += 1;
            encode_control(&c, buf);
            deliver(Topic::Control, c.time_ns + offset, buf, active, |o| {
                &mut o.controls
            });
        }
        while let Ok(e) = events.pop() {
            n += 1;
            encode_event(&e, buf);
            deliver(Topic::Event, e.time_ns + offset, buf, active, |o| {
                &mut o.events
            });
        }
        while let Ok(step) = steps.pop() {
            n += 1;
            if let Some(a) = active.as_mut() {
                if a.until_ns.is_some_and(|u| u != 0 && step.wake_ns >= u) {
                    a.until_ns = Some(0);
                }
            }
            let writing = active
                .as_ref()
                .is_some_and(|a| a.until_ns != Some(0) && a.error.is_none());
            if !writing && sinks.is_empty() {
                continue;
            }
            if let Some(a) = active.as_mut().filter(|_| writing) {
                a.outcome.steps += 1;
                a.outcome.first_step.get_or_insert(step.step);
                a.outcome.last_step = Some(step.step);
            }
            let t = step.wake_ns + offset;
            encode_step(&step, buf, |topic, json| {
                if writing {
                    if let Some(a) = active.as_mut() {
                        a.write(topic, t, json);
                    }
                }
                for s in sinks.iter_mut() {
                    s.message(topic, t, json);
                }
            });
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_core::estimator::EstimatorKind;
    use jservo_core::offline::{self, Scenario, SimSpec};

    fn a_step() -> Step<8> {
        let mut sup =
            offline::supervisor(&SimSpec::paper(Scenario::Regulation, EstimatorKind::Stkf))
                .unwrap();
        let out = sup.step(1_000_000, None, [], |_| {});
        Step::capture(
            &sup,
            &sup.status(),
            &out,
            None,
            1,
            1_000_000,
            1_000_000,
            1_000_000,
        )
    }

    #[test]
    fn a_full_ring_drops_records_and_counts_every_one() {
        let dir = std::env::temp_dir().join(format!("jservo-rec-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("burst.mcap");
        let (rec, mut tx) = Recorder::new::<8>().unwrap();
        assert!(!tx.on(), "nobody wants records yet");
        rec.start(Session {
            path: path.clone(),
            file: crate::file::create(&path).unwrap(),
            config: "{}".into(),
            start_ns: 0,
            duration_ns: None,
        })
        .unwrap();
        assert!(tx.on());
        // Far more than the ring holds, faster than any writer: some must be dropped.
        let mut s = a_step();
        let n = 3 * STEP_RING as u64;
        for k in 0..n {
            s.step = k;
            tx.steps.push(s);
        }
        let o = rec.shutdown().expect("an outcome");
        assert!(o.dropped > 0, "{o:?}");
        assert_eq!(
            o.steps + o.dropped,
            n,
            "every step written or counted: {o:?}"
        );
        assert!(o.error.is_none(), "{o:?}");
        let file = crate::file::Recording::open(&path).unwrap();
        let meta = file.summary().expect("a finished file");
        assert_eq!(meta["dropped"], o.dropped.to_string());
        assert_eq!(meta["steps"], o.steps.to_string());
        assert!(!tx.on(), "off after shutdown");
        let _ = std::fs::remove_dir_all(dir);
    }
}
