//! Command-line definitions of `jservo` (clap derive). Parsing only: no behaviour here.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use jservo_core::defaults;
use jservo_core::estimator::EstimatorKind;
use jservo_flags::parse::{
    coordinate, finite, gains, named, position, positive, rate_hz, seconds, swing, vec3,
};
pub use jservo_flags::sim::{PathArg, SimArgs};
pub use jservo_flags::{RobotArgs, UpArgs};

/// Exit codes: the one table of every jservo program.
pub use jservo_wire::exit;

const EXIT_CODES: &str = jservo_wire::exit::TABLE;

/// What the symbols of `status` and `watch` mean (their help ends with it).
const STATUS_LEGEND: &str = "What the status shows:
  q           joint positions from the encoders: the base's x, y in m, its yaw and the arm in rad
  q̇           the joint rates the plant executed, m/s and rad/s
  error       distance from the measured tip to the target, with an SI prefix (µm, mm, m)
  steady rms  the error's RMS from settle_s after the goal on (\"-\" until then)
  progress    whether a point goal is being reached, from the tip error alone (whatever the
              estimator says): moving, reached (within max(1 mm, 3 σ)), STALLED (no 10 %
              progress for 3 s) or DIVERGING (the error more than twice its last mark + 5 mm
              for 0.5 s), with the likely cause: estimator, sensor, limits, singularity, reach
  λ           the filter's fading factor: 1 = it trusts its past, larger = it forgets it faster
  tr P        trace of the filter's covariance: how unsure it is of its Jacobian
  ‖ν‖         the last innovation: measured minus predicted tip motion
  NIS         normalised innovation squared, mean: about 3 (6 in the pose task: the
              task's rows) when the noise model fits the sensor
  σ           the tip sensor's noise, as the filter assumes it
  frames      the tip frames: used by the estimator; never seen = gaps in the frame numbers
              the loop saw (`frames_dropped` in JSON): the sensor's dropouts, or frames a newer
              one replaced before the loop read them (a missed step); unaligned = captured
              before the joint history the loop keeps; refused as outliers by its gate
  stamps      how late the camera's time stamps are, as the daemon estimates it (within its
              5 ms resolution of zero: on time)
  limits      what shaped the last command: the drives' speed limits, joints held off a
              position limit, the singularity guard (slowing / halted, with σ_min: the smallest
              singular value of the Jacobian weighted by the joints' speeds, m/rad)

Exit codes: 0 ok, 3 no daemon running for the robot (see `jservo --help` for all).";

/// jservo: task-space control of a robot whose Jacobian is learned online.
///
/// A Strong Tracking Kalman Filter estimates the 3×n tip Jacobian from executed joint rates and
/// measured tip velocities; a proportional law drives the tip through the estimate's damped
/// pseudo-inverse. The real-time daemon `jservod` and the plant process `jservo-plant` exchange
/// commands and measurements over iceoryx2 shared memory.
///
/// Start here: `jservo demo` (the paper's experiments in real time). Operate a robot with `up`,
/// `status`, `watch`, `goto`, `track`, `hold`, `gains`, `estimator`, `stats`, `down`. Study the
/// method offline with `sim` and `plot`; measure with `bench step` and `bench latency`.
/// Every command takes `--robot NAME` (default `youbot`) where it talks to a daemon; `up`,
/// `jservod` and `jservo-plant sim` also read a config file (`jservo config --default`).
///
/// Jobs that take more than a second (`sim`, `bench step`, `up`, `down`) show their progress
/// on stderr when it is a terminal; `JSERVO_PROGRESS=always` shows it in a pipe too (plain
/// lines), `JSERVO_PROGRESS=never` hides it. Stdout (`--json` included) never carries it.
///
/// `JSERVO_ROBOT=NAME` names the robot where `--robot` is not given (`export
/// JSERVO_ROBOT=panda`, then `jservo up ...`, `jservo status`).
/// `JSERVO_DOMAIN=NAME` keeps a setup apart from the user's others (set it for every process
/// of the setup). `JSERVO_OWNER=USER` addresses a robot of another user whose daemon runs with
/// `--group` and you are in that group: `status`, `watch` and the operator commands go through
/// the daemon's operators' socket (docs/security.md).
#[derive(Debug, Parser)]
#[command(name = "jservo", version, about, long_about, after_help = EXIT_CODES)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
// Parsed once per process: boxing the large flag groups would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run estimator + controller + a simulated robot offline, on simulated time.
    ///
    /// Deterministic for a given --seed and much faster than real time. Defaults are the paper's
    /// youBot: regulation from home to [1, 0.75, 0.25] with Kp 0.7 for 15 s, or tracking of the
    /// paper's double loop with Kp 1.75 for 10 s, at 1000 Hz. With --robot-model, another arm
    /// from its URDF, at its own joint count (--out, --record, replay and plot work for it too).
    #[command(after_help = EXIT_CODES)]
    Sim(SimArgs),
    /// Draw the figures of a run as PNG images: a `jservo sim --out run.csv` file, or a
    /// recording (`jservod --record`, `jservo record`, `jservo sim --record`).
    #[command(after_help = EXIT_CODES)]
    Plot(PlotArgs),
    /// Record every step of a running daemon to a new MCAP file for --duration seconds, then
    /// say what the file holds. Open it in Foxglove, draw it with `jservo plot`, re-run an
    /// estimator on it with `jservo replay`.
    #[command(after_help = EXIT_CODES)]
    Record(RecordArgs),
    /// Re-run an estimator open-loop on a recording's joint and tip data and compare its Ĵ,
    /// its prediction of the tip's motion and its innovation with the recorded estimator's.
    ///
    /// With the recorded estimator and settings the loop is rebuilt from the recorded flags
    /// and fed the recorded readings and operators' changes at their steps: it reproduces the
    /// recorded Ĵ bit for bit (the summary says whether it did). With --estimator or --set
    /// it answers "would this estimator have done better on exactly this run?". Needs a
    /// recording from the loop's start (`jservod --record` or `jservo sim --record`).
    #[command(after_help = EXIT_CODES)]
    Replay(ReplayArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Start jservod and jservo-plant sim in the background for --robot, wait until the daemon
    /// runs, the plant answers and the control service replies, print their PIDs and logs.
    ///
    /// Takes every flag of both `jservod` and `jservo-plant sim`, under the same names, and
    /// `--config FILE` (a flag given here wins over the file). A flag value either program
    /// would refuse is refused here, before anything starts.
    #[command(after_help = EXIT_CODES)]
    Up(UpArgs),
    /// Stop the processes `jservo up` started (the daemon's summary stays in its log).
    #[command(after_help = EXIT_CODES)]
    Down(DownArgs),
    /// The daemon's state, tip, target, error, estimator, gains and counters.
    #[command(after_help = STATUS_LEGEND)]
    Status(StatusArgs),
    /// A live view of the status, ~10 times a second, until Ctrl-C (one plain line per update
    /// when stdout is not a terminal).
    #[command(after_help = STATUS_LEGEND)]
    Watch(RobotArgs),
    /// Move the tip to X Y Z (metres, in the measurement frame).
    #[command(after_help = EXIT_CODES, allow_negative_numbers = true)]
    Goto(GotoArgs),
    /// Follow a trajectory: the paper's path, or a horizontal circle.
    #[command(after_help = EXIT_CODES)]
    Track(TrackArgs),
    /// Stop where the tip is now.
    #[command(after_help = EXIT_CODES)]
    Hold(RobotArgs),
    /// E-stop: zero joint rates from the next step on, latched until `jservo release`; goals
    /// are refused meanwhile. The acknowledgement names the step it took effect at.
    #[command(after_help = EXIT_CODES)]
    Stop(RobotArgs),
    /// End an e-stop: the robot holds where it stopped (nothing jumps back to the old goal).
    #[command(after_help = EXIT_CODES)]
    Release(RobotArgs),
    /// Set the proportional gain(s), 1/s.
    #[command(after_help = EXIT_CODES)]
    Gains(GainsArgs),
    /// Switch the Jacobian estimator (it starts from the current estimate), or change its
    /// settings live with --set.
    #[command(after_help = EXIT_CODES)]
    Estimator(EstimatorArgs),
    /// Restart the estimator from the nominal Jacobian at the current pose.
    #[command(after_help = EXIT_CODES)]
    ResetEstimator(RobotArgs),
    /// Turn the velocity feed-forward on or off.
    #[command(after_help = EXIT_CODES)]
    Feedforward(FeedforwardArgs),
    /// Drive the tip from setpoints on stdin, one per line: `X,Y,Z` or `X,Y,Z,VX,VY,VZ` (CSV),
    /// or JSON `{"p": [x, y, z], "v": [vx, vy, vz]}` ("v" optional, no other key: an
    /// orientation is not streamed), metres and m/s. Blank lines and `#` comments are skipped;
    /// a refused line (not numbers, not finite, not UTF-8, longer than 4096 bytes, refused by
    /// the daemon) is reported with its number and the stream goes on; a run of lines refused
    /// for the same reason is reported once. An e-stop ends the stream at once, said once
    /// (exit 8). At the end of the input the robot
    /// holds where the tip is; when the lines stop for longer than jservod's
    /// --stream-timeout-ms (100 ms) without an end, it holds by itself (a `stream-timeout`
    /// fault). Then: the lines counted (applied + refused by the daemon + not a setpoint) and
    /// the latency from reading a line to the step that applied it.
    #[command(after_help = EXIT_CODES)]
    Stream(StreamArgs),
    /// Feed an external tracker's tip samples from stdin to the robot's plant (`jservo-plant
    /// franka` or `ros2` with --tip-source external), one per line: `X,Y,Z` (captured as the line is read), or
    /// JSON `{"p": [x, y, z], "q": [x, y, z, w], "age_ms": A}`, metres, in the tracker's own
    /// frame ("q", the orientation, optional). Instead of "age_ms" (captured that long before
    /// the line is read), "stamp" gives the capture time as Unix seconds (CLOCK_REALTIME, as
    /// ROS headers do) and "mono_ns" as this host's CLOCK_MONOTONIC. A sample stamped in the
    /// future, more than 0.5 s ago or no later than the one before is refused with its line
    /// number, as is one that is not numbers, and the feed goes on.
    #[command(after_help = EXIT_CODES)]
    TipFeed(TipFeedArgs),
    /// Join a ROS 2 graph over DDS (no ROS install needed) as the node `/jservo/<robot>`:
    /// publishes /joint_states, ~/tip_pose, ~/status (diagnostic_msgs/DiagnosticArray),
    /// ~/status_code (MoveIt Servo's codes), ~/jacobian and ~/joint_rates
    /// (std_msgs/Float64MultiArray, labelled) at --rate; takes ~/tip_measurement
    /// (geometry_msgs/PointStamped, for a plant with --tip-source external) and ~/stop
    /// (std_msgs/Empty, always). Commands (~/delta_twist_cmds, ~/pose_target_cmds) only with
    /// --accept-commands, ~/release only with --accept-release: plain DDS lets anyone on the
    /// network and domain publish. Runs until Ctrl-C; docs/ros2.md has the details.
    #[command(after_help = EXIT_CODES)]
    Ros2(jservo_flags::Ros2BridgeArgs),
    /// The faults the robot's daemon recorded (plant lost, refused measurements, an unhealthy
    /// estimator, the plant's watchdog, a silent stream, an e-stop), oldest first, each with
    /// how it clears and what the 50 steps before it did. Kept across daemon restarts.
    #[command(after_help = EXIT_CODES)]
    Faults(FaultsArgs),
    /// The daemon's timing histograms now (since start or the last --reset).
    #[command(after_help = EXIT_CODES)]
    Stats(StatsArgs),
    /// The paper's experiments in real time: jservod + jservo-plant sim as two processes over
    /// shared memory, regulation then tracking, with progress and a summary (~30 s).
    #[command(after_help = EXIT_CODES)]
    Demo(DemoArgs),
    /// The config file `jservod`, `jservo-plant sim` and `jservo up` read with --config.
    #[command(after_help = EXIT_CODES)]
    Config(ConfigArgs),
}

/// `jservo config`.
#[derive(Debug, Args)]
pub struct ConfigArgs {
    /// Print a file with every key, commented out at its default.
    #[arg(long)]
    pub default: bool,
}

/// `jservo down`.
#[derive(Debug, Args)]
pub struct DownArgs {
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
    /// The --run-dir given to `jservo up`, if any.
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
}

/// `jservo status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `jservo goto`.
#[derive(Debug, Args)]
pub struct GotoArgs {
    /// Target x, metres; or the whole target as X,Y,Z (as `jservod --goto` and `up --goto`
    /// take it).
    #[arg(value_name = "X|X,Y,Z", value_parser = coord, allow_hyphen_values = true)]
    x: Coord,
    /// Target y, metres (not with X,Y,Z).
    #[arg(value_parser = coordinate)]
    y: Option<f64>,
    /// Target z, metres (not with X,Y,Z).
    #[arg(value_parser = coordinate)]
    z: Option<f64>,
    /// Return only when the tip is within --tolerance of the target (exit 0), --timeout passed
    /// (exit 5), or the daemon reports the goal is not being reached (exit 7: the error
    /// stopped shrinking for 3 s outside max(1 mm, 3 sensor σ), or grows; the likely cause is
    /// named: estimator, sensor, limits, singularity or reach), or an e-stop latched (exit
    /// 8).
    #[arg(long)]
    pub wait: bool,
    /// With --wait: distance that counts as arrived, metres.
    #[arg(long, default_value_t = 1e-3, value_parser = positive)]
    pub tolerance: f64,
    /// With --wait: give up after this many seconds.
    #[arg(long, default_value_t = 30.0, value_parser = seconds)]
    pub timeout: f64,
    /// A daemon started with `--task pose`: turn the tip to roll, pitch and yaw in radians
    /// about the sensor frame's fixed x, y and z axes (R = Rz(yaw)·Ry(pitch)·Rx(roll)).
    /// Without it (or --quat) a pose daemon keeps its target orientation.
    #[arg(long, value_name = "R,P,Y", value_parser = vec3, allow_negative_numbers = true,
          conflicts_with = "quat")]
    pub rpy: Option<[f64; 3]>,
    /// The same as a unit quaternion x,y,z,w (normalised; its norm must be within 0.001 of 1).
    #[arg(long, value_name = "X,Y,Z,W", value_parser = quat, allow_negative_numbers = true)]
    pub quat: Option<[f64; 4]>,
    /// With --wait and an orientation: the angle that counts as turned, radians.
    #[arg(long, default_value_t = 1e-2, value_name = "RAD", value_parser = positive)]
    pub turn_tolerance: f64,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// A unit quaternion `x,y,z,w`, normalised.
