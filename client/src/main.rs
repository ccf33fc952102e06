//! `jservo`: the operator's command-line client.

mod cli;
mod command;

use std::io::ErrorKind;
use std::process::ExitCode;

use clap::Parser;

use cli::{exit, BenchCommand, Cli, Command};
use command::UsageError;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Sim(args) => command::sim::run(args),
        Command::Plot(args) => command::plot::run(args),
        Command::Bench(BenchCommand::Step(args)) => command::bench::step(args),
        Command::Demo(args) => command::demo::run(args),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            if let Some(io) = e.downcast_ref::<std::io::Error>() {
                if io.kind() == ErrorKind::BrokenPipe {
                    return ExitCode::from(exit::OK);
                }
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
