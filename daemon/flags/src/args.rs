//! The flag groups. Each flag is declared once, in one of these structs; the binaries flatten
//! the groups they take (`jservod`: shared + daemon; `jservo-plant sim`: shared + plant +
//! plant process; `jservo up`: all of them; `jservo sim`: control + plant), so a flag has the
//! same name, default, parser and help everywhere. Each group's `to_flags` writes it back as
//! `--name=value` words (negative numbers included) for a process that starts another.

use std::path::PathBuf;
use std::sync::Arc;

use clap::{Args, ValueEnum};
use jservo_core::controller::{check_gain_for_rate, ConfigError, ControllerConfig};
use jservo_core::defaults;
use jservo_core::estimator::{
    AnchoredConfig, EstimatorKind, EstimatorSetup, FilterError, KalmanConfig,
};
use jservo_core::servo::Servo;
use jservo_core::singularity::{SigmaSource, SingularityBand};
use jservo_core::supervisor::{Goal, Supervisor, SupervisorConfig};
use jservo_core::task::{Task, TaskKind, DEFAULT_POSE_WEIGHT};
use jservo_core::trajectory::Trajectory;
use jservo_core::workspace::Workspace;
use jservo_model::chain::{Chain, ChainModel};
use jservo_model::joints::{at_joints, AtJoints, MAX_DOF};
use jservo_model::sim::MAX_DELAY_STEPS;
use jservo_model::{Kinematics, ModelKind, PlantOptions};
use nalgebra::{SVector, Vector3};

use crate::parse::{self, num, num3, JointList};

pub use crate::parse::{seconds, MAX_SECONDS};

/// A robot name (the iceoryx2 service prefix): 1..=32 of `A-Z a-z 0-9 - _`.
pub fn robot(s: &str) -> Result<String, String> {
    jservo_wire::Names::new(s)
        .map(|n| n.robot().to_owned())
        .map_err(|e| e.to_string())
}

fn push(out: &mut Vec<String>, name: &str, value: impl std::fmt::Display) {
    out.push(format!("--{name}={value}"));
}

fn push_opt<T: std::fmt::Display>(out: &mut Vec<String>, name: &str, value: &Option<T>) {
    if let Some(v) = value {
        push(out, name, v);
    }
}

fn push_flag(out: &mut Vec<String>, name: &str, on: bool) {
    if on {
        out.push(format!("--{name}"));
    }
}

/// `--robot` alone, for the operator's commands.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct RobotArgs {
    /// Robot name: the services live under `jservo/<robot>/`. Without --robot, the
    /// environment's JSERVO_ROBOT names it (so a shell can be set to one robot).
    #[arg(long, env = "JSERVO_ROBOT", default_value = defaults::ROBOT, value_name = "NAME",
          value_parser = robot)]
    pub robot: String,
}

/// Which robot: the youBot's built-in models, or an arm described in URDF.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct DescriptionArgs {
    /// The robot described in this URDF file instead of the youBot: its chain from
    /// `--base-link` to `--tip-link` (1 to 10 revolute or prismatic joints, fixed ones folded
    /// in) is the nominal model and, in a simulator, the robot (`--nominal-model` and
    /// `--plant-model` are the youBot's and do not apply). Shipped: plant/robots/ur5e.urdf
    /// (tip tool0), panda.urdf (panda_link8), planar3r.urdf (tool), youbot.urdf (tip_link).
    /// A regular file of at most 4 MiB, nested at most 32 deep (docs/data-files.md).
    #[arg(long, value_name = "FILE.urdf", requires = "tip_link")]
    pub robot_model: Option<PathBuf>,
    /// With --robot-model: the link whose position the task controls.
    #[arg(long, value_name = "LINK", requires = "robot_model")]
    pub tip_link: Option<String>,
    /// With --robot-model: the link the chain starts at [default: the description's root].
    #[arg(long, value_name = "LINK", requires = "robot_model")]
    pub base_link: Option<String>,
}

/// A robot read from its description.
#[derive(Debug, Clone, PartialEq)]
pub struct Described {
    /// The chain from the base link to the tip link.
    pub chain: Chain,
    /// What to call it: the file's name without `.urdf`.
    pub name: String,
}

impl Described {
    /// The joints' names, comma-separated.
    pub fn joint_names(&self) -> String {
        let names: Vec<&str> = self.chain.joints.iter().map(|j| j.name.as_str()).collect();
        names.join(", ")
    }

    /// The chain as an `N`-joint model (the caller dispatched on its joint count).
    pub fn model<const N: usize>(&self) -> ChainModel<N> {
        ChainModel::new(self.chain.clone(), &self.name).expect("N is the chain's joint count")
    }

    /// The start pose: `given` (one value per joint, within the limits), or the middle of
    /// each joint's limits (0 for a joint without).
    pub fn start_pose(&self, given: Option<&JointList>) -> Result<Vec<f64>, String> {
        let joints = &self.chain.joints;
        let q = match given {
            Some(list) if list.0.len() != joints.len() => {
                return Err(format!(
                    "--start has {} values; the chain has {} joints ({})",
                    list.0.len(),
                    joints.len(),
                    self.joint_names()
                ))
            }
            Some(list) => list.0.clone(),
            None => joints
                .iter()
                .map(|j| {
                    let l = j.limit;
                    if l.lower.is_finite() && l.upper.is_finite() {
                        0.5 * (l.lower + l.upper)
                    } else {
                        0.0
                    }
                })
                .collect(),
        };
        for (j, qi) in joints.iter().zip(&q) {
            if *qi < j.limit.lower || *qi > j.limit.upper {
                return Err(format!(
                    "--start: {} = {qi} is outside its limits [{}, {}]",
                    j.name, j.limit.lower, j.limit.upper
                ));
            }
        }
        Ok(q)
    }

    /// [`Described::start_pose`] for the `N`-joint model.
    pub fn start<const N: usize>(
        &self,
        given: Option<&JointList>,
    ) -> Result<SVector<f64, N>, String> {
        let q = self.start_pose(given)?;
        if q.len() != N {
            return Err(format!("the chain has {} joints, not {N}", q.len()));
        }
        Ok(SVector::from_column_slice(&q))
    }
}

impl DescriptionArgs {
    /// The described robot, read and checked; None for the youBot's built-in models.
    pub fn load(&self) -> Result<Option<Described>, String> {
        let Some(path) = &self.robot_model else {
            return Ok(None);
        };
        let tip = self.tip_link.as_deref().unwrap_or_default();
        let chain = jservo_urdf::chain_from_file(path, self.base_link.as_deref(), tip)
            .map_err(|e| format!("--robot-model: {e}"))?;
        if !(1..=MAX_DOF).contains(&chain.dof()) {
            return Err(format!(
                "--robot-model: the chain from {} to {} has {} joints; 1 to {MAX_DOF} are \
                 supported",
                chain.base,
                chain.tip,
                chain.dof()
            ));
        }
        let name = path
            .file_stem()
            .map_or("robot".to_owned(), |s| s.to_string_lossy().into_owned());
        Ok(Some(Described { chain, name }))
    }

    /// As `--name=value` words, the file as an absolute path (a process started elsewhere
    /// finds it too).
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(path) = &self.robot_model {
            let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.clone());
            push(&mut out, "robot-model", path.display());
        }
        push_opt(&mut out, "tip-link", &self.tip_link);
        push_opt(&mut out, "base-link", &self.base_link);
        out
    }
}

/// Flags of both processes (`jservod` and `jservo-plant sim`), given once to `jservo up`.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct SharedArgs {
    /// Robot name: the services live under `jservo/<robot>/`; daemon and plant must agree.
    /// Without --robot (or a config key), the environment's JSERVO_ROBOT names it, as for the
    /// operator's commands.
    #[arg(long, env = "JSERVO_ROBOT", default_value = defaults::ROBOT, value_name = "NAME",
          value_parser = robot)]
    pub robot: String,
    /// Which robot (daemon and plant must agree: they refuse each other's messages if their
    /// joint counts differ).
    #[command(flatten)]
    pub description: DescriptionArgs,
    /// Skip memory locking, SCHED_FIFO and pinning.
    #[arg(long)]
    pub no_rt: bool,
    /// Read flags from this TOML file: the keys are the flags' names without `--` (see
    /// `jservo config --default`); flags on the command line win over the file. A regular
    /// file of at most 1 MiB.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

