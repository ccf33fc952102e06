//! `jservo sim`: the offline simulator at the command line.

use std::fs::File;
use std::io::{BufWriter, Write};

use anyhow::{Context, Result};
use jservo_daemon::offline::{self, SimSpec, StepRecord, Summary};
use jservo_plant::{kinematics::YOUBOT_JOINT_NAMES, YOUBOT_DOF};
use serde_json::json;

use crate::cli::{exit, SimArgs};
use crate::command::UsageError;

/// Builds the run's specification from the flags.
pub fn spec(args: &SimArgs) -> SimSpec {
    let scenario = args.scenario.into();
    let mut spec = SimSpec::paper(scenario, args.estimator);
    spec.rate_hz = args.rate;
    spec.duration_s = args.duration.unwrap_or(scenario.default_duration());
    spec.kp = args.kp.unwrap_or(scenario.default_kp());
    spec.feedforward = args.feedforward;
    spec.max_rate = args.max_rate;
    spec.nominal = args.nominal_model;
    spec.plant = args.plant.options(args.seed);
    if let Some(r) = args.filter_r {
        spec.kalman.r = r;
    }
    if let Some(p0) = args.filter_p0 {
        spec.kalman.p0 = p0;
    }
    if let Some(b) = args.filter_bound {
        spec.kalman.bound_factor = b;
    }
    spec
}

fn check_filter(spec: &SimSpec) -> Result<(), UsageError> {
    let k = &spec.kalman;
    if !(k.r > 0.0 && k.p0 > 0.0) {
        return Err(UsageError("--filter-r and --filter-p0 must be > 0".into()));
    }
    if !(k.bound_factor >= 1.0) {
        return Err(UsageError(
            "--filter-bound must be >= 1 (a multiple of P0)".into(),
        ));
    }
    Ok(())
}

