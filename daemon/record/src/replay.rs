//! Replay: a recording's inputs fed to a rebuilt control loop, step by step, and what it
//! computes compared with what the recorded loop computed.
//!
//! [`Replayer`] is given the recording's messages in file order ([`Replayer::message`]) and
//! builds the loop at the first input (its epoch and start time are in it). It owns no file
//! and no clock: `jservo replay` reads the file and prints the [`ReplayReport`].
//!
//! A recording that joined a running loop (`jservo record`) starts mid-run: the replay then
//! starts from the recorded state at its first step as far as the recording holds it, the
//! estimate Ĵ recorded there (its covariance from the start, which the recording does not
//! hold), and numbers its steps as the recording does. Its Ĵ cannot match bit for bit; what
//! it is for is comparing estimators on the recorded motion (the prediction errors).

use std::collections::{BTreeMap, VecDeque};

use jservo_core::faults::FaultKind;
use jservo_core::supervisor::{Change, ControlMsg, GoalKind, Supervisor};
use jservo_core::task::position_rows;
use serde_json::Value;

use crate::channels::Topic;
use crate::codec::{self, decode_control, decode_input, DecodeError};
use crate::rows_of;

/// Running sums for an RMS and a maximum.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct Rms {
    sum: f64,
    /// How many values were added.
    pub n: u64,
    /// The largest value added (0 before any).
    pub max: f64,
}

impl Rms {
    /// Adds `v`.
    pub fn add(&mut self, v: f64) {
        self.sum += v * v;
        self.n += 1;
        self.max = self.max.max(v);
    }

    /// The RMS (None before any value).
    pub fn get(&self) -> Option<f64> {
        (self.n > 0).then(|| (self.sum / self.n as f64).sqrt())
    }

    /// `{"rms", "max", "count"}`.
    pub fn json(&self) -> Value {
        serde_json::json!({"rms": self.get(), "max": (self.n > 0).then_some(self.max), "count": self.n})
    }
}

/// What a replay found.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct ReplayReport {
    /// Steps whose recorded estimate was compared.
    pub steps: u64,
    /// Of those, the steps whose replayed Ĵ has the recorded one's bits.
    pub bit_exact_steps: u64,
    /// The first step whose Ĵ differs.
    pub first_mismatch_step: Option<u64>,
    /// The recording lost steps from this one on (records dropped): the replay stopped there.
    pub gap_at_step: Option<u64>,
    /// ‖Ĵ replayed − Ĵ recorded‖_F per step.
    pub j_difference: Rms,
    /// The innovation's norm at the steps with a new frame, recorded and replayed.
    pub innovation_recorded: Rms,
    /// See `innovation_recorded`.
    pub innovation_replayed: Rms,
    /// ‖Δtip − Ĵ Δq‖ between consecutive frames, with the recorded and the replayed estimate.
    pub prediction_recorded_m: Rms,
    /// See `prediction_recorded_m`.
    pub prediction_replayed_m: Rms,
    /// The replayed loop's belief of the tip against the recorded one's, per step.
    pub tip_belief_difference_m: Rms,
    /// The faults the replayed loop raised, with their steps.
    pub faults: Vec<(FaultKind, u64)>,
    /// Whether any input was seen (a recording without steps replays nothing).
    pub started: bool,
    /// The recording joined a running loop at this step; the replay started there, from the
    /// estimate recorded then.
    pub joined_at_step: Option<u64>,
}

/// Why a replay cannot go on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReplayError {
    /// A message does not decode.
    Decode(String),
}

impl std::fmt::Display for ReplayError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReplayError::Decode(e) => f.write_str(e),
        }
    }
}

impl std::error::Error for ReplayError {}

fn decode(what: &str) -> impl Fn(DecodeError) -> ReplayError + '_ {
    move |e| ReplayError::Decode(format!("a {what} message: {e}"))
}

/// The operators' changes of a recording, by the step they took effect at (pass 1: a change
/// may be written after its step's other messages), and the first recorded estimate (a
/// replay that joins a running loop starts from it).
#[derive(Debug, Default, Clone)]
pub struct Controls {
    changes: BTreeMap<u64, Vec<ControlMsg>>,
    first_estimate: Option<Value>,
    /// The goal at the first step: its kind (`/jservo/state`) and target (`/jservo/tip`).
    first_goal: (Option<String>, Option<[f64; 3]>),
}

impl Controls {
    /// Takes the `/jservo/control` messages and the first `/jservo/estimate`; ignores the
    /// rest.
    pub fn message(&mut self, topic: Topic, v: &Value) -> Result<(), ReplayError> {
        match topic {
            Topic::Control => {
                let c = decode_control(v).map_err(decode("/jservo/control"))?;
                self.changes.entry(c.step).or_default().push(c.msg);
            }
            Topic::Estimate if self.first_estimate.is_none() => {
                self.first_estimate = Some(v.clone());
            }
            Topic::State if self.first_goal.0.is_none() => {
                self.first_goal.0 = v["goal"].as_str().map(str::to_owned);
            }
            Topic::Tip if self.first_goal.1.is_none() => {
                self.first_goal.1 = codec::nums::<3>(&v["target"], "target").ok();
            }
            _ => {}
        }
        Ok(())
    }
}

