//! `jservo-plant`: the robot side of jservo as its own process.

mod franka;
mod kinematics_cli;
mod process;
mod ros2;

use std::ffi::OsString;
use std::io::{self, ErrorKind};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::{Parser, Subcommand};
use jservo_flags::{
    DescriptionArgs, PlantFrankaArgs, PlantProcessArgs, PlantRos2Args, PlantSimArgs, Ros2TipSource,
    TipSource, UsageError,
};
use jservo_model::joints::{at_joints, AtJoints};
use jservo_model::{Kinematics, ModelKind, SimPlant, YoubotQ};
use jservo_wire::alloc_count::CountingAlloc;
use jservo_wire::rt::RtOptions;
use jservo_wire::{outln, Names};

/// Counts allocations of the loop thread after warm-up (reported at exit).
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// The robot side of jservo: the simulated youBot process, and its kinematic models.
#[derive(Debug, Parser)]
#[command(name = "jservo-plant", version, about)]
#[command(after_help = jservo_wire::exit::TABLE)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Forward kinematics and Jacobian for joint vectors read as JSON lines on stdin.
    ///
    /// Each input line is `{"q": [x, y, phi, q1, q2, q3, q4, q5]}` (metres, radians; arm zero =
    /// candle) for a youBot model, one number per joint for a `--robot-model FILE.urdf` chain.
    /// Each answer line is `{"tip": [x, y, z], "jacobian": [[n], [n], [n]]}` with rows x, y,
    /// z; for a chain also `"orientation": [x, y, z, w]` (a unit quaternion) and
    /// `"pose_jacobian"`, six rows (x, y, z, then the angular rates about x, y, z). An invalid line is answered `{"error": "...", "line": N}` and the rest is still
    /// processed; blank lines are skipped. Exit code 1 if any line failed. A joint outside the
    /// model's limits is still answered, with a `"warnings"` list naming it and its limits.
    Kinematics {
        /// Kinematic model: `youbot-paper` (home tip [0.143, 0, 0.648]) or `youbot` (URDF chain).
        #[arg(long, default_value_t = ModelKind::DEFAULT,
              value_parser = jservo_flags::parse::named::<ModelKind>(&ModelKind::NAMES))]
        model: ModelKind,
        /// A robot from URDF instead of a built-in model.
        #[command(flatten)]
        description: DescriptionArgs,
    },
    /// Run the simulated robot (the youBot, or --robot-model's arm) as a process that
    /// `jservod` drives over shared memory.
    ///
    /// It holds the latest command and integrates it over the time that really passes (through
    /// the drives' lag and limits, clamped at the joint limits), and publishes the encoders and
    /// the newest camera frame, each stamped on CLOCK_MONOTONIC. With no command for
    /// --watchdog-ms it stops the robot and says so; it resumes when commands return.
    /// Stop it with Ctrl-C or SIGTERM.
    Sim(Box<PlantSimArgs>),
    /// Drive a Franka FR3 through its own protocol (FCI, robot server version 10; the FR3
    /// with libfranka 0.18 or later), as the plant `jservod` commands over shared memory.
    ///
    /// It connects to the robot's command port, sets the collision thresholds, starts a
    /// joint-velocity motion and answers each of the robot's 1 kHz states with a velocity
    /// command: the daemon's rates in force, within the FR3's velocity, acceleration and jerk
    /// limits (80 % of the published ones) and its position-based velocity bounds. It
    /// publishes the measured joints and the end effector's position as the tip. With no
    /// daemon command for --watchdog-ms it brakes to rest; Ctrl-C or SIGTERM brakes and ends
    /// the motion. A reflex or error the robot reports ends the process with its names.
    /// The daemon runs the FR3's model: `jservod --robot-model plant/robots/fr3.urdf
    /// --tip-link fr3_link8`.
    Franka(Box<PlantFrankaArgs>),
    /// Drive any ros2_control robot over DDS (no ROS install), as the plant `jservod`
    /// commands over shared memory.
    ///
    /// It reads the robot's joint states (sensor_msgs/JointState on --joint-states, matched
    /// by name to the model's joints: --robot-model FILE --tip-link LINK, or the youBot) and
    /// sends the daemon's rates as the std_msgs/Float64MultiArray a forward_command_controller
    /// with the velocity interface takes (--command-topic, in --command-joints' order). The
    /// tip is the model's at the received joints, or an external tracker's (--tip-source
    /// external: `jservo ros2`'s ~/tip_measurement). With no daemon command for
    /// --watchdog-ms it sends zero rates; with no joint state for --joint-timeout-ms it
    /// publishes nothing until they return (the daemon finds its plant lost and holds). DDS
    /// stays on its own thread: the loop allocates nothing. Stop it with Ctrl-C or SIGTERM.
    Ros2(Box<PlantRos2Args>),
}

