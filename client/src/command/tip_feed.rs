//! `jservo tip-feed`: an external tracker's tip samples from stdin to the robot's tip board,
//! which a hardware plant with `--tip-source external` reads (`jservo-plant franka`, `ros2`).
//! One sample per line; each is judged by the rules the plant applies
//! ([`jservo_model::tip_feed`]), so a refused line is reported here with its number, and never
//! written.

use anyhow::{Context, Result};
use jservo_model::tip_feed::{Look, TipFeed, TipSampleIn};
use jservo_wire::connect::{self, Connection};
use jservo_wire::setpoints::{next_line, MAX_LINE};
use jservo_wire::tip_lines::{capture_time, parse_tip_line};
use jservo_wire::{flags, outln, Clocks, Names, TipSample};
use serde_json::json;

use crate::cli::{exit, TipFeedArgs};
use crate::command::{Exit, UsageError};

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
        let now = Clocks::now();
        let parsed = match line.and_then(|l| parse_tip_line(&l)) {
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
            time: capture_time(parsed.stamp, now),
            tip: parsed.tip,
            orientation: parsed.orientation,
        };
        match feed.look(&sample, now.mono_s()) {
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
