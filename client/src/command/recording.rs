//! `jservo record`, `jservo replay` and `jservo sim --record`: recordings written and read.

use std::collections::{BTreeMap, VecDeque};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context, Result};
use clap::Parser;
use jservo_core::estimator::{EstimatorKind, FilterChange};
use jservo_core::human::si;
use jservo_core::offline::StepRecord;
use jservo_core::supervisor::{Change, ControlMsg, Supervisor};
use jservo_flags::JservodArgs;
use jservo_model::YOUBOT_DOF;
use jservo_record::channels::Topic;
use jservo_record::codec::{self, decode_control, decode_input, encode_step};
use jservo_record::file::{self, Recording, Writer};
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
    /// A new file at `path` for the run of `args`.
    pub fn create(path: &Path, args: &SimArgs) -> Result<SimRecording> {
        let f = file::create(path).map_err(|e| UsageError(format!("--record: {e}")))?;
        let names = args.control.nominal_model.build();
        let names = jservo_model::Kinematics::joint_names(&names).to_vec();
        let config = codec::encode_config("sim", &args.to_flags(), "sim", &names, args.rate);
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
    pub fn step(&mut self, r: &StepRecord) {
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
    // Ctrl-C from here on ends the recording and still finishes the file.
    let interrupted = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&interrupted))?;
    }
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
    let mut progress = Progress::start("jservo record");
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
        progress.tick(
            Some((start.elapsed().as_secs_f64() / args.duration).min(1.0)),
            "recording",
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    progress.finish();
    let get = |k: &str| summary.get(k).cloned().unwrap_or_else(|| "?".into());
    let size = std::fs::metadata(&abs).map_or(0, |m| m.len());
    if args.json {
        outln!(
            "{}",
            json!({
                "file": abs,
                "steps": get("steps").parse::<u64>().ok(),
                "first_step": get("first_step").parse::<u64>().ok(),
                "last_step": get("last_step").parse::<u64>().ok(),
                "dropped": get("dropped").parse::<u64>().ok(),
                "file_bytes": size,
                "writer_cpu_s": get("writer_cpu_s").parse::<f64>().ok(),
            })
        );
    } else {
        outln!(
            "recorded {} steps (steps {}..={}) to {}: {:.1} MB, {} records dropped, writer CPU \
             {} s",
            get("steps"),
            get("first_step"),
            get("last_step"),
            abs.display(),
            size as f64 / 1e6,
            get("dropped"),
            get("writer_cpu_s")
        );
    }
    Ok(exit::OK)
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

/// The recorded loop, rebuilt from its configuration (with `estimator` instead of the
/// recorded one); and the recorded estimator.
fn rebuild(
    config: &Value,
    estimator: Option<EstimatorKind>,
    epoch: u64,
    started_ns: u64,
) -> Result<(Supervisor<YOUBOT_DOF>, EstimatorKind)> {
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
            let parts = a.daemon.loop_parts().map_err(|e| anyhow!(e))?;
            Ok((parts.supervisor(epoch, started_ns), recorded))
        }
        Some("sim") => {
            let mut a = SimArgv::try_parse_from(&argv).map_err(bad)?.args;
            let recorded = a.control.estimator;
            if let Some(e) = estimator {
                a.control.estimator = e;
            }
            let spec = crate::command::sim::spec(&a).map_err(|e| anyhow!("{e}"))?;
            let sup = jservo_core::offline::supervisor(&spec).map_err(|e| anyhow!("{e}"))?;
            Ok((sup, recorded))
        }
        other => Err(anyhow!(
            "the recording's source is {other:?}: replay knows `jservod` and `sim`"
        )),
    }
}

/// Running sums for an RMS.
#[derive(Default, Clone, Copy)]
struct Rms {
    sum: f64,
    n: u64,
    max: f64,
}

impl Rms {
    fn add(&mut self, v: f64) {
        self.sum += v * v;
        self.n += 1;
        self.max = self.max.max(v);
    }

