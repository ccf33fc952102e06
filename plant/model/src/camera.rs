//! The tip sensor on its own: a camera or a motion-capture system that sees the true tip the
//! way real ones do (its own frame, a frame rate, latency and jitter, noise, outliers, dropped
//! frames, stamps that may be late). The simulated plant ([`crate::SimPlant`]) sees its tip
//! through one, and so can a plant whose tip comes from a real robot's state (the FR3
//! adapter's `--tip-source camera`): the estimators then see only what such a sensor gives.
//!
//! Pure: time comes in as arguments, randomness from the caller's seeded generator (one
//! generator serves the drives' encoders and the sensor in the simulator, so a seed gives one
//! run), no clock reads.

use nalgebra::{Matrix3, Rotation3, SMatrix, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, StandardUniform};

use crate::sim::{PlantOptionError, PlantOptions, OUTLIER_M};

/// The plant is stepped at most this often (the daemon's fastest rate); sizes the frame queue
/// when a frame is captured at every step.
const MAX_STEP_HZ: f64 = 10_000.0;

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

/// What the sensor did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SensorCounts {
    /// Frames captured.
    pub captured: u64,
    /// Frames lost (dropouts, and frames pushed out of a full queue).
    pub dropped: u64,
    /// Frames sent off by [`OUTLIER_M`](crate::sim::OUTLIER_M) or more.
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

/// A tip sensor: captures the true tip when a frame is due, and delivers each frame after its
/// latency, jitter and delay, in order; see the module documentation.
pub struct Camera {
    sensor: SensorFrame,
    noise: Option<Normal<f64>>,
    orientation_noise: Option<Normal<f64>>,
    options: PlantOptions,
    next_capture: f64,
    /// Preallocated ring of frames on their way, oldest at `head`.
    flight: Vec<InFlight>,
    head: usize,
    len: usize,
    frame_seq: u64,
    last_available: f64,
    delivered: Frame,
    counts: SensorCounts,
}

impl Camera {
    /// A sensor with the sensor options of `options` (the frame, noise, rate, latency, jitter,
    /// stamps, outliers, dropouts, delay; the drives' options are not its business), its first
    /// frame due at time 0.
    pub fn new(options: &PlantOptions) -> Result<Camera, PlantOptionError> {
        options.validate()?;
        let normal = |sigma: f64| (sigma > 0.0).then(|| Normal::new(0.0, sigma).expect("valid"));
        let empty = InFlight {
            frame: Frame::NONE,
            available: 0.0,
            steps_left: 0,
        };
        Ok(Camera {
            sensor: SensorFrame::new(options.sensor_yaw_deg, options.sensor_offset),
            noise: normal(options.noise_m),
            orientation_noise: normal(options.noise_rad),
            options: options.clone(),
            next_capture: 0.0,
            flight: vec![empty; in_flight(options)],
            head: 0,
            len: 0,
            frame_seq: 0,
            last_available: 0.0,
            delivered: Frame::NONE,
            counts: SensorCounts::default(),
        })
    }

    /// One step of the sensor at time `time`, seconds: frames on their way wait one step less,
    /// a frame of the true tip (`tip()`, world frame, with its orientation when known) is
    /// captured if one is due, and every frame whose time has come is delivered. `tip` is
    /// called only for a frame.
    pub fn step(
        &mut self,
        rng: &mut ChaCha8Rng,
        time: f64,
        tip: impl FnOnce() -> (Vector3<f64>, Option<UnitQuaternion<f64>>),
    ) {
        for f in self.flight_iter_mut() {
            f.steps_left = f.steps_left.saturating_sub(1);
        }
        self.start(rng, time, tip);
    }

    /// [`Camera::step`] without the wait of one step: the sensor's first look.
    pub fn start(
        &mut self,
        rng: &mut ChaCha8Rng,
        time: f64,
        tip: impl FnOnce() -> (Vector3<f64>, Option<UnitQuaternion<f64>>),
    ) {
        if self.due(time) {
            self.capture(rng, time, tip);
        }
        self.deliver(time);
    }

    /// Whether a frame is due at `time` (and if so, the next one is scheduled).
    fn due(&mut self, time: f64) -> bool {
        let rate = self.options.sensor_rate_hz;
        if rate > 0.0 {
            // A little slack for the sum of many float steps landing just short of a period.
            if time + 1e-9 < self.next_capture {
                return false;
            }
            let period = 1.0 / rate;
            while self.next_capture <= time + 1e-9 {
                self.next_capture += period;
            }
        }
        true
    }

    fn flight_iter_mut(&mut self) -> impl Iterator<Item = &mut InFlight> {
        let cap = self.flight.len();
        let (head, len) = (self.head, self.len);
        let (a, b) = self.flight.split_at_mut(head);
        b.iter_mut().chain(a.iter_mut()).take(len.min(cap))
    }