fn quat(s: &str) -> Result<[f64; 4], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 4 {
        return Err(format!("expected X,Y,Z,W (four numbers), got `{s}`"));
    }
    let mut q = [0.0; 4];
    for (slot, part) in q.iter_mut().zip(parts) {
        *slot = finite(part)?;
    }
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(format!(
            "a unit quaternion x,y,z,w has norm 1, `{s}` has {norm}"
        ));
    }
    Ok(q.map(|v| v / norm))
}

/// `goto`'s first word: one coordinate or all three.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Coord {
    One(f64),
    Three([f64; 3]),
}

fn coord(s: &str) -> Result<Coord, String> {
    if s.contains(',') {
        position(s).map(Coord::Three)
    } else {
        coordinate(s).map(Coord::One)
    }
}

impl GotoArgs {
    /// The target orientation `[x, y, z, w]`, if one was given.
    pub fn orientation(&self) -> Option<[f64; 4]> {
        match (self.rpy, self.quat) {
            (Some(rpy), _) => Some(jservo_model::so3::xyzw_from_rpy(rpy)),
            (None, q) => q,
        }
    }

    /// The target, from `X Y Z` or `X,Y,Z`; the error says which shape was expected.
    pub fn target(&self) -> Result<[f64; 3], String> {
        match (self.x, self.y, self.z) {
            (Coord::One(x), Some(y), Some(z)) => Ok([x, y, z]),
            (Coord::Three(p), None, None) => Ok(p),
            (Coord::Three(_), _, _) => Err("give the target as X,Y,Z or as X Y Z, not both".into()),
            (Coord::One(_), _, _) => {
                Err("the target needs three coordinates: X Y Z or X,Y,Z (metres)".into())
            }
        }
    }
}

