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

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3};
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, StandardUniform};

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
/// The plant is stepped at most this often (the daemon's fastest rate); sizes the frame queue
/// when a frame is captured at every step.
const MAX_STEP_HZ: f64 = 10_000.0;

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

    /// Frames that can be on their way at once (sizes the preallocated queue).
    fn in_flight(&self) -> usize {
        let rate = if self.sensor_rate_hz > 0.0 {
            self.sensor_rate_hz.min(MAX_STEP_HZ)
        } else {
            MAX_STEP_HZ
        };
        let late = self.sensor_latency_s + self.sensor_jitter_s;
        self.delay_steps + 2 + (late * rate).ceil() as usize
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

    /// A world-frame orientation as the sensor sees it: `Rz(yaw) · R`.
    pub fn orientation_to_sensor(&self, r: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.rotation)) * r
    }

    /// A world-frame Jacobian as seen by the sensor.
    pub fn jacobian_to_sensor<const N: usize>(&self, j: &SMatrix<f64, 3, N>) -> SMatrix<f64, 3, N> {
        self.rotation * j
    }
}

/// One tip measurement, as the sensor delivers it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Measured tip, in the sensor frame.
    pub tip: Vector3<f64>,
    /// Measured tip orientation, in the sensor frame; None when the model knows positions only.
    pub orientation: Option<UnitQuaternion<f64>>,
    /// Plant time the tip was captured at, seconds.
    pub time: f64,
    /// Frame number, from 1; a gap means frames were lost. 0: no frame delivered yet.
    pub seq: u64,
}

impl Frame {
    /// Before the first delivery.
    pub const NONE: Frame = Frame {
        tip: Vector3::new(0.0, 0.0, 0.0),
        orientation: None,
        time: 0.0,
        seq: 0,
    };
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

/// What the sensor did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SensorCounts {
    /// Frames captured.
    pub captured: u64,
    /// Frames lost (dropouts, and frames pushed out of a full queue).
    pub dropped: u64,
    /// Frames sent off by [`OUTLIER_M`] or more.
    pub outliers: u64,
    /// Frames delivered.
    pub delivered: u64,
}

