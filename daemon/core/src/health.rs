//! Whether the Jacobian estimate can still be trusted, so that a learning estimator never ends
//! far away in silence.
//!
//! Two symptoms, each counted only when it lasts [`PERSIST_S`] (a single bad frame or a pass
//! through a singular pose is normal):
//!
//! - **innovations-high**: the filter's frames keep surprising it. The normalised innovation
//!   squared (NIS) of a consistent filter averages the task dimension M (χ² with M degrees of
//!   freedom); its running mean (about the last [`NIS_WINDOW`] updates, starting at M) above
//!   [`NIS_FACTOR`]` · M` means the estimate no longer predicts the tip. A noise estimate pinned
//!   at the top of its range says the same: the filter has explained its errors away as noise.
//! - **singular**: the estimate has lost rank, `σ_min(Ĵ) < `[`RANK_RATIO`]` · σ_max(Ĵ)`, while
//!   the goal is not reached (error above [`SINGULAR_ERROR_M`]): some direction of the task is
//!   then out of the controller's reach.
//!
//! Pure: the caller passes the time and the figures.

use nalgebra::SMatrix;

use crate::controller::symmetric_eigenvalues3;
use crate::estimator::{Diagnostics, Outcome};

crate::named_enum! {
    /// The estimate's health.
    pub enum Health: "estimator health" {
        /// Nothing wrong.
        Ok = 0 => "ok",
        /// The frames have kept surprising the filter.
        InnovationsHigh = 1 => "innovations-high",
        /// The estimate has lost rank while the goal is not reached.
        Singular = 2 => "singular",
    }
}

/// How long a symptom must last before it counts, s.
pub const PERSIST_S: f64 = 3.0;
/// Updates the NIS mean runs over (exponential window).
pub const NIS_WINDOW: f64 = 200.0;
/// The NIS mean's bound, as a multiple of the task dimension.
pub const NIS_FACTOR: f64 = 10.0;
/// Rank ratio below which the estimate counts as singular.
pub const RANK_RATIO: f64 = 1e-3;
/// Error above which a singular estimate matters, m.
pub const SINGULAR_ERROR_M: f64 = 1e-3;

/// What one estimator step tells the monitor: the NIS of the update it made (None if it made
/// none, or the estimator has no NIS), and whether its noise estimate is pinned at the top of
/// its range.
pub fn step_evidence(outcome: Outcome, diag: &Diagnostics) -> (Option<f64>, bool) {
    let nis = (outcome == Outcome::Updated && diag.nis > 0.0).then_some(diag.nis);
    let pinned = diag.sigma >= crate::estimator::anchored::SIGMA_RANGE.1 * 0.999;
    (nis, pinned)
}

/// Whether `j_hat` has lost rank: `σ_min < `[`RANK_RATIO`]` · σ_max` (a NaN estimate counts:
/// it is no better).
pub fn rank_lost<const N: usize>(j_hat: &SMatrix<f64, 3, N>) -> bool {
    let ev = symmetric_eigenvalues3(&(j_hat * j_hat.transpose()));
    let full_rank = ev[0].max(0.0) >= RANK_RATIO * RANK_RATIO * ev[2];
    ev.iter().any(|v| v.is_nan()) || !full_rank
}

/// Watches the estimate over time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthMonitor {
    /// The task's rows M: a consistent filter's NIS averages this.
    rows: f64,
    nis_mean: f64,
    nis_seen: bool,
    high_since: Option<f64>,
    singular_since: Option<f64>,
    health: Health,
    unhealthy_s: f64,
    last_t: Option<f64>,
}

impl Default for HealthMonitor {
    /// For the position task (3 rows).
    fn default() -> Self {
        HealthMonitor::for_rows(3)
    }
}