impl Cli {
    /// What clap cannot check alone (a target given as `X Y Z` or `X,Y,Z`), as a usage error.
    pub fn checked(self) -> Result<Cli, clap::Error> {
        if let Command::Goto(g) = &self.command {
            if let Err(why) = g.target() {
                use clap::CommandFactory;
                return Err(Cli::command().error(clap::error::ErrorKind::ValueValidation, why));
            }
        }
        Ok(self)
    }
}

/// Trajectories by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TrackName {
    /// The paper's double loop (eq. 26).
    Paper,
    /// A horizontal circle (--center, --radius, --period).
    Circle,
}

/// `jservo track`.
#[derive(Debug, Args)]
pub struct TrackArgs {
    /// Which trajectory.
    #[arg(value_enum)]
    pub name: TrackName,
    /// Circle centre, metres.
    #[arg(long, value_name = "X,Y,Z", value_parser = position, default_value = "0.5,0,0.3",
          allow_negative_numbers = true)]
    pub center: [f64; 3],
    /// Circle radius, metres.
    #[arg(long, default_value_t = 0.2, value_parser = positive)]
    pub radius: f64,
    /// Seconds per loop. The tip speed 2π·radius/period must stay within what the robot keeps
    /// up (the youBot's base: 0.8 m/s); the daemon refuses a faster circle and says the period
    /// that would do.
    #[arg(long, default_value_t = 5.0, value_parser = seconds)]
    pub period: f64,
    /// Proportional gain on the path, 1/s: one value or KX,KY,KZ, or `keep` the current gains.
    /// The P law alone lags a moving target by ~v/Kp [default: the paper's tracking gain, 1.75].
    #[arg(long, value_name = "K|KX,KY,KZ|keep", value_parser = gains_or_keep)]
    pub kp: Option<KpArg>,
    /// Feed the path's velocity forward (without it the tip trails the path: ~0.3 m on the
    /// paper's), or `keep` the current setting.
    #[arg(long, value_name = "on|off|keep", default_value = "on")]
    pub feedforward: OnOffKeep,
    /// A daemon started with `--task pose`: swing the target orientation by ±RAD about
    /// `--swing-axis` along the path, once per `--swing-period` (0: keep it still). Sent, and
    /// acknowledged, before the path.
    #[arg(long, value_name = "RAD", value_parser = swing)]
    pub swing_rad: Option<f64>,
    /// The swing's axis, in the sensor's frame.
    #[arg(long, value_name = "X,Y,Z", value_parser = vec3, default_value = "0,0,1",
          allow_negative_numbers = true)]
    pub swing_axis: [f64; 3],
    /// Seconds per swing there and back [default: the path's period].
    #[arg(long, value_name = "S", value_parser = seconds)]
    pub swing_period: Option<f64>,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// On, off, or as it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OnOffKeep {
    /// On.
    On,
    /// Off.
    Off,
    /// Unchanged.
    Keep,
}

