//! Whether the goal is being reached, judged from the tip error alone, whatever the estimator
//! says about itself: an estimator can be sure of a wrong model (the `model` estimator with a
//! turned sensor drifts away with its health "ok"), so this check does not ask it.
//!
//! A point goal (`goto`, `hold`, the start-up goal) is judged; a path or a stream is not (its
//! error against a moving target does not have to shrink). From the first judged step the
//! monitor keeps a **mark**, the smallest error seen when the error last made progress:
//!
//! - **reached**: the error is within the band, [`REACHED_M`] or three times the sensor's
//!   noise if that is larger (nothing finer can be told from the frames);
//! - **moving**: a new smallest error at most [`PROGRESS_RATIO`] of the mark has been seen
//!   within the last [`STALL_S`];
//! - **stalled**: none for [`STALL_S`] while outside the band;
//! - **diverging**: the error has stayed above `2 · mark + `[`DIVERGE_M`] for
//!   [`DIVERGE_PERSIST_S`] (it grows, rather than stops shrinking).
//!
//! Steps that cannot make progress (the start-up excitation, holds before the first frame, an
//! e-stop, a lost sensor or plant: the caller does not call [`ProgressMonitor::update`] then,
//! and calls [`ProgressMonitor::pause`]) restart the clock, so they are never counted as a
//! stall.
//!
//! A stalled or diverging goal names its likely [`Cause`], from what the window since the mark
//! saw: no frame used (sensor); for a diverging goal, the estimator (limits and the singularity
//! guard stop motion, they cannot make the error grow: the command moves the tip the wrong
//! way); for a stalled one, joints taken out at a position limit for at least half its steps
//! (limits), the singularity guard acting for at least half its steps (singularity, or reach
//! when the target lies further from the world's origin, a fixed arm's base, than the tip),
//! else the estimator
//! (nothing held the command back, yet it did not bring the tip closer: the Jacobian it was
//! computed with is wrong: a wrong model, a turned or mislabelled sensor, a poor estimate).
//!
//! Pure: the caller passes the time and the figures.

crate::named_enum! {
    /// How the goal is going.
    #[derive(Default)]
    pub enum Progress: "goal progress" {
        /// Nothing to judge: a path or a stream, or a step that cannot make progress.
        #[default]
        NotJudged = 0 => "not-judged",
        /// The error is shrinking.
        Moving = 1 => "moving",
        /// The error is within the band.
        Reached = 2 => "reached",
        /// The error stopped shrinking outside the band.
        Stalled = 3 => "stalled",
        /// The error grows.
        Diverging = 4 => "diverging",
    }
}

crate::named_enum! {
    /// What most likely keeps a goal from being reached.
    #[derive(Default)]
    pub enum Cause: "cause" {
        /// Nothing keeps it (it is being reached, or not judged).
        #[default]
        None = 0 => "none",
        /// The command was not held back, yet it did not bring the tip closer: the Jacobian
        /// it was computed with is wrong.
        Estimator = 1 => "estimator",
        /// No tip frame was used while the goal made no progress.
        Sensor = 2 => "sensor",
        /// Joints were held at their position limits.
        Limits = 3 => "limits",
        /// The singularity guard slowed or halted the motion.
        Singularity = 4 => "singularity",
        /// The singularity guard held an arm stretched towards a target further out than it
        /// reaches.
        Reach = 5 => "reach",
    }
}

impl Progress {
    /// The goal is not being reached (stalled or diverging).
    pub fn failing(self) -> bool {
        matches!(self, Progress::Stalled | Progress::Diverging)
    }
}

impl Cause {
    /// What would help, for people.
    pub fn advice(self) -> &'static str {
        match self {
            Cause::None => "",
            Cause::Estimator => {
                "the Jacobian the command uses does not move the tip towards the target: check \
                 the sensor's frame (a turned or shifted camera) and the model, try a learning \
                 estimator (`jservo estimator stkf`) or `jservo reset-estimator`"
            }
            Cause::Sensor => {
                "no tip frame was used: check the sensor (frames dropped or refused as outliers)"
            }
            Cause::Limits => {
                "joints are held at their position limits: start the daemon with limit \
                 avoidance and the posture task on (`jservo up --limit-gain 0.5 --posture-gain \
                 1`), or choose another target"
            }
            Cause::Singularity => {
                "the arm is near a singular pose: approach the target from elsewhere or widen \
                 the singularity band"
            }
            Cause::Reach => "the target is further out than the arm reaches: move it closer",
        }
    }
}

/// The error below which a goal counts as reached (unless the sensor's noise is larger), m.
pub const REACHED_M: f64 = 1e-3;
/// The band is at least this many times the sensor's noise.
pub const NOISE_BANDS: f64 = 3.0;
/// A new smallest error at most this share of the mark counts as progress.
pub const PROGRESS_RATIO: f64 = 0.9;
/// Outside the band with no progress for this long: stalled, s.
pub const STALL_S: f64 = 3.0;
/// Diverging: the error above `2 · mark + DIVERGE_M`, m.
pub const DIVERGE_M: f64 = 5e-3;
/// ... for this long, s.
pub const DIVERGE_PERSIST_S: f64 = 0.5;

