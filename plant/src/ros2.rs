//! `jservo-plant ros2`: any ros2_control robot as the plant, over DDS (no ROS install): it
//! reads the robot's `sensor_msgs/JointState` and sends the daemon's rates as the
//! `std_msgs/Float64MultiArray` a `forward_command_controller` (velocity interface) takes.
//!
//! Two threads. The loop thread (`jservo-plant`) is [`crate::process::run`], the loop of
//! `jservo-plant sim`, around [`Ros2Robot`]: the same rules ([`PlantLoop`]: which command is
//! new, the refusals, the watchdog), no allocation, no DDS call. The DDS thread (`jservo-dds`)
//! does the graph: it matches each joint state's names to the model's joints and leaves the
//! newest positions in a cell the loop thread reads without waiting (`try_lock`), and it
//! publishes the rates the loop hands it through a wait-free ring. rustdds allocates per
//! sample, which is why it lives there.
//!
//! The robot's clock advances with what the rules apply, as the FR3 adapter's does; the joints
//! are the newest state received (up to one period of the robot's controller old). When no
//! joint state came for `--joint-timeout-ms`, the robot counts as lost: the plant publishes
//! nothing, so the daemon finds its plant lost and holds, until joint states return.
//!
//! [`PlantLoop`]: jservo_model::plant_loop::PlantLoop

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{anyhow, Result};
use hdrhistogram::Histogram;
use jservo_model::robot::{Robot, RobotState};
use jservo_model::sim::{Applied, Frame};
use jservo_model::tip_feed::TipFeedCounts;
use jservo_model::Kinematics;
use jservo_ros2::bridge::{joints_in_order, velocity_command, ECHO_PREFIX};
use jservo_ros2::graph::{self, Graph};
use jservo_ros2::msg;
use jservo_wire::{monotonic_ns, MAX_JOINTS};
use nalgebra::SVector;

use crate::process::ExternalTip;

/// Commands waiting for the DDS thread, at most (it takes the newest each round).
const RING: usize = 256;
/// How often the DDS thread looks at its topics, at the latest: a new command wakes it at once.
const DDS_PERIOD: Duration = Duration::from_micros(500);

/// A command on its way to the DDS thread: the rates in the model's order, and when the daemon
/// wrote it.
#[derive(Debug, Clone, Copy)]
struct Outgoing {
    rates: [f64; MAX_JOINTS],
    sent_ns: u64,
}

/// What the DDS thread counted.
#[derive(Debug, Default, Clone, Copy)]
pub struct DdsCounts {
    /// Joint states taken.
    pub joint_states: u64,
    /// Refused: a model joint missing, the lengths wrong, a position not finite.
    pub refused: u64,
    /// Samples that did not decode as a JointState.
    pub undecodable: u64,
    /// Joint states of a second publisher, refused while the robot's own come.
    pub foreign: u64,
    /// Velocity commands published.
    pub commands: u64,
    /// Commands never published: the DDS thread stalled while the ring filled.
    pub dropped: u64,
    /// Times the robot was lost (no joint state for the timeout).
    pub losses: u64,
    /// The commands' time from the daemon's loop to the DDS write's return, p50 and p99, µs
    /// (None: no command yet).
    pub handoff_us: Option<(u64, u64)>,
}

/// The newest joint state, in the model's order.
#[derive(Debug, Clone, Copy)]
struct Joints {
    q: [f64; MAX_JOINTS],
    /// When it was received, CLOCK_MONOTONIC ns (0: none yet).
    at_ns: u64,
    seq: u64,
}

/// What the two threads share.
struct Shared {
    joints: Mutex<Joints>,
    counts: Mutex<DdsCounts>,
    /// Each command's time from the daemon's loop writing it to the DDS write's return, µs.
    handoff: Mutex<Histogram<u64>>,
    stop: AtomicBool,
}

/// The graph's side: the topics and the model's joints.
pub struct Ros2Link {
    /// The graph.
    pub graph: graph::Settings,
    /// The node this plant is on the graph (`/jservo/<robot>_plant`).
    pub node: String,
    /// The joint states' topic.
    pub joint_states: String,
    /// The commands' topic.
    pub command_topic: String,
    /// The model's joint names.
    pub joints: Vec<String>,
    /// For each of the controller's joints, its index among the model's.
    pub order: Vec<usize>,
    /// No joint state for this long: the robot is lost, ns.
    pub timeout_ns: u64,
}

/// Where the tip comes from.
enum Eye<const N: usize> {
    /// The model's forward kinematics at the received joints.
    Model(Box<dyn Kinematics<N>>),
    /// The tip board.
    External(Box<ExternalTip>),
}

