//! The operator's CLI against real processes: `jservo up` starts `jservod` and `jservo-plant`,
//! the commands move and retune the robot while the loop runs, bad input is refused with the
//! daemon's state unchanged, a storm of garbage from many clients does not disturb it, and
//! `jservo down` stops everything. Each test has its own robot name and run directory.

use std::io::BufRead;
use std::time::{Duration, Instant};

use jservo_core::progress::Progress;
use jservo_core::supervisor::{GoalKind, LoopState};
use jservo_tests::{code, robot, run, scratch, stderr, stdout, Live, Proc, StatusReader};
use jservo_wire::connect::Connection;
use jservo_wire::control::{ControlRequest, Request, RequestKind, Status};
use jservo_wire::Names;
use serde_json::Value;

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"))
}

#[test]
fn up_goto_wait_status_down() {
    let up = Live::started("updown", &["--kp", "2"]);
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
    // Within 1 mm, said in the unit that fits: `arrived: error 912 µm <= 1 mm after 9.80 s`.
    let arrived = stdout(&o);
    assert!(
        arrived.contains("arrived: error ") && arrived.contains(" <= 1 mm after "),
        "{arrived}"
    );
    assert!(
        arrived.contains(" µm <=") || arrived.contains(" nm <="),
        "{arrived}"
    );
    // The text status: the error with an SI prefix, no exponent, and where the symbols are told.
    let o = up.jservo(&["status"]);
    let text = stdout(&o);
    let error_line = text.lines().find(|l| l.starts_with("error ")).unwrap();
    let value = error_line["error".len()..].trim_start();
    let (metres, unit) = jservo_core::human::parse_si(value).unwrap();
    assert!(metres < 1e-3 && unit == "m", "{error_line}");
    assert!(
        !value.split_whitespace().next().unwrap().contains('e'),
        "{error_line}"
    );
    assert!(text.contains("jservo status --help"), "{text}");
    let help = stdout(&up.jservo(&["status", "--help"]));
    for symbol in ["λ", "tr P", "‖ν‖", "NIS", "σ"] {
        assert!(
            help.contains(&format!("\n  {symbol} ")),
            "{symbol} not told in {help}"
        );
    }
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
    for key in ["q", "qdot"] {
        assert_eq!(st[key].as_array().map(Vec::len), Some(8), "{key} in {st}");
    }
    assert!(
        st["steps"].is_u64() && st["misses"].is_u64(),
        "counts are integers: {st}"
    );
    let summary = up.down();
    assert!(
        summary.contains("rt allocations        0 allocs, 0 frees"),
        "{summary}"
    );
    assert!(summary.contains("final error"), "{summary}");
    assert!(summary.contains("goal                  point"), "{summary}");
    // Nothing runs any more.
    let o = run("jservo", &["status", "--robot", &up.name], "");
    assert_eq!(code(&o), 3, "{}", stderr(&o));
}

