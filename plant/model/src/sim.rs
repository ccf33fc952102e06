//! The simulated plant: a kinematic robot whose drives follow joint-rate commands the way real
//! ones do (lag, speed and acceleration limits, position stops), read by encoders with noise,
//! and whose tip is seen by an external sensor the way a camera or a motion-capture system sees
//! it (its own frame, a frame rate, latency and jitter, noise, outliers, dropped frames). A
//! model that knows the tip's orientation (a chain from a description) has it measured too, in
//! the same sensor frame, with its own noise.
//!
//! Pure: time comes in as the step length, randomness from a seeded generator, no clock reads.
//! The plant's clock starts at 0 and advances by each step; every frame carries the plant time
//! it was captured at. Used by the offline simulator and by `jservo-plant sim`.

use std::fmt;

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::camera::Camera;
pub use crate::camera::{Frame, SensorCounts, SensorFrame};
use crate::kinematics::{Kinematics, ModelKind};

/// Largest accepted measurement delay, in steps.
pub const MAX_DELAY_STEPS: usize = 1000;
/// Largest accepted sensor latency, seconds.
pub const MAX_LATENCY_S: f64 = 0.5;
/// Largest accepted sensor jitter, seconds.
pub const MAX_JITTER_S: f64 = 0.1;
/// Largest accepted actuator time constant, seconds.
pub const MAX_TAU_S: f64 = 1.0;
/// Sensor frame rates accepted (0 = a frame at every step), Hz.
pub const SENSOR_RATE_HZ: (f64, f64) = (1.0, 100_000.0);
/// An outlier is off by this much or more (and less than twice this), metres.
pub const OUTLIER_M: f64 = 0.05;

/// How the simulated robot and its sensor differ from ideal ones.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantOptions {
    /// The kinematics the simulated robot really has.
    pub model: ModelKind,
    /// Standard deviation of the tip measurement noise per axis, metres.
    pub noise_m: f64,
    /// Standard deviation of the orientation measurement's noise per axis (a random rotation
    /// vector per frame), rad.
    pub noise_rad: f64,
    /// Rotation of the measurement frame about world z, degrees.
    pub sensor_yaw_deg: f64,
    /// Origin offset of the measurement frame, metres (added after the rotation).
    pub sensor_offset: [f64; 3],
    /// Frames are delivered this many steps after they were captured (on top of the latency).
    pub delay_steps: usize,
    /// Frames per second (0: one frame at every step).
    pub sensor_rate_hz: f64,
    /// A frame is delivered this long after it was captured, seconds.
    pub sensor_latency_s: f64,
    /// On top of the latency, each delivery is late by up to this much (uniform), seconds;
    /// frames still arrive in order.
    pub sensor_jitter_s: f64,
    /// Each frame's time stamp is this much later than its capture, seconds (a sensor that
    /// stamps on arrival: the latency; 0: stamps are right).
    pub stamp_late_s: f64,
    /// Probability that a frame is off by [`OUTLIER_M`] or more.
    pub outlier_prob: f64,
    /// Probability that a frame is lost.
    pub dropout_prob: f64,
    /// Time constant of each joint's first-order response to its rate command, seconds (0:
    /// the drives follow at once, within their speed and acceleration limits).
    pub actuator_tau_s: f64,
    /// Standard deviation of the encoders' noise on every joint, rad (or m for the base).
    pub encoder_noise_rad: f64,
    /// Drives without speed or acceleration limits (the paper's idealised robot; position
    /// limits still apply).
    pub ideal_drives: bool,
    /// Seed of the noise generators.
    pub seed: u64,
}