/// CSV header matching [`write_row`].
fn header() -> String {
    let mut cols: Vec<String> = ["t", "xd", "yd", "zd", "x", "y", "z", "ex", "ey", "ez"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    cols.extend(YOUBOT_JOINT_NAMES.iter().map(|n| format!("q_{n}")));
    cols.extend(YOUBOT_JOINT_NAMES.iter().map(|n| format!("w_{n}")));
    for prefix in ["jhat", "j"] {
        for r in ["x", "y", "z"] {
            cols.extend((0..YOUBOT_DOF).map(|c| format!("{prefix}_{r}{c}")));
        }
    }
    cols.extend(["vx", "vy", "vz", "lambda", "trace_p"].map(String::from));
    cols.join(",")
}

fn write_row(out: &mut impl Write, r: &StepRecord) -> std::io::Result<()> {
    write!(out, "{}", r.t)?;
    let vectors = [&r.desired, &r.measured, &r.error];
    for v in vectors {
        write!(out, ",{},{},{}", v.x, v.y, v.z)?;
    }
    for v in r.q.iter().chain(r.omega.iter()) {
        write!(out, ",{v}")?;
    }
    for m in [&r.j_hat, &r.j_true] {
        for row in 0..3 {
            for c in 0..YOUBOT_DOF {
                write!(out, ",{}", m[(row, c)])?;
            }
        }
    }
    writeln!(
        out,
        ",{},{},{},{},{}",
        r.innovation.x, r.innovation.y, r.innovation.z, r.lambda, r.trace_p
    )
}

/// The run's results as the documented JSON object.
pub fn summary_json(spec: &SimSpec, s: &Summary) -> serde_json::Value {
    json!({
        "scenario": spec.scenario.as_str(),
        "estimator": spec.estimator.as_str(),
        "rate_hz": spec.rate_hz,
        "duration_s": spec.duration_s,
        "kp": spec.kp,
        "feedforward": spec.feedforward,
        "plant_model": spec.plant.model.as_str(),
        "nominal_model": spec.nominal.as_str(),
        "noise_m": spec.plant.noise_m,
        "sensor_yaw_deg": spec.plant.sensor_yaw_deg,
        "sensor_offset": spec.plant.sensor_offset,
        "delay_steps": spec.plant.delay_steps,
        "seed": spec.plant.seed,
        "final_error_m": s.final_error_m,
        "time_to_1mm_s": s.time_to_1mm_s,
        "rms_error_after_1s_m": s.rms_error_after_1s_m,
        "max_error_after_1s_m": s.max_error_after_1s_m,
        "jacobian_error_fro_max": s.jacobian_error_fro_max,
        "jacobian_error_fro_rms": s.jacobian_error_fro_rms,
        "jacobian_error_fro_final": s.jacobian_error_fro_final,
        "trace_p_max": s.trace_p_max,
        "lambda_max": s.lambda_max,
        "estimator_resets": s.estimator_resets,
        "estimator_updates": s.estimator_updates,
        "estimator_skips": s.estimator_skips,
        "joint_clamps": s.joint_clamps,
        "max_joint_rate": s.max_joint_rate,
        "rate_limited_steps": s.rate_limited_steps,
        "steps": s.steps,
        "diverged": s.diverged,
    })
}

fn print_human(spec: &SimSpec, s: &Summary) {
    println!(
        "{} with {} at {} Hz, Kp {}{}: {} steps ({:.2} s simulated)",
        spec.scenario.as_str(),
        spec.estimator,
        spec.rate_hz,
        spec.kp,
        if spec.feedforward {
            ", feed-forward"
        } else {
            ""
        },
        s.steps,
        s.steps as f64 / spec.rate_hz
    );
    if s.diverged {
        println!(
            "  DIVERGED: the tip error grew past {} m; the run was stopped there",
            offline::DIVERGENCE_ERROR_M
        );
    }
    println!("  final error          {:.3e} m", s.final_error_m);
    match s.time_to_1mm_s {
        Some(t) => println!("  within 1 mm after    {t:.3} s"),
        None => println!("  within 1 mm after    never (to the end)"),
    }
    println!(
        "  error after 1 s      rms {:.3e} m, max {:.3e} m",
        s.rms_error_after_1s_m, s.max_error_after_1s_m
    );
    println!(
        "  ‖J − Ĵ‖_F            rms {:.3e}, max {:.3e}, final {:.3e}",
        s.jacobian_error_fro_rms, s.jacobian_error_fro_max, s.jacobian_error_fro_final
    );
    println!(
        "  max trace P          {:.3e}   max λ {:.3e}",
        s.trace_p_max, s.lambda_max
    );
    println!(
        "  estimator            {} updates, {} skipped, {} resets",
        s.estimator_updates, s.estimator_skips, s.estimator_resets
    );
    println!(
        "  joints               {} clamps at limits, max rate {:.3}, {} rate-limited steps",
        s.joint_clamps, s.max_joint_rate, s.rate_limited_steps
    );
}

/// Runs `jservo sim`; returns the exit code.
pub fn run(args: &SimArgs) -> Result<u8> {
    let spec = spec(args);
    check_filter(&spec)?;
    let mut csv = match &args.out {
        Some(path) => {
            let file =
                File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
            let mut w = BufWriter::new(file);
            writeln!(w, "{}", header())?;
            Some(w)
        }
        None => None,
    };
    let outcome = offline::run(&spec, |r| match csv.as_mut() {
        Some(w) => write_row(w, r),
        None => Ok(()),
    })
    .map_err(|e| UsageError(e.to_string()))?;
    let summary = outcome.context("cannot write the CSV file")?;
    if let Some(mut w) = csv {
        w.flush().context("cannot write the CSV file")?;
    }
    if args.json {
        println!("{}", summary_json(&spec, &summary));
    } else {
        print_human(&spec, &summary);
    }
    Ok(if summary.diverged {
        exit::DIVERGED
    } else {
        exit::OK
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_row_have_the_same_width() {
        let cols = header().split(',').count();
        assert_eq!(cols, 10 + 2 * YOUBOT_DOF + 2 * 3 * YOUBOT_DOF + 5);
        let spec = SimSpec::paper(
            jservo_daemon::offline::Scenario::Regulation,
            jservo_daemon::estimator::EstimatorKind::Stkf,
        );
        let mut rows = Vec::new();
        let mut short = spec.clone();
        short.duration_s = 0.003;
        offline::run(&short, |r| write_row(&mut rows, r))
            .unwrap()
            .unwrap();
        let text = String::from_utf8(rows).unwrap();
        assert_eq!(text.lines().count(), 3);
        for line in text.lines() {
            assert_eq!(line.split(',').count(), cols);
        }
    }
}
