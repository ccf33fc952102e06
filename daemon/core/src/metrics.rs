//! The figures every report uses, defined once: the tip error now, and the steady-state RMS
//! error over a stated window (from `settle_s` after the goal was set, to now). The daemon's
//! status and summary, `jservo demo` and `jservo sim --json` all report these, under the same
//! names (`error_m`, `steady_rms_error_m`, `settle_s`).

/// Steady-state error statistics of one goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalStats {
    settle_s: f64,
    sum_sq: f64,
    samples: u64,
}

impl GoalStats {
    /// Statistics that start `settle_s` seconds after the goal was set.
    pub fn new(settle_s: f64) -> GoalStats {
        GoalStats {
            settle_s,
            sum_sq: 0.0,
            samples: 0,
        }
    }

    /// Forgets everything (a new goal).
    pub fn reset(&mut self) {
        self.sum_sq = 0.0;
        self.samples = 0;
    }

    /// Adds the tip error `error_m` seen `age_s` seconds after the goal was set; errors before
    /// the settling time are not counted.
    pub fn add(&mut self, age_s: f64, error_m: f64) {
        if age_s >= self.settle_s && error_m.is_finite() {
            self.sum_sq += error_m * error_m;
            self.samples += 1;
        }
    }

    /// RMS of the counted errors, metres; `None` before the settling time.
    pub fn steady_rms(&self) -> Option<f64> {
        (self.samples > 0).then(|| (self.sum_sq / self.samples as f64).sqrt())
    }

    /// Where the window starts, seconds after the goal was set.
    pub fn settle_s(&self) -> f64 {
        self.settle_s
    }

    /// Errors counted.
    pub fn samples(&self) -> u64 {
        self.samples
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_errors_after_settling_count() {
        let mut s = GoalStats::new(3.0);
        s.add(1.0, 10.0);
        s.add(2.999, 10.0);
        assert_eq!(s.steady_rms(), None);
        s.add(3.0, 3.0);
        s.add(4.0, 4.0);
        s.add(5.0, f64::NAN);
        assert_eq!(s.samples(), 2);
        assert!((s.steady_rms().unwrap() - (12.5f64).sqrt()).abs() < 1e-12);
        s.reset();
        assert_eq!(s.steady_rms(), None);
    }
}