impl SharedArgs {
    /// As `--name=value` words (`--config` is not passed on: the caller has read it).
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        push(&mut out, "robot", &self.robot);
        out.extend(self.description.to_flags());
        push_flag(&mut out, "no-rt", self.no_rt);
        out
    }
}

/// How the estimator and the controller are set up: the same flags for the daemon and the
/// offline simulator.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct ControlArgs {
    /// Jacobian estimator.
    #[arg(long, default_value_t = defaults::ESTIMATOR,
          value_parser = parse::named::<EstimatorKind>(&EstimatorKind::NAMES))]
    pub estimator: EstimatorKind,
    /// Proportional gain, 1/s: one value or KX,KY,KZ [default: 0.7 for a point, 1.75 for the
    /// paper's path].
    #[arg(long, value_name = "K|KX,KY,KZ", value_parser = parse::gains)]
    pub kp: Option<[f64; 3]>,
    /// Add the target's velocity to the command, `on` or `off`. It changes nothing for a
    /// still target; on a moving one the P law alone trails by about speed/Kp (0.3 m on the
    /// paper's path), so it is on everywhere unless turned off (`--feedforward` alone: on).
    #[arg(long, value_name = "on|off", default_value = "on", default_missing_value = "on",
          num_args = 0..=1, value_parser = parse::on_off,
          action = clap::ArgAction::Set)]
    pub feedforward: bool,
    /// Kinematic model the controller believes in (the initial Ĵ, the `model` estimator, the
    /// workspace check).
    #[arg(long, default_value_t = defaults::MODEL,
          value_parser = parse::named::<ModelKind>(&ModelKind::NAMES))]
    pub nominal_model: ModelKind,
    /// Joint-rate limit on every joint, m/s or rad/s.
    #[arg(long, default_value_t = defaults::MAX_RATE, value_name = "RATE",
          value_parser = parse::positive)]
    pub max_rate: f64,
    /// The steady-state error (`steady_rms_error_m`) is the RMS error from this many seconds
    /// after a goal is set, to now.
    #[arg(long, default_value_t = defaults::SETTLE_S, value_name = "S",
          value_parser = parse::non_negative)]
    pub settle_s: f64,
    /// Kalman filters: measurement noise R on the tip velocity, (m/s)².
    #[arg(long, default_value_t = KalmanConfig::default().r, value_name = "R",
          value_parser = parse::positive)]
    pub filter_r: f64,
    /// Kalman filters: initial covariance P0.
    #[arg(long, default_value_t = KalmanConfig::default().p0, value_name = "P0",
          value_parser = parse::positive)]
    pub filter_p0: f64,
    /// `stkf` only: cap on the diagonal of P, as a multiple of P0 (>= 1).
    #[arg(long, default_value_t = KalmanConfig::default().bound_factor, value_name = "FACTOR",
          value_parser = parse::at_least_one)]
    pub filter_bound: f64,
    /// The tip sensor's noise (standard deviation per axis, metres), or `auto`: `stkf` and `kf`
    /// estimate it from their innovations (starting from 0.1 mm); the velocity pairs of
    /// `stkf-paper` and `broyden` wait for motion above it.
    #[arg(long, default_value = "auto", value_name = "SIGMA|auto",
          value_parser = parse::positive_or_auto)]
    pub sensor_noise_m: parse::Setting,
    /// The sensor's time stamps are this late (a camera that stamps arrival instead of capture):
    /// frames are paired with the joints this much earlier than stamped.
    #[arg(long, default_value_t = 0.0, value_name = "MS", value_parser = parse::non_negative)]
    pub stamp_latency_ms: f64,
    /// Chi-square gate on each frame's normalised innovation (`stkf`, `kf`; 0 = no gate): a
    /// frame scoring above it is refused as an outlier.
    #[arg(long, default_value_t = AnchoredConfig::default().gate, value_name = "CHI2",
          value_parser = parse::non_negative)]
    pub outlier_gate: f64,
    /// Gain of the posture task in the Jacobian's null space, 1/s (0 = the paper's law): the
    /// redundant joints drift back to the robot's comfortable posture instead of wherever the
    /// path left them [default: 0 for a point, 1 for a path or a stream; the daemon switches
    /// between the two at each new goal unless this is given].
    #[arg(long, value_name = "GAIN", value_parser = parse::non_negative)]
    pub posture_gain: Option<f64>,
    /// Joint-limit avoidance in the null space: a joint within 10 % of its range from a
    /// position limit is pushed away, at up to this fraction of its rate limit at the limit
    /// itself (0 = off; the tip is not moved, as far as the estimate knows).
    #[arg(long, default_value_t = defaults::LIMIT_GAIN, value_name = "FRACTION",
          value_parser = parse::non_negative)]
    pub limit_gain: f64,
    /// How the inverse's damping widens with the tip speed asked for (position task; 0 = the
    /// fixed band only): damping starts where the Jacobian's weakest direction would need more
    /// than 1/K times the fastest drive's speed, so that direction gives way instead of the
    /// drives clipping the whole command. No effect at rest: regulation converges as before.
    #[arg(long, default_value_t = defaults::SPEED_DAMPING, value_name = "K",
          value_parser = parse::non_negative)]
    pub speed_damping: f64,
    /// Slow-down band and halt for motion towards a singularity, as `SLOW,HALT` values of
    /// σ_min (the smallest singular value of the Jacobian weighted by the joints' speeds,
    /// m/rad), or `off`: below SLOW a command may lower σ_min only ever more slowly, below
    /// HALT not at all until it is back above 2·HALT; anywhere, no faster than the drives can
    /// brake before HALT. Leaving a singular pose (the youBot's home) is never slowed;
    /// `jservo status` shows `singularity slowing|halted`.
    #[arg(long, default_value_t = SingularityBand::default(), value_name = "SLOW,HALT|off",
          value_parser = parse::singularity_band)]
    pub singularity_band: SingularityBand,
    /// Whose σ_min the singularity band watches: `model` (the nominal model's Jacobian at
    /// the measured joints: the arm's own singularities, whatever the sensor's frame) or
    /// `estimate` (Ĵ, whose σ_min also falls where the estimate has lost a direction the
    /// robot stopped moving in, so halting on it can stall the robot).
    #[arg(long, default_value_t = SigmaSource::Model, value_name = "SOURCE",
          value_parser = parse::named::<SigmaSource>(&SigmaSource::NAMES))]
    pub singularity_source: SigmaSource,
    /// Before the start-up goal, move every joint for this many seconds (whole sine periods,
    /// back to the start pose), so that the estimator has seen each one move before it steers
    /// (0 = start at once; never for a loop started without a goal).
    #[arg(long, default_value_t = defaults::EXCITE_S, value_name = "S",
          value_parser = parse::excite_seconds)]
    pub excite_s: f64,
    /// What the loop steers: `position` (the tip's, the paper's task) or `pose` (its position
    /// and orientation, for a robot model with orientations: `--robot-model`). In the pose
    /// task the estimators learn the 6×n Jacobian of the position and of the orientation as a
    /// rotation vector from the first frame's, and Kp's gains apply to the turn about the
    /// same axes.
    #[arg(long, default_value_t = TaskKind::Position, value_name = "TASK",
          value_parser = parse::named::<TaskKind>(&TaskKind::NAMES))]
    pub task: TaskKind,
    /// Pose task: metres per radian of the orientation rows. The controller trades 1 m of
    /// position error for 1/W rad, and the anchored filters assume both kinds of row equally
    /// noisy, so set it to the sensor's σ_position / σ_orientation (0.1: 0.1 mm and 1 mrad).
    #[arg(long, default_value_t = DEFAULT_POSE_WEIGHT, value_name = "M_PER_RAD",
          value_parser = parse::positive)]
    pub pose_weight: f64,
}

impl ControlArgs {
    /// The pose task's settings, checked.
    pub fn pose(&self) -> Result<Task, String> {
        let task = Task {
            weight: self.pose_weight,
        };
        task.validate().map(|()| task)
    }

