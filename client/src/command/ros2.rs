//! `jservo ros2`: the daemon of one robot as a ROS 2 node over DDS (rustdds; no ROS install),
//! an ordinary client of the daemon on the iceoryx2 side: it reads the status blackboard,
//! writes the tip board and sends requests, so the 1 kHz loop never waits on DDS. One thread:
//! every millisecond it takes the tip measurements (judged, to the tip board) and the stops that
//! came; at `--rate` it publishes what the status says (when it changed) and takes the commands,
//! judged ([`jservo_ros2::bridge`]) and passed on as requests.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use jservo_model::tip_feed::{Look, TipFeed};
use jservo_ros2::bridge::{self, Clocks, TwistAsk, TwistStream};
use jservo_ros2::graph::{self, Graph, Reader, Writer};
use jservo_ros2::msg;
use jservo_wire::connect::{self, Connection};
use jservo_wire::control::{Request, Status};
use jservo_wire::{outln, Names, TipSample};
use serde_json::json;

use jservo_flags::Ros2BridgeArgs as Ros2Args;

use crate::cli::exit;
use crate::command::link::Link;
use crate::command::{Exit, UsageError};

/// How often the bridge takes what came from the graph (tip measurements and stops at once;
/// the commands at the publication ticks).
const INPUT_PERIOD: Duration = Duration::from_millis(1);
/// Samples taken from one topic per tick, at most (a flood waits in DDS's history, which keeps
/// the newest 10).
const MAX_PER_TICK: usize = 64;

/// The namespace of `robot` unless `--namespace` names one: `/jservo/<robot>`, with `-` (which
/// robot names may have and ROS names may not) as `_`.
fn namespace(args: &Ros2Args) -> Result<String> {
    let ns = match &args.namespace {
        Some(ns) => ns.trim_end_matches('/').to_owned(),
        None => format!("/jservo/{}", args.robot.robot.replace('-', "_")),
    };
    graph::node_of(&ns).map_err(|e| UsageError(format!("--namespace {e}")))?;
    Ok(ns)
}

