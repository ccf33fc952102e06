//! One control step: learn the Jacobian from what the robot did, then command joint rates
//! towards the setpoint. The daemon's control loop and the offline simulator both drive this
//! (through [`crate::supervisor::Supervisor`]).
//!
//! Each step brings the encoders' newest reading and the sensor's newest tip frame. The joint
//! readings go into a [`History`]; a frame not seen before is paired with the joint positions
//! at the instant it was captured (its stamp minus the sensor's known stamp latency), and that
//! time-aligned [`Sample`] goes to the estimator. Between frames, and for the time a frame
//! spent on its way, the controller steers on the tip predicted from the last frame,
//! `x̂ = p + Ĵ (q_now − q_frame)`, so a slow or late sensor delays nothing but the learning.
//!
//! The servo is generic over the task's rows `M` ([`crate::task`]): 3 (the default) steers the
//! tip's position, 6 its pose, with frames, targets and the estimate in the task's
//! coordinates. The singularity guard watches the position task only; the pose task relies on
//! the inverse's damping near a singularity, and the stamp-delay estimator learns from the
//! position rows in both.

use jservo_model::Kinematics;
use nalgebra::{SMatrix, SVector, Vector3};

use crate::controller::{
    control_limited, control_limited_weighted, task_velocity, weighted, Control, ControllerConfig,
};
use crate::estimator::{Estimator, EstimatorKind, EstimatorSetup, FilterChange, Outcome, Sample};
use crate::history::History;
use crate::latency::LatencyEstimator;
use crate::singularity::{SigmaSource, SingularityGuard};
use crate::task::{self, position_rows};

/// A tip frame as the loop receives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipFrame<const M: usize = 3> {
    /// The measured tip in the task's coordinates, in the frame targets are given in.
    pub tip: SVector<f64, M>,
    /// When it was captured, as stamped (seconds, the loop's clock).
    pub time: f64,
    /// Frame number, increasing; a gap means frames were lost.
    pub seq: u64,
}

/// What one step knows about the robot and the goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoInput<const N: usize, const M: usize = 3> {
    /// When the encoders were read, seconds (the loop's clock).
    pub time: f64,
    /// The encoders' joint positions.
    pub q: SVector<f64, N>,
    /// The sensor's newest frame (one already used, or none yet, is fine).
    pub frame: Option<TipFrame<M>>,
    /// Desired tip, in the task's coordinates.
    pub target: SVector<f64, M>,
    /// Desired tip velocity (used with feed-forward), in the task's coordinates' rates.
    pub target_velocity: SVector<f64, M>,
}

/// What one step decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoOutput<const N: usize, const M: usize = 3> {
    /// The joint-rate command and how it was formed.
    pub control: Control<N>,
    /// The tip now, as the loop believes it (None before the first frame: the command holds).
    pub tip: Option<SVector<f64, M>>,
    /// The error the controller steered on ([`task::Task::error`]: `target − tip` for the position).
    pub error: SVector<f64, M>,
    /// What the estimator did with this step's frame (`Skipped` without a new frame).
    pub outcome: Outcome,
}

/// What the frames did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounts {
    /// Frames given to the estimator.
    pub used: u64,
    /// Frames never received (gaps in their numbers).
    pub dropped: u64,
    /// Frames captured before the oldest joint reading remembered: not aligned, not used.
    pub unaligned: u64,
    /// Frames the estimator refused as outliers.
    pub rejected: u64,
}

/// Estimator + controller, with the memory the alignment needs.
pub struct Servo<const N: usize, const M: usize = 3> {
    estimator: Estimator<N, M>,
    setup: EstimatorSetup<N>,
    controller: ControllerConfig<N>,
    history: History<N>,
    last_frame: u64,
    /// The last frame's tip (filtered where the estimator keeps one) and joints.
    anchor: Option<(SVector<f64, M>, SVector<f64, N>)>,
    stamp_latency_s: f64,
    frames: FrameCounts,
    latency: Box<LatencyEstimator<N>>,
    /// Resets of estimators this servo has replaced, plus requested restarts.
    retired_resets: u64,
    singularity: SingularityGuard<N>,
}

