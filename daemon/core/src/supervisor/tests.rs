//! The loop's rules on a fake clock: time is a counter, the plant a [`SimPlant`] answering each
//! command, and every rule of the module documentation is driven through its edge cases.

use super::*;
use crate::controller::ControllerConfig;
use crate::estimator::{AnchoredConfig, EstimatorSetup, KalmanConfig};
use crate::singularity::{Singularity, SingularityBand};
use crate::trajectory::PAPER_TARGET;
use jservo_model::{PlantOptions, SimPlant, Youbot, YoubotQ, YOUBOT_DOF};

const N: usize = YOUBOT_DOF;
const PERIOD: u64 = 1_000_000;
const START: u64 = 5_000_000_000;
/// This daemon's command epoch.
const EPOCH: u64 = 77;
const LOST_AFTER: u32 = 5;

struct Rig {
    sup: Supervisor<N>,
    plant: SimPlant<N>,
    /// The plant's reading sequence and epoch.
    seq: u64,
    plant_epoch: u64,
    now: u64,
    events: Vec<Event>,
    /// The last step's output: what the plant applies next.
    last: Option<StepOutput<N>>,
}

fn rig(goal: Goal) -> Rig {
    rig_with(goal, 0.0)
}

/// A rig whose loop excites the joints for `excite_s` before its start-up goal.
fn rig_with(goal: Goal, excite_s: f64) -> Rig {
    rig_sensing(goal, excite_s, 0)
}

/// [`rig_with`], holding when no frame came for `sensor_timeout_ns` (0: never).
fn rig_sensing(goal: Goal, excite_s: f64, sensor_timeout_ns: u64) -> Rig {
    let plant = PlantOptions::default();
    rig_of(
        goal,
        excite_s,
        sensor_timeout_ns,
        EstimatorKind::Stkf,
        &plant,
    )
}

/// [`rig_sensing`] with estimator `kind` and the simulated robot's options `plant`.
fn rig_of(
    goal: Goal,
    excite_s: f64,
    sensor_timeout_ns: u64,
    kind: EstimatorKind,
    plant: &PlantOptions,
) -> Rig {
    let nominal: Arc<dyn Kinematics<N>> = Arc::new(Youbot::paper());
    let setup = EstimatorSetup {
        anchored: AnchoredConfig::default(),
        kalman: KalmanConfig::default(),
        broyden_gain: 1.0,
        nominal: Arc::clone(&nominal),
        ts: PERIOD as f64 * 1e-9,
        task: Default::default(),
    };
    let servo = Servo::new(
        kind,
        setup,
        ControllerConfig::new(2.0, 5.0),
        nominal.jacobian(&YoubotQ::zeros()),
        0.0,
    );
    let cfg = SupervisorConfig {
        period_ns: PERIOD,
        lost_after: LOST_AFTER,
        max_tip_speed: 20.0,
        settle_s: 1.0,
        excite_s,
        stream_timeout_ns: 100_000_000,
        sensor_timeout_ns,
        posture_gains: None,
    };
    let plant = SimPlant::new(Box::new(Youbot::paper()), YoubotQ::zeros(), plant).unwrap();
    Rig {
        sup: Supervisor::new(cfg, servo, nominal, goal, EPOCH, START),
        plant,
        seq: 0,
        plant_epoch: 1,
        now: START,
        events: Vec::new(),
        last: None,
    }
}

impl Rig {
    /// What the plant would answer now (to the last command it applied, `cmd_seq`). The
    /// plant's clock runs on the loop's, from START.
    fn reading(&mut self, cmd_seq: u64, executed: [f64; N]) -> Reading<N> {
        self.seq += 1;
        let frame = self.plant.frame();
        let mut q = [0.0; N];
        q.copy_from_slice(self.plant.encoders().as_slice());
        let ns = |t: f64| START + (t * 1e9).round() as u64;
        Reading {
            epoch: self.plant_epoch,
            seq: self.seq,
            cmd_epoch: if cmd_seq == 0 { 0 } else { EPOCH },
            cmd_seq,
            time_ns: ns(self.plant.time()),
            q,
            executed,
            tip: frame.tip.into(),
            tip_time_ns: ns(frame.time),
            tip_seq: frame.seq,
            tip_orientation: frame.orientation.as_ref().map(crate::supervisor::xyzw),
            watchdog: false,
            leaving: false,
            link_success_rate: f64::NAN,
            link_lost: 0,
            robot_faults: 0,
            robot_fault: [0; crate::faults::ROBOT_FAULT_LEN],
            joints: N as u32,
        }
    }

    /// One step at the next deadline with `reading` and `changes`; returns the output.
    fn step_with(&mut self, reading: Option<Reading<N>>, changes: &[ControlMsg]) -> StepOutput<N> {
        self.now = self.sup.deadline();
        let events = &mut self.events;
        let out = self
            .sup
            .step(self.now, reading.as_ref(), changes.iter().copied(), |e| {
                events.push(e)
            });
        assert!(
            !self.sup.finish(self.now + 10_000),
            "no overrun on a fake clock"
        );
        self.last = Some(out);
        out
    }

