//! `jservo-plant`: the robot side of jservo as its own process.

mod process;

use std::io::{self, ErrorKind};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::{Args, Parser, Subcommand};
use jservo_plant::{kinematics_cli, ModelKind, PlantArgs, SimPlant, YoubotQ};
use jservo_wire::alloc_count::CountingAlloc;
use jservo_wire::rt::RtOptions;
use jservo_wire::Names;

/// Counts allocations of the loop thread after warm-up (reported at exit).
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// The robot side of jservo: the simulated youBot process, and its kinematic models.
#[derive(Debug, Parser)]
#[command(name = "jservo-plant", version, about)]
#[command(
    after_help = "Exit codes: 0 ok, 1 failure (some input line failed, I/O or IPC error, \
another plant already runs for the robot), 2 usage error."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Forward kinematics and Jacobian for joint vectors read as JSON lines on stdin.
    ///
    /// Each input line is `{"q": [x, y, phi, q1, q2, q3, q4, q5]}` (metres, radians; arm zero =
    /// candle). Each answer line is `{"tip": [x, y, z], "jacobian": [[8], [8], [8]]}` with rows
    /// x, y, z. An invalid line is answered `{"error": "...", "line": N}` and the rest is still
    /// processed; blank lines are skipped. Exit code 1 if any line failed.
    Kinematics {
        /// Kinematic model: `youbot-paper` (home tip [0.143, 0, 0.648]) or `youbot` (URDF chain).
        #[arg(long, default_value = "youbot-paper")]
        model: ModelKind,
    },
    /// Run the simulated youBot as a process that `jservod` drives over shared memory.
    ///
    /// On each command it applies the joint rates for the period the command names (clamped at
    /// the joint limits), then publishes the new measurement. With no command for
    /// --watchdog-ms it stops the robot and says so; it resumes when commands return.
    /// Stop it with Ctrl-C or SIGTERM.
    Sim(SimArgs),
}

/// `jservo-plant sim`.
#[derive(Debug, Args)]
struct SimArgs {
    /// Robot name: the services live under `jservo/<robot>/`; must match the daemon's.
    #[arg(long, default_value = "youbot")]
    robot: String,
    /// Stop the robot after this many milliseconds without a command.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=60_000))]
    watchdog_ms: u64,
    /// How the simulated robot and its sensor really are.
    #[command(flatten)]
    plant: PlantArgs,
    /// Seed of the measurement noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// SCHED_FIFO priority of the loop thread (1..99; below the daemon's 80 by default).
    #[arg(long, default_value_t = 79, value_parser = clap::value_parser!(u8).range(1..=99))]
    priority: u8,
    /// Pin the loop thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Skip memory locking, SCHED_FIFO and pinning.
    #[arg(long)]
    no_rt: bool,
}

fn run_sim(args: SimArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    let names = Names::new(&args.robot)?;
    let options = args.plant.options(args.seed);
    let mut plant = SimPlant::new(Box::new(options.model.build()), YoubotQ::zeros(), &options)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    let loop_opts = process::LoopOptions {
        names,
        watchdog_ns: args.watchdog_ms * 1_000_000,
        rt: RtOptions {
            disabled: args.no_rt,
            priority: args.priority,
            cpu: args.cpu,
        },
    };
    let summary = std::thread::Builder::new()
        .name("jservo-plant".into())
        .spawn(move || process::run(&mut plant, &loop_opts, stop))
        .context("starting the loop thread")?
        .join()
        .map_err(|_| anyhow::anyhow!("the loop thread panicked"))??;
    println!("jservo-plant: stopped");
    println!("  commands applied        {}", summary.commands);
    println!("  commands refused        {}", summary.refused);
    println!("  watchdog stops          {}", summary.watchdog_trips);
    println!("  joint clamps            {}", summary.clamped);
    match summary.allocations {
        Some((a, f)) => println!("  loop allocations        {a} allocs, {f} frees after warm-up"),
        None => println!("  loop allocations        not measured (warm-up not finished)"),
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Sim(args) => match run_sim(args) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("jservo-plant: error: {e:#}");
                ExitCode::from(1)
            }
        },
        Command::Kinematics { model } => {
            let stdin = io::stdin().lock();
            let stdout = io::BufWriter::new(io::stdout().lock());
            match kinematics_cli::run(&model.build(), stdin, stdout) {
                Ok(summary) if summary.failed == 0 => ExitCode::SUCCESS,
                Ok(summary) => {
                    eprintln!(
                        "jservo-plant: {} of {} lines failed",
                        summary.failed,
                        summary.failed + summary.ok
                    );
                    ExitCode::from(1)
                }
                Err(e) if e.kind() == ErrorKind::BrokenPipe => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("jservo-plant: {e}");
                    ExitCode::from(1)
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
                model: ModelKind::Youbot
            }
        ));
        let cli = Cli::try_parse_from(["jservo-plant", "kinematics"]).unwrap();
        assert!(matches!(
            cli.command,
            Command::Kinematics {
                model: ModelKind::YoubotPaper
            }
        ));
        assert!(Cli::try_parse_from(["jservo-plant", "kinematics", "--model", "ur5"]).is_err());
        assert!(Cli::try_parse_from(["jservo-plant"]).is_err());
    }
}
