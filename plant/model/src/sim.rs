//! The simulated plant: a kinematic robot that integrates joint-rate commands and reports its
//! tip the way an external sensor would (own frame, noise, delay).
//!
//! Pure: time comes in as the step length, randomness from a seeded generator, no clock reads.
//! Used by the offline simulator and by `jservo-plant sim`.

use std::fmt;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::kinematics::{Kinematics, ModelKind};

/// Largest accepted measurement delay, in steps.
pub const MAX_DELAY_STEPS: usize = 1000;

/// How the simulated robot differs from an ideal one.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantOptions {
    /// The kinematics the simulated robot really has.
    pub model: ModelKind,
    /// Standard deviation of the tip measurement noise per axis, metres.
    pub noise_m: f64,
    /// Rotation of the measurement frame about world z, degrees.
    pub sensor_yaw_deg: f64,
    /// Origin offset of the measurement frame, metres (added after the rotation).
    pub sensor_offset: [f64; 3],
    /// The measurement lags the robot by this many steps.
    pub delay_steps: usize,
    /// Seed of the noise generator.
    pub seed: u64,
}

impl Default for PlantOptions {
    fn default() -> Self {
        PlantOptions {
            model: ModelKind::DEFAULT,
            noise_m: 0.0,
            sensor_yaw_deg: 0.0,
            sensor_offset: [0.0; 3],
            delay_steps: 0,
            seed: 1,
        }
    }
}

/// A plant option that cannot be simulated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantOptionError {
    /// Noise must be finite and non-negative.
    Noise(f64),
    /// Sensor yaw must be finite.
    SensorYaw(f64),
    /// Sensor offset must be finite.
    SensorOffset,
    /// Delay above [`MAX_DELAY_STEPS`].
    Delay(usize),
}

impl fmt::Display for PlantOptionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PlantOptionError::Noise(v) => {
                write!(
                    f,
                    "measurement noise must be a finite value >= 0 m, got {v}"
                )
            }
            PlantOptionError::SensorYaw(v) => write!(f, "sensor yaw must be finite, got {v}"),
            PlantOptionError::SensorOffset => f.write_str("sensor offset must be finite"),
            PlantOptionError::Delay(v) => write!(
                f,
                "measurement delay must be at most {MAX_DELAY_STEPS} steps, got {v}"
            ),
        }
    }
}

impl std::error::Error for PlantOptionError {}

impl PlantOptions {
    /// Checks every option; the simulator never starts with a value it cannot use.
    pub fn validate(&self) -> Result<(), PlantOptionError> {
        if !(self.noise_m.is_finite() && self.noise_m >= 0.0) {
            return Err(PlantOptionError::Noise(self.noise_m));
        }
        if !self.sensor_yaw_deg.is_finite() {
            return Err(PlantOptionError::SensorYaw(self.sensor_yaw_deg));
        }
        if !self.sensor_offset.iter().all(|v| v.is_finite()) {
            return Err(PlantOptionError::SensorOffset);
        }
        if self.delay_steps > MAX_DELAY_STEPS {
            return Err(PlantOptionError::Delay(self.delay_steps));
        }
        Ok(())
    }
}

/// The frame the tip is measured in: `p_sensor = Rz(yaw) · p_world + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFrame {
    rotation: Matrix3<f64>,
    offset: Vector3<f64>,
}

impl SensorFrame {
    /// A frame rotated by `yaw_deg` about z and shifted by `offset`.
    pub fn new(yaw_deg: f64, offset: [f64; 3]) -> SensorFrame {
        let (s, c) = yaw_deg.to_radians().sin_cos();
        SensorFrame {
            rotation: Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
            offset: Vector3::from(offset),
        }
    }

    /// A world point expressed in the sensor frame.
    pub fn to_sensor(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.offset
    }

    /// A sensor-frame point expressed in the world frame.
    pub fn to_world(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.transpose() * (p - self.offset)
    }

    /// A world-frame Jacobian as seen by the sensor.
    pub fn jacobian_to_sensor<const N: usize>(&self, j: &SMatrix<f64, 3, N>) -> SMatrix<f64, 3, N> {
        self.rotation * j
    }
}