    /// Steps `n` times with the plant answering every command; returns the last output.
    fn run(&mut self, n: usize) -> StepOutput<N> {
        for _ in 0..n {
            let r = self.answer();
            self.step_with(Some(r), &[]);
        }
        self.last.unwrap()
    }

    /// The plant applies the last command (if any) for one period, then reads.
    fn answer(&mut self) -> Reading<N> {
        let Some(out) = self.last else {
            return self.reading(0, [0.0; N]);
        };
        let c = out.command;
        let omega = if c.mode == Mode::Run {
            SVector::<f64, N>::from(c.omega)
        } else {
            SVector::zeros()
        };
        let applied = self.plant.apply(&omega, PERIOD as f64 * 1e-9);
        let mut executed = [0.0; N];
        executed.copy_from_slice(applied.executed.as_slice());
        self.reading(c.seq, executed)
    }

    fn count(&self, f: impl Fn(&Event) -> bool) -> usize {
        self.events.iter().filter(|e| f(e)).count()
    }
}

fn msg(id: u64, change: Change) -> ControlMsg {
    ControlMsg { id, change }
}

#[test]
fn without_a_plant_it_waits_and_commands_nothing() {
    let mut r = rig(Goal::HoldStart);
    for _ in 0..50 {
        let out = r.step_with(None, &[]);
        assert_eq!(out.command.mode, Mode::Hold);
        assert_eq!(out.command.omega, [0.0; N]);
        assert!(!out.fresh);
    }
    let st = r.sup.status();
    assert_eq!(st.state, LoopState::WaitingForPlant);
    assert_eq!(st.counters.steps, 50);
    assert_eq!(st.counters.misses, 0, "no plant is not a miss");
    assert_eq!(st.goal, GoalKind::HoldStart);
    assert!(r.events.is_empty());
}

#[test]
fn the_first_reading_connects_and_holding_the_start_keeps_the_tip_still() {
    let mut r = rig(Goal::HoldStart);
    r.step_with(None, &[]);
    let first = r.reading(0, [0.0; N]);
    let out = r.step_with(Some(first), &[]);
    assert!(out.fresh);
    assert_eq!(
        r.events,
        vec![Event::PlantConnected {
            step: 1,
            tip: Some(first.tip)
        }]
    );
    let st = r.sup.status();
    assert_eq!(st.state, LoopState::Running);
    assert_eq!(st.goal, GoalKind::Point);
    assert_eq!(st.target, first.tip, "hold-start becomes the first tip");
    assert!(st.error_m < 1e-12);
    r.run(200);
    assert!(r.sup.status().error_m < 1e-9);
}

#[test]
fn goto_is_acknowledged_with_its_step_and_regulation_converges() {
    let mut r = rig(Goal::HoldStart);
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    let target = Vector3::from(PAPER_TARGET);
    let r1 = r.answer();
    r.step_with(Some(r1), &[msg(7, Change::Goto(target))]);
    assert!(r.events.contains(&Event::Applied { id: 7, step: 1 }));
    let st = r.sup.status();
    assert_eq!(st.goal, GoalKind::Point);
    assert_eq!(st.target, PAPER_TARGET);
    assert!(st.steady_rms_error_m.is_none(), "before settle_s");
    // Kp 2: from 1.2 m to well below 1 mm in 8 simulated seconds.
    r.run(8000);
    let st = r.sup.status();
    assert!(st.error_m < 1e-4, "error {}", st.error_m);
    assert!(st.counters.updates > 5000, "{:?}", st.counters);
    assert_eq!(st.counters.misses, 0);
    assert!(
        st.steady_rms_error_m.unwrap() > st.error_m,
        "the window includes the approach"
    );
    assert!((st.goal_age_s - 8.0).abs() < 0.01, "{}", st.goal_age_s);
    assert_eq!(st.q, {
        let mut q = [0.0; N];
        q.copy_from_slice(r.plant.q().as_slice());
        q
    });
    assert!(st.qdot.iter().any(|v| *v != 0.0) || st.error_m < 1e-6);
}

#[test]
fn misses_hold_the_last_command_then_the_plant_is_lost_then_it_comes_back() {
    let mut r = rig(Goal::Point(Vector3::from(PAPER_TARGET)));
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    let moving = r.run(100);
    assert_eq!(moving.command.mode, Mode::Run);
    assert!(moving.command.omega.iter().any(|w| *w != 0.0));
    // Readings stop: the last command is repeated for lost_after − 1 steps.
    for k in 1..LOST_AFTER {
        let out = r.step_with(None, &[]);
        assert_eq!(out.command.mode, Mode::Run, "miss {k}");
        assert_eq!(out.command.omega, moving.command.omega, "miss {k}");
    }
    let lost_step = r.sup.counters().steps;
    let out = r.step_with(None, &[]);
    assert_eq!(out.command.mode, Mode::Hold);
    assert_eq!(out.command.omega, [0.0; N]);
    assert!(r.events.contains(&Event::PlantLost { step: lost_step }));
    assert_eq!(r.sup.state(), LoopState::PlantLost);
    // More silence: still holding, no more misses counted than while running.
    for _ in 0..30 {
        assert_eq!(r.step_with(None, &[]).command.mode, Mode::Hold);
    }
    let c = *r.sup.counters();
    assert_eq!((c.misses, c.losses), (u64::from(LOST_AFTER), 1));
    // A reading returns: back to running, without pairing the old motion with the new tip.
    let updates = c.updates;
    let back = r.reading(out.command.seq, [0.0; N]);
    let back_step = r.sup.counters().steps;
    let out = r.step_with(Some(back), &[]);
    assert!(r.events.contains(&Event::PlantBack { step: back_step }));
    assert_eq!(r.sup.state(), LoopState::Running);
    assert_eq!(
        r.sup.counters().updates,
        updates,
        "no update across the gap"
    );
    assert_eq!(out.command.mode, Mode::Run);
}