    fn get(&self) -> Option<f64> {
        (self.n > 0).then(|| (self.sum / self.n as f64).sqrt())
    }

    fn json(&self) -> Value {
        json!({"rms": self.get(), "max": (self.n > 0).then_some(self.max), "count": self.n})
    }
}

struct Replayed {
    step: u64,
    j: [[f64; YOUBOT_DOF]; 3],
    innovation: [f64; 3],
    tip: [f64; 3],
}

fn fro(a: &[[f64; YOUBOT_DOF]; 3], b: &[[f64; YOUBOT_DOF]; 3]) -> f64 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

fn norm3(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// ‖Δz − J Δq‖: how well `j` predicted the tip's motion between two frames.
fn prediction_error(j: &[[f64; YOUBOT_DOF]; 3], dz: &[f64; 3], dq: &[f64; YOUBOT_DOF]) -> f64 {
    let mut e = [0.0; 3];
    for r in 0..3 {
        let p: f64 = j[r].iter().zip(dq).map(|(a, b)| a * b).sum();
        e[r] = dz[r] - p;
    }
    norm3(&e)
}

/// Refuses a recording of a robot without the youBot's 8 joints, for `command` (`plot`,
/// `replay`), which read those only so far.
pub fn youbot_only(
    config: &Value,
    file: &std::path::Path,
    command: &str,
) -> Result<(), UsageError> {
    let joints: Vec<&str> = config["joints"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    if joints.len() == YOUBOT_DOF {
        return Ok(());
    }
    Err(UsageError(format!(
        "{} was recorded from a robot with {} joints ({}): `jservo {command}` reads recordings \
         of 8-joint robots (the youBot) only so far; Foxglove opens any recording",
        file.display(),
        joints.len(),
        joints.join(", ")
    )))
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
    let rec = Recording::open(&args.file).map_err(|e| UsageError(e.to_string()))?;
    // A recording that cannot be read to the end is an input that cannot be used (exit 2).
    let unusable = |e: anyhow::Error| -> anyhow::Error {
        match e.downcast_ref::<file::FileError>() {
            Some(f) => UsageError(format!("{}: {}", args.file.display(), f.0)).into(),
            None => e,
        }
    };
    let config = rec.config().map_err(|e| unusable(e.into()))?;
    youbot_only(&config, &args.file, "replay")?;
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
    let mut controls: BTreeMap<u64, Vec<ControlMsg>> = BTreeMap::new();
    rec.for_each(|t, _, v| -> Result<()> {
        if t == Topic::Control {
            let c = decode_control(v).context("a /jservo/control message")?;
            controls.entry(c.step).or_default().push(c.msg);
        }
        Ok(())
    })
    .map_err(unusable)?;

    // Pass 2: feed the loop each recorded input, compare with each recorded estimate.
    let mut sup: Option<Supervisor<YOUBOT_DOF>> = None;
    let mut recorded_kind = None;
    let mut next_step = 0u64;
    let mut gap: Option<u64> = None;
    let mut pending: VecDeque<Replayed> = VecDeque::new();
    let (mut steps, mut exact) = (0u64, 0u64);
    let mut first_mismatch: Option<u64> = None;
    let (mut j_diff, mut tip_diff) = (Rms::default(), Rms::default());
    let (mut innov_rec, mut innov_rep) = (Rms::default(), Rms::default());
    let (mut pred_rec, mut pred_rep) = (Rms::default(), Rms::default());
    let mut last_rec_j: Option<[[f64; YOUBOT_DOF]; 3]> = None;
    let mut last_rep_j: Option<[[f64; YOUBOT_DOF]; 3]> = None;
    // The previous frame: (number, tip, joints then).
    let mut last_frame: Option<(u64, [f64; 3], [f64; YOUBOT_DOF])> = None;
    let mut frame_step = false;
    // The faults the replayed loop raises: the live loop's, for the same inputs.
    let mut faults = Vec::new();
    let mut progress = Progress::start("jservo replay");
    rec.for_each(|t, _, v| -> Result<()> {
        if gap.is_some() {
            return Ok(());
        }
        match t {
            Topic::Input => {
                let input = decode_input::<YOUBOT_DOF>(v).context("a /jservo/input message")?;
                if sup.is_none() {
                    if input.step != 0 {
                        return Err(UsageError(format!(
                            "the recording starts at step {} (`jservo record` joins a running \
                             loop): replay needs one from the loop's start (`jservod \
                             --record` or `jservo sim --record`); `jservo plot` draws it",
                            input.step
                        ))
                        .into());
                    }
                    let (s, kind) =
                        rebuild(&config, args.estimator, input.epoch, input.started_ns)?;
                    sup = Some(s);
                    recorded_kind = Some(kind);
                }
                if input.step != next_step {
                    gap = Some(next_step);
                    return Ok(());
                }
                let s = sup.as_mut().expect("built above");
                let mut changes: Vec<ControlMsg> = Vec::new();
                if input.step == 0 {
                    changes.extend(&overrides);
                }
                if let Some(c) = controls.get(&input.step) {
                    changes.extend(c);
                }
                let _ = s.step(input.wake_ns, input.reading.as_ref(), changes, |_| {});
                faults.extend(s.take_faults().map(|f| (f.kind, f.step)));
                s.finish(input.done_ns);
                let est = s.servo().estimator();
                let j = rows_of(est.jacobian());
                frame_step = false;
                if let Some(r) = &input.reading {
                    if r.tip_seq != 0 {
                        if let Some((seq, tip, q)) = last_frame {
                            if r.tip_seq == seq + 1 {
                                let dz = [r.tip[0] - tip[0], r.tip[1] - tip[1], r.tip[2] - tip[2]];
                                let mut dq = [0.0; YOUBOT_DOF];
                                for (d, (a, b)) in dq.iter_mut().zip(r.q.iter().zip(&q)) {
                                    *d = a - b;
                                }
                                if let Some(jp) = &last_rep_j {
                                    pred_rep.add(prediction_error(jp, &dz, &dq));
                                }
                                // The recorded estimate of the previous step is compared when
                                // this step's estimate arrives (it is still the last one).
                                if let Some(jp) = &last_rec_j {
                                    pred_rec.add(prediction_error(jp, &dz, &dq));
                                }
                                frame_step = true;
                            }
                        }
                        if last_frame.is_none_or(|(seq, _, _)| r.tip_seq != seq) {
                            last_frame = Some((r.tip_seq, r.tip, r.q));
                        }
                    }
                }
                last_rep_j = Some(j);
                pending.push_back(Replayed {
                    step: input.step,
                    j,
                    innovation: est.diagnostics().innovation.into(),
                    tip: s.status().tip,
                });
                next_step += 1;
                progress.tick(None, "steps replayed");
            }
            Topic::Estimate => {
                let step = codec::int(&v["step"], "step")?;
                let j = codec::rows::<YOUBOT_DOF>(&v["j_hat"], "j_hat")?;
                let innovation = codec::nums::<3>(&v["innovation"], "innovation")?;
                last_rec_j = Some(j);
                while pending.front().is_some_and(|p| p.step < step) {
                    pending.pop_front();
                }
                let Some(p) = pending.pop_front() else {
                    return Ok(());
                };
                if p.step != step {
                    pending.push_front(p);
                    return Ok(());
                }
                steps += 1;
                let same =
                    p.j.iter()
                        .flatten()
                        .zip(j.iter().flatten())
                        .all(|(a, b)| a.to_bits() == b.to_bits());
                if same {
                    exact += 1;
                } else {
                    first_mismatch.get_or_insert(step);
                }
                j_diff.add(fro(&p.j, &j));
                if frame_step {
                    innov_rec.add(norm3(&innovation));
                    innov_rep.add(norm3(&p.innovation));
                }
            }
            Topic::Tip => {
                // The step's tip comes before its estimate: its replayed entry is pending.
                let step = codec::int(&v["step"], "step")?;
                let tip = codec::nums::<3>(&v["tip"], "tip")?;
                if let Some(p) = pending.iter().find(|p| p.step == step) {
                    let d = [p.tip[0] - tip[0], p.tip[1] - tip[1], p.tip[2] - tip[2]];
                    tip_diff.add(norm3(&d));
                }
            }
            _ => {}
        }
        Ok(())
    })
    .map_err(unusable)?;
    progress.finish();
    let recorded = recorded_kind.ok_or_else(|| anyhow!("the recording has no steps"))?;
    let replayed = args.estimator.unwrap_or(recorded);
    let same_settings = replayed == recorded && args.set.is_empty();
    let source = config["source"].as_str().unwrap_or("?");
    if args.json {
        outln!(
            "{}",
            json!({
                "file": args.file,
                "source": source,
                "recorded_estimator": recorded.as_str(),
                "replayed_estimator": replayed.as_str(),
                "settings": args.set,
                "steps": steps,
                "bit_exact_steps": exact,
                "first_mismatch_step": first_mismatch,
                "gap_at_step": gap,
                "j_difference_fro": j_diff.json(),
                "innovation_recorded": innov_rec.json(),
                "innovation_replayed": innov_rep.json(),
                "prediction_error_recorded_m": pred_rec.json(),
                "prediction_error_replayed_m": pred_rep.json(),
                "tip_belief_difference_m": tip_diff.json(),
                "faults": faults_json(&faults),
            })
        );
    } else {
        let opt = |r: &Rms, unit: &str| r.get().map_or("-".to_owned(), |v| si(v, unit).to_string());
        outln!(
            "replay of {} ({source}): recorded estimator {recorded}, replayed {replayed}{}",
            args.file.display(),
            if args.set.is_empty() {
                String::new()
            } else {
                format!(" with {}", args.set.join(", "))
            }
        );
        outln!("steps                 {steps}");
        outln!(
            "Ĵ bit-identical       in {exact} of {steps} steps{}",
            first_mismatch.map_or(String::new(), |s| format!(
                " (first difference at step {s})"
            ))
        );
        outln!(
            "‖Ĵ − Ĵ recorded‖_F    rms {:.3e}, max {:.3e}",
            j_diff.get().unwrap_or(0.0),
            j_diff.max
        );
        // The anchored filters' innovation is a position, the velocity form's a velocity.
        let unit = |k: EstimatorKind| match k {
            EstimatorKind::StkfPaper | EstimatorKind::Broyden => "m/s",
            _ => "m",
        };
        outln!(
            "innovation rms        recorded {}, replayed {} (over {} frames)",
            opt(&innov_rec, unit(recorded)),
            opt(&innov_rep, unit(replayed)),
            innov_rep.n
        );
        outln!(
            "prediction error rms  recorded {}, replayed {} per frame: ‖Δtip − Ĵ Δq‖ between \
             consecutive frames ({} pairs)",
            opt(&pred_rec, "m"),
            opt(&pred_rep, "m"),
            pred_rep.n
        );
        outln!("tip belief difference rms {}", opt(&tip_diff, "m"));
        outln!("faults                {}", faults_text(&faults));
        if let Some(g) = gap {
            outln!(
                "the recording lost steps from step {g} (records dropped): replay stopped there"
            );
        }
    }
    if same_settings && gap.is_none() && exact != steps {
        eprintln!(
            "jservo: replay: with the recorded estimator and settings the replayed Ĵ differs \
             from the recorded one from step {} on: the recording and this jservo disagree",
            first_mismatch.unwrap_or_default()
        );
        return Ok(exit::FAILED);
    }
    Ok(exit::OK)
}
