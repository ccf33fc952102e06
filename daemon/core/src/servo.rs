//! One control step: estimate the Jacobian from what the robot did, then command joint rates
//! towards the setpoint. The daemon's real-time loop and the offline simulator both drive this.

use nalgebra::{SMatrix, SVector, Vector3};

use crate::controller::{control, Control, ControllerConfig};
use crate::estimator::{Estimator, EstimatorKind, EstimatorSetup, Observation, Outcome};

/// What one step knows about the robot and the goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoInput<const N: usize> {
    /// Measured tip position, in the frame targets are given in.
    pub tip: Vector3<f64>,
    /// Measured joint positions.
    pub q: SVector<f64, N>,
    /// Joint rates the robot executed during the period that just ended.
    pub executed: SVector<f64, N>,
    /// Desired tip position.
    pub target: Vector3<f64>,
    /// Desired tip velocity (used with feed-forward).
    pub target_velocity: Vector3<f64>,
}

/// What one step decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoOutput<const N: usize> {
    /// The joint-rate command and how it was formed.
    pub control: Control<N>,
    /// Position error `target − tip`.
    pub error: Vector3<f64>,
    /// What the estimator did.
    pub outcome: Outcome,
}

/// Estimator + controller, with the memory one step needs of the previous one.
pub struct Servo<const N: usize> {
    estimator: Estimator<N>,
    setup: EstimatorSetup<N>,
    controller: ControllerConfig<N>,
    prev_tip: Option<Vector3<f64>>,
    /// Resets of estimators this servo has replaced, plus requested restarts.
    retired_resets: u64,
}

impl<const N: usize> Servo<N> {
    /// A servo whose estimator starts from `j0` (usually the nominal Jacobian at the start pose).
    pub fn new(
        kind: EstimatorKind,
        setup: EstimatorSetup<N>,
        controller: ControllerConfig<N>,
        j0: SMatrix<f64, 3, N>,
    ) -> Self {
        Servo {
            estimator: Estimator::new(kind, &setup, j0),
            setup,
            controller,
            prev_tip: None,
            retired_resets: 0,
        }
    }

    /// The estimator.
    pub fn estimator(&self) -> &Estimator<N> {
        &self.estimator
    }

    /// Estimator resets over the servo's life (runaways, requested restarts), across switches.
    pub fn resets(&self) -> u64 {
        self.retired_resets + self.estimator.diagnostics().resets
    }

    /// The controller's settings.
    pub fn controller(&self) -> &ControllerConfig<N> {
        &self.controller
    }

    /// Replaces the controller settings (validated by the caller).
    pub fn set_controller(&mut self, controller: ControllerConfig<N>) {
        self.controller = controller;
    }

    /// Switches estimator; the new one starts from the current estimate. Does not allocate.
    pub fn switch_estimator(&mut self, kind: EstimatorKind) {
        self.retired_resets += self.estimator.diagnostics().resets;
        let j = *self.estimator.jacobian();
        self.estimator = Estimator::new(kind, &self.setup, j);
    }

    /// Restarts the estimator from `j0` (e.g. the nominal Jacobian at the current pose); counted
    /// as a reset. Does not allocate.
    pub fn restart_estimator(&mut self, j0: SMatrix<f64, 3, N>) {
        self.retired_resets += self.estimator.diagnostics().resets + 1;
        self.start_estimator(j0);
    }

    /// Starts the estimator afresh from `j0` without counting a reset (at start-up, when the
    /// first measured pose is known). Does not allocate.
    pub fn start_estimator(&mut self, j0: SMatrix<f64, 3, N>) {
        let kind = self.estimator.kind();
        self.estimator = Estimator::new(kind, &self.setup, j0);
        self.prev_tip = None;
    }

    /// Forgets the previous tip, so the next step does not difference across a gap
    /// (after lost measurements).
    pub fn forget_motion(&mut self) {
        self.prev_tip = None;
    }

    /// One step: update the estimate with the last period's motion, then compute the command.
    pub fn step(&mut self, input: &ServoInput<N>, ts: f64) -> ServoOutput<N> {
        let error = input.target - input.tip;
        let finite = input.tip.iter().all(|v| v.is_finite());
        let outcome = match (self.prev_tip, finite) {
            (Some(prev), true) => self.estimator.update(&Observation {
                omega: input.executed,
                tip_velocity: (input.tip - prev) / ts,
                q: input.q,
            }),
            _ => Outcome::Skipped,
        };
        self.prev_tip = finite.then_some(input.tip);
        let control = control(
            &self.controller,
            self.estimator.jacobian(),
            &error,
            &input.target_velocity,
        );
        ServoOutput {
            control,
            error,
            outcome,
        }
    }
}