    /// The gains: as given, or the paper's for a point (regulation) or a path (tracking).
    pub fn kp_or_paper(&self, tracking: bool) -> [f64; 3] {
        self.kp.unwrap_or(
            [if tracking {
                defaults::KP_TRACKING
            } else {
                defaults::KP_REGULATION
            }; 3],
        )
    }

    /// The posture gain: as given, or the default for a point (none) or a path.
    pub fn posture_gain_or_default(&self, tracking: bool) -> f64 {
        self.posture_gain.unwrap_or(if tracking {
            defaults::POSTURE_GAIN_TRACKING
        } else {
            defaults::POSTURE_GAIN_REGULATION
        })
    }

    /// The paper filter's settings, checked.
    pub fn kalman(&self) -> Result<KalmanConfig, FilterError> {
        let k = KalmanConfig {
            r: self.filter_r,
            p0: self.filter_p0,
            bound_factor: self.filter_bound,
            ..KalmanConfig::default()
        };
        k.validate().map(|()| k)
    }

    /// The anchored filters' settings (`--filter-p0` and `--filter-bound` apply to them too).
    pub fn anchored(&self) -> AnchoredConfig {
        AnchoredConfig {
            p0: self.filter_p0,
            bound_factor: self.filter_bound,
            sigma: match self.sensor_noise_m {
                parse::Setting::Fixed(v) => v,
                parse::Setting::Auto => AnchoredConfig::default().sigma,
            },
            adapt_sigma: self.sensor_noise_m == parse::Setting::Auto,
            gate: self.outlier_gate,
            ..AnchoredConfig::default()
        }
    }

    /// The stamp latency, seconds.
    pub fn stamp_latency_s(&self) -> f64 {
        self.stamp_latency_ms * 1e-3
    }

    /// The controller settings for a point (`tracking` false) or a path, checked: rates no
    /// faster than `model`'s drives, the posture task towards `model`'s posture.
    pub fn controller<const N: usize>(
        &self,
        tracking: bool,
        feedforward: bool,
        model: &dyn jservo_model::Kinematics<N>,
    ) -> Result<ControllerConfig<N>, ConfigError> {
        let (posture, weights) = model.posture();
        let mut c = ControllerConfig::<N>::new(defaults::KP_REGULATION, self.max_rate)
            .with_posture(self.posture_gain_or_default(tracking), posture, weights);
        c.kp = Vector3::from(self.kp_or_paper(tracking));
        c.feedforward = feedforward;
        c.limit_gain = self.limit_gain;
        c.speed_damping = self.speed_damping;
        c.singularity = self.singularity_band;
        c.singularity_source = self.singularity_source;
        c.limit_rates(&model.velocity_limits());
        c.accel_limits = model.acceleration_limits().into();
        c.validate().map(|()| c)
    }

    /// As `--name=value` words.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        push(&mut out, "estimator", self.estimator);
        push_opt(&mut out, "kp", &self.kp.as_ref().map(num3));
        push(
            &mut out,
            "feedforward",
            if self.feedforward { "on" } else { "off" },
        );
        push(&mut out, "nominal-model", self.nominal_model);
        push(&mut out, "max-rate", num(self.max_rate));
        push(&mut out, "settle-s", num(self.settle_s));
        push(&mut out, "filter-r", num(self.filter_r));
        push(&mut out, "filter-p0", num(self.filter_p0));
        push(&mut out, "filter-bound", num(self.filter_bound));
        push(&mut out, "sensor-noise-m", self.sensor_noise_m);
        push(&mut out, "stamp-latency-ms", num(self.stamp_latency_ms));
        push(&mut out, "outlier-gate", num(self.outlier_gate));
        push_opt(&mut out, "posture-gain", &self.posture_gain.map(num));
        push(&mut out, "limit-gain", num(self.limit_gain));
        push(&mut out, "speed-damping", num(self.speed_damping));
        push(&mut out, "singularity-band", self.singularity_band);
        push(&mut out, "singularity-source", self.singularity_source);
        push(&mut out, "excite-s", num(self.excite_s));
        push(&mut out, "task", self.task);
        push(&mut out, "pose-weight", num(self.pose_weight));
        out
    }
}

/// Trajectories `jservod` can start with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TrackArg {
    /// The paper's double loop (eq. 26), 10 s per two loops.
    Paper,
}

/// The daemon's own flags.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct DaemonArgs {
    /// Estimator and controller.
    #[command(flatten)]
    pub control: ControlArgs,
    /// Control rate in Hz (50..=10000).
    #[arg(long, default_value_t = defaults::RATE_HZ,
          value_parser = clap::value_parser!(u32).range(50..=10_000))]
    pub rate: u32,
    /// SCHED_FIFO priority of the control thread (1..=99).
    #[arg(long, default_value_t = defaults::DAEMON_PRIORITY,
          value_parser = clap::value_parser!(u8).range(1..=99))]
    pub priority: u8,
    /// Pin the control thread to this CPU.
    #[arg(long, value_name = "CPU")]
    pub cpu: Option<usize>,
    /// Start by driving the tip to X,Y,Z (metres, measurement frame).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse::position, conflicts_with = "track",
          allow_negative_numbers = true)]
    pub goto: Option<[f64; 3]>,
    /// Start by following a trajectory (with the paper's tracking gain and feed-forward unless
    /// --kp is given).
    #[arg(long, value_enum)]
    pub track: Option<TrackArg>,
    /// Consecutive steps without a fresh measurement before the plant is declared lost and zero
    /// rates are commanded.
    #[arg(long, default_value_t = defaults::LOST_AFTER, value_name = "STEPS",
          value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub lost_after: u32,
    /// A streamed setpoint (`jservo stream`) older than this ends the stream: the loop holds
    /// where the tip is, and the drives slow down within their limits.
    #[arg(long, default_value_t = defaults::STREAM_TIMEOUT_MS, value_name = "MS",
          value_parser = clap::value_parser!(u64).range(1..=60_000))]
    pub stream_timeout_ms: u64,
    /// No tip frame captured for this long, and the loop commands zero rates until frames come
    /// again (between frames it steers on its prediction, which drifts), ms; 0: never.
    #[arg(long, default_value_t = defaults::SENSOR_TIMEOUT_MS, value_name = "MS",
          value_parser = parse::sensor_timeout_ms)]
    pub sensor_timeout_ms: u64,
    /// Wake this many µs before each deadline and spin to it (0..=200; 0 = plain sleep). Buys a
    /// lower, steadier wake-up latency for CPU time.
    #[arg(long, default_value_t = 0, value_name = "US",
          value_parser = clap::value_parser!(u64).range(0..=200))]
    pub spin_us: u64,
    /// Write wake.hgrm, compute.hgrm, round_trip.hgrm and period.hgrm here at shutdown.
    #[arg(long, value_name = "DIR")]
    pub hgrm_dir: Option<PathBuf>,
    /// At shutdown, also write the summary (percentiles, counters, CPU use) as JSON here.
    #[arg(long, value_name = "FILE")]
    pub summary_json: Option<PathBuf>,
    /// Stop by itself after this many seconds (as if Ctrl-C were pressed).
    #[arg(long, value_name = "S", value_parser = seconds)]
    pub duration: Option<f64>,
    /// Print the state and tip error once a second on stderr.
    #[arg(long)]
    pub progress: bool,
    /// Record every step to this MCAP file (a new file; Foxglove opens it, `jservo replay`
    /// and `jservo plot` read it). Written by a thread of its own: the loop only copies.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Serve the recording's channels live over the Foxglove WebSocket protocol on HOST:PORT
    /// (open `ws://HOST:PORT` in the Foxglove app; port 0 lets the OS choose, the log says
    /// which). Encoded by the recorder's thread, never by the loop.
    #[arg(long, value_name = "HOST:PORT", value_parser = parse::host_port)]
    pub foxglove: Option<String>,
    /// Let the members of this Unix group read the status (`JSERVO_OWNER=<this user> jservo
    /// status`), through a socket only they can open; the shared memory stays this user's.
    #[arg(long, value_name = "NAME", value_parser = parse::group_name)]
    pub group: Option<String>,
    /// With --group: the members may also command (goto, track, gains, stop...), but never
    /// make the daemon write a file (record, stats --hgrm-dir).
    #[arg(long, requires = "group")]
    pub group_may_command: bool,
}