impl HealthMonitor {
    /// For a task of `rows` rows (3 for the position, 6 for the pose: the NIS of a frame then
    /// has that many degrees of freedom).
    pub fn for_rows(rows: usize) -> Self {
        HealthMonitor {
            rows: rows as f64,
            nis_mean: 0.0,
            nis_seen: false,
            high_since: None,
            singular_since: None,
            health: Health::Ok,
            unhealthy_s: 0.0,
            last_t: None,
        }
    }

    /// One step at time `t` (s): `nis` of the update this step made (None: no update, or an
    /// estimator without one), whether the noise estimate is at its upper bound, the estimate,
    /// and the tip error now.
    pub fn update<const N: usize>(
        &mut self,
        t: f64,
        nis: Option<f64>,
        sigma_pinned: bool,
        j_hat: &SMatrix<f64, 3, N>,
        error_m: f64,
    ) -> Health {
        // Near the target a thin estimate is no fault, so its spectrum is only worked out
        // when the error is large (the eigenvalues are the costliest part of this step).
        let singular = error_m > SINGULAR_ERROR_M && rank_lost(j_hat);
        self.judge(t, nis, sigma_pinned, singular)
    }

    /// [`HealthMonitor::update`] for an estimate with no goal to judge its rank against (an
    /// estimator on its own): the innovations only.
    pub fn update_innovations(&mut self, t: f64, nis: Option<f64>, sigma_pinned: bool) -> Health {
        self.judge(t, nis, sigma_pinned, false)
    }

    fn judge(&mut self, t: f64, nis: Option<f64>, sigma_pinned: bool, singular: bool) -> Health {
        if let Some(last) = self.last_t {
            if self.health != Health::Ok && t > last {
                self.unhealthy_s += t - last;
            }
        }
        self.last_t = Some(t);
        if let Some(v) = nis.filter(|v| v.is_finite()) {
            // The mean starts at a consistent filter's, M: the first frames' surprise, while
            // the noise estimate is still learning σ from its guess, does not decide it alone
            // (started at the first value, at 30 Hz it flagged every start with a 0.5 mm
            // camera for ~8 s: the window is 200 frames, 6.7 s there).
            if !self.nis_seen {
                self.nis_mean = self.rows;
            }
            self.nis_mean += (v - self.nis_mean) / NIS_WINDOW;
            self.nis_seen = true;
        }
        let high = sigma_pinned || (self.nis_seen && self.nis_mean > NIS_FACTOR * self.rows);
        let lasting = |since: &mut Option<f64>, on: bool| {
            if on {
                t - *since.get_or_insert(t) >= PERSIST_S
            } else {
                *since = None;
                false
            }
        };
        let high = lasting(&mut self.high_since, high);
        let singular = lasting(&mut self.singular_since, singular);
        self.health = if high {
            Health::InnovationsHigh
        } else if singular {
            Health::Singular
        } else {
            Health::Ok
        };
        self.health
    }

    /// The health as of the last step.
    pub fn health(&self) -> Health {
        self.health
    }

    /// Seconds spent unhealthy so far.
    pub fn unhealthy_s(&self) -> f64 {
        self.unhealthy_s
    }

    /// The running NIS mean (0 before the first update).
    pub fn nis_mean(&self) -> f64 {
        self.nis_mean
    }