/// A ros2_control robot as the plant's rules see it.
pub struct Ros2Robot<const N: usize> {
    shared: Arc<Shared>,
    last: Joints,
    state: RobotState<N>,
    commands: rtrb::Producer<Outgoing>,
    /// The DDS thread, woken for each command (a futex wake: no allocation, no wait).
    dds_thread: std::thread::Thread,
    /// Commands the ring had no room for (the DDS thread stalled for 256 of them).
    dropped: u64,
    eye: Eye<N>,
    /// The robot's clock starts at the first read, CLOCK_MONOTONIC ns (0: not yet).
    t0: u64,
    timeout_ns: u64,
    dds: Option<std::thread::JoinHandle<()>>,
}

impl<const N: usize> Ros2Robot<N> {
    /// Joins the graph (the DDS thread starts) with the tip from `model`'s kinematics, or from
    /// the tip board when `external` holds it.
    pub fn connect(
        link: Ros2Link,
        model: Box<dyn Kinematics<N>>,
        external: Option<ExternalTip>,
    ) -> Result<Ros2Robot<N>> {
        let mut g = Graph::join(&link.graph).map_err(|e| anyhow!(e))?;
        let reader = g
            .reader::<msg::JointState>(&link.joint_states)
            .map_err(|e| anyhow!(e))?;
        let writer = g
            .writer::<msg::Float64MultiArray>(&link.command_topic)
            .map_err(|e| anyhow!(e))?;
        g.announce(&link.node).map_err(|e| anyhow!(e))?;
        let shared = Arc::new(Shared {
            joints: Mutex::new(Joints {
                q: [0.0; MAX_JOINTS],
                at_ns: 0,
                seq: 0,
            }),
            counts: Mutex::new(DdsCounts::default()),
            handoff: Mutex::new(Histogram::new(3).expect("3 significant figures")),
            stop: AtomicBool::new(false),
        });
        let (commands, from_loop) = rtrb::RingBuffer::new(RING);
        let s = Arc::clone(&shared);
        let timeout_ns = link.timeout_ns;
        let dds = std::thread::Builder::new()
            .name("jservo-dds".into())
            .spawn(move || dds_thread(g, reader, writer, link, s, from_loop))?;
        let dds_thread = dds.thread().clone();
        Ok(Ros2Robot {
            shared,
            last: Joints {
                q: [0.0; MAX_JOINTS],
                at_ns: 0,
                seq: 0,
            },
            state: RobotState {
                frame: Frame::NONE,
                q: SVector::zeros(),
                time: 0.0,
            },
            commands,
            dds_thread,
            dropped: 0,
            eye: match external {
                Some(x) => Eye::External(Box::new(x)),
                None => Eye::Model(model),
            },
            t0: 0,
            timeout_ns,
            dds: Some(dds),
        })
    }

    /// Waits (at most `patience`) for the first joint state; false if none came.
    pub fn wait_for_joints(&self, patience: Duration) -> bool {
        let until = std::time::Instant::now() + patience;
        while std::time::Instant::now() < until {
            if self.shared.joints.lock().is_ok_and(|j| j.seq > 0) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }

    /// Takes the newest joint state, if there is a new one (never waits).
    fn refresh(&mut self) {
        if self.t0 == 0 {
            self.t0 = monotonic_ns();
            if let Eye::External(x) = &mut self.eye {
                x.start_clock(self.t0);
            }
        }
        if let Ok(j) = self.shared.joints.try_lock() {
            if j.seq != self.last.seq {
                self.last = *j;
                self.state.q = SVector::from_column_slice(&self.last.q[..N]);
            }
        }
        let now = self.state.time;
        self.state.frame = match &mut self.eye {
            // Stamped as the joints are (the time they were read here): the frame is their
            // forward kinematics, so the daemon pairs it with the very joints it came from.
            Eye::Model(model) if self.last.seq != self.state.frame.seq => Frame {
                tip: model.forward(&self.state.q),
                orientation: None,
                time: now,
                seq: self.last.seq,
            },
            Eye::Model(_) => self.state.frame,
            Eye::External(x) => x.look(now, &self.state.frame).0,
        };
    }

    /// Hands `rates` to the DDS thread and wakes it. A full ring (the DDS thread stalled)
    /// drops them: the next command follows.
    fn send(&mut self, rates: &SVector<f64, N>, sent_ns: u64) {
        let mut out = Outgoing {
            rates: [0.0; MAX_JOINTS],
            sent_ns,
        };
        for (r, w) in out.rates.iter_mut().zip(rates.iter()) {
            *r = if w.is_finite() { *w } else { 0.0 };
        }
        if self.commands.push(out).is_err() {
            self.dropped += 1;
        }
        self.dds_thread.unpark();
    }

    /// What the DDS thread counted, and the external tip feed's counts.
    pub fn counts(&self) -> (DdsCounts, Option<TipFeedCounts>) {
        let mut dds = self.shared.counts.lock().map(|c| *c).unwrap_or_default();
        dds.dropped = self.dropped;
        if let Ok(h) = self.shared.handoff.lock() {
            dds.handoff_us =
                (!h.is_empty()).then(|| (h.value_at_quantile(0.5), h.value_at_quantile(0.99)));
        }
        let feed = match &self.eye {
            Eye::External(x) => Some(x.counts()),
            Eye::Model(_) => None,
        };
        (dds, feed)
    }
}

impl<const N: usize> Drop for Ros2Robot<N> {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.dds.take() {
            let _ = t.join();
        }
    }
}

