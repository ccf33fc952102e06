//! Zero heap allocations per step in the core: the control loop's state machine (validation,
//! every estimator, the controller, operators' changes) and the simulated plant, counted by the
//! counting allocator the binaries install, over 10,000 steps after warm-up.
//!
//! The allocator counts only on threads that armed it, so neither the harness's threads nor
//! the other test running in parallel can disturb the count.

use std::sync::Arc;

use jservo_core::controller::ControllerConfig;
use jservo_core::estimator::{AnchoredConfig, EstimatorKind, EstimatorSetup, KalmanConfig};
use jservo_core::servo::Servo;
use jservo_core::supervisor::{
    Change, ControlMsg, Goal, Mode, Reading, StepOutput, Supervisor, SupervisorConfig,
};
use jservo_core::trajectory::Trajectory;
use jservo_model::{Kinematics, PlantOptions, SimPlant, Youbot, YoubotQ, YOUBOT_DOF};
use jservo_wire::alloc_count;
use nalgebra::{SVector, Vector3};

const PERIOD: u64 = 1_000_000;

/// Allocations and frees made by `f` on this thread.
fn counted(f: impl FnOnce()) -> (u64, u64) {
    let before = alloc_count::counts();
    alloc_count::arm(true);
    f();
    alloc_count::arm(false);
    let after = alloc_count::counts();
    (after.0 - before.0, after.1 - before.1)
}

struct Loop {
    sup: Supervisor<YOUBOT_DOF>,
    plant: SimPlant<YOUBOT_DOF>,
    now: u64,
    seq: u64,
    last: Option<StepOutput<YOUBOT_DOF>>,
}

impl Loop {
    fn new(kind: EstimatorKind) -> Loop {
        let nominal: Arc<dyn Kinematics<YOUBOT_DOF>> = Arc::new(Youbot::paper());
        let setup = EstimatorSetup {
            anchored: AnchoredConfig {
                sigma: 1e-4,
                ..AnchoredConfig::default()
            },
            kalman: KalmanConfig::default(),
            broyden_gain: 1.0,
            nominal: Arc::clone(&nominal),
            ts: PERIOD as f64 * 1e-9,
            task: Default::default(),
        };
        let mut controller = ControllerConfig::new(1.75, 5.0);
        controller.feedforward = true;
        let servo = Servo::new(
            kind,
            setup,
            controller,
            nominal.jacobian(&YoubotQ::zeros()),
            0.0,
        );
        let cfg = SupervisorConfig {
            period_ns: PERIOD,
            lost_after: 20,
            max_tip_speed: 20.0,
            settle_s: 3.0,
            // The start-up excitation runs too (its steps allocate nothing either).
            excite_s: 1.0,
            stream_timeout_ns: 100_000_000,
            sensor_timeout_ns: 0,
            posture_gains: None,
        };
        // A real sensor: a 250 Hz camera, 8 ms late with jitter, noisy, with outliers and
        // dropped frames, on lagging drives with noisy encoders.
        let options = PlantOptions {
            noise_m: 1e-4,
            sensor_yaw_deg: 30.0,
            sensor_rate_hz: 250.0,
            sensor_latency_s: 0.008,
            sensor_jitter_s: 0.002,
            outlier_prob: 0.01,
            dropout_prob: 0.02,
            actuator_tau_s: 0.01,
            encoder_noise_rad: 1e-5,
            ..PlantOptions::default()
        };
        Loop {
            sup: Supervisor::new(cfg, servo, nominal, Goal::Track(Trajectory::PAPER), 9, 0),
            plant: SimPlant::new(Box::new(Youbot::paper()), YoubotQ::zeros(), &options).unwrap(),
            now: 0,
            seq: 0,
            last: None,
        }
    }

    /// The plant applies the last command, answers, and the loop steps on it with `changes`.
    fn step(&mut self, changes: &[ControlMsg]) {
        let (cmd_seq, executed) = match self.last {
            Some(out) => {
                let c = out.command;
                let w = if c.mode == Mode::Run {
                    SVector::from(c.omega)
                } else {
                    SVector::zeros()
                };
                let applied = self.plant.apply(&w, PERIOD as f64 * 1e-9);
                let mut e = [0.0; YOUBOT_DOF];
                e.copy_from_slice(applied.executed.as_slice());
                (c.seq, e)
            }
            None => (0, [0.0; YOUBOT_DOF]),
        };
        self.seq += 1;
        let mut q = [0.0; YOUBOT_DOF];
        q.copy_from_slice(self.plant.encoders().as_slice());
        let frame = self.plant.frame();
        let ns = |t: f64| (t * 1e9).round() as u64;
        let reading = Reading {
            epoch: 1,
            seq: self.seq,
            cmd_epoch: if cmd_seq == 0 { 0 } else { 9 },
            cmd_seq,
            time_ns: ns(self.plant.time()),
            q,
            executed,
            tip: frame.tip.into(),
            tip_time_ns: ns(frame.time),
            tip_seq: frame.seq,
            tip_orientation: None,
            watchdog: false,
            leaving: false,
            link_success_rate: f64::NAN,
            link_lost: 0,
            robot_faults: 0,
            robot_fault: [0; jservo_core::faults::ROBOT_FAULT_LEN],
            joints: 8,
        };
        self.now = self.sup.deadline();
        let out = self
            .sup
            .step(self.now, Some(&reading), changes.iter().copied(), |_| {});
        self.sup.finish(self.now + 1000);
        std::hint::black_box(self.sup.status());
        self.last = Some(out);
    }
}