/// Gains to set, or keep the current ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KpArg {
    /// These gains, 1/s.
    Gains([f64; 3]),
    /// The current gains.
    Keep,
}

fn gains_or_keep(s: &str) -> Result<KpArg, String> {
    if s == "keep" {
        Ok(KpArg::Keep)
    } else {
        jservo_flags::parse::gains(s).map(KpArg::Gains)
    }
}

/// `jservo gains`.
#[derive(Debug, Args)]
pub struct GainsArgs {
    /// Proportional gain: one value for all axes, or KX,KY,KZ (1/s).
    #[arg(long, value_name = "K|KX,KY,KZ", value_parser = gains)]
    pub kp: [f64; 3],
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// A `key=value` filter setting, checked as the daemon checks it.
fn filter_setting(s: &str) -> Result<String, String> {
    jservo_core::estimator::FilterChange::parse(s).map(|_| s.to_owned())
}

/// `jservo estimator`.
#[derive(Debug, Args)]
pub struct EstimatorArgs {
    /// The estimator to switch to (none: keep it). With neither KIND nor --set, shows the
    /// estimator in use and what it works with now.
    #[arg(value_parser = named::<EstimatorKind>(&EstimatorKind::NAMES))]
    pub kind: Option<EstimatorKind>,
    /// Change a filter setting from the next frame on, for `stkf` and `kf` now and any
    /// estimator switched to later: `sensor-noise-m=5e-4` (or `=auto`: estimate it),
    /// `outlier-gate=25.9` (0 = none), `q-motion=0.03`. Repeatable; each change is
    /// acknowledged on its own, in order.
    #[arg(long, value_name = "KEY=VALUE", value_parser = filter_setting)]
    pub set: Vec<String>,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// On or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OnOff {
    /// Enable.
    On,
    /// Disable.
    Off,
}

/// `jservo feedforward`.
#[derive(Debug, Args)]
pub struct FeedforwardArgs {
    /// on or off.
    #[arg(value_enum)]
    pub state: OnOff,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// `jservo faults`.
#[derive(Debug, Args)]
pub struct FaultsArgs {
    /// Print every fault with its full history as one JSON array.
    #[arg(long)]
    pub json: bool,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// `jservo stream`.
#[derive(Debug, Args)]
pub struct StreamArgs {
    /// Send at most this many setpoints a second, 0.001 to 100000 (a file read at full speed
    /// would otherwise go as fast as the daemon answers) [default: as they come].
    #[arg(long, value_parser = rate_hz)]
    pub rate: Option<f64>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// `jservo tip-feed`.
#[derive(Debug, Args)]
pub struct TipFeedArgs {
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// `jservo stats`.
#[derive(Debug, Args)]
pub struct StatsArgs {
    /// Also write the histograms as .hgrm files into this directory.
    #[arg(long, value_name = "DIR")]
    pub hgrm_dir: Option<PathBuf>,
    /// Reset the histograms after reading them.
    #[arg(long)]
    pub reset: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// The robot.
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// `jservo demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Robot name for the demo's services (keep it apart from a running system).
    #[arg(long, default_value = defaults::DEMO_ROBOT, value_name = "NAME",
          value_parser = jservo_flags::args::robot)]
    pub robot: String,
    /// Seconds of the regulation phase (the paper's P law needs ~10 s to reach 1 mm).
    #[arg(long, default_value_t = 15.0, value_parser = seconds)]
    pub regulation_s: f64,
    /// Seconds of the tracking phase (one period of the paper's path is 10 s).
    #[arg(long, default_value_t = 10.0, value_parser = seconds)]
    pub tracking_s: f64,
    /// Record every step of both phases to this new MCAP file (`jservo replay`, `jservo plot`
    /// and Foxglove read it).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Do not ask for SCHED_FIFO and locked memory.
    #[arg(long)]
    pub no_rt: bool,
}

/// `jservo record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// The new file (never overwritten).
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
    /// Seconds to record.
    #[arg(long, value_name = "S", value_parser = seconds)]
    pub duration: f64,
    /// Print one JSON object with what the file holds.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// `jservo replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A recording of `jservod --record` or `jservo sim --record`.
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
    /// Run this estimator instead of the recorded one.
    #[arg(long, value_parser = named::<EstimatorKind>(&EstimatorKind::NAMES))]
    pub estimator: Option<EstimatorKind>,
    /// A filter setting, `key=value`, from the first step (repeatable; the keys of
    /// `jservo estimator --set`).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = filter_setting)]
    pub set: Vec<String>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}
/// `jservo plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// A CSV file written by `jservo sim --out`, or an MCAP recording.
    #[arg(value_name = "FILE.csv|FILE.mcap")]
    pub csv: PathBuf,
    /// Directory for the PNG files (created if missing).
    #[arg(long, default_value = "plots")]
    pub out: PathBuf,
}

/// `jservo bench ...`.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Cost of one estimator + controller step for each estimator at 8 DOF, next to a dense
    /// 27-state Kalman filter measured in the same run (and the paper's velocity form), and how
    /// it grows with the joint count.
    #[command(after_help = EXIT_CODES)]
    Step(BenchStepArgs),
    /// Wake-up latency, step compute and command round trip of jservod + jservo-plant, next to
    /// a cyclictest-style timer loop, Debian's cyclictest (if installed) and a raw iceoryx2
    /// ping-pong measured in the same run with the same settings; reports ratios.
    ///
    /// Runs six series of --duration seconds per placement (timer, cyclictest, ping-pong,
    /// product, product with --spin-us, product recording every step), so the default of both
    /// placements takes about 12 x --duration. Absolute figures on a VM drift between runs;
    /// compare the ratios.
    #[command(after_help = EXIT_CODES)]
    Latency(LatencyArgs),
    /// The far end of the ping-pong baseline (started by `bench latency`).
    #[command(hide = true)]
    Pong(PongArgs),
}

