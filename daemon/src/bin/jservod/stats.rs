//! Timing statistics: preallocated HdrHistograms (fixed bounds, no resizing, recording never
//! allocates), the shutdown table, and `.hgrm` export in HdrHistogram's percentile-distribution
//! text format.

use std::fmt::Write as _;
use std::path::Path;

use hdrhistogram::Histogram;

/// Largest recordable value: 60 s in ns (larger values saturate).
const HIGHEST_NS: u64 = 60_000_000_000;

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
        let h = || Histogram::<u64>::new_with_bounds(1, HIGHEST_NS, 3).expect("valid bounds");
        Timing {
            wake: h(),
            compute: h(),
            round_trip: h(),
            period: h(),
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

/// Quantiles of the summary table.
pub const QUANTILES: [(f64, &str); 5] = [
    (0.5, "p50"),
    (0.9, "p90"),
    (0.99, "p99"),
    (0.999, "p99.9"),
    (0.9999, "p99.99"),
];

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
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
        for (q, _) in QUANTILES {
            if h.is_empty() {
                let _ = write!(s, "{:>10}", "-");
            } else {
                let _ = write!(s, "{:>10.1}", us(h.value_at_quantile(q)));
            }
        }
        let max = if h.is_empty() {
            "-".to_owned()
        } else {
            format!("{:.1}", us(h.max()))
        };
        let _ = writeln!(s, "{max:>11}{:>10}", h.len());
    }
    s
}

/// `h` in HdrHistogram's percentile-distribution format, values in µs (as the Java tool prints
/// with an output value unit scaling ratio of 1000), so the usual `.hgrm` plotters read it.
pub fn hgrm(h: &Histogram<u64>) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    let mut total = 0u64;
    if !h.is_empty() {
        for v in h.iter_quantiles(5) {
            total += v.count_since_last_iteration();
            let q = v.quantile_iterated_to();
            if q < 1.0 {
                let _ = writeln!(
                    s,
                    "{:>12.3} {:>2.12} {:>10} {:>14.2}",
                    us(v.value_iterated_to()),
                    q,
                    total,
                    1.0 / (1.0 - q)
                );
            } else {
                let _ = writeln!(
                    s,
                    "{:>12.3} {:>2.12} {:>10}",
                    us(v.value_iterated_to()),
                    q,
                    total
                );
            }
        }
    }
    let (mean, sd, max) = if h.is_empty() {
        (0.0, 0.0, 0.0)
    } else {
        (h.mean() / 1000.0, h.stdev() / 1000.0, us(h.max()))
    };
    let _ = writeln!(s, "#[Mean    = {mean:>12.3}, StdDeviation   = {sd:>12.3}]");
    let _ = writeln!(
        s,
        "#[Max     = {max:>12.3}, Total count    = {:>12}]",
        h.len()
    );
    let _ = writeln!(
        s,
        "#[Buckets = {:>12}, SubBuckets     = {:>12}]",
        h.buckets(),
        2048
    );
    s
}

/// Writes `<dir>/<series>.hgrm` for every series; returns the paths.
pub fn write_hgrm(t: &Timing, dir: &Path) -> std::io::Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut out = Vec::new();
    for (file, _, h) in t.series() {
        let path = dir.join(format!("{file}.hgrm"));
        std::fs::write(&path, hgrm(h))?;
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
        let text = hgrm(&t.wake);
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
        t.period.saturating_record(HIGHEST_NS * 10);
        assert_eq!(t.period.len(), 1);
    }
}