    /// Starts over (a new estimator or a restart).
    pub fn reset(&mut self) {
        let unhealthy_s = self.unhealthy_s;
        *self = HealthMonitor {
            unhealthy_s,
            ..HealthMonitor::for_rows(self.rows as usize)
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> SMatrix<f64, 3, 2> {
        SMatrix::<f64, 3, 2>::new(1.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    }

    fn full() -> SMatrix<f64, 3, 3> {
        SMatrix::<f64, 3, 3>::identity()
    }

    #[test]
    fn consistent_innovations_are_healthy_and_lasting_surprise_is_not() {
        let mut h = HealthMonitor::default();
        for k in 0..5000 {
            // χ²(3) averages 3.
            let nis = [1.0, 3.0, 5.0][k % 3];
            assert_eq!(
                h.update(k as f64 * 1e-3, Some(nis), false, &full(), 0.1),
                Health::Ok
            );
        }
        let mut first_bad = None;
        for k in 5000..14_000 {
            let t = k as f64 * 1e-3;
            if h.update(t, Some(100.0), false, &full(), 0.1) != Health::Ok && first_bad.is_none() {
                first_bad = Some(t);
            }
        }
        let t = first_bad.expect("flagged");
        assert!(
            (t - 5.0 - PERSIST_S).abs() < 0.1,
            "after the mean rises and lasts: {t}"
        );
        assert_eq!(h.health(), Health::InnovationsHigh);
        assert!(h.unhealthy_s() > 4.0);
        // Back to normal: the mean decays, the flag clears.
        for k in 14_000..24_000 {
            h.update(k as f64 * 1e-3, Some(3.0), false, &full(), 0.1);
        }
        assert_eq!(h.health(), Health::Ok);
    }

    /// A start whose first frames surprise the filter (σ still being learnt: NIS 150 for 20
    /// frames, then consistent) is not flagged; the same surprise lasting is.
    #[test]
    fn a_surprised_start_is_not_flagged_but_lasting_surprise_is() {
        let mut h = HealthMonitor::for_rows(6);
        assert_eq!(h.nis_mean(), 0.0);
        let frame = 1.0 / 30.0;
        for k in 0..600 {
            let nis = if k < 20 { 150.0 } else { 6.0 };
            h.update(k as f64 * frame, Some(nis), false, &full(), 0.1);
            assert_eq!(h.health(), Health::Ok, "frame {k}: mean {}", h.nis_mean());
        }
        let mut h = HealthMonitor::for_rows(6);
        for k in 0..600 {
            h.update(k as f64 * frame, Some(150.0), false, &full(), 0.1);
        }
        assert_eq!(h.health(), Health::InnovationsHigh);
    }

    /// The pose task's NIS has 6 degrees of freedom: a mean of 40 (6.7 × 6) is a consistent
    /// filter's there, a surprised one's in the position task; a reset (another estimator)
    /// keeps the task's rows.
    #[test]
    fn the_bound_follows_the_task_rows() {
        for (rows, flagged) in [(6, false), (3, true)] {
            let mut h = HealthMonitor::for_rows(rows);
            for reset in [false, true] {
                if reset {
                    h.reset();
                }
                for k in 0..5000 {
                    h.update(k as f64 * 1e-3, Some(40.0), false, &full(), 0.1);
                }
                assert_eq!(
                    h.health() != Health::Ok,
                    flagged,
                    "{rows} rows, reset {reset}"
                );
            }
        }
    }

    #[test]
    fn a_pinned_noise_estimate_counts_as_surprise() {
        let mut h = HealthMonitor::default();
        for k in 0..4000 {
            h.update(k as f64 * 1e-3, None, true, &full(), 0.0);
        }
        assert_eq!(h.health(), Health::InnovationsHigh);
    }

    #[test]
    fn rank_loss_counts_only_while_the_goal_is_not_reached() {
        let mut h = HealthMonitor::default();
        for k in 0..3000 {
            h.update(k as f64 * 1e-3, None, false, &good(), 0.0);
        }
        assert_eq!(h.health(), Health::Ok, "rank 2 of 3, but at the goal");
        for k in 3000..7000 {
            h.update(k as f64 * 1e-3, None, false, &good(), 0.05);
        }
        assert_eq!(h.health(), Health::Singular);
        let nan = SMatrix::<f64, 3, 2>::repeat(f64::NAN);
        h.update(7.001, None, false, &nan, 0.05);
        assert_eq!(h.health(), Health::Singular, "a NaN estimate is no better");
        h.reset();
        assert_eq!(h.health(), Health::Ok);
        assert!(h.unhealthy_s() > 0.9, "the total survives a reset");
    }
}