impl<const N: usize> Robot<N> for Ros2Robot<N> {
    fn read(&mut self) -> RobotState<N> {
        self.refresh();
        self.state
    }

    fn apply(&mut self, _omega: &SVector<f64, N>, dt: f64) -> Applied<N> {
        // The rates went out when the command was taken (`commanded`); the robot's
        // controller holds them.
        self.state.time += dt;
        Applied {
            executed: SVector::zeros(),
            clamped_joints: 0,
            limited_joints: 0,
        }
    }

    fn stop(&mut self) {
        self.send(&SVector::zeros(), monotonic_ns());
    }

    fn commanded(&mut self, rates: &SVector<f64, N>, _seq: u64, sent_ns: u64) {
        self.send(rates, sent_ns);
    }

    fn is_simulated(&self) -> bool {
        false
    }

    fn available(&self) -> bool {
        // The robot's clock is the loop's (caught up to now at each wake-up): no clock read.
        let now_ns = self.t0 + (self.state.time * 1e9) as u64;
        self.last.seq > 0 && now_ns.saturating_sub(self.last.at_ns) < self.timeout_ns
    }
}

/// The DDS thread: joint states in, commands out, until told to stop.
fn dds_thread(
    _graph: Graph,
    mut reader: graph::Reader<msg::JointState>,
    writer: graph::Writer<msg::Float64MultiArray>,
    link: Ros2Link,
    shared: Arc<Shared>,
    mut from_loop: rtrb::Consumer<Outgoing>,
) {
    let n = link.joints.len();
    let mut q = vec![0.0; n];
    let (mut lost, mut last_at) = (false, 0u64);
    let mut counts = DdsCounts::default();
    // The robot's publisher: the first one heard, until it falls silent for the timeout.
    let mut source = None;
    while !shared.stop.load(Ordering::Relaxed) {
        let (mut fresh, mut refusals, mut foreign) = (false, Vec::new(), 0u64);
        let now = monotonic_ns();
        let silent = now.saturating_sub(last_at) >= link.timeout_ns;
        counts.undecodable += graph::drain_from(&mut reader, 64, |writer, m| {
            if (silent || source.is_none()) && !m.header.frame_id.starts_with(ECHO_PREFIX) {
                source = Some(writer);
            }
            // The daemon's own joints, republished by its bridge: never the robot's.
            if source != Some(writer) || m.header.frame_id.starts_with(ECHO_PREFIX) {
                foreign += 1;
                return;
            }
            match joints_in_order(&link.joints, &m, &mut q) {
                Ok(()) => fresh = true,
                Err(why) => refusals.push(why),
            }
        });
        if foreign > 0 && counts.foreign == 0 {
            eprintln!(
                "jservo-plant: joint states of another publisher on {} refused: the robot's \
                 are the first heard, and jservo's own echo (frame_id jservo/...) is never taken",
                link.joint_states
            );
        }
        counts.foreign += foreign;
        if fresh {
            counts.joint_states += 1;
            last_at = now;
            if let Ok(mut j) = shared.joints.lock() {
                j.q[..n].copy_from_slice(&q);
                j.at_ns = now;
                j.seq = counts.joint_states;
            }
            if lost {
                lost = false;
                eprintln!("jservo-plant: joint states again: the robot is back");
            }
        } else if counts.joint_states > 0 && !lost && now.saturating_sub(last_at) >= link.timeout_ns
        {
            lost = true;
            counts.losses += 1;
            eprintln!(
                "jservo-plant: no joint state on {} for {} ms: the robot is lost (nothing is \
                 published until it is back)",
                link.joint_states,
                link.timeout_ns / 1_000_000
            );
        }
        if let Some(why) = refusals.first().filter(|_| counts.refused == 0) {
            eprintln!(
                "jservo-plant: a joint state refused: {why} (the first; the summary counts them)"
            );
        }
        counts.refused += refusals.len() as u64;
        // Every command, in order: the robot's controller ends on the newest, and a number
        // missing at the robot is one the network lost.
        while let Ok(c) = from_loop.pop() {
            let m = velocity_command(&c.rates[..n], &link.order, counts.commands + 1, c.sent_ns);
            if writer.write(m, None).is_ok() {
                counts.commands += 1;
                if let Ok(mut h) = shared.handoff.lock() {
                    h.saturating_record(monotonic_ns().saturating_sub(c.sent_ns) / 1000);
                }
            }
        }
        if let Ok(mut c) = shared.counts.lock() {
            *c = counts;
        }
        // Until the next command, or the period (the joint states are polled).
        std::thread::park_timeout(DDS_PERIOD);
    }
}
