//! `jservo stream`: setpoints from stdin to the daemon, one request per line, with the
//! latency from reading a line to the step that applied it.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use jservo_wire::control::Request;
use jservo_wire::outln;
use jservo_wire::setpoints::{next_line, parse_line, MAX_LINE};
use serde_json::json;

use crate::cli::{exit, StreamArgs};
use crate::command::link::Link;

/// The `q`-quantile of sorted `v`, µs.
fn quantile_us(v: &[f64], q: f64) -> Option<f64> {
    (!v.is_empty()).then(|| v[((v.len() - 1) as f64 * q).round() as usize] * 1e6)
}

/// Runs `jservo stream`; returns the exit code (1 if any line was refused).
pub fn run(args: &StreamArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    let client = link.requester()?;
    let period = args.rate.map(|r| Duration::from_secs_f64(1.0 / r));
    let (mut lines, mut applied, mut refused) = (0u64, 0u64, 0u64);
    let mut latencies = Vec::new();
    let mut next_send = Instant::now();
    let stdin = std::io::stdin();
    let mut input = stdin.lock();
    let mut buf = Vec::with_capacity(MAX_LINE + 1);
    for n in 1u64.. {
        let Some(line) = next_line(&mut input, &mut buf)
            .with_context(|| format!("reading line {n} of stdin"))?
        else {
            break;
        };
        let mut read_at = Instant::now();
        let parsed = line.and_then(|l| parse_line(&l));
        let (p, v) = match parsed {
            Ok(None) => continue,
            Ok(Some(sp)) => sp,
            Err(why) => {
                refused += 1;
                eprintln!("jservo stream: line {n}: {why}");
                continue;
            }
        };
        lines += 1;
        if let Some(period) = period {
            let now = Instant::now();
            if next_send > now {
                std::thread::sleep(next_send - now);
            }
            next_send = next_send.max(now) + period;
            // The pacing is ours, not the daemon's: a line "arrives" when it is let through.
            read_at = read_at.max(Instant::now());
        }
        let req = Request::Stream {
            position: p,
            velocity: v,
        };
        // A fine poll: the answer's delay is what the latency figure measures.
        let resp = link
            .ask(&client, &req, Duration::from_micros(50))
            .with_context(|| format!("line {n}; stopping the stream"))?;
        if resp.accepted() {
            applied += 1;
            latencies.push(read_at.elapsed().as_secs_f64());
        } else {
            refused += 1;
            eprintln!("jservo stream: line {n}: rejected: {}", resp.message());
        }
    }
    latencies.sort_by(f64::total_cmp);
    let (p50, p99) = (quantile_us(&latencies, 0.5), quantile_us(&latencies, 0.99));
    let period_us = link.status().map(|st| 1e6 / st.rate_hz).ok();
    if args.json {
        outln!(
            "{}",
            json!({"setpoints": lines, "applied": applied, "refused": refused,
                   "latency_p50_us": p50, "latency_p99_us": p99, "loop_period_us": period_us})
        );
    } else {
        let us = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.0} µs"));
        outln!(
            "jservo stream: {lines} setpoints, {applied} applied, {refused} refused; line read → \
             step that applied it: p50 {}, p99 {} (loop period {})",
            us(p50),
            us(p99),
            us(period_us)
        );
    }
    Ok(if refused == 0 { exit::OK } else { exit::FAILED })
}
