//! `jservo record`, `jservo replay` and `jservo sim --record`: recordings written and read.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use clap::Parser;
use jservo_core::estimator::{EstimatorKind, FilterChange};
use jservo_core::human::si;
use jservo_core::offline::StepRecord;
use jservo_core::supervisor::{Change, ControlMsg};
use jservo_flags::{JservodArgs, LoopParts, WithLoop};
use jservo_record::channels::Topic;
use jservo_record::codec::{self, encode_step};
use jservo_record::file::{self, Recording, Writer};
use jservo_record::replay::{Controls, ReplayError, ReplayReport, Replayer, Rms};
use jservo_record::{rows_of, Step, Truth};
use jservo_wire::control::Request;
use jservo_wire::outln;
use serde_json::{json, Value};

use crate::cli::{exit, RecordArgs, ReplayArgs, SimArgs};
use crate::command::link::Link;
use crate::command::progress::Progress;
use crate::command::{Exit, UsageError};

/// `jservo sim --record`: the offline loop's steps, written as the daemon writes them.
pub struct SimRecording {
    writer: Writer,
    path: std::path::PathBuf,
    buf: String,
    steps: u64,
    error: Option<String>,
}

impl SimRecording {
    /// A new file at `path` for the run of `args` on the robot whose joints are `names`, in
    /// `units`.
    pub fn create(
        path: &Path,
        args: &SimArgs,
        names: &[&str],
        units: &[&str],
    ) -> Result<SimRecording> {
        let f = file::create(path).map_err(|e| UsageError(format!("--record: {e}")))?;
        let config = codec::encode_config("sim", &args.to_flags(), "sim", names, units, args.rate);
        let writer = Writer::create(f, &config, 0).map_err(|e| anyhow!("{e}"))?;
        Ok(SimRecording {
            writer,
            path: path.to_owned(),
            buf: String::with_capacity(4096),
            steps: 0,
            error: None,
        })
    }

    /// Writes one step.
    pub fn step<const N: usize>(&mut self, r: &StepRecord<N>) {
        let step = Step {
            step: r.k,
            epoch: 1,
            deadline_ns: r.now_ns,
            wake_ns: r.now_ns,
            done_ns: r.now_ns,
            reading: Some(r.reading),
            command: r.output.command,
            fresh: r.output.fresh,
            status: r.status,
            j_hat: rows_of(&r.j_hat),
            innovation: r.innovation.into(),
            timing: None,
            truth: Some(Truth {
                tip: r.true_tip.into(),
                jacobian: rows_of(&r.j_true),
            }),
        };
        let SimRecording {
            writer,
            buf,
            error,
            steps,
            ..
        } = self;
        encode_step(&step, buf, |topic, msg| {
            if error.is_none() {
                if let Err(e) = writer.write(topic, step.wake_ns, msg) {
                    *error = Some(e.to_string());
                }
            }
        });
        *steps += 1;
    }

    /// Ends the file; says what it holds.
    pub fn finish(self) -> Result<String> {
        if let Some(e) = self.error {
            return Err(anyhow!("cannot write {}: {e}", self.path.display()));
        }
        let meta = BTreeMap::from([
            ("steps".to_owned(), self.steps.to_string()),
            ("first_step".to_owned(), "0".to_owned()),
            (
                "last_step".to_owned(),
                self.steps.saturating_sub(1).to_string(),
            ),
            ("dropped".to_owned(), "0".to_owned()),
        ]);
        self.writer.finish(meta).map_err(|e| anyhow!("{e}"))?;
        let size = std::fs::metadata(&self.path).map_or(0, |m| m.len());
        Ok(format!(
            "recorded {} steps to {} ({:.1} MB)",
            self.steps,
            self.path.display(),
            size as f64 / 1e6
        ))
    }
}

/// The request that ends the running recording.
const STOP_RECORDING: Request = Request::Record {
    file: None,
    seconds: 0.0,
};

