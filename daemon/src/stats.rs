//! Timing statistics: the loop's four series in preallocated HdrHistograms (the shape is
//! [`jservo_wire::hist::histogram`]: fixed bounds, never resized, recording never allocates),
//! the shutdown table, and `.hgrm` export.

use std::fmt::Write as _;
use std::path::Path;

use hdrhistogram::Histogram;
use jservo_wire::hist::{self, histogram, QUANTILES};

use crate::rt::Sample;

/// The four timing series of the control loop, all in nanoseconds.
pub struct Timing {
    /// Actual wake-up minus deadline.
    pub wake: Histogram<u64>,
    /// Wake-up to command written (before the plant is notified).
    pub compute: Histogram<u64>,
    /// Command written to the plant's measurement that answers it.
    pub round_trip: Histogram<u64>,
    /// Time between consecutive wake-ups.
    pub period: Histogram<u64>,
}

impl Timing {
    /// All four histograms, allocated now.
    pub fn new() -> Timing {
        Timing {
            wake: histogram(),
            compute: histogram(),
            round_trip: histogram(),
            period: histogram(),
        }
    }

    /// Adds one step's sample (no allocation).
    pub fn record(&mut self, s: &Sample) {
        self.wake.saturating_record(s.wake);
        self.compute.saturating_record(s.compute);
        if s.round_trip != u64::MAX {
            self.round_trip.saturating_record(s.round_trip);
        }
        if s.period != u64::MAX {
            self.period.saturating_record(s.period);
        }
    }

    /// Empties every series.
    pub fn reset(&mut self) {
        for h in [
            &mut self.wake,
            &mut self.compute,
            &mut self.round_trip,
            &mut self.period,
        ] {
            h.reset();
        }
    }

    /// The series with their file and display names.
    pub fn series(&self) -> [(&'static str, &'static str, &Histogram<u64>); 4] {
        [
            ("wake", "wake-up latency", &self.wake),
            ("compute", "step compute", &self.compute),
            ("round_trip", "cmd→meas round trip", &self.round_trip),
            ("period", "period", &self.period),
        ]
    }
}

/// The shutdown table: one row per series, values in µs.
pub fn table(t: &Timing) -> String {
    let mut s = String::new();
    let _ = write!(s, "{:<22}", "series [µs]");
    for (_, name) in QUANTILES {
        let _ = write!(s, "{name:>10}");
    }
    let _ = writeln!(s, "{:>11}{:>10}", "max", "count");
    for (_, name, h) in t.series() {
        let _ = write!(s, "{name:<22}");
        let p = hist::percentiles_us(h);
        for v in &p[..5] {
            if h.is_empty() {
                let _ = write!(s, "{:>10}", "-");
            } else {
                let _ = write!(s, "{v:>10.1}");
            }
        }
        let max = if h.is_empty() {
            "-".to_owned()
        } else {
            format!("{:.1}", p[5])
        };
        let _ = writeln!(s, "{max:>11}{:>10}", h.len());
    }
    s
}

/// Writes `<dir>/<series>.hgrm` for every series; returns the paths.
/// Each file is replaced atomically: a symlink planted at its name is replaced, never written
/// through (the daemon may run as root).
pub fn write_hgrm(t: &Timing, dir: &Path) -> std::io::Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut out = Vec::new();
    for (file, _, h) in t.series() {
        let path = dir.join(format!("{file}.hgrm"));
        jservo_wire::files::write_atomically(&path, hist::hgrm(h).as_bytes(), 0o644)
            .map_err(|e| std::io::Error::other(e.0))?;
        out.push(path);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hgrm_is_well_formed_and_ends_at_the_max() {
        let mut t = Timing::new();
        for v in 1..=10_000u64 {
            t.wake.saturating_record(v * 1000);
        }
        t.wake.saturating_record(u64::MAX);
        let text = hist::hgrm(&t.wake);
        let rows: Vec<Vec<f64>> = text
            .lines()
            .skip(2)
            .take_while(|l| !l.starts_with('#'))
            .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
            .collect();
        assert!(rows.len() > 20);
        for w in rows.windows(2) {
            assert!(w[1][0] >= w[0][0] && w[1][1] >= w[0][1] && w[1][2] >= w[0][2]);
        }
        let last = rows.last().unwrap();
        assert_eq!(last[1], 1.0);
        assert_eq!(last[2] as u64, 10_001);
        assert!(text.contains("#[Max     ="));
        assert!(table(&t).contains("wake-up latency"));
    }

    #[test]
    fn recording_never_resizes() {
        let mut t = Timing::new();
        assert!(!t.period.is_auto_resize());
        t.period.saturating_record(hist::HIGHEST_NS * 10);
        assert_eq!(t.period.len(), 1);
    }
}
