//! A plant that lies: this test plays the plant over the real shared memory (through the wire
//! contract) and feeds the real `jservod` non-finite and impossible measurements. The daemon
//! must reject each one, keep running, and stop cleanly.

use std::time::Duration;

use jservo_tests::{robot, wait_until, Proc};
use jservo_wire::connect::Connection;
use jservo_wire::{Command, Measurement, Names};

#[test]
fn nan_and_jumping_measurements_are_rejected_and_the_daemon_keeps_running() {
    let r = robot("liar");
    let mut d = Proc::spawn("jservod", &["--robot", &r, "--no-rt"]);
    d.expect("waiting for the plant");

    let names = Names::new(&r).unwrap();
    let conn = Connection::new(&names, "fake-plant").unwrap();
    let meas_bb = conn
        .blackboard(&names.measurement(), Measurement::NONE)
        .unwrap();
    let cmd_bb = conn.blackboard(&names.command(), Command::NONE).unwrap();
    let writer = conn
        .writer::<Measurement>(&meas_bb, &names.measurement())
        .unwrap();
    let mut commands = conn.reader::<Command>(&cmd_bb, &names.command()).unwrap();

    // Answer 700 commands with a still robot at home, lying four times.
    let mut m = Measurement::NONE;
    m.joints = 8;
    m.tip = [0.143, 0.0, 0.648];
    let mut last = (0, 0);
    let mut answered = 0u64;
    wait_until("700 commands answered", || {
        let c = commands.rescan();
        if c.seq != 0 && (c.epoch, c.seq) != last {
            last = (c.epoch, c.seq);
            answered += 1;
            m.seq += 1;
            m.cmd_seq = c.seq;
            m.cmd_epoch = c.epoch;
            // A new frame with every answer, captured now.
            m.time_ns = jservo_wire::monotonic_ns();
            m.tip_seq = m.seq;
            m.tip_time_ns = m.time_ns;
            let mut sent = m;
            match answered {
                300 => sent.tip[0] = f64::NAN,
                400 => sent.q[4] = f64::INFINITY,
                500 => sent.tip[2] += 3.0,        // 3 m in one millisecond
                600 => sent.cmd_seq += 1_000_000, // answers a command never sent
                _ => {}
            }
            writer.update_with_copy(sent);
        }
        // pacing: the lying plant answers at about 5 kHz (this closure is wait_until's poll)
        std::thread::sleep(Duration::from_micros(200));
        answered >= 700
    });
    assert_eq!(d.stop(), 0, "{}", d.stderr());
    // Everything the loop reported is printed by the time it has stopped.
    assert!(d.stderr().contains("plant connected"), "{}", d.stderr());
    assert_eq!(d.stderr().matches("NotFinite").count(), 2, "{}", d.stderr());
    assert!(d.stderr().contains("Jump"), "{}", d.stderr());
    assert!(d.stderr().contains("FutureCommand"), "{}", d.stderr());
    assert_eq!(d.summary_value("rejected measurements"), 4.0);
    // Recorded as a typed fault too, with its history, where `jservo faults` finds it.
    assert!(
        d.stderr().contains("FAULT measurement-rejected"),
        "{}",
        d.stderr()
    );
    let o = jservo_tests::run("jservo", &["faults", "--robot", &r, "--json"], "");
    assert!(
        jservo_tests::stdout(&o).contains("\"measurement-rejected\""),
        "{}",
        jservo_tests::stdout(&o)
    );
    assert_eq!(d.summary_value("estimator resets"), 0.0);
    // The robot was told to hold still at the end, and nothing non-finite reached a command.
    let c = commands.rescan();
    assert!(c.omega.iter().all(|w| *w == 0.0), "{c:?}");
}

/// A plant of another robot (here: one that says it has 6 joints) is refused with the reason,
/// once, and the daemon waits on for its own plant; when the readings are its robot's, it
/// connects.
#[test]
fn a_plant_with_another_joint_count_is_refused_once_with_the_reason() {
    let r = robot("sixjoints");
    let mut d = Proc::spawn("jservod", &["--robot", &r, "--no-rt"]);
    d.expect("waiting for the plant");
    let names = Names::new(&r).unwrap();
    let conn = Connection::new(&names, "six-joint-plant").unwrap();
    let meas_bb = conn
        .blackboard(&names.measurement(), Measurement::NONE)
        .unwrap();
    let writer = conn
        .writer::<Measurement>(&meas_bb, &names.measurement())
        .unwrap();
    let mut m = Measurement::NONE;
    m.joints = 8;
    m.tip = [0.143, 0.0, 0.648];
    m.joints = 6;
    let send = |m: &mut Measurement| {
        m.seq += 1;
        m.time_ns = jservo_wire::monotonic_ns();
        writer.update_with_copy(*m);
        // pacing: the fake plant answers at about 1 kHz
        std::thread::sleep(Duration::from_millis(1));
    };
    for _ in 0..300 {
        send(&mut m);
    }
    d.expect("the plant has 6 joints, this daemon controls 8");
    assert_eq!(
        d.stderr().matches("JointCount").count(),
        1,
        "told once: {}",
        d.stderr()
    );
    assert!(!d.stderr().contains("plant connected"), "{}", d.stderr());
    // The same plant with the daemon's joint count is taken.
    m.joints = 8;
    wait_until("the plant connected", || {
        send(&mut m);
        d.stderr().contains("plant connected")
    });
    assert_eq!(d.stop(), 0, "{}", d.stderr());
}

/// The other way round: a daemon of another robot. The real plant refuses its commands with
/// the reason, once, and keeps the joints still.
#[test]
fn a_daemon_with_another_joint_count_is_refused_by_the_plant() {
    let r = robot("sixdaemon");
    let mut p = Proc::spawn("jservo-plant", &["sim", "--robot", &r]);
    let names = Names::new(&r).unwrap();
    let conn = Connection::new(&names, "six-joint-daemon").unwrap();
    let cmd_bb = conn.blackboard(&names.command(), Command::NONE).unwrap();
    let writer = conn.writer::<Command>(&cmd_bb, &names.command()).unwrap();
    let meas_bb = conn
        .blackboard(&names.measurement(), Measurement::NONE)
        .unwrap();
    let mut readings = conn
        .reader::<Measurement>(&meas_bb, &names.measurement())
        .unwrap();
    let mut seq = 0;
    let mut cmd = Command::new(0, 0, 1_000_000, jservo_wire::Mode::Run, [0.5; 8]);
    cmd.joints = 6;
    wait_until("the plant says why it refuses", || {
        seq += 1;
        cmd.seq = seq;
        cmd.time_ns = jservo_wire::monotonic_ns();
        writer.update_with_copy(cmd);
        std::thread::sleep(Duration::from_millis(1));
        p.stderr().contains("commands for 6 joints refused")
    });
    for _ in 0..200 {
        seq += 1;
        cmd.seq = seq;
        cmd.time_ns = jservo_wire::monotonic_ns();
        writer.update_with_copy(cmd);
        // pacing: the fake daemon commands at about 1 kHz
        std::thread::sleep(Duration::from_millis(1));
    }
    let m = readings.rescan();
    assert!(m.cmd_seq > 0, "the plant answers: {m:?}");
    assert!(m.q.iter().all(|q| *q == 0.0), "the joints moved: {m:?}");
    assert_eq!(m.joints, 8);
    assert_eq!(
        p.stderr().matches("commands for 6 joints refused").count(),
        1,
        "{}",
        p.stderr()
    );
    assert_eq!(p.stop(), 0, "{}", p.stderr());
}