    /// Captures a frame of the true tip now.
    fn capture(
        &mut self,
        rng: &mut ChaCha8Rng,
        time: f64,
        tip: impl FnOnce() -> (Vector3<f64>, Option<UnitQuaternion<f64>>),
    ) {
        let uniform = |rng: &mut ChaCha8Rng| -> f64 { StandardUniform.sample(rng) };
        self.frame_seq += 1;
        self.counts.captured += 1;
        if self.options.dropout_prob > 0.0 && uniform(rng) < self.options.dropout_prob {
            self.counts.dropped += 1;
            return;
        }
        let (world_tip, world_orientation) = tip();
        let mut tip = self.sensor.to_sensor(&world_tip);
        if let Some(noise) = &self.noise {
            for k in 0..3 {
                tip[k] += noise.sample(rng);
            }
        }
        let mut orientation = world_orientation.map(|r| self.sensor.orientation_to_sensor(&r));
        if let (Some(r), Some(noise)) = (&mut orientation, &self.orientation_noise) {
            let v = Vector3::from_fn(|_, _| noise.sample(rng));
            *r = UnitQuaternion::from_scaled_axis(v) * *r;
        }
        if self.options.outlier_prob > 0.0 && uniform(rng) < self.options.outlier_prob {
            // A uniformly random direction, 1..2 × OUTLIER_M long.
            let mut d = Vector3::zeros();
            while d.norm() < 1e-3 {
                d = Vector3::new(uniform(rng), uniform(rng), uniform(rng)) * 2.0
                    - Vector3::repeat(1.0);
                if d.norm() > 1.0 {
                    d = Vector3::zeros();
                }
            }
            let len = OUTLIER_M * (1.0 + uniform(rng));
            tip += d.normalize() * len;
            self.counts.outliers += 1;
        }
        let late = self.options.sensor_latency_s + self.options.sensor_jitter_s * uniform(rng);
        // In order: a frame never overtakes the one before it.
        let available = (time + late).max(self.last_available);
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
                time: time + self.options.stamp_late_s,
                seq: self.frame_seq,
            },
            available,
            steps_left: self.options.delay_steps,
        };
        self.len += 1;
    }

    /// Delivers every frame whose time has come.
    fn deliver(&mut self, time: f64) {
        while self.len > 0 {
            let f = self.flight[self.head];
            if f.available > time + 1e-12 || f.steps_left > 0 {
                break;
            }
            self.delivered = f.frame;
            self.counts.delivered += 1;
            self.head = (self.head + 1) % self.flight.len();
            self.len -= 1;
        }
    }

    /// The newest frame delivered ([`Frame::NONE`] before the first).
    pub fn frame(&self) -> Frame {
        self.delivered
    }

    /// What the sensor did so far.
    pub fn counts(&self) -> SensorCounts {
        self.counts
    }

    /// The measurement frame.
    pub fn sensor(&self) -> &SensorFrame {
        &self.sensor
    }
}

/// Frames that can be on their way at once (sizes the preallocated queue).
fn in_flight(options: &PlantOptions) -> usize {
    let rate = if options.sensor_rate_hz > 0.0 {
        options.sensor_rate_hz.min(MAX_STEP_HZ)
    } else {
        MAX_STEP_HZ
    };
    let late = options.sensor_latency_s + options.sensor_jitter_s;
    options.delay_steps + 2 + (late * rate).ceil() as usize
}

/// A [`Camera`] with a seeded generator of its own: the sensor model for a tip that comes from
/// outside the simulator (a real robot's state), one seed giving one noise sequence.
pub struct SeededCamera {
    camera: Camera,
    rng: ChaCha8Rng,
    looked: bool,
}

impl SeededCamera {
    /// The sensor of `options` (its seed included), its first frame due at time 0.
    pub fn new(options: &PlantOptions) -> Result<SeededCamera, PlantOptionError> {
        Ok(SeededCamera {
            camera: Camera::new(options)?,
            rng: rand_chacha::rand_core::SeedableRng::seed_from_u64(options.seed),
            looked: false,
        })
    }

    /// [`Camera::start`] then, on each later call, [`Camera::step`]: the sensor at `time`,
    /// seconds (never less than the last), looking at the true tip `tip` (world frame).
    pub fn look(&mut self, time: f64, tip: Vector3<f64>, orientation: Option<UnitQuaternion<f64>>) {
        if self.looked {
            self.camera.step(&mut self.rng, time, || (tip, orientation));
        } else {
            self.looked = true;
            self.camera
                .start(&mut self.rng, time, || (tip, orientation));
        }
    }

    /// The newest frame delivered ([`Frame::NONE`] before the first).
    pub fn frame(&self) -> Frame {
        self.camera.frame()
    }

    /// What the sensor did so far.
    pub fn counts(&self) -> SensorCounts {
        self.camera.counts()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seeded_camera_sees_a_moving_tip_at_its_rate_late_and_turned() {
        // A tip moving along world x at 1 m/s, looked at 1000 times a second by a camera at
        // 100 Hz, 20 ms late, turned 90 degrees: each frame is the tip at its capture time,
        // in the turned frame, delivered 20 ms later, numbered without a gap.
        let options = PlantOptions {
            sensor_rate_hz: 100.0,
            sensor_latency_s: 0.02,
            sensor_yaw_deg: 90.0,
            ..PlantOptions::default()
        };
        let mut camera = SeededCamera::new(&options).unwrap();
        let mut last = Frame::NONE;
        for step in 0..=1000 {
            let t = step as f64 * 1e-3;
            camera.look(t, Vector3::new(t, 0.0, 0.5), None);
            let f = camera.frame();
            if f.seq == last.seq {
                continue;
            }
            assert_eq!(f.seq, last.seq + 1, "no frame lost");
            assert!(
                t - f.time >= 0.02 - 1e-9,
                "delivered {t} s, captured {} s",
                f.time
            );
            // Turned 90 degrees about z: world x is the sensor's y.
            assert!(
                (f.tip - Vector3::new(0.0, f.time, 0.5)).norm() < 1e-12,
                "{f:?}"
            );
            last = f;
        }
        let k = camera.counts();
        assert_eq!((k.captured, k.dropped, k.outliers), (101, 0, 0));
        // 20 ms late: the last two frames are still on their way.
        assert_eq!(k.delivered, 99);
        assert_eq!(last.seq, 99);
    }

    #[test]
    fn a_bad_option_is_refused() {
        let options = PlantOptions {
            sensor_latency_s: f64::NAN,
            ..PlantOptions::default()
        };
        assert!(matches!(
            SeededCamera::new(&options),
            Err(PlantOptionError::Latency(_))
        ));
    }
}