/// The bridge's counts: what went out, what came in, what was refused and why.
#[derive(Default)]
struct Counts(BTreeMap<&'static str, u64>);

impl Counts {
    fn add(&mut self, key: &'static str) -> u64 {
        let n = self.0.entry(key).or_default();
        *n += 1;
        *n
    }

    fn figures(&self) -> bridge::Figures {
        self.0.iter().map(|(k, v)| (*k, *v)).collect()
    }
}

/// Counts a refusal of `what` under `key`, and says the first of each kind.
fn refuse(counts: &mut Counts, key: &'static str, what: &str, why: impl std::fmt::Display) {
    if counts.add(key) == 1 {
        eprintln!(
            "jservo ros2: {what} refused: {why} (the first of its kind; ~/status counts them \
             as {key})"
        );
    }
}

/// The writers of what the bridge publishes.
struct Out {
    /// None: `--echo-joints none`.
    joint_states: Option<Writer<msg::JointState>>,
    tip_pose: Writer<msg::PoseStamped>,
    status: Writer<msg::DiagnosticArray>,
    status_code: Writer<msg::Int8>,
    jacobian: Writer<msg::Float64MultiArray>,
    rates: Writer<msg::Float64MultiArray>,
}

/// The readers of what the bridge takes: always the tip measurements and the stop; the
/// release with `--accept-release`; the commands with `--accept-commands`.
struct In {
    tip: Reader<msg::PointStamped>,
    stop: [Reader<msg::Empty>; 2],
    release: Option<[Reader<msg::Empty>; 2]>,
    twist: Option<Reader<msg::TwistStamped>>,
    pose: Option<[Reader<msg::PoseStamped>; 2]>,
}

/// The tip board, once a measurement came (None: not yet, or another feeder writes it).
struct TipOut {
    writer: Option<connect::Writer<TipSample>>,
    board: Option<connect::Board>,
    feed: TipFeed,
    seq: u64,
}

/// Runs `jservo ros2` until SIGINT or SIGTERM; the exit code.
pub fn run(args: &Ros2Args) -> Result<u8> {
    let names = Names::new(&args.robot.robot).map_err(|e| UsageError(e.to_string()))?;
    let ns = namespace(args)?;
    let settings = graph::Settings::of(&args.dds).map_err(UsageError)?;
    let link = Link::new(&args.robot.robot)?;
    let first = link.status()?;
    let client = link.requester()?;
    let conn = Connection::new(&names, "ros2")?;
    let status_board = conn
        .open_blackboard(&names.status())?
        .ok_or_else(|| Exit::new(exit::NO_DAEMON, "the daemon's status is gone"))?;
    let mut status = conn.reader::<Status>(&status_board, &names.status())?;
    let mut g = Graph::join(&settings).map_err(|e| Exit::new(exit::FAILED, e))?;
    let (out, mut inp) = open_topics(&g, &ns, args)?;
    g.announce(&ns).map_err(|e| Exit::new(exit::FAILED, e))?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).context("signal handlers")?;
    }
    eprintln!(
        "jservo ros2: robot `{}` on {settings} as the node {ns} ({} joints, frame `{}`); \
         commands {}, release {}",
        names.robot(),
        first.joints,
        args.frame_id,
        if args.accept_commands {
            "accepted"
        } else {
            "not subscribed (--accept-commands)"
        },
        if args.accept_release {
            "accepted"
        } else {
            "refused (--accept-release)"
        },
    );
    let mut counts = Counts::default();
    let mut tip = TipOut {
        writer: None,
        board: None,
        feed: TipFeed::new(),
        seq: 0,
    };
    let mut twist = TwistStream::default();
    let (mut last_status, mut warned_orientation) = (0u64, false);
    let period = Duration::from_secs_f64(1.0 / args.rate);
    let mut next_publish = Instant::now();
    let ask = |req: Request, what: &'static str, counts: &mut Counts| -> Result<()> {
        let resp = link.ask(&client, &req, Duration::from_micros(200))?;
        if resp.accepted() {
            counts.add(what);
        } else {
            refuse(counts, "refused_by_daemon", what, resp.message());
        }
        Ok(())
    };
    while !stop.load(Ordering::Relaxed) {
        let now = Clocks::now();
        // At every input tick: what must not wait for the next publication.
        take_tips(&mut inp.tip, &conn, &names, &mut tip, now, &mut counts);
        let mut stops = 0;
        for r in &mut inp.stop {
            counts_bad(&mut counts, graph::drain(r, MAX_PER_TICK, |_| stops += 1));
        }
        if stops > 0 {
            ask(Request::Stop, "stops", &mut counts)?;
        }
        if Instant::now() >= next_publish {
            next_publish = (next_publish + period).max(Instant::now());
            let st = status.rescan();
            if st.time_ns > last_status {
                last_status = st.time_ns;
                publish(&out, &st, now, &names, &args.frame_id, &mut counts)?;
            }
            let mut c = Commands {
                twist: &mut twist,
                warned_orientation: &mut warned_orientation,
                counts: &mut counts,
            };
            c.take(&mut inp, &st, now, args, &ask)?;
        }
        std::thread::sleep(INPUT_PERIOD);
    }
    let figures = counts.figures();
    if args.json {
        let map: serde_json::Map<String, serde_json::Value> = figures
            .iter()
            .map(|(k, v)| ((*k).to_owned(), json!(v)))
            .collect();
        outln!("{}", serde_json::Value::Object(map));
    } else {
        outln!("jservo ros2: stopped");
        for (k, v) in &figures {
            outln!("  {k:<24}{v}");
        }
    }
    drop(tip.writer);
    drop(tip.board);
    Ok(exit::OK)
}

/// What the commands of a publication tick work on.
struct Commands<'a> {
    twist: &'a mut TwistStream,
    warned_orientation: &'a mut bool,
    counts: &'a mut Counts,
}

