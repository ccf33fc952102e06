//! `jservo tip-feed`: an external tracker's tip samples from stdin to the robot's tip board,
//! which a hardware plant with `--tip-source external` reads (`jservo-plant franka`, `ros2`).
//! One sample per line; each is judged by the rules the plant applies
//! ([`jservo_model::tip_feed`]), so a refused line is reported here with its number, and never
//! written.

use std::time::SystemTime;

use anyhow::{Context, Result};
use jservo_model::tip_feed::{Look, TipFeed, TipSampleIn};
use jservo_wire::connect::{self, Connection};
use jservo_wire::setpoints::{next_line, MAX_LINE};
use jservo_wire::{flags, monotonic_ns, outln, Names, TipSample};
use serde_json::json;

use crate::cli::{exit, TipFeedArgs};
use crate::command::{Exit, UsageError};

/// When a sample was captured, as its line says.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stamp {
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
struct Line {
    tip: [f64; 3],
    orientation: Option<[f64; 4]>,
    stamp: Stamp,
}

/// The keys a JSON sample may have.
const KEYS: [&str; 5] = ["p", "q", "age_ms", "stamp", "mono_ns"];

/// One line as a sample: `X,Y,Z` or JSON `{"p": [x, y, z], "q": [x, y, z, w], "age_ms": A}`
/// (or `"stamp": UNIX_S`, or `"mono_ns": NS`). `Ok(None)`: a blank line or a comment.
fn parse(line: &str) -> Result<Option<Line>, String> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(None);
    }
    if !line.starts_with('{') {
        let v = line
            .split(',')
            .map(|f| {
                f.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("`{}` is not a number", f.trim()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let tip: [f64; 3] = v
            .try_into()
            .map_err(|v: Vec<f64>| format!("{} numbers: expected X,Y,Z", v.len()))?;
        return Ok(Some(Line {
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
    let numbers = |key: &str, n: usize| -> Result<Option<Vec<f64>>, String> {
        let Some(a) = obj.get(key) else {
            return Ok(None);
        };
        let a = a
            .as_array()
            .filter(|a| a.len() == n)
            .ok_or(format!("\"{key}\" must be an array of {n} numbers"))?;
        a.iter()
            .map(|x| x.as_f64().ok_or(format!("\"{key}\" holds a non-number")))
            .collect::<Result<Vec<_>, _>>()
            .map(Some)
    };
    let p = numbers("p", 3)?.ok_or("a JSON sample needs \"p\": [x, y, z]")?;
    let q = numbers("q", 4)?;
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
    Ok(Some(Line {
        tip: [p[0], p[1], p[2]],
        orientation: q.map(|q| [q[0], q[1], q[2], q[3]]),
        stamp: stamps.first().copied().unwrap_or(Stamp::Now),
    }))
}

/// When a sample stamped `stamp` was captured, CLOCK_MONOTONIC s, read at `mono_now` ns (with
/// Unix time `unix_now` s read at the same instant).
fn capture_time(stamp: Stamp, mono_now: u64, unix_now: f64) -> f64 {
    let now = mono_now as f64 * 1e-9;
    match stamp {
        Stamp::Now => now,
        Stamp::Age(s) => now - s,
        Stamp::Unix(t) => now - (unix_now - t),
        Stamp::Monotonic(ns) => ns as f64 * 1e-9,
    }
}

/// Unix time now, s.
fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Runs `jservo tip-feed`; returns the exit code (1 if any line was refused).
pub fn run(args: &TipFeedArgs) -> Result<u8> {
    let names = Names::new(&args.robot.robot).map_err(|e| UsageError(e.to_string()))?;
    let conn = Connection::new(&names, "tip-feed")?;
    let board = conn.blackboard(&names.tip(), TipSample::NONE)?;
    let writer = match conn.writer::<TipSample>(&board, &names.tip()) {
        Err(connect::ConnectError::AlreadyWritten { .. }) => {
            return Err(Exit::new(
                exit::FAILED,
                format!(
                    "another tip feed is already writing robot `{}`'s tip",
                    names.robot()
                ),
            )
            .into())
        }
        other => other?,
    };
    let mut feed = TipFeed::new();
    let (mut samples, mut sent, mut refused) = (0u64, 0u64, 0u64);
    let stdin = std::io::stdin();
    let mut input = stdin.lock();
    let mut buf = Vec::with_capacity(MAX_LINE + 1);
    for n in 1u64.. {
        let Some(line) = next_line(&mut input, &mut buf)
            .with_context(|| format!("reading line {n} of stdin"))?
        else {
            break;
        };
        let (mono, unix) = (monotonic_ns(), unix_now());
        let parsed = match line.and_then(|l| parse(&l)) {
            Ok(None) => continue,
            Ok(Some(p)) => p,
            Err(why) => {
                refused += 1;
                eprintln!("jservo tip-feed: line {n}: {why}");
                continue;
            }
        };
        samples += 1;
        let sample = TipSampleIn {
            epoch: writer.epoch(),
            seq: samples,
            time: capture_time(parsed.stamp, mono, unix),
            tip: parsed.tip,
            orientation: parsed.orientation,
        };
        match feed.look(&sample, mono as f64 * 1e-9) {
            Look::Taken(_) => {
                let mut s = TipSample::NONE;
                s.seq = samples;
                s.time_ns = (sample.time * 1e9).round() as u64;
                s.tip = sample.tip;
                if let Some(q) = sample.orientation {
                    s.orientation = q;
                    s.flags = flags::ORIENTATION;
                }
                writer.update_with_copy(s);
                sent += 1;
            }
            Look::Refused(why) => {
                refused += 1;
                eprintln!("jservo tip-feed: line {n}: refused: {}", why.describe());
            }
            Look::Nothing => unreachable!("every sample has a new number"),
        }
    }
    if args.json {
        outln!(
            "{}",
            json!({"samples": samples, "sent": sent, "refused": refused})
        );
    } else {
        outln!("jservo tip-feed: {samples} samples, {sent} sent, {refused} refused");
    }
    Ok(if refused == 0 { exit::OK } else { exit::FAILED })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_parse_with_their_stamps_and_bad_lines_say_why() {
        let at = |stamp| Line {
            tip: [0.4, 0.0, 0.5],
            orientation: None,
            stamp,
        };
        assert_eq!(parse("0.4, 0, 0.5"), Ok(Some(at(Stamp::Now))));
        assert_eq!(
            parse(r#"{"p": [0.4, 0, 0.5], "age_ms": 20}"#),
            Ok(Some(at(Stamp::Age(0.02))))
        );
        assert_eq!(
            parse(r#"{"p": [0.4, 0, 0.5], "stamp": 1766550000.25}"#),
            Ok(Some(at(Stamp::Unix(1766550000.25))))
        );
        assert_eq!(
            parse(r#"{"p": [0.4, 0, 0.5], "mono_ns": 123}"#),
            Ok(Some(at(Stamp::Monotonic(123))))
        );
        let posed = parse(r#"{"p": [0.4, 0, 0.5], "q": [0, 0, 0, 1]}"#)
            .unwrap()
            .unwrap();
        assert_eq!(posed.orientation, Some([0.0, 0.0, 0.0, 1.0]));
        assert_eq!(parse("# a comment"), Ok(None));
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
            let got = parse(bad).unwrap_err();
            assert!(got.contains(why), "{bad}: {got}");
        }
    }

    #[test]
    fn stamps_land_on_the_monotonic_clock() {
        // Read at monotonic 100 s, Unix 1000 s: a Unix stamp of 999.98 s was captured 20 ms ago.
        let mono = 100_000_000_000;
        assert_eq!(capture_time(Stamp::Now, mono, 1000.0), 100.0);
        assert!((capture_time(Stamp::Age(0.02), mono, 1000.0) - 99.98).abs() < 1e-9);
        assert!((capture_time(Stamp::Unix(999.98), mono, 1000.0) - 99.98).abs() < 1e-9);
        assert_eq!(
            capture_time(Stamp::Monotonic(99_500_000_000), mono, 1000.0),
            99.5
        );
    }
}