struct Replayed<const N: usize> {
    step: u64,
    j: [[f64; N]; 3],
    innovation: [f64; 3],
    /// The replayed loop's belief of the tip (None before its first frame).
    tip: Option<[f64; 3]>,
}

/// A builder of the loop to replay on: given the recorded epoch and start time.
pub type Build<const N: usize, const M: usize> = Box<dyn FnOnce(u64, u64) -> Supervisor<N, M>>;

/// A recording replayed on an `N`-joint, `M`-row loop (pass 2).
pub struct Replayer<const N: usize, const M: usize> {
    build: Option<Build<N, M>>,
    sup: Option<Supervisor<N, M>>,
    /// Changes applied at step 0 before the recorded ones (`jservo replay --set`).
    overrides: Vec<ControlMsg>,
    controls: Controls,
    /// The recording's first step (0 unless it joined a running loop).
    first_step: u64,
    /// Joined mid-run on a goal the replay cannot rebuild (a path).
    foreign_goal: bool,
    next_step: u64,
    pending: VecDeque<Replayed<N>>,
    last_recorded_j: Option<[[f64; N]; 3]>,
    last_replayed_j: Option<[[f64; N]; 3]>,
    /// The previous frame: (number, tip, joints then).
    last_frame: Option<(u64, [f64; 3], [f64; N])>,
    /// The step just replayed paired a new frame with its predecessor.
    frame_step: bool,
    report: ReplayReport,
}

impl<const N: usize, const M: usize> Replayer<N, M> {
    /// A replay on the loop `build` makes, with `overrides` applied first and the recording's
    /// `controls` at their steps.
    pub fn new(build: Build<N, M>, overrides: Vec<ControlMsg>, controls: Controls) -> Self {
        Replayer {
            build: Some(build),
            sup: None,
            overrides,
            controls,
            first_step: 0,
            foreign_goal: false,
            next_step: 0,
            pending: VecDeque::new(),
            last_recorded_j: None,
            last_replayed_j: None,
            last_frame: None,
            frame_step: false,
            report: ReplayReport::default(),
        }
    }

    /// One message of the recording, in file order.
    pub fn message(&mut self, topic: Topic, v: &Value) -> Result<(), ReplayError> {
        if self.report.gap_at_step.is_some() {
            return Ok(());
        }
        match topic {
            Topic::Input => self.input(v),
            Topic::Estimate => self.estimate(v),
            Topic::Tip => self.tip(v),
            _ => Ok(()),
        }
    }

    /// What the replay found.
    pub fn report(self) -> ReplayReport {
        self.report
    }