/// One judged step, as the loop saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepView {
    /// Time, s (the caller's clock).
    pub t: f64,
    /// ‖target − tip‖, m.
    pub error_m: f64,
    /// The sensor's noise, m (0: unknown).
    pub sensor_sigma_m: f64,
    /// Frames used by the estimator so far.
    pub frames_used: u64,
    /// Joints taken out at a position limit in this step's command.
    pub joints_at_limit: u32,
    /// The singularity guard slowed or halted this step's command.
    pub singular: bool,
    /// The target is further from the world's origin (a fixed arm's base) than the tip.
    pub target_further_out: bool,
}

/// What the window since the mark saw.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Window {
    since: f64,
    mark_m: f64,
    best_m: f64,
    frames_at_mark: u64,
    steps: u64,
    limited: u64,
    singular: u64,
    further_out: u64,
}

/// Watches one goal's error over time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProgressMonitor {
    window: Option<Window>,
    above_since: Option<f64>,
    progress: Progress,
    cause: Cause,
}

impl ProgressMonitor {
    /// A new goal: forget the last one's.
    pub fn reset(&mut self) {
        *self = ProgressMonitor::default();
    }

    /// A step that cannot make progress, or a goal that is not judged: the clock restarts at
    /// the next judged step, and the goal shows as not judged until then.
    pub fn pause(&mut self) {
        self.window = None;
        self.above_since = None;
        self.progress = Progress::NotJudged;
        self.cause = Cause::None;
    }

    /// One judged step of a point goal. Returns the progress now.
    pub fn update(&mut self, v: &StepView) -> Progress {
        if !v.error_m.is_finite() {
            return self.progress;
        }
        let band = REACHED_M.max(NOISE_BANDS * v.sensor_sigma_m.max(0.0));
        let fresh = |t: f64, mark_m: f64| Window {
            since: t,
            mark_m,
            best_m: mark_m,
            frames_at_mark: v.frames_used,
            ..Window::default()
        };
        let w = self.window.get_or_insert(fresh(v.t, v.error_m));
        w.best_m = w.best_m.min(v.error_m);
        if v.error_m <= band {
            // There: the window restarts from the band's edge.
            *w = fresh(v.t, band);
        } else if w.best_m <= PROGRESS_RATIO * w.mark_m {
            // Progress: a new mark, a new window.
            *w = fresh(v.t, w.best_m);
        }
        w.steps += 1;
        w.limited += u64::from(v.joints_at_limit > 0);
        w.singular += u64::from(v.singular);
        w.further_out += u64::from(v.singular && v.target_further_out);

        let diverging = v.error_m > 2.0 * w.mark_m + DIVERGE_M;
        let diverged = if diverging {
            v.t - *self.above_since.get_or_insert(v.t) >= DIVERGE_PERSIST_S
        } else {
            self.above_since = None;
            false
        };
        self.progress = if v.error_m <= band {
            Progress::Reached
        } else if diverged {
            Progress::Diverging
        } else if v.t - w.since >= STALL_S {
            Progress::Stalled
        } else {
            Progress::Moving
        };
        self.cause = if self.progress.failing() {
            let w = *w;
            if v.frames_used == w.frames_at_mark {
                Cause::Sensor
            } else if self.progress == Progress::Diverging {
                // Limits and the singularity guard stop motion; they cannot make the error
                // grow: the command moves the tip the wrong way.
                Cause::Estimator
            } else if 2 * w.limited >= w.steps {
                Cause::Limits
            } else if 2 * w.singular >= w.steps {
                if 2 * w.further_out >= w.steps {
                    Cause::Reach
                } else {
                    Cause::Singularity
                }
            } else {
                Cause::Estimator
            }
        } else {
            Cause::None
        };
        self.progress
    }

    /// The progress as of the last step.
    pub fn progress(&self) -> Progress {
        self.progress
    }

    /// Its likely cause (`None` unless stalled or diverging).
    pub fn cause(&self) -> Cause {
        self.cause
    }