/// Where the two processes run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Placement {
    /// Both on CPU 0 (cheap wake-ups: no idle CPU to wake).
    SameCore,
    /// Daemon (and ping) on CPU 0, plant (and pong) on CPU 1.
    Split,
}

/// `jservo bench latency`.
#[derive(Debug, Args)]
pub struct LatencyArgs {
    /// Seconds per series.
    #[arg(long, default_value_t = 10.0, value_parser = seconds)]
    pub duration: f64,
    /// Loop rate, Hz (50..=10000).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u32).range(50..=10_000))]
    pub rate: u32,
    /// Only this placement [default: both].
    #[arg(long, value_enum)]
    pub placement: Option<Placement>,
    /// The spin margin of the spin series, µs (jservod --spin-us).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..=200))]
    pub spin_us: u64,
    /// SCHED_FIFO priority of the loops (the peers run one below).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(2..=99))]
    pub priority: u8,
    /// Without SCHED_FIFO and memory locking (as an unprivileged user gets).
    #[arg(long)]
    pub no_rt: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write the .hgrm files, the JSON and PNG percentile plots here.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Hold /dev/cpu_dma_latency at 0 µs during the whole run (no deep CPU idle states: faster
    /// wake-ups for every series alike, more power). Needs root.
    #[arg(long)]
    pub cpu_dma_latency_0: bool,
    /// The robot the product runs (the youBot tracking the paper's path by default; another
    /// arm holds its start, its estimator learning from every frame).
    #[command(flatten)]
    pub description: jservo_flags::DescriptionArgs,
}

/// `jservo bench pong`.
#[derive(Debug, Args)]
pub struct PongArgs {
    /// Service prefix.
    #[arg(long)]
    pub robot: String,
    /// CPU to pin to.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority.
    #[arg(long, default_value_t = 79)]
    pub priority: u8,
    /// No real-time settings.
    #[arg(long)]
    pub no_rt: bool,
}

/// `jservo bench step`.
#[derive(Debug, Args)]
pub struct BenchStepArgs {
    /// Steps timed per estimator (more = steadier figures).
    #[arg(long, default_value_t = 200_000, value_parser = clap::value_parser!(u64).range(100..))]
    pub steps: u64,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_model::ModelKind;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("jservo").chain(args.iter().copied()))?.checked()
    }

    #[test]
    fn sim_defaults_are_the_papers() {
        let Command::Sim(a) = parse(&["sim"]).unwrap().command else {
            panic!("not sim")
        };
        assert_eq!(a.scenario, jservo_flags::sim::ScenarioArg::Regulation);
        assert_eq!(a.control.estimator, EstimatorKind::Stkf);
        assert_eq!(a.rate, 1000.0);
        assert_eq!(a.duration, None);
        // One feed-forward default everywhere: on (it is zero for a still target).
        assert!(a.control.feedforward && !a.json);
        let Command::Sim(off) = parse(&["sim", "--feedforward", "off"]).unwrap().command else {
            panic!("not sim")
        };
        assert!(!off.control.feedforward);
        assert_eq!(a.plant.plant_model, ModelKind::YoubotPaper);
        assert_eq!(a.control.nominal_model, ModelKind::YoubotPaper);
    }

    #[test]
    fn sim_takes_every_flag() {
        let cli = parse(&[
            "sim",
            "--scenario",
            "tracking",
            "--estimator",
            "stkf-paper",
            "--rate",
            "100",
            "--duration",
            "3",
            "--kp",
            "2",
            "--feedforward",
            "--seed",
            "9",
            "--out",
            "r.csv",
            "--json",
            "--plant-model",
            "youbot",
            "--nominal-model",
            "youbot-paper",
            "--noise-m",
            "1e-4",
            "--sensor-yaw-deg",
            "45",
            "--sensor-offset",
            "0.1,-0.2,0",
            "--delay-steps",
            "2",
        ])
        .unwrap();
        let Command::Sim(a) = cli.command else {
            panic!("not sim")
        };
        assert_eq!(a.scenario, jservo_flags::sim::ScenarioArg::Tracking);
        assert_eq!(a.control.estimator, EstimatorKind::StkfPaper);
        assert_eq!(
            (a.rate, a.duration, a.control.kp),
            (100.0, Some(3.0), Some([2.0; 3]))
        );
        assert!(a.control.feedforward && a.json);
        assert_eq!(a.plant.sensor.seed, 9);
        assert_eq!(a.plant.sensor.sensor_offset, [0.1, -0.2, 0.0]);
        assert_eq!(a.plant.sensor.delay_steps, 2);
        assert_eq!(a.plant.plant_model, ModelKind::Youbot);
    }

    #[test]
    fn bad_values_are_usage_errors() {
        for args in [
            &["sim", "--estimator", "ekf"][..],
            &["sim", "--scenario", "dance"],
            &["sim", "--rate", "NaN"],
            &["sim", "--kp", "inf"],
            &["sim", "--sensor-offset", "1,2"],
            &["sim", "--sensor-offset", "1,2,x"],
            &["sim", "--delay-steps", "-1"],
            &["sim", "--plant-model", "ur5"],
            &["sim", "--kp", "1,2"],
            &["sim", "--filter-bound", "0.5"],
            &["bench", "step", "--steps", "5"],
            &["demo", "--regulation-s", "0"],
            &["demo", "--tracking-s", "nan"],
            &["plot"],
            &["frobnicate"],
        ] {
            assert!(parse(args).is_err(), "{args:?} should be refused");
        }
    }

    #[test]
    fn plot_and_bench_parse() {
        let Command::Plot(p) = parse(&["plot", "run.csv", "--out", "figs"])
            .unwrap()
            .command
        else {
            panic!("not plot")
        };
        assert_eq!(p.csv, PathBuf::from("run.csv"));
        assert_eq!(p.out, PathBuf::from("figs"));
        let Command::Bench(BenchCommand::Step(b)) =
            parse(&["bench", "step", "--json"]).unwrap().command
        else {
            panic!("not bench step")
        };
        assert!(b.json);
    }

    #[test]
    fn operator_commands_parse() {
        let c = parse(&[
            "goto",
            "1",
            "-0.5",
            "0.25",
            "--wait",
            "--tolerance",
            "0.002",
            "--robot",
            "r",
        ])
        .unwrap();
        let Command::Goto(g) = c.command else {
            panic!("not goto")
        };
        assert_eq!(
            (g.target(), g.wait, g.tolerance),
            (Ok([1.0, -0.5, 0.25]), true, 0.002)
        );
        // The same target as one word, the way `jservod --goto` takes it.
        assert_eq!(g.robot.robot, "r");
        let Command::Goto(g) = parse(&["goto", "1,-0.5,0.25"]).unwrap().command else {
            panic!("not goto")
        };
        assert_eq!(g.target(), Ok([1.0, -0.5, 0.25]));
        for (words, want) in [
            (&["goto", "-1,0,0.3"][..], [-1.0, 0.0, 0.3]),
            (&["goto", "--wait", "-1", "0", "0.3"], [-1.0, 0.0, 0.3]),
        ] {
            let Command::Goto(g) = parse(words).unwrap().command else {
                panic!("not goto")
            };
            assert_eq!(g.target(), Ok(want), "{words:?}");
        }
        let Command::Track(t) = parse(&["track", "circle", "--radius", "0.3"])
            .unwrap()
            .command
        else {
            panic!("not track")
        };
        assert_eq!(
            (t.name, t.radius, t.center),
            (TrackName::Circle, 0.3, [0.5, 0.0, 0.3])
        );
        let Command::Gains(k) = parse(&["gains", "--kp", "1,2,3"]).unwrap().command else {
            panic!("not gains")
        };
        assert_eq!(k.kp, [1.0, 2.0, 3.0]);
        let Command::Gains(k) = parse(&["gains", "--kp", "2"]).unwrap().command else {
            panic!("not gains")
        };
        assert_eq!(k.kp, [2.0; 3]);
    }

    #[test]
    fn settings_and_process_commands_parse() {
        let Command::Estimator(e) = parse(&["estimator", "broyden"]).unwrap().command else {
            panic!("not estimator")
        };
        assert_eq!(e.kind, Some(EstimatorKind::Broyden));
        let Command::Estimator(e) = parse(&[
            "estimator",
            "--set",
            "outlier-gate=30",
            "--set",
            "sensor-noise-m=auto",
        ])
        .unwrap()
        .command
        else {
            panic!("not estimator")
        };
        assert_eq!(e.kind, None);
        assert_eq!(e.set, ["outlier-gate=30", "sensor-noise-m=auto"]);
        // Neither: shows the estimator in use.
        let Command::Estimator(e) = parse(&["estimator"]).unwrap().command else {
            panic!("not estimator")
        };
        assert!(e.kind.is_none() && e.set.is_empty());
        assert!(parse(&["estimator", "--set", "sensor-noise-m=-1"]).is_err());
        assert!(parse(&["estimator", "--set", "nonsense=1"]).is_err());
        let Command::Feedforward(f) = parse(&["feedforward", "off"]).unwrap().command else {
            panic!("not feedforward")
        };
        assert_eq!(f.state, OnOff::Off);
        let Command::Stats(s) = parse(&["stats", "--reset", "--hgrm-dir", "d"])
            .unwrap()
            .command
        else {
            panic!("not stats")
        };
        assert!(s.reset && s.hgrm_dir == Some(PathBuf::from("d")));
        let Command::Up(u) = parse(&["up", "--goto", "1,0.75,0.25", "--kp", "2", "--no-rt"])
            .unwrap()
            .command
        else {
            panic!("not up")
        };
        assert_eq!(
            (u.daemon.goto, u.daemon.control.kp, u.shared.no_rt),
            (Some([1.0, 0.75, 0.25]), Some([2.0; 3]), true)
        );
        // Every flag of both processes, under the same names.
        for flag in [
            &["up", "--priority", "70", "--plant-priority", "60"][..],
            &["up", "--cpu", "0", "--plant-cpu", "1", "--lost-after", "5"],
            &[
                "up",
                "--max-rate",
                "2",
                "--spin-us",
                "10",
                "--hgrm-dir",
                "d",
            ],
            &[
                "up",
                "--filter-r",
                "1e-5",
                "--watchdog-ms",
                "50",
                "--track",
                "paper",
            ],
            &["up", "--sensor-yaw-deg", "-30", "--config", "f.toml"],
        ] {
            assert!(parse(flag).is_ok(), "{flag:?}");
        }
        for ok in [
            &["status", "--json"][..],
            &["watch"],
            &["hold"],
            &["reset-estimator"],
            &["down"],
            &["demo", "--no-rt"],
            &["config", "--default"],
            &["sim", "--kp", "1,2,3"],
        ] {
            assert!(parse(ok).is_ok(), "{ok:?}");
        }
    }

    #[test]
    fn operator_commands_refuse_bad_values() {
        for bad in [
            &["goto", "1", "2"][..],
            &["goto", "1,2"],
            &["goto", "1,2,3", "4"],
            &["goto", "nan", "0", "0.3"],
            &["goto", "1", "inf", "0.3"],
            &["goto", "1", "0", "0.3", "--tolerance", "0"],
            &["goto", "1", "0", "0.3", "--timeout", "-1"],
            &["track", "spiral"],
            &["track", "circle", "--radius", "0"],
            &["track", "circle", "--center", "1,2"],
            &["gains", "--kp", "0"],
            &["gains", "--kp", "1,2"],
            &["gains", "--kp", "1e9"],
            &["gains"],
            &["estimator", "ekf"],
            &["feedforward", "maybe"],
            &["up", "--rate", "5"],
            &["up", "--goto", "1,2,3", "--track", "paper"],
            &["up", "--noise-m=-1"],
            &["up", "--robot", "a/b"],
            &["goto", "1", "0", "0.3", "--wait", "--timeout", "1e300"],
        ] {
            assert!(parse(bad).is_err(), "{bad:?} should be refused");
        }
    }

    #[test]
    fn every_argument_has_help() {
        use clap::CommandFactory;
        fn check(cmd: &clap::Command) {
            for arg in cmd.get_arguments() {
                let id = arg.get_id().as_str();
                if id == "help" || id == "version" {
                    continue;
                }
                assert!(
                    arg.get_help().is_some(),
                    "{} --{id} has no help",
                    cmd.get_name()
                );
            }
            for sub in cmd.get_subcommands() {
                assert!(sub.get_about().is_some(), "{} has no about", sub.get_name());
                check(sub);
            }
        }
        check(&Cli::command());
        Cli::command().debug_assert();
    }
}
