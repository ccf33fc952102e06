//! A run on another robot than the built-in youBot (`jservo sim --robot-model`): the
//! defaults that depend on the arm, filled into a [`SimSpec`] from where the arm starts.
//! `jservo sim` prepares its run with [`for_arm`], and `jservo replay` rebuilds a recorded
//! one the same way.

use jservo_model::chain::ChainModel;
use jservo_model::{Kinematics, SensorFrame};
use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

use super::{Scenario, SimSpec};
use crate::controller::{smallest_eigenvalue_psd, symmetric_eigenvalues3};
use crate::singularity::SingularityBand;
use crate::supervisor::xyzw;
use crate::task::TaskKind;
use crate::trajectory::{OrientationPath, Trajectory};
use crate::workspace::Workspace;

/// How far the default target is from the start's tip, along +x, +y and −z, m.
pub const DEFAULT_STEP_M: f64 = 0.05;
/// The pose task's default turn from the start's orientation, about the sensor's x, rad.
pub const DEFAULT_TURN_RAD: f64 = 0.3;
/// Another robot's tracking path: one loop of its circle, s.
pub const CIRCLE_PERIOD_S: f64 = 10.0;

/// Which path a tracking run on another arm follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmPath {
    /// A horizontal circle of [`DEFAULT_STEP_M`] around the start's tip (the default).
    Circle,
    /// The paper's path (the youBot's: most arms cannot reach it).
    Paper,
}

/// What the user chose for the run; `None` takes the arm's default.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmChoices {
    /// The regulation's target, m.
    pub target: Option<[f64; 3]>,
    /// The pose task's target orientation, roll, pitch, yaw, rad.
    pub target_rpy: Option<[f64; 3]>,
    /// The tracking's path.
    pub path: Option<ArmPath>,
    /// The pose task's orientation swing along the path, rad.
    pub swing_rad: Option<f64>,
}

/// Fills `spec`'s target, path and orientation for `model` starting at `q0`, or says which
/// choice does not fit (a message naming the flag).
///
/// By default the regulation's target is a step the arm can make from the start (5 cm along
/// +x, +y and −z, less what its Jacobian there cannot do); the tracking's path is a horizontal
/// circle of 5 cm around the start's tip, 10 s per loop, with the pose task's orientation
/// swinging about the sensor's z axis once per loop by `swing_rad`; the pose task turns
/// [`DEFAULT_TURN_RAD`] about the sensor's x axis from where the tip starts.
pub fn for_arm<const N: usize>(
    spec: &mut SimSpec,
    model: &ChainModel<N>,
    q0: &SVector<f64, N>,
    choices: &ArmChoices,
) -> Result<(), String> {
    let sensor = SensorFrame::new(spec.plant.sensor_yaw_deg, spec.plant.sensor_offset);
    let tip0 = sensor.to_sensor(&model.forward(q0));
    if spec.scenario == Scenario::Tracking {
        if choices.target.is_some() {
            return Err("--target is the regulation's: drop it or --scenario tracking".into());
        }
        spec.path = Some(match choices.path.unwrap_or(ArmPath::Circle) {
            ArmPath::Circle => Trajectory::Circle {
                center: tip0,
                radius: DEFAULT_STEP_M,
                period: CIRCLE_PERIOD_S,
            },
            ArmPath::Paper => Trajectory::PAPER,
        });
    } else if choices.path.is_some() {
        return Err("--path is the tracking's: add --scenario tracking".into());
    }
    if let Some(a) = choices.swing_rad {
        if spec.scenario != Scenario::Tracking || spec.task != TaskKind::Pose {
            return Err(
                "--swing-rad swings the pose task's orientation along a path: add \
                        --task pose --scenario tracking"
                    .into(),
            );
        }
        spec.orientation_path = OrientationPath::Swing {
            axis: Vector3::z(),
            amplitude: a,
            period: CIRCLE_PERIOD_S,
        };
    }
    let target = match choices.target {
        Some(t) => {
            let t = Vector3::from(t);
            Workspace::for_chain(model.chain())
                .check(&t)
                .map_err(|e| format!("--target refused: {e}"))?;
            t
        }
        None => {
            let step = Vector3::new(DEFAULT_STEP_M, DEFAULT_STEP_M, -DEFAULT_STEP_M);
            let j = sensor.jacobian_to_sensor(&model.jacobian(q0));
            // The projection on J's range, from the eigenvectors of J Jᵀ.
            let eig = (j * j.transpose()).symmetric_eigen();
            let top = eig.eigenvalues.max();
            let mut reach = Vector3::zeros();
            for (i, l) in eig.eigenvalues.iter().enumerate() {
                if *l > 1e-12 * top {
                    let v = eig.eigenvectors.column(i);
                    reach += v * v.dot(&step);
                }
            }
            tip0 + reach
        }
    };
    spec.target = Some(target.into());
    if spec.task == TaskKind::Pose {
        let start = model
            .orientation(q0)
            .map(|r| sensor.orientation_to_sensor(&r))
            .expect("a chain has orientations");
        let target = match choices.target_rpy {
            Some([r, p, y]) => UnitQuaternion::from_euler_angles(r, p, y),
            None => UnitQuaternion::from_axis_angle(&Vector3::x_axis(), DEFAULT_TURN_RAD) * start,
        };
        spec.target_orientation = Some(xyzw(&target));
    }
    Ok(())
}

