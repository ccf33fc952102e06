//! Every default value of the system, defined once. The flags (`jservo_flags`), the config file
//! template, the offline simulator and the daemon all read them from here, so a default shown
//! by `--help` is the default that runs. (Filter tuning defaults are
//! [`KalmanConfig::default`](crate::estimator::KalmanConfig); the simulated robot's and its
//! sensor's are `jservo_model::PlantOptions::default`.)

use crate::estimator::EstimatorKind;
use jservo_model::ModelKind;

/// Robot name: services live under `jservo/<robot>/`.
pub const ROBOT: &str = "youbot";
/// Robot name `jservo demo` uses, apart from a running system.
pub const DEMO_ROBOT: &str = "youbot-demo";
/// Control rate, Hz.
pub const RATE_HZ: u32 = 1000;
/// Proportional gain of the paper's regulation scenario, 1/s.
pub const KP_REGULATION: f64 = 0.7;
/// Proportional gain of the paper's tracking scenario, 1/s.
pub const KP_TRACKING: f64 = 1.75;
/// Joint-rate limit on every joint, m/s or rad/s: loose enough that the paper's scenarios
/// never reach it.
pub const MAX_RATE: f64 = 5.0;
/// Estimator.
pub const ESTIMATOR: EstimatorKind = EstimatorKind::Stkf;
/// Kinematic model of the simulated robot and of the controller's belief.
pub const MODEL: ModelKind = ModelKind::DEFAULT;
/// Consecutive steps without a fresh measurement before the plant counts as lost.
pub const LOST_AFTER: u32 = 20;
/// SCHED_FIFO priority of the daemon's control thread.
pub const DAEMON_PRIORITY: u8 = 80;
/// SCHED_FIFO priority of the plant's loop thread (below the daemon's).
pub const PLANT_PRIORITY: u8 = 79;
/// The plant stops the robot after this long without a command, ms.
pub const WATCHDOG_MS: u64 = 20;
/// Joint-limit avoidance in the null space: the push at a limit, as a fraction of the joint's
/// rate limit (see `controller::limit_avoidance`).
pub const LIMIT_GAIN: f64 = 0.0;
/// How the inverse's damping band widens with the tip speed the task asks for (see
/// `ControllerConfig::speed_damping`): damping starts where the weak direction would need
/// more than `1/0.4 = 2.5` times the fastest drive's speed for that tip speed. Scanned on the
/// paper's path with real drives (`docs/results.md`, "Damping that follows the task's speed").
pub const SPEED_DAMPING: f64 = 0.4;
/// A streamed setpoint older than this ends the stream (the loop holds where the tip is), ms.
pub const STREAM_TIMEOUT_MS: u64 = 100;
/// No tip frame captured for this long, and the loop stops steering on its prediction: zero
/// rates until frames come again, ms. Longer than the slowest camera accepted needs (1 Hz,
/// 0.5 s of latency, a dropped frame or two).
pub const SENSOR_TIMEOUT_MS: u64 = 3000;
/// Seconds after a goal is set before its steady-state error statistics start.
pub const SETTLE_S: f64 = 3.0;
/// Gain of the null-space posture task on a point goal, 1/s: none, the paper's law. On a fixed
/// point the redundant joints stop when the tip does, and with a learned Ĵ the posture motion
/// leaks into the task (measured: the camera case ends 1e-4 m off with 1.0, 5e-5 m with none).
pub const POSTURE_GAIN_REGULATION: f64 = 0.0;
/// Gain of the null-space posture task on a path, 1/s: on a long path the redundant joints
/// otherwise wander through the null space a learned Ĵ gets wrong, to the joints' stops.
pub const POSTURE_GAIN_TRACKING: f64 = 1.0;
/// Seconds of joint excitation before the task clock starts (see `excitation`).
pub const EXCITE_S: f64 = 1.0;
/// Fastest tip speed a measurement may imply, m/s; a faster jump is refused as a lie.
pub const MAX_TIP_SPEED: f64 = 20.0;