#[test]
fn a_sensor_that_goes_silent_stops_the_robot_until_its_frames_come_back() {
    let mut r = rig_sensing(Goal::Point(Vector3::from(PAPER_TARGET)), 0.0, 50_000_000);
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    let moving = r.run(20);
    assert_eq!(moving.command.mode, Mode::Run);
    assert!(moving.command.omega.iter().any(|w| *w != 0.0));
    // The frames stop (the camera unplugged): the readings go on, their frame the last one.
    let frozen = r.answer();
    r.step_with(Some(frozen), &[]);
    let mut modes = Vec::new();
    for _ in 0..100 {
        let mut rd = r.answer();
        (rd.tip, rd.tip_time_ns, rd.tip_seq) = (frozen.tip, frozen.tip_time_ns, frozen.tip_seq);
        modes.push(r.step_with(Some(rd), &[]).command);
    }
    // Steering on the prediction until the timeout (50 steps), then zero rates.
    assert_eq!(modes[40].mode, Mode::Run);
    let last = modes.last().unwrap();
    assert_eq!((last.mode, last.omega), (Mode::Hold, [0.0; N]));
    assert_eq!(r.count(|e| matches!(e, Event::SensorLost { .. })), 1);
    assert!(r.sup.status().sensor_lost);
    assert_eq!(r.sup.state(), LoopState::Running, "the plant is there");
    // Frames again: the goal goes on.
    let out = r.run(5);
    assert_eq!(r.count(|e| matches!(e, Event::SensorBack { .. })), 1);
    assert_eq!(out.command.mode, Mode::Run);
    assert!(!r.sup.status().sensor_lost);
}

#[test]
fn refused_readings_are_counted_as_misses_and_never_move_the_robot() {
    let mut r = rig(Goal::HoldStart);
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    r.run(50);
    type Lie = fn(&mut Reading<N>);
    let cases: [(Lie, Rejection); 4] = [
        (|m| m.tip[0] = f64::NAN, Rejection::NotFinite),
        (|m| m.executed[3] = f64::INFINITY, Rejection::NotFinite),
        (|m| m.tip[2] += 3.0, Rejection::Jump), // the frame alone is refused
        (|m| m.cmd_seq += 1_000_000, Rejection::FutureCommand),
    ];
    for (i, (lie, why)) in cases.iter().enumerate() {
        let mut m = r.answer();
        lie(&mut m);
        let step = r.sup.counters().steps;
        let out = r.step_with(Some(m), &[]);
        assert_eq!(out.fresh, *why == Rejection::Jump, "case {i}");
        assert!(
            r.events.contains(&Event::Rejected { step, why: *why }),
            "case {i}: {:?}",
            r.events
        );
        assert!(out.command.omega.iter().all(|w| w.is_finite()));
        assert_eq!(r.sup.counters().rejected, i as u64 + 1);
        // The same reading again is not new: a plain miss, not a second rejection.
        r.step_with(Some(m), &[]);
        assert_eq!(r.sup.counters().rejected, i as u64 + 1);
        r.run(10);
    }
    // Each refused reading and its repeat; the jumping frame's reading was used, its repeat
    // was not new.
    assert_eq!(r.sup.counters().misses, 7);
    assert_eq!(r.sup.state(), LoopState::Running);
    let st = r.sup.status();
    assert!(st.tip.iter().all(|v| v.is_finite()));
    assert!(st.q.iter().all(|v| v.is_finite()));
}

/// The position task ignores the reading's orientation, garbage included: a NaN, a zero or an
/// unnormalised quaternion is neither refused nor charted, and the loop steers exactly as it
/// does with none (the pose task's refusals are `tests/tests/pose.rs`'s and the wire's).
#[test]
fn the_position_task_ignores_a_broken_orientation() {
    let broken: [Option<[f64; 4]>; 4] = [
        None,
        Some([f64::NAN, 0.0, 0.0, 1.0]),
        Some([0.0; 4]),
        Some([3.0, -7.0, f64::INFINITY, 0.5]),
    ];
    let mut commands = Vec::new();
    for o in broken {
        let mut r = rig(Goal::Point(Vector3::from(PAPER_TARGET)));
        let first = r.reading(0, [0.0; N]);
        r.step_with(Some(first), &[]);
        for _ in 0..200 {
            let mut m = r.answer();
            m.tip_orientation = o;
            r.step_with(Some(m), &[]);
        }
        assert_eq!(r.sup.counters().rejected, 0, "{o:?}");
        assert_eq!(r.sup.state(), LoopState::Running, "{o:?}");
        let st = r.sup.status();
        assert!(
            st.tip_orientation.is_none(),
            "{o:?}: {:?}",
            st.tip_orientation
        );
        commands.push(r.last.as_ref().unwrap().command.omega);
    }
    assert!(commands.iter().any(|w| w.iter().any(|v| *v != 0.0)));
    assert!(commands.windows(2).all(|w| w[0] == w[1]), "{commands:?}");
}

