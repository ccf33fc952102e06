//! `jservo bench step`: the cost of one estimator + controller step, next to a dense Kalman
//! filter measured in the same run (the kernels are `jservo_core::bench`; the clock is
//! here). A benchmark, not a test: nothing here asserts a time.

use std::time::Instant;

use anyhow::Result;
use jservo_core::bench::{StepFigures, Timer, BATCHES};
use jservo_wire::outln;
use serde_json::json;

use crate::cli::{exit, BenchStepArgs};
use crate::command::progress::Progress;

/// The monotonic clock: a warm-up of a tenth, then [`BATCHES`] timed batches; the median.
struct Clock;

impl Timer for Clock {
    fn time(&mut self, steps: u64, mut step: impl FnMut(usize)) -> f64 {
        for k in 0..(steps / 10) as usize {
            step(k);
        }
        let mut batches = [0.0; BATCHES];
        for b in &mut batches {
            let start = Instant::now();
            for k in 0..steps as usize {
                step(k);
            }
            *b = start.elapsed().as_nanos() as f64 / steps as f64;
        }
        batches.sort_by(f64::total_cmp);
        batches[BATCHES / 2]
    }
}

/// Runs `jservo bench step`; returns the exit code.
pub fn step(args: &BenchStepArgs) -> Result<u8> {
    let mut progress = Progress::start("jservo bench step");
    let f = jservo_core::bench::measure(&mut Clock, args.steps, |done, what| {
        progress.tick(Some(done), what)
    });
    progress.finish();
    if args.json {
        outln!("{}", step_json(&f));
    } else {
        print_steps(&f)?;
    }
    Ok(exit::OK)
}

/// The figures as the documented JSON object.
fn step_json(f: &StepFigures) -> serde_json::Value {
    let per: serde_json::Map<String, serde_json::Value> = f
        .at8
        .iter()
        .map(|(k, ns)| (k.to_string(), json!(ns)))
        .collect();
    json!({
        "joints": f.joints,
        "steps": f.steps,
        "ns_per_step": per,
        "command_path_ns": f.path_ns,
        "command_path_no_singularity_guard_ns": f.path_no_guard_ns,
        "command_path_at_a_singularity_ns": f.path_singular_ns,
        "servo_step_ns": f.servo_ns,
        "dense_stkf_ns": f.dense8,
        "dense_over_stkf": f.dense8 / f.stkf8,
        "velocity_form": {"block_ns": f.paper_block8, "dense_ns": f.paper_dense8,
                          "dense_over_block": f.paper_dense8 / f.paper_block8},
        "pose_6x7_filter": {"stkf_ns": f.pose_block, "dense_ns": f.pose_dense,
                            "dense_over_stkf": f.pose_dense / f.pose_block},
        "pose_6x7_servo_step_ns": f.pose_servo_ns,
        "scaling": f.scaling.iter().map(|(n, s, d)| json!({
            "joints": n, "stkf_ns": s, "dense_ns": d, "dense_over_stkf": d / s,
        })).collect::<Vec<_>>(),
    })
}

/// The figures for a human.
fn print_steps(f: &StepFigures) -> Result<()> {
    outln!("One step = estimator update + controller (DLS pseudo-inverse, rate limits).");
    outln!(
        "Median of {BATCHES} batches of {} steps; absolute figures vary with the machine.\n",
        f.steps
    );
    outln!("{:<22} {:>10}", "estimator (8 DOF)", "ns/step");
    for (kind, ns) in &f.at8 {
        outln!("{kind:<22} {ns:>10.0}");
    }
    outln!(
        "{:<22} {:>10.0}   (stkf + the whole command path: position limits, posture and limit \
         avoidance in the null space, singularity guard; {:.0} without the guard, {:.0} at the \
         singular home pose where the guard works every step)",
        "stkf + command path",
        f.path_ns,
        f.path_no_guard_ns,
        f.path_singular_ns
    );
    outln!(
        "{:<22} {:>10.0}   (the daemon's servo step: the above on a frame paired with the joints \
         at its capture time, plus the stamp-delay estimator)",
        "servo step (stkf)",
        f.servo_ns
    );
    outln!(
        "{:<22} {:>10.0}   ({:.1}x the stkf, which stores one row's covariance for every row)",
        "dense 27-state stkf",
        f.dense8,
        f.dense8 / f.stkf8
    );
    outln!(
        "{:<22} {:>10.0}   (the paper's velocity form: block {:.0} ns, dense {:.1}x)",
        "dense 24-state paper",
        f.paper_dense8,
        f.paper_block8,
        f.paper_dense8 / f.paper_block8
    );
    outln!(
        "{:<22} {:>10.0}   (the 6×7 pose task's filter, Anchored<6, 7>, + the controller's \
         inverse at 6 rows; the dense 48-state form: {:.0} ns, {:.1}x)",
        "stkf 6×7 pose filter",
        f.pose_block,
        f.pose_dense,
        f.pose_dense / f.pose_block
    );
    outln!(
        "{:<22} {:>10.0}   (the servo step in the pose task, Servo<7, 6>: the above on a frame \
         paired with the joints at its capture time, the orientation error through the chart, \
         limit avoidance, the stamp-delay estimator)",
        "pose servo step (stkf)",
        f.pose_servo_ns
    );
    outln!(
        "\n{:<8} {:>12} {:>12} {:>8}",
        "joints",
        "stkf ns",
        "dense ns",
        "ratio"
    );
    for (n, s, d) in f.scaling {
        outln!("{n:<8} {s:>12.0} {d:>12.0} {:>8.1}", d / s);
    }
    Ok(())
}