/// `jservo record`: asks the daemon to record, waits for the file to be finished.
pub fn record(args: &RecordArgs) -> Result<u8> {
    let link = Link::new(&args.robot.robot)?;
    // Ctrl-C from here on ends the recording and still finishes the file.
    let interrupted = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&interrupted))?;
    }
    let done = record_until(&link, args, &interrupted, true)?;
    if args.json {
        outln!("{}", done.json());
    } else {
        let get = |k: &str| done.summary.get(k).cloned().unwrap_or_else(|| "?".into());
        outln!(
            "recorded {} steps (steps {}..={}) to {}: {:.1} MB, {} records dropped, writer CPU \
             {} s",
            get("steps"),
            get("first_step"),
            get("last_step"),
            done.file.display(),
            done.bytes as f64 / 1e6,
            get("dropped"),
            get("writer_cpu_s")
        );
    }
    Ok(exit::OK)
}

/// A finished recording: the file, what its summary says, its size.
pub struct Recorded {
    /// The file, absolute.
    pub file: std::path::PathBuf,
    /// The `jservo.summary` metadata the daemon wrote at the end.
    pub summary: BTreeMap<String, String>,
    /// Its size, bytes.
    pub bytes: u64,
}

impl Recorded {
    /// As `jservo record --json` prints it.
    pub fn json(&self) -> Value {
        let get = |k: &str| self.summary.get(k).cloned().unwrap_or_else(|| "?".into());
        json!({
            "file": self.file,
            "steps": get("steps").parse::<u64>().ok(),
            "first_step": get("first_step").parse::<u64>().ok(),
            "last_step": get("last_step").parse::<u64>().ok(),
            "dropped": get("dropped").parse::<u64>().ok(),
            "file_bytes": self.bytes,
            "writer_cpu_s": get("writer_cpu_s").parse::<f64>().ok(),
        })
    }
}