#[test]
fn a_gap_in_the_readings_skips_one_estimator_update() {
    let mut r = rig(Goal::Point(Vector3::from(PAPER_TARGET)));
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    r.run(100);
    let before = r.sup.counters().updates;
    let mut m = r.answer();
    m.seq += 1; // one reading was lost on the way
    r.seq = m.seq;
    let out = r.step_with(Some(m), &[]);
    assert!(out.fresh, "a gap is not a lie");
    assert_eq!(r.sup.counters().updates, before, "no update across the gap");
    r.run(1);
    assert_eq!(r.sup.counters().updates, before + 1);
}

#[test]
fn a_restarted_plant_is_followed_by_its_epoch() {
    let mut r = rig(Goal::Point(Vector3::from(PAPER_TARGET)));
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    r.run(100);
    // A new plant incarnation starts its sequence over, answering nothing of ours yet.
    r.plant_epoch = 2;
    r.seq = 0;
    let fresh = r.reading(0, [0.0; N]);
    assert!(r.sup.is_new(&fresh));
    let out = r.step_with(Some(fresh), &[]);
    assert!(out.fresh);
    let updates = r.sup.counters().updates;
    r.run(5);
    assert!(r.sup.counters().updates > updates, "learning resumes");
}

#[test]
fn the_watchdog_flag_is_reported_once_per_trip() {
    let mut r = rig(Goal::HoldStart);
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    for k in 0..10 {
        let mut m = r.answer();
        m.watchdog = (3..6).contains(&k) || k == 8;
        r.step_with(Some(m), &[]);
    }
    assert_eq!(r.count(|e| matches!(e, Event::PlantWatchdog { .. })), 2);
    assert!(!r.sup.status().plant_watchdog);
}

#[test]
fn overruns_are_counted_and_the_next_deadline_is_ahead() {
    let mut r = rig(Goal::HoldStart);
    let d0 = r.sup.deadline();
    assert_eq!(d0, START + PERIOD);
    r.sup.step(d0, None, [], |_| {});
    assert!(!r.sup.finish(d0 + PERIOD / 2));
    assert_eq!(r.sup.deadline(), d0 + PERIOD);
    let d1 = r.sup.deadline();
    r.sup.step(d1, None, [], |_| {});
    // A 3.5-period stall: the overrun is counted once and no step is made up for.
    assert!(r.sup.finish(d1 + 3 * PERIOD + PERIOD / 2));
    assert_eq!(r.sup.deadline(), d1 + 4 * PERIOD);
    assert_eq!(r.sup.counters().overruns, 1);
}

#[test]
fn every_change_applies_and_is_acknowledged_in_order() {
    let mut r = rig(Goal::HoldStart);
    // Hold while waiting keeps hold-start.
    r.step_with(None, &[msg(1, Change::Hold)]);
    assert_eq!(r.sup.status().goal, GoalKind::HoldStart);
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    let m = r.answer();
    let changes = [
        msg(2, Change::Gains(Vector3::new(1.0, 2.0, 3.0))),
        msg(3, Change::Feedforward(true)),
        msg(4, Change::Estimator(EstimatorKind::Kf)),
        msg(5, Change::Track(Trajectory::PAPER)),
    ];
    r.step_with(Some(m), &changes);
    let applied: Vec<u64> = r
        .events
        .iter()
        .filter_map(|e| match e {
            Event::Applied { id, step: 2 } => Some(*id),
            _ => None,
        })
        .collect();
    assert_eq!(applied, vec![2, 3, 4, 5]);
    let st = r.sup.status();
    assert_eq!(st.kp, [1.0, 2.0, 3.0]);
    assert!(st.feedforward);
    assert_eq!(st.estimator, EstimatorKind::Kf);
    assert_eq!(st.goal, GoalKind::Paper);
    // The path starts at the step the goal was set.
    let start = Trajectory::PAPER.sample(0.0).position;
    assert!((Vector3::from(st.target) - start).norm() < 1e-12);
    r.run(500);
    let later = Trajectory::PAPER.sample(0.5).position;
    assert!((Vector3::from(r.sup.status().target) - later).norm() < 0.01);
    // A requested reset is counted and reported.
    r.run(1);
    let m = r.answer();
    r.step_with(Some(m), &[msg(6, Change::ResetEstimator)]);
    assert_eq!(r.sup.counters().resets, 1);
    assert!(r.events.contains(&Event::EstimatorReset { total: 1 }));
    // Hold while running: the tip becomes the target.
    r.run(1);
    let tip_before = r.sup.status().tip;
    let m = r.answer();
    r.step_with(Some(m), &[msg(8, Change::Hold)]);
    let st = r.sup.status();
    assert_eq!(st.goal, GoalKind::Point);
    assert_eq!(st.target, tip_before, "the tip when the hold arrived");
}

