//! The loop's memory of where the joints were: a fixed-capacity ring of time-stamped joint
//! positions (the encoders' readings), so that a tip frame captured at time `t` can be paired
//! with the joint positions at the same `t` (linear interpolation between readings), whatever
//! the sensor's latency and frame rate. Allocated once; pushing and looking up never allocate.

use nalgebra::SVector;

/// Readings remembered: 8192 covers 0.8 s at the daemon's fastest rate (10 kHz), more than the
/// longest sensor latency accepted.
pub const CAPACITY: usize = 8192;

/// Time-stamped joint positions, oldest first.
#[derive(Debug, Clone)]
pub struct History<const N: usize> {
    buf: Vec<(f64, SVector<f64, N>)>,
    head: usize,
    len: usize,
}

impl<const N: usize> Default for History<N> {
    fn default() -> Self {
        History::new()
    }
}

impl<const N: usize> History<N> {
    /// An empty history, allocated now.
    pub fn new() -> History<N> {
        History {
            buf: vec![(0.0, SVector::zeros()); CAPACITY],
            head: 0,
            len: 0,
        }
    }

    fn at(&self, i: usize) -> &(f64, SVector<f64, N>) {
        &self.buf[(self.head + i) % CAPACITY]
    }

    /// Forgets everything (after a gap in the plant's answers).
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// The newest reading.
    pub fn newest(&self) -> Option<&(f64, SVector<f64, N>)> {
        (self.len > 0).then(|| self.at(self.len - 1))
    }

    /// Adds the reading `q` at time `t` (seconds). A reading not newer than the newest is
    /// ignored; when full, the oldest is forgotten.
    pub fn push(&mut self, t: f64, q: SVector<f64, N>) {
        if self.newest().is_some_and(|(last, _)| t <= *last) || !t.is_finite() {
            return;
        }
        if self.len == CAPACITY {
            self.head = (self.head + 1) % CAPACITY;
            self.len -= 1;
        }
        let slot = (self.head + self.len) % CAPACITY;
        self.buf[slot] = (t, q);
        self.len += 1;
    }

    /// The joint positions at time `t`: interpolated between the readings around it, the newest
    /// reading for a `t` after it. `None` for a `t` older than everything remembered.
    pub fn at_time(&self, t: f64) -> Option<SVector<f64, N>> {
        let (t_new, q_new) = self.newest()?;
        if t >= *t_new {
            return Some(*q_new);
        }
        if t < self.at(0).0 {
            return None;
        }
        // The first reading at or after t: binary search over the ring in time order.
        let (mut lo, mut hi) = (0, self.len - 1);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if self.at(mid).0 < t {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        let (t1, q1) = self.at(lo);
        if lo == 0 || *t1 == t {
            return Some(*q1);
        }
        let (t0, q0) = self.at(lo - 1);
        let w = (t - t0) / (t1 - t0);
        Some(q0 + (q1 - q0) * w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_readings_and_forgets_the_oldest() {
        let mut h = History::<2>::new();
        assert_eq!(h.at_time(0.0), None);
        h.push(1.0, SVector::from([0.0, 10.0]));
        h.push(2.0, SVector::from([1.0, 20.0]));
        h.push(2.0, SVector::from([9.0, 9.0])); // not newer: ignored
        assert_eq!(h.at_time(1.5), Some(SVector::from([0.5, 15.0])));
        assert_eq!(h.at_time(1.0), Some(SVector::from([0.0, 10.0])));
        assert_eq!(h.at_time(5.0), Some(SVector::from([1.0, 20.0])));
        assert_eq!(h.at_time(0.5), None);
        for k in 0..CAPACITY {
            h.push(3.0 + k as f64, SVector::from([k as f64, 0.0]));
        }
        assert_eq!(h.at_time(2.5), None, "forgotten");
        let q = h.at_time(3.25 + 100.0).unwrap();
        assert!((q[0] - 100.25).abs() < 1e-12);
        h.clear();
        assert_eq!(h.newest(), None);
    }
}