fn run_franka(args: PlantFrankaArgs) -> anyhow::Result<()> {
    use std::net::ToSocketAddrs;
    let names = Names::new(&args.shared.robot)?;
    args.check().map_err(UsageError)?;
    if let Some(robot) = args.shared.description.load().map_err(UsageError)? {
        if robot.chain.dof() != jservo_franka::wire::JOINTS {
            return Err(UsageError(format!(
                "--robot-model {}: {} joints, and the FR3 has {} (leave it out for the \
                 shipped FR3)",
                robot.name,
                robot.chain.dof(),
                jservo_franka::wire::JOINTS
            ))
            .into());
        }
    }
    let Some(address) = &args.link.robot_ip else {
        return Err(UsageError(
            "--robot-ip HOST[:PORT] is needed: the FR3's address (its command port is 1337 \
             unless given)"
                .to_owned(),
        )
        .into());
    };
    let robot = address
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| UsageError(format!("--robot-ip {address}: no such host")))?;
    jservo_wire::fatal::install(
        "jservo-plant",
        "the FR3 adapter is gone: the robot stops by itself after 20 lost cycles",
        None,
    );
    let stop = stop_on_signals()?;
    let opts = franka::FrankaOptions {
        names,
        robot,
        watchdog_ns: args.process.watchdog_ms * 1_000_000,
        rt: loop_rt(args.shared.no_rt, &args.process),
        flange_offset_m: args.link.flange_offset_m,
        tip: match args.link.tip_source {
            TipSource::Robot => franka::TipFrom::Robot,
            TipSource::Camera => franka::TipFrom::Camera(args.camera.options()),
            TipSource::External => franka::TipFrom::External,
        },
        spin_ns: args.link.state_spin_us * 1000,
    };
    let summary = on_loop_thread(
        "jservo-franka",
        move |notes| franka::run(&opts, stop, notes),
        franka::describe,
    )?;
    let (l, c) = (summary.link, summary.plant);
    outln!("jservo-plant: stopped");
    let i = l.intake;
    outln!("  robot states            {}", i.taken);
    outln!("  commands sent           {}", l.commands);
    outln!("  states lost             {}", i.lost);
    outln!(
        "  malformed datagrams     {} (truncated, oversized or not a state)",
        i.malformed
    );
    outln!(
        "  stale datagrams         {} (duplicate or reordered)",
        i.stale
    );
    outln!(
        "  foreign datagrams       {} (not from the robot)",
        i.foreign
    );
    outln!("  lowest success rate     {:.3}", l.lowest_success_rate);
    outln!(
        "  reflexes                {} (each recovered from, at most {})",
        l.reflexes,
        jservo_franka::motion::MAX_REFLEXES
    );
    outln!(
        "  daemon commands         {} applied, {} refused",
        c.commands,
        c.refused
    );
    outln!("  watchdog stops          {}", c.watchdog_trips);
    if let Some(k) = summary.camera {
        outln!(
            "  camera frames           {} captured, {} delivered, {} lost, {} outliers",
            k.captured,
            k.delivered,
            k.dropped,
            k.outliers
        );
    }
    if let Some(k) = summary.feed {
        outln!("  external tip samples    {k}");
    }
    match summary.ended {
        Some(s) => outln!("  motion ended            {s}"),
        None => outln!("  motion ended            not said by the robot"),
    }
    outln!(
        "  loop allocations        {}",
        allocations(summary.allocations)
    );
    if let Some(s) = summary.ended.filter(|s| !s.is_success()) {
        anyhow::bail!("the robot ended the motion: {s}");
    }
    Ok(())
}

/// The loop thread's allocations after warm-up, as every summary says them.
fn allocations(counted: Option<(u64, u64)>) -> String {
    match counted {
        Some((a, f)) => format!("{a} allocs, {f} frees after warm-up"),
        None => "not measured (warm-up not finished)".to_owned(),
    }
}

/// The loop thread's real-time settings (`--no-rt` turns them off).
fn loop_rt(no_rt: bool, process: &PlantProcessArgs) -> RtOptions {
    RtOptions {
        disabled: no_rt,
        priority: process.plant_priority,
        cpu: process.plant_cpu,
    }
}

