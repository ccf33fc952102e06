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

pub use args::{
    ControlArgs, DaemonArgs, JservodArgs, PlantArgs, PlantProcessArgs, PlantSimArgs, RobotArgs,
    SharedArgs, TrackArg, UpArgs,
};