impl<const N: usize, const M: usize> Servo<N, M> {
    /// A servo whose estimator starts from `j0` (usually the nominal Jacobian at the start
    /// pose), for a sensor whose stamps are `stamp_latency_s` late.
    pub fn new(
        kind: EstimatorKind,
        setup: EstimatorSetup<N>,
        controller: ControllerConfig<N>,
        j0: SMatrix<f64, M, N>,
        stamp_latency_s: f64,
    ) -> Self {
        Servo {
            estimator: Estimator::new(kind, &setup, j0),
            setup,
            controller,
            history: History::new(),
            last_frame: 0,
            anchor: None,
            stamp_latency_s,
            frames: FrameCounts::default(),
            latency: Box::new(LatencyEstimator::new(position_rows(&j0))),
            retired_resets: 0,
            singularity: SingularityGuard::default(),
        }
    }

    /// The task's settings.
    pub fn task(&self) -> task::Task {
        self.setup.task
    }

    /// The estimator.
    pub fn estimator(&self) -> &Estimator<N, M> {
        &self.estimator
    }

    /// Estimator resets over the servo's life (runaways, requested restarts), across switches.
    pub fn resets(&self) -> u64 {
        self.retired_resets + self.estimator.diagnostics().resets
    }

    /// How much earlier than stamped (after `--stamp-latency-ms`) the frames seem to have been
    /// captured, s; None until enough frames with motion were seen. See [`crate::latency`].
    pub fn stamp_delay_estimate_s(&self) -> Option<f64> {
        self.latency.estimate_s()
    }

    /// The stamp-delay estimator (its scores, for diagnostics).
    pub fn latency(&self) -> &LatencyEstimator<N> {
        &self.latency
    }

    /// What the frames did so far.
    pub fn frames(&self) -> &FrameCounts {
        &self.frames
    }

    /// The controller's settings.
    pub fn controller(&self) -> &ControllerConfig<N> {
        &self.controller
    }

    /// Replaces the controller settings (validated by the caller).
    pub fn set_controller(&mut self, controller: ControllerConfig<N>) {
        self.controller = controller;
    }

    /// Changes one filter setting from the next frame on, for the estimator running now (if it
    /// is `stkf` or `kf`) and for any switched to later. Does not allocate.
    pub fn set_filter(&mut self, change: FilterChange) {
        self.setup.anchored = change.apply(&self.setup.anchored);
        if let Estimator::Anchored(a) = &mut self.estimator {
            let cfg = change.apply(a.config());
            a.set_config(cfg);
        }
    }

    /// Switches estimator; the new one starts from the current estimate. Does not allocate.
    pub fn switch_estimator(&mut self, kind: EstimatorKind) {
        self.retired_resets += self.estimator.diagnostics().resets;
        let j = *self.estimator.jacobian();
        self.estimator = Estimator::new(kind, &self.setup, j);
    }

    /// Restarts the estimator from `j0` (e.g. the nominal Jacobian at the current pose); counted
    /// as a reset. Does not allocate.
    pub fn restart_estimator(&mut self, j0: SMatrix<f64, M, N>) {
        self.retired_resets += self.estimator.diagnostics().resets + 1;
        let kind = self.estimator.kind();
        self.estimator = Estimator::new(kind, &self.setup, j0);
    }

    /// Starts afresh from `j0` without counting a reset (when a plant connects and the first
    /// measured pose is known). Does not allocate.
    pub fn start_estimator(&mut self, j0: SMatrix<f64, M, N>) {
        let kind = self.estimator.kind();
        self.estimator = Estimator::new(kind, &self.setup, j0);
        self.latency.restart(position_rows(&j0));
        self.forget_motion();
    }

