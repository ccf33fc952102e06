//! The controller side of jservo as pure maths: Jacobian estimators, the task-space controller,
//! the servo step that joins them, setpoint trajectories, target validation, the control loop's
//! rules as a state machine ([`supervisor`]), the reported figures ([`metrics`]), and the
//! offline simulator. The daemon `jservod` drives these from its control thread; `jservo sim`
//! drives them on simulated time.
//!
//! **Architecture Invariant:** nothing here reads a clock, does I/O or starts a thread. Time and
//! data come in as arguments. The crate depends on no IPC, CLI, serialisation or OS crate
//! (checked by `tests/tests/architecture.rs`; clippy's `disallowed-methods` in this crate's
//! `clippy.toml` refuses clocks, files, threads and printing).
#![warn(missing_docs)]
// Pure: no I/O, no clock, no threads, and no unsafe code either.
#![forbid(unsafe_code)]

pub mod ids;

pub mod bench;
pub mod claims;
pub mod controller;
pub mod defaults;
pub mod estimator;
pub mod excitation;
pub mod faults;
pub mod health;
pub mod history;
pub mod human;
pub mod latency;
pub mod metrics;
pub mod offline;
pub mod pacing;
pub mod progress;
pub mod request;
pub mod servo;
pub mod singularity;
pub mod supervisor;
pub mod task;
pub mod trajectory;
pub mod workspace;
