//! `jservo ros2` against an independent DDS implementation, Eclipse Cyclone DDS (its Python
//! binding from PyPI, `tests/peers/cyclonedds/`), with the ROS 2 messages declared under their
//! DDS names: what the bridge publishes is read back field by field, and what the peer
//! publishes moves the real daemon. Every DDS process runs in a network namespace the test
//! made, so discovery never leaves the machine; the daemon stays outside it (iceoryx2 crosses).

use jservo_model::Kinematics;
use jservo_tests::dds::{self, Netns};
use jservo_tests::{bin, wait_until, Live, Proc};

/// The bridge of `live`'s robot inside `ns`, on DDS domain 7, with `args`; returned once it
/// has joined the graph.
fn bridge(live: &Live, ns: &Netns, args: &[&str]) -> Proc {
    let mut cmd = ns.command(bin("jservo"));
    cmd.args(["ros2", "--robot", &live.name, "--domain-id", "7"])
        .args(args);
    let p = Proc::spawn_command(cmd, "jservo ros2");
    wait_until("the bridge on the graph", || {
        p.stderr().contains("on DDS domain 7")
    });
    p
}

/// A number array of a JSON value.
fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The value of `key` in the DiagnosticStatus `status` (as text).
fn value<'a>(status: &'a serde_json::Value, key: &str) -> Option<&'a str> {
    status["values"]
        .as_array()?
        .iter()
        .find(|kv| kv["key"] == key)
        .and_then(|kv| kv["value"].as_str())
}

