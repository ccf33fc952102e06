//! `jservo sim`: the offline simulator at the command line.

use std::io::{BufWriter, Write};

use anyhow::{Context, Result};
use jservo_core::estimator::EstimatorKind;
use jservo_core::health::Health;
use jservo_core::human::{si, sig};
use jservo_core::offline::{self, Scenario, SimSpec, StepRecord, Summary};
use jservo_core::task::TaskKind;
use jservo_model::Kinematics;
use jservo_wire::outln;
use serde_json::json;

use crate::cli::{exit, SimArgs};
use crate::command::progress::Progress;
use crate::command::recording::SimRecording;
use crate::command::{columns, UsageError};

/// The innovation's unit in the CSV: the anchored filters compare positions, the velocity-form
/// ones velocities.
fn innovation_unit(kind: EstimatorKind) -> &'static str {
    match kind {
        EstimatorKind::StkfPaper | EstimatorKind::Broyden => "m_per_s",
        EstimatorKind::Stkf | EstimatorKind::Kf | EstimatorKind::Model => "m",
    }
}

/// Writes one row in the order of [`columns::header`].
fn write_row<const N: usize>(out: &mut impl Write, r: &StepRecord<N>) -> std::io::Result<()> {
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
            for v in m.row(row).iter() {
                write!(out, ",{v}")?;
            }
        }
    }
    writeln!(
        out,
        ",{},{},{},{},{}",
        r.innovation.x, r.innovation.y, r.innovation.z, r.lambda, r.trace_p
    )
}

/// Where a run's steps go besides the summary: the CSV (`--out`) and the recording
/// (`--record`), for any robot.
struct Outputs {
    csv: Option<BufWriter<jservo_wire::files::AtomicFile>>,
    recording: Option<SimRecording>,
}

impl Outputs {
    /// Opens what `args` asks for, for `robot`'s joints.
    fn open(args: &SimArgs, robot: &RobotInfo, estimator: EstimatorKind) -> Result<Outputs> {
        let names: Vec<&str> = robot.joints.iter().map(String::as_str).collect();
        let csv = match &args.out {
            Some(path) => {
                // Written beside the name and renamed over it at the end: a symlink at the
                // name is replaced, never written through, and a run that fails leaves no
                // half file.
                let file = jservo_wire::files::AtomicFile::create(path, 0o644)?;
                let mut w = BufWriter::new(file);
                let joints = columns::joints(&names, &robot.units);
                let header = columns::header(&joints, innovation_unit(estimator));
                writeln!(w, "{}", header.join(","))?;
                Some(w)
            }
            None => None,
        };
        let recording = match &args.record {
            Some(path) => Some(SimRecording::create(path, args, &names, &robot.units)?),
            None => None,
        };
        Ok(Outputs { csv, recording })
    }

    /// One step to each.
    fn step<const N: usize>(&mut self, r: &StepRecord<N>) -> std::io::Result<()> {
        if let Some(rec) = self.recording.as_mut() {
            rec.step(r);
        }
        match self.csv.as_mut() {
            Some(w) => write_row(w, r),
            None => Ok(()),
        }
    }

    /// Finishes the files (the CSV is renamed into place only now).
    fn finish(self) -> Result<()> {
        if let Some(w) = self.csv {
            w.into_inner()
                .map_err(|e| anyhow::anyhow!("cannot write the CSV file: {}", e.error()))?
                .commit()?;
        }
        if let Some(rec) = self.recording {
            eprintln!("jservo sim: {}", rec.finish()?);
        }
        Ok(())
    }
}

/// What a summary says about the robot: its models' names and its joints' names and units.
pub struct RobotInfo {
    /// The simulated robot.
    pub plant: String,
    /// The model the controller believes in.
    pub nominal: String,
    /// Joint names, in joint-vector order.
    pub joints: Vec<String>,
    /// Joint units (`m` or `rad`).
    pub units: Vec<&'static str>,
}

impl RobotInfo {
    /// The youBot models of `spec`.
    pub fn youbot(spec: &SimSpec) -> RobotInfo {
        let model = spec.nominal.build();
        RobotInfo {
            plant: spec.plant.model.as_str().to_owned(),
            nominal: spec.nominal.as_str().to_owned(),
            joints: model
                .joint_names()
                .iter()
                .map(|n| (*n).to_owned())
                .collect(),
            units: model.joint_units().to_vec(),
        }
    }
}