/// Sends a request and counts its outcome under the name given.
type Ask<'a> = dyn Fn(Request, &'static str, &mut Counts) -> Result<()> + 'a;

impl Commands<'_> {
    /// Takes the release, the newest pose target and the twists that came (those the flags
    /// subscribed to), at the status `st`, and asks the daemon for what they mean.
    fn take(
        &mut self,
        inp: &mut In,
        st: &Status,
        now: Clocks,
        args: &Ros2Args,
        ask: &Ask,
    ) -> Result<()> {
        let counts = &mut *self.counts;
        if let Some(r) = &mut inp.release {
            let mut releases = 0;
            for r in r.iter_mut() {
                counts_bad(counts, graph::drain(r, MAX_PER_TICK, |_| releases += 1));
            }
            if releases > 0 {
                ask(Request::Release, "releases", counts)?;
            }
        }
        if let Some(r) = &mut inp.pose {
            let mut newest = None;
            for r in r.iter_mut() {
                counts_bad(counts, graph::drain(r, MAX_PER_TICK, |m| newest = Some(m)));
            }
            if let Some(m) = newest {
                match bridge::pose_target(&m, &args.frame_id) {
                    Err(why) => refuse(counts, "pose_targets_refused", "a pose target", why),
                    Ok((position, orientation)) if st.task_rows == 6 => ask(
                        Request::GotoPose {
                            position,
                            orientation,
                        },
                        "pose_targets",
                        counts,
                    )?,
                    Ok((p, _)) => {
                        if !std::mem::replace(self.warned_orientation, true) {
                            eprintln!(
                                "jservo ros2: ~/pose_target_cmds: the task is the position: \
                                 orientations are ignored (said once)"
                            );
                        }
                        ask(Request::Goto(p), "pose_targets", counts)?;
                    }
                }
            }
        }
        if let Some(r) = &mut inp.twist {
            let at = now.mono_ns as f64 * 1e-9;
            let mut refused = Vec::new();
            let twist = &mut *self.twist;
            counts_bad(
                counts,
                graph::drain(r, MAX_PER_TICK, |m| {
                    if let Err(why) = twist.take(&m, &args.frame_id, at) {
                        refused.push(why);
                    }
                }),
            );
            for why in refused {
                refuse(counts, "twists_refused", "a twist", why);
            }
            match twist.tick(at, st.tip, args.command_timeout) {
                TwistAsk::Nothing => {}
                TwistAsk::Stream(position, velocity) => ask(
                    Request::Stream { position, velocity },
                    "twist_setpoints",
                    counts,
                )?,
                TwistAsk::Hold => ask(Request::Hold, "twist_holds", counts)?,
            }
        }
        Ok(())
    }
}

/// The bridge's writers and readers in the namespace `ns` (the command topics only as the
/// flags allow).
fn open_topics(g: &Graph, ns: &str, args: &Ros2Args) -> Result<(Out, In)> {
    let topic = |t: &str| format!("{ns}/{t}");
    let ddse = |e: String| Exit::new(exit::FAILED, e);
    let out = Out {
        joint_states: match args.echo_joints.as_str() {
            "none" => None,
            topic => Some(g.writer(topic).map_err(ddse)?),
        },
        tip_pose: g.writer(&topic("tip_pose")).map_err(ddse)?,
        status: g.writer(&topic("status")).map_err(ddse)?,
        status_code: g.writer(&topic("status_code")).map_err(ddse)?,
        jacobian: g.writer(&topic("jacobian")).map_err(ddse)?,
        rates: g.writer(&topic("joint_rates")).map_err(ddse)?,
    };
    let inp = In {
        tip: g.reader(&topic("tip_measurement")).map_err(ddse)?,
        stop: g.sure_readers(&topic("stop")).map_err(ddse)?,
        release: if args.accept_release {
            Some(g.sure_readers(&topic("release")).map_err(ddse)?)
        } else {
            None
        },
        twist: if args.accept_commands {
            Some(g.reader(&topic("delta_twist_cmds")).map_err(ddse)?)
        } else {
            None
        },
        pose: if args.accept_commands {
            Some(g.sure_readers(&topic("pose_target_cmds")).map_err(ddse)?)
        } else {
            None
        },
    };
    Ok((out, inp))
}