/// What a daemon's control loop is built from ([`DaemonArgs::loop_parts`]), for a task of
/// `M` rows.
pub struct LoopParts<const N: usize, const M: usize = 3> {
    /// The loop's rules.
    pub config: SupervisorConfig,
    /// Estimator and controller.
    pub servo: Servo<N, M>,
    /// The nominal model.
    pub nominal: Arc<dyn Kinematics<N>>,
    /// The start-up goal.
    pub goal: Goal,
    /// Which targets are allowed.
    pub workspace: Workspace,
    /// Feed-forward on.
    pub feedforward: bool,
}

impl<const N: usize, const M: usize> LoopParts<N, M> {
    /// The control loop, commanding with `epoch`, started at `start_ns`.
    pub fn supervisor(self, epoch: u64, start_ns: u64) -> Supervisor<N, M> {
        Supervisor::new(
            self.config,
            self.servo,
            self.nominal,
            self.goal,
            epoch,
            start_ns,
        )
    }
}

impl DaemonArgs {
    /// Whether the daemon starts on a path.
    pub fn tracking(&self) -> bool {
        self.track.is_some()
    }

    /// The start-up goal, with the target checked against `workspace`.
    pub fn goal(&self, workspace: &Workspace) -> Result<Goal, String> {
        match (self.goto, self.track) {
            (Some(p), _) => {
                let p = Vector3::from(p);
                workspace
                    .check(&p)
                    .map_err(|e| format!("--goto refused: {e}"))?;
                Ok(Goal::Point(p))
            }
            (None, Some(TrackArg::Paper)) => Ok(Goal::Track(Trajectory::PAPER)),
            (None, None) => Ok(Goal::HoldStart),
        }
    }

    /// The youBot's control loop (`--nominal-model`), checked (`jservo replay` builds it
    /// here, so a recording replays with the loop that ran).
    pub fn loop_parts(&self) -> Result<LoopParts<8>, String> {
        let nominal_model = self.control.nominal_model.build();
        let workspace = Workspace::for_youbot(&nominal_model);
        self.loop_parts_for(Arc::new(nominal_model), workspace)
    }

    /// Everything the control loop of a robot with the `nominal` model and the `workspace`
    /// is built from, checked.
    pub fn loop_parts_for<const N: usize, const M: usize>(
        &self,
        nominal: Arc<dyn Kinematics<N>>,
        workspace: Workspace,
    ) -> Result<LoopParts<N, M>, String> {
        let task = self.control.pose()?;
        if M == jservo_core::task::POSE_ROWS && nominal.orientation(&SVector::zeros()).is_none() {
            return Err(format!(
                "--task pose needs a robot model with orientations, and {} has none: give \
                 --robot-model FILE.urdf --tip-link LINK",
                nominal.name()
            ));
        }
        let goal = self.goal(&workspace)?;
        let controller = self
            .control
            .controller(self.tracking(), self.control.feedforward, nominal.as_ref())
            .map_err(|e| e.to_string())?;
        check_gain_for_rate(&controller.kp, f64::from(self.rate))?;
        let kalman = self.control.kalman().map_err(|e| e.to_string())?;
        let period_ns = self.period_ns();
        let feedforward = controller.feedforward;
        let setup = EstimatorSetup {
            anchored: self.control.anchored(),
            kalman,
            broyden_gain: 1.0,
            nominal: Arc::clone(&nominal),
            ts: period_ns as f64 * 1e-9,
            task,
        };
        // Restarted from the measured pose when a plant answers.
        let j0 = task
            .jacobian(nominal.as_ref(), &SVector::zeros(), &SVector::zeros())
            .unwrap_or_else(nalgebra::SMatrix::zeros);
        let servo = Servo::new(
            self.control.estimator,
            setup,
            controller,
            j0,
            self.control.stamp_latency_s(),
        );
        let config = SupervisorConfig {
            period_ns,
            lost_after: self.lost_after,
            max_tip_speed: defaults::MAX_TIP_SPEED,
            settle_s: self.control.settle_s,
            excite_s: self.control.excite_s,
            stream_timeout_ns: self.stream_timeout_ms * 1_000_000,
            sensor_timeout_ns: self.sensor_timeout_ms * 1_000_000,
            posture_gains: Some((
                self.control.posture_gain_or_default(false),
                self.control.posture_gain_or_default(true),
            )),
        };
        Ok(LoopParts {
            config,
            servo,
            nominal,
            goal,
            workspace,
            feedforward,
        })
    }

    /// Control period, ns.
    pub fn period_ns(&self) -> u64 {
        1_000_000_000 / u64::from(self.rate)
    }

    /// As `--name=value` words.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = self.control.to_flags();
        push(&mut out, "rate", self.rate);
        push(&mut out, "priority", self.priority);
        push_opt(&mut out, "cpu", &self.cpu);
        push_opt(&mut out, "goto", &self.goto.as_ref().map(num3));
        if let Some(TrackArg::Paper) = self.track {
            push(&mut out, "track", "paper");
        }
        push(&mut out, "lost-after", self.lost_after);
        push(&mut out, "stream-timeout-ms", self.stream_timeout_ms);
        push(&mut out, "sensor-timeout-ms", self.sensor_timeout_ms);
        push(&mut out, "spin-us", self.spin_us);
        push_opt(
            &mut out,
            "hgrm-dir",
            &self.hgrm_dir.as_ref().map(|p| p.display()),
        );
        push_opt(
            &mut out,
            "summary-json",
            &self.summary_json.as_ref().map(|p| p.display()),
        );
        push_opt(&mut out, "duration", &self.duration.map(num));
        push_flag(&mut out, "progress", self.progress);
        push_opt(
            &mut out,
            "record",
            &self.record.as_ref().map(|p| p.display()),
        );
        push_opt(&mut out, "foxglove", &self.foxglove);
        push_opt(&mut out, "group", &self.group);
        push_flag(&mut out, "group-may-command", self.group_may_command);
        out
    }
}

/// How the tip sensor sees the tip (`jservo sim`, `jservo-plant sim`, `jservo up`, and
/// `jservo-plant franka --tip-source camera`).
#[derive(Debug, Clone, PartialEq, Args)]
pub struct SensorArgs {
    /// Standard deviation of the tip measurement noise per axis, metres.
    #[arg(long, default_value_t = PlantOptions::default().noise_m, value_name = "SIGMA",
          value_parser = parse::non_negative)]
    pub noise_m: f64,
    /// Standard deviation of the tip orientation's noise per axis, rad (a random rotation per
    /// frame; for a --robot-model arm, whose orientation the sensor measures too).
    #[arg(long, default_value_t = PlantOptions::default().noise_rad, value_name = "SIGMA",
          value_parser = parse::non_negative)]
    pub noise_rad: f64,
    /// The tip is measured in a frame rotated by this angle about z (an uncalibrated sensor).
    #[arg(long, default_value_t = PlantOptions::default().sensor_yaw_deg, value_name = "DEG",
          value_parser = parse::finite, allow_negative_numbers = true)]
    pub sensor_yaw_deg: f64,
    /// Origin of the measurement frame, metres.
    // (PlantOptions::default's, as text: `defaults_come_from_the_declarations` checks they agree.)
    #[arg(long, value_name = "X,Y,Z", value_parser = parse::position, default_value = "0,0,0",
          allow_negative_numbers = true)]
    pub sensor_offset: [f64; 3],
    /// The measurement lags the robot by this many control steps (on top of the latency).
    #[arg(long, default_value_t = PlantOptions::default().delay_steps as u64, value_name = "N",
          value_parser = clap::value_parser!(u64).range(0..=MAX_DELAY_STEPS as u64))]
    pub delay_steps: u64,
    /// Tip frames per second (a camera: 30..250 Hz; 0 = a frame every control step).
    #[arg(long, default_value_t = PlantOptions::default().sensor_rate_hz, value_name = "HZ",
          value_parser = parse::non_negative)]
    pub sensor_rate: f64,
    /// Each frame arrives this long after it was captured (it is stamped with its capture time).
    #[arg(long, default_value_t = PlantOptions::default().sensor_latency_s * 1e3,
          value_name = "MS", value_parser = parse::non_negative)]
    pub sensor_latency_ms: f64,
    /// Each frame arrives up to this much later still (uniform; frames stay in order).
    #[arg(long, default_value_t = PlantOptions::default().sensor_jitter_s * 1e3,
          value_name = "MS", value_parser = parse::non_negative)]
    pub sensor_jitter_ms: f64,
    /// Each frame is stamped this much later than it was captured (a sensor that stamps on
    /// arrival: its latency). The daemon corrects a known error with --stamp-latency-ms and
    /// estimates an unknown one (`stamp_delay_estimate_ms` in the status).
    #[arg(long, default_value_t = PlantOptions::default().stamp_late_s * 1e3,
          value_name = "MS", value_parser = parse::non_negative)]
    pub sensor_stamps_late_ms: f64,
    /// Probability that a frame is off by 5 cm or more.
    #[arg(long, default_value_t = PlantOptions::default().outlier_prob, value_name = "P",
          value_parser = parse::non_negative)]
    pub outlier_prob: f64,
    /// Probability that a frame is lost.
    #[arg(long, default_value_t = PlantOptions::default().dropout_prob, value_name = "P",
          value_parser = parse::non_negative)]
    pub dropout_prob: f64,
    /// Seed of the measurement noise (and of the simulated encoders').
    #[arg(long, default_value_t = PlantOptions::default().seed)]
    pub seed: u64,
}

