//! The operator's client as a library: the `jservo` binary (`main.rs`) is its command line,
//! and the Python package (`client/python`) calls the same commands' code: the simulator's
//! run and summary, the link to a running daemon, the recordings.

pub mod cli;
pub mod command;
