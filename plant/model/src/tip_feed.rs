//! A tip measured by someone else: the rules a plant applies to an external tracker's samples
//! (a motion-capture system, a camera pipeline, a ROS 2 topic) before it reports one as its tip
//! frame. The tracker is another process, possibly on another host, with its own clock, so
//! nothing it says is taken on trust:
//!
//! - a sample with a non-finite number, or an orientation that is not a unit quaternion, is
//!   refused;
//! - a stamp later than the plant's now (plus [`FUTURE_SLACK_S`]) is refused: its clock is not
//!   this host's;
//! - a stamp older than [`MAX_AGE_S`] is refused: the daemon could not pair it with the joints
//!   of that instant, and a tracker that far behind is not one to steer by;
//! - a stamp not later than the last one taken is refused (reordered, or repeated under a new
//!   number);
//! - a number not newer than the last one seen is not a new sample (nothing to count), unless
//!   the tracker restarted (a new epoch).
//!
//! What is taken becomes a [`Frame`] numbered by the plant (from 1, one per sample taken), so a
//! restarted tracker cannot make the daemon's frame numbers run backwards. Gaps in the
//! tracker's own numbers are counted as lost.
//!
//! Pure: the plant's time comes in as an argument.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::camera::Frame;

/// A stamp may be this much later than the plant's now, s: the plant reads the clock before it
/// reads the sample, which a tracker on this host may have stamped in between.
pub const FUTURE_SLACK_S: f64 = 0.001;
/// The oldest sample taken, s behind the plant's now.
pub const MAX_AGE_S: f64 = 0.5;
/// How far from 1 a quaternion's norm may be (it is normalised).
const UNIT_TOLERANCE: f64 = 1e-3;

/// One sample as the tracker sent it, its stamp on the plant's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipSampleIn {
    /// The tracker's epoch (a restart has a newer one).
    pub epoch: u64,
    /// The tracker's number (0: none yet).
    pub seq: u64,
    /// When the tip was captured, s on the plant's clock.
    pub time: f64,
    /// The tip, m, in the tracker's frame.
    pub tip: [f64; 3],
    /// Its orientation `[x, y, z, w]`, if the tracker sees it.
    pub orientation: Option<[f64; 4]>,
}

/// Why a sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// A number is NaN or infinite, or the orientation is not a unit quaternion.
    NotFinite,
    /// Stamped later than now.
    Future,
    /// Stamped more than [`MAX_AGE_S`] ago.
    Stale,
    /// Stamped no later than the last sample taken.
    Reordered,
}

impl Refusal {
    /// What the refusal means, for a log line.
    pub fn describe(self) -> &'static str {
        match self {
            Refusal::NotFinite => {
                "a number is not finite, or the orientation is not a unit quaternion"
            }
            Refusal::Future => "stamped in the future (the tracker's clock is not this host's)",
            Refusal::Stale => "stamped more than 0.5 s ago",
            Refusal::Reordered => "stamped no later than the sample before it",
        }
    }
}

/// Samples seen, taken and refused by kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TipFeedCounts {
    /// Samples taken (reported as frames).
    pub taken: u64,
    /// Samples the tracker numbered but that never came (gaps, or overwritten before a read).
    pub lost: u64,
    /// Refused: not finite.
    pub not_finite: u64,
    /// Refused: in the future.
    pub future: u64,
    /// Refused: too old.
    pub stale: u64,
    /// Refused: not later than the one before.
    pub reordered: u64,
}

impl TipFeedCounts {
    /// Samples refused, of every kind.
    pub fn refused(&self) -> u64 {
        self.not_finite + self.future + self.stale + self.reordered
    }

    /// Samples refused for `why`.
    pub fn of(&self, why: Refusal) -> u64 {
        match why {
            Refusal::NotFinite => self.not_finite,
            Refusal::Future => self.future,
            Refusal::Stale => self.stale,
            Refusal::Reordered => self.reordered,
        }
    }
}

impl std::fmt::Display for TipFeedCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} taken, {} lost; refused: {} not finite, {} in the future, {} stale, {} reordered",
            self.taken, self.lost, self.not_finite, self.future, self.stale, self.reordered
        )
    }
}

/// What one look at the feed gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Look {
    /// Nothing new since the last look.
    Nothing,
    /// A new sample, taken: the frame to report.
    Taken(Frame),
    /// A new sample, refused.
    Refused(Refusal),
}

/// The rules of an external tip feed; see the module documentation.
#[derive(Debug, Clone, Default)]
pub struct TipFeed {
    /// The last sample seen: (epoch, seq).
    seen: (u64, u64),
    /// The stamp of the last sample taken (None: none yet).
    last_time: Option<f64>,
    counts: TipFeedCounts,
}

impl TipFeed {
    /// A feed that has seen nothing.
    pub fn new() -> TipFeed {
        TipFeed::default()
    }

