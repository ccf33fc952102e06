//! Timing statistics shared by the daemon and the benchmarks: the one histogram shape every
//! series uses, the percentiles and the names they are reported under (the same keys in every
//! JSON), the `.hgrm` text format, and the ring that matches measurements to the commands they
//! answer (round trips).

use std::fmt::Write as _;

use hdrhistogram::Histogram;

/// Largest recordable value: 60 s in ns (larger values saturate).
pub const HIGHEST_NS: u64 = 60_000_000_000;
/// Significant digits: two (1 % resolution) keep a histogram's count array at ~50 KB instead of
/// ~400 KB with three; the control thread records into four of them every step, and their cache
/// footprint showed in the step time.
pub const SIGNIFICANT_DIGITS: u8 = 2;

/// A histogram of nanoseconds from 1 ns to [`HIGHEST_NS`], allocated now and never resized, so
/// recording never allocates.
pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, HIGHEST_NS, SIGNIFICANT_DIGITS).expect("valid bounds")
}

/// The keys a timing series is reported under in every JSON (`jservod --summary-json`,
/// `jservo stats --json`, `jservo bench latency --json`): the [`QUANTILES`], then the maximum
/// (all in µs), then the number of samples (an integer).
pub const KEYS: [&str; 7] = [
    "p50_us",
    "p90_us",
    "p99_us",
    "p99_9_us",
    "p99_99_us",
    "max_us",
    "count",
];

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

/// Quantiles reported everywhere: p50, p90, p99, p99.9, p99.99.
pub const QUANTILES: [(f64, &str); 5] = [
    (0.5, "p50"),
    (0.9, "p90"),
    (0.99, "p99"),
    (0.999, "p99.9"),
    (0.9999, "p99.99"),
];

/// p50, p90, p99, p99.9, p99.99 and max of a histogram of nanoseconds, in µs (zeros if empty).
pub fn percentiles_us(h: &Histogram<u64>) -> [f64; 6] {
    let mut out = [0.0; 6];
    if !h.is_empty() {
        for (i, (q, _)) in QUANTILES.iter().enumerate() {
            out[i] = us(h.value_at_quantile(*q));
        }
        out[5] = us(h.max());
    }
    out
}

/// The values of [`KEYS`] for `h`: percentiles and max in µs, then the count.
pub fn report(h: &Histogram<u64>) -> [f64; 7] {
    let p = percentiles_us(h);
    [p[0], p[1], p[2], p[3], p[4], p[5], h.len() as f64]
}

/// Remembers when each of the last [`SentRing::LEN`] commands was written, to time the round
/// trip when the measurement that answers one arrives. Fixed size, no allocation.
#[derive(Debug, Clone)]
pub struct SentRing {
    sent: [(u64, u64); SentRing::LEN],
    newest_answered: u64,
}

impl Default for SentRing {
    fn default() -> Self {
        SentRing {
            sent: [(0, 0); SentRing::LEN],
            newest_answered: 0,
        }
    }
}

impl SentRing {
    /// Commands remembered.
    pub const LEN: usize = 64;

    /// Command `seq` was written at `time_ns`.
    pub fn sent(&mut self, seq: u64, time_ns: u64) {
        self.sent[(seq % Self::LEN as u64) as usize] = (seq, time_ns);
    }

    /// A measurement written at `time_ns` answers command `seq`: the round trip in ns, once per
    /// command, if the command is still remembered.
    pub fn answered(&mut self, seq: u64, time_ns: u64) -> Option<u64> {
        if seq <= self.newest_answered {
            return None;
        }
        self.newest_answered = seq;
        let (s, t) = self.sent[(seq % Self::LEN as u64) as usize];
        (s == seq).then(|| time_ns.saturating_sub(t))
    }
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
        (2.0 * 10f64.powi(i32::from(h.sigfig())))
            .log2()
            .ceil()
            .exp2() as u64
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_are_timed_once_per_command() {
        let mut r = SentRing::default();
        r.sent(1, 100);
        r.sent(2, 200);
        assert_eq!(r.answered(1, 150), Some(50));
        assert_eq!(r.answered(1, 160), None, "already answered");
        assert_eq!(r.answered(2, 260), Some(60));
        for s in 3..200 {
            r.sent(s, s * 100);
        }
        assert_eq!(r.answered(100, 10_050), None, "forgotten");
        assert_eq!(r.answered(199, 19_950), Some(50));
    }

    #[test]
    fn reports_use_the_documented_keys() {
        let mut h = histogram();
        assert!(!h.is_auto_resize());
        for v in 1..=1000u64 {
            h.saturating_record(v * 1000);
        }
        h.saturating_record(HIGHEST_NS * 10);
        let r = report(&h);
        assert_eq!(r[6], 1001.0);
        assert!(r[0] > 400.0 && r[0] < 600.0);
        assert_eq!(KEYS.len(), r.len());
    }
}