/// The run's results as the documented JSON object.
pub fn summary_json(spec: &SimSpec, robot: &RobotInfo, s: &Summary) -> serde_json::Value {
    let mut doc = json!({
        "scenario": spec.scenario.as_str(),
        "estimator": spec.estimator.as_str(),
        "rate_hz": spec.rate_hz,
        "duration_s": spec.duration_s,
        "kp": spec.kp,
        "feedforward": spec.feedforward,
        "settle_s": s.settle_s,
        "plant_model": robot.plant,
        "nominal_model": robot.nominal,
        "joints": robot.joints,
        "noise_m": spec.plant.noise_m,
        "sensor_yaw_deg": spec.plant.sensor_yaw_deg,
        "sensor_offset": spec.plant.sensor_offset,
        "delay_steps": spec.plant.delay_steps,
        "sensor_rate_hz": spec.plant.sensor_rate_hz,
        "sensor_latency_ms": spec.plant.sensor_latency_s * 1e3,
        "sensor_jitter_ms": spec.plant.sensor_jitter_s * 1e3,
        "sensor_stamps_late_ms": spec.plant.stamp_late_s * 1e3,
        "outlier_prob": spec.plant.outlier_prob,
        "dropout_prob": spec.plant.dropout_prob,
        "actuator_tau_ms": spec.plant.actuator_tau_s * 1e3,
        "encoder_noise_rad": spec.plant.encoder_noise_rad,
        "ideal_drives": spec.plant.ideal_drives,
        "sensor_noise_m": if spec.anchored.adapt_sigma { json!("auto") } else { json!(spec.anchored.sigma) },
        "stamp_latency_ms": spec.stamp_latency_s * 1e3,
        "posture_gain": spec.posture_gain,
        "limit_gain": spec.limit_gain,
        "speed_damping": spec.speed_damping,
        "singularity_band": spec.singularity.to_string(),
        "singularity_source": spec.singularity_source.as_str(),
        "excite_s": spec.excite_s,
        "seed": spec.plant.seed,
    });
    let results = json!({
        "error_m": s.error_m,
        "steady_rms_error_m": s.steady_rms_error_m,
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
        "estimator_rejections": s.estimator_rejections,
        "frames_dropped": s.frames_dropped,
        "estimator_health": s.estimator_health.as_str(),
        "unhealthy_s": s.unhealthy_s,
        "sensor_sigma_m": s.sensor_sigma_m,
        "stamp_delay_estimate_ms": s.stamp_delay_estimate_ms,
        "joint_clamps": s.joint_clamps,
        "min_limit_distance": s.min_limit_distance.map(|(d, _)| d),
        "min_limit_joint": s.min_limit_distance.map(|(_, j)| robot.joints[j].as_str()),
        "joint_limited": s.joint_limited,
        "max_joint_rate": s.max_joint_rate,
        "rate_limited_steps": s.rate_limited_steps,
        "singularity_slowed_steps": s.singularity_steps.0,
        "singularity_halted_steps": s.singularity_steps.1,
        "min_sigma_watched": s.min_sigma.0,
        "min_sigma_true": s.min_sigma.1,
        "task": spec.task.as_str(),
        "orientation_error_rad": s.orientation_error_rad,
        "steady_rms_orientation_rad": s.steady_rms_orientation_rad,
        "steps": s.steps,
        "diverged": s.diverged,
        "progress": s.progress.0.as_str(),
        "progress_cause": s.progress.1.as_str(),
        // Judged on a point goal only (null on a path).
        "converged": (s.progress.0 != jservo_core::progress::Progress::NotJudged)
            .then_some(!s.diverged && s.progress.0 == jservo_core::progress::Progress::Reached),
        "faults": crate::command::recording::faults_json(&s.faults),
    });
    for (k, v) in results.as_object().expect("an object") {
        doc[k] = v.clone();
    }
    doc
}

/// The summary's line on a goal that did not converge (None when it did, or on a path).
fn convergence_line(s: &Summary) -> Option<String> {
    use jservo_core::progress::Progress;
    let (progress, cause) = s.progress;
    match progress {
        Progress::Moving => Some(
            "  not converged yet: the error was still shrinking at the end; a longer --duration \
             would tell"
                .to_owned(),
        ),
        Progress::Stalled | Progress::Diverging => Some(format!(
            "  NOT CONVERGED: at the end the tip error {} (likely cause: {cause}); {}",
            if progress == Progress::Diverging {
                "was growing"
            } else {
                "had stopped shrinking"
            },
            cause.advice()
        )),
        Progress::Reached | Progress::NotJudged => None,
    }
}

