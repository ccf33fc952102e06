//! The controller side of jservo: Jacobian estimators, the task-space controller, the servo step
//! that joins them, setpoint trajectories, target validation, and the offline simulator. The
//! real-time daemon `jservod` (in `src/bin/jservod/`) drives these from its control thread.
//!
//! Architecture invariant: nothing in this library reads a clock, does I/O, or starts a thread.
//! Time and data come in as arguments.
#![warn(missing_docs)]

pub mod controller;
pub mod estimator;
pub mod offline;
pub mod servo;
pub mod trajectory;
pub mod workspace;
