//! An online estimate of how much later than stamped the sensor's frames were really captured:
//! the error of its time stamps, which the daemon cannot see directly (a camera that stamps on
//! arrival instead of at capture is the usual case).
//!
//! How: a bank of anchored Kalman filters (`kf`, the same as the loop's), one per candidate
//! delay `τ` (−20..50 ms in 5 ms steps), all fed the same frames, filter `k` pairing each frame
//! stamped `t` with the joints at `t − τ_k`. Each learns its own Jacobian; the one whose delay
//! is right explains the frames best, and each keeps the running mean of its squared innovation
//! `‖z − (p + Ĵ Δq)‖²` (not the NIS: each filter also learns its own noise level, and a
//! misaligned one would call its misfit noise). The smallest score marks the delay, refined
//! between grid points by a parabola through it and its neighbours.
//!
//! Why a bank and not one filter scored at shifted joints: a single filter fed misaligned
//! samples learns a Jacobian that fits them, so the residuals of that Jacobian are smallest at
//! the misalignment it learned with, i.e. at zero (measured: frames stamped 30 ms late were
//! reported 2 ms late). A delay is observable only where the joints' speed changes (the start-up
//! excitation, a path's turns): along a smooth motion a shifted interval differs from the true
//! one by a scale a Jacobian absorbs, so the scores average over a long window.
//!
//! The estimate is reported, not applied: a stamp error is a sensor's property, to be corrected
//! once with `--stamp-latency-ms`. Pure and allocation-free after construction; 15 filter updates
//! per frame taken, at most 100 frames a second (~15 µs each at 8 joints).

use nalgebra::{SMatrix, SVector, Vector3};

use crate::estimator::{Anchored, AnchoredConfig, AnchoredVariant};
use crate::history::History;

/// Number of candidate delays.
pub const CANDIDATES: usize = 15;
/// Spacing of the candidates, s.
pub const STEP_S: f64 = 0.005;
/// The smallest candidate, s.
pub const FIRST_S: f64 = -0.020;
/// Frames each score averages over (a plain mean up to here, then an exponential window).
pub const WINDOW: f64 = 5000.0;
/// Frames with motion needed before an estimate is reported.
pub const MIN_FRAMES: u64 = 50;
/// Joint motion between frames below which a frame says nothing about the delay, rad.
pub const MIN_MOTION: f64 = 1e-4;
/// Relative spread of the scores below which the delay is not observable (yet).
pub const MIN_CONTRAST: f64 = 0.05;
/// The bank's Jacobian process noise, relative to the loop filter's.
pub const Q_MOTION_FACTOR: f64 = 0.1;
/// Frames closer than this to the last one fed are skipped, s: a delay needs no more than
/// 100 frames a second, and the bank then costs ~15 µs per 10 ms whatever the camera's rate.
pub const MIN_INTERVAL_S: f64 = 0.01;
/// Frames waiting until the history covers their negative candidates.
const PENDING: usize = 64;

/// Candidate `k`'s delay, s.
fn delay(k: usize) -> f64 {
    FIRST_S + k as f64 * STEP_S
}

/// The bank of candidate delays.
#[derive(Debug, Clone)]
pub struct LatencyEstimator<const N: usize> {
    filters: [Anchored<3, N>; CANDIDATES],
    score: [f64; CANDIDATES],
    /// Frames not yet fed, oldest first (a ring).
    frames: [(f64, Vector3<f64>); PENDING],
    head: usize,
    len: usize,
    /// The joints at the last frame fed (to see whether they moved).
    last_q: Option<SVector<f64, N>>,
    /// The stamp of the last frame taken.
    last_t: f64,
    counted: u64,
    /// What the scores say, worked out each time they change (status reads it every step).
    estimate: Option<f64>,
}

impl<const N: usize> LatencyEstimator<N> {
    /// A bank starting from the Jacobian `j0`.
    pub fn new(j0: SMatrix<f64, 3, N>) -> Self {
        // A slower random walk than the loop's filter: a Jacobian that may change quickly
        // also absorbs a misalignment, and the candidates then all explain the frames alike.
        let cfg = AnchoredConfig {
            gate: 0.0,
            q_motion: AnchoredConfig::default().q_motion * Q_MOTION_FACTOR,
            ..AnchoredConfig::default()
        };
        LatencyEstimator {
            filters: std::array::from_fn(|_| Anchored::new(AnchoredVariant::Kf, cfg, j0)),
            score: [0.0; CANDIDATES],
            frames: [(0.0, Vector3::zeros()); PENDING],
            head: 0,
            len: 0,
            last_q: None,
            last_t: f64::NEG_INFINITY,
            counted: 0,
            estimate: None,
        }
    }

    /// Starts over from `j0` (a new run, a new plant).
    pub fn restart(&mut self, j0: SMatrix<f64, 3, N>) {
        *self = LatencyEstimator::new(j0);
    }

    /// A frame: tip `z` stamped (and already corrected by any known latency) at `t`. It is fed
    /// to the bank once the history reaches past its negative candidates (20 ms later).
    pub fn observe(&mut self, t: f64, z: &Vector3<f64>, history: &History<N>) {
        if !(t.is_finite() && z.as_slice().iter().all(|v| v.is_finite()))
            || t - self.last_t < MIN_INTERVAL_S
        {
            return;
        }
        self.last_t = t;
        if self.len == PENDING {
            self.pop();
        }
        self.frames[(self.head + self.len) % PENDING] = (t, *z);
        self.len += 1;
        let newest = history.newest().map_or(f64::NEG_INFINITY, |(tn, _)| *tn);
        while self.len > 0 {
            let (t, z) = self.frames[self.head];
            if t - FIRST_S > newest {
                break;
            }
            self.feed(t, &z, history);
            self.pop();
        }
    }

