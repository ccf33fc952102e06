//! Every command-line flag of `jservod`, `jservo-plant` and `jservo`, defined once, with the
//! parsers for their values and the TOML config file that can set them.
//!
//! The binaries flatten these groups (clap derive) instead of declaring flags of their own, and
//! a process that starts another (`jservo up`, `jservo bench latency`) builds its command line
//! with the groups' `to_flags`, so a flag cannot mean two things or be passed on wrongly.
#![warn(missing_docs)]

pub mod args;
pub mod config;
pub mod parse;
pub mod sim;

pub use args::{
    ControlArgs, DaemonArgs, DdsArgs, Described, DescriptionArgs, FrankaLinkArgs, JservodArgs,
    LoopParts, PlantArgs, PlantFrankaArgs, PlantKind, PlantProcessArgs, PlantRos2Args,
    PlantSimArgs, RobotArgs, Ros2BridgeArgs, Ros2LinkArgs, Ros2TipSource, RosDistro, SensorArgs,
    SharedArgs, TipSource, TrackArg, UpArgs, WithLoop, FR3_TIP_LINK, FR3_URDF,
};

/// A value that parsed but cannot be used (a target out of reach, a start outside the limits,
/// a description without the tip link): every binary reports it like a clap usage error, with
/// exit code 2.
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// How a process of the robot (`jservod`, `jservo-plant`) ends: every connection closed (the
/// last process of the robot leaves nothing behind), its error said as `PROGRAM: error: ...`,
/// and the exit code: 0, or also 0 for a closed stdout; 2 for a [`UsageError`]; 1 otherwise.
pub fn exit_code(program: &str, outcome: anyhow::Result<()>) -> std::process::ExitCode {
    use jservo_wire::exit;
    jservo_wire::domain::leave_all();
    match outcome {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) if jservo_wire::report::is_broken_pipe(e.as_ref()) => {
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{program}: error: {e:#}");
            std::process::ExitCode::from(if e.is::<UsageError>() {
                exit::USAGE
            } else {
                exit::FAILED
            })
        }
    }
}
