//! `jservo-plant franka`'s protocol against the franka-sim peer (the FCI protocol on MuJoCo,
//! from PyPI, installed by `tests/peers/franka-sim/setup.sh`): each test runs its own server
//! on loopback.

use std::net::{Ipv4Addr, UdpSocket};
use std::path::Path;
use std::time::Duration;

use jservo_franka::session::{Session, SessionError};
use jservo_franka::wire::{self, RobotMode, STATE_LEN};
use jservo_model::chain::ChainModel;
use jservo_model::Kinematics;
use jservo_tests::franka_sim::FrankaSim;
use jservo_tests::{code, robot_file, stderr, stdout, wait_until, Live};

const TIMEOUT: Duration = Duration::from_secs(30);

/// The shipped FR3 (`plant/robots/fr3.urdf`) up to `tip_link`.
fn fr3(tip_link: &str) -> ChainModel<7> {
    let file = robot_file("fr3.urdf");
    let chain = jservo_urdf::chain_from_file(Path::new(&file), None, tip_link).unwrap();
    ChainModel::<7>::new(chain, "fr3").unwrap()
}

/// `jservo down`, then what every clean end of a motion shows: 0 allocations on the daemon's
/// and the adapter's real-time threads, and the robot's own "Move: success". Returns the
/// adapter's log.
fn down_cleanly(live: &Live) -> String {
    let summary = live.down();
    assert!(
        summary.contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{summary}"
    );
    let log = live.log("jservo-plant");
    for want in [
        "loop allocations        0 allocs, 0 frees after warm-up",
        "motion ended            Move: success",
    ] {
        assert!(log.contains(want), "no `{want}` in\n{log}");
    }
    log
}

/// Reads state datagrams until one decodes; returns it.
/// The adapter's log shows no reflex but those of a host stall: franka-sim stops the motion
/// with `communication_constraints_violation` when it misses commands for a while (these VMs
/// stall for 1-60 ms), and the adapter recovers from it. Any other reflex is a fault of the
/// commands.
fn assert_only_stall_reflexes(log: &str) {
    for line in log.lines().filter(|l| l.contains("stopped the motion")) {
        assert!(
            line.contains("errors [communication_constraints_violation]"),
            "a reflex that is not a host stall's: {line}\n{log}"
        );
    }
}

fn next_state(udp: &UdpSocket) -> wire::RobotState {
    let mut buf = [0u8; STATE_LEN + 1];
    let n = udp
        .recv(&mut buf)
        .expect("a robot state within the timeout");
    wire::decode_state(&buf[..n]).expect("a robot state datagram")
}

#[test]
fn the_session_connects_and_the_state_is_the_arm_the_model_describes() {
    let sim = FrankaSim::start(&[]);
    let udp = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    udp.set_read_timeout(Some(TIMEOUT)).unwrap();
    let port = udp.local_addr().unwrap().port();
    let mut s = Session::connect(sim.addr(), port, TIMEOUT)
        .unwrap_or_else(|e| panic!("{e}\n{}", sim.log()));
    s.set_collision_behavior(&wire::CollisionThresholds::default())
        .unwrap();
    let first = next_state(&udp);
    let mut later = next_state(&udp);
    for _ in 0..20 {
        later = next_state(&udp);
    }
    assert!(
        later.message_id > first.message_id,
        "{first:?} then {later:?}"
    );
    assert_eq!(later.robot_mode, RobotMode::Idle, "{later:?}");
    assert!(later.errors.is_empty(), "{}", later.errors);
    // O_T_EE is the arm's pose at link 7 (franka-sim's end effector): the shipped FR3 chain,
    // cut at link 7, puts it at the same place for the joints the state reports.
    let arm = fr3("fr3_link7");
    let q = nalgebra::SVector::<f64, 7>::from_column_slice(&later.q);
    let tip = arm.forward(&q);
    let reported = nalgebra::Vector3::new(later.o_t_ee[12], later.o_t_ee[13], later.o_t_ee[14]);
    // Both from the same joints; the state's numbers are f32 (about 1e-7 relative).
    assert!(
        (tip - reported).norm() < 1e-5,
        "model {tip} vs robot {reported} at q {q}"
    );
    for (i, l) in arm.limits().iter().enumerate() {
        assert!(q[i] >= l.lower && q[i] <= l.upper, "joint {i} at {}", q[i]);
    }
}