impl Default for PlantOptions {
    fn default() -> Self {
        PlantOptions {
            model: ModelKind::DEFAULT,
            noise_m: 0.0,
            noise_rad: 0.0,
            sensor_yaw_deg: 0.0,
            sensor_offset: [0.0; 3],
            delay_steps: 0,
            sensor_rate_hz: 0.0,
            sensor_latency_s: 0.0,
            sensor_jitter_s: 0.0,
            stamp_late_s: 0.0,
            outlier_prob: 0.0,
            dropout_prob: 0.0,
            actuator_tau_s: 0.0,
            encoder_noise_rad: 0.0,
            ideal_drives: false,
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
    /// Frame rate outside [`SENSOR_RATE_HZ`] (and not 0).
    SensorRate(f64),
    /// Latency not in 0..=[`MAX_LATENCY_S`].
    Latency(f64),
    /// Jitter not in 0..=[`MAX_JITTER_S`].
    Jitter(f64),
    /// A probability not in 0..=1.
    Probability(&'static str, f64),
    /// Time constant not in 0..=[`MAX_TAU_S`].
    Tau(f64),
    /// Encoder noise must be finite and non-negative.
    EncoderNoise(f64),
    /// Orientation noise must be finite and non-negative.
    OrientationNoise(f64),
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
            PlantOptionError::SensorRate(v) => write!(
                f,
                "sensor rate must be 0 (every step) or {}..={} Hz, got {v}",
                SENSOR_RATE_HZ.0, SENSOR_RATE_HZ.1
            ),
            PlantOptionError::Latency(v) => write!(
                f,
                "sensor latency must be 0..={} ms, got {} ms",
                MAX_LATENCY_S * 1e3,
                v * 1e3
            ),
            PlantOptionError::Jitter(v) => write!(
                f,
                "sensor jitter must be 0..={} ms, got {} ms",
                MAX_JITTER_S * 1e3,
                v * 1e3
            ),
            PlantOptionError::Probability(what, v) => {
                write!(f, "{what} probability must be 0..=1, got {v}")
            }
            PlantOptionError::Tau(v) => write!(
                f,
                "actuator time constant must be 0..={} ms, got {} ms",
                MAX_TAU_S * 1e3,
                v * 1e3
            ),
            PlantOptionError::EncoderNoise(v) => {
                write!(f, "encoder noise must be a finite value >= 0, got {v}")
            }
            PlantOptionError::OrientationNoise(v) => write!(
                f,
                "orientation noise must be a finite value >= 0 rad, got {v}"
            ),
        }
    }
}

impl std::error::Error for PlantOptionError {}

fn in_range(v: f64, lo: f64, hi: f64) -> bool {
    v.is_finite() && v >= lo && v <= hi
}

impl PlantOptions {
    /// Checks every option; the simulator never starts with a value it cannot use.
    pub fn validate(&self) -> Result<(), PlantOptionError> {
        if !in_range(self.noise_m, 0.0, f64::MAX) {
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
        let r = self.sensor_rate_hz;
        if !(r == 0.0 || in_range(r, SENSOR_RATE_HZ.0, SENSOR_RATE_HZ.1)) {
            return Err(PlantOptionError::SensorRate(r));
        }
        if !in_range(self.sensor_latency_s, 0.0, MAX_LATENCY_S) {
            return Err(PlantOptionError::Latency(self.sensor_latency_s));
        }
        if !in_range(self.sensor_jitter_s, 0.0, MAX_JITTER_S) {
            return Err(PlantOptionError::Jitter(self.sensor_jitter_s));
        }
        if !in_range(self.stamp_late_s, 0.0, MAX_LATENCY_S) {
            return Err(PlantOptionError::Latency(self.stamp_late_s));
        }
        for (what, p) in [
            ("outlier", self.outlier_prob),
            ("dropout", self.dropout_prob),
        ] {
            if !in_range(p, 0.0, 1.0) {
                return Err(PlantOptionError::Probability(what, p));
            }
        }
        if !in_range(self.actuator_tau_s, 0.0, MAX_TAU_S) {
            return Err(PlantOptionError::Tau(self.actuator_tau_s));
        }
        if !in_range(self.encoder_noise_rad, 0.0, f64::MAX) {
            return Err(PlantOptionError::EncoderNoise(self.encoder_noise_rad));
        }
        if !in_range(self.noise_rad, 0.0, f64::MAX) {
            return Err(PlantOptionError::OrientationNoise(self.noise_rad));
        }
        Ok(())
    }
}

/// What one step did to the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied<const N: usize> {
    /// The joint rates executed during the step, as the encoders saw them:
    /// `(encoders after − encoders before) / dt`.
    pub executed: SVector<f64, N>,
    /// Joints stopped by a position limit in this step.
    pub clamped_joints: u32,
    /// Joints whose command exceeded their speed or acceleration limit in this step.
    pub limited_joints: u32,
}

/// A kinematic robot with real drives and a real tip sensor; see the module documentation.
pub struct SimPlant<const N: usize> {
    kin: Box<dyn Kinematics<N>>,
    q: SVector<f64, N>,
    /// The tip at `q` in the robot's frame: worked out once each time `q` changes (the
    /// camera, the truth a simulation reports and its error all read it).
    tip: Vector3<f64>,
    /// The Jacobian at `q` in the robot's frame, worked out with `tip` (a model shares the
    /// work between the two) once a simulation asked to keep it ([`SimPlant::keep_jacobian`]);
    /// None: worked out when asked for (a plant process never asks).
    jacobian: Option<SMatrix<f64, 3, N>>,
    /// Joint speeds the drives run at.
    qd: SVector<f64, N>,
    /// The encoders' last reading.
    encoders: SVector<f64, N>,
    vel_limits: [f64; N],
    acc_limits: [f64; N],
    tau: f64,
    /// The tip sensor (it draws on `rng` too, so a seed gives one run).
    camera: Camera,
    encoder_noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
    time: f64,
    clamps: u64,
    limited: u64,
}

impl<const N: usize> SimPlant<N> {
    /// A plant at rest at joint positions `q0` (clamped into the limits), its clock at 0; the
    /// sensor captures its first frame now.
    pub fn new(
        kin: Box<dyn Kinematics<N>>,
        q0: SVector<f64, N>,
        options: &PlantOptions,
    ) -> Result<Self, PlantOptionError> {
        options.validate()?;
        let limits = kin.limits();
        let q = SVector::<f64, N>::from_fn(|i, _| limits[i].clamp(q0[i]));
        let camera = Camera::new(options)?;
        let normal = |sigma: f64| (sigma > 0.0).then(|| Normal::new(0.0, sigma).expect("valid"));
        let (vel_limits, acc_limits) = if options.ideal_drives {
            ([f64::INFINITY; N], [f64::INFINITY; N])
        } else {
            (kin.velocity_limits(), kin.acceleration_limits())
        };
        let tip = kin.forward(&q);
        let mut plant = SimPlant {
            vel_limits,
            acc_limits,
            kin,
            q,
            tip,
            jacobian: None,
            qd: SVector::zeros(),
            encoders: q,
            tau: options.actuator_tau_s,
            camera,
            encoder_noise: normal(options.encoder_noise_rad),
            rng: ChaCha8Rng::seed_from_u64(options.seed),
            time: 0.0,
            clamps: 0,
            limited: 0,
        };
        plant.read_encoders();
        plant.look(false);
        Ok(plant)
    }