#[test]
fn the_final_hold_is_zero_and_follows_the_last_command() {
    let mut r = rig(Goal::Point(Vector3::from(PAPER_TARGET)));
    let first = r.reading(0, [0.0; N]);
    r.step_with(Some(first), &[]);
    let last = r.run(50);
    let hold = r.sup.final_hold();
    assert_eq!(hold.seq, last.command.seq + 1);
    assert_eq!((hold.mode, hold.omega), (Mode::Hold, [0.0; N]));
}

#[test]
fn codes_round_trip_and_garbage_is_refused() {
    for s in LoopState::ALL {
        assert_eq!(LoopState::try_from(s.code()), Ok(s));
        assert_eq!(s.as_str().parse::<LoopState>().unwrap(), s);
    }
    for g in GoalKind::ALL {
        assert_eq!(GoalKind::try_from(g.code()), Ok(g));
    }
    for k in EstimatorKind::ALL {
        assert_eq!(EstimatorKind::try_from(k.code()), Ok(k));
    }
    assert!(LoopState::try_from(3).is_err());
    assert!(Mode::try_from(u32::MAX).is_err());
    let e = "ekf".parse::<EstimatorKind>().unwrap_err().to_string();
    assert!(e.contains("stkf, stkf-paper, kf, broyden, model"), "{e}");
}

#[test]
fn the_start_up_excitation_moves_every_joint_before_the_goal_starts() {
    let mut r = rig_with(Goal::Point(Vector3::from(PAPER_TARGET)), 0.5);
    r.run(100);
    let st = r.sup.status();
    assert!(st.exciting, "excitation runs first");
    assert!(
        st.goal_age_s < 0.0,
        "the goal's clock waits: {}",
        st.goal_age_s
    );
    assert!(st.steady_rms_error_m.is_none());
    let moved = r.plant.q().map(f64::abs);
    assert!(
        moved.iter().all(|m| *m > 1e-4),
        "every joint moves: {moved}"
    );
    r.run(450);
    let st = r.sup.status();
    assert!(!st.exciting, "over after 0.5 s");
    assert!(st.goal_age_s >= 0.0);
    assert_eq!(st.counters.resets, 0);
}

#[test]
fn no_excitation_without_a_goal_and_an_operator_goal_ends_it() {
    let mut r = rig_with(Goal::HoldStart, 0.5);
    r.run(50);
    assert!(
        !r.sup.status().exciting,
        "a loop asked for nothing does not move the robot"
    );
    assert_eq!(*r.plant.q(), YoubotQ::zeros());

    let mut r = rig_with(Goal::Point(Vector3::from(PAPER_TARGET)), 0.5);
    r.run(50);
    assert!(r.sup.status().exciting);
    let msg = ControlMsg {
        id: 1,
        change: Change::Goto(Vector3::from(PAPER_TARGET)),
    };
    let a = r.answer();
    r.step_with(Some(a), &[msg]);
    let st = r.sup.status();
    assert!(
        !st.exciting && st.goal_age_s >= 0.0,
        "the operator's goal starts now"
    );
}

#[test]
fn stop_zeroes_the_command_of_the_step_it_is_acknowledged_in_until_release() {
    let mut r = rig(Goal::Point(Vector3::from(PAPER_TARGET)));
    let before = r.run(500).command;
    assert_eq!(before.mode, Mode::Run, "moving before the stop");
    let moving = before.omega.iter().fold(0.0f64, |m, w| m.max(w.abs()));
    let a = r.answer();
    let out = r.step_with(Some(a), &[msg(3, Change::Stop)]);
    let Some(Event::Applied { step, .. }) = r
        .events
        .iter()
        .rev()
        .find(|e| matches!(e, Event::Applied { id: 3, .. }))
        .copied()
    else {
        panic!("the stop was not acknowledged")
    };
    // The very step that acknowledges it commands nothing.
    assert_eq!(
        (out.command.mode, out.command.omega),
        (Mode::Hold, [0.0; N])
    );
    assert_eq!(r.sup.status().stopped_step, Some(step));
    // Goals and a second stop change nothing while stopped: still zero, still the first step.
    let a = r.answer();
    r.step_with(
        Some(a),
        &[
            msg(4, Change::Goto(Vector3::new(0.5, 0.0, 0.3))),
            msg(5, Change::Stop),
        ],
    );
    for _ in 0..200 {
        let out = r.run(1);
        assert_eq!(out.command.omega, [0.0; N]);
    }
    assert_eq!(r.sup.status().stopped_step, Some(step));
    // Release: the goal is the tip where it stopped, so the first command after it is small
    // (what remains is the posture task's slow drift in the null space, not a jump back).
    let tip = r.sup.status().tip;
    let a = r.answer();
    r.step_with(Some(a), &[msg(6, Change::Release)]);
    let st = r.sup.status();
    assert_eq!((st.stopped_step, st.target), (None, tip));
    let out = r.run(1);
    let biggest = out.command.omega.iter().fold(0.0f64, |m, w| m.max(w.abs()));
    assert!(
        biggest < 0.02 * moving,
        "no jump on resume: {biggest} vs {moving} before the stop"
    );
}

