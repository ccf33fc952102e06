//! `jservo stream`: setpoints from stdin to the daemon, one request per line, with the
//! latency from reading a line to the step that applied it.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use jservo_core::supervisor::GoalKind;
use jservo_wire::connect::ControlClient;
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

/// Refusals in a row with the same reason (an e-stop refuses every line alike): the first is
/// printed, the rest counted and summed up when the reason changes or the stream ends.
#[derive(Default)]
struct Refusals {
    run: Option<(String, u64, u64)>,
}

impl Refusals {
    /// Line `n` refused because of `why`.
    fn refused(&mut self, n: u64, why: &str) {
        if let Some((same, _, last)) = self.run.as_mut() {
            if same == why {
                *last = n;
                return;
            }
        }
        self.flush();
        eprintln!("jservo stream: line {n}: {why}");
        self.run = Some((why.to_owned(), n, n));
    }

    /// Ends the run of identical refusals, saying how long it was.
    fn flush(&mut self) {
        if let Some((_, first, last)) = self.run.take() {
            if last > first {
                eprintln!(
                    "jservo stream: lines {}..={last} were refused for the same reason",
                    first + 1
                );
            }
        }
    }
}

/// Runs `jservo stream`; returns the exit code (1 if any line was refused, 8 if an e-stop
/// ended it).
pub fn run(args: &StreamArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    let client = link.requester()?;
    let period = args.rate.map(|r| Duration::from_secs_f64(1.0 / r));
    // Lines that hold a setpoint or try to: each is applied, refused by the daemon, or bad.
    let (mut lines, mut applied, mut refused, mut bad) = (0u64, 0u64, 0u64, 0u64);
    let mut refusals = Refusals::default();
    let mut stopped = None;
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
                lines += 1;
                bad += 1;
                refusals.refused(n, &why);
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
            refusals.flush();
            latencies.push(read_at.elapsed().as_secs_f64());
        } else {
            refused += 1;
            // An e-stop refuses every line to come: said once, and the stream ends.
            if let Some(step) = link.status().ok().and_then(|st| st.stopped_step()) {
                eprintln!(
                    "jservo stream: e-stop at step {step}: line {n} was refused and the stream \
                     stops here (`jservo release`, then stream again)"
                );
                stopped = Some(step);
                break;
            }
            refusals.refused(n, &format!("rejected: {}", resp.message()));
        }
    }
    refusals.flush();
    if stopped.is_none() {
        if let Some(said) = hold_at_the_end(&link, &client, applied)? {
            eprintln!("jservo stream: {said}");
        }
    }
    latencies.sort_by(f64::total_cmp);
    let (p50, p99) = (quantile_us(&latencies, 0.5), quantile_us(&latencies, 0.99));
    let period_us = link.status().map(|st| 1e6 / st.rate_hz).ok();
    if args.json {
        outln!(
            "{}",
            json!({"lines": lines, "setpoints": applied + refused, "applied": applied,
                   "refused": refused, "bad_lines": bad,
                   "latency_p50_us": p50, "latency_p99_us": p99, "loop_period_us": period_us})
        );
    } else {
        let us = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.0} µs"));
        outln!(
            "jservo stream: {lines} lines: {applied} applied, {refused} refused by the daemon, \
             {bad} not a setpoint; line read → step that applied it: p50 {}, p99 {} (loop \
             period {})",
            us(p50),
            us(p99),
            us(period_us)
        );
    }
    Ok(if stopped.is_some() {
        exit::E_STOPPED
    } else if refused + bad == 0 {
        exit::OK
    } else {
        exit::FAILED
    })
}

/// The input ended: if the loop still follows this stream (`applied` setpoints of it were
/// taken), it holds where the tip is now (a stream that ends is no stream that went silent:
/// no `stream-timeout` fault). What happened, for the user.
pub fn hold_at_the_end(
    link: &Link,
    client: &ControlClient,
    applied: u64,
) -> Result<Option<String>> {
    let ours = applied > 0
        && link
            .status()
            .is_ok_and(|st| st.goal() == Ok(GoalKind::Stream));
    if !ours {
        return Ok(None);
    }
    let resp = link.ask(client, &Request::Hold, Duration::from_micros(50))?;
    Ok(Some(if resp.accepted() {
        format!(
            "end of input: holding where the tip is (from step {})",
            resp.step
        )
    } else {
        format!("end of input: {}", resp.message())
    }))
}
