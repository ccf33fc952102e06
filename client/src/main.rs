//! `jservo`: the operator's command-line client.

mod cli;
mod command;

use std::io::ErrorKind;
use std::process::ExitCode;

use clap::Parser;

use cli::{exit, BenchCommand, Cli, Command};
use command::{Exit, UsageError};

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Sim(args) => command::sim::run(args),
        Command::Plot(args) => command::plot::run(args),
        Command::Bench(BenchCommand::Step(args)) => command::bench::step(args),
        Command::Bench(BenchCommand::Latency(args)) => command::latency::latency(args),
        Command::Bench(BenchCommand::Pong(args)) => command::latency::pong(args),
        Command::Demo(args) => command::demo::run(args),
        Command::Up(args) => command::updown::up(args),
        Command::Down(args) => command::updown::down(args),
        Command::Status(args) => command::ops::status(args),
        Command::Watch(args) => command::ops::watch(&args.robot),
        Command::Goto(args) => command::ops::goto(args),
        Command::Track(args) => command::ops::track(args),
        Command::Hold(args) => command::ops::simple(&args.robot, command::ops::Simple::Hold),
        Command::Gains(args) => command::ops::gains(args),
        Command::Estimator(args) => command::ops::estimator(args),
        Command::ResetEstimator(args) => {
            command::ops::simple(&args.robot, command::ops::Simple::ResetEstimator)
        }
        Command::Feedforward(args) => command::ops::feedforward(args),
        Command::Stats(args) => command::ops::stats(args),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            if let Some(io) = e.downcast_ref::<std::io::Error>() {
                if io.kind() == ErrorKind::BrokenPipe {
                    return ExitCode::from(exit::OK);
                }
            }
            if let Some(x) = e.downcast_ref::<Exit>() {
                eprintln!("jservo: {x}");
                return ExitCode::from(x.code);
            }
            eprintln!("jservo: error: {e:#}");
            if e.downcast_ref::<UsageError>().is_some() {
                ExitCode::from(exit::USAGE)
            } else {
                ExitCode::from(exit::FAILED)
            }
        }
    }
}
