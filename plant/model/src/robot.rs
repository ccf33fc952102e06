//! The plant interface: what `jservo-plant` needs of a robot, simulated or real.
//!
//! The process loop (`jservo-plant sim`) is written against [`Robot`] only: read the state,
//! apply a joint-rate command for one period, stop. A hardware adapter is a second
//! implementation of this trait (see `docs/hardware-adapter.md`); [`SimPlant`] is the first.

use nalgebra::SVector;

use crate::sim::{Applied, Frame, SimPlant};

/// What the robot reports after a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState<const N: usize> {
    /// The newest tip frame of the external sensor (measurement frame), with the time it was
    /// captured at on the robot's clock (seconds since the robot started).
    pub frame: Frame,
    /// Joint positions from the encoders, now.
    pub q: SVector<f64, N>,
    /// The robot's clock now, seconds since it started.
    pub time: f64,
}

/// A robot the plant process can drive.
pub trait Robot<const N: usize> {
    /// The current measurement.
    fn read(&mut self) -> RobotState<N>;
    /// Executes joint rates `omega` for `dt` seconds and reports what was really executed
    /// (from the encoders, after limits and lag). Must treat non-finite rates as zero.
    fn apply(&mut self, omega: &SVector<f64, N>, dt: f64) -> Applied<N>;
    /// Stops all motion now (watchdog, shutdown).
    fn stop(&mut self);
    /// A new command was taken: `rates` (zeros for one refused), the daemon's command `seq`,
    /// written at `sent_ns` on its CLOCK_MONOTONIC. A robot behind a link sends it on now,
    /// rather than at the next [`apply`](Robot::apply) (a wake-up later); a simulator has
    /// nothing to do until it integrates.
    fn commanded(&mut self, _rates: &SVector<f64, N>, _seq: u64, _sent_ns: u64) {}
    /// Whether the measurements come from a simulation.
    fn is_simulated(&self) -> bool;
    /// Whether the robot's measurements are current: false while a hardware link has lost
    /// the robot (the plant then publishes nothing, and the daemon finds its plant lost).
    fn available(&self) -> bool {
        true
    }
    /// Where the tip really is, if the robot can know it (a simulation; hardware only has its
    /// sensor: None).
    fn true_tip(&self) -> Option<nalgebra::Vector3<f64>> {
        None
    }
}

impl<const N: usize> Robot<N> for SimPlant<N> {
    fn read(&mut self) -> RobotState<N> {
        RobotState {
            frame: self.frame(),
            q: *self.encoders(),
            time: self.time(),
        }
    }

    fn apply(&mut self, omega: &SVector<f64, N>, dt: f64) -> Applied<N> {
        SimPlant::apply(self, omega, dt)
    }

    fn stop(&mut self) {
        self.halt();
    }

    fn true_tip(&self) -> Option<nalgebra::Vector3<f64>> {
        Some(SimPlant::true_tip(self))
    }

    fn is_simulated(&self) -> bool {
        true
    }
}