    /// Forgets the joints' history and the last frame, so nothing is paired across a gap in
    /// the readings (or with another plant's): the command holds until the next frame.
    pub fn forget_motion(&mut self) {
        self.history.clear();
        self.latency.forget();
        self.estimator.forget();
        self.singularity.forget();
        self.anchor = None;
        self.last_frame = 0;
    }

    /// One step: learn from a new frame if there is one, then compute the command.
    pub fn step(&mut self, input: &ServoInput<N, M>) -> ServoOutput<N, M> {
        self.history.push(input.time, input.q);
        let mut outcome = Outcome::Skipped;
        if let Some(f) = input.frame.filter(|f| f.seq > self.last_frame) {
            if self.last_frame != 0 {
                // A plant that lies about its frame numbers cannot overflow the count.
                self.frames.dropped = self
                    .frames
                    .dropped
                    .saturating_add(f.seq - self.last_frame - 1);
            }
            self.last_frame = f.seq;
            let t = f.time - self.stamp_latency_s;
            self.latency
                .observe(t, &task::position(&f.tip), &self.history);
            match self.history.at_time(t) {
                Some(q) => {
                    outcome = self.estimator.update(&Sample {
                        tip: f.tip,
                        q,
                        time: t,
                    });
                    self.frames.used += 1;
                    if outcome == Outcome::Rejected {
                        self.frames.rejected += 1;
                    }
                    let p = self.estimator.position().unwrap_or(f.tip);
                    self.anchor = Some((p, q));
                }
                None => self.frames.unaligned += 1,
            }
        }
        let j_hat = *self.estimator.jacobian();
        let tip = self.anchor.map(|(p, qa)| p + j_hat * (input.q - qa));
        let Some(now) = tip else {
            return ServoOutput {
                control: Control::hold(),
                tip: None,
                error: SVector::zeros(),
                outcome,
            };
        };
        let error = self.setup.task.error(&input.target, &now);
        let control = command_rows(
            &self.controller,
            &mut self.singularity,
            self.setup.nominal.as_ref(),
            &j_hat,
            &input.q,
            &error,
            &input.target_velocity,
        );
        ServoOutput {
            control,
            tip,
            error,
            outcome,
        }
    }
}

/// The command path of one step for a task of `M` rows: [`command`] for the position task;
/// for the pose task the task velocity ([`task_velocity_rows`]) and the limited inverse with
/// the null-space tasks ([`control_limited`]), without the singularity guard (which watches a
/// 3-row Jacobian). Pure and allocation-free.
pub fn command_rows<const M: usize, const N: usize>(
    cfg: &ControllerConfig<N>,
    guard: &mut SingularityGuard<N>,
    nominal: &dyn Kinematics<N>,
    j_hat: &SMatrix<f64, M, N>,
    q: &SVector<f64, N>,
    error: &SVector<f64, M>,
    target_velocity: &SVector<f64, M>,
) -> Control<N> {
    if M == 3 {
        let (e, v) = (task::position(error), task::position(target_velocity));
        return command(cfg, guard, nominal, &position_rows(j_hat), q, &e, &v);
    }
    let task = task_velocity_rows(cfg, error, target_velocity);
    control_limited(cfg, j_hat, &task, q, nominal.limits())
}

/// The task velocity of the P law at `M` rows: [`task_velocity`]'s gains `Kp` (per axis of the
/// sensor's frame) apply to the position rows and, in the pose task, in the same order to the
/// orientation rows (the turn about the sensor's x, y and z axes).
pub fn task_velocity_rows<const M: usize, const N: usize>(
    cfg: &ControllerConfig<N>,
    error: &SVector<f64, M>,
    target_velocity: &SVector<f64, M>,
) -> SVector<f64, M> {
    SVector::from_fn(|i, _| {
        let v = cfg.kp[i % 3] * error[i];
        if cfg.feedforward {
            v + target_velocity[i]
        } else {
            v
        }
    })
}