#[test]
fn gains_estimator_feedforward_and_track_switch_live() {
    let up = Live::started("live", &[]);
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
                "--kp",
                "keep",
                "--feedforward",
                "keep",
            ],
            "circle",
        ),
        (&["reset-estimator"], "estimator reset"),
    ] {
        let o = up.jservo(args);
        assert_eq!(code(&o), 0, "{args:?}: {}", stderr(&o));
        assert!(stdout(&o).contains(want), "{args:?}: {}", stdout(&o));
    }
    // Each change was acknowledged with the step it took effect at: the status shows them all.
    let st = up.status();
    assert_eq!(st["kp"], serde_json::json!([1.5, 2.0, 2.5]));
    assert_eq!(st["estimator"], "kf");
    assert_eq!(st["feedforward"], true);
    assert_eq!(st["goal"], "circle");
    assert!(f(&st, "estimator_resets") >= 1.0);
    assert!(f(&st, "steps") > before, "the loop kept running");
    // `track` without flags runs the path as the paper does: its gain, with feed-forward, and
    // says so; the settings change in the same step as the goal.
    // Turning feed-forward off under a moving target gets a hint; on, it does not.
    let o = up.jservo(&["feedforward", "off"]);
    assert_eq!(code(&o), 0);
    assert!(
        stderr(&o).contains("hint: feed-forward is off while the target moves"),
        "{}",
        stderr(&o)
    );
    let o = up.jservo(&["track", "paper"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stdout(&o).contains("with kp [1.75, 1.75, 1.75] and feed-forward on"),
        "{}",
        stdout(&o)
    );
    assert!(!stderr(&o).contains("hint"), "{}", stderr(&o));
    let st = up.status();
    assert_eq!(st["kp"], serde_json::json!([1.75, 1.75, 1.75]));
    assert_eq!(st["feedforward"], true);
    assert_eq!(st["goal"], "paper");
    let o = up.jservo(&["track", "paper", "--kp", "0"]);
    assert_eq!(code(&o), 2, "a gain of 0 is a usage error: {}", stderr(&o));
    let o = up.jservo(&["hold"]);
    assert_eq!(code(&o), 0);
    assert_eq!(up.status()["goal"], "point");
    let o = up.jservo(&["stats", "--json"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let stats: Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert!(f(&stats["wake"], "count") > 100.0, "{stats}");
    assert!(f(&stats["round_trip"], "p50_us") > 0.0, "{stats}");
}

#[test]
fn bad_input_is_refused_and_changes_nothing() {
    let up = Live::started("bad", &[]);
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
        (&["gains", "--kp", "600"], 1, "too high for a 1000 Hz loop"),
        (&["track", "paper", "--kp", "600"], 1, "kp <= 500"),
        (&["gains", "--kp", "inf"], 2, "finite"),
        (&["estimator", "ekf"], 2, "invalid value 'ekf'"),
        (
            &["track", "circle", "--radius", "1", "--period", "0.5"],
            1,
            "use --period >= 7.854 s",
        ),
        (
            &["track", "circle", "--radius", "5"],
            1,
            "at most 0.8 m/s (its base's speed limit",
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
    let up = Live::started("many", &[]);
    // Thirty live views re-read the status every 100 ms: far more readers and nodes at once
    // than iceoryx2's defaults (8 readers, 20 nodes per service) allow. Into a pipe, each
    // prints one plain line per update (no screen-clearing codes).
    let mut children: Vec<_> = (0..30)
        .map(|_| {
            std::process::Command::new(jservo_tests::bin("jservo"))
                .args(["watch", "--robot", &up.name])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let readers: Vec<_> = children
        .iter_mut()
        .map(|c| {
            let out = c.stdout.take().unwrap();
            std::thread::spawn(move || {
                std::io::BufReader::new(out)
                    .lines()
                    .map_while(Result::ok)
                    .take(5)
                    .collect::<Vec<String>>()
            })
        })
        .collect();
    for (r, mut c) in readers.into_iter().zip(children) {
        // Five lines read, then the pipe closes: the watcher ends quietly with exit 0.
        let lines = r.join().unwrap();
        let status = c.wait().unwrap();
        assert_eq!(
            status.code(),
            Some(0),
            "a watcher whose reader left: {status}"
        );
        assert_eq!(lines.len(), 5, "a watcher gave up: {lines:?}");
        for l in &lines {
            assert!(!l.contains('\x1b'), "escape codes in a pipe: {l:?}");
            assert!(l.starts_with("step ") && l.contains("running"), "{l}");
        }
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
        // `run` fails the test if the command hangs; how fast it answers is benchmarked, not
        // asserted (these VMs stall).
        let o = run("jservo", &[args, &["--robot", &r]].concat(), "");
        assert_eq!(code(&o), 3, "{args:?}: {}", stderr(&o));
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
    let up = Live::started("storm", &["--track", "paper"]);
    let before: Status = read_status(&up.name);
    let robot = up.name.clone();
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
    let after = read_status(&up.name);
    assert_eq!(after.state(), Ok(LoopState::Running), "still running");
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
        let names = Names::new(&up.name).unwrap();
        let conn = Connection::new(&names, "quitter").unwrap();
        let client = conn
            .control_client(&names.control())
            .unwrap()
            .expect("daemon");
        for _ in 0..200 {
            if let Ok(pending) = client.send_copy(ControlRequest::of(&Request::Ping).unwrap()) {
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
            &up.name,
        ])
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Killed once its request is in: the goal has changed to it.
    let mut status = StatusReader::new(&up.name);
    status.wait("the killed client's goto to apply", |st| {
        st.target == [1.0, 0.0, 0.3]
    });
    client.kill().unwrap();
    let _ = client.wait();
    let o = up.jservo(&["status", "--json"]);
    assert_eq!(code(&o), 0);
    let o = up.jservo(&["hold"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
}

fn read_status(robot: &str) -> Status {
    StatusReader::new(robot).get().expect("a status")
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
            let valid = match r % 3 {
                0 => Request::Goto([0.5 + (r % 100) as f64 * 1e-3, 0.2, 0.3]),
                1 => Request::Gains([1.0 + (r % 10) as f64 * 0.1; 3]),
                _ => Request::Ping,
            };
            ControlRequest::of(&valid).unwrap()
        } else {
            // Garbage: random kinds, NaN and huge numbers, random text bytes and lengths.
            let mut q = ControlRequest {
                // Any kind but stop and release, which take no values: a random e-stop would
                // (rightly) halt the robot the test then waits on.
                kind: match (r % 16) as u32 {
                    k if k == RequestKind::Stop.code() || k == RequestKind::Release.code() => 99,
                    k => k,
                },
                ..ControlRequest::default()
            };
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
            req.kind = RequestKind::Stats.code(); // with a garbage directory and reset flag
        }
        let until = Instant::now() + jservo_tests::PATIENCE;
        let pending = loop {
            match client.send_copy(req) {
                Ok(p) => break p,
                Err(e) => {
                    assert!(Instant::now() < until, "cannot send: {e:?}");
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        };
        let until = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(resp) = pending.receive().unwrap() {
                answered += 1;
                if resp.accepted() {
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

/// `up` returns only when the next command works: the loop runs, the plant answers and the
/// control service replies. Once, `up && goto` failed 6 times in ~175 tries.
#[test]
fn up_goto_down_200_times_in_a_row() {
    let robot = robot("ready");
    let dir = scratch("ready");
    let dir = dir.to_str().unwrap();
    let n: usize = std::env::var("JSERVO_READY_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    for round in 0..n {
        let o = run(
            "jservo",
            &["up", "--robot", &robot, "--run-dir", dir, "--no-rt"],
            "",
        );
        assert_eq!(code(&o), 0, "round {round}: up: {}", stderr(&o));
        let o = run(
            "jservo",
            &["goto", "0.5", "0", "0.5", "--robot", &robot],
            "",
        );
        assert_eq!(
            code(&o),
            0,
            "round {round}: goto right after up: {}",
            stderr(&o)
        );
        let o = run("jservo", &["down", "--robot", &robot, "--run-dir", dir], "");
        assert_eq!(code(&o), 0, "round {round}: down: {}", stderr(&o));
    }
}

/// A child that cannot start makes `up` fail at once with the child's own message; values
/// either program would refuse are refused before anything starts.
#[test]
fn up_fails_at_once_with_the_childs_own_error() {
    let r = robot("upfail");
    let dir = scratch("upfail");
    // A plant already runs for the robot: the plant `up` starts exits at once.
    let mut squatter = jservo_tests::Proc::spawn("jservo-plant", &["sim", "--robot", &r]);
    squatter.expect("ready, waiting for commands");
    let o = run(
        "jservo",
        &["up", "--robot", &r, "--run-dir", dir.to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("jservo-plant exited during start-up"), "{err}");
    assert!(
        err.contains("another jservo-plant is already running"),
        "{err}"
    );
    // Nothing `up` started is left behind.
    let o = run("jservo", &["status", "--robot", &r], "");
    assert_eq!(code(&o), 3, "{}", stderr(&o));
    assert_eq!(squatter.stop(), 0);
    // Refused before anything starts: a usage error naming the flag.
    for (args, want) in [
        (&["up", "--noise-m=-1"][..], "--noise-m"),
        (&["up", "--goto", "1,0,-0.5"], "below the floor"),
        (&["up", "--rate", "5"], "--rate"),
    ] {
        let o = run("jservo", &[args, &["--robot", &r]].concat(), "");
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(want), "{args:?}: {}", stderr(&o));
    }
    // Negative values reach the plant as given: the home tip [0.143, 0, 0.648] seen by a
    // sensor rotated by -30° about z.
    let up = Live::started("negative", &["--sensor-yaw-deg", "-30", "--no-rt"]);
    let tip = up.status()["tip"].clone();
    let y = tip[1].as_f64().unwrap();
    assert!((y + 0.143 * 0.5).abs() < 1e-6, "tip {tip}");
    let _ = up.down();
}

/// `jservo up --config FILE`: the file sets both processes' flags, the command line wins.
#[test]
fn up_reads_a_config_file_and_flags_win() {
    let dir = scratch("upconfig-file");
    let file = dir.join("setup.toml");
    std::fs::write(
        &file,
        "estimator = \"kf\"\nkp = [1.5, 1.5, 1.5]\nrate = 500\nno-rt = true\n\
         watchdog-ms = 60\n",
    )
    .unwrap();
    let up = Live::started(
        "upconfig",
        &["--config", file.to_str().unwrap(), "--kp", "2"],
    );
    let st = up.status();
    assert_eq!(st["estimator"], "kf");
    assert_eq!(st["rate_hz"], 500.0);
    assert_eq!(
        st["kp"],
        serde_json::json!([2.0, 2.0, 2.0]),
        "the flag wins"
    );
    std::fs::write(&file, "estimator = \"kf\"\nnosie-m = 1\n").unwrap();
    let o = run(
        "jservo",
        &[
            "up",
            "--config",
            file.to_str().unwrap(),
            "--robot",
            &robot("upconfig2"),
        ],
        "",
    );
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("unknown key `nosie-m`"),
        "{}",
        stderr(&o)
    );
    assert!(stderr(&o).contains("setup.toml"), "{}", stderr(&o));
}

/// The filter's settings change live, each acknowledged; a bad one is refused by the client
/// (usage, exit 2) or, sent raw, by the daemon, and changes nothing.
#[test]
fn filter_settings_change_live_and_bad_ones_are_refused() {
    let up = Live::started("filter", &[]);
    let o = up.jservo(&[
        "estimator",
        "--set",
        "sensor-noise-m=5e-4",
        "--set",
        "outlier-gate=30",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let out = stdout(&o);
    assert!(
        out.contains("filter setting sensor-noise-m = 0.0005 m"),
        "{out}"
    );
    assert!(out.contains("filter setting outlier-gate = 30"), "{out}");
    StatusReader::new(&up.name).wait("the filter working with σ = 0.5 mm", |st| {
        st.sensor_sigma_m == 5e-4
    });
    for (args, msg) in [
        (
            &["estimator", "--set", "sensor-noise-m=0"][..],
            "must be within",
        ),
        (&["estimator", "--set", "q-motion=nan"], "must be within"),
        (&["estimator", "--set", "gain"], "expected key=value"),
        (&["estimator", "--set", "beta=2"], "unknown filter setting"),
    ] {
        let o = up.jservo(args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(msg), "{args:?}: {}", stderr(&o));
    }
    // The daemon checks for itself what a client might not have.
    let names = Names::new(&up.name).unwrap();
    let conn = Connection::new(&names, "raw-filter").unwrap();
    let client = conn
        .control_client(&names.control())
        .unwrap()
        .expect("daemon");
    for text in ["q-motion=abc", "sensor-noise-m=1e9", "=", ""] {
        let req = ControlRequest::raw(RequestKind::Filter.code(), &[], text);
        let pending = client.send_copy(req).unwrap();
        let until = Instant::now() + Duration::from_secs(30);
        let resp = loop {
            if let Some(r) = pending.receive().unwrap() {
                break *r;
            }
            assert!(Instant::now() < until, "no answer");
            std::thread::sleep(Duration::from_millis(1));
        };
        assert!(!resp.accepted(), "`{text}` accepted");
    }
    // Back to estimating the noise.
    let o = up.jservo(&["estimator", "--set", "sensor-noise-m=auto"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(up.status()["state"], "running");
}

/// A `goto --wait` whose goal another command replaces returns at once with exit 6, naming the
/// new goal and the step, instead of waiting out its timeout.
#[test]
fn a_waiting_goto_that_is_overtaken_says_so_at_once() {
    let up = Live::started("overtaken", &[]);
    let started = Instant::now();
    let waiting = std::process::Command::new(jservo_tests::bin("jservo"))
        .args([
            "goto",
            "1",
            "0.75",
            "0.25",
            "--wait",
            "--timeout",
            "120",
            "--robot",
            &up.name,
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Once the waiting goto's goal is in force (the status shows its target), replace it.
    StatusReader::new(&up.name).wait("the waiting goto's target in force", |st| {
        st.target == [1.0, 0.75, 0.25]
    });
    let o = up.jservo(&["hold"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let out = waiting.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(6), "{err}");
    assert!(
        err.contains("overtaken") && err.contains("at step"),
        "{err}"
    );
    assert!(err.contains("point"), "names the new goal: {err}");
    assert!(
        started.elapsed() < Duration::from_secs(60),
        "did not wait out its timeout"
    );
}

/// A 50 Hz loop commands every 20 ms, the plant's default watchdog: the watchdog stretches to
/// three command periods, so a slow loop runs without spurious stops. At 20 ms nearly every
/// command would come late; at 60 ms only a host stall of over 40 ms (these VMs have them,
/// rarely) stops the robot, and then after 60 ms.
#[test]
fn a_slow_loop_gets_no_spurious_watchdog_stops() {
    let up = Live::started("slow", &["--rate", "50"]);
    let until = Instant::now() + Duration::from_secs(60);
    while f(&up.status(), "steps") < 200.0 {
        assert!(
            Instant::now() < until,
            "the 50 Hz loop did not make 200 steps"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let dir = up.dir.clone();
    up.down();
    let log = std::fs::read_to_string(dir.join("jservo-plant.log")).unwrap();
    assert!(log.contains("watchdog 20 ms"), "{log}");
    let stops: u32 = log
        .lines()
        .find_map(|l| l.trim().strip_prefix("watchdog stops"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no count of watchdog stops in\n{log}"));
    let stretched = log.matches("watchdog: no command for 60 ms").count();
    assert!(
        stops <= 2 && stretched == stops as usize,
        "{stops} stops at 50 Hz, {stretched} of them after three periods:\n{log}"
    );
}

fn ack_step(o: &std::process::Output) -> u64 {
    let out = stdout(o);
    out.rsplit("(from step ")
        .next()
        .and_then(|t| t.trim_end().trim_end_matches(')').parse().ok())
        .unwrap_or_else(|| panic!("no step in the acknowledgement: {out}"))
}

/// `jservo stop` latches zero rates in the step its acknowledgement names; goals are refused
/// until `release`, which holds where the robot stopped; then goals move it again.
#[test]
fn stop_latches_zero_rates_until_release() {
    let up = Live::started("estop", &[]);
    // Moving: a far target. 3.5 m away at Kp 0.7 asks for ~2.5 m/s: the drives' speed limits
    // shape the command, and the status says so.
    assert_eq!(code(&up.jservo(&["goto", "3", "2", "0.3"])), 0);
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        let o = up.jservo(&["status"]);
        if stdout(&o).contains("rates scaled ×") {
            break;
        }
        assert!(Instant::now() < until, "never rate-limited: {}", stdout(&o));
        std::thread::sleep(Duration::from_millis(20));
    }
    let until = Instant::now() + Duration::from_secs(30);
    while f(&up.status(), "error_m") > 1.0 || up.status()["qdot"][0] == 0.0 {
        assert!(Instant::now() < until, "the robot did not start moving");
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = up.jservo(&["stop"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stdout(&o).contains("stopped: zero rates"), "{}", stdout(&o));
    let stopped_at = ack_step(&o);
    let st = up.status();
    assert_eq!(st["stopped"], true, "{st}");
    assert_eq!(st["stopped_step"].as_u64(), Some(stopped_at));
    // The drives come to rest (they decelerate within their limits), then nothing moves.
    let until = Instant::now() + Duration::from_secs(10);
    let rest = loop {
        let st = up.status();
        let moving = st["qdot"]
            .as_array()
            .unwrap()
            .iter()
            .any(|v| v.as_f64() != Some(0.0));
        if !moving {
            break st;
        }
        assert!(Instant::now() < until, "still moving after the stop: {st}");
        std::thread::sleep(Duration::from_millis(20));
    };
    // A goal is refused while stopped, and nothing changes.
    for args in [
        &["goto", "1", "0.75", "0.25"][..],
        &["track", "paper"],
        &["hold"],
    ] {
        let o = up.jservo(args);
        assert_eq!(code(&o), 1, "{args:?}: {}", stdout(&o));
        assert!(
            stderr(&o).contains("stopped (e-stop latched at step"),
            "{}",
            stderr(&o)
        );
    }
    // The tip the status gives is the estimate, which keeps taking the (still) frames and may
    // still settle by nanometres (2.3 nm seen once, just after the joints came to rest); a
    // robot that moved would move it by far more than 0.1 µm.
    let gap = |a: &Value, b: &Value| -> f64 {
        (0..3)
            .map(|i| (a[i].as_f64().unwrap() - b[i].as_f64().unwrap()).abs())
            .fold(0.0, f64::max)
    };
    for _ in 0..5 {
        let st = up.status();
        assert!(
            gap(&st["tip"], &rest["tip"]) < 1e-7,
            "the tip moved while stopped: {} vs {}",
            st["tip"],
            rest["tip"]
        );
        assert!(f(&st, "steps") > f(&rest, "steps") - 1.0);
        // pacing: five looks 20 ms apart: the tip stays still however they fall
        std::thread::sleep(Duration::from_millis(20));
    }
    let text = stdout(&up.jservo(&["status"]));
    assert!(text.contains("STOPPED (e-stop at step"), "{text}");
    // Release: hold where it stopped (the target is the tip now, not the far goal).
    let o = up.jservo(&["release"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(ack_step(&o) > stopped_at);
    let st = up.status();
    assert_eq!(st["stopped"], false, "{st}");
    assert!(
        gap(&st["target"], &rest["tip"]) < 1e-9,
        "resumed at the tip, not the old goal: {st}"
    );
    let o = up.jservo(&["release"]);
    assert!(stdout(&o).contains("not stopped"), "{}", stdout(&o));
    let o = up.jservo(&["goto", "1", "0.75", "0.25", "--wait", "--tolerance", "0.01"]);
    assert_eq!(code(&o), 0, "moves again after release: {}", stderr(&o));
}

/// `jservo stream` drives the tip from stdin: every good line applied, each bad one reported
/// with its number while the stream goes on, the counts adding up; at the end of its input it
/// holds where the tip is (no `stream-timeout`: the stream ended, it did not go silent).
#[test]
fn a_stream_of_setpoints_drives_the_tip_and_its_end_holds() {
    let up = Live::started("stream", &[]);
    let start = up.status()["tip"].clone();
    let x0 = start[0].as_f64().unwrap();
    let z0 = start[2].as_f64().unwrap();
    // 2 s at 200 lines/s from the start tip 0.2 m along x and down, with the velocity.
    let mut input = String::from("# x, y, z, vx, vy, vz\n");
    for k in 0..400 {
        let s = k as f64 / 400.0;
        if k == 100 {
            input += "1,2\n"; // line 102: refused, the stream goes on
        }
        if k == 200 {
            input += "{\"p\": [1, nan, 0]}\n"; // line 203: not JSON
        }
        if k == 300 {
            // Line 304: an orientation, which a stream does not set, is refused, not dropped.
            input += "{\"p\": [1, 0, 0.3], \"rpy\": [0, 0, 1]}\n";
        }
        input += &format!("{},0,{},0.1,0,-0.05\n", x0 + 0.2 * s, z0 - 0.1 * s);
    }
    input += &format!("{{\"p\": [{}, 0, {}]}}\n", x0 + 0.2, z0 - 0.1);
    let o = run(
        "jservo",
        &["stream", "--rate", "200", "--json", "--robot", &up.name],
        &input,
    );
    assert_eq!(
        code(&o),
        1,
        "a refused line makes the exit 1: {}",
        stderr(&o)
    );
    let err = stderr(&o);
    assert!(err.contains("line 102: 2 numbers"), "{err}");
    assert!(err.contains("line 203: not JSON"), "{err}");
    assert!(
        err.contains("line 304: \"rpy\": a stream sets the position only"),
        "{err}"
    );
    assert!(
        err.contains("end of input: holding where the tip is"),
        "{err}"
    );
    let v: Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    let count = |k: &str| v[k].as_u64().unwrap_or_else(|| panic!("{k}: {v}"));
    assert_eq!((count("setpoints"), count("applied")), (401, 401), "{v}");
    assert_eq!((count("refused"), count("bad_lines")), (0, 3), "{v}");
    assert_eq!(
        count("lines"),
        count("applied") + count("refused") + count("bad_lines")
    );
    assert!(v["latency_p50_us"].as_f64().unwrap() > 0.0, "{v}");
    println!("stream latency: {v}");
    // The stream ended: the loop holds where the tip is, and no fault says it timed out.
    let st = up.status();
    assert_eq!(st["goal"], "point", "{st}");
    let tip_x = st["tip"][0].as_f64().unwrap();
    assert!(tip_x > x0 + 0.1, "the tip followed the stream: {st}");
    assert!(
        !fault_kinds(&up).iter().any(|k| k == "stream-timeout"),
        "{:?}",
        fault_kinds(&up)
    );
    // Refused while stopped, like any goal: said once, and the stream ends with its own code.
    assert_eq!(code(&up.jservo(&["stop"])), 0);
    let o = run(
        "jservo",
        &["stream", "--robot", &up.name, "--json"],
        &"0.3,0,0.5\n".repeat(50),
    );
    assert_eq!(code(&o), 8);
    let err = stderr(&o);
    assert_eq!(err.matches("e-stop at step").count(), 1, "{err}");
    assert!(err.contains("line 1 was refused"), "{err}");
    assert!(!err.contains("end of input"), "{err}");
    let v: Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(
        (v["lines"].as_u64(), v["refused"].as_u64()),
        (Some(1), Some(1)),
        "{v}"
    );
}

/// Faults made by real processes are recorded with their history and listed by `jservo
/// faults`, and the daemon keeps running through them.
#[test]
fn faults_are_recorded_with_their_history_and_listed() {
    let up = Live::started("faults", &[]);
    // A stream that goes silent (its writer stops writing but keeps the pipe open), then an
    // e-stop and its release.
    let mut stream = std::process::Command::new(jservo_tests::bin("jservo"))
        .args(["stream", "--robot", &up.name])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start jservo stream");
    let mut writer = stream.stdin.take().expect("its stdin");
    use std::io::Write as _;
    writer.write_all(b"0.2,0,0.6\n0.21,0,0.6\n").unwrap();
    writer.flush().unwrap();
    let until = Instant::now() + Duration::from_secs(30);
    while up.status()["goal"] != "stream" {
        assert!(Instant::now() < until, "the stream never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    while up.status()["goal"] != "point" {
        assert!(Instant::now() < until, "the stream never timed out");
        std::thread::sleep(Duration::from_millis(20));
    }
    // Its input ends after the timeout: the loop holds already, so the stream leaves it be.
    drop(writer);
    let out = stream.wait_with_output().expect("jservo stream ends");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("end of input"), "{err}");
    assert_eq!(code(&up.jservo(&["stop"])), 0);
    assert_eq!(code(&up.jservo(&["release"])), 0);
    // The plant dies: plant-lost.
    let pid_text = std::fs::read_to_string(up.dir.join("jservo-plant.pid")).unwrap();
    let pid: i32 = pid_text.split_whitespace().next().unwrap().parse().unwrap();
    // SAFETY: plain syscall on the plant `up` started for this test.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let until = Instant::now() + Duration::from_secs(30);
    let kinds = loop {
        let o = up.jservo(&["faults", "--json"]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let list: Value = serde_json::from_str(stdout(&o).trim()).unwrap();
        let kinds: Vec<String> = list
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["kind"].as_str().unwrap().to_owned())
            .collect();
        if kinds.iter().any(|k| k == "plant-lost") {
            for f in list.as_array().unwrap() {
                let h = f["history"].as_array().unwrap();
                assert!(!h.is_empty() && h.len() <= 50, "{f}");
                assert!(f["recovery"].as_str().unwrap().len() > 10, "{f}");
            }
            break kinds;
        }
        assert!(Instant::now() < until, "no plant-lost fault: {kinds:?}");
        std::thread::sleep(Duration::from_millis(50));
    };
    for want in ["stream-timeout", "e-stop", "plant-lost"] {
        assert!(
            kinds.iter().any(|k| k == want),
            "{want} missing from {kinds:?}"
        );
    }
    let text = stdout(&up.jservo(&["faults"]));
    assert!(
        text.contains("needs `jservo release`") && text.contains("before it: "),
        "{text}"
    );
    // Still running (waiting for a plant), answering.
    assert_eq!(up.status()["state"], "plant-lost");
}

/// The fault kinds in `jservo faults --json` now.
fn fault_kinds(up: &Live) -> Vec<String> {
    let o = up.jservo(&["faults", "--json"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let list: Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    list.as_array()
        .unwrap()
        .iter()
        .map(|f| f["kind"].as_str().unwrap().to_owned())
        .collect()
}

fn wait_for_fault(up: &Live, kind: &str) {
    let until = Instant::now() + jservo_tests::PATIENCE;
    loop {
        let kinds = fault_kinds(up);
        if kinds.iter().any(|k| k == kind) {
            return;
        }
        assert!(Instant::now() < until, "no {kind} fault: {kinds:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A goal that is not being reached, on real processes: the exact model with the camera
/// turned by 100° drives the tip away. `goto --wait` gives up with its own code (7), naming
/// the estimator as the likely cause, long before its timeout; the status says so and
/// `jservo faults` lists `goal-not-reached` with the cause. The advice works: with `stkf` the
/// same goal is reached, and then shows as reached.
#[test]
fn a_goal_that_is_not_being_reached_is_reported_and_goto_wait_says_why() {
    let up = Live::started(
        "notreached",
        &["--estimator", "model", "--sensor-yaw-deg", "100"],
    );
    let goto = ["goto", "1", "0.75", "0.25", "--wait", "--timeout", "600"];
    let started = Instant::now();
    let o = up.jservo(&goto);
    let err = stderr(&o);
    assert_eq!(code(&o), 7, "{err}");
    assert!(
        err.contains("not reaching the target") && err.contains("likely cause: estimator"),
        "{err}"
    );
    assert!(
        started.elapsed() < Duration::from_secs(300),
        "did not wait out its timeout"
    );
    let st = up.status();
    assert_eq!(st["progress_cause"], "estimator", "{st}");
    wait_for_fault(&up, "goal-not-reached");
    let o = up.jservo(&["faults"]);
    assert!(stdout(&o).contains("cause: estimator"), "{}", stdout(&o));
    let o = up.jservo(&["estimator", "stkf"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = up.jservo(&goto);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    StatusReader::new(&up.name).wait("the goal shown as reached", |st| {
        st.progress().is_ok_and(|(p, _)| p == Progress::Reached)
    });
}

/// What a new user meets on the way in: `up` prints the Foxglove URL it serves (the port the
/// OS chose for port 0), `JSERVO_ROBOT` names the robot for commands without `--robot`,
/// `jservo estimator` with no arguments shows the estimator in use, and the status says "no
/// tip frame yet" rather than a zero tip, and gives no steady RMS for a point reached.
#[test]
fn up_shows_the_live_view_and_the_status_explains_itself() {
    let up = Live::new("explains");
    let out = up.up(&["--foxglove", "127.0.0.1:0"]);
    let url = out
        .lines()
        .find_map(|l| l.trim().strip_prefix("live view"))
        .unwrap_or_else(|| panic!("no live view line: {out}"));
    assert!(url.trim().starts_with("ws://127.0.0.1:"), "{out}");
    let o = jservo_tests::run_env("jservo", &["status"], "", &[("JSERVO_ROBOT", &up.name)]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stdout(&o).starts_with(&format!("robot       {} ", up.name)),
        "{}",
        stdout(&o)
    );
    let o = up.jservo(&["estimator"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stdout(&o).starts_with("estimator   stkf"), "{}", stdout(&o));
    let o = up.jservo(&["goto", "0.3", "0.1", "0.6", "--wait", "--timeout", "120"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    StatusReader::new(&up.name).wait("the point shown as reached", |st| {
        st.progress().is_ok_and(|(p, _)| p == Progress::Reached)
    });
    let text = stdout(&up.jservo(&["status"]));
    assert!(
        text.contains("steady rms - (a point reached") && text.contains("never seen "),
        "{text}"
    );
}

/// The "no tip frame yet" of a status read before the first frame, on a plant whose camera
/// runs at 1 Hz with half a second of latency: the daemon is up before its first frame.
#[test]
fn before_the_first_frame_the_status_shows_no_tip() {
    let up = Live::started(
        "noframe",
        &["--sensor-rate", "1", "--sensor-latency-ms", "500"],
    );
    let st = up.status();
    if st["frames_used"] == 0 {
        let text = stdout(&up.jservo(&["status"]));
        assert!(text.contains("tip         - (no tip frame yet)"), "{text}");
    }
    StatusReader::new(&up.name).wait("the first frame", |st| st.frames_used > 0);
    let text = stdout(&up.jservo(&["status"]));
    assert!(!text.contains("no tip frame yet"), "{text}");
}

/// The README's operating sequence, run in order with the defaults: every goal ends within its
/// tolerance. It used to be a trap: a daemon started for a point ran the paper's path and the
/// circle with no posture task, the redundant joints wandered to their stops, the circle ran
/// 35 mm off and a reachable `goto` then stalled with three joints on their limits. The daemon
/// now switches the posture gain with the goal (a path's on a path).
#[test]
fn the_readme_sequence_ends_every_goal_within_its_tolerance() {
    let up = Live::started("readme", &[]);
    let o = up.jservo(&["goto", "1", "0.75", "0.25", "--wait", "--timeout", "120"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let mut reader = StatusReader::new(&up.name);
    let o = up.jservo(&["track", "paper"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // Long enough on the path for the joints to have wandered (the trap showed after 25 s).
    reader.wait("25 s on the paper's path", |st| {
        st.goal() == Ok(GoalKind::Paper) && st.goal_age_s >= 25.0
    });
    let circle = [
        "track",
        "circle",
        "--center",
        "0.5,0,0.3",
        "--radius",
        "0.2",
        "--period",
        "5",
    ];
    let o = up.jservo(&circle);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let st = reader.wait("three laps of the circle", |st| {
        st.goal() == Ok(GoalKind::Circle) && st.goal_age_s >= 15.0
    });
    assert!(st.error_m < 5e-3, "the circle runs {} m off", st.error_m);
    let o = up.jservo(&["goto", "0.43", "0.14", "0.30", "--wait", "--timeout", "120"]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
}

/// The two fault kinds the other tests do not produce, each from real processes: an estimator
/// told the sensor is 100× better than it is (its innovations stay high), and a daemon frozen
/// long enough for the real plant's watchdog to stop the robot. The daemon runs on after both.
#[test]
fn an_unhealthy_estimator_and_the_plants_watchdog_are_faults() {
    let up = Live::started(
        "unhealthy",
        &[
            "--noise-m",
            "1e-3",
            "--sensor-noise-m",
            "1e-5",
            "--goto",
            "1,0.75,0.25",
        ],
    );
    wait_for_fault(&up, "estimator-unhealthy");
    assert_eq!(up.status()["estimator_health"], "innovations-high");

    let pid_text = std::fs::read_to_string(up.dir.join("jservod.pid")).unwrap();
    let pid: i32 = pid_text.split_whitespace().next().unwrap().parse().unwrap();
    let plant_log = up.dir.join("jservo-plant.log");
    let watchdogs = || {
        std::fs::read_to_string(&plant_log)
            .unwrap_or_default()
            .matches("watchdog")
            .count()
    };
    let before = watchdogs();
    // SAFETY: plain syscalls on the daemon `up` started for this test.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let until = Instant::now() + jservo_tests::PATIENCE;
    while watchdogs() == before {
        if Instant::now() > until {
            unsafe { libc::kill(pid, libc::SIGCONT) };
            panic!("the plant's watchdog never fired");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    unsafe { libc::kill(pid, libc::SIGCONT) };
    wait_for_fault(&up, "plant-watchdog");
    // Still running and answering.
    let st = up.status();
    assert!(st["steps"].as_u64().unwrap() > 0, "{st}");
    // Frozen for good: `down` kills it after its grace, and says so.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let o = up.jservo(&["down"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("did not stop within 10 s of SIGINT")
            && stderr(&o).contains("killed it with SIGKILL"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn the_top_of_the_reach_slows_the_approach_to_the_singularity_and_leaving_works() {
    // The exact Jacobian (`model`), so that the guard, not the estimate, decides.
    let up = Live::started("singular", &["--estimator", "model", "--kp", "2"]);
    let o = up.jservo(&["goto", "1", "0.75", "0.25", "--wait", "--timeout", "60"]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    let st = up.status();
    assert_eq!(st["singularity"], "clear", "{st}");
    // Straight up to the top of the reach: only the stretched arm gets there (σ_min = 0).
    let o = up.jservo(&["goto", "1", "0.75", "0.648"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let band = jservo_core::singularity::SingularityBand::default();
    let mut reader = StatusReader::new(&up.name);
    let slowed = reader.wait("the approach to the singularity slowed", |st| {
        st.singularity()
            .is_ok_and(|s| s != jservo_core::singularity::Singularity::Clear)
    });
    assert!(slowed.sigma_min < band.slow, "{}", slowed.sigma_min);
    let text = stdout(&up.jservo(&["status"]));
    assert!(
        text.contains("singularity slowing") || text.contains("singularity halted"),
        "{text}"
    );
    // Held there for a while: σ_min never goes through the halt.
    let mut lowest = f64::INFINITY;
    let started = slowed.steps;
    reader.wait("two more seconds of the slow-down", |st| {
        lowest = lowest.min(st.sigma_min);
        st.steps > started + 2000
    });
    assert!(lowest >= 0.95 * band.halt, "σ_min fell to {lowest}");
    // Back down: the goal is reached and the guard lets go.
    let o = up.jservo(&["goto", "1", "0.75", "0.25", "--wait", "--timeout", "60"]);
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    let st = up.status();
    assert_eq!(st["singularity"], "clear", "{st}");
    assert!(f(&st, "sigma_min") > band.release(), "{st}");
}

/// The exit codes only a running robot gives: 5 (`goto --wait` timed out), 6 (`goto --wait`
/// overtaken by another goal) and 130 (`demo` interrupted: it stops what it started).
#[test]
fn exit_codes_of_a_running_robot() {
    let up = Live::started("exits", &[]);
    let o = up.jservo(&["goto", "1", "0.75", "0.25", "--wait", "--timeout", "0.05"]);
    assert_eq!(code(&o), 5, "{}{}", stdout(&o), stderr(&o));
    let mut waiting = Proc::spawn(
        "jservo",
        &[
            "goto",
            "1",
            "-0.75",
            "0.25",
            "--wait",
            "--timeout",
            "600",
            "--robot",
            &up.name,
        ],
    );
    StatusReader::new(&up.name).wait("the waited-for goal to be set", |st| st.target[1] < -0.7);
    let o = up.jservo(&["goto", "1", "0.75", "0.25"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(waiting.wait(), 6, "{}", waiting.stderr());
    assert!(
        waiting.stderr().contains("overtaken"),
        "{}",
        waiting.stderr()
    );
    // An e-stop while a goto waits ends the wait at once with its own code.
    let mut waiting = Proc::spawn(
        "jservo",
        &[
            "goto",
            "0.5",
            "-0.75",
            "0.3",
            "--wait",
            "--timeout",
            "600",
            "--robot",
            &up.name,
        ],
    );
    StatusReader::new(&up.name).wait("the waited-for goal to be set", |st| st.target[1] < -0.7);
    assert_eq!(code(&up.jservo(&["stop"])), 0);
    assert_eq!(waiting.wait(), 8, "{}", waiting.stderr());
    assert!(
        waiting.stderr().contains("e-stop at step"),
        "{}",
        waiting.stderr()
    );
    assert_eq!(code(&up.jservo(&["release"])), 0);
    drop(up);
    let demo_robot = robot("exits-demo");
    let mut demo = Proc::spawn("jservo", &["demo", "--robot", &demo_robot]);
    demo.expect("t = ");
    demo.signal(libc::SIGINT);
    assert_eq!(demo.wait(), 130, "{}\n{}", demo.stdout(), demo.stderr());
    assert!(demo.stderr().contains("interrupted"), "{}", demo.stderr());
    // What it started is gone: no daemon answers for its robot.
    let o = run("jservo", &["status", "--robot", &demo_robot], "");
    assert_eq!(code(&o), 3, "{}", stderr(&o));
}