/// Asks the daemon behind `link` to record `args.duration` seconds into `args.file` and
/// waits for the finished file; `interrupted` becoming true ends the recording early (the
/// file is still finished). `progress`: the progress line on a terminal.
pub fn record_until(
    link: &Link,
    args: &RecordArgs,
    interrupted: &AtomicBool,
    progress: bool,
) -> Result<Recorded> {
    let abs = std::path::absolute(&args.file)?;
    if abs.exists() {
        return Err(UsageError(format!(
            "{} exists: choose a new file name (a recording never overwrites a file)",
            abs.display()
        ))
        .into());
    }
    let text = abs
        .to_str()
        .ok_or_else(|| UsageError(format!("{} is not valid UTF-8", abs.display())))?;
    let resp = link.request(&Request::Record {
        file: Some(text.to_owned()),
        seconds: args.duration,
    })?;
    if !resp.accepted() {
        return Err(Exit::new(exit::FAILED, format!("rejected: {}", resp.message())).into());
    }
    let start = Instant::now();
    // The daemon ends the file with the first step at or after the duration; give its writer
    // time to catch up (generously: these VMs stall).
    let give_up = Duration::from_secs_f64(args.duration) + Duration::from_secs(30);
    let mut progress = progress.then(|| Progress::start("jservo record"));
    let mut stop_sent = false;
    let summary = loop {
        if file::is_complete_file(&abs) {
            if let Some(s) = Recording::open(&abs).ok().and_then(|r| r.summary()) {
                break s;
            }
        }
        if interrupted.load(Ordering::Relaxed) && !stop_sent {
            // Ctrl-C: end the recording now; the file is finished, nothing is lost.
            stop_sent = true;
            let _ = link.request(&STOP_RECORDING);
        }
        if link.status().is_ok_and(|st| st.recording == 2) {
            // A write failed (a full disk, an I/O error): the daemon ended the recording and
            // counted what reached the disk.
            let why = link
                .request(&STOP_RECORDING)
                .map(|r| r.message().to_owned())
                .unwrap_or_else(|e| format!("(the daemon did not say why: {e:#})"));
            return Err(Exit::new(exit::FAILED, format!("the recording failed: {why}")).into());
        }
        if link.status().is_err() && !file::is_complete_file(&abs) {
            // The daemon is gone (or its loop stopped): the file will not be finished.
            return Err(Exit::new(
                exit::FAILED,
                format!(
                    "jservod stopped before the recording was finished; {} holds what was \
                     written (`jservo plot` reads it to its last whole chunk)",
                    abs.display()
                ),
            )
            .into());
        }
        if start.elapsed() > give_up {
            return Err(Exit::new(
                exit::TIMEOUT,
                format!(
                    "the recording {} was not finished within {} s (is jservod still running?)",
                    abs.display(),
                    give_up.as_secs()
                ),
            )
            .into());
        }
        if let Some(p) = progress.as_mut() {
            p.tick(
                Some((start.elapsed().as_secs_f64() / args.duration).min(1.0)),
                "recording",
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    if let Some(p) = progress {
        p.finish();
    }
    let bytes = std::fs::metadata(&abs).map_or(0, |m| m.len());
    Ok(Recorded {
        file: abs,
        summary,
        bytes,
    })
}

#[derive(Parser)]
#[command(no_binary_name = true)]
struct DaemonArgv {
    #[command(flatten)]
    args: JservodArgs,
}

#[derive(Parser)]
#[command(no_binary_name = true)]
struct SimArgv {
    #[command(flatten)]
    args: SimArgs,
}

/// Pass 2, on the loop the recording's configuration describes (with `estimator` instead of
/// the recorded one): the report, and the recorded estimator.
fn replay_on_recorded_loop(
    rec: &Recording,
    config: &Value,
    estimator: Option<EstimatorKind>,
    overrides: Vec<ControlMsg>,
    controls: Controls,
) -> Result<(ReplayReport, EstimatorKind)> {
    let argv: Vec<String> = config["argv"]
        .as_array()
        .ok_or_else(|| anyhow!("the recording's configuration has no flags (`argv`)"))?
        .iter()
        .map(|v| v.as_str().unwrap_or_default().to_owned())
        .collect();
    let bad = |e: clap::Error| anyhow!("the recording's flags do not parse here: {e}");
    match config["source"].as_str() {
        Some("jservod") => {
            let mut a = DaemonArgv::try_parse_from(&argv).map_err(bad)?.args;
            let recorded = a.daemon.control.estimator;
            if let Some(e) = estimator {
                a.daemon.control.estimator = e;
            }
            struct OnLoop<'a> {
                rec: &'a Recording,
                overrides: Vec<ControlMsg>,
                controls: Controls,
            }
            impl WithLoop for OnLoop<'_> {
                type Output = Result<ReplayReport>;
                fn run<const N: usize, const M: usize>(
                    self,
                    parts: LoopParts<N, M>,
                ) -> Self::Output {
                    let build = Box::new(move |epoch, started| parts.supervisor(epoch, started));
                    feed(
                        self.rec,
                        Replayer::new(build, self.overrides, self.controls),
                    )
                }
            }
            let work = OnLoop {
                rec,
                overrides,
                controls,
            };
            let report = a
                .with_loop(work)
                .map_err(|e| anyhow!("the recorded loop cannot be rebuilt here: {e}"))??;
            Ok((report, recorded))
        }
        Some("sim") => {
            let mut a = SimArgv::try_parse_from(&argv).map_err(bad)?.args;
            let recorded = a.control.estimator;
            if let Some(e) = estimator {
                a.control.estimator = e;
            }
            let report = if a.description.robot_model.is_some() {
                replay_sim_arm(rec, &a, overrides, controls)?
            } else {
                let spec = a.spec().map_err(|e| anyhow!("{e}"))?;
                let sup = jservo_core::offline::supervisor(&spec).map_err(|e| anyhow!("{e}"))?;
                let build = Box::new(move |_, _| sup);
                feed(rec, Replayer::new(build, overrides, controls))?
            };
            Ok((report, recorded))
        }
        other => Err(anyhow!(
            "the recording's source is {other:?}: replay knows `jservod` and `sim`"
        )),
    }
}

/// A `jservo sim --robot-model` recording replayed: the arm is loaded from the recorded path
/// and the run prepared from the recorded flags as `sim` prepared it.
fn replay_sim_arm(
    rec: &Recording,
    args: &SimArgs,
    overrides: Vec<ControlMsg>,
    controls: Controls,
) -> Result<ReplayReport> {
    use jservo_core::offline::supervisor_for;
    use jservo_core::task::TaskKind;
    use jservo_model::joints::{at_joints, AtJoints};
    let robot = args
        .description
        .load()
        .map_err(|e| UsageError(format!("the recorded robot: {e}")))?
        .expect("a --robot-model recording");
    struct Go<'a> {
        rec: &'a Recording,
        args: &'a SimArgs,
        robot: &'a jservo_flags::Described,
        overrides: Vec<ControlMsg>,
        controls: Controls,
    }
    impl AtJoints for Go<'_> {
        type Output = Result<ReplayReport>;
        fn at<const N: usize>(self) -> Result<ReplayReport> {
            let arm = crate::command::sim::urdf::prepare::<N>(self.args, self.robot)?;
            let nominal: std::sync::Arc<dyn jservo_model::Kinematics<N>> =
                std::sync::Arc::new(arm.model);
            let e = |e: jservo_core::offline::SimError| anyhow!("{e}");
            match arm.spec.task {
                TaskKind::Position => {
                    let sup = supervisor_for::<N, 3>(&arm.spec, nominal, &arm.q0).map_err(e)?;
                    let build = Box::new(move |_, _| sup);
                    feed(
                        self.rec,
                        Replayer::new(build, self.overrides, self.controls),
                    )
                }
                TaskKind::Pose => {
                    let sup = supervisor_for::<N, 6>(&arm.spec, nominal, &arm.q0).map_err(e)?;
                    let build = Box::new(move |_, _| sup);
                    feed(
                        self.rec,
                        Replayer::new(build, self.overrides, self.controls),
                    )
                }
            }
        }
    }
    let go = Go {
        rec,
        args,
        robot: &robot,
        overrides,
        controls,
    };
    at_joints(robot.chain.dof(), go).expect("load() checked the count")
}