/// A rig like [`rig`] with a controller of one's own.
fn rig_controlled(goal: Goal, controller: ControllerConfig<N>) -> Rig {
    let mut r = rig(goal);
    r.sup.servo.set_controller(controller);
    r
}

/// The run of [`up_to_the_top`].
struct Joystick {
    /// The lowest σ_min seen.
    lowest: f64,
    /// The largest tip error while the stream ran, m.
    worst_error: f64,
    states: Vec<Singularity>,
    rig: Rig,
}

/// With the exact Jacobian (`model`, so that only the guard is tested), drives the tip to the
/// paper's target, then holds a joystick up for 10 s: a stream whose setpoint rises at 0.1 m/s
/// to the top of the reach (the arm stretched, σ_min = 0 there) and whose velocity stays,
/// with feed-forward on.
fn up_to_the_top(band: SingularityBand) -> Joystick {
    let nominal = Youbot::paper();
    let mut cfg = ControllerConfig::new(2.0, 5.0);
    cfg.limit_rates(&nominal.velocity_limits());
    cfg.accel_limits = nominal.acceleration_limits().into();
    cfg.singularity = band;
    let mut r = rig_controlled(Goal::Point(Vector3::from(PAPER_TARGET)), cfg);
    r.sup.servo.switch_estimator(EstimatorKind::Model);
    r.run(6000);
    assert!(r.sup.status().error_m < 1e-3, "{}", r.sup.status().error_m);
    cfg.feedforward = true;
    r.sup.servo.set_controller(cfg);
    let top = nominal.forward(&YoubotQ::zeros()).z;
    let start = r.sup.status().tip;
    let speed = 0.1;
    let (mut lowest, mut worst_error) = (f64::INFINITY, 0.0f64);
    let mut states = Vec::new();
    for k in 0..10_000u64 {
        let z = (start[2] + speed * k as f64 * 1e-3).min(top);
        let a = r.answer();
        let setpoint = Change::Stream {
            position: Vector3::new(start[0], start[1], z),
            velocity: Vector3::new(0.0, 0.0, speed),
        };
        r.step_with(Some(a), &[msg(k + 10, setpoint)]);
        let st = r.sup.status();
        // The arm's own σ_min (the guard reports none when it is off).
        let gram = crate::controller::weighted(&cfg, &r.plant.true_jacobian()).gram;
        lowest = lowest.min(crate::controller::smallest_eigenvalue_psd3(&gram).sqrt());
        worst_error = worst_error.max(st.error_m);
        states.push(st.singularity);
    }
    Joystick {
        lowest,
        worst_error,
        states,
        rig: r,
    }
}

#[test]
fn a_joystick_held_against_the_top_of_the_reach_halts_at_the_band_and_leaving_works() {
    let band = SingularityBand::default();
    let mut run = up_to_the_top(band);
    assert!(run.states.contains(&Singularity::Slowing), "never slowed");
    assert_eq!(run.states.last(), Some(&Singularity::Halted));
    // Braked before the halt, not through it.
    assert!(
        run.lowest >= 0.95 * band.halt,
        "σ_min fell to {}, past the halt at {}",
        run.lowest,
        band.halt
    );
    // The tip went along as far as it could: no detour on the way.
    assert!(run.worst_error < 0.01, "{}", run.worst_error);
    // Without the guard the same joystick stretches the arm out straight.
    let off = up_to_the_top(SingularityBand::OFF);
    assert!(off.lowest < band.halt / 100.0, "{}", off.lowest);
    assert!(off.states.iter().all(|s| *s == Singularity::Clear));
    // Back down: the halt lets go once σ_min is above the release, and the goal is reached.
    let r = &mut run.rig;
    let a = r.answer();
    r.step_with(
        Some(a),
        &[msg(1, Change::Goto(Vector3::from(PAPER_TARGET)))],
    );
    r.run(8000);
    let st = r.sup.status();
    assert!(st.error_m < 1e-3, "{}", st.error_m);
    assert_eq!(st.singularity, Singularity::Clear);
    assert!(st.sigma_min > band.release(), "{}", st.sigma_min);
}

#[test]
fn leaving_the_singular_home_pose_is_never_slowed() {
    // The default loop: stkf from the youBot's home (σ_min = 0) to the paper's target.
    let mut r = rig(Goal::Point(Vector3::from(PAPER_TARGET)));
    let mut lowest = f64::INFINITY;
    for _ in 0..8000 {
        r.run(1);
        let st = r.sup.status();
        lowest = lowest.min(st.sigma_min);
        assert_eq!(
            st.singularity,
            Singularity::Clear,
            "at σ_min {}",
            st.sigma_min
        );
    }
    assert!(lowest < 1e-9, "the start is singular: {lowest}");
    assert!(r.sup.status().error_m < 1e-3, "{}", r.sup.status().error_m);
}