/// A flag SIGINT and SIGTERM set: the loop's request to stop.
fn stop_on_signals() -> anyhow::Result<Arc<AtomicBool>> {
    use anyhow::Context;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    Ok(stop)
}

/// Runs a plant's loop on a thread of its own named `name`, printing what it says through
/// its notes ring (wait-free for the loop) with `describe` until it ends; its result.
fn on_loop_thread<T: Send + 'static, E: Send + 'static>(
    name: &str,
    body: impl FnOnce(rtrb::Producer<E>) -> anyhow::Result<T> + Send + 'static,
    describe: impl Fn(&E) -> String,
) -> anyhow::Result<T> {
    use anyhow::Context;
    let (notes_tx, mut notes) = rtrb::RingBuffer::new(64);
    let handle = std::thread::Builder::new()
        .name(name.into())
        .spawn(move || body(notes_tx))
        .context("starting the loop thread")?;
    let mut print = || {
        while let Ok(n) = notes.pop() {
            eprintln!("{}", describe(&n));
        }
    };
    while !handle.is_finished() {
        print();
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    print();
    handle
        .join()
        .map_err(|_| anyhow::anyhow!("the loop thread panicked"))?
}

/// `args` with its `--config` file read in (flags on the command line win), for the
/// subcommand `name`; a bad file exits as clap does.
fn with_config<A: clap::Args + clap::FromArgMatches>(
    name: &'static str,
    args: A,
    config: Option<&std::path::Path>,
) -> A {
    let Some(file) = config else {
        return args;
    };
    let tail: Vec<OsString> = std::env::args_os().skip(2).collect();
    jservo_flags::config::parse_with_file(name, &tail, file).unwrap_or_else(|e| e.exit())
}

fn run_ros2(args: PlantRos2Args) -> anyhow::Result<()> {
    /// The plant at the model's joint count.
    struct AtCount(PlantRos2Args, Box<dyn std::any::Any>);
    impl AtJoints for AtCount {
        type Output = anyhow::Result<()>;
        fn at<const N: usize>(self) -> anyhow::Result<()> {
            let AtCount(args, model) = self;
            let model = *model
                .downcast::<Box<dyn Kinematics<N>>>()
                .expect("the model has the joint count it was dispatched at");
            serve_ros2(args, model)
        }
    }
    let (dof, model): (usize, Box<dyn std::any::Any>) =
        match args.shared.description.load().map_err(UsageError)? {
            None => {
                let m: Box<dyn Kinematics<{ jservo_model::YOUBOT_DOF }>> =
                    Box::new(ModelKind::DEFAULT.build());
                (jservo_model::YOUBOT_DOF, Box::new(m))
            }
            Some(robot) => {
                struct Model<'a>(&'a jservo_flags::Described);
                impl AtJoints for Model<'_> {
                    type Output = Box<dyn std::any::Any>;
                    fn at<const N: usize>(self) -> Box<dyn std::any::Any> {
                        let m: Box<dyn Kinematics<N>> = Box::new(self.0.model::<N>());
                        Box::new(m)
                    }
                }
                let n = robot.chain.dof();
                (
                    n,
                    at_joints(n, Model(&robot)).expect("load() checked the count"),
                )
            }
        };
    at_joints(dof, AtCount(args, model)).expect("a model's joint count")
}

