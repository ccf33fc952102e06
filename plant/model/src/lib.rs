//! The robot side of jservo as pure maths: kinematic models, the simulated plant, and the
//! [`Robot`] trait the plant process is written against.
//!
//! **Architecture Invariant:** nothing here reads a clock, does I/O or starts a thread; time is
//! the step length passed in, randomness a seeded generator. The crate depends on no IPC, CLI,
//! serialisation or OS crate (checked by `tests/tests/architecture.rs`).
#![warn(missing_docs)]
// Pure: no I/O, no clock, no threads, and no unsafe code either.
#![forbid(unsafe_code)]

pub mod camera;
pub mod chain;
pub mod joints;
pub mod kinematics;
pub mod plant_loop;
pub mod robot;
pub mod sim;
pub mod so3;
pub mod tip_feed;

pub use kinematics::{JointLimit, JointVector, Kinematics, ModelKind, Youbot, YoubotQ, YOUBOT_DOF};
pub use robot::{Robot, RobotState};
pub use sim::{Frame, PlantOptions, SensorFrame, SimPlant};