fn print_human(spec: &SimSpec, robot: &RobotInfo, s: &Summary) -> Result<()> {
    let kp = if spec.kp.iter().all(|k| *k == spec.kp[0]) {
        spec.kp[0].to_string()
    } else {
        format!("{:?}", spec.kp)
    };
    outln!(
        "{} of {} with {} at {} Hz, Kp {}{}: {} steps ({:.2} s simulated)",
        spec.scenario.as_str(),
        robot.plant,
        spec.estimator,
        spec.rate_hz,
        kp,
        if spec.feedforward {
            ", feed-forward"
        } else {
            ""
        },
        s.steps,
        s.steps as f64 / spec.rate_hz
    );
    if spec.scenario == Scenario::Tracking && !spec.feedforward {
        outln!(
            "  hint: {}; drop `--feedforward off` to remove the lag",
            jservo_core::controller::TRAILING_HINT
        );
    }
    if s.diverged {
        outln!(
            "  DIVERGED: the tip error grew past {} m; the run was stopped there",
            offline::DIVERGENCE_ERROR_M
        );
    }
    if let Some(line) = convergence_line(s) {
        outln!("{line}");
    }
    if !s.faults.is_empty() {
        outln!(
            "  faults (the daemon's rules): {}",
            crate::command::recording::faults_text(&s.faults)
        );
    }
    if s.estimator_health != Health::Ok {
        outln!(
            "  UNHEALTHY estimator at the end: {} ({:.1} s unhealthy in all); see `jservo sim \
             --help`",
            s.estimator_health,
            s.unhealthy_s
        );
    } else if s.unhealthy_s > 0.0 {
        outln!(
            "  estimator was unhealthy for {:.1} s (healthy at the end)",
            s.unhealthy_s
        );
    }
    outln!("  final error          {}", si(s.error_m, "m"));
    if let Some(o) = s.orientation_error_rad {
        outln!(
            "  final turn error     {} rad (the pose task's orientation)",
            sig(o, 3)
        );
    }
    if let Some(o) = s.steady_rms_orientation_rad {
        outln!(
            "  steady rms turn      {} rad (from {} s to the end)",
            sig(o, 3),
            s.settle_s
        );
    }
    match s.steady_rms_error_m {
        Some(rms) => outln!(
            "  steady rms error     {} (from {} s to the end)",
            si(rms, "m"),
            s.settle_s
        ),
        None => outln!(
            "  steady rms error     - (the run is shorter than {} s)",
            s.settle_s
        ),
    }
    match s.time_to_1mm_s {
        Some(t) => outln!("  within 1 mm after    {t:.3} s"),
        None => outln!("  within 1 mm after    never (to the end)"),
    }
    outln!(
        "  error after 1 s      rms {}, max {}",
        si(s.rms_error_after_1s_m, "m"),
        si(s.max_error_after_1s_m, "m")
    );
    outln!(
        "  ‖J − Ĵ‖_F            rms {}, max {}, final {} (m per unit of joint motion)",
        sig(s.jacobian_error_fro_rms, 3),
        sig(s.jacobian_error_fro_max, 3),
        sig(s.jacobian_error_fro_final, 3)
    );
    outln!(
        "  max trace P          {}   max λ {} (λ: the STKF's fading factor, 1 = none)",
        sig(s.trace_p_max, 3),
        sig(s.lambda_max, 3)
    );
    outln!(
        "  estimator            {} updates, {} skipped, {} resets",
        s.estimator_updates,
        s.estimator_skips,
        s.estimator_resets
    );
    outln!(
        "  joints               {} clamps at limits, max rate {:.3} (rad/s or m/s), {} \
         rate-limited steps",
        s.joint_clamps,
        s.max_joint_rate,
        s.rate_limited_steps
    );
    if let Some((d, j)) = s.min_limit_distance {
        outln!(
            "  closest to a limit   {} came within {:.4} {} of a position limit",
            robot.joints[j],
            d,
            robot.units[j]
        );
    }
    Ok(())
}

/// What watches a run's steps besides the summary and the files of `--out` and `--record`:
/// the progress line, the Python package's arrays.
pub trait Watch {
    /// One step (the start-up excitation's too, at negative task times).
    fn step<const N: usize>(&mut self, r: &StepRecord<N>) -> std::io::Result<()>;
}

