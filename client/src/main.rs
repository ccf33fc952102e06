//! `jservo`: the operator's command-line client.

use std::ffi::OsString;
use std::process::ExitCode;

use clap::Parser;
use jservo_wire::control::Request;
use jservo_wire::report;

use jservo_client::cli::{self, exit, BenchCommand, Cli, Command};
use jservo_client::command::{self, Exit, UsageError};

fn config(args: &cli::ConfigArgs) -> anyhow::Result<u8> {
    if !args.default {
        return Err(UsageError(
            "say what to print: `jservo config --default` prints a file with every key".into(),
        )
        .into());
    }
    jservo_wire::out!("{}", jservo_flags::config::template());
    Ok(exit::OK)
}

fn main() -> ExitCode {
    let mut cli = Cli::parse().checked().unwrap_or_else(|e| e.exit());
    if let Err(e) = jservo_wire::operators::check_environment() {
        eprintln!("jservo: error: {e}");
        return ExitCode::from(exit::USAGE);
    }
    jservo_wire::fatal::install(
        "jservo",
        "this command died; the daemon and the plant are other processes and go on. If \
         commands keep failing, restart the robot (`jservo down`, then `jservo up`): the first \
         process to start clears its shared memory",
        None,
    );
    let tail = || std::env::args_os().skip(2).collect::<Vec<OsString>>();
    match &mut cli.command {
        Command::Up(up) => {
            if let Some(file) = up.shared.config.clone() {
                *up = jservo_flags::config::parse_with_file("jservo up", &tail(), &file)
                    .unwrap_or_else(|e| e.exit());
            }
        }
        Command::Ros2(bridge) => {
            if let Some(file) = bridge.config.clone() {
                *bridge = jservo_flags::config::parse_with_file("jservo ros2", &tail(), &file)
                    .unwrap_or_else(|e| e.exit());
            }
        }
        _ => {}
    }
    // Commands that start or stop this user's own processes do not address another user's
    // robot: with JSERVO_OWNER naming someone else they would start a second robot, or signal
    // nothing, and say something confusing after 15 s.
    let starts = match &cli.command {
        Command::Up(_) => Some("up"),
        Command::Down(_) => Some("down"),
        Command::Demo(_) => Some("demo"),
        Command::Bench(BenchCommand::Latency(_)) => Some("bench latency"),
        Command::Bench(BenchCommand::Pong(_)) => Some("bench pong"),
        _ => None,
    };
    if let Some(what) = starts {
        match jservo_wire::operators::owner() {
            Ok(None) => {}
            Ok(Some(uid)) => {
                eprintln!(
                    "jservo: error: `jservo {what}` starts or stops this user's own processes, \
                     but {}={uid} names another user's robot: unset it, or ask that user",
                    jservo_wire::operators::OWNER_ENV
                );
                return ExitCode::from(exit::USAGE);
            }
            Err(e) => {
                eprintln!("jservo: error: {e}");
                return ExitCode::from(exit::USAGE);
            }
        }
    }
    let result = match &cli.command {
        Command::Sim(args) => command::sim::run(args),
        Command::Plot(args) => command::plot::run(args),
        Command::Record(args) => command::recording::record(args),
        Command::Replay(args) => command::recording::replay(args),
        Command::Bench(BenchCommand::Step(args)) => command::bench::step(args),
        Command::Bench(BenchCommand::Latency(args)) => command::latency::latency(args),
        Command::Bench(BenchCommand::Pong(args)) => command::latency::pong(args),
        Command::Demo(args) => command::demo::run(args),
        Command::Up(args) => command::updown::up(args),
        Command::Down(args) => command::updown::down(args),
        Command::Status(args) => command::ops::status(args),
        Command::Watch(args) => command::ops::watch(&args.robot),
        Command::Config(args) => config(args),
        Command::Goto(args) => command::ops::goto(args),
        Command::Track(args) => command::ops::track(args),
        Command::Hold(args) => command::ops::simple(&args.robot, Request::Hold),
        Command::Stop(args) => command::ops::simple(&args.robot, Request::Stop),
        Command::Release(args) => command::ops::simple(&args.robot, Request::Release),
        Command::Gains(args) => command::ops::gains(args),
        Command::Estimator(args) => command::ops::estimator(args),
        Command::ResetEstimator(args) => command::ops::simple(&args.robot, Request::ResetEstimator),
        Command::Feedforward(args) => command::ops::feedforward(args),
        Command::Stream(args) => command::stream::run(args),
        Command::TipFeed(args) => command::tip_feed::run(args),
        Command::Ros2(args) => command::ros2::run(args),
        Command::Faults(args) => command::ops::faults(args),
        Command::Stats(args) => command::ops::stats(args),
    };
    // Every connection is closed: if this was the robot's last process, nothing is left.
    jservo_wire::domain::leave_all();
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            if report::is_broken_pipe(e.as_ref()) {
                return ExitCode::from(exit::OK);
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