#[test]
fn every_estimator_step_is_allocation_free() {
    for kind in EstimatorKind::ALL {
        let mut l = Loop::new(kind);
        for _ in 0..500 {
            l.step(&[]);
        }
        let updates = l.sup.counters().updates;
        let (allocs, frees) = counted(|| {
            for _ in 0..10_000 {
                l.step(&[]);
            }
        });
        assert_eq!(
            (allocs, frees),
            (0, 0),
            "{kind}: allocations in 10,000 steps"
        );
        let updates = l.sup.counters().updates - updates;
        // 250 frames a second over 10 s (the velocity-pair estimators use fewer: they wait
        // for motion above the noise).
        let want = if matches!(kind, EstimatorKind::StkfPaper | EstimatorKind::Broyden) {
            200
        } else {
            2_000
        };
        assert!(
            updates > want,
            "{kind}: only {updates} updates: the test must exercise them"
        );
        // Operators' changes are applied on the control thread: allocation-free too.
        let changes = [
            ControlMsg {
                id: 1,
                change: Change::Estimator(EstimatorKind::Kf),
            },
            ControlMsg {
                id: 2,
                change: Change::Estimator(kind),
            },
            ControlMsg {
                id: 3,
                change: Change::Gains(Vector3::new(1.0, 2.0, 3.0)),
            },
            ControlMsg {
                id: 4,
                change: Change::Goto(Vector3::new(0.5, 0.2, 0.3)),
            },
            ControlMsg {
                id: 5,
                change: Change::ResetEstimator,
            },
            ControlMsg {
                id: 6,
                change: Change::Track(Trajectory::PAPER),
            },
            ControlMsg {
                id: 7,
                change: Change::Hold,
            },
            ControlMsg {
                id: 8,
                change: Change::Feedforward(false),
            },
        ];
        let (allocs, _) = counted(|| l.step(&changes));
        assert_eq!(allocs, 0, "{kind}: applying changes allocated");
        // Missed readings, a lost plant and its return: the rules' other paths.
        let (allocs, _) = counted(|| {
            for _ in 0..30 {
                let now = l.sup.deadline();
                l.sup.step(now, None, [], |_| {});
                l.sup.finish(now + 1000);
            }
            l.last = None;
            for _ in 0..100 {
                l.step(&[]);
            }
        });
        assert_eq!(allocs, 0, "{kind}: loss and recovery allocated");
    }
}

#[test]
fn the_counter_sees_an_allocation() {
    let (allocs, frees) = counted(|| {
        let v: Vec<u8> = std::hint::black_box(Vec::with_capacity(16));
        drop(v);
    });
    assert!(
        allocs >= 1 && frees >= 1,
        "the counting allocator must count"
    );
}

/// The pose task's loop (`Supervisor<7, 6>` on the Panda, every estimator, a noisy sensor
/// turned 90° measuring the orientation too, the simulated plant) allocates nothing per step:
/// counted from the 1000th step of an offline run to its last (10,000 steps).
#[test]
fn the_pose_task_loop_is_allocation_free() {
    use jservo_core::offline::{self, Scenario, SimSpec};
    use jservo_core::task::TaskKind;
    use jservo_model::chain::ChainModel;

    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../plant/robots/panda.urdf");
    let chain = jservo_urdf::chain_from_file(&path, None, "panda_link8").unwrap();
    let panda = ChainModel::<7>::new(chain, "panda").unwrap();
    let q0 = SVector::<f64, 7>::from([0.0, -0.3, 0.0, -2.0, 0.0, 1.9, 0.8]);
    for kind in EstimatorKind::ALL {
        let mut spec = SimSpec::paper(Scenario::Regulation, kind);
        spec.task = TaskKind::Pose;
        spec.duration_s = 10.0;
        spec.excite_s = 1.0;
        spec.plant.sensor_yaw_deg = 90.0;
        spec.plant.noise_m = 1e-4;
        spec.plant.noise_rad = 1e-3;
        spec.target = Some((panda.forward(&q0) + Vector3::new(0.05, 0.05, -0.05)).into());
        let nominal: Arc<dyn Kinematics<7>> = Arc::new(panda.clone());
        // Armed at step 1000, read at the last step (the run's set-up and teardown allocate
        // and free, its steps must not).
        let counts = std::cell::Cell::new(((0, 0), None));
        let summary =
            offline::run_for::<7, 6, ()>(&spec, Box::new(panda.clone()), nominal, &q0, |r| {
                if r.k == 1000 {
                    counts.set((alloc_count::counts(), None));
                    alloc_count::arm(true);
                } else if r.k == 10_999 {
                    alloc_count::arm(false);
                    counts.set((counts.get().0, Some(alloc_count::counts())));
                }
                Ok(())
            })
            .unwrap()
            .unwrap();
        let (before, after) = counts.get();
        let after = after.expect("the counts were read at the last step");
        let (allocs, frees) = (after.0 - before.0, after.1 - before.1);
        assert_eq!(summary.steps, 11_000, "{kind}");
        assert_eq!(
            (allocs, frees),
            (0, 0),
            "{kind}: allocations over 10,000 pose steps"
        );
    }
}
