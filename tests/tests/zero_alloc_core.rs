//! Zero heap allocations per step in the core: every estimator, the controller, and the simulated
//! plant, counted by a global allocator over thousands of steps after warm-up.
//!
//! Only allocations made on the measuring thread while it is armed are counted, in thread-local
//! counters, so neither the harness's threads nor the other test running in parallel can
//! disturb the count.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Arc;

use jservo_daemon::controller::ControllerConfig;
use jservo_daemon::estimator::{EstimatorKind, EstimatorSetup, KalmanConfig};
use jservo_daemon::servo::{Servo, ServoInput};
use jservo_daemon::trajectory::Trajectory;
use jservo_plant::{Kinematics, PlantOptions, SimPlant, Youbot, YoubotQ};

struct Counting;
thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static FREES: Cell<u64> = const { Cell::new(0) };
}

fn count(cell: &'static std::thread::LocalKey<Cell<u64>>) {
    if ARMED.with(|a| a.get()) {
        cell.with(|c| c.set(c.get() + 1));
    }
}

fn counted() -> (u64, u64) {
    (ALLOCS.with(|c| c.get()), FREES.with(|c| c.get()))
}

fn reset() {
    ALLOCS.with(|c| c.set(0));
    FREES.with(|c| c.set(0));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(&ALLOCS);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count(&FREES);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        count(&ALLOCS);
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn every_estimator_step_is_allocation_free() {
    let ts = 1e-3;
    for kind in EstimatorKind::ALL {
        let nominal: Arc<dyn Kinematics<8>> = Arc::new(Youbot::paper());
        let setup = EstimatorSetup {
            kalman: KalmanConfig::default(),
            broyden_gain: 1.0,
            nominal: Arc::clone(&nominal),
            ts,
        };
        let mut controller = ControllerConfig::new(1.75, 5.0);
        controller.feedforward = true;
        let mut servo = Servo::new(kind, setup, controller, nominal.jacobian(&YoubotQ::zeros()));
        let options = PlantOptions {
            noise_m: 1e-5,
            sensor_yaw_deg: 30.0,
            delay_steps: 1,
            ..PlantOptions::default()
        };
        let mut plant =
            SimPlant::new(Box::new(Youbot::paper()), YoubotQ::zeros(), &options).unwrap();
        let path = Trajectory::PAPER;
        let mut executed = YoubotQ::zeros();
        let mut updates = 0;
        let mut step = |k: u64, executed: &mut YoubotQ| {
            let sp = path.sample(k as f64 * ts);
            let out = servo.step(
                &ServoInput {
                    tip: plant.measure(),
                    q: *plant.q(),
                    executed: *executed,
                    target: sp.position,
                    target_velocity: sp.velocity,
                },
                ts,
            );
            *executed = plant.apply(&out.control.omega, ts).executed;
            out.outcome
        };
        for k in 0..500 {
            step(k, &mut executed);
        }
        reset();
        ARMED.with(|a| a.set(true));
        for k in 500..10_500 {
            if step(k, &mut executed) == jservo_daemon::estimator::Outcome::Updated {
                updates += 1;
            }
        }
        ARMED.with(|a| a.set(false));
        let (allocs, frees) = counted();
        assert_eq!(
            (allocs, frees),
            (0, 0),
            "{kind}: allocations in 10,000 steps"
        );
        assert!(
            updates > 9_000,
            "{kind}: only {updates} updates: the test must exercise them"
        );
        // Switching estimator is allocation-free too (it happens on the control thread).
        ARMED.with(|a| a.set(true));
        servo.switch_estimator(EstimatorKind::Kf);
        servo.switch_estimator(kind);
        ARMED.with(|a| a.set(false));
        assert_eq!(counted().0, 0, "{kind}: switch allocated");
    }
}

#[test]
fn the_counter_sees_an_allocation() {
    reset();
    ARMED.with(|a| a.set(true));
    let v: Vec<u8> = std::hint::black_box(Vec::with_capacity(16));
    ARMED.with(|a| a.set(false));
    drop(v);
    assert!(counted().0 >= 1, "the counting allocator must count");
}