impl SensorArgs {
    /// Puts the sensor's options into `o`.
    pub fn apply(&self, o: &mut PlantOptions) {
        o.noise_m = self.noise_m;
        o.noise_rad = self.noise_rad;
        o.sensor_yaw_deg = self.sensor_yaw_deg;
        o.sensor_offset = self.sensor_offset;
        o.delay_steps = self.delay_steps as usize;
        o.sensor_rate_hz = self.sensor_rate;
        o.sensor_latency_s = self.sensor_latency_ms * 1e-3;
        o.sensor_jitter_s = self.sensor_jitter_ms * 1e-3;
        o.stamp_late_s = self.sensor_stamps_late_ms * 1e-3;
        o.outlier_prob = self.outlier_prob;
        o.dropout_prob = self.dropout_prob;
        o.seed = self.seed;
    }

    /// The sensor's options, the drives' left at their defaults.
    pub fn options(&self) -> PlantOptions {
        let mut o = PlantOptions::default();
        self.apply(&mut o);
        o
    }

    /// As `--name=value` words.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        push(&mut out, "noise-m", num(self.noise_m));
        push(&mut out, "noise-rad", num(self.noise_rad));
        push(&mut out, "sensor-yaw-deg", num(self.sensor_yaw_deg));
        push(&mut out, "sensor-offset", num3(&self.sensor_offset));
        push(&mut out, "delay-steps", self.delay_steps);
        push(&mut out, "sensor-rate", num(self.sensor_rate));
        push(&mut out, "sensor-latency-ms", num(self.sensor_latency_ms));
        push(&mut out, "sensor-jitter-ms", num(self.sensor_jitter_ms));
        push(
            &mut out,
            "sensor-stamps-late-ms",
            num(self.sensor_stamps_late_ms),
        );
        push(&mut out, "outlier-prob", num(self.outlier_prob));
        push(&mut out, "dropout-prob", num(self.dropout_prob));
        push(&mut out, "seed", self.seed);
        out
    }
}

/// How the simulated robot and its sensor really are (`jservo sim`, `jservo-plant sim`,
/// `jservo up`).
#[derive(Debug, Clone, PartialEq, Args)]
pub struct PlantArgs {
    /// Kinematic model of the simulated robot.
    #[arg(long, default_value_t = PlantOptions::default().model,
          value_parser = parse::named::<ModelKind>(&ModelKind::NAMES))]
    pub plant_model: ModelKind,
    /// The tip sensor.
    #[command(flatten)]
    pub sensor: SensorArgs,
    /// Each joint follows its rate command as a first-order lag with this time constant (the
    /// drives' speed and acceleration limits apply always).
    #[arg(long, default_value_t = PlantOptions::default().actuator_tau_s * 1e3,
          value_name = "MS", value_parser = parse::non_negative)]
    pub actuator_tau_ms: f64,
    /// Standard deviation of the encoders' noise, rad (m on the base's linear joints).
    #[arg(long, default_value_t = PlantOptions::default().encoder_noise_rad, value_name = "R",
          value_parser = parse::non_negative)]
    pub encoder_noise_rad: f64,
    /// Drives without speed or acceleration limits: the paper's idealised robot (the model's
    /// limits are in docs/youbot.md; position limits still apply).
    #[arg(long)]
    pub ideal_drives: bool,
    /// With --robot-model: the start pose, one value per joint (rad or m) [default: the
    /// middle of each joint's limits, 0 for a joint without]. The youBot starts at its home.
    #[arg(long, value_name = "Q1,Q2,...", allow_negative_numbers = true,
          value_parser = parse::joint_list)]
    pub start: Option<JointList>,
}

impl PlantArgs {
    /// Refuses `--start` for the youBot (it starts at its home, the paper's start).
    pub fn youbot_start(&self) -> Result<(), String> {
        match self.start {
            Some(_) => Err("--start is for --robot-model; the youBot starts at its home".into()),
            None => Ok(()),
        }
    }

    /// The simulator's options.
    pub fn options(&self) -> PlantOptions {
        let mut o = PlantOptions {
            model: self.plant_model,
            actuator_tau_s: self.actuator_tau_ms * 1e-3,
            encoder_noise_rad: self.encoder_noise_rad,
            ideal_drives: self.ideal_drives,
            ..PlantOptions::default()
        };
        self.sensor.apply(&mut o);
        o
    }

    /// As `--name=value` words.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        push(&mut out, "plant-model", self.plant_model);
        out.extend(self.sensor.to_flags());
        push(&mut out, "actuator-tau-ms", num(self.actuator_tau_ms));
        push(&mut out, "encoder-noise-rad", num(self.encoder_noise_rad));
        push_flag(&mut out, "ideal-drives", self.ideal_drives);
        push_opt(&mut out, "start", &self.start);
        out
    }
}

/// The plant process's own flags.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct PlantProcessArgs {
    /// Stop the robot after this many milliseconds without a command (at least three of the
    /// daemon's command periods: 60 ms for a 50 Hz loop).
    #[arg(long, default_value_t = defaults::WATCHDOG_MS, value_name = "MS",
          value_parser = clap::value_parser!(u64).range(1..=60_000))]
    pub watchdog_ms: u64,
    /// SCHED_FIFO priority of the plant's loop thread (1..=99; below the daemon's).
    #[arg(long, default_value_t = defaults::PLANT_PRIORITY,
          value_parser = clap::value_parser!(u8).range(1..=99))]
    pub plant_priority: u8,
    /// Pin the plant's loop thread to this CPU.
    #[arg(long, value_name = "CPU")]
    pub plant_cpu: Option<usize>,
}

impl PlantProcessArgs {
    /// As `--name=value` words.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        push(&mut out, "watchdog-ms", self.watchdog_ms);
        push(&mut out, "plant-priority", self.plant_priority);
        push_opt(&mut out, "plant-cpu", &self.plant_cpu);
        out
    }
}

/// Which plant process `jservo up` starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum PlantKind {
    /// The simulator, `jservo-plant sim` (the youBot, or --robot-model's arm).
    #[default]
    Sim,
    /// A Franka FR3 through its own protocol, `jservo-plant franka` (needs --robot-ip).
    Franka,
    /// Any ros2_control robot with a velocity interface over DDS, `jservo-plant ros2`
    /// (--domain-id, --joint-states, --command-topic, ...): its joints are matched by the
    /// names in the model (--robot-model's URDF, or the youBot's).
    Ros2,
}