    /// Runs the drives for `dt` seconds with rate command `omega` held, then lets the sensor
    /// capture and deliver what is due. Non-finite rates are treated as zero (a plant never
    /// integrates NaN).
    pub fn apply(&mut self, omega: &SVector<f64, N>, dt: f64) -> Applied<N> {
        let limits = self.kin.limits();
        let mut clamped = 0;
        let mut limited = 0;
        if dt > 0.0 {
            let follow = if self.tau > 0.0 {
                1.0 - (-dt / self.tau).exp()
            } else {
                1.0
            };
            for i in 0..N {
                let u = if omega[i].is_finite() { omega[i] } else { 0.0 };
                let want = self.qd[i] + (u - self.qd[i]) * follow;
                let dv = self.acc_limits[i] * dt;
                let v = want
                    .clamp(self.qd[i] - dv, self.qd[i] + dv)
                    .clamp(-self.vel_limits[i], self.vel_limits[i]);
                if v != want || u.abs() > self.vel_limits[i] {
                    limited += 1;
                }
                let target = self.q[i] + v * dt;
                let next = limits[i].clamp(target);
                if next != target {
                    clamped += 1;
                    self.qd[i] = 0.0; // at the stop
                } else {
                    self.qd[i] = v;
                }
                self.q[i] = next;
            }
            self.time += dt;
            if self.jacobian.is_some() {
                let (tip, jacobian) = self.kin.forward_and_jacobian(&self.q);
                (self.tip, self.jacobian) = (tip, Some(jacobian));
            } else {
                self.tip = self.kin.forward(&self.q);
            }
        }
        self.clamps += u64::from(clamped);
        self.limited += u64::from(limited);
        let before = self.encoders;
        self.read_encoders();
        let executed = if dt > 0.0 {
            (self.encoders - before) / dt
        } else {
            SVector::zeros()
        };
        self.look(true);
        Applied {
            executed,
            clamped_joints: clamped,
            limited_joints: limited,
        }
    }