#[test]
fn a_server_of_another_version_is_refused_by_name() {
    let sim = FrankaSim::start(&["--answer-version", "5"]);
    let udp = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    let port = udp.local_addr().unwrap().port();
    let e = Session::connect(sim.addr(), port, TIMEOUT).unwrap_err();
    assert!(matches!(e, SessionError::Version { server: 5 }), "{e:?}");
    let said = e.to_string();
    assert!(
        said.contains("FCI version 5") && said.contains("version 10 only"),
        "{said}"
    );
}

/// `jservo up --plant franka ARGS...` against a franka-sim server, on loopback (the server
/// reports link 7 as the end effector: the tip is 0.107 m further on).
/// Returns the fixture and the daemon's PID.
fn up_on(sim: &FrankaSim, tag: &str, args: &[&str]) -> (Live, i32) {
    let live = Live::new(tag);
    let addr = sim.addr().to_string();
    let base = [
        "--plant",
        "franka",
        "--robot-ip",
        &addr,
        "--flange-offset-m",
        "0.107",
    ];
    let (daemon, _) = live
        .try_up(&[&base[..], args].concat())
        .unwrap_or_else(|e| panic!("{e}\n{}", sim.log()));
    (live, daemon)
}

/// `goto` 5 cm along y from `tip`, waiting until it is within 0.1 mm (which it must be).
fn arrive_5cm_away(live: &Live, sim: &FrankaSim, [x, y, z]: [f64; 3]) {
    let to = [x, y + 0.05, z].map(|v| format!("{v:.5}"));
    let o = live.jservo(&[
        "goto",
        &to[0],
        &to[1],
        &to[2],
        "--wait",
        "--tolerance",
        "0.0001",
        "--timeout",
        "80",
    ]);
    assert_eq!(code(&o), 0, "{}{}\n{}", stdout(&o), stderr(&o), sim.log());
}