/// Where `jservo-plant franka` takes the tip it reports from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum TipSource {
    /// The end effector's pose in the robot's state (the flange, or the TCP it was told), plus
    /// --flange-offset-m: exact, in the robot's base frame, at 1 kHz.
    #[default]
    Robot,
    /// That pose seen through the sensor model the simulator has (--sensor-rate,
    /// --sensor-latency-ms, --noise-m, --sensor-yaw-deg, ... as for `jservo sim`): what a
    /// camera that no one calibrated would report.
    Camera,
    /// Samples another process writes (a tracker's, through `jservo tip-feed` or a bridge),
    /// each judged before it is used: its stamp must be this host's CLOCK_MONOTONIC, at most
    /// 0.5 s old, later than the one before it.
    External,
}

/// The FR3 shipped with jservo (`plant/robots/fr3.urdf`): the model `jservo up --plant
/// franka` gives the daemon when no --robot-model is named.
pub const FR3_URDF: &str = include_str!("../../../plant/robots/fr3.urdf");
/// Its tip link, the flange.
pub const FR3_TIP_LINK: &str = "fr3_link8";
/// The Franka robot's command port (FCI).
pub const FRANKA_COMMAND_PORT: u16 = 1337;

/// How to reach a Franka FR3 (`jservo-plant franka`, `jservo up --plant franka`).
#[derive(Debug, Clone, PartialEq, Args)]
pub struct FrankaLinkArgs {
    /// The robot's address, HOST or HOST:PORT (its command port, 1337 unless given).
    #[arg(long, value_name = "HOST[:PORT]",
          value_parser = |s: &str| parse::robot_address(s, FRANKA_COMMAND_PORT))]
    pub robot_ip: Option<String>,
    /// The tip lies this far past the end effector the robot reports, along the end
    /// effector's z axis, m: 0 for the FR3, which reports its flange (or the TCP it was told);
    /// 0.107 for the franka-sim simulator, which reports link 7.
    #[arg(long, default_value_t = 0.0, value_name = "M", value_parser = parse::tool_offset)]
    pub flange_offset_m: f64,
    /// Where the reported tip comes from: the robot's own state, that seen through a
    /// simulated camera (the sensor flags: --sensor-rate, --sensor-latency-ms, --noise-m,
    /// --sensor-yaw-deg, ...), or an external tracker's samples (`jservo tip-feed`). With
    /// `jservo up --plant ros2`: `robot` is the model at the robot's joints, `camera` is
    /// refused.
    #[arg(long, value_name = "SOURCE", value_enum, default_value_t = TipSource::Robot)]
    pub tip_source: TipSource,
    /// Wake this many µs before the robot's next state is due (a period after the last) and
    /// spin on the socket until it arrives (0..=300; 0 = block until it comes). Buys a lower,
    /// steadier answer time for CPU time.
    #[arg(long, default_value_t = 0, value_name = "US",
          value_parser = clap::value_parser!(u64).range(0..=300))]
    pub state_spin_us: u64,
}

impl FrankaLinkArgs {
    /// As `--name=value` words.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        push_opt(&mut out, "robot-ip", &self.robot_ip);
        push(&mut out, "flange-offset-m", self.flange_offset_m);
        let source = match self.tip_source {
            TipSource::Robot => "robot",
            TipSource::Camera => "camera",
            TipSource::External => "external",
        };
        push(&mut out, "tip-source", source);
        push(&mut out, "state-spin-us", self.state_spin_us);
        out
    }
}

/// Everything `jservo-plant franka` takes.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct PlantFrankaArgs {
    /// Shared with the daemon (a --robot-model must have the FR3's seven joints).
    #[command(flatten)]
    pub shared: SharedArgs,
    /// The robot.
    #[command(flatten)]
    pub link: FrankaLinkArgs,
    /// The sensor model, with --tip-source camera.
    #[command(flatten)]
    pub camera: SensorArgs,
    /// The process.
    #[command(flatten)]
    pub process: PlantProcessArgs,
}

impl PlantFrankaArgs {
    /// The command line of a `jservo-plant franka` with these settings (after `franka`).
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = self.shared.to_flags();
        out.extend(self.link.to_flags());
        out.extend(self.camera.to_flags());
        out.extend(self.process.to_flags());
        out
    }

    /// Refuses sensor flags without --tip-source camera: they would change nothing.
    pub fn check(&self) -> Result<(), String> {
        let defaults = crate::config::defaults_of::<SensorArgs>().to_flags();
        if self.link.tip_source != TipSource::Camera && self.camera.to_flags() != defaults {
            let given: Vec<String> = self
                .camera
                .to_flags()
                .into_iter()
                .filter(|f| !defaults.contains(f))
                .map(|f| f.split('=').next().unwrap_or_default().to_owned())
                .collect();
            let source = match self.link.tip_source {
                TipSource::External => "an external tracker (--tip-source external)",
                _ => "the robot's state (--tip-source robot)",
            };
            return Err(format!(
                "{} set the camera model of --tip-source camera; the tip comes from {source}, \
                 which they would not change",
                given.join(", ")
            ));
        }
        Ok(())
    }
}

/// Where `jservo-plant ros2` takes the tip it reports from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Ros2TipSource {
    /// The model's forward kinematics at the received joints (the daemon's own model: exact
    /// only as far as the model is).
    #[default]
    Model,
    /// An external tracker's samples on the tip board (`jservo ros2`'s ~/tip_measurement,
    /// or `jservo tip-feed`), judged as the FR3 adapter's are.
    External,
}

/// The ROS 2 distribution of the graph. Topics put the same bytes on the wire in all of them;
/// the graph's own topic (`ros_discovery_info`, which `ros2 node list` reads) differs: its
/// entity ids are 24 bytes up to Humble, 16 from Iron on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RosDistro {
    /// Humble Hawksbill (2022, LTS).
    Humble,
    /// Iron Irwini (2023).
    Iron,
    /// Jazzy Jalisco (2024, LTS).
    Jazzy,
    /// Kilted Kaiju (2025).
    Kilted,
    /// Lyrical Luth (2026, LTS).
    Lyrical,
    /// Rolling Ridley (the development line).
    Rolling,
}

impl RosDistro {
    /// The size of a graph entity id (`rmw_dds_common/Gid`) on the wire, bytes.
    pub fn gid_bytes(self) -> usize {
        match self {
            RosDistro::Humble => 24,
            _ => 16,
        }
    }

    /// The distribution `$ROS_DISTRO` names (what a ROS install's setup script sets), else
    /// Jazzy.
    pub fn from_env() -> Result<RosDistro, String> {
        use clap::ValueEnum;
        match std::env::var("ROS_DISTRO") {
            Err(_) => Ok(RosDistro::Jazzy),
            Ok(v) => RosDistro::from_str(v.trim(), true).map_err(|_| {
                format!(
                    "ROS_DISTRO={v} is not a distribution jservo knows (humble, iron, jazzy, \
                     kilted, lyrical, rolling): give --ros-distro"
                )
            }),
        }
    }
}

/// How a jservo program joins a ROS 2 graph over DDS (`jservo ros2`, `jservo-plant ros2`).
#[derive(Debug, Clone, PartialEq, Args)]
pub struct DdsArgs {
    /// The DDS domain id, 0 to 232 [default: $ROS_DOMAIN_ID, else 0].
    #[arg(long, value_name = "ID", value_parser = clap::value_parser!(u16).range(0..=232))]
    pub domain_id: Option<u16>,
    /// The ROS 2 distribution of the graph: the format in which the node is announced (what
    /// `ros2 node list` reads differs between Humble and later; topics do not)
    /// [default: $ROS_DISTRO, else jazzy].
    #[arg(long, value_name = "DISTRO", value_enum)]
    pub ros_distro: Option<RosDistro>,
    /// The network interfaces DDS uses, by name (`eth0`) or IPv4 address, comma-separated:
    /// discovery multicasts only there, and only their addresses are announced (the sockets
    /// still listen on all of this host's addresses) [default: every interface].
    #[arg(long, value_name = "IF", value_delimiter = ',')]
    pub interface: Vec<String>,
}

