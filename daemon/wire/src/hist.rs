//! HdrHistogram helpers shared by the daemon and the benchmarks: the percentile-distribution
//! text format (`.hgrm`) and percentile rows.

use std::fmt::Write as _;

use hdrhistogram::Histogram;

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