fn serve_ros2<const N: usize>(
    args: PlantRos2Args,
    model: Box<dyn Kinematics<N>>,
) -> anyhow::Result<()> {
    let names = Names::new(&args.shared.robot)?;
    let l = &args.link;
    let joints: Vec<String> = model
        .joint_names()
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    let controller = if l.command_joints.is_empty() {
        joints.clone()
    } else {
        l.command_joints.clone()
    };
    let order = jservo_ros2::bridge::command_order(&joints, &controller)
        .map_err(|e| UsageError(format!("--command-joints: {e}")))?;
    for topic in [&l.joint_states, &l.command_topic] {
        jservo_ros2::graph::valid_ros_name(topic).map_err(UsageError)?;
    }
    let graph = jservo_ros2::graph::Settings::of(&l.dds).map_err(UsageError)?;
    let external = args.tip_source == Ros2TipSource::External;
    jservo_wire::fatal::install(
        "jservo-plant",
        "the ROS 2 plant is gone: the robot's controller goes on with the last command it got \
         unless its own timeout stops it",
        None,
    );
    let stop = stop_on_signals()?;
    let link = ros2::Ros2Link {
        node: format!("/jservo/{}_plant", args.shared.robot.replace('-', "_")),
        graph: graph.clone(),
        joint_states: l.joint_states.clone(),
        command_topic: l.command_topic.clone(),
        joints: joints.clone(),
        order,
        timeout_ns: l.joint_timeout_ms * 1_000_000,
    };
    eprintln!(
        "jservo-plant: waiting for joint states ({}) on {} ({graph})",
        joints.join(","),
        l.joint_states
    );
    let loop_opts = process::LoopOptions {
        names,
        watchdog_ns: args.process.watchdog_ms * 1_000_000,
        rt: loop_rt(args.shared.no_rt, &args.process),
    };
    // Everything with shared-memory ports is made on the loop thread (the ports stay on the
    // thread that made them).
    let (summary, counts) = on_loop_thread(
        "jservo-plant",
        move |notes| {
            let tip = match external {
                true => Some(process::ExternalTip::standalone(&loop_opts.names)?),
                false => None,
            };
            // The DDS threads (the plant's and rustdds's, started by `connect`) share the
            // loop's CPU when it has one: the loop then hands each command over without
            // waking another CPU, which costs 50-100 µs on a VM (docs/ros2.md).
            if let (false, Some(cpu)) = (loop_opts.rt.disabled, loop_opts.rt.cpu) {
                if let Err(w) = jservo_wire::rt::pin_current_thread(cpu) {
                    eprintln!("jservo-plant: warning: {w}");
                }
            }
            let mut robot = ros2::Ros2Robot::<N>::connect(link, model, tip)?;
            while !robot.wait_for_joints(std::time::Duration::from_secs(1)) {
                if stop.load(std::sync::atomic::Ordering::Relaxed) {
                    anyhow::bail!("stopped before the robot's first joint state");
                }
            }
            let summary = process::run(&mut robot, &loop_opts, stop, notes)?;
            Ok((summary, robot.counts()))
        },
        |e| process::describe(e, N),
    )?;
    let c = summary.counts;
    let (d, feed) = counts;
    outln!("jservo-plant: stopped");
    outln!("  commands applied        {}", c.commands);
    outln!("  commands refused        {}", c.refused);
    outln!("  watchdog stops          {}", c.watchdog_trips);
    outln!(
        "  joint states            {} taken, {} refused, {} undecodable, {} from another \
         publisher",
        d.joint_states,
        d.refused,
        d.undecodable,
        d.foreign
    );
    outln!(
        "  velocity commands       {} published, {} dropped (the DDS thread stalled)",
        d.commands,
        d.dropped
    );
    if let Some((p50, p99)) = d.handoff_us {
        outln!("  loop to DDS write       p50 {p50} µs, p99 {p99} µs (from the daemon's loop)");
    }
    outln!("  robot lost              {} times", d.losses);
    if let Some(k) = feed {
        outln!("  external tip samples    {k}");
    }
    outln!(
        "  loop allocations        {}",
        allocations(summary.allocations)
    );
    Ok(())
}

fn run_sim(args: PlantSimArgs) -> anyhow::Result<()> {
    let options = args.plant.options();
    let Some(robot) = args.shared.description.load().map_err(UsageError)? else {
        args.plant.youbot_start().map_err(UsageError)?;
        let plant = SimPlant::new(Box::new(options.model.build()), YoubotQ::zeros(), &options)
            .map_err(|e| UsageError(e.to_string()))?;
        return serve(args, plant);
    };
    /// The plant at the described robot's joint count.
    struct AtCount<'a>(PlantSimArgs, &'a jservo_flags::Described);
    impl AtJoints for AtCount<'_> {
        type Output = anyhow::Result<()>;
        fn at<const N: usize>(self) -> anyhow::Result<()> {
            let AtCount(args, robot) = self;
            let q0 = robot
                .start::<N>(args.plant.start.as_ref())
                .map_err(UsageError)?;
            let model = robot.model::<N>();
            eprintln!(
                "jservo-plant: {} ({N} joints: {}) from {} to {}, starting at {:?}, tip {:.4?} m",
                robot.name,
                robot.joint_names(),
                robot.chain.base,
                robot.chain.tip,
                q0.as_slice(),
                model.forward(&q0).as_slice(),
            );
            let plant = SimPlant::new(Box::new(model), q0, &args.plant.options())
                .map_err(|e| UsageError(e.to_string()))?;
            serve(args, plant)
        }
    }
    at_joints(robot.chain.dof(), AtCount(args, &robot)).expect("load() checked the count")
}