    fn read_encoders(&mut self) {
        self.encoders = self.q;
        if let Some(n) = &self.encoder_noise {
            for i in 0..N {
                self.encoders[i] += n.sample(&mut self.rng);
            }
        }
    }

    /// The sensor's look at the tip now: after a step (`stepped`) the frames on their way
    /// are a step older.
    fn look(&mut self, stepped: bool) {
        let (kin, q, tip) = (&self.kin, &self.q, self.tip);
        let truth = || (tip, kin.orientation(q));
        if stepped {
            self.camera.step(&mut self.rng, self.time, truth);
        } else {
            self.camera.start(&mut self.rng, self.time, truth);
        }
    }

    /// The newest frame the sensor has delivered ([`Frame::NONE`] before the first).
    pub fn frame(&self) -> Frame {
        self.camera.frame()
    }

    /// The tip as the sensor last reported it (the newest frame's tip).
    pub fn measure(&self) -> Vector3<f64> {
        self.camera.frame().tip
    }

    /// The encoders' last reading.
    pub fn encoders(&self) -> &SVector<f64, N> {
        &self.encoders
    }

    /// The plant's clock, seconds since it was made.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The true tip now, in the sensor frame (no noise, no delay).
    pub fn true_tip(&self) -> Vector3<f64> {
        self.camera.sensor().to_sensor(&self.tip)
    }

    /// The tip's true orientation now, in the sensor frame (None: the model knows positions
    /// only).
    pub fn true_orientation(&self) -> Option<UnitQuaternion<f64>> {
        let r = self.kin.orientation(&self.q)?;
        Some(self.camera.sensor().orientation_to_sensor(&r))
    }

    /// The true Jacobian now, in the sensor frame: what an estimator should find.
    pub fn true_jacobian(&self) -> SMatrix<f64, 3, N> {
        let j = self.jacobian.unwrap_or_else(|| self.kin.jacobian(&self.q));
        self.camera.sensor().jacobian_to_sensor(&j)
    }

    /// Works the Jacobian out with the tip at every step from now on: for a simulation that
    /// reads [`SimPlant::true_jacobian`] every step (a model may share the work, as the
    /// youBot's trigonometry).
    pub fn keep_jacobian(&mut self) {
        self.jacobian = Some(self.kin.jacobian(&self.q));
    }

    /// True joint positions now.
    pub fn q(&self) -> &SVector<f64, N> {
        &self.q
    }

    /// True joint speeds now.
    pub fn qd(&self) -> &SVector<f64, N> {
        &self.qd
    }

    /// Stops the drives at once (they keep their positions).
    pub fn halt(&mut self) {
        self.qd = SVector::zeros();
    }

    /// Joint-steps stopped by a position limit so far.
    pub fn clamps(&self) -> u64 {
        self.clamps
    }

    /// Joint-steps whose command exceeded a speed or acceleration limit so far.
    pub fn limited(&self) -> u64 {
        self.limited
    }

    /// What the sensor did so far.
    pub fn sensor_counts(&self) -> SensorCounts {
        self.camera.counts()
    }

    /// The measurement frame.
    pub fn sensor(&self) -> &SensorFrame {
        self.camera.sensor()
    }

    /// The plant's kinematics.
    pub fn kinematics(&self) -> &dyn Kinematics<N> {
        self.kin.as_ref()
    }
}

#[cfg(test)]
mod tests;