#[test]
fn the_bridge_publishes_the_loop_as_ros_2_messages_that_cyclone_dds_reads() {
    if !dds::netns_allowed() {
        eprintln!("skipped: network namespaces need root (CI runs as root)");
        return;
    }
    let live = Live::started("ros2-out", &[]);
    let ns = Netns::new("ros2out");
    // The graph's settings from a config file: Humble's format, DDS on the loopback only.
    let config = live.dir.join("bridge.toml");
    std::fs::write(&config, "ros-distro = \"humble\"\ninterface = \"lo\"\n").unwrap();
    let mut b = bridge(&live, &ns, &["--config", config.to_str().unwrap()]);
    assert!(b.stderr().contains("(humble, on lo)"), "{}", b.stderr());
    let ns_name = format!("/jservo/{}", live.name.replace('-', "_"));
    // The node on ros_discovery_info, as `ros2 node list` reads it: in Humble's format (24-byte
    // ids, the GUID's 16 and zeros), with exactly the writers and readers Cyclone discovered of
    // that participant.
    let node = dds::graph(&ns, 7, &ns_name, "humble");
    assert_eq!(
        (node["namespace"].as_str(), node["name"].as_str()),
        (Some("/jservo"), Some(live.name.replace('-', "_").as_str())),
        "{node}"
    );
    let id = |v: &serde_json::Value| {
        let h = v.as_str().unwrap();
        assert!(
            h.len() == 48 && h.ends_with(&"0".repeat(16)),
            "a Humble Gid: {h}"
        );
        h[..32].to_owned()
    };
    let me = id(&node["participant"]);
    for (list, kind, want) in [
        (
            "writers",
            "publications",
            vec!["joint_states", "tip_pose", "status", "jacobian"],
        ),
        ("readers", "subscriptions", vec!["tip_measurement", "stop"]),
    ] {
        let topics: Vec<String> = node[list]
            .as_array()
            .unwrap()
            .iter()
            .map(|g| {
                let e = &node[kind][id(g)];
                assert_eq!(e["participant"].as_str(), Some(me.as_str()), "{node}");
                e["topic"].as_str().unwrap().to_owned()
            })
            .collect();
        for t in want {
            assert!(topics.iter().any(|x| x.ends_with(t)), "{t} in {topics:?}");
        }
        // And nothing of that participant's is left out (but the graph topic itself).
        let of_me = node[kind]
            .as_object()
            .unwrap()
            .values()
            .filter(|e| e["participant"] == me.as_str() && e["topic"] != "ros_discovery_info")
            .count();
        assert_eq!(of_me, topics.len(), "{node}");
    }
    // /joint_states: the daemon's joints, named by its model, at the daemon's q (the arm holds
    // still at its start, so the status read after agrees to the bit).
    let js = dds::echo(&ns, 7, "/joint_states", "JointState", 3);
    let st = live.status();
    let names: Vec<&str> = st["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert_eq!(names.len(), 8, "{st}");
    for m in &js {
        let got: Vec<&str> = m["name"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        assert_eq!(got, names, "{m}");
        assert_eq!(numbers(&m["position"]), numbers(&st["q"]), "{m}");
        // Stamped in Unix time: within a minute of now.
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs_f64();
        let stamp = m["header"]["stamp"]["sec"].as_f64().unwrap();
        assert!((now - stamp).abs() < 60.0, "{m}");
    }
    // ~/jacobian: Ĵ row-major with labelled dimensions.
    let j = &dds::echo(
        &ns,
        7,
        &format!("{ns_name}/jacobian"),
        "Float64MultiArray",
        1,
    )[0];
    let dim = &j["layout"]["dim"];
    assert_eq!(dim[0]["label"], "rows:x,y,z", "{j}");
    assert_eq!(
        dim[1]["label"],
        format!("joints:{}", names.join(",")),
        "{j}"
    );
    assert_eq!(
        (dim[0]["size"].as_u64(), dim[1]["size"].as_u64()),
        (Some(3), Some(8))
    );
    let data = numbers(&j["data"]);
    let status_j: Vec<f64> = st["jacobian"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(numbers)
        .collect();
    assert_eq!(data.len(), 24);
    for (a, b) in data.iter().zip(&status_j) {
        assert!(
            (a - b).abs() < 1e-3,
            "{data:?} against the status's {status_j:?}"
        );
    }
    // ~/tip_pose in the task's frame, ~/status as diagnostics, ~/status_code as Servo's.
    let tip = &dds::echo(&ns, 7, &format!("{ns_name}/tip_pose"), "PoseStamped", 1)[0];
    assert_eq!(tip["header"]["frame_id"], "jservo_base", "{tip}");
    let p = &tip["pose"]["position"];
    let t = numbers(&st["tip"]);
    assert!((p["x"].as_f64().unwrap() - t[0]).abs() < 1e-3, "{tip} {st}");
    let d = &dds::echo(&ns, 7, &format!("{ns_name}/status"), "DiagnosticArray", 1)[0];
    let lp = &d["status"][0];
    assert_eq!(value(lp, "state"), Some("running"), "{d}");
    assert_eq!(value(lp, "estimator"), Some("stkf"), "{d}");
    assert_eq!(lp["level"], 0, "{d}");
    assert!(value(&d["status"][1], "published").is_some(), "{d}");
    let code = &dds::echo(&ns, 7, &format!("{ns_name}/status_code"), "Int8", 1)[0];
    assert_eq!(code["data"], 0, "{code}");
    // Without --accept-commands nothing subscribes to the command topics: a pose target
    // published anyway moves nothing.
    let before = live.status()["target"].clone();
    dds::publish(
        &ns,
        7,
        &format!("{ns_name}/pose_target_cmds"),
        "PoseStamped",
        r#"{"pose": {"position": {"x": 0.5, "y": 0.1, "z": 0.4}}}"#,
        &["--timeout", "2"],
    );
    assert_eq!(live.status()["target"], before);
    // The only interface in the namespace is its loopback: no DDS packet could leave.
    assert_eq!(ns.interfaces(), vec!["lo".to_owned()]);
    b.signal(libc::SIGINT);
    assert_eq!(b.wait(), 0, "{}", b.stderr());
    assert!(b.stdout().contains("published"), "{}", b.stdout());
    live.assert_no_allocations(&live.down());
}

#[test]
fn commands_from_the_graph_move_the_daemon_and_bad_ones_are_counted() {
    if !dds::netns_allowed() {
        eprintln!("skipped: network namespaces need root (CI runs as root)");
        return;
    }
    let live = Live::started("ros2-in", &[]);
    let ns = Netns::new("ros2in");
    let mut b = bridge(&live, &ns, &["--accept-commands"]);
    let topic = |t: &str| format!("/jservo/{}/{t}", live.name.replace('-', "_"));
    // A pose target: the daemon goes there (the orientation is the position task's to ignore).
    dds::publish(
        &ns,
        7,
        &topic("pose_target_cmds"),
        "PoseStamped",
        r#"{"pose": {"position": {"x": 0.5, "y": 0.1, "z": 0.4}}}"#,
        &[],
    );
    wait_until("the pose target as the daemon's goal", || {
        numbers(&live.status()["target"]) == vec![0.5, 0.1, 0.4]
    });
    let o = live.jservo(&[
        "goto",
        "0.5",
        "0.1",
        "0.4",
        "--wait",
        "--tolerance",
        "0.001",
        "--timeout",
        "60",
    ]);
    assert_eq!(jservo_tests::code(&o), 0, "{}", jservo_tests::stderr(&o));
    // A twist stream, 5 cm/s along y for about a second at 100 Hz: the setpoint moves with it,
    // then holds when the twists stop.
    let y0 = numbers(&live.status()["target"])[1];
    dds::publish(
        &ns,
        7,
        &topic("delta_twist_cmds"),
        "TwistStamped",
        r#"{"twist": {"linear": {"x": 0, "y": 0.05, "z": 0}}}"#,
        &["--count", "100", "--rate", "100"],
    );
    // The twists ended 0.2 s before the publisher did, past the bridge's 0.1 s timeout.
    wait_until("the hold after the twists", || {
        live.status()["goal"] == "point"
    });
    let moved = numbers(&live.status()["target"])[1] - y0;
    assert!(
        (0.03..0.08).contains(&moved),
        "the target moved {moved} m along y for ~1 s at 0.05 m/s"
    );
    // Garbage: NaN twists, twists far too fast, a pose target in a frame the bridge cannot
    // transform. Each is refused and counted; the daemon holds where it was. (The twists are
    // streams, taken best effort: the first few may be lost while the two sides match.)
    let target = live.status()["target"].clone();
    for (t, ty, json) in [
        (
            "delta_twist_cmds",
            "TwistStamped",
            r#"{"twist": {"linear": {"x": NaN}}}"#,
        ),
        (
            "delta_twist_cmds",
            "TwistStamped",
            r#"{"twist": {"linear": {"x": 30}}}"#,
        ),
        (
            "pose_target_cmds",
            "PoseStamped",
            r#"{"header": {"frame_id": "camera"}, "pose": {"position": {"x": 0.4}}}"#,
        ),
    ] {
        let count = if t == "delta_twist_cmds" { "10" } else { "1" };
        dds::publish(
            &ns,
            7,
            &topic(t),
            ty,
            json,
            &["--count", count, "--rate", "100"],
        );
    }
    wait_until("the refusals", || {
        let e = b.stderr();
        e.contains("a twist refused: a number is not finite")
            && e.contains("a pose target refused: frame_id `camera`")
    });
    let d = &dds::echo(&ns, 7, &topic("status"), "DiagnosticArray", 1)[0];
    let refused = value(&d["status"][1], "twists_refused").and_then(|v| v.parse::<u64>().ok());
    assert!(refused.is_some_and(|n| n >= 2), "{d}");
    assert_eq!(live.status()["target"], target);
    assert_eq!(live.status()["state"], "running");
    // The stop is always taken; the release is not without --accept-release.
    dds::publish(&ns, 7, &topic("stop"), "Empty", "{}", &[]);
    wait_until("the e-stop", || live.status()["stopped"] == true);
    dds::publish(
        &ns,
        7,
        &topic("release"),
        "Empty",
        "{}",
        &["--timeout", "2"],
    );
    assert_eq!(live.status()["stopped"], true);
    b.signal(libc::SIGINT);
    assert_eq!(b.wait(), 0, "{}", b.stderr());
    let out = b.stdout();
    for want in ["pose_targets", "stops", "twist_setpoints", "twist_holds"] {
        assert!(out.contains(want), "no {want} in\n{out}");
    }
    live.assert_no_allocations(&live.down());
}

#[test]
fn a_50_khz_flood_from_the_graph_is_counted_and_the_loop_goes_on() {
    if !dds::netns_allowed() {
        eprintln!("skipped: network namespaces need root (CI runs as root)");
        return;
    }
    let live = Live::started("ros2-flood", &[]);
    let ns = Netns::new("ros2flood");
    let mut b = bridge(&live, &ns, &["--accept-commands"]);
    let topic = |t: &str| format!("/jservo/{}/{t}", live.name.replace('-', "_"));
    let target = live.status()["target"].clone();
    // For 3 s, at up to 50 kHz each: twists with a NaN, and tip measurements stamped in 2033
    // (from a clock far ahead of this host's).
    let flood = |t: &str, ty: &str, json: &str| {
        let mut c = ns.command(dds::cyclone_python());
        c.arg(dds::peer_file("peer.py"))
            .args(["flood", &topic(t), ty, json, "--rate", "50000"])
            .args(["--seconds", "3", "--domain", "7", "--best-effort"]);
        Proc::spawn_command(c, "peer.py flood")
    };
    let mut floods = [
        flood(
            "delta_twist_cmds",
            "TwistStamped",
            r#"{"twist": {"linear": {"x": NaN}}}"#,
        ),
        flood(
            "tip_measurement",
            "PointStamped",
            r#"{"header": {"stamp": {"sec": 2000000000}}, "point": {"x": 0.1}}"#,
        ),
    ];
    // Throughout, the loop runs, answers and holds its goal.
    let mut polls = 0;
    wait_until("the floods' end", || {
        let st = live.status();
        assert_eq!(st["state"], "running", "{st}");
        assert_eq!(st["target"], target, "{st}");
        polls += 1;
        floods.iter().all(|f| f.stdout().contains("rate_hz"))
    });
    for f in &mut floods {
        assert_eq!(f.wait(), 0, "{}", f.stderr());
        let said: serde_json::Value = serde_json::from_str(f.stdout().trim()).unwrap();
        eprintln!("flood: {said}, {polls} status polls answered meanwhile");
        assert!(said["sent"].as_u64().unwrap() > 1000, "{said}");
    }
    // Counted, with the reasons in the bridge's log.
    let d = &dds::echo(&ns, 7, &topic("status"), "DiagnosticArray", 1)[0];
    let counts = &d["status"][1];
    for key in ["twists_refused", "tip_measurements_refused"] {
        let n: u64 = value(counts, key).and_then(|v| v.parse().ok()).unwrap_or(0);
        assert!(n > 0, "{key} in {d}");
    }
    let e = b.stderr();
    assert!(e.contains("a twist refused: a number is not finite"), "{e}");
    assert!(e.contains("a tip measurement refused"), "{e}");
    // And the daemon still takes a goal.
    let t = numbers(&live.status()["tip"]);
    let to = [t[0] + 0.02, t[1], t[2]].map(|v| format!("{v:.5}"));
    goto_wait(&live.name, &to, "0.001", "60", &b.stderr());
    b.signal(libc::SIGINT);
    assert_eq!(b.wait(), 0, "{}", b.stderr());
    live.assert_no_allocations(&live.down());
}

/// The youBot's joints as the daemon's model names them, and as the test robot lists them in
/// its joint states (its own order: the plant matches names, it does not assume an order).
const MODEL_JOINTS: &str = "base_x,base_y,base_yaw,arm_1,arm_2,arm_3,arm_4,arm_5";
const ROBOT_ORDER: &str = "arm_1,arm_2,arm_3,arm_4,arm_5,base_x,base_y,base_yaw";

/// Where the test robot starts, in its own joint order: the arm bent (at the youBot's home it
/// stands stretched up, a singularity that no small motion leaves).
const ROBOT_START: &str = "0,0.6,0.6,0.3,0,0,0,0";

/// `jservo ARGS... --robot R`, to completion.
fn jservo(r: &str, args: &[&str]) -> std::process::Output {
    jservo_tests::run("jservo", &[args, &["--robot", r]].concat(), "")
}

fn status(r: &str) -> serde_json::Value {
    let o = jservo(r, &["status", "--json"]);
    serde_json::from_str(jservo_tests::stdout(&o).trim()).unwrap_or(serde_json::Value::Null)
}

/// The test robot (`robot.py`: a forward velocity controller and a joint state broadcaster at
/// 500 Hz, its joints in its own order, the arm bent) in `ns`, on DDS domain 7.
fn spawn_robot(ns: &Netns) -> Proc {
    let mut cmd = ns.command(dds::cyclone_python());
    cmd.arg(dds::peer_file("robot.py")).args([
        "--names",
        ROBOT_ORDER,
        "--command-joints",
        MODEL_JOINTS,
        "--q0",
        ROBOT_START,
        "--rate",
        "500",
        "--domain",
        "7",
    ]);
    Proc::spawn_command(cmd, "robot.py")
}

/// `jservo goto X Y Z --wait --tolerance TOL --timeout S` for robot `r`, which must arrive
/// (`logs` say what the other processes said if not).
fn goto_wait(r: &str, to: &[String; 3], tol: &str, timeout: &str, logs: &str) {
    let args = [
        "goto",
        &to[0],
        &to[1],
        &to[2],
        "--wait",
        "--tolerance",
        tol,
        "--timeout",
        timeout,
    ];
    let o = jservo(r, &args);
    assert_eq!(
        jservo_tests::code(&o),
        0,
        "{}{}\n{logs}",
        jservo_tests::stdout(&o),
        jservo_tests::stderr(&o)
    );
}

#[test]
fn a_ros2_control_robot_on_the_graph_is_the_plant_and_a_lost_link_recovers() {
    if !dds::netns_allowed() {
        eprintln!("skipped: network namespaces need root (CI runs as root)");
        return;
    }
    // The robot: a forward_command_controller and a joint_state_broadcaster at 500 Hz, in
    // Cyclone DDS (tests/peers/cyclonedds/robot.py), inside the namespace with the plant.
    let ns = Netns::new("ros2plant");
    let r = jservo_tests::robot("ros2-plant");
    let mut robot = spawn_robot(&ns);
    let mut daemon = Proc::spawn("jservod", &["--robot", &r]);
    let mut cmd = ns.command(bin("jservo-plant"));
    cmd.args(["ros2", "--robot", &r, "--domain-id", "7"]);
    let mut plant = Proc::spawn_command(cmd, "jservo-plant ros2");
    wait_until("the loop running on the DDS robot", || {
        status(&r)["state"] == "running"
    });
    let st = status(&r);
    let t = numbers(&st["tip"]);
    let to = [t[0] + 0.05, t[1], t[2] - 0.05].map(|v| format!("{v:.5}"));
    let goto = |to: &[String; 3]| goto_wait(&r, to, "0.0001", "60", &plant.stderr());
    goto(&to);
    // The link lost: the robot's process stopped (no joint states). The plant publishes
    // nothing, the daemon finds its plant lost and holds; when the robot is back, both go on
    // with no restart.
    robot.signal(libc::SIGSTOP);
    plant.expect("the robot is lost");
    wait_until("the daemon's plant-lost", || {
        status(&r)["state"] == "plant-lost"
    });
    robot.signal(libc::SIGCONT);
    plant.expect("the robot is back");
    wait_until("the loop running again", || {
        status(&r)["state"] == "running"
    });
    let back = [t[0] + 0.05, t[1] + 0.03, t[2] - 0.05].map(|v| format!("{v:.5}"));
    goto(&back);
    plant.signal(libc::SIGINT);
    assert_eq!(plant.wait(), 0, "{}", plant.stderr());
    let out = plant.stdout();
    assert!(
        out.contains("loop allocations        0 allocs, 0 frees"),
        "{out}"
    );
    assert!(out.contains("robot lost              1 times"), "{out}");
    assert!(out.contains("0 refused, 0 undecodable"), "{out}");
    daemon.signal(libc::SIGINT);
    assert_eq!(daemon.wait(), 0, "{}", daemon.stderr());
    assert!(
        daemon
            .stdout()
            .contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{}",
        daemon.stdout()
    );
    robot.signal(libc::SIGTERM);
    assert_eq!(robot.wait(), 0, "{}", robot.stderr());
    let said: serde_json::Value = serde_json::from_str(robot.stdout().trim()).unwrap();
    assert!(said["received"].as_u64().unwrap() > 1000, "{said}");
    assert_eq!(said["refused"], 0, "{said}");
    // Numbered by the plant: none came after a later one. (Some were lost while the robot's
    // process was stopped: the reliable writer keeps only the newest 10.)
    assert_eq!(said["out_of_order"], 0, "{said}");
    assert!(
        said["last_seq"].as_u64() > said["first_seq"].as_u64(),
        "{said}"
    );
}

#[test]
fn jservo_up_starts_the_daemon_and_a_ros2_plant_for_a_urdf_robot() {
    if !dds::netns_allowed() {
        eprintln!("skipped: network namespaces need root (CI runs as root)");
        return;
    }
    let live = Live::new("ros2-up");
    let urdf = jservo_tests::robot_file("youbot.urdf");
    let urdf = urdf.as_str();
    let up_args = |extra: &[&str]| -> Vec<String> {
        let dir = live.dir.to_str().unwrap();
        let mut a: Vec<&str> = vec!["up", "--plant", "ros2", "--robot", &live.name];
        a.extend(["--run-dir", dir, "--domain-id", "7"]);
        a.extend(extra);
        a.into_iter().map(str::to_owned).collect()
    };
    // What the ROS 2 plant cannot do is refused before anything starts.
    let camera = up_args(&["--tip-source", "camera"]);
    let o = jservo_tests::run(
        "jservo",
        &camera.iter().map(String::as_str).collect::<Vec<_>>(),
        "",
    );
    assert_eq!(jservo_tests::code(&o), 2, "{}", jservo_tests::stderr(&o));
    assert!(
        jservo_tests::stderr(&o).contains("not camera"),
        "{}",
        jservo_tests::stderr(&o)
    );
    // The robot lists the URDF's joints in its own order; its controller takes them in the
    // URDF's.
    let ns = Netns::new("ros2up");
    let urdf_joints =
        "base_x,base_y,base_yaw,arm_joint_1,arm_joint_2,arm_joint_3,arm_joint_4,arm_joint_5";
    let mut cmd = ns.command(dds::cyclone_python());
    cmd.arg(dds::peer_file("robot.py")).args([
        "--names",
        "arm_joint_1,arm_joint_2,arm_joint_3,arm_joint_4,arm_joint_5,base_x,base_y,base_yaw",
        "--command-joints",
        urdf_joints,
        "--q0",
        ROBOT_START,
        "--domain",
        "7",
    ]);
    let mut robot = Proc::spawn_command(cmd, "robot.py");
    let mut up = ns.command(bin("jservo"));
    up.args(up_args(&["--robot-model", urdf, "--tip-link", "tip_link"]));
    let o = up.output().expect("jservo up");
    live.adopt();
    assert_eq!(
        jservo_tests::code(&o),
        0,
        "{}{}\n{}",
        jservo_tests::stdout(&o),
        jservo_tests::stderr(&o),
        live.log("jservo-plant")
    );
    let st = live.status();
    assert_eq!(st["joint_names"].as_array().unwrap().len(), 8, "{st}");
    assert_eq!(st["joint_names"][3], "arm_joint_1", "{st}");
    let t = numbers(&st["tip"]);
    let to = [t[0] + 0.04, t[1] - 0.02, t[2] - 0.03].map(|v| format!("{v:.5}"));
    goto_wait(&live.name, &to, "0.0005", "60", &live.log("jservo-plant"));
    live.assert_no_allocations(&live.down());
    assert!(live.log("jservo-plant").contains("velocity commands"));
    robot.signal(libc::SIGTERM);
    assert_eq!(robot.wait(), 0, "{}", robot.stderr());
    let said: serde_json::Value = serde_json::from_str(robot.stdout().trim()).unwrap();
    assert_eq!(
        (&said["lost"], &said["out_of_order"]),
        (&0.into(), &0.into()),
        "{said}"
    );
}

#[test]
fn across_hosts_a_graph_camera_steers_a_ros2_control_robot_and_a_pulled_cable_recovers() {
    if !dds::netns_allowed() {
        eprintln!("skipped: network namespaces need root (CI runs as root)");
        return;
    }
    // Three hosts on one segment: jservod with its bridge and its plant on `ctl`, the robot
    // (500 Hz) on `arm`, a camera (30 Hz, 30 ms late, 0.5 mm of noise, Unix-stamped) on
    // `cam`. The tip the daemon sees is only the camera's, through the graph.
    let lan = dds::Lan::new("ros2lan", &["ctl", "arm", "cam"]);
    let (ctl, arm, cam) = (lan.host("ctl"), lan.host("arm"), lan.host("cam"));
    let r = jservo_tests::robot("ros2-lan");
    let ns_name = format!("/jservo/{}", r.replace('-', "_"));
    let mut robot = spawn_robot(arm);
    let mut cmd = cam.command(dds::cyclone_python());
    let topic = format!("{ns_name}/tip_measurement");
    let kinematics = bin("jservo-plant");
    cmd.arg(dds::peer_file("camera.py"))
        .args(["--names", MODEL_JOINTS, "--topic", &topic, "--domain", "7"])
        .arg("--kinematics")
        .arg(&kinematics);
    let mut camera = Proc::spawn_command(cmd, "camera.py");
    let mut cmd = ctl.command(bin("jservod"));
    cmd.args(["--robot", &r]);
    let mut daemon = Proc::spawn_command(cmd, "jservod");
    let mut cmd = ctl.command(bin("jservo-plant"));
    cmd.args([
        "ros2",
        "--robot",
        &r,
        "--domain-id",
        "7",
        "--tip-source",
        "external",
        "--interface",
        "eth0",
    ]);
    let mut plant = Proc::spawn_command(cmd, "jservo-plant ros2");
    wait_until("the loop running", || status(&r)["state"] == "running");
    let mut cmd = ctl.command(bin("jservo"));
    cmd.args(["ros2", "--robot", &r, "--domain-id", "7"])
        .args(["--interface", "10.77.0.1"]);
    let mut b = Proc::spawn_command(cmd, "jservo ros2");
    wait_until("the camera's frames in use", || {
        status(&r)["frames_used"].as_u64().is_some_and(|n| n > 30)
    });
    // 20 cm away.
    let t = numbers(&status(&r)["tip"]);
    let to = [t[0] + 0.1, t[1] + 0.1, t[2] - 0.15];
    let words = to.map(|v| format!("{v:.5}"));
    let logs = format!("{}\n{}", plant.stderr(), b.stderr());
    goto_wait(&r, &words, "0.001", "80", &logs);
    // The true tip (the model at the robot's joints) is where the camera says, within its
    // noise.
    let st = status(&r);
    let q = nalgebra::SVector::<f64, 8>::from_column_slice(&numbers(&st["q"]));
    let truth = jservo_model::ModelKind::DEFAULT.build().forward(&q);
    let error = (truth - nalgebra::Vector3::from(to)).norm();
    assert!(
        error < 2e-3,
        "the true tip {truth} is {error} m from {to:?}: {st}"
    );
    // Both DDS programs on `ctl` were told to use its cable (eth0, by name and by address):
    // discovery's multicast group is joined there and not on the loopback.
    const SPDP_GROUP: &str = "239.255.0.1";
    assert!(ctl.multicast_groups("eth0").iter().any(|g| g == SPDP_GROUP));
    assert!(
        !ctl.multicast_groups("lo").iter().any(|g| g == SPDP_GROUP),
        "{:?}",
        ctl.multicast_groups("lo")
    );
    // The robot's cable pulled: its plant publishes nothing, the daemon holds with its plant
    // lost; plugged back in, everything goes on.
    lan.cable("arm", false);
    plant.expect("the robot is lost");
    wait_until("the daemon's plant-lost", || {
        status(&r)["state"] == "plant-lost"
    });
    lan.cable("arm", true);
    plant.expect("the robot is back");
    wait_until("the loop running again", || {
        status(&r)["state"] == "running"
    });
    for p in [&mut b, &mut plant, &mut daemon] {
        p.signal(libc::SIGINT);
        assert_eq!(p.wait(), 0, "{}", p.stderr());
    }
    assert!(b.stdout().contains("tip_measurements"), "{}", b.stdout());
    // The bridge republished the daemon's joints on /joint_states beside the robot's: the
    // plant refused every one of them (their frame_id says whose they are).
    let foreign: u64 = plant
        .stdout()
        .lines()
        .find(|l| l.contains("from another publisher"))
        .and_then(|l| l.split(", ").nth(3))
        .and_then(|w| w.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{}", plant.stdout()));
    assert!(foreign > 0, "{}", plant.stdout());
    assert!(
        plant
            .stdout()
            .contains("loop allocations        0 allocs, 0 frees"),
        "{}",
        plant.stdout()
    );
    assert!(
        daemon
            .stdout()
            .contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{}",
        daemon.stdout()
    );
    for p in [&mut robot, &mut camera] {
        p.signal(libc::SIGTERM);
        assert_eq!(p.wait(), 0, "{}", p.stderr());
    }
    assert!(camera.stdout().contains("published"), "{}", camera.stdout());
}