    fn input(&mut self, v: &Value) -> Result<(), ReplayError> {
        let input = decode_input::<N>(v).map_err(decode("/jservo/input"))?;
        let mut joining = false;
        if let Some(build) = self.build.take() {
            let mut sup = build(input.epoch, input.started_ns);
            self.report.started = true;
            self.first_step = input.step;
            self.next_step = input.step;
            if input.step != 0 {
                let answered = input.reading.as_ref().map_or(0, |r| r.cmd_seq);
                sup.join(input.step, answered);
                self.report.joined_at_step = Some(input.step);
                joining = true;
            }
            self.sup = Some(sup);
        }
        if input.step != self.next_step {
            self.report.gap_at_step = Some(self.next_step);
            return Ok(());
        }
        let Some(sup) = self.sup.as_mut() else {
            return Ok(());
        };
        let mut changes: Vec<ControlMsg> = Vec::new();
        if input.step == self.first_step {
            changes.extend(&self.overrides);
        }
        // Joined mid-run: the recorded point goal goes on; a path's parameters are not
        // recorded, so the replayed loop then holds, and its own goal-progress faults (about a
        // goal the recording did not have) are left out.
        let mut foreign_goal = false;
        if joining {
            let (kind, target) = &self.controls.first_goal;
            match (kind.as_deref().map(str::parse::<GoalKind>), target) {
                (Some(Ok(GoalKind::Point)), Some(target)) => changes.push(ControlMsg {
                    id: 0,
                    change: Change::Goto(nalgebra::Vector3::from(*target)),
                }),
                (Some(Ok(GoalKind::HoldStart)), _) => {}
                _ => foreign_goal = true,
            }
            self.foreign_goal = foreign_goal;
        }
        if let Some(c) = self.controls.changes.get(&input.step) {
            changes.extend(c);
        }
        let _ = sup.step(input.wake_ns, input.reading.as_ref(), changes, |_| {});
        if joining {
            if let Some(v) = &self.controls.first_estimate {
                let rows =
                    codec::rows::<N>(&v["j_hat"], "j_hat").map_err(decode("/jservo/estimate"))?;
                sup.seed_estimator(&nalgebra::SMatrix::<f64, 3, N>::from_fn(|r, c| rows[r][c]));
            }
        }
        let foreign = self.foreign_goal;
        self.report.faults.extend(
            sup.take_faults()
                .filter(|f| !(foreign && f.kind == FaultKind::GoalNotReached))
                .map(|f| (f.kind, f.step)),
        );
        sup.finish(input.done_ns);
        let est = sup.servo().estimator();
        let j = rows_of(&position_rows(est.jacobian()));
        let innovation = est.diagnostics().innovation.into();
        let st = sup.status();
        let tip = (st.frames_used > 0).then_some(st.tip);
        self.frame_step = false;
        if let Some(r) = input.reading.as_ref().filter(|r| r.tip_seq != 0) {
            if let Some((seq, last_tip, last_q)) = self.last_frame {
                if r.tip_seq == seq + 1 {
                    let dz = [
                        r.tip[0] - last_tip[0],
                        r.tip[1] - last_tip[1],
                        r.tip[2] - last_tip[2],
                    ];
                    let mut dq = [0.0; N];
                    for (d, (a, b)) in dq.iter_mut().zip(r.q.iter().zip(&last_q)) {
                        *d = a - b;
                    }
                    if let Some(jp) = &self.last_replayed_j {
                        self.report
                            .prediction_replayed_m
                            .add(prediction_error(jp, &dz, &dq));
                    }
                    // The recorded estimate of the previous step is compared when this step's
                    // estimate arrives (it is still the last one).
                    if let Some(jp) = &self.last_recorded_j {
                        self.report
                            .prediction_recorded_m
                            .add(prediction_error(jp, &dz, &dq));
                    }
                    self.frame_step = true;
                }
            }
            if self.last_frame.is_none_or(|(seq, _, _)| r.tip_seq != seq) {
                self.last_frame = Some((r.tip_seq, r.tip, r.q));
            }
        }
        self.last_replayed_j = Some(j);
        self.pending.push_back(Replayed {
            step: input.step,
            j,
            innovation,
            tip,
        });
        self.next_step += 1;
        Ok(())
    }

    fn estimate(&mut self, v: &Value) -> Result<(), ReplayError> {
        let what = decode("/jservo/estimate");
        let step = codec::int(&v["step"], "step").map_err(&what)?;
        let j = codec::rows::<N>(&v["j_hat"], "j_hat").map_err(&what)?;
        let innovation = codec::nums::<3>(&v["innovation"], "innovation").map_err(&what)?;
        self.last_recorded_j = Some(j);
        while self.pending.front().is_some_and(|p| p.step < step) {
            self.pending.pop_front();
        }
        if self.pending.front().is_none_or(|p| p.step != step) {
            return Ok(());
        }
        let p = self.pending.pop_front().expect("checked above");
        let r = &mut self.report;
        r.steps += 1;
        let same =
            p.j.iter()
                .flatten()
                .zip(j.iter().flatten())
                .all(|(a, b)| a.to_bits() == b.to_bits());
        if same {
            r.bit_exact_steps += 1;
        } else {
            r.first_mismatch_step.get_or_insert(step);
        }
        r.j_difference.add(frobenius(&p.j, &j));
        if self.frame_step {
            r.innovation_recorded.add(norm3(&innovation));
            r.innovation_replayed.add(norm3(&p.innovation));
        }
        Ok(())
    }

    fn tip(&mut self, v: &Value) -> Result<(), ReplayError> {
        // The step's tip comes before its estimate: its replayed entry is pending.
        let what = decode("/jservo/tip");
        let step = codec::int(&v["step"], "step").map_err(&what)?;
        let tip = codec::nums::<3>(&v["tip"], "tip").map_err(&what)?;
        if let Some(mine) = self
            .pending
            .iter()
            .find(|p| p.step == step)
            .and_then(|p| p.tip)
        {
            let d = [mine[0] - tip[0], mine[1] - tip[1], mine[2] - tip[2]];
            self.report.tip_belief_difference_m.add(norm3(&d));
        }
        Ok(())
    }
}

fn frobenius<const N: usize>(a: &[[f64; N]; 3], b: &[[f64; N]; 3]) -> f64 {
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

/// ‖Δz − J Δq‖: how well `j` predicted a frame-to-frame motion.
fn prediction_error<const N: usize>(j: &[[f64; N]; 3], dz: &[f64; 3], dq: &[f64; N]) -> f64 {
    let mut e = [0.0; 3];
    for r in 0..3 {
        let p: f64 = j[r].iter().zip(dq).map(|(a, b)| a * b).sum();
        e[r] = dz[r] - p;
    }
    norm3(&e)
}