    /// Looks at the newest sample `s` at the plant's time `now`, s.
    pub fn look(&mut self, s: &TipSampleIn, now: f64) -> Look {
        let (epoch, seq) = self.seen;
        let restarted = s.epoch != epoch;
        if s.seq == 0 || (!restarted && s.seq <= seq) {
            return Look::Nothing;
        }
        if !restarted && seq > 0 {
            self.counts.lost += s.seq - seq - 1;
        }
        self.seen = (s.epoch, s.seq);
        match self.judge(s, now) {
            Ok(frame) => {
                self.counts.taken += 1;
                self.last_time = Some(s.time);
                Look::Taken(frame)
            }
            Err(why) => {
                let c = &mut self.counts;
                *match why {
                    Refusal::NotFinite => &mut c.not_finite,
                    Refusal::Future => &mut c.future,
                    Refusal::Stale => &mut c.stale,
                    Refusal::Reordered => &mut c.reordered,
                } += 1;
                Look::Refused(why)
            }
        }
    }

    fn judge(&self, s: &TipSampleIn, now: f64) -> Result<Frame, Refusal> {
        let orientation = match s.orientation {
            None => None,
            Some([x, y, z, w]) => {
                Some(unit(Quaternion::new(w, x, y, z)).ok_or(Refusal::NotFinite)?)
            }
        };
        if !(s.time.is_finite() && s.tip.iter().all(|v| v.is_finite())) {
            return Err(Refusal::NotFinite);
        }
        if s.time > now + FUTURE_SLACK_S {
            return Err(Refusal::Future);
        }
        if s.time < now - MAX_AGE_S {
            return Err(Refusal::Stale);
        }
        if self.last_time.is_some_and(|t| s.time <= t) {
            return Err(Refusal::Reordered);
        }
        Ok(Frame {
            tip: Vector3::from(s.tip),
            orientation,
            time: s.time,
            seq: self.counts.taken + 1,
        })
    }

    /// What the feed did so far.
    pub fn counts(&self) -> TipFeedCounts {
        self.counts
    }
}

/// `q` normalised, if it is finite and within [`UNIT_TOLERANCE`] of unit length.
fn unit(q: Quaternion<f64>) -> Option<UnitQuaternion<f64>> {
    let n = q.norm();
    (n.is_finite() && (n - 1.0).abs() <= UNIT_TOLERANCE).then(|| UnitQuaternion::from_quaternion(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(seq: u64, time: f64) -> TipSampleIn {
        TipSampleIn {
            epoch: 7,
            seq,
            time,
            tip: [0.4, 0.0, 0.5],
            orientation: None,
        }
    }

    #[test]
    fn new_samples_become_frames_numbered_by_the_plant() {
        let mut feed = TipFeed::new();
        assert_eq!(feed.look(&sample(0, 0.0), 1.0), Look::Nothing);
        let Look::Taken(f) = feed.look(&sample(5, 0.98), 1.0) else {
            panic!("taken")
        };
        assert_eq!((f.seq, f.time, f.tip.x), (1, 0.98, 0.4));
        // The same number again is not new; a gap of two is two lost.
        assert_eq!(feed.look(&sample(5, 0.98), 1.01), Look::Nothing);
        assert!(matches!(feed.look(&sample(8, 0.99), 1.01), Look::Taken(f) if f.seq == 2));
        assert_eq!(feed.counts().lost, 2);
        // A restarted tracker numbers from 1 again: new samples, and the frames go on.
        let mut again = sample(1, 1.0);
        again.epoch = 9;
        assert!(matches!(feed.look(&again, 1.01), Look::Taken(f) if f.seq == 3));
        assert_eq!(feed.counts().taken, 3);
    }

    #[test]
    fn lies_are_refused_by_kind_and_leave_the_feed_as_it_was() {
        let mut feed = TipFeed::new();
        assert!(matches!(feed.look(&sample(1, 1.0), 1.0), Look::Taken(_)));
        let mut nan = sample(2, 1.01);
        nan.tip[1] = f64::NAN;
        let mut skew = sample(6, 1.01);
        skew.orientation = Some([0.0, 0.0, 0.0, 2.0]);
        for (s, why) in [
            (nan, Refusal::NotFinite),
            (sample(3, 1.1), Refusal::Future),
            (sample(4, 0.4), Refusal::Stale),
            (sample(5, 1.0), Refusal::Reordered),
            (skew, Refusal::NotFinite),
            (sample(7, f64::INFINITY), Refusal::NotFinite),
        ] {
            assert_eq!(feed.look(&s, 1.02), Look::Refused(why), "{s:?}");
        }
        let c = feed.counts();
        assert_eq!((c.not_finite, c.future, c.stale, c.reordered), (3, 1, 1, 1));
        assert_eq!((c.refused(), c.taken, c.lost), (6, 1, 0));
        assert_eq!(c.of(Refusal::NotFinite), 3);
        // A good one after them is taken, numbered as the second frame.
        let mut posed = sample(8, 1.015);
        posed.orientation = Some([0.0, 0.0, 0.6, 0.8]);
        let Look::Taken(f) = feed.look(&posed, 1.02) else {
            panic!("taken")
        };
        assert_eq!(f.seq, 2);
        assert!((f.orientation.unwrap().quaternion().norm() - 1.0).abs() < 1e-12);
    }
}