impl DdsArgs {
    /// The distribution: the flag, else `$ROS_DISTRO`, else Jazzy.
    pub fn distro(&self) -> Result<RosDistro, String> {
        self.ros_distro.map_or_else(RosDistro::from_env, Ok)
    }

    /// As `--name=value` words.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        push_opt(&mut out, "domain-id", &self.domain_id);
        if let Some(d) = self.ros_distro {
            use clap::ValueEnum;
            let name = d.to_possible_value().expect("not hidden");
            push(&mut out, "ros-distro", name.get_name());
        }
        if !self.interface.is_empty() {
            push(&mut out, "interface", self.interface.join(","));
        }
        out
    }
}

/// How to reach a ros2_control robot over DDS (`jservo-plant ros2`).
#[derive(Debug, Clone, PartialEq, Args)]
pub struct Ros2LinkArgs {
    /// The graph.
    #[command(flatten)]
    pub dds: DdsArgs,
    /// The robot's joint states (sensor_msgs/JointState, as joint_state_broadcaster
    /// publishes them): joints are matched by name to the model's.
    #[arg(long, default_value = "/joint_states", value_name = "TOPIC")]
    pub joint_states: String,
    /// The velocity commands' topic (std_msgs/Float64MultiArray, as a
    /// forward_command_controller with the velocity interface takes them).
    #[arg(
        long,
        default_value = "/forward_velocity_controller/commands",
        value_name = "TOPIC"
    )]
    pub command_topic: String,
    /// The controller's joints, in its order (its `joints` parameter, which the wire does not
    /// carry), comma-separated [default: the model's joints, in the model's order].
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    pub command_joints: Vec<String>,
    /// No joint state for this long and the robot counts as lost: the plant publishes
    /// nothing (the daemon finds its plant lost and holds) until joint states return, ms.
    #[arg(long, default_value_t = 100, value_name = "MS",
          value_parser = clap::value_parser!(u64).range(5..=10_000))]
    pub joint_timeout_ms: u64,
}

impl Ros2LinkArgs {
    /// As `--name=value` words.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = self.dds.to_flags();
        push(&mut out, "joint-states", &self.joint_states);
        push(&mut out, "command-topic", &self.command_topic);
        if !self.command_joints.is_empty() {
            push(&mut out, "command-joints", self.command_joints.join(","));
        }
        push(&mut out, "joint-timeout-ms", self.joint_timeout_ms);
        out
    }
}

/// Everything `jservo-plant ros2` takes.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct PlantRos2Args {
    /// Shared with the daemon (the model names the joints).
    #[command(flatten)]
    pub shared: SharedArgs,
    /// The robot on the graph.
    #[command(flatten)]
    pub link: Ros2LinkArgs,
    /// Where the reported tip comes from.
    #[arg(long, value_name = "SOURCE", value_enum, default_value_t = Ros2TipSource::Model)]
    pub tip_source: Ros2TipSource,
    /// The process.
    #[command(flatten)]
    pub process: PlantProcessArgs,
}

impl PlantRos2Args {
    /// The command line of a `jservo-plant ros2` with these settings (after `ros2`).
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = self.shared.to_flags();
        out.extend(self.link.to_flags());
        let source = match self.tip_source {
            Ros2TipSource::Model => "model",
            Ros2TipSource::External => "external",
        };
        push(&mut out, "tip-source", source);
        out.extend(self.process.to_flags());
        out
    }
}

/// The frame the daemon's task (the tip, the targets, Ĵ's rows) is in on a ROS 2 graph, unless
/// `jservo ros2 --frame-id` names another.
pub const ROS_FRAME: &str = "jservo_base";

/// Everything `jservo ros2`, the bridge, takes.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct Ros2BridgeArgs {
    /// The graph.
    #[command(flatten)]
    pub dds: DdsArgs,
    /// The node's namespace [default: /jservo/<robot>, with `-` as `_`].
    #[arg(long, value_name = "NS")]
    pub namespace: Option<String>,
    /// Where the plant's joints are republished (sensor_msgs/JointState, frame_id
    /// `jservo/<robot>`), or `none`. With `jservo-plant ros2` the robot publishes its own
    /// /joint_states, and the plant refuses this echo by its frame_id.
    #[arg(long, default_value = "/joint_states", value_name = "TOPIC|none")]
    pub echo_joints: String,
    /// Publish the status this many times a second, 1 to 1000.
    #[arg(long, default_value_t = 100.0, value_name = "HZ",
          value_parser = |s: &str| crate::parse::in_range(s, 1.0, 1000.0))]
    pub rate: f64,
    /// The frame_id of the task (the tip, the targets, Ĵ's rows); a message in another frame is
    /// refused (no transforms here), one with an empty frame_id is taken as in this one.
    #[arg(long, default_value = ROS_FRAME, value_name = "FRAME")]
    pub frame_id: String,
    /// Subscribe to ~/delta_twist_cmds (geometry_msgs/TwistStamped) and ~/pose_target_cmds
    /// (geometry_msgs/PoseStamped): anyone who can publish on the domain can then move the
    /// robot.
    #[arg(long)]
    pub accept_commands: bool,
    /// Subscribe to ~/release (std_msgs/Empty), which ends an e-stop.
    #[arg(long)]
    pub accept_release: bool,
    /// A twist older than this is stale and the robot holds, s (0.01 to 10).
    #[arg(long, default_value_t = 0.1, value_name = "S",
          value_parser = |s: &str| crate::parse::in_range(s, 0.01, 10.0))]
    pub command_timeout: f64,
    /// Read flags from this TOML file, keys named as the flags (`domain-id = 7`,
    /// `accept-commands = true`); a flag given here wins over the file.
    #[arg(long, value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// Print the summary at exit as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// Everything `jservod` takes.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct JservodArgs {
    /// Shared with the plant.
    #[command(flatten)]
    pub shared: SharedArgs,
    /// The daemon's own.
    #[command(flatten)]
    pub daemon: DaemonArgs,
}

/// Work to do with the control loop of the robot the flags describe, at its joint count.
pub trait WithLoop {
    /// What the work gives.
    type Output;
    /// Does the work with the loop's parts and the robot's joint names.
    fn run<const N: usize, const M: usize>(self, parts: LoopParts<N, M>) -> Self::Output;
}

impl JservodArgs {
    /// The command line of a `jservod` with these settings.
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = self.shared.to_flags();
        out.extend(self.daemon.to_flags());
        out
    }

    /// Builds the control loop for the robot the flags describe (the youBot, or the
    /// description's chain, at its joint count) and hands it to `work`; a bad flag or file is
    /// an error.
    pub fn with_loop<W: WithLoop>(&self, work: W) -> Result<W::Output, String> {
        let Some(robot) = self.shared.description.load()? else {
            if self.daemon.control.task == TaskKind::Pose {
                return Err(
                    "--task pose needs a robot model with orientations, which the \
                            built-in youBot models have not: give --robot-model FILE.urdf \
                            --tip-link LINK (e.g. plant/robots/youbot.urdf)"
                        .into(),
                );
            }
            return Ok(work.run(self.daemon.loop_parts()?));
        };
        if self.daemon.track.is_some() {
            return Err(
                "--track paper is the youBot's path; with --robot-model use --goto, `jservo \
                 goto`, `track` or `stream`"
                    .into(),
            );
        }
        struct Go<'a, W> {
            daemon: &'a DaemonArgs,
            robot: &'a Described,
            work: W,
        }
        impl<W: WithLoop> AtJoints for Go<'_, W> {
            type Output = Result<W::Output, String>;
            fn at<const N: usize>(self) -> Self::Output {
                let model = self.robot.model::<N>();
                let workspace = Workspace::for_chain(model.chain());
                let nominal = Arc::new(model);
                Ok(match self.daemon.control.task {
                    TaskKind::Position => self
                        .work
                        .run(self.daemon.loop_parts_for::<N, 3>(nominal, workspace)?),
                    TaskKind::Pose => self
                        .work
                        .run(self.daemon.loop_parts_for::<N, 6>(nominal, workspace)?),
                })
            }
        }
        let go = Go {
            daemon: &self.daemon,
            robot: &robot,
            work,
        };
        at_joints(robot.chain.dof(), go).expect("load() checked the joint count")
    }

    /// Everything the daemon would refuse at start, checked now (for `jservo up`, before it
    /// starts anything).
    pub fn check(&self) -> Result<(), String> {
        struct Check;
        impl WithLoop for Check {
            type Output = ();
            fn run<const N: usize, const M: usize>(self, _: LoopParts<N, M>) {}
        }
        self.with_loop(Check)
    }
}