fn serve<const N: usize>(args: PlantSimArgs, mut plant: SimPlant<N>) -> anyhow::Result<()> {
    let names = Names::new(&args.shared.robot)?;
    jservo_wire::fatal::install(
        "jservo-plant",
        &format!(
            "the plant is gone and executes no command (a simulated robot stops with it). \
             Restart with `jservo up --robot {}` (the stale shared memory is cleared by itself)",
            names.robot()
        ),
        None,
    );
    let stop = stop_on_signals()?;
    let loop_opts = process::LoopOptions {
        names,
        watchdog_ns: args.process.watchdog_ms * 1_000_000,
        rt: loop_rt(args.shared.no_rt, &args.process),
    };
    let summary = on_loop_thread(
        "jservo-plant",
        move |notes| process::run(&mut plant, &loop_opts, stop, notes),
        |e| process::describe(e, N),
    )?;
    let c = summary.counts;
    outln!("jservo-plant: stopped");
    outln!("  commands applied        {}", c.commands);
    outln!("  commands refused        {}", c.refused);
    outln!("  watchdog stops          {}", c.watchdog_trips);
    outln!("  joint clamps            {}", c.clamped);
    if let Some(t) = summary.true_tip {
        outln!(
            "  true tip                [{:.6}, {:.6}, {:.6}] m (the simulation's truth, not the \
             sensor's)",
            t[0],
            t[1],
            t[2]
        );
    }
    outln!(
        "  loop allocations        {}",
        allocations(summary.allocations)
    );
    Ok(())
}

fn main() -> ExitCode {
    use jservo_wire::exit;
    let cli = Cli::parse();
    if let Err(e) = jservo_wire::operators::check_environment() {
        eprintln!("jservo-plant: error: {e}");
        return ExitCode::from(exit::USAGE);
    }
    match cli.command {
        Command::Sim(args) => {
            let config = args.shared.config.clone();
            jservo_flags::exit_code(
                "jservo-plant",
                run_sim(with_config("jservo-plant sim", *args, config.as_deref())),
            )
        }
        Command::Franka(args) => {
            let config = args.shared.config.clone();
            jservo_flags::exit_code(
                "jservo-plant",
                run_franka(with_config("jservo-plant franka", *args, config.as_deref())),
            )
        }
        Command::Ros2(args) => {
            let config = args.shared.config.clone();
            jservo_flags::exit_code(
                "jservo-plant",
                run_ros2(with_config("jservo-plant ros2", *args, config.as_deref())),
            )
        }
        Command::Kinematics { model, description } => {
            let arm: Box<dyn kinematics_cli::Arm> = match description.load() {
                Ok(Some(robot)) => Box::new(robot.chain),
                Ok(None) => Box::new(model.build()),
                Err(e) => {
                    eprintln!("jservo-plant: error: {e}");
                    return ExitCode::from(exit::USAGE);
                }
            };
            let stdin = io::stdin().lock();
            let stdout = io::BufWriter::new(io::stdout().lock());
            match kinematics_cli::run(arm.as_ref(), stdin, stdout) {
                Ok(summary) if summary.failed == 0 => ExitCode::SUCCESS,
                Ok(summary) => {
                    eprintln!(
                        "jservo-plant: {} of {} lines failed",
                        summary.failed,
                        summary.failed + summary.ok
                    );
                    ExitCode::from(exit::FAILED)
                }
                Err(e) if e.kind() == ErrorKind::BrokenPipe => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("jservo-plant: {e}");
                    ExitCode::from(exit::FAILED)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_kinematics_models() {
        let cli = Cli::try_parse_from(["jservo-plant", "kinematics", "--model", "youbot"]).unwrap();
        assert!(matches!(
            cli.command,
            Command::Kinematics {
                model: ModelKind::Youbot,
                ..
            }
        ));
        let cli = Cli::try_parse_from(["jservo-plant", "kinematics"]).unwrap();
        assert!(matches!(
            cli.command,
            Command::Kinematics {
                model: ModelKind::YoubotPaper,
                ..
            }
        ));
        assert!(Cli::try_parse_from(["jservo-plant", "kinematics", "--model", "ur5"]).is_err());
        assert!(Cli::try_parse_from(["jservo-plant"]).is_err());
    }
}