/// Every message of `rec` to `replayer`, with progress.
fn feed<const N: usize, const M: usize>(
    rec: &Recording,
    mut replayer: Replayer<N, M>,
) -> Result<ReplayReport> {
    let mut progress = Progress::start("jservo replay");
    rec.for_each(|t, _, v| -> Result<()> {
        replayer.message(t, v).map_err(replay_error)?;
        if t == Topic::Input {
            progress.tick(None, "steps replayed");
        }
        Ok(())
    })?;
    progress.finish();
    Ok(replayer.report())
}

/// A message that does not decode: the replay failed while running (exit 1).
fn replay_error(e: ReplayError) -> anyhow::Error {
    anyhow!(e)
}

/// Faults as JSON: `[{"kind": ..., "step": ...}]`.
pub fn faults_json(faults: &[(jservo_core::faults::FaultKind, u64)]) -> Value {
    Value::Array(
        faults
            .iter()
            .map(|(k, step)| json!({"kind": k.as_str(), "step": step}))
            .collect(),
    )
}

/// Faults for people: `none`, or `plant-lost at step 120, e-stop at step 900`.
pub fn faults_text(faults: &[(jservo_core::faults::FaultKind, u64)]) -> String {
    if faults.is_empty() {
        return "none".into();
    }
    faults
        .iter()
        .map(|(k, step)| format!("{k} at step {step}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `jservo replay`.
pub fn replay(args: &ReplayArgs) -> Result<u8> {
    let replayed = replayed(args)?;
    print_replay(args, &replayed)?;
    if replayed.disagrees(args) {
        eprintln!(
            "jservo: replay: with the recorded estimator and settings the replayed Ĵ differs \
             from the recorded one from step {} on: the recording and this jservo disagree",
            replayed.report.first_mismatch_step.unwrap_or_default()
        );
        return Ok(exit::FAILED);
    }
    Ok(exit::OK)
}

/// A recording replayed: its configuration, the comparison, the estimator it recorded.
pub struct Replayed {
    /// The recording's configuration message.
    pub config: Value,
    /// The comparison of the replayed loop with the recorded one.
    pub report: ReplayReport,
    /// The estimator the recording ran.
    pub recorded: EstimatorKind,
}

impl Replayed {
    /// Whether, with the recorded estimator and settings, the replayed Ĵ differs from the
    /// recorded one (the recording and this jservo disagree).
    pub fn disagrees(&self, args: &ReplayArgs) -> bool {
        let same_settings =
            args.estimator.is_none_or(|e| e == self.recorded) && args.set.is_empty();
        let r = &self.report;
        // A replay that joined mid-run starts without the recorded covariance: its Ĵ is not
        // expected to match.
        same_settings
            && r.gap_at_step.is_none()
            && r.joined_at_step.is_none()
            && r.bit_exact_steps != r.steps
    }

    /// One line that answers the replay's question: with the recorded settings, whether the
    /// replay reproduced the recording; with others, whether they predicted the recorded
    /// frames better (the prediction error ‖Δtip − Ĵ Δq‖ between consecutive frames, metres for
    /// every estimator, unlike the innovations).
    pub fn verdict(&self, args: &ReplayArgs) -> String {
        let r = &self.report;
        let replayed = args.estimator.unwrap_or(self.recorded);
        let same = args.estimator.is_none_or(|e| e == self.recorded) && args.set.is_empty();
        if same && r.joined_at_step.is_none() {
            return match (r.gap_at_step, r.first_mismatch_step) {
                (Some(g), _) => {
                    format!("bit for bit up to step {g}, where the recording lost steps")
                }
                (None, None) => format!("reproduced bit for bit in all {} steps", r.steps),
                (None, Some(s)) => format!("differs from the recording from step {s} on"),
            };
        }
        let with = if args.set.is_empty() {
            replayed.to_string()
        } else {
            format!("{replayed} with {}", args.set.join(", "))
        };
        let joined = r.joined_at_step.map_or(String::new(), |s| {
            format!(
                " (replayed from step {s}, where the recording joined the running loop, from \
                 the Ĵ recorded there)"
            )
        });
        let (Some(new), Some(old)) = (r.prediction_replayed_m.get(), r.prediction_recorded_m.get())
        else {
            return format!("{with}: no frame pairs to compare{joined}");
        };
        let ratio = new / old;
        let how = if ratio < 0.95 {
            "better than"
        } else if ratio > 1.05 {
            "worse than"
        } else {
            "about as well as"
        };
        format!(
            "{with} predicted the recorded frames {how} the recorded {}: prediction error rms {} \
             against {} ({}×){joined}",
            self.recorded,
            si(new, "m"),
            si(old, "m"),
            jservo_core::human::sig(ratio, 2)
        )
    }

    /// The report as `jservo replay --json` prints it.
    pub fn json(&self, args: &ReplayArgs) -> Value {
        let r = &self.report;
        json!({
            "verdict": self.verdict(args),
            "file": args.file,
            "source": self.config["source"].as_str().unwrap_or("?"),
            "recorded_estimator": self.recorded.as_str(),
            "replayed_estimator": args.estimator.unwrap_or(self.recorded).as_str(),
            "settings": args.set,
            "steps": r.steps,
            "bit_exact_steps": r.bit_exact_steps,
            "first_mismatch_step": r.first_mismatch_step,
            "gap_at_step": r.gap_at_step,
            "joined_at_step": r.joined_at_step,
            "j_difference_fro": r.j_difference.json(),
            "innovation_recorded": r.innovation_recorded.json(),
            "innovation_replayed": r.innovation_replayed.json(),
            "prediction_error_recorded_m": r.prediction_recorded_m.json(),
            "prediction_error_replayed_m": r.prediction_replayed_m.json(),
            "tip_belief_difference_m": r.tip_belief_difference_m.json(),
            "faults": faults_json(&r.faults),
        })
    }
}

/// Replays `args.file` as `args` ask; an unusable file is a [`UsageError`].
pub fn replayed(args: &ReplayArgs) -> Result<Replayed> {
    let rec = Recording::open(&args.file).map_err(|e| UsageError(e.to_string()))?;
    // A recording that cannot be read to the end is an input that cannot be used (exit 2).
    let unusable = |e: anyhow::Error| -> anyhow::Error {
        match e.downcast_ref::<file::FileError>() {
            Some(f) => UsageError(format!("{}: {}", args.file.display(), f.0)).into(),
            None => e,
        }
    };
    let config = rec.config().map_err(|e| unusable(e.into()))?;
    if config["format"].as_u64() != Some(codec::FORMAT) {
        return Err(UsageError(format!(
            "{} is recording format {}, this jservo reads format {}",
            args.file.display(),
            config["format"],
            codec::FORMAT
        ))
        .into());
    }
    let mut overrides = Vec::new();
    for s in &args.set {
        let f = FilterChange::parse(s).map_err(UsageError)?;
        overrides.push(ControlMsg {
            id: 0,
            change: Change::Filter(f),
        });
    }
    // Pass 1: the operators' changes, by step (few; a change may be written after its step).
    let mut controls = Controls::default();
    rec.for_each(|t, _, v| controls.message(t, v).map_err(replay_error))
        .map_err(unusable)?;
    // Pass 2: feed the loop each recorded input, compare with each recorded estimate.
    let (report, recorded) =
        replay_on_recorded_loop(&rec, &config, args.estimator, overrides, controls)
            .map_err(unusable)?;
    if !report.started {
        return Err(anyhow!("the recording has no steps"));
    }
    Ok(Replayed {
        config,
        report,
        recorded,
    })
}

/// The replay's report, as text or JSON.
fn print_replay(args: &ReplayArgs, done: &Replayed) -> Result<()> {
    if args.json {
        outln!("{}", done.json(args));
        return Ok(());
    }
    let (config, r, recorded) = (&done.config, &done.report, done.recorded);
    let replayed = args.estimator.unwrap_or(recorded);
    let source = config["source"].as_str().unwrap_or("?");
    let opt = |r: &Rms, unit: &str| r.get().map_or("-".to_owned(), |v| si(v, unit).to_string());
    let with = if args.set.is_empty() {
        String::new()
    } else {
        format!(" with {}", args.set.join(", "))
    };
    outln!(
        "replay of {} ({source}): recorded estimator {recorded}, replayed {replayed}{with}",
        args.file.display()
    );
    outln!("steps                 {}", r.steps);
    let first = r.first_mismatch_step.map_or(String::new(), |s| {
        format!(" (first difference at step {s})")
    });
    outln!(
        "Ĵ bit-identical       in {} of {} steps{first}",
        r.bit_exact_steps,
        r.steps
    );
    outln!(
        "‖Ĵ − Ĵ recorded‖_F    rms {:.3e}, max {:.3e}",
        r.j_difference.get().unwrap_or(0.0),
        r.j_difference.max
    );
    // The anchored filters' innovation is a position, the velocity form's a velocity.
    let unit = |k: EstimatorKind| match k {
        EstimatorKind::StkfPaper | EstimatorKind::Broyden => "m/s",
        _ => "m",
    };
    outln!(
        "innovation rms        recorded {}, replayed {} (over {} frames)",
        opt(&r.innovation_recorded, unit(recorded)),
        opt(&r.innovation_replayed, unit(replayed)),
        r.innovation_replayed.n
    );
    outln!(
        "prediction error rms  recorded {}, replayed {} per frame: ‖Δtip − Ĵ Δq‖ between \
         consecutive frames ({} pairs)",
        opt(&r.prediction_recorded_m, "m"),
        opt(&r.prediction_replayed_m, "m"),
        r.prediction_replayed_m.n
    );
    outln!(
        "tip belief difference rms {}",
        opt(&r.tip_belief_difference_m, "m")
    );
    outln!("faults                {}", faults_text(&r.faults));
    if let Some(g) = r.gap_at_step {
        outln!("the recording lost steps from step {g} (records dropped): replay stopped there");
    }
    outln!("verdict               {}", done.verdict(args));
    Ok(())
}