/// What one command did to the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied<const N: usize> {
    /// The joint rates actually executed, after clamping at the joint limits.
    pub executed: SVector<f64, N>,
    /// Number of joints stopped by a limit in this step.
    pub clamped_joints: u32,
}

/// A kinematic robot: `q(k+1) = clamp(q(k) + ω Ts)`.
pub struct SimPlant<const N: usize> {
    kin: Box<dyn Kinematics<N>>,
    q: SVector<f64, N>,
    sensor: SensorFrame,
    noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
    /// Ring of the last `delay + 1` noise-free sensor-frame tips; `head` is the newest.
    history: Vec<Vector3<f64>>,
    head: usize,
    clamps: u64,
}

impl<const N: usize> SimPlant<N> {
    /// A plant at joint positions `q0` (clamped into the limits).
    pub fn new(
        kin: Box<dyn Kinematics<N>>,
        q0: SVector<f64, N>,
        options: &PlantOptions,
    ) -> Result<Self, PlantOptionError> {
        options.validate()?;
        let limits = kin.limits();
        let q = SVector::<f64, N>::from_fn(|i, _| limits[i].clamp(q0[i]));
        let sensor = SensorFrame::new(options.sensor_yaw_deg, options.sensor_offset);
        let tip = sensor.to_sensor(&kin.forward(&q));
        let noise = (options.noise_m > 0.0)
            .then(|| Normal::new(0.0, options.noise_m).expect("validated noise"));
        Ok(SimPlant {
            kin,
            q,
            sensor,
            noise,
            rng: ChaCha8Rng::seed_from_u64(options.seed),
            history: vec![tip; options.delay_steps + 1],
            head: 0,
            clamps: 0,
        })
    }

    /// Applies joint rates `omega` for `dt` seconds. Non-finite rates are treated as zero
    /// (a plant never integrates NaN).
    pub fn apply(&mut self, omega: &SVector<f64, N>, dt: f64) -> Applied<N> {
        let limits = self.kin.limits();
        let mut executed = SVector::<f64, N>::zeros();
        let mut clamped = 0;
        for i in 0..N {
            let w = if omega[i].is_finite() { omega[i] } else { 0.0 };
            let target = self.q[i] + w * dt;
            let next = limits[i].clamp(target);
            if next != target {
                clamped += 1;
            }
            executed[i] = if dt > 0.0 {
                (next - self.q[i]) / dt
            } else {
                0.0
            };
            self.q[i] = next;
        }
        self.clamps += u64::from(clamped);
        let tip = self.sensor.to_sensor(&self.kin.forward(&self.q));
        self.head = (self.head + 1) % self.history.len();
        self.history[self.head] = tip;
        Applied {
            executed,
            clamped_joints: clamped,
        }
    }

    /// The tip as the sensor reports it now: delayed and noisy, in the sensor frame.
    pub fn measure(&mut self) -> Vector3<f64> {
        let oldest = (self.head + 1) % self.history.len();
        let mut tip = self.history[oldest];
        if let Some(noise) = &self.noise {
            for k in 0..3 {
                tip[k] += noise.sample(&mut self.rng);
            }
        }
        tip
    }

    /// The true tip now, in the sensor frame (no noise, no delay).
    pub fn true_tip(&self) -> Vector3<f64> {
        self.history[self.head]
    }

    /// The true Jacobian now, in the sensor frame: what an estimator should find.
    pub fn true_jacobian(&self) -> SMatrix<f64, 3, N> {
        self.sensor.jacobian_to_sensor(&self.kin.jacobian(&self.q))
    }

    /// Joint positions now.
    pub fn q(&self) -> &SVector<f64, N> {
        &self.q
    }

    /// Joint-steps stopped by a limit so far.
    pub fn clamps(&self) -> u64 {
        self.clamps
    }

    /// The measurement frame.
    pub fn sensor(&self) -> &SensorFrame {
        &self.sensor
    }