/// Counts samples no reader could decode.
fn counts_bad(counts: &mut Counts, bad: u64) {
    for _ in 0..bad {
        refuse(counts, "undecodable", "a sample", "not of the topic's type");
    }
}

/// Publishes what `st` says.
fn publish(
    out: &Out,
    st: &Status,
    now: Clocks,
    names: &Names,
    frame: &str,
    counts: &mut Counts,
) -> Result<()> {
    let failed = |e: String| anyhow!("publishing: {e}");
    let figures = counts.figures();
    // The plant's joints, while the daemon has them (a plant lost has none to give).
    if let (Some(w), "running") = (&out.joint_states, st.state_name()) {
        w.write(bridge::joint_state(st, now, names.robot()), None)
            .map_err(|e| failed(format!("{e:?}")))?;
    }
    out.tip_pose
        .write(bridge::tip_pose(st, now, frame), None)
        .map_err(|e| failed(format!("{e:?}")))?;
    out.status
        .write(bridge::diagnostics(st, now, names.robot(), &figures), None)
        .map_err(|e| failed(format!("{e:?}")))?;
    out.status_code
        .write(
            msg::Int8 {
                data: bridge::status_code(st),
            },
            None,
        )
        .map_err(|e| failed(format!("{e:?}")))?;
    out.jacobian
        .write(bridge::jacobian(st), None)
        .map_err(|e| failed(format!("{e:?}")))?;
    out.rates
        .write(bridge::commanded_rates(st), None)
        .map_err(|e| failed(format!("{e:?}")))?;
    counts.add("published");
    Ok(())
}

/// Takes the tip measurements that came, judges each as the plant will, and writes those
/// taken to the tip board.
fn take_tips(
    reader: &mut Reader<msg::PointStamped>,
    conn: &Connection,
    names: &Names,
    tip: &mut TipOut,
    now: Clocks,
    counts: &mut Counts,
) {
    let mut got = Vec::new();
    counts_bad(counts, graph::drain(reader, MAX_PER_TICK, |m| got.push(m)));
    for m in got {
        if tip.writer.is_none() {
            match open_tip(conn, names) {
                Ok((b, w)) => (tip.board, tip.writer) = (Some(b), Some(w)),
                Err(why) => {
                    refuse(counts, "tip_measurements_refused", "a tip measurement", why);
                    continue;
                }
            }
        }
        let Some(writer) = &tip.writer else { continue };
        tip.seq += 1;
        let sample = bridge::tip_measurement(&m, tip.seq, writer.epoch(), now);
        match tip.feed.look(&sample, now.mono_ns as f64 * 1e-9) {
            Look::Taken(_) => {
                let mut s = TipSample::NONE;
                s.seq = tip.seq;
                s.time_ns = (sample.time.max(0.0) * 1e9).round() as u64;
                s.tip = sample.tip;
                writer.update_with_copy(s);
                counts.add("tip_measurements");
            }
            Look::Refused(why) => refuse(
                counts,
                "tip_measurements_refused",
                "a tip measurement",
                why.describe(),
            ),
            Look::Nothing => {}
        }
    }
}

/// The tip board and its writer; refused while another feeder writes it.
fn open_tip(
    conn: &Connection,
    names: &Names,
) -> Result<(connect::Board, connect::Writer<TipSample>), String> {
    let board = conn
        .blackboard(&names.tip(), TipSample::NONE)
        .map_err(|e| e.to_string())?;
    match conn.writer::<TipSample>(&board, &names.tip()) {
        Ok(w) => Ok((board, w)),
        Err(connect::ConnectError::AlreadyWritten { .. }) => Err(format!(
            "another feeder (jservo tip-feed?) writes robot `{}`'s tip",
            names.robot()
        )),
        Err(e) => Err(e.to_string()),
    }
}