/// A finished run: what was simulated, on which robot, and the results.
pub struct Run {
    /// The run's specification, with the defaults filled in.
    pub spec: SimSpec,
    /// The robot's names.
    pub robot: RobotInfo,
    /// The end-of-run figures.
    pub summary: Summary,
}

impl Run {
    /// The summary as `jservo sim --json` prints it.
    pub fn json(&self) -> serde_json::Value {
        summary_json(&self.spec, &self.robot, &self.summary)
    }
}

/// Runs the simulation `args` describe, each step to `watch` and to the files `--out` and
/// `--record` ask for; a refused setting is a [`UsageError`].
pub fn simulate<W: Watch>(args: &SimArgs, watch: &mut W) -> Result<Run> {
    if args.description.robot_model.is_some() {
        return urdf::simulate(args, watch);
    }
    if args.control.task == TaskKind::Pose {
        return Err(UsageError(
            "--task pose needs a robot model with orientations, which the built-in youBot \
             models have not: give --robot-model FILE.urdf --tip-link LINK (e.g. \
             plant/robots/youbot.urdf)"
                .into(),
        )
        .into());
    }
    if args.path == Some(crate::cli::PathArg::Circle) {
        return Err(UsageError(
            "--path circle is another robot's (--robot-model): the built-in youBot follows \
             the paper's path"
                .into(),
        )
        .into());
    }
    let spec = args.spec().map_err(UsageError)?;
    let robot = RobotInfo::youbot(&spec);
    let mut outputs = Outputs::open(args, &robot, spec.estimator)?;
    let outcome = offline::run(&spec, |r| {
        watch.step(r)?;
        outputs.step(r)
    })
    .map_err(|e| UsageError(e.to_string()))?;
    let summary = outcome.context("cannot write the CSV file")?;
    outputs.finish()?;
    Ok(Run {
        spec,
        robot,
        summary,
    })
}

/// The progress line of a run, as a [`Watch`].
struct Ticker {
    progress: Progress,
    total_s: f64,
    excite_s: f64,
}

impl Watch for Ticker {
    fn step<const N: usize>(&mut self, r: &StepRecord<N>) -> std::io::Result<()> {
        let done = (r.t + self.excite_s) / self.total_s;
        self.progress.tick(Some(done), "simulated time");
        Ok(())
    }
}

/// Runs `jservo sim`; returns the exit code.
pub fn run(args: &SimArgs) -> Result<u8> {
    // The run's length for the progress line, from the same settings (a refused one is
    // reported by `simulate`).
    let (total_s, excite_s) = match args.base_spec() {
        Ok(s) => (s.duration_s + s.excite_s, s.excite_s),
        Err(_) => (1.0, 0.0),
    };
    let mut ticker = Ticker {
        progress: Progress::start("jservo sim"),
        total_s,
        excite_s,
    };
    let run = simulate(args, &mut ticker)?;
    ticker.progress.finish();
    report(args, &run)
}

/// Prints the summary as asked; the exit code.
fn report(args: &SimArgs, run: &Run) -> Result<u8> {
    if args.json {
        outln!("{}", run.json());
    } else {
        print_human(&run.spec, &run.robot, &run.summary)?;
    }
    Ok(
        if run.summary.diverged || run.summary.progress.0.failing() {
            exit::DIVERGED
        } else {
            exit::OK
        },
    )
}

/// `jservo sim --robot-model FILE.urdf`: any serial arm, at its own joint count.
pub(crate) mod urdf {
    use anyhow::Result;
    use jservo_core::offline::arm;
    use jservo_core::offline::{self, SimSpec};
    use jservo_core::task::TaskKind;
    use jservo_flags::Described;
    use jservo_model::chain::ChainModel;
    use jservo_model::joints::{at_joints, AtJoints};
    use jservo_model::{JointVector, Kinematics};

    use super::{Outputs, RobotInfo, Run, Watch};
    use crate::cli::SimArgs;
    use crate::command::UsageError;
    use anyhow::Context;