    /// The plant's kinematics.
    pub fn kinematics(&self) -> &dyn Kinematics<N> {
        self.kin.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{YoubotQ, YOUBOT_DOF};

    fn plant(options: PlantOptions) -> SimPlant<YOUBOT_DOF> {
        SimPlant::new(Box::new(options.model.build()), YoubotQ::zeros(), &options).unwrap()
    }

    #[test]
    fn integrates_rates_and_reports_executed_ones() {
        let mut p = plant(PlantOptions::default());
        let mut w = YoubotQ::zeros();
        w[0] = 1.0;
        w[4] = 100.0; // drives q2 into its upper limit at once
        let a = p.apply(&w, 0.1);
        assert_eq!(a.clamped_joints, 1);
        assert!((a.executed[0] - 1.0).abs() < 1e-12);
        assert!((a.executed[4] - std::f64::consts::FRAC_PI_2 / 0.1).abs() < 1e-9);
        assert!((p.q()[4] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(p.clamps(), 1);
    }

    #[test]
    fn non_finite_rates_are_not_integrated() {
        let mut p = plant(PlantOptions::default());
        let mut w = YoubotQ::zeros();
        w[1] = f64::NAN;
        w[2] = f64::INFINITY;
        let a = p.apply(&w, 0.001);
        assert_eq!(a.executed, YoubotQ::zeros());
        assert_eq!(*p.q(), YoubotQ::zeros());
    }

    #[test]
    fn sensor_frame_rotates_and_shifts() {
        let p = plant(PlantOptions {
            sensor_yaw_deg: 90.0,
            sensor_offset: [1.0, 2.0, 3.0],
            ..PlantOptions::default()
        });
        let tip = p.true_tip();
        assert!(
            (tip - Vector3::new(1.0, 2.143, 3.648)).norm() < 1e-12,
            "{tip}"
        );
        let back = p.sensor().to_world(&tip);
        assert!((back - Vector3::new(0.143, 0.0, 0.648)).norm() < 1e-12);
        // The sensor-frame Jacobian maps base-x motion onto sensor +y.
        let j = p.true_jacobian();
        assert!((j.column(0) - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn delay_and_noise_are_applied_to_measurements_only() {
        let mut p = plant(PlantOptions {
            delay_steps: 2,
            noise_m: 1e-3,
            seed: 5,
            ..PlantOptions::default()
        });
        let mut w = YoubotQ::zeros();
        w[0] = 1.0;
        let start = p.true_tip();
        p.apply(&w, 0.01);
        p.apply(&w, 0.01);
        // Two steps in, the measurement still shows the start (plus noise).
        assert!((p.measure() - start).norm() < 1e-2);
        assert!((p.true_tip().x - start.x - 0.02).abs() < 1e-12);
        p.apply(&w, 0.01);
        assert!((p.measure().x - start.x - 0.01).abs() < 1e-2);
    }

    #[test]
    fn same_seed_same_noise() {
        let opts = PlantOptions {
            noise_m: 1e-3,
            seed: 42,
            ..PlantOptions::default()
        };
        let mut a = plant(opts.clone());
        let mut b = plant(opts);
        for _ in 0..10 {
            assert_eq!(a.measure(), b.measure());
        }
    }

    #[test]
    fn bad_options_are_refused() {
        for bad in [
            PlantOptions {
                noise_m: -1.0,
                ..PlantOptions::default()
            },
            PlantOptions {
                noise_m: f64::NAN,
                ..PlantOptions::default()
            },
            PlantOptions {
                sensor_yaw_deg: f64::INFINITY,
                ..PlantOptions::default()
            },
            PlantOptions {
                sensor_offset: [0.0, f64::NAN, 0.0],
                ..PlantOptions::default()
            },
            PlantOptions {
                delay_steps: MAX_DELAY_STEPS + 1,
                ..PlantOptions::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
            let err =
                SimPlant::<YOUBOT_DOF>::new(Box::new(bad.model.build()), YoubotQ::zeros(), &bad)
                    .err();
            assert!(err.is_some());
        }
    }
}
