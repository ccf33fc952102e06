//! The real-time loop: the real `jservod` and `jservo-plant sim` processes over real iceoryx2
//! shared memory, each test under its own robot name. Tests wait for conditions in the status
//! (never for a fixed time) and assert behaviour and counts, never a latency: these VMs stall
//! for milliseconds.

use jservo_core::health::Health;
use jservo_core::supervisor::LoopState;
use jservo_tests::{code, robot, run, scratch, stderr, stdout, Proc, StatusReader};

/// Kp 2 instead of the paper's 0.7 so that 1 mm is reached in ~3.6 s instead of ~10 s.
const FAST: [&str; 4] = ["--goto", "1,0.75,0.25", "--kp", "2"];

fn plant(robot: &str) -> Proc {
    let p = Proc::spawn("jservo-plant", &["sim", "--robot", robot]);
    p.expect("ready, waiting for commands");
    p
}

fn daemon(robot: &str, extra: &[&str]) -> Proc {
    let d = Proc::spawn("jservod", &[&["--robot", robot][..], extra].concat());
    d.expect("waiting for the plant");
    d
}

fn running(st: &jservo_wire::control::Status) -> bool {
    st.state() == Ok(LoopState::Running)
}

#[test]
fn regulation_over_shared_memory_reaches_the_target() {
    let r = robot("reg");
    let dir = scratch("hgrm");
    let hgrm = dir.to_str().unwrap();
    let mut d = daemon(&r, &[&["--hgrm-dir", hgrm][..], &FAST].concat());
    let mut p = plant(&r);
    let mut status = StatusReader::new(&r);
    status.wait("the tip within 1 mm", |st| running(st) && st.error_m < 1e-3);
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    let err = d.summary_value("final error");
    assert!(err < 1e-3, "final error {err} m\n{}", d.stdout());
    assert_eq!(d.summary_value("estimator resets"), 0.0);
    assert!(d.summary_value("estimator updates") > 1000.0);
    // The summary names the goal that was active, and the final hold.
    assert!(d.stdout().contains("with goal point"), "{}", d.stdout());
    assert!(d.stdout().contains("sent a final zero-rate hold"));
    // The plant's watchdog notices that the daemon stopped commanding.
    p.expect("watchdog: no command");
    assert_eq!(p.stop(), 0, "{}", p.stderr());
    assert!(p.summary_value("  commands applied") > 1000.0);

    // The summary table and the .hgrm files.
    let out = d.stdout();
    for series in [
        "wake-up latency",
        "step compute",
        "cmd→meas round trip",
        "period",
    ] {
        let line = out.lines().find(|l| l.starts_with(series)).expect(series);
        assert_eq!(
            line.split_whitespace().count() - series.split(' ').count(),
            7,
            "{line}"
        );
    }
    let steps = d.summary_value("steps") as u64;
    for name in ["wake", "compute", "round_trip", "period"] {
        let text = std::fs::read_to_string(dir.join(format!("{name}.hgrm"))).expect(name);
        let rows: Vec<Vec<f64>> = text
            .lines()
            .skip(2)
            .take_while(|l| !l.starts_with('#'))
            .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
            .collect();
        assert!(rows.len() > 10, "{name}.hgrm has {} rows", rows.len());
        for w in rows.windows(2) {
            assert!(
                w[1][0] >= w[0][0] && w[1][1] >= w[0][1],
                "{name}.hgrm not monotonic"
            );
        }
        let last = rows.last().unwrap();
        assert_eq!(last[1], 1.0, "{name}.hgrm must end at percentile 1");
        assert!(text.contains("#[Max     =") && text.contains("Total count"));
        let total = last[2] as u64;
        match name {
            "wake" | "compute" => assert_eq!(total, steps),
            "period" => assert_eq!(total, steps - 1),
            _ => assert!(total > steps / 2, "round trips {total} of {steps} steps"),
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_control_thread_does_not_allocate_over_10000_moving_steps() {
    let r = robot("alloc");
    // Tracking keeps the robot moving and the estimator updating; 2 kHz.
    let mut d = daemon(&r, &["--track", "paper", "--rate", "2000"]);
    let mut p = plant(&r);
    let mut status = StatusReader::new(&r);
    // Warm-up is 500 steps: 10,500 updates leave >= 10,000 counted moving steps.
    status.wait("10,500 estimator updates", |st| st.updates >= 10_500);
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    let updates = d.summary_value("estimator updates");
    assert!(updates >= 10_500.0, "only {updates} estimator updates");
    let out = d.stdout();
    assert!(
        out.contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{out}"
    );
    assert_eq!(p.stop(), 0);
    assert!(
        p.stdout()
            .contains("loop allocations        0 allocs, 0 frees after warm-up"),
        "{}",
        p.stdout()
    );
}

/// A plant that leaves cleanly (SIGINT) while the daemon runs on: the daemon's steps with a
/// plant still allocate nothing. (The plant says goodbye and keeps its listener a moment, so
/// the allocation iceoryx2's notifier makes when the listener goes falls in a step without a
/// plant, booked apart; before, it counted as 1 real-time allocation.)
#[test]
fn a_plant_that_leaves_cleanly_costs_the_loop_no_allocation() {
    let r = robot("leave");
    let mut d = daemon(&r, &[]);
    let mut p = plant(&r);
    let mut status = StatusReader::new(&r);
    status.wait("2,000 steps with the plant", |st| {
        running(st) && st.steps > 2000
    });
    assert_eq!(p.stop(), 0, "{}", p.stderr());
    status.wait("the plant lost", |st| {
        st.state() == Ok(LoopState::PlantLost)
    });
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    let out = d.stdout();
    assert!(
        out.contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{out}"
    );
}

#[test]
fn killing_the_plant_gives_plant_lost_and_a_new_plant_converges() {
    let r = robot("kp");
    let mut d = daemon(&r, &FAST);
    let mut p1 = plant(&r);
    let mut status = StatusReader::new(&r);
    status.wait("the robot moving", |st| running(st) && st.updates > 500);
    p1.kill9();
    status.wait("plant-lost", |st| st.state() == Ok(LoopState::PlantLost));
    // The daemon keeps stepping without a plant.
    let lost = status.get().unwrap().steps;
    status.wait("steps without a plant", |st| st.steps > lost + 100);
    let mut p2 = plant(&r);
    d.expect("plant back");
    status.wait("the tip within 1 mm under the new plant", |st| {
        running(st) && st.error_m < 1e-3
    });
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    let err = d.summary_value("final error");
    assert!(err < 1e-3, "final error {err}\n{}", d.stdout());
    assert_eq!(d.summary_value("plant losses"), 1.0);
    assert!(d.summary_value("missed measurements") >= 20.0);
    // Steps with a connected plant stay allocation-free; the reconnection is booked apart.
    assert!(
        d.stdout()
            .contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{}",
        d.stdout()
    );
    assert_eq!(p2.stop(), 0);
}

#[test]
fn killing_the_daemon_trips_the_watchdog_and_a_new_daemon_takes_over() {
    let r = robot("kd");
    let mut p = plant(&r);
    let mut d1 = daemon(&r, &FAST);
    d1.expect("plant connected");
    let mut status = StatusReader::new(&r);
    status.wait("the robot moving", |st| running(st) && st.updates > 500);
    d1.kill9();
    p.expect("watchdog: no command");
    let mut d2 = daemon(&r, &FAST);
    d2.expect("plant connected");
    status.wait("the tip within 1 mm under the new daemon", |st| {
        running(st) && st.error_m < 1e-3
    });
    assert_eq!(d2.stop(), 0, "{}", d2.stderr());
    let err = d2.summary_value("final error");
    assert!(err < 1e-3, "final error {err}\n{}", d2.stdout());
    p.expect("commands resumed");
    assert_eq!(p.stop(), 0);
    assert!(p.summary_value("  watchdog stops") >= 1.0);
}

/// Either side can be `kill -9`ed and restarted any number of times while the other runs:
/// iceoryx2 keeps a killed writer's blackboard entry blocked, which once limited restarts to 8.
#[test]
fn thirty_kill_9_restarts_of_each_side_alternating() {
    let r = robot("restarts");
    // Tracking keeps the robot moving, so every new pair of processes learns from the start.
    let track = ["--track", "paper"];
    let mut d = daemon(&r, &track);
    let mut p = plant(&r);
    let mut status = StatusReader::new(&r);
    for round in 0..30 {
        // The plant: the daemon keeps running and learns from the new one.
        let before = status.wait("a plant answering", |st| running(st) && st.updates > 100);
        p.kill9();
        p = plant(&r);
        status.wait(
            &format!("round {round}: the restarted plant answering"),
            |st| running(st) && st.updates > before.updates + 100,
        );
        // The daemon: the plant keeps running and follows the new one.
        d.kill9();
        d = daemon(&r, &track);
        d.expect("plant connected");
        status.wait(&format!("round {round}: the new daemon learning"), |st| {
            st.epoch != before.epoch && running(st) && st.updates > 100
        });
    }
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    assert!(d.summary_value("estimator updates") > 100.0);
    assert_eq!(p.stop(), 0, "{}", p.stderr());
}

#[test]
fn a_second_daemon_for_the_same_robot_is_refused() {
    let r = robot("two");
    let mut d1 = daemon(&r, &[]);
    let mut d2 = Proc::spawn("jservod", &["--robot", &r]);
    assert_eq!(d2.wait(), 1);
    assert!(
        d2.stderr().contains("another jservod is already running"),
        "{}",
        d2.stderr()
    );
    // The first one is unharmed and stops cleanly (it never saw a plant).
    assert_eq!(d1.stop(), 0, "{}", d1.stderr());
    assert!(d1
        .stdout()
        .contains("final state           waiting-for-plant"));
}

/// Runs daemon and plant without the privileges SCHED_FIFO and mlockall need: as root, with
/// every capability dropped (`setpriv`); as a normal user, as is.
#[test]
fn without_rt_privileges_both_run_and_say_what_was_refused() {
    // SAFETY: plain syscall.
    let root = unsafe { libc::geteuid() } == 0;
    let prefix: &[&str] = if root {
        &["setpriv", "--inh-caps=-all", "--bounding-set=-all", "--"]
    } else {
        &[]
    };
    let r = robot("norts");
    let mut d = Proc::spawn_with(prefix, "jservod", &[&["--robot", &r][..], &FAST].concat());
    d.expect("waiting for the plant");
    let mut p = Proc::spawn_with(prefix, "jservo-plant", &["sim", "--robot", &r]);
    let mut status = StatusReader::new(&r);
    status.wait("the tip within 1 mm", |st| running(st) && st.error_m < 1e-3);
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    let err = d.stderr();
    assert!(
        err.contains("warning: SCHED_FIFO priority 80 refused"),
        "expected a SCHED_FIFO warning:\n{err}"
    );
    assert_eq!(
        err.matches("SCHED_FIFO").count(),
        1,
        "one warning per refusal:\n{err}"
    );
    assert!(d.summary_value("final error") < 1e-3, "{}", d.stdout());
    assert!(
        p.stderr()
            .contains("warning: SCHED_FIFO priority 79 refused"),
        "{}",
        p.stderr()
    );
    assert_eq!(p.stop(), 0);
}

#[test]
fn no_rt_asks_for_nothing_and_a_plantless_daemon_stops_cleanly() {
    let r = robot("nort");
    let mut d = daemon(&r, &["--no-rt"]);
    StatusReader::new(&r).wait("600 steps", |st| st.steps > 600);
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    assert!(!d.stderr().contains("warning"), "{}", d.stderr());
    let out = d.stdout();
    assert!(
        out.contains("final state           waiting-for-plant"),
        "{out}"
    );
    assert!(out.contains("not measured (warm-up not reached)"), "{out}");
    assert!(d.summary_value("steps") > 600.0);
}

#[test]
fn after_both_are_killed_a_fresh_pair_starts_over_the_stale_resources() {
    let r = robot("both");
    let mut d1 = daemon(&r, &[]);
    let mut p1 = plant(&r);
    d1.expect("plant connected");
    d1.kill9();
    p1.kill9();
    // Nothing of the old pair is alive; its shared memory is left behind.
    let mut d2 = daemon(&r, &FAST);
    let mut p2 = plant(&r);
    StatusReader::new(&r).wait("the tip within 1 mm", |st| running(st) && st.error_m < 1e-3);
    assert_eq!(d2.stop(), 0, "{}", d2.stderr());
    assert!(d2.summary_value("final error") < 1e-3, "{}", d2.stdout());
    assert_eq!(p2.stop(), 0);
}

#[test]
fn status_carries_the_joints_the_plant_measured() {
    let r = robot("joints");
    let mut d = daemon(&r, &FAST);
    let mut p = plant(&r);
    let st = StatusReader::new(&r).wait("the arm moving", |st| {
        running(st) && st.qdot.iter().any(|v| *v != 0.0)
    });
    // The paper's model: the base moves towards the target (q = [x, y, phi, q1..q5]).
    assert!(st.q[0] > 0.0 && st.q[1] > 0.0, "{:?}", st.q);
    assert!(st.q.iter().chain(&st.qdot).all(|v| v.is_finite()));
    assert_eq!(d.stop(), 0);
    assert_eq!(p.stop(), 0);
}

/// The camera case live: `jservo-plant sim` with a 100 Hz camera 20 ms late and 0.5 mm noisy,
/// drives with a 20 ms lag; the daemon sees the tip only through that camera.
#[test]
fn through_a_camera_the_real_loop_regulates_to_a_tenth_of_a_millimetre() {
    let r = robot("camera");
    let mut d = daemon(&r, &[]);
    let p = Proc::spawn(
        "jservo-plant",
        &[
            "sim",
            "--robot",
            &r,
            "--sensor-rate",
            "100",
            "--sensor-latency-ms",
            "20",
            "--noise-m",
            "5e-4",
            "--actuator-tau-ms",
            "20",
        ],
    );
    p.expect("ready, waiting for commands");
    let mut p = p;
    let mut status = StatusReader::new(&r);
    status.wait("running", running);
    let o = run(
        "jservo",
        &[
            "goto",
            "1",
            "0.75",
            "0.25",
            "--wait",
            "--tolerance",
            "0.002",
            "--robot",
            &r,
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("arrived"), "{}", stdout(&o));
    // Then on to the paper's 0.1 mm, as the loop sees it through the camera, and 3 s more.
    let st = status.wait("the estimated error below 0.1 mm", |st| st.error_m < 1e-4);
    let until = st.goal_age_s + 3.0;
    let st = status.wait("3 s more", |st| st.goal_age_s >= until);
    assert_eq!(st.health(), Ok(Health::Ok), "{}", d.stderr());
    assert!(st.frames_used > 500, "{} frames used", st.frames_used);
    assert!(
        (st.sensor_sigma_m / 5e-4 - 1.0).abs() < 0.3,
        "σ {}",
        st.sensor_sigma_m
    );
    // The daemon first, so that the plant's watchdog stops the robot where the loop left it.
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    assert!(
        d.stdout()
            .contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{}",
        d.stdout()
    );
    assert_eq!(p.stop(), 0, "{}", p.stderr());
    let out = p.stdout();
    let line = out
        .lines()
        .find(|l| l.contains("true tip"))
        .expect("the plant prints the truth");
    let inside = &line[line.find('[').unwrap() + 1..line.find(']').unwrap()];
    let tip: Vec<f64> = inside
        .split(',')
        .map(|v| v.trim().parse().unwrap())
        .collect();
    let err = ((tip[0] - 1.0).powi(2) + (tip[1] - 0.75).powi(2) + (tip[2] - 0.25).powi(2)).sqrt();
    assert!(err <= 1e-4, "the plant's true error {err} m\n{out}");
    assert!(
        out.contains("loop allocations        0 allocs, 0 frees after warm-up"),
        "{out}"
    );
}

/// A panic in the daemon's control loop still stops the robot: the zero-rate hold is written
/// before the panic reaches the main thread, and a new daemon takes over without cleanup. A
/// panic in the plant's loop stops its joints first; the daemon holds and carries on with the
/// next plant. (The panics are injected with JSERVO_FAULT.)
#[test]
fn a_panic_on_either_side_leaves_the_robot_stopped_and_restartable() {
    let r = robot("panic");
    let mut p = plant(&r);
    let mut d = Proc::spawn_with(
        &["env", "JSERVO_FAULT=jservod-panic-at=300"],
        "jservod",
        &["--robot", &r, "--goto", "1,0.75,0.25"],
    );
    let code_d = d.wait();
    assert_ne!(code_d, 0, "{}", d.stderr());
    let err = d.stderr();
    assert!(err.contains("injected fault"), "{err}");
    assert!(
        err.contains("sent the robot a final zero-rate hold first"),
        "{err}"
    );
    // The plant is still there, and a new daemon drives it.
    let mut d = daemon(&r, &FAST);
    let mut status = StatusReader::new(&r);
    status.wait("a new daemon running the plant", |st| {
        running(st) && st.steps > 100
    });

    // Now the plant panics: its joints are stopped first, the daemon holds, a new plant is
    // taken on.
    assert_eq!(p.stop(), 0, "{}", p.stderr());
    let mut bad = Proc::spawn_with(
        &["env", "JSERVO_FAULT=jservo-plant-panic-at=200"],
        "jservo-plant",
        &["sim", "--robot", &r],
    );
    assert_ne!(bad.wait(), 0, "{}", bad.stderr());
    assert!(
        bad.stderr().contains("the robot was stopped"),
        "{}",
        bad.stderr()
    );
    status.wait("the daemon noticing the plant is gone", |st| {
        st.state() == Ok(LoopState::PlantLost)
    });
    let mut p = plant(&r);
    status.wait("running again with the next plant", running);
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    assert_eq!(p.stop(), 0, "{}", p.stderr());
}
