//! The plant interface: what `jservo-plant` needs of a robot, simulated or real.
//!
//! The process loop (`jservo-plant sim`) is written against [`Robot`] only: read the state,
//! apply a joint-rate command for one period, stop. A hardware adapter is a second
//! implementation of this trait (see `docs/hardware-adapter.md`); [`SimPlant`] is the first.

use nalgebra::{SVector, Vector3};

use crate::sim::{Applied, SimPlant};

/// What the robot reports after a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState<const N: usize> {
    /// Tip position as the external sensor measures it (measurement frame).
    pub tip: Vector3<f64>,
    /// Joint positions from the encoders.
    pub q: SVector<f64, N>,
}

/// A robot the plant process can drive.
pub trait Robot<const N: usize> {
    /// The current measurement.
    fn read(&mut self) -> RobotState<N>;
    /// Executes joint rates `omega` for `dt` seconds and reports what was really executed
    /// (after limits). Must treat non-finite rates as zero.
    fn apply(&mut self, omega: &SVector<f64, N>, dt: f64) -> Applied<N>;
    /// Stops all motion now (watchdog, shutdown).
    fn stop(&mut self);
    /// Whether the measurements come from a simulation.
    fn is_simulated(&self) -> bool;
}

impl<const N: usize> Robot<N> for SimPlant<N> {
    fn read(&mut self) -> RobotState<N> {
        RobotState {
            tip: self.measure(),
            q: *self.q(),
        }
    }

    fn apply(&mut self, omega: &SVector<f64, N>, dt: f64) -> Applied<N> {
        SimPlant::apply(self, omega, dt)
    }

    fn stop(&mut self) {
        // A kinematic robot moves only while rates are applied: nothing to do.
    }

    fn is_simulated(&self) -> bool {
        true
    }
}