/// What a user should know about starting `model` (called `name`) at `q0` for `spec`: an arm
/// that moves its tip in fewer than 3 directions anywhere (a planar arm), a start near a
/// singularity of the position or the pose task. One line each, without a prefix.
pub fn start_notes<const N: usize>(
    spec: &SimSpec,
    model: &ChainModel<N>,
    q0: &SVector<f64, N>,
    name: &str,
) -> Vec<String> {
    let mut notes = Vec::new();
    // How many directions the tip can move in: anywhere (20 poses spread over the limits: a
    // planar arm has 2), and at the start with σ above the singularity band.
    let directions = |q: &SVector<f64, N>, floor: f64| {
        let j = model.jacobian(q);
        let ev = symmetric_eigenvalues3(&(j * j.transpose()));
        ev.iter().filter(|l| **l > floor * floor).count()
    };
    let limits = *model.limits();
    let anywhere = (1..=20)
        .map(|k| {
            let q = SVector::<f64, N>::from_fn(|i, _| {
                let l = limits[i];
                let (lo, hi) = (l.lower.max(-3.0), l.upper.min(3.0));
                lo + (hi - lo) * ((k * (i + 3) * 7919 % 1000) as f64 / 1000.0)
            });
            directions(&q, 1e-6)
        })
        .max()
        .unwrap_or(0);
    let slow = SingularityBand::default().slow;
    if anywhere < 3 {
        notes.push(format!(
            "note: {name} moves its tip in {anywhere} directions only (a planar arm?): a target \
             off them cannot be reached"
        ));
    }
    if directions(q0, slow) < anywhere {
        notes.push(format!(
            "warning: the start is near a singularity (σ_min below {slow} m/rad in a direction \
             the arm can move in elsewhere): give --start with the arm bent"
        ));
    }
    if spec.task == TaskKind::Pose {
        let jp = model.jacobian(q0);
        let jo = model
            .angular_jacobian(q0)
            .expect("a chain has orientations");
        let j6 = SMatrix::<f64, 6, N>::from_fn(|r, c| {
            if r < 3 {
                jp[(r, c)]
            } else {
                jo[(r - 3, c)] * spec.pose.weight
            }
        });
        let sigma = smallest_eigenvalue_psd(&(j6 * j6.transpose())).sqrt();
        if sigma < slow {
            notes.push(format!(
                "warning: the start is near a singularity of the pose task (σ_min of the \
                 weighted 6×{N} Jacobian {sigma:.2e}): the tip cannot turn or move in every \
                 direction there; give --start with the arm bent"
            ));
        }
    }
    notes
}
