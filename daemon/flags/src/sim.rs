//! `jservo sim`'s flags, and the simulation they describe (`SimSpec`): in a library, so that
//! `jservo sim`, `jservo replay` (which rebuilds a recorded run from its flags) and any other
//! front end read them the same way.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use jservo_core::defaults;
use jservo_core::offline::arm::{ArmChoices, ArmPath};
use jservo_core::offline::{Scenario, SimSpec};
use jservo_core::task::TaskKind;

use crate::parse::{finite, position, seconds, swing, vec3};
use crate::{ControlArgs, DescriptionArgs, PlantArgs};

/// The paper's experiments, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ScenarioArg {
    /// Home → [1, 0.75, 0.25], Kp 0.7, 15 s.
    Regulation,
    /// The paper's double loop (eq. 26), Kp 1.75, 10 s.
    Tracking,
}

impl From<ScenarioArg> for Scenario {
    fn from(s: ScenarioArg) -> Scenario {
        match s {
            ScenarioArg::Regulation => Scenario::Regulation,
            ScenarioArg::Tracking => Scenario::Tracking,
        }
    }
}

/// The path of `jservo sim --scenario tracking --robot-model`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PathArg {
    /// A horizontal circle of 5 cm around the start's tip, 10 s per loop.
    Circle,
    /// The paper's eq. 26 path, as the built-in youBot follows it.
    Paper,
}

/// `jservo sim`.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// Which experiment.
    #[arg(long, value_enum, default_value = "regulation")]
    pub scenario: ScenarioArg,
    /// Control rate in Hz (10..100000).
    #[arg(long, default_value_t = f64::from(defaults::RATE_HZ), value_parser = finite)]
    pub rate: f64,
    /// Simulated seconds [default: 15 for regulation, 10 for tracking].
    #[arg(long, value_name = "S", value_parser = seconds)]
    pub duration: Option<f64>,
    /// The regulation's target, metres, instead of the paper's [1, 0.75, 0.25] (checked
    /// against the robot's reach).
    #[arg(long, value_name = "X,Y,Z", value_parser = position, allow_negative_numbers = true)]
    pub target: Option<[f64; 3]>,
    /// With `--task pose`: the target orientation as roll, pitch and yaw in radians about the
    /// sensor frame's fixed x, y and z axes (R = Rz(yaw)·Ry(pitch)·Rx(roll)) [default: the
    /// start's orientation turned 0.3 rad about the sensor's x axis].
    #[arg(long, value_name = "R,P,Y", value_parser = vec3, allow_negative_numbers = true)]
    pub target_rpy: Option<[f64; 3]>,
    /// With `--scenario tracking --robot-model`: the path the tip follows, `circle` (5 cm
    /// around the start's tip, 10 s per loop) or `paper` (the youBot's eq. 26 path in the
    /// sensor's frame: two loops of 0.5 m in 10 s, 0–0.25 m high; start the tip on it)
    /// [default: circle; the built-in youBot always follows the paper's].
    #[arg(long, value_enum, value_name = "PATH")]
    pub path: Option<PathArg>,
    /// With `--task pose --scenario tracking --robot-model`: swing the target orientation
    /// about the sensor's z axis by ±RAD, once per loop of the path (absent: the orientation
    /// stays still).
    #[arg(long, value_name = "RAD", value_parser = swing)]
    pub swing_rad: Option<f64>,
    /// Estimator and controller: the same flags as `jservod`'s.
    #[command(flatten)]
    pub control: ControlArgs,
    /// How the simulated robot really is: the same flags as `jservo-plant sim`'s.
    #[command(flatten)]
    pub plant: PlantArgs,
    /// Write every step to this CSV file (for `jservo plot`).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Record every step to this new MCAP file, as `jservod --record` does (Foxglove,
    /// `jservo plot` and `jservo replay` read it).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Print one JSON object with the results instead of the human summary.
    #[arg(long)]
    pub json: bool,
    /// Simulate another robot: with --robot-model the task is a regulation to `--target`
    /// (default: 5 cm from the start along +x, +y and −z, less what the arm cannot do there),
    /// or with `--scenario tracking` a horizontal circle of 5 cm around the start's tip, 10 s
    /// per loop, from `--start`; the sensor and drive flags apply as they do to the youBot.
    #[command(flatten)]
    pub description: DescriptionArgs,
}