/// The tip in `status --json`.
fn tip(st: &serde_json::Value) -> [f64; 3] {
    let v: Vec<f64> = st["tip"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default();
    v.try_into().unwrap_or_else(|_| panic!("no tip in {st}"))
}

#[test]
fn the_fr3_regulates_tracks_and_stops_through_its_protocol_without_a_reflex() {
    let sim = FrankaSim::start(&[]);
    let (live, _) = up_on(&sim, "fr3-up", &[]);
    let st = live.status();
    assert_eq!(st["joints"], 7, "{st}");
    // The robot's own figure for its link, in the status (the simulator has none).
    wait_until("the link's success rate in the status", || {
        live.status()["link_success_rate"]
            .as_f64()
            .is_some_and(|r| r > 0.5)
    });
    let o = live.jservo(&["status"]);
    assert!(
        stdout(&o).contains("robot link  commands in time"),
        "{}",
        stdout(&o)
    );
    let [x, y, z] = tip(&st);
    // Someone else floods the adapter's state port with what a robot never sends (empty,
    // truncated, garbage, oversized, a state numbered past every other): each is counted and
    // skipped. Then 5 cm away, to 0.1 mm.
    let port: u16 = live
        .log("jservo-plant")
        .split("its states on UDP port ")
        .nth(1)
        .and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no state port in {}", live.log("jservo-plant")));
    let hostile = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    let mut state = vec![0u8; STATE_LEN];
    state[0..8].copy_from_slice(&u64::MAX.to_le_bytes());
    let junk: [&[u8]; 5] = [&[], &[0xff; 100], &[0xab; STATE_LEN], &[0u8; 2000], &state];
    for d in junk.iter().cycle().take(500) {
        hostile.send_to(d, ("127.0.0.1", port)).unwrap();
    }
    arrive_5cm_away(&live, &sim, [x, y, z]);
    // A circle, then the e-stop in the middle of it: the adapter brakes within the limits.
    let center = format!("{:.5},{:.5},{:.5}", x, y, z);
    let o = live.jservo(&[
        "track", "circle", "--center", &center, "--radius", "0.05", "--period", "5",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let started = live.status()["steps"].as_u64().unwrap();
    wait_until("a second of the circle", || {
        live.status()["steps"].as_u64().unwrap() > started + 1000
    });
    let o = live.jservo(&["stop"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    wait_until("the arm at rest after the stop", || {
        let st = live.status();
        st["qdot"]
            .as_array()
            .is_some_and(|q| q.iter().all(|v| v.as_f64().unwrap().abs() < 1e-3))
    });
    let log = down_cleanly(&live);
    for want in [
        "malformed datagrams     0",
        "stale datagrams         0",
        "foreign datagrams       500 (not from the robot)",
    ] {
        assert!(log.contains(want), "no `{want}` in\n{log}");
    }
    assert!(!log.contains("stopped the motion"), "{log}");
    // The server saw no breach of its limits either (it logs every violation it latches).
    let server = sim.log();
    assert!(!server.contains("violation"), "{server}");
}

#[test]
fn the_adapter_refuses_what_it_cannot_use_and_survives_both_peers_dying() {
    // Usage errors, exit 2, nothing started.
    let live = Live::new("fr3-bad");
    let o = live.jservo(&["up", "--plant", "franka"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("needs --robot-ip"), "{}", stderr(&o));
    jservo_tests::assert_refused(
        "jservo-plant",
        &["franka", "--robot-ip", "1.2.3.4:99999"],
        "not a port number",
    );
    let ur5e = robot_file("ur5e.urdf");
    jservo_tests::assert_refused(
        "jservo-plant",
        &[
            "franka",
            "--robot-ip",
            "127.0.0.1",
            "--robot-model",
            &ur5e,
            "--tip-link",
            "tool0",
        ],
        "the FR3 has 7",
    );
    jservo_tests::assert_refused(
        "jservo-plant",
        &[
            "franka",
            "--robot-ip",
            "127.0.0.1",
            "--flange-offset-m",
            "inf",
        ],
        "inf",
    );
    // A camera setting without the camera would change nothing: refused, by name.
    jservo_tests::assert_refused(
        "jservo-plant",
        &["franka", "--robot-ip", "127.0.0.1", "--sensor-rate", "30"],
        "--sensor-rate set the camera model of --tip-source camera",
    );
    let o = live.jservo(&[
        "up",
        "--plant",
        "franka",
        "--robot-ip",
        "127.0.0.1",
        "--sensor-yaw-deg",
        "90",
    ]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--sensor-yaw-deg set the camera"),
        "{}",
        stderr(&o)
    );
    // The daemon killed: the adapter's watchdog brakes the arm, no reflex.
    let sim = FrankaSim::start(&[]);
    let (live, daemon) = up_on(&sim, "fr3-kill", &[]);
    let st = live.status();
    let [x, y, z] = tip(&st);
    let to = [x - 0.1, y + 0.1, z - 0.1].map(|v| format!("{v:.5}"));
    assert_eq!(code(&live.jservo(&["goto", &to[0], &to[1], &to[2]])), 0);
    let step = st["steps"].as_u64().unwrap();
    wait_until("the arm moving", || {
        live.status()["steps"].as_u64().unwrap() > step + 300
    });
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(daemon, libc::SIGKILL) };
    wait_until("the adapter's watchdog", || {
        live.log("jservo-plant").contains("watchdog: no command")
    });
    assert!(!sim.log().contains("violation"), "{}", sim.log());
    assert_only_stall_reflexes(&live.log("jservo-plant"));
    // The robot stops answering (its process stopped): the adapter says the link is lost
    // and exits.
    sim.signal(libc::SIGSTOP);
    wait_until("the adapter's exit", || {
        live.log("jservo-plant").contains("the link is lost")
    });
    let _ = live.jservo(&["down"]);
    drop(sim);
    // The robot killed under a running daemon: the adapter says the link is lost and exits,
    // and the daemon reports its plant lost and holds.
    let mut sim = FrankaSim::start(&[]);
    let (live, _) = up_on(&sim, "fr3-kill-robot", &[]);
    sim.kill9();
    wait_until("the adapter's exit", || {
        live.log("jservo-plant").contains("the link is lost")
    });
    wait_until("the daemon's plant-lost", || {
        live.status()["state"] == "plant-lost"
    });
    assert_eq!(code(&live.jservo(&["down"])), 0);
}

#[test]
fn a_reflex_is_named_and_recovered_from_and_the_move_still_arrives() {
    // The adapter, told to (JSERVO_FAULT), sends one velocity step no robot accepts: the
    // server aborts the motion with a reflex, as the FR3 would.
    let sim = FrankaSim::start(&[]);
    let live = Live::new("fr3-reflex");
    let addr = sim.addr().to_string();
    let o = live.jservo_env(
        &[
            "up",
            "--plant",
            "franka",
            "--robot-ip",
            &addr,
            "--flange-offset-m",
            "0.107",
        ],
        &[("JSERVO_FAULT", "jservo-plant-step-at=1500")],
    );
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    let [x, y, z] = tip(&live.status());
    arrive_5cm_away(&live, &sim, [x, y, z]);
    let log = down_cleanly(&live);
    for want in [
        "the robot stopped the motion: errors [joint_motion_generator_acceleration_discontinuity]",
        "reflexes                1 (each recovered from, at most 3)",
    ] {
        assert!(log.contains(want), "no `{want}` in\n{log}");
    }
    assert!(sim
        .log()
        .contains("joint_motion_generator_acceleration_discontinuity"));
    // The daemon recorded it as a fault of its own, with the robot's name for it.
    let o = live.jservo(&["faults", "--json"]);
    let faults: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    let reflex = faults
        .as_array()
        .and_then(|f| f.iter().find(|f| f["kind"] == "robot-fault"))
        .unwrap_or_else(|| panic!("no robot-fault in {faults}"));
    assert_eq!(
        reflex["detail"], "reflex: joint_motion_generator_acceleration_discontinuity",
        "{reflex}"
    );
    let o = live.jservo(&["faults"]);
    assert!(
        stdout(&o).contains("the robot says: reflex: joint_motion_generator_acceleration"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn the_official_client_reads_the_same_state_as_the_adapters_decoder() {
    // libfranka (through pylibfranka) and jservo_franka against one server, the arm at rest:
    // the joints, their rates and O_T_EE agree to the protocol's precision (f32).
    let sim = FrankaSim::start_on_robot_port(&[]);
    let python = jservo_tests::franka_sim::venv("pylibfranka").join("bin/python");
    let script = "import json, sys, pylibfranka\n\
                  r = pylibfranka.Robot(sys.argv[1], pylibfranka.RealtimeConfig.kIgnore)\n\
                  s = r.read_once()\n\
                  print(json.dumps({'q': list(s.q), 'dq': list(s.dq), 'O_T_EE': list(s.O_T_EE)}))";
    let out = std::process::Command::new(python)
        .args(["-c", script, &sim.host.to_string()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stderr),
        sim.log()
    );
    let theirs: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let udp = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).unwrap();
    udp.set_read_timeout(Some(TIMEOUT)).unwrap();
    let port = udp.local_addr().unwrap().port();
    let _session = Session::connect(sim.addr(), port, TIMEOUT).unwrap();
    let ours = next_state(&udp);
    let field = |name: &str| -> Vec<f64> {
        theirs[name]
            .as_array()
            .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
            .unwrap_or_default()
    };
    for (name, mine) in [
        ("q", &ours.q[..]),
        ("dq", &ours.dq[..]),
        ("O_T_EE", &ours.o_t_ee[..]),
    ] {
        let other = field(name);
        assert_eq!(other.len(), mine.len(), "{name}: {theirs}");
        for (a, b) in other.iter().zip(mine) {
            // The same f32 on the wire, read twice a few ms apart by an arm at rest.
            assert!(
                (a - b).abs() <= 1e-6,
                "{name}: libfranka {other:?} vs ours {mine:?}"
            );
        }
    }
}

#[test]
fn through_an_uncalibrated_camera_the_stkf_learns_the_fr3_and_arrives() {
    // The tip the estimators see is the robot's, through the sensor model of `jservo sim`:
    // 100 frames a second, 20 ms late, 0.5 mm of noise, in a frame turned 90 degrees about z
    // that no one told the daemon of. The STKF learns the turned Jacobian and arrives 5 cm
    // away; the true tip (the FR3 model at the joints the robot reports, in that frame) is
    // where the loop believes it is, within the camera's noise (the exact model, told
    // nothing of the turn, ends 90 mm off). How close it gets in the end is a benchmark's:
    // `docs/make-franka.py --camera`.
    let sim = FrankaSim::start(&[]);
    let camera = [
        "--tip-source",
        "camera",
        "--sensor-yaw-deg",
        "90",
        "--sensor-rate",
        "100",
        "--sensor-latency-ms",
        "20",
        "--noise-m",
        "5e-4",
        // The state's wait spun for its last 100 µs (the answer sooner, the loop the same).
        "--state-spin-us",
        "100",
    ];
    let (live, _) = up_on(&sim, "fr3-camera", &camera);
    wait_until("the first camera frame", || {
        live.status()["frames_used"]
            .as_u64()
            .is_some_and(|n| n > 10)
    });
    let [x, y, z] = tip(&live.status());
    let to = [x, y + 0.05, z].map(|v| format!("{v:.5}"));
    let o = live.jservo(&[
        "goto",
        &to[0],
        &to[1],
        &to[2],
        "--wait",
        "--tolerance",
        "0.001",
        "--timeout",
        "80",
    ]);
    assert_eq!(code(&o), 0, "{}{}\n{}", stdout(&o), stderr(&o), sim.log());
    let st = live.status();
    let q: Vec<f64> = st["q"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
        .unwrap_or_default();
    let world = fr3("fr3_link8").forward(&nalgebra::SVector::<f64, 7>::from_column_slice(&q));
    // The camera's frame: turned 90 degrees about z.
    let seen = nalgebra::Vector3::new(-world.y, world.x, world.z);
    let target = nalgebra::Vector3::new(x, y + 0.05, z);
    let error = (seen - target).norm();
    assert!(
        error < 2e-3,
        "the true tip {seen} is {error} m from {target}: {st}"
    );
    let log = down_cleanly(&live);
    assert!(log.contains("camera frames"), "{log}");
    assert_only_stall_reflexes(&log);
}

/// A tracker outside the adapter, as a motion-capture system would be: every 10 ms it reads
/// the joints the daemon last measured (its status, in process), puts the FR3 model's flange
/// there into its own frame (turned 90 degrees about z and shifted: no one told the daemon)
/// and writes the sample, stamped with the status's time, to `jservo tip-feed`'s stdin.
struct Tracker {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<std::process::Child>>,
}

/// The tracker's frame: `p_tracker = Rz(90°) · p_world + OFFSET`.
const TRACKER_OFFSET: [f64; 3] = [0.1, -0.2, 0.05];

fn to_tracker(p: &nalgebra::Vector3<f64>) -> nalgebra::Vector3<f64> {
    nalgebra::Vector3::new(-p.y, p.x, p.z) + nalgebra::Vector3::from(TRACKER_OFFSET)
}

impl Tracker {
    fn start(live: &Live) -> Tracker {
        use std::io::Write;
        use std::process::{Command, Stdio};
        let mut feed = Command::new(jservo_tests::bin("jservo"))
            .args(["tip-feed", "--robot", &live.name])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("jservo tip-feed");
        let mut input = feed.stdin.take().expect("its stdin");
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (name, done) = (live.name.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let arm = fr3("fr3_link8");
            let mut status = jservo_tests::StatusReader::new(&name);
            let mut last = 0;
            while !done.load(std::sync::atomic::Ordering::Relaxed) {
                if let Some(st) = status.get().filter(|st| st.time_ns > last) {
                    last = st.time_ns;
                    let q = nalgebra::SVector::<f64, 7>::from_column_slice(&st.q[..7]);
                    let p = to_tracker(&arm.forward(&q));
                    let line = format!(
                        "{{\"p\": [{}, {}, {}], \"mono_ns\": {}}}\n",
                        p.x, p.y, p.z, st.time_ns
                    );
                    if input.write_all(line.as_bytes()).is_err() {
                        break;
                    }
                }
                // pacing: a tracker at about 100 Hz.
                std::thread::sleep(Duration::from_millis(10));
            }
            // Two lines a tracker must not send, then the end of the input.
            let _ = input.write_all(b"{\"p\": [0.4, 0, 0.5], \"mono_ns\": 1}\nnot, a, sample\n");
            drop(input);
            feed
        });
        Tracker {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops the samples; `jservo tip-feed`'s exit code, stdout and stderr.
    fn finish(mut self) -> (i32, String, String) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let feed = self.thread.take().unwrap().join().expect("the tracker");
        let o = feed.wait_with_output().expect("tip-feed's end");
        (code(&o), stdout(&o), stderr(&o))
    }
}

impl Drop for Tracker {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            if let Ok(mut feed) = t.join() {
                let _ = feed.kill();
                let _ = feed.wait();
            }
        }
    }
}

#[test]
fn an_external_tracker_steers_the_fr3_and_its_lies_are_refused() {
    // The tip comes from another process only (`--tip-source external`): before its first
    // sample the daemon has no frame, then it learns the tracker's turned frame and arrives
    // 5 cm away in it; the true flange is where the tracker says.
    let sim = FrankaSim::start(&[]);
    let (live, _) = up_on(&sim, "fr3-tracker", &["--tip-source", "external"]);
    assert_eq!(live.status()["frames_used"], 0, "no tracker yet");
    let tracker = Tracker::start(&live);
    wait_until("the tracker's samples in use", || {
        live.status()["frames_used"]
            .as_u64()
            .is_some_and(|n| n > 20)
    });
    let [x, y, z] = tip(&live.status());
    let to = [x, y + 0.05, z].map(|v| format!("{v:.5}"));
    let o = live.jservo(&[
        "goto",
        &to[0],
        &to[1],
        &to[2],
        "--wait",
        "--tolerance",
        "0.001",
        "--timeout",
        "80",
    ]);
    assert_eq!(code(&o), 0, "{}{}\n{}", stdout(&o), stderr(&o), sim.log());
    let st = live.status();
    let q: Vec<f64> = st["q"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
        .unwrap_or_default();
    let world = fr3("fr3_link8").forward(&nalgebra::SVector::<f64, 7>::from_column_slice(&q));
    let target = nalgebra::Vector3::new(x, y + 0.05, z);
    let error = (to_tracker(&world) - target).norm();
    assert!(
        error < 2e-3,
        "the true flange is {error} m from {target}: {st}"
    );
    // The tracker's last two lines: a stamp from the far past, and no numbers. Each is
    // refused by line number; the ones before were all sent.
    let (feed_code, out, err) = tracker.finish();
    assert_eq!(feed_code, 1, "{out}{err}");
    assert!(
        err.contains("refused: stamped more than 0.5 s ago"),
        "{err}"
    );
    assert!(err.contains("`not` is not a number"), "{err}");
    assert!(out.contains(" 2 refused"), "{out}");
    // A writer that skips tip-feed's checks: the adapter judges its samples itself, and the
    // daemon steers on.
    let names = jservo_wire::Names::new(&live.name).unwrap();
    let conn = jservo_wire::connect::Connection::new(&names, "test-liar").unwrap();
    let board = conn
        .blackboard(&names.tip(), jservo_wire::TipSample::NONE)
        .unwrap();
    let liar = conn
        .writer::<jservo_wire::TipSample>(&board, &names.tip())
        .unwrap();
    let mut lie = jservo_wire::TipSample::NONE;
    lie.seq = 1;
    lie.time_ns = jservo_wire::monotonic_ns() + 5_000_000_000;
    lie.tip = [x, y, z];
    assert!(liar.update_with_copy(lie));
    wait_until("the adapter's refusal", || {
        live.log("jservo-plant")
            .contains("refused: stamped in the future")
    });
    assert_eq!(live.status()["state"], "running");
    // No tracker any more: after the sensor timeout the daemon stops steering on its
    // prediction and holds, with a sensor-lost fault.
    wait_until("the daemon holding without frames", || {
        live.status()["sensor_lost"] == true
    });
    let faults = stdout(&live.jservo(&["faults"]));
    assert!(faults.contains("sensor-lost"), "{faults}");
    let log = down_cleanly(&live);
    assert!(
        log.contains("refused: 0 not finite, 1 in the future, 0 stale, 0 reordered"),
        "{log}"
    );
    assert_only_stall_reflexes(&log);
}