/// The command path of one step, from the tip error to joint rates: the task velocity, the
/// singularity guard's shaping, the limited inverse with the null-space tasks
/// ([`control_limited`]) and the guard's barrier, for the estimate `j_hat` at the measured
/// joints `q`; `nominal` gives the position limits and the Jacobian the guard watches. Pure
/// and allocation-free ([`Servo::step`] runs it after the estimator).
pub fn command<const N: usize>(
    cfg: &ControllerConfig<N>,
    guard: &mut SingularityGuard<N>,
    nominal: &dyn Kinematics<N>,
    j_hat: &SMatrix<f64, 3, N>,
    q: &SVector<f64, N>,
    error: &Vector3<f64>,
    target_velocity: &Vector3<f64>,
) -> Control<N> {
    let task = task_velocity(cfg, error, target_velocity);
    if cfg.singularity.is_off() {
        // No guard: nothing to weigh twice, no σ_min to report.
        let mut control = control_limited(cfg, j_hat, &task, q, nominal.limits());
        control.sigma_min = f64::NAN;
        return control;
    }
    // Weighed once, for the inverse and the guard alike.
    let est = weighted(cfg, j_hat);
    let watched = || match cfg.singularity_source {
        SigmaSource::Model => weighted(cfg, &nominal.jacobian(q)).gram,
        SigmaSource::Estimate => est.gram,
    };
    let task = guard.shape(&cfg.singularity, watched, &est, q, &task);
    let mut control = control_limited_weighted(cfg, j_hat, &est, &task, q, nominal.limits());
    guard.constrain(
        &cfg.singularity,
        j_hat,
        &est,
        &cfg.rate_limits,
        &cfg.accel_limits,
        &mut control,
    );
    control
}

#[cfg(test)]
mod tests {
    use super::*;
    use jservo_model::Youbot;

    /// One step of [`command_rows`] for the youBot's joints at `q`, the first `M` rows of `j`,
    /// `error` and `speed`.
    fn rows<const M: usize>(
        cfg: &ControllerConfig<8>,
        j: &SMatrix<f64, 6, 8>,
        error: &SVector<f64, 6>,
        speed: &SVector<f64, 6>,
    ) -> Control<8> {
        let q = SVector::<f64, 8>::from_fn(|i, _| 0.1 * i as f64);
        command_rows(
            cfg,
            &mut SingularityGuard::default(),
            &Youbot::paper(),
            &j.fixed_rows::<M>(0).into_owned(),
            &q,
            &error.fixed_rows::<M>(0).into_owned(),
            &speed.fixed_rows::<M>(0).into_owned(),
        )
    }

    /// The pose task keeps the fixed damping band (`controller::damping_band`): its orientation
    /// rows' singular values are in the pose weight's units, and a band widened by the tip's
    /// speed would damp them for good.
    #[test]
    fn the_pose_task_ignores_the_speed_damping() {
        let mut j = SMatrix::<f64, 6, 8>::from_fn(|r, c| ((r * 8 + c) as f64 * 0.7).sin() * 0.3);
        // A weak third row, so that the position task's band has something to damp.
        j.row_mut(2).scale_mut(0.1);
        let error = SVector::<f64, 6>::from_fn(|i, _| 0.05 * (i as f64 - 2.5));
        let speed = SVector::<f64, 6>::from_fn(|i, _| if i < 3 { 0.5 } else { 0.05 });
        let mut cfg = ControllerConfig::<8>::new(1.75, 1.5);
        cfg.feedforward = true;
        let mut with = cfg;
        with.speed_damping = 0.4;
        assert_eq!(
            rows::<6>(&cfg, &j, &error, &speed),
            rows::<6>(&with, &j, &error, &speed)
        );
        // The position task (the same speeds, the first three rows) does use it.
        assert!(
            rows::<3>(&with, &j, &error, &speed).damping
                > rows::<3>(&cfg, &j, &error, &speed).damping
        );
    }
}
