//! The simulated plant's command-line options, defined once for `jservo-plant sim`, `jservo sim`
//! and `jservo up` (clap derive; parsing only).

use clap::Args;
use jservo_wire::args::{finite, vec3};

use crate::kinematics::ModelKind;
use crate::sim::PlantOptions;

/// How the simulated robot and its sensor really are.
#[derive(Debug, Clone, Args)]
pub struct PlantArgs {
    /// Kinematic model of the simulated robot: youbot-paper or youbot (URDF chain).
    #[arg(long, default_value = "youbot-paper")]
    pub plant_model: ModelKind,
    /// Standard deviation of the tip measurement noise per axis, metres.
    #[arg(long, default_value_t = 0.0, value_name = "SIGMA", value_parser = finite)]
    pub noise_m: f64,
    /// The tip is measured in a frame rotated by this angle about z (uncalibrated sensor).
    #[arg(long, default_value_t = 0.0, value_name = "DEG", value_parser = finite)]
    pub sensor_yaw_deg: f64,
    /// Origin of the measurement frame, metres.
    #[arg(long, value_name = "X,Y,Z", value_parser = vec3, default_value = "0,0,0")]
    pub sensor_offset: [f64; 3],
    /// The measurement lags the robot by this many control steps.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub delay_steps: usize,
}

impl Default for PlantArgs {
    fn default() -> Self {
        PlantArgs {
            plant_model: ModelKind::YoubotPaper,
            noise_m: 0.0,
            sensor_yaw_deg: 0.0,
            sensor_offset: [0.0; 3],
            delay_steps: 0,
        }
    }
}

impl PlantArgs {
    /// The simulator's options, with noise seed `seed`.
    pub fn options(&self, seed: u64) -> PlantOptions {
        PlantOptions {
            model: self.plant_model,
            noise_m: self.noise_m,
            sensor_yaw_deg: self.sensor_yaw_deg,
            sensor_offset: self.sensor_offset,
            delay_steps: self.delay_steps,
            seed,
        }
    }

    /// The same options as `jservo-plant sim` flags (for a process that starts the plant).
    pub fn to_flags(&self) -> Vec<String> {
        vec![
            "--plant-model".to_owned(),
            self.plant_model.to_string(),
            "--noise-m".to_owned(),
            self.noise_m.to_string(),
            "--sensor-yaw-deg".to_owned(),
            self.sensor_yaw_deg.to_string(),
            "--sensor-offset".to_owned(),
            self.sensor_offset.map(|v| v.to_string()).join(","),
            "--delay-steps".to_owned(),
            self.delay_steps.to_string(),
        ]
    }
}
