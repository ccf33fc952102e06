//! The robot side of jservo: kinematic models, the simulated plant, and (in the `jservo-plant`
//! binary) the process that exchanges commands and measurements with the daemon.
//!
//! Everything in this library is pure computation: no I/O, no clock reads, no threads.
#![warn(missing_docs)]

pub mod kinematics;
pub mod kinematics_cli;
pub mod plant_args;
pub mod robot;
pub mod sim;

pub use kinematics::{JointLimit, Kinematics, ModelKind, Youbot, YoubotQ, YOUBOT_DOF};
pub use plant_args::PlantArgs;
pub use robot::{Robot, RobotState};
pub use sim::{PlantOptions, SensorFrame, SimPlant};
