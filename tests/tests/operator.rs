//! The operator's CLI against real processes: `jservo up` starts `jservod` and `jservo-plant`,
//! the commands move and retune the robot while the loop runs, bad input is refused with the
//! daemon's state unchanged, a storm of garbage from many clients does not disturb it, and
//! `jservo down` stops everything. Each test has its own robot name and run directory.

use std::time::{Duration, Instant};

use jservo_tests::{code, robot, run, scratch, stderr, stdout};
use jservo_wire::connect::Connection;
use jservo_wire::control::{kind, ControlRequest, Status};
use jservo_wire::Names;
use serde_json::Value;

/// `jservo up` for a test, `jservo down` when dropped.
struct Up {
    robot: String,
    dir: String,
}

impl Up {
    fn new(tag: &str, extra: &[&str]) -> Up {
        let robot = robot(tag);
        let dir = scratch(tag).to_str().unwrap().to_owned();
        let o = run(
            "jservo",
            &[&["up", "--robot", &robot, "--run-dir", &dir][..], extra].concat(),
            "",
        );
        assert_eq!(code(&o), 0, "up failed: {}{}", stdout(&o), stderr(&o));
        assert!(stdout(&o).contains("pid"), "{}", stdout(&o));
        Up { robot, dir }
    }

    fn jservo(&self, args: &[&str]) -> std::process::Output {
        run("jservo", &[args, &["--robot", &self.robot]].concat(), "")
    }

    fn status(&self) -> Value {
        let o = self.jservo(&["status", "--json"]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        serde_json::from_str(stdout(&o).trim()).unwrap()
    }

    fn down(&mut self) -> String {
        let o = run(
            "jservo",
            &["down", "--robot", &self.robot, "--run-dir", &self.dir],
            "",
        );
        assert_eq!(code(&o), 0, "down failed: {}", stderr(&o));
        self.dir.clear();
        stdout(&o)
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        if !self.dir.is_empty() {
            let _ = run(
                "jservo",
                &["down", "--robot", &self.robot, "--run-dir", &self.dir],
                "",
            );
        }
    }
}

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"))
}

