//! The lines `jservo tip-feed` reads, one tip sample each: `X,Y,Z` (captured as the line is
//! read), or JSON `{"p": [x, y, z], "q": [x, y, z, w], "age_ms": A}` with the stamp as an age,
//! a Unix time (`"stamp"`) or this host's CLOCK_MONOTONIC (`"mono_ns"`); and [`capture_time`],
//! which puts each on the monotonic clock the plant and the daemon stamp with. A line that is
//! not a sample (not numbers, an unknown key, two stamps) is an error of its own.

use crate::setpoints::{csv_numbers, json_numbers};
use crate::Clocks;

/// When a sample was captured, as its line says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stamp {
    /// When the line was read.
    Now,
    /// This long before the line was read, s.
    Age(f64),
    /// Unix time (CLOCK_REALTIME), s: what ROS headers and most trackers stamp.
    Unix(f64),
    /// This host's CLOCK_MONOTONIC, ns.
    Monotonic(u64),
}

/// One line's sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipLine {
    /// The tip, m, in the tracker's frame.
    pub tip: [f64; 3],
    /// Its orientation `[x, y, z, w]`, if given.
    pub orientation: Option<[f64; 4]>,
    /// When it was captured.
    pub stamp: Stamp,
}

/// The keys a JSON sample may have.
const KEYS: [&str; 5] = ["p", "q", "age_ms", "stamp", "mono_ns"];

/// One line as a sample: `X,Y,Z` or JSON `{"p": [x, y, z], "q": [x, y, z, w], "age_ms": A}`
/// (or `"stamp": UNIX_S`, or `"mono_ns": NS`). `Ok(None)`: a blank line or a comment.
pub fn parse_tip_line(line: &str) -> Result<Option<TipLine>, String> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(None);
    }
    if !line.starts_with('{') {
        let tip: [f64; 3] = csv_numbers(line)?
            .try_into()
            .map_err(|v: Vec<f64>| format!("{} numbers: expected X,Y,Z", v.len()))?;
        return Ok(Some(TipLine {
            tip,
            orientation: None,
            stamp: Stamp::Now,
        }));
    }
    let v: serde_json::Value = serde_json::from_str(line).map_err(|e| format!("not JSON: {e}"))?;
    let obj = v.as_object().ok_or("a JSON sample is an object")?;
    if let Some(k) = obj.keys().find(|k| !KEYS.contains(&k.as_str())) {
        return Err(format!("unknown key \"{k}\" (known: {})", KEYS.join(", ")));
    }
    let p = json_numbers(&v, "p", 3)?.ok_or("a JSON sample needs \"p\": [x, y, z]")?;
    let q = json_numbers(&v, "q", 4)?;
    let number = |key: &str| {
        obj.get(key)
            .map(|v| v.as_f64().ok_or(format!("\"{key}\" is not a number")))
    };
    let stamps: Vec<Stamp> = [
        number("age_ms").map(|r| r.map(|ms| Stamp::Age(ms * 1e-3))),
        number("stamp").map(|r| r.map(Stamp::Unix)),
        obj.get("mono_ns").map(|v| {
            v.as_u64()
                .map(Stamp::Monotonic)
                .ok_or("\"mono_ns\" is not a whole number of nanoseconds".to_owned())
        }),
    ]
    .into_iter()
    .flatten()
    .collect::<Result<_, _>>()?;
    if stamps.len() > 1 {
        return Err("give one of \"age_ms\", \"stamp\" and \"mono_ns\"".into());
    }
    Ok(Some(TipLine {
        tip: [p[0], p[1], p[2]],
        orientation: q.map(|q| [q[0], q[1], q[2], q[3]]),
        stamp: stamps.first().copied().unwrap_or(Stamp::Now),
    }))
}

/// When a sample stamped `stamp` was captured, CLOCK_MONOTONIC s, read when both clocks said
/// `now`.
pub fn capture_time(stamp: Stamp, now: Clocks) -> f64 {
    match stamp {
        Stamp::Now => now.mono_s(),
        Stamp::Age(s) => now.mono_s() - s,
        Stamp::Unix(t) => now.mono_of_unix(t),
        Stamp::Monotonic(ns) => ns as f64 * 1e-9,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_parse_with_their_stamps_and_bad_lines_say_why() {
        let at = |stamp| TipLine {
            tip: [0.4, 0.0, 0.5],
            orientation: None,
            stamp,
        };
        assert_eq!(parse_tip_line("0.4, 0, 0.5"), Ok(Some(at(Stamp::Now))));
        assert_eq!(
            parse_tip_line(r#"{"p": [0.4, 0, 0.5], "age_ms": 20}"#),
            Ok(Some(at(Stamp::Age(0.02))))
        );
        assert_eq!(
            parse_tip_line(r#"{"p": [0.4, 0, 0.5], "stamp": 1766550000.25}"#),
            Ok(Some(at(Stamp::Unix(1766550000.25))))
        );
        assert_eq!(
            parse_tip_line(r#"{"p": [0.4, 0, 0.5], "mono_ns": 123}"#),
            Ok(Some(at(Stamp::Monotonic(123))))
        );
        let posed = parse_tip_line(r#"{"p": [0.4, 0, 0.5], "q": [0, 0, 0, 1]}"#)
            .unwrap()
            .unwrap();
        assert_eq!(posed.orientation, Some([0.0, 0.0, 0.0, 1.0]));
        assert_eq!(parse_tip_line("# a comment"), Ok(None));
        for (bad, why) in [
            ("1,2", "2 numbers"),
            ("1,x,3", "`x` is not a number"),
            (r#"{"p": [1, 2, 3], "v": [0, 0, 0]}"#, "unknown key \"v\""),
            (r#"{"q": [0, 0, 0, 1]}"#, "needs \"p\""),
            (r#"{"p": [1, 2, 3], "q": [0, 1]}"#, "array of 4 numbers"),
            (
                r#"{"p": [1, 2, 3], "age_ms": 1, "stamp": 2}"#,
                "give one of",
            ),
            (r#"{"p": [1, 2, 3], "mono_ns": -5}"#, "whole number"),
            ("[1, 2, 3]", "not a number"),
            (
                r#"{"p": [1, 2, 3], "age_ms": "x"}"#,
                "\"age_ms\" is not a number",
            ),
        ] {
            let got = parse_tip_line(bad).unwrap_err();
            assert!(got.contains(why), "{bad}: {got}");
        }
    }

    #[test]
    fn stamps_land_on_the_monotonic_clock() {
        // Read at monotonic 100 s, Unix 1000 s: a Unix stamp of 999.98 s was captured 20 ms ago.
        let now = Clocks {
            unix: 1000.0,
            mono_ns: 100_000_000_000,
        };
        assert_eq!(capture_time(Stamp::Now, now), 100.0);
        assert!((capture_time(Stamp::Age(0.02), now) - 99.98).abs() < 1e-9);
        assert!((capture_time(Stamp::Unix(999.98), now) - 99.98).abs() < 1e-9);
        assert_eq!(capture_time(Stamp::Monotonic(99_500_000_000), now), 99.5);
        assert!((now.unix_of_mono(99_980_000_000) - 999.98).abs() < 1e-9);
    }
}