#[test]
fn a_plant_of_another_joint_count_is_refused_and_told_once() {
    let mut r = rig(Goal::HoldStart);
    for k in 0..20 {
        let mut m = r.reading(0, [0.0; N]);
        m.joints = 6;
        let step = r.sup.counters().steps;
        let out = r.step_with(Some(m), &[]);
        assert!(!out.fresh);
        assert_eq!(out.command.omega, [0.0; N]);
        let told = r.events.iter().filter(|e| {
            matches!(
                e,
                Event::Rejected {
                    why: Rejection::JointCount {
                        plant: 6,
                        daemon: 8
                    },
                    ..
                }
            )
        });
        assert_eq!(told.count(), 1, "step {step}: {:?}", r.events);
        assert_eq!(r.sup.counters().rejected, k + 1);
    }
    assert_eq!(r.sup.state(), LoopState::WaitingForPlant);
    let m = r.reading(0, [0.0; N]);
    assert!(
        r.step_with(Some(m), &[]).fresh,
        "its own robot's reading is taken"
    );
    assert_eq!(r.sup.state(), LoopState::Running);
    let text = Rejection::JointCount {
        plant: 6,
        daemon: 8,
    }
    .to_string();
    assert!(
        text.contains("6 joints") && text.contains("controls 8"),
        "{text}"
    );
}

/// Faults are the loop's own rule now, offline and live alike: each fault event raises a
/// fault carrying the steps before it, the same kind at most once per `DEBOUNCE_STEPS`, and
/// the caller takes each once.
#[test]
fn faults_are_raised_with_their_history_and_debounced() {
    use crate::faults::{FaultKind, DEBOUNCE_STEPS, HISTORY};
    let mut r = rig(Goal::Point(Vector3::from(PAPER_TARGET)));
    r.run(100);
    assert_eq!(r.sup.take_faults().count(), 0, "none yet");
    // The plant goes quiet: lost after LOST_AFTER missed steps.
    for _ in 0..LOST_AFTER {
        r.step_with(None, &[]);
    }
    let faults: Vec<_> = r.sup.take_faults().collect();
    assert_eq!(
        faults.len(),
        1,
        "{:?}",
        faults.iter().map(|f| f.kind).collect::<Vec<_>>()
    );
    let f = faults[0];
    assert_eq!(f.kind, FaultKind::PlantLost);
    assert_eq!(f.step, 100 + u64::from(LOST_AFTER) - 1);
    let steps: Vec<u64> = f.history.iter().map(|s| s.step).collect();
    assert_eq!(steps.len(), HISTORY);
    assert_eq!(
        *steps.last().unwrap(),
        f.step - 1,
        "the steps before it, in order"
    );
    assert!(steps.windows(2).all(|w| w[1] == w[0] + 1));
    assert_eq!(r.sup.take_faults().count(), 0, "taken once");
    // Back, and lost again soon: the second loss is debounced; one much later is not.
    r.run(10);
    for _ in 0..LOST_AFTER {
        r.step_with(None, &[]);
    }
    assert_eq!(r.sup.take_faults().count(), 0, "debounced");
    r.run(DEBOUNCE_STEPS as usize);
    for _ in 0..LOST_AFTER {
        r.step_with(None, &[]);
    }
    assert_eq!(
        r.sup.take_faults().map(|f| f.kind).collect::<Vec<_>>(),
        vec![FaultKind::PlantLost]
    );
    // An e-stop is a fault too, raised in the step that applies it.
    r.run(5);
    let a = r.answer();
    let out = r.step_with(Some(a), &[msg(9, Change::Stop)]);
    assert_eq!(out.command.omega, [0.0; N]);
    assert_eq!(
        r.sup.take_faults().map(|f| f.kind).collect::<Vec<_>>(),
        vec![FaultKind::EStop]
    );
}

/// A change the daemon's control server withdrew (it answered "rejected": the loop did not
/// take it in time) is never applied, not even acknowledged; one whose claim the loop takes
/// applies as usual. Without claims (offline) every change applies.
#[test]
fn a_withdrawn_change_never_applies() {
    use crate::claims::{Claims, Withdrawal};
    let claims = Arc::new(Claims::default());
    let mut r = rig(Goal::HoldStart);
    r.sup =
        std::mem::replace(&mut r.sup, rig(Goal::HoldStart).sup).with_claims(Arc::clone(&claims));
    r.run(20);
    let target = Vector3::new(1.0, 0.75, 0.25);
    claims.pending(1);
    assert_eq!(claims.withdraw(1), Withdrawal::Withdrawn);
    let a = r.answer();
    r.step_with(Some(a), &[msg(1, Change::Goto(target))]);
    assert_eq!(r.count(|e| matches!(e, Event::Applied { .. })), 0);
    assert_ne!(r.sup.status().target, <[f64; 3]>::from(target));
    claims.pending(2);
    let a = r.answer();
    r.step_with(Some(a), &[msg(2, Change::Goto(target))]);
    assert_eq!(r.count(|e| matches!(e, Event::Applied { id: 2, .. })), 1);
    assert_eq!(claims.withdraw(2), Withdrawal::AlreadyTaken);
    assert_eq!(r.sup.status().target, <[f64; 3]>::from(target));
}