    fn pop(&mut self) {
        self.head = (self.head + 1) % PENDING;
        self.len -= 1;
    }

    fn feed(&mut self, t: f64, z: &Vector3<f64>, history: &History<N>) {
        let mut qs = [SVector::<f64, N>::zeros(); CANDIDATES];
        for (k, q) in qs.iter_mut().enumerate() {
            match history.at_time(t - delay(k)) {
                Some(v) => *q = v,
                None => return,
            }
        }
        let mid = qs[CANDIDATES / 2];
        let moved = self
            .last_q
            .is_none_or(|last| (mid - last).norm() >= MIN_MOTION);
        if !moved {
            // A frame of a robot at rest says nothing about a delay, and the filters learn
            // nothing from it that the next frame with motion will not tell them: it is not
            // fed (which makes the bank cost nothing while the robot holds still).
            return;
        }
        let first = self.last_q.is_none();
        self.last_q = Some(mid);
        let mut fresh = [0.0; CANDIDATES];
        for ((f, q), s) in self.filters.iter_mut().zip(&qs).zip(fresh.iter_mut()) {
            f.update(z, q);
            *s = f.diagnostics().innovation.norm_squared();
        }
        if first || !fresh.as_slice().iter().all(|v| v.is_finite()) {
            return;
        }
        self.counted += 1;
        let w = (self.counted as f64).min(WINDOW);
        for (s, f) in self.score.iter_mut().zip(fresh) {
            *s += (f - *s) / w;
        }
        self.estimate = self.work_out();
    }

    /// The estimated stamp error, s (positive: captured earlier than stamped), once enough
    /// frames with motion were seen and the candidates differ enough to tell.
    pub fn estimate_s(&self) -> Option<f64> {
        self.estimate
    }

    fn work_out(&self) -> Option<f64> {
        if self.counted < MIN_FRAMES {
            return None;
        }
        let (k, &best) = self
            .score
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))?;
        let worst = self.score.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        // Scores are finite (checked as they are added), so this also refuses a NaN.
        if worst <= best * (1.0 + MIN_CONTRAST) {
            return None;
        }
        let mut t = delay(k);
        if k > 0 && k + 1 < CANDIDATES {
            let (l, m, r) = (self.score[k - 1], self.score[k], self.score[k + 1]);
            let curv = l - 2.0 * m + r;
            if curv > 0.0 {
                t += 0.5 * (l - r) / curv * STEP_S;
            }
        }
        Some(t)
    }

    /// Forgets the frames not yet fed and the filters' last samples (after a gap); the scores
    /// and the filters' Jacobians stay.
    pub fn forget(&mut self) {
        self.len = 0;
        self.last_q = None;
        self.last_t = f64::NEG_INFINITY;
        for f in &mut self.filters {
            f.forget();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2-joint arm moving as an excitation does (a few hertz on top of a slow motion), its
    /// tip `J q` seen by a camera at 100 Hz whose frames were captured `true_delay` before their
    /// stamps.
    fn run(true_delay: f64, noise: f64) -> Option<f64> {
        let j = SMatrix::<f64, 3, 2>::new(0.5, 0.1, -0.2, 0.4, 0.3, 0.3);
        let tau = std::f64::consts::TAU;
        let q = |t: f64| {
            SVector::<f64, 2>::new(
                0.05 * (tau * 3.0 * t).sin() + 0.3 * (1.3 * t).sin(),
                0.04 * (tau * 7.0 * t + 1.0).sin() + 0.2 * (0.9 * t).cos(),
            )
        };
        let mut h = History::<2>::new();
        let mut est = LatencyEstimator::new(SMatrix::zeros());
        let mut seed = 7u64;
        let mut gauss = move || {
            // Sum of 12 uniforms, minus 6: close enough to a unit Gaussian for a test.
            let mut s = 0.0;
            for _ in 0..12 {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                s += (seed >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        };
        for k in 0..5000 {
            let t = k as f64 * 1e-3;
            h.push(t, q(t));
            if k % 10 == 0 && t > 0.1 {
                let noisy = Vector3::new(gauss(), gauss(), gauss()) * noise;
                let z = j * q(t - true_delay) + noisy;
                est.observe(t, &z, &h);
            }
        }
        est.estimate_s()
    }

    #[test]
    fn finds_the_stamp_error_to_a_few_milliseconds() {
        for d in [0.0, 0.012, 0.030, -0.015] {
            let e = run(d, 1e-4).expect("an estimate");
            assert!((e - d).abs() < 3e-3, "true {d}: estimated {e}");
        }
    }

    #[test]
    fn no_estimate_without_motion() {
        let mut h = History::<2>::new();
        let mut est = LatencyEstimator::new(SMatrix::identity());
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            h.push(t, SVector::zeros());
            est.observe(t, &Vector3::zeros(), &h);
        }
        assert_eq!(
            est.estimate_s(),
            None,
            "a still robot says nothing about delays"
        );
    }
}