#[test]
fn up_goto_wait_status_down() {
    let mut up = Up::new("updown", &["--kp", "2"]);
    let o = up.jservo(&[
        "goto",
        "1",
        "0.75",
        "0.25",
        "--wait",
        "--tolerance",
        "0.001",
        "--timeout",
        "30",
    ]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    assert!(
        stdout(&o).contains("accepted: target set to [1, 0.75, 0.25]"),
        "{}",
        stdout(&o)
    );
    assert!(stdout(&o).contains("arrived"), "{}", stdout(&o));
    let st = up.status();
    for key in [
        "state",
        "tip",
        "target",
        "error_m",
        "estimator",
        "kp",
        "steps",
        "overruns",
        "misses",
    ] {
        assert!(st.get(key).is_some(), "status --json lacks {key}");
    }
    assert_eq!(st["state"], "running");
    assert_eq!(st["target"], serde_json::json!([1.0, 0.75, 0.25]));
    assert!(f(&st, "error_m") < 1e-3, "{st}");
    let summary = up.down();
    assert!(
        summary.contains("rt allocations        0 allocs, 0 frees"),
        "{summary}"
    );
    assert!(summary.contains("final error"), "{summary}");
    // Nothing runs any more.
    let o = run("jservo", &["status", "--robot", &up.robot], "");
    assert_eq!(code(&o), 3, "{}", stderr(&o));
}

#[test]
fn gains_estimator_feedforward_and_track_switch_live() {
    let up = Up::new("live", &[]);
    let before = f(&up.status(), "steps");
    for (args, want) in [
        (
            &["gains", "--kp", "1.5,2,2.5"][..],
            "kp set to [1.5, 2, 2.5]",
        ),
        (&["estimator", "kf"], "estimator switched to kf"),
        (&["feedforward", "on"], "feed-forward on"),
        (
            &[
                "track",
                "circle",
                "--center",
                "0.5,0,0.3",
                "--radius",
                "0.2",
                "--period",
                "4",
            ],
            "circle",
        ),
        (&["reset-estimator"], "estimator reset"),
    ] {
        let o = up.jservo(args);
        assert_eq!(code(&o), 0, "{args:?}: {}", stderr(&o));
        assert!(stdout(&o).contains(want), "{args:?}: {}", stdout(&o));
    }
    std::thread::sleep(Duration::from_millis(300));
    let st = up.status();
    assert_eq!(st["kp"], serde_json::json!([1.5, 2.0, 2.5]));
    assert_eq!(st["estimator"], "kf");
    assert_eq!(st["feedforward"], true);
    assert_eq!(st["goal"], "circle");
    assert!(f(&st, "estimator_resets") >= 1.0);
    assert!(f(&st, "steps") > before, "the loop kept running");
    let o = up.jservo(&["hold"]);
    assert_eq!(code(&o), 0);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(up.status()["goal"], "point");
    let o = up.jservo(&["stats", "--json"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let stats: Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert!(f(&stats["wake"], "count") > 100.0, "{stats}");
    assert!(f(&stats["round_trip"], "p50_us") > 0.0, "{stats}");
}

#[test]
fn bad_input_is_refused_and_changes_nothing() {
    let up = Up::new("bad", &[]);
    let o = up.jservo(&["goto", "1", "0.75", "0.25"]);
    assert_eq!(code(&o), 0);
    let before = up.status();
    // Refused by the client (usage, exit 2) and by the daemon (rejected, exit 1).
    for (args, want_code, want_msg) in [
        (&["goto", "nan", "0", "0.3"][..], 2, "finite"),
        (&["goto", "1", "0", "-0.5"], 1, "below the floor"),
        (&["goto", "1", "0", "3"], 1, "above the arm's reach"),
        (&["goto", "100", "0", "0.3"], 1, "outside the workspace"),
        (&["gains", "--kp", "0"], 2, "gains"),
        (&["gains", "--kp", "inf"], 2, "finite"),
        (&["estimator", "ekf"], 2, "unknown estimator"),
        (
            &["track", "circle", "--radius", "1", "--period", "0.5"],
            1,
            "too short",
        ),
        (
            &[
                "track",
                "circle",
                "--center",
                "9.9,0,0.3",
                "--radius",
                "1",
                "--period",
                "10",
            ],
            1,
            "workspace",
        ),
        (&["feedforward", "maybe"], 2, "invalid value"),
    ] {
        let o = up.jservo(args);
        assert_eq!(code(&o), want_code, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(want_msg), "{args:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"));
    }
    let after = up.status();
    for key in [
        "target",
        "kp",
        "estimator",
        "feedforward",
        "goal",
        "estimator_resets",
    ] {
        assert_eq!(
            before[key], after[key],
            "{key} changed after refused requests"
        );
    }
    assert_eq!(after["state"], "running");
}

#[test]
fn thirty_watchers_at_once_all_see_the_status() {
    let up = Up::new("many", &[]);
    // Thirty live views re-read the status every 100 ms: far more readers and nodes at once
    // than iceoryx2's defaults (8 readers, 20 nodes per service) allow.
    let children: Vec<_> = (0..30)
        .map(|_| {
            std::process::Command::new(jservo_tests::bin("jservo"))
                .args(["watch", "--robot", &up.robot])
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    std::thread::sleep(Duration::from_millis(2500));
    for mut c in children {
        let still_watching = c.try_wait().unwrap().is_none();
        // SAFETY: plain syscall on our own child.
        unsafe { libc::kill(c.id() as i32, libc::SIGINT) };
        let o = c.wait_with_output().unwrap();
        assert!(
            still_watching,
            "a watcher gave up: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let o = up.jservo(&["gains", "--kp", "0.7"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(up.status()["state"], "running");
}

#[test]
fn without_a_daemon_every_command_says_so_quickly() {
    let r = robot("nobody");
    for args in [
        &["status"][..],
        &["status", "--json"],
        &["goto", "1", "0", "0.3"],
        &["hold"],
        &["gains", "--kp", "1"],
        &["stats"],
        &["watch"],
        &["down"],
    ] {
        let start = Instant::now();
        let o = run("jservo", &[args, &["--robot", &r]].concat(), "");
        assert_eq!(code(&o), 3, "{args:?}: {}", stderr(&o));
        assert!(
            start.elapsed() < Duration::from_secs(1),
            "{args:?} took {:?}",
            start.elapsed()
        );
        let err = stderr(&o);
        assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
        assert!(
            err.contains("jservo up") || err.contains("nothing"),
            "{err}"
        );
    }
}

/// Many clients at once, valid and malformed requests mixed, while the robot moves: every
/// request is answered, the loop never stops, and the state stays consistent.
#[test]
fn a_storm_of_requests_from_eight_clients_does_not_disturb_the_loop() {
    let up = Up::new("storm", &["--track-paper"]);
    let before: Status = read_status(&up.robot);
    let robot = up.robot.clone();
    let threads: Vec<_> = (0..8u64)
        .map(|t| {
            let robot = robot.clone();
            std::thread::spawn(move || storm(&robot, t, 1000))
        })
        .collect();
    let mut answered = 0;
    let mut accepted = 0;
    for th in threads {
        let (a, ok) = th.join().expect("client thread");
        answered += a;
        accepted += ok;
    }
    assert_eq!(answered, 8000, "every request gets an answer");
    assert!(
        accepted > 100 && accepted < 8000,
        "a mix of accepted ({accepted}) and rejected"
    );
    let after = read_status(&up.robot);
    assert_eq!(after.state, 1, "still running");
    assert!(
        after.steps > before.steps + 500,
        "the loop kept its pace of steps"
    );
    assert!(after.kp.iter().all(|k| k.is_finite() && *k > 0.0));
    assert!(after.target.iter().all(|v| v.is_finite()));
    assert!(after.tip.iter().all(|v| v.is_finite()));
    // Clients that give up mid-request (send, then drop the pending answer unread) leave
    // nothing behind either.
    {
        let names = Names::new(&up.robot).unwrap();
        let conn = Connection::new(&names, "quitter").unwrap();
        let client = conn
            .control_client(&names.control())
            .unwrap()
            .expect("daemon");
        for _ in 0..200 {
            if let Ok(pending) = client.send_copy(ControlRequest::new(kind::PING, &[])) {
                drop(pending);
            }
        }
    }
    // A client process killed mid-command leaves nothing behind: the daemon still answers.
    let mut client = std::process::Command::new(jservo_tests::bin("jservo"))
        .args([
            "goto",
            "1",
            "0",
            "0.3",
            "--wait",
            "--timeout",
            "30",
            "--robot",
            &up.robot,
        ])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    client.kill().unwrap();
    let _ = client.wait();
    let o = up.jservo(&["status", "--json"]);
    assert_eq!(code(&o), 0);
    let o = up.jservo(&["hold"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
}

fn read_status(robot: &str) -> Status {
    let names = Names::new(robot).unwrap();
    let conn = Connection::new(&names, "test").unwrap();
    let bb = conn
        .open_blackboard(&names.status())
        .unwrap()
        .expect("status board");
    let mut r = conn.reader::<Status>(&bb, &names.status()).unwrap();
    r.rescan()
}

/// One client thread: `n` requests, one in four valid; returns (answered, accepted).
fn storm(robot: &str, seed: u64, n: usize) -> (usize, usize) {
    let names = Names::new(robot).unwrap();
    let conn = Connection::new(&names, "storm").unwrap();
    let client = conn
        .control_client(&names.control())
        .unwrap()
        .expect("daemon");
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let (mut answered, mut accepted) = (0, 0);
    for i in 0..n {
        let r = next();
        let mut req = if i % 4 == 0 {
            // Valid: small moves and gain changes.
            match r % 3 {
                0 => ControlRequest::new(kind::GOTO, &[0.5 + (r % 100) as f64 * 1e-3, 0.2, 0.3]),
                1 => ControlRequest::new(kind::GAINS, &[1.0 + (r % 10) as f64 * 0.1; 3]),
                _ => ControlRequest::new(kind::PING, &[]),
            }
        } else {
            // Garbage: random kinds, NaN and huge numbers, random text bytes and lengths.
            let mut q = ControlRequest::new((r % 16) as u32, &[]);
            for (j, v) in q.values.iter_mut().enumerate() {
                *v = match (r >> (j * 3)) % 5 {
                    0 => f64::NAN,
                    1 => f64::INFINITY,
                    2 => -1e300,
                    3 => f64::from_bits(next()),
                    _ => 0.0,
                };
            }
            q.text_len = (next() % 400) as u32;
            for b in q.text.iter_mut() {
                *b = next() as u8;
            }
            q
        };
        if i % 4 != 0 && r % 7 == 0 {
            req.kind = kind::STATS; // with a garbage directory and reset flag
        }
        let pending = loop {
            match client.send_copy(req) {
                Ok(p) => break p,
                Err(_) => std::thread::sleep(Duration::from_millis(1)),
            }
        };
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(resp) = pending.receive().unwrap() {
                answered += 1;
                if resp.code == jservo_wire::control::code::ACCEPTED {
                    accepted += 1;
                }
                break;
            }
            assert!(Instant::now() < until, "no answer within 10 s");
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    (answered, accepted)
}