/// The steps the daemon counts allocations in: those that ran with a plant from start to end
/// (running before and after, a fresh reading, the plant not leaving).
#[test]
fn only_steps_with_a_plant_throughout_are_steady() {
    let mut r = rig(Goal::HoldStart);
    let first = r.reading(0, [0.0; N]);
    assert!(!r.step_with(Some(first), &[]).with_plant, "connecting");
    assert!(r.run(10).with_plant);
    assert!(!r.step_with(None, &[]).with_plant, "a miss");
    assert!(r.run(1).with_plant);
    let mut goodbye = r.answer();
    goodbye.leaving = true;
    assert!(
        !r.step_with(Some(goodbye), &[]).with_plant,
        "the plant leaving"
    );
}

/// The goal-progress check in the loop: a converging goto goes moving → reached with no alarm;
/// an e-stop held for longer than the stall time is not judged (the robot is meant to stand
/// still), and after the release the hold it makes is reached, again with no alarm.
#[test]
fn a_reached_goal_and_a_long_e_stop_raise_no_progress_alarm() {
    use crate::progress::Progress;
    let mut r = rig(Goal::HoldStart);
    r.run(2);
    let a = r.answer();
    r.step_with(
        Some(a),
        &[msg(1, Change::Goto(Vector3::from(PAPER_TARGET)))],
    );
    r.run(500);
    assert_eq!(r.sup.status().progress, Progress::Moving);
    r.run(8000);
    assert_eq!(r.sup.status().progress, Progress::Reached);
    let a = r.answer();
    r.step_with(
        Some(a),
        &[msg(2, Change::Goto(Vector3::new(0.5, 0.0, 0.3)))],
    );
    r.run(300);
    let a = r.answer();
    r.step_with(Some(a), &[msg(3, Change::Stop)]);
    r.run(5000);
    let st = r.sup.status();
    assert!(
        st.error_m > 0.1,
        "stopped short of the target: {}",
        st.error_m
    );
    assert_eq!(st.progress, Progress::NotJudged);
    let a = r.answer();
    r.step_with(Some(a), &[msg(4, Change::Release)]);
    r.run(200);
    assert_eq!(r.sup.status().progress, Progress::Reached);
    assert_eq!(r.count(|e| matches!(e, Event::Progress { .. })), 0);
    assert!(r
        .sup
        .take_faults()
        .all(|f| f.kind != crate::faults::FaultKind::GoalNotReached));
}

/// A point goal whose tip cannot get closer: the exact model, seen through a sensor turned by
/// 100°, points every command the wrong way. It is told as failing (stalled or diverging) with
/// the estimator as its cause and raised as a fault with the cause in its detail; a new goal
/// clears the judgement.
#[test]
fn a_goal_driven_the_wrong_way_is_told_with_its_cause() {
    use crate::progress::Cause;
    let turned = PlantOptions {
        sensor_yaw_deg: 100.0,
        ..PlantOptions::default()
    };
    let mut r = rig_of(Goal::HoldStart, 0.0, 0, EstimatorKind::Model, &turned);
    r.run(2);
    let a = r.answer();
    r.step_with(
        Some(a),
        &[msg(1, Change::Goto(Vector3::new(0.6, 0.3, 0.4)))],
    );
    let mut told = None;
    for _ in 0..5000 {
        r.run(1);
        told = r.events.iter().find_map(|e| match e {
            Event::Progress {
                progress, cause, ..
            } => Some((*progress, *cause)),
            _ => None,
        });
        if told.is_some() {
            break;
        }
    }
    let (progress, cause) = told.expect("never told");
    assert!(progress.failing(), "{progress:?}");
    assert_eq!(cause, Cause::Estimator);
    let fault = r
        .sup
        .take_faults()
        .find(|f| f.kind == crate::faults::FaultKind::GoalNotReached)
        .expect("raised as a fault");
    let detail = crate::faults::robot_fault_text(&fault.detail);
    assert!(detail.contains("cause: estimator"), "{detail}");
    let a = r.answer();
    r.step_with(Some(a), &[msg(2, Change::Hold)]);
    assert_eq!(r.sup.status().progress_cause, Cause::None);
    assert!(!r.sup.status().progress.failing());
}

/// A daemon's posture gains follow the goal: none on a point (the paper's law), the path's on
/// a path or a stream, switched at each new goal, so a long path never leaves the redundant
/// joints wherever they wandered.
#[test]
fn the_posture_gain_follows_the_goal() {
    let mut r = rig(Goal::HoldStart);
    r.sup.cfg.posture_gains = Some((0.0, 1.0));
    r.run(2);
    let gain = |r: &Rig| r.sup.servo().controller().posture_gain;
    let a = r.answer();
    r.step_with(
        Some(a),
        &[msg(1, Change::Goto(Vector3::new(0.5, 0.0, 0.4)))],
    );
    assert_eq!(gain(&r), 0.0);
    let circle = Trajectory::Circle {
        center: Vector3::new(0.5, 0.0, 0.4),
        radius: 0.05,
        period: 10.0,
    };
    let a = r.answer();
    r.step_with(Some(a), &[msg(2, Change::Track(circle))]);
    assert_eq!(gain(&r), 1.0);
    let a = r.answer();
    r.step_with(Some(a), &[msg(3, Change::Hold)]);
    assert_eq!(gain(&r), 0.0);
}