    /// Seconds since the error last made progress (0 while not judged).
    pub fn since_progress_s(&self, t: f64) -> f64 {
        self.window.map_or(0.0, |w| (t - w.since).max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(t: f64, error_m: f64) -> StepView {
        StepView {
            t,
            error_m,
            sensor_sigma_m: 1e-4,
            frames_used: (t * 30.0) as u64,
            joints_at_limit: 0,
            singular: false,
            target_further_out: false,
        }
    }

    /// Runs `error(t)` at 1 kHz for `secs`; returns the progress at each whole second.
    fn run(m: &mut ProgressMonitor, secs: f64, error: impl Fn(f64) -> f64) -> Vec<Progress> {
        let mut seen = Vec::new();
        for k in 0..=(secs * 1000.0) as u64 {
            let t = k as f64 * 1e-3;
            let p = m.update(&view(t, error(t)));
            if k % 1000 == 0 {
                seen.push(p);
            }
        }
        seen
    }

    #[test]
    fn an_exponential_approach_moves_then_arrives_and_never_stalls() {
        let mut m = ProgressMonitor::default();
        // Kp = 0.7/s from 0.5 m: 1 mm after ~9 s.
        let seen = run(&mut m, 20.0, |t| 0.5 * (-0.7 * t).exp());
        assert!(seen.iter().all(|p| !p.failing()), "{seen:?}");
        assert_eq!(m.progress(), Progress::Reached);
        assert_eq!(m.cause(), Cause::None);
    }

    #[test]
    fn an_error_that_stops_shrinking_stalls_after_the_stall_time_and_blames_the_estimator() {
        let mut m = ProgressMonitor::default();
        let seen = run(&mut m, 10.0, |t| 0.02 + 0.1 * (-2.0 * t).exp());
        assert_eq!(seen[1], Progress::Moving);
        assert_eq!(m.progress(), Progress::Stalled);
        assert_eq!(m.cause(), Cause::Estimator);
        // It did not stall before STALL_S without progress (the last progress was near 1 s).
        assert!(!seen[3].failing(), "{seen:?}");
    }

    #[test]
    fn a_growing_error_diverges_within_a_second() {
        let mut m = ProgressMonitor::default();
        run(&mut m, 0.5, |_| 0.01);
        let mut at = None;
        for k in 0..3000 {
            let t = 0.5 + k as f64 * 1e-3;
            if m.update(&view(t, 0.01 + 0.1 * (t - 0.5))) == Progress::Diverging {
                at = Some(t);
                break;
            }
        }
        let at = at.expect("never diverging");
        // Above 2·10 mm + 5 mm from 0.65 s, for 0.5 s.
        assert!((1.1..1.2).contains(&at), "{at}");
    }

    #[test]
    fn the_band_widens_with_the_sensors_noise_and_noise_does_not_stall() {
        let mut m = ProgressMonitor::default();
        // 2 mm of noise on a tip 1 mm off: within 3σ.
        for k in 0..10_000u64 {
            let t = k as f64 * 1e-3;
            let wobble = 2e-3 * ((k * 7919 % 1000) as f64 / 1000.0);
            let mut v = view(t, 1e-3 + wobble);
            v.sensor_sigma_m = 2e-3;
            m.update(&v);
        }
        assert_eq!(m.progress(), Progress::Reached);
    }

    #[test]
    fn causes_follow_what_the_window_saw() {
        let stalled = |f: &dyn Fn(&mut StepView)| {
            let mut m = ProgressMonitor::default();
            for k in 0..5000 {
                let mut v = view(k as f64 * 1e-3, 0.03);
                f(&mut v);
                m.update(&v);
            }
            assert_eq!(m.progress(), Progress::Stalled);
            m.cause()
        };
        assert_eq!(stalled(&|_| {}), Cause::Estimator);
        // Growing while a joint is held: the limit did not make it grow.
        let mut m = ProgressMonitor::default();
        for k in 0..2000 {
            let mut v = view(k as f64 * 1e-3, 0.01 + 0.1 * k as f64 * 1e-3);
            v.joints_at_limit = 1;
            m.update(&v);
        }
        assert_eq!(
            (m.progress(), m.cause()),
            (Progress::Diverging, Cause::Estimator)
        );
        assert_eq!(stalled(&|v| v.frames_used = 7), Cause::Sensor);
        assert_eq!(stalled(&|v| v.joints_at_limit = 2), Cause::Limits);
        assert_eq!(stalled(&|v| v.singular = true), Cause::Singularity);
        assert_eq!(
            stalled(&|v| {
                v.singular = true;
                v.target_further_out = true;
            }),
            Cause::Reach
        );
    }

    #[test]
    fn a_pause_restarts_the_clock_and_a_reset_forgets() {
        let mut m = ProgressMonitor::default();
        run(&mut m, 2.5, |_| 0.03);
        m.pause();
        assert_eq!(m.progress(), Progress::NotJudged);
        // 2.5 s more: 5 s in all but never 3 s in one go.
        for k in 0..2500 {
            m.update(&view(3.0 + k as f64 * 1e-3, 0.03));
        }
        assert_eq!(m.progress(), Progress::Moving);
        m.reset();
        assert_eq!(m, ProgressMonitor::default());
        // Non-finite errors change nothing.
        assert_eq!(m.update(&view(0.0, f64::NAN)), Progress::NotJudged);
    }
}