impl SimArgs {
    /// The run's specification from the flags (the built-in youBot's: its target checked
    /// against its reach).
    pub fn spec(&self) -> Result<SimSpec, String> {
        let args = self;
        args.plant.youbot_start()?;
        let mut spec = args.base_spec()?;
        if let Some(t) = args.target {
            if spec.scenario != Scenario::Regulation {
                return Err(
                    "--target is the regulation's target: drop it or use --scenario regulation"
                        .into(),
                );
            }
            jservo_core::workspace::Workspace::for_youbot(&args.control.nominal_model.build())
                .check_point(t)
                .map_err(|e| format!("--target refused: {e}"))?;
            spec.target = Some(t);
        }
        Ok(spec)
    }

    /// The specification from every flag but the target (another arm's run adds its own,
    /// [`SimArgs::arm_choices`]).
    pub fn base_spec(&self) -> Result<SimSpec, String> {
        let args = self;
        let scenario: Scenario = args.scenario.into();
        let c = &args.control;
        let mut spec = SimSpec::paper(scenario, c.estimator);
        spec.rate_hz = args.rate;
        spec.duration_s = args.duration.unwrap_or(scenario.default_duration());
        spec.kp = c.kp_or_paper(scenario == Scenario::Tracking);
        spec.feedforward = c.feedforward;
        spec.max_rate = c.max_rate;
        spec.nominal = c.nominal_model;
        spec.settle_s = c.settle_s;
        spec.plant = args.plant.options();
        spec.plant.validate().map_err(|e| e.to_string())?;
        spec.kalman = c.kalman().map_err(|e| e.to_string())?;
        spec.anchored = c.anchored();
        spec.stamp_latency_s = c.stamp_latency_s();
        spec.posture_gain = c.posture_gain_or_default(scenario == Scenario::Tracking);
        spec.limit_gain = c.limit_gain;
        spec.speed_damping = c.speed_damping;
        spec.singularity = c.singularity_band;
        spec.singularity_source = c.singularity_source;
        spec.excite_s = c.excite_s;
        spec.task = c.task;
        spec.pose = c.pose().map_err(|e| format!("--pose-weight: {e}"))?;
        if args.target_rpy.is_some() && c.task != TaskKind::Pose {
            return Err("--target-rpy is the pose task's orientation: add --task pose".into());
        }
        Ok(spec)
    }

    /// What the flags choose of another arm's run (`None`: the arm's default).
    pub fn arm_choices(&self) -> ArmChoices {
        ArmChoices {
            target: self.target,
            target_rpy: self.target_rpy,
            path: self.path.map(|p| match p {
                PathArg::Circle => ArmPath::Circle,
                PathArg::Paper => ArmPath::Paper,
            }),
            swing_rad: self.swing_rad,
        }
    }

    /// The flags that rebuild this run's loop (for a recording's configuration).
    pub fn to_flags(&self) -> Vec<String> {
        let scenario = match self.scenario {
            ScenarioArg::Regulation => "regulation",
            ScenarioArg::Tracking => "tracking",
        };
        let mut out = vec![
            format!("--scenario={scenario}"),
            format!("--rate={}", crate::parse::num(self.rate)),
        ];
        if let Some(d) = self.duration {
            out.push(format!("--duration={}", crate::parse::num(d)));
        }
        if let Some(t) = &self.target {
            out.push(format!("--target={}", crate::parse::num3(t)));
        }
        if let Some(t) = &self.target_rpy {
            out.push(format!("--target-rpy={}", crate::parse::num3(t)));
        }
        if let Some(p) = self.path {
            out.push(
                match p {
                    PathArg::Circle => "--path=circle",
                    PathArg::Paper => "--path=paper",
                }
                .into(),
            );
        }
        if let Some(a) = self.swing_rad {
            out.push(format!("--swing-rad={}", crate::parse::num(a)));
        }
        out.extend(self.description.to_flags());
        out.extend(self.control.to_flags());
        out.extend(self.plant.to_flags());
        out
    }
}