#[derive(Debug, Clone, Copy)]
struct InFlight {
    frame: Frame,
    /// Plant time it becomes available.
    available: f64,
    /// Steps it must still wait (`--delay-steps`).
    steps_left: usize,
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
    sensor: SensorFrame,
    noise: Option<Normal<f64>>,
    orientation_noise: Option<Normal<f64>>,
    encoder_noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
    options: PlantOptions,
    time: f64,
    next_capture: f64,
    /// Preallocated ring of frames on their way, oldest at `head`.
    flight: Vec<InFlight>,
    head: usize,
    len: usize,
    frame_seq: u64,
    last_available: f64,
    delivered: Frame,
    counts: SensorCounts,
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
        let sensor = SensorFrame::new(options.sensor_yaw_deg, options.sensor_offset);
        let normal = |sigma: f64| (sigma > 0.0).then(|| Normal::new(0.0, sigma).expect("valid"));
        let empty = InFlight {
            frame: Frame::NONE,
            available: 0.0,
            steps_left: 0,
        };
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
            sensor,
            noise: normal(options.noise_m),
            orientation_noise: normal(options.noise_rad),
            encoder_noise: normal(options.encoder_noise_rad),
            rng: ChaCha8Rng::seed_from_u64(options.seed),
            options: options.clone(),
            time: 0.0,
            next_capture: 0.0,
            flight: vec![empty; options.in_flight()],
            head: 0,
            len: 0,
            frame_seq: 0,
            last_available: 0.0,
            delivered: Frame::NONE,
            counts: SensorCounts::default(),
            clamps: 0,
            limited: 0,
        };
        plant.read_encoders();
        plant.capture();
        plant.deliver();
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
        for f in self.flight_iter_mut() {
            f.steps_left = f.steps_left.saturating_sub(1);
        }
        self.capture();
        self.deliver();
        Applied {
            executed,
            clamped_joints: clamped,
            limited_joints: limited,
        }
    }

    /// A uniform number in [0, 1).
    fn uniform(&mut self) -> f64 {
        StandardUniform.sample(&mut self.rng)
    }

    fn read_encoders(&mut self) {
        self.encoders = self.q;
        if let Some(n) = &self.encoder_noise {
            for i in 0..N {
                self.encoders[i] += n.sample(&mut self.rng);
            }
        }
    }

    fn flight_iter_mut(&mut self) -> impl Iterator<Item = &mut InFlight> {
        let cap = self.flight.len();
        let (head, len) = (self.head, self.len);
        let (a, b) = self.flight.split_at_mut(head);
        b.iter_mut().chain(a.iter_mut()).take(len.min(cap))
    }

    /// Captures a frame if one is due now.
    fn capture(&mut self) {
        let rate = self.options.sensor_rate_hz;
        if rate > 0.0 {
            // A little slack for the sum of many float steps landing just short of a period.
            if self.time + 1e-9 < self.next_capture {
                return;
            }
            let period = 1.0 / rate;
            while self.next_capture <= self.time + 1e-9 {
                self.next_capture += period;
            }
        }
        self.frame_seq += 1;
        self.counts.captured += 1;
        if self.options.dropout_prob > 0.0 && self.uniform() < self.options.dropout_prob {
            self.counts.dropped += 1;
            return;
        }
        let mut tip = self.true_tip();
        if let Some(noise) = &self.noise {
            for k in 0..3 {
                tip[k] += noise.sample(&mut self.rng);
            }
        }
        let mut orientation = self.true_orientation();
        if let (Some(r), Some(noise)) = (&mut orientation, &self.orientation_noise) {
            let v = Vector3::from_fn(|_, _| noise.sample(&mut self.rng));
            *r = UnitQuaternion::from_scaled_axis(v) * *r;
        }
        if self.options.outlier_prob > 0.0 && self.uniform() < self.options.outlier_prob {
            // A uniformly random direction, 1..2 × OUTLIER_M long.
            let mut d = Vector3::zeros();
            while d.norm() < 1e-3 {
                d = Vector3::new(self.uniform(), self.uniform(), self.uniform()) * 2.0
                    - Vector3::repeat(1.0);
                if d.norm() > 1.0 {
                    d = Vector3::zeros();
                }
            }
            let len = OUTLIER_M * (1.0 + self.uniform());
            tip += d.normalize() * len;
            self.counts.outliers += 1;
        }
        let late = self.options.sensor_latency_s + self.options.sensor_jitter_s * self.uniform();
        // In order: a frame never overtakes the one before it.
        let available = (self.time + late).max(self.last_available);
        self.last_available = available;
        if self.len == self.flight.len() {
            // Full (only beyond the step rate the queue was sized for): the oldest is lost.
            self.head = (self.head + 1) % self.flight.len();
            self.len -= 1;
            self.counts.dropped += 1;
        }
        let slot = (self.head + self.len) % self.flight.len();
        self.flight[slot] = InFlight {
            frame: Frame {
                tip,
                orientation,
                time: self.time + self.options.stamp_late_s,
                seq: self.frame_seq,
            },
            available,
            steps_left: self.options.delay_steps,
        };
        self.len += 1;
    }

    /// Delivers every frame whose time has come.
    fn deliver(&mut self) {
        while self.len > 0 {
            let f = self.flight[self.head];
            if f.available > self.time + 1e-12 || f.steps_left > 0 {
                break;
            }
            self.delivered = f.frame;
            self.counts.delivered += 1;
            self.head = (self.head + 1) % self.flight.len();
            self.len -= 1;
        }
    }

    /// The newest frame the sensor has delivered ([`Frame::NONE`] before the first).
    pub fn frame(&self) -> Frame {
        self.delivered
    }

    /// The tip as the sensor last reported it (the newest frame's tip).
    pub fn measure(&self) -> Vector3<f64> {
        self.delivered.tip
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
        self.sensor.to_sensor(&self.tip)
    }

    /// The tip's true orientation now, in the sensor frame (None: the model knows positions
    /// only).
    pub fn true_orientation(&self) -> Option<UnitQuaternion<f64>> {
        let r = self.kin.orientation(&self.q)?;
        Some(self.sensor.orientation_to_sensor(&r))
    }

    /// The true Jacobian now, in the sensor frame: what an estimator should find.
    pub fn true_jacobian(&self) -> SMatrix<f64, 3, N> {
        let j = self.jacobian.unwrap_or_else(|| self.kin.jacobian(&self.q));
        self.sensor.jacobian_to_sensor(&j)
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
        self.counts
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
mod tests;