    pub fn simulate<W: Watch>(args: &SimArgs, watch: &mut W) -> Result<Run> {
        let robot = args
            .description
            .load()
            .map_err(UsageError)?
            .expect("called with --robot-model");
        struct Go<'a, W>(&'a SimArgs, &'a Described, &'a mut W);
        impl<W: Watch> AtJoints for Go<'_, W> {
            type Output = Result<Run>;
            fn at<const N: usize>(self) -> Result<Run> {
                go::<N, W>(self.0, self.1, self.2)
            }
        }
        at_joints(robot.chain.dof(), Go(args, &robot, watch)).expect("load() checked the count")
    }

    fn go<const N: usize, W: Watch>(
        args: &SimArgs,
        robot: &Described,
        watch: &mut W,
    ) -> Result<Run> {
        let arm = prepare::<N>(args, robot)?;
        warn_about_start(&arm);
        let Arm {
            spec,
            model,
            q0,
            robot,
        } = arm;
        let mut outputs = Outputs::open(args, &robot, spec.estimator)?;
        let nominal: std::sync::Arc<dyn Kinematics<N>> = std::sync::Arc::new(model.clone());
        let observe = |r: &offline::StepRecord<N>| {
            watch.step(r)?;
            outputs.step(r)
        };
        let plant = Box::new(model);
        let outcome = match spec.task {
            TaskKind::Position => offline::run_for::<N, 3, _>(&spec, plant, nominal, &q0, observe),
            TaskKind::Pose => offline::run_for::<N, 6, _>(&spec, plant, nominal, &q0, observe),
        }
        .map_err(|e| UsageError(e.to_string()))?;
        let summary = outcome.context("cannot write the CSV file")?;
        outputs.finish()?;
        Ok(Run {
            spec,
            robot,
            summary,
        })
    }

    /// A run of `args` on another robot, ready: its specification (with the default target,
    /// path and orientation filled in), its model, its start and what the summary says of it.
    /// `jservo replay` rebuilds a recorded run from the same.
    pub struct Arm<const N: usize> {
        pub spec: SimSpec,
        pub model: ChainModel<N>,
        pub q0: JointVector<N>,
        pub robot: RobotInfo,
    }

    /// The run `args` asks for on `robot`, or why not.
    pub fn prepare<const N: usize>(args: &SimArgs, robot: &Described) -> Result<Arm<N>> {
        let mut spec = args.base_spec().map_err(UsageError)?;
        let q0 = robot
            .start::<N>(args.plant.start.as_ref())
            .map_err(UsageError)?;
        let model = robot.model::<N>();
        let choices = args.arm_choices();
        arm::for_arm(&mut spec, &model, &q0, &choices).map_err(UsageError)?;
        let joints = model
            .chain()
            .joints
            .iter()
            .map(|j| j.name.clone())
            .collect();
        let units = model.chain().joints.iter().map(|j| j.kind.unit()).collect();
        let robot = RobotInfo {
            plant: robot.name.clone(),
            nominal: robot.name.clone(),
            joints,
            units,
        };
        Ok(Arm {
            spec,
            model,
            q0,
            robot,
        })
    }

    /// Notes on the start (an arm that cannot move its tip in 3 directions, a start near a
    /// singularity), on stderr.
    fn warn_about_start<const N: usize>(arm: &Arm<N>) {
        for note in arm::start_notes(&arm.spec, &arm.model, &arm.q0, &arm.robot.plant) {
            eprintln!("jservo sim: {note}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_row_have_the_same_width() {
        let spec0 = SimSpec::paper(
            jservo_core::offline::Scenario::Regulation,
            jservo_core::estimator::EstimatorKind::Stkf,
        );
        let robot = RobotInfo::youbot(&spec0);
        let names: Vec<&str> = robot.joints.iter().map(String::as_str).collect();
        let cols = columns::header(&columns::joints(&names, &robot.units), "m").len();
        let n = names.len();
        assert_eq!(cols, 10 + 2 * n + 2 * 3 * n + 5);
        let spec = SimSpec::paper(
            jservo_core::offline::Scenario::Regulation,
            jservo_core::estimator::EstimatorKind::Stkf,
        );
        let mut rows = Vec::new();
        let mut short = spec.clone();
        short.duration_s = 0.003;
        short.excite_s = 0.002;
        offline::run(&short, |r| write_row(&mut rows, r))
            .unwrap()
            .unwrap();
        let text = String::from_utf8(rows).unwrap();
        // The excitation's steps are written too (with negative task times).
        assert_eq!(text.lines().count(), 5);
        assert!(text.starts_with('-'), "{text}");
        for line in text.lines() {
            assert_eq!(line.split(',').count(), cols);
        }
    }
}