/// Everything `jservo-plant sim` takes.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct PlantSimArgs {
    /// Shared with the daemon.
    #[command(flatten)]
    pub shared: SharedArgs,
    /// The simulated robot.
    #[command(flatten)]
    pub plant: PlantArgs,
    /// The process.
    #[command(flatten)]
    pub process: PlantProcessArgs,
}

impl PlantSimArgs {
    /// The command line of a `jservo-plant sim` with these settings (after `sim`).
    pub fn to_flags(&self) -> Vec<String> {
        let mut out = self.shared.to_flags();
        out.extend(self.plant.to_flags());
        out.extend(self.process.to_flags());
        out
    }
}

/// Everything `jservo up` takes: every flag of both processes, under the same names.
#[derive(Debug, Clone, PartialEq, Args)]
pub struct UpArgs {
    /// Shared by both processes.
    #[command(flatten)]
    pub shared: SharedArgs,
    /// The daemon's.
    #[command(flatten)]
    pub daemon: DaemonArgs,
    /// The simulated robot's.
    #[command(flatten)]
    pub plant: PlantArgs,
    /// The plant process's.
    #[command(flatten)]
    pub process: PlantProcessArgs,
    /// Which plant to start: the simulator, or a Franka FR3 at --robot-ip (then the daemon
    /// runs the FR3's model unless --robot-model names another).
    #[arg(long = "plant", value_name = "KIND", value_enum, default_value_t = PlantKind::Sim)]
    pub plant_kind: PlantKind,
    /// The FR3's address, with --plant franka.
    #[command(flatten)]
    pub franka: FrankaLinkArgs,
    /// The robot's graph, with --plant ros2 (its tip source is --tip-source: `robot`, the
    /// model at the robot's joints, or `external`).
    #[command(flatten)]
    pub ros2: Ros2LinkArgs,
    /// Directory for logs and PID files, made private (0700, owner checked, no symlinks
    /// followed) [default: $XDG_RUNTIME_DIR/jservo/<robot>, else /tmp/jservo-<uid>/<robot>].
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
}

impl UpArgs {
    /// The daemon's part.
    pub fn jservod(&self) -> JservodArgs {
        JservodArgs {
            shared: self.shared.clone(),
            daemon: self.daemon.clone(),
        }
    }

    /// The FR3 adapter's part (with --plant franka).
    pub fn plant_franka(&self) -> PlantFrankaArgs {
        PlantFrankaArgs {
            shared: self.shared.clone(),
            link: self.franka.clone(),
            camera: self.plant.sensor.clone(),
            process: self.process.clone(),
        }
    }

    /// The ROS 2 plant's part (with --plant ros2): `--tip-source robot` is the model at the
    /// robot's joints, what a ros2_control robot reports of itself; a camera model is the
    /// simulator's and the FR3 adapter's only.
    pub fn plant_ros2(&self) -> Result<PlantRos2Args, String> {
        let tip_source = match self.franka.tip_source {
            TipSource::Robot => Ros2TipSource::Model,
            TipSource::External => Ros2TipSource::External,
            TipSource::Camera => {
                return Err(
                    "--plant ros2 takes --tip-source robot (the model at the robot's \
                            joints) or external, not camera"
                        .to_owned(),
                )
            }
        };
        Ok(PlantRos2Args {
            shared: self.shared.clone(),
            link: self.ros2.clone(),
            tip_source,
            process: self.process.clone(),
        })
    }

    /// The plant's part.
    pub fn plant_sim(&self) -> PlantSimArgs {
        PlantSimArgs {
            shared: self.shared.clone(),
            plant: self.plant.clone(),
            process: self.process.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Daemon {
        #[command(flatten)]
        args: JservodArgs,
    }

    fn robots() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../plant/robots")
    }

    fn described(file: &str, tip: &str) -> Described {
        DescriptionArgs {
            robot_model: Some(robots().join(file)),
            tip_link: Some(tip.into()),
            base_link: None,
        }
        .load()
        .unwrap()
        .unwrap()
    }

    /// Every pose's tip lies in the chain's workspace, and some come near its edge (so the box
    /// is not needlessly large): 2000 poses spread over the limits of each shipped arm.
    #[test]
    fn a_chain_reaches_only_inside_its_workspace() {
        for (file, tip) in [
            ("ur5e.urdf", "tool0"),
            ("panda.urdf", "panda_link8"),
            ("planar3r.urdf", "tool"),
        ] {
            let robot = described(file, tip);
            let ws = Workspace::for_chain(&robot.chain);
            let mut farthest: f64 = 0.0;
            let mut seed = 7u64;
            for _ in 0..2000 {
                let q: Vec<f64> = robot
                    .chain
                    .joints
                    .iter()
                    .map(|j| {
                        seed = seed
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
                        let (lo, hi) = (j.limit.lower.max(-PI), j.limit.upper.min(PI));
                        lo + (hi - lo) * u
                    })
                    .collect();
                let p = robot.chain.forward(&q);
                assert!(ws.check(&p).is_ok(), "{file}: {p:?} outside {ws:?}");
                farthest = farthest.max(p.amax());
            }
            assert!(
                farthest > 0.5 * ws.max.x,
                "{file}: {farthest} of {}",
                ws.max.x
            );
            assert!(!ws.floor);
        }
    }

    const PI: f64 = std::f64::consts::PI;

    /// The loop is built at the description's joint count, with its workspace; the youBot's
    /// path is refused for another robot; the start pose is checked against the limits.
    #[test]
    fn the_loop_is_built_for_the_described_robot() {
        struct Joints;
        impl WithLoop for Joints {
            type Output = (usize, usize, f64);
            fn run<const N: usize, const M: usize>(self, parts: LoopParts<N, M>) -> Self::Output {
                (N, M, parts.workspace.max.x)
            }
        }
        let ur5e = robots().join("ur5e.urdf");
        let ur5e = ur5e.to_str().unwrap();
        let parse = |args: &[&str]| {
            Daemon::try_parse_from(std::iter::once("jservod").chain(args.iter().copied()))
                .unwrap()
                .args
        };
        let (n, m, reach) = parse(&["--robot-model", ur5e, "--tip-link", "tool0"])
            .with_loop(Joints)
            .unwrap();
        assert_eq!((n, m), (6, 3));
        assert!(reach > 1.0 && reach < 2.0, "{reach}");
        assert_eq!(parse(&[]).with_loop(Joints).unwrap().0, 8);
        // The pose task: 6 rows, for a model with orientations only.
        let pose = parse(&[
            "--robot-model",
            ur5e,
            "--tip-link",
            "tool0",
            "--task",
            "pose",
        ]);
        assert_eq!(pose.with_loop(Joints).unwrap().1, 6);
        let e = parse(&["--task", "pose"]).check().unwrap_err();
        assert!(e.contains("--robot-model"), "{e}");
        let e = parse(&[
            "--robot-model",
            ur5e,
            "--tip-link",
            "tool0",
            "--track",
            "paper",
        ])
        .check()
        .unwrap_err();
        assert!(e.contains("youBot's path"), "{e}");
        let e = parse(&["--robot-model", ur5e, "--tip-link", "hand"])
            .check()
            .unwrap_err();
        assert!(e.contains("hand") && e.contains("tool0"), "{e}");
        let robot = described("ur5e.urdf", "tool0");
        assert_eq!(robot.start_pose(None).unwrap(), vec![0.0; 6]);
        let e = robot
            .start_pose(Some(&JointList(vec![0.0; 5])))
            .unwrap_err();
        assert!(
            e.contains("6 joints") && e.contains("shoulder_pan_joint"),
            "{e}"
        );
        assert!(robot.start::<6>(None).is_ok());
    }
}
