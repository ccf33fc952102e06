//! Config files: every key, alone and with flags, the template, and the errors that name the key.

use std::ffi::OsString;

use super::*;
use crate::args::{JservodArgs, PlantFrankaArgs, PlantSimArgs, TrackArg};

fn words(w: &[&str]) -> Vec<OsString> {
    w.iter().map(OsString::from).collect()
}

fn parse<A: Args + FromArgMatches>(w: &[&str]) -> A {
    let m = command_of::<A>("t")
        .try_get_matches_from(std::iter::once("t").chain(w.iter().copied()))
        .unwrap_or_else(|e| panic!("{w:?}: {e}"));
    A::from_arg_matches(&m).unwrap()
}

fn file(tag: &str, text: &str) -> std::path::PathBuf {
    let p = std::env::temp_dir().join(format!("jservo-flags-{tag}-{}.toml", std::process::id()));
    std::fs::write(&p, text).unwrap();
    p
}

/// Every flag of `jservo up` set away from its default, by name: the test fails when a flag is
/// added without being listed here (and so without being checked to pass through `to_flags`).
const EVERY_FLAG: &[&str] = &[
    "--robot=r2",
    "--robot-model=/nonexistent/arm.urdf",
    "--tip-link=tool0",
    "--base-link=base_link",
    "--no-rt",
    "--estimator=kf",
    "--kp=1,2,3",
    "--feedforward",
    "--nominal-model=youbot",
    "--max-rate=2.5",
    "--settle-s=1.5",
    "--filter-r=2e-6",
    "--filter-p0=0.5",
    "--filter-bound=3",
    "--sensor-noise-m=5e-4",
    "--stamp-latency-ms=20",
    "--outlier-gate=30",
    "--posture-gain=0.5",
    "--excite-s=0.5",
    "--rate=500",
    "--priority=70",
    "--cpu=1",
    "--goto=1,-0.75,0.25",
    "--lost-after=7",
    "--limit-gain=0.3",
    "--speed-damping=0.6",
    "--singularity-band=0.05,0.02",
    "--singularity-source=estimate",
    "--stream-timeout-ms=250",
    "--sensor-timeout-ms=2500",
    "--spin-us=20",
    "--hgrm-dir=/tmp/h",
    "--summary-json=/tmp/s.json",
    "--record=/tmp/r.mcap",
    "--foxglove=127.0.0.1:8765",
    "--duration=12.5",
    "--progress",
    "--plant-model=youbot",
    "--noise-m=1e-4",
    "--noise-rad=1e-3",
    "--sensor-yaw-deg=-30",
    "--sensor-offset=0.1,-0.2,0",
    "--delay-steps=2",
    "--sensor-rate=100",
    "--sensor-latency-ms=20",
    "--sensor-jitter-ms=2",
    "--sensor-stamps-late-ms=3",
    "--outlier-prob=0.01",
    "--dropout-prob=0.02",
    "--actuator-tau-ms=20",
    "--encoder-noise-rad=1e-5",
    "--ideal-drives",
    "--seed=9",
    "--task=pose",
    "--pose-weight=0.2",
    "--start=0,-1.5,0.25",
    "--watchdog-ms=50",
    "--plant-priority=60",
    "--plant-cpu=0",
    "--run-dir=/tmp/run",
    "--plant=franka",
    "--robot-ip=172.16.0.2:1337",
    "--flange-offset-m=0.107",
    "--tip-source=camera",
    "--state-spin-us=100",
    "--domain-id=7",
    "--ros-distro=humble",
    "--interface=lo",
    "--joint-states=/arm/joint_states",
    "--command-topic=/arm/commands",
    "--command-joints=a,b",
    "--joint-timeout-ms=250",
    "--group=operators",
    "--group-may-command",
    "--config=/tmp/c.toml",
];

#[test]
fn every_flag_passes_through_to_flags_unchanged() {
    let up: UpArgs = parse(EVERY_FLAG);
    // `--track` is the alternative to `--goto`: checked below.
    let named: Vec<&str> = EVERY_FLAG
        .iter()
        .map(|w| w.trim_start_matches("--").split('=').next().unwrap())
        .chain(["track"])
        .collect();
    for key in keys(&command_of::<UpArgs>("up")) {
        assert!(
            named.contains(&key.as_str()),
            "--{key} is not in EVERY_FLAG"
        );
    }
    // What `jservo up` hands each child parses back to the same settings.
    let d = up.jservod();
    let back: JservodArgs = parse(&d.to_flags().iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(back.daemon, d.daemon);
    assert_eq!(back.shared.robot, "r2");
    assert_eq!(back.shared.description, d.shared.description);
    assert!(back.shared.no_rt);
    assert_eq!(back.shared.config, None, "the file is read by the caller");
    let p = up.plant_sim();
    let back: PlantSimArgs = parse(&p.to_flags().iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!((&back.plant, &back.process), (&p.plant, &p.process));
    let f = up.plant_franka();
    let back: PlantFrankaArgs = parse(&f.to_flags().iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(
        (&back.link, &back.camera, &back.process),
        (&f.link, &f.camera, &f.process)
    );
    assert_eq!(back.link.robot_ip.as_deref(), Some("172.16.0.2:1337"));
    // The camera is the FR3's and the simulator's tip source; the ROS 2 plant refuses it.
    assert!(up.plant_ros2().unwrap_err().contains("not camera"));
    let mut r = up.clone();
    r.franka.tip_source = crate::args::TipSource::External;
    let r = r.plant_ros2().unwrap();
    let back: PlantRos2Args = parse(&r.to_flags().iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!((&back.link, back.tip_source), (&r.link, r.tip_source));
    assert_eq!(back.link.dds.domain_id, Some(7));
    // Negative values travel as `--name=value`, never as a separate word.
    assert!(p
        .plant
        .to_flags()
        .contains(&"--sensor-yaw-deg=-30".to_owned()));
    // --track instead of --goto.
    let t: JservodArgs = parse(&["--track", "paper"]);
    let back: JservodArgs = parse(&t.to_flags().iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(back.daemon.track, Some(TrackArg::Paper));
}

#[test]
fn defaults_come_from_the_declarations() {
    let d: DaemonArgs = defaults_of();
    assert_eq!(d.rate, jservo_core::defaults::RATE_HZ);
    assert_eq!(d.control.estimator, jservo_core::defaults::ESTIMATOR);
    assert_eq!(d.lost_after, jservo_core::defaults::LOST_AFTER);
    assert_eq!(d.control.kp_or_paper(false), [0.7; 3]);
    assert_eq!(d.control.kp_or_paper(true), [1.75; 3]);
    let p: PlantProcessArgs = defaults_of();
    assert_eq!(p.plant_priority, jservo_core::defaults::PLANT_PRIORITY);
    let k = d.control.kalman().unwrap();
    assert_eq!(k, jservo_core::estimator::KalmanConfig::default());
    let plant: crate::PlantArgs = defaults_of();
    assert_eq!(plant.options(), jservo_model::PlantOptions::default());
}

#[test]
fn the_file_sets_flags_and_the_command_line_wins() {
    let f = file(
        "merge",
        "rate = 500\nkp = [1, 2, 3]\nfeedforward = true\ngoto = \"1,0.75,0.25\"\n\
         noise-m = 1e-4   # a plant key: jservod leaves it\nno-rt = true\n",
    );
    let a: JservodArgs = parse_with_file("jservod", &words(&["--rate", "200"]), &f).unwrap();
    assert_eq!(a.daemon.rate, 200, "the flag wins");
    assert_eq!(a.daemon.control.kp, Some([1.0, 2.0, 3.0]));
    assert!(a.daemon.control.feedforward && a.shared.no_rt);
    // Feed-forward is on by default, so a file must be able to turn it off either way.
    for text in ["feedforward = false\n", "feedforward = \"off\"\n"] {
        let off = file("ff-off", text);
        let a: JservodArgs = parse_with_file("jservod", &[], &off).unwrap();
        assert!(!a.daemon.control.feedforward, "{text}");
    }
    assert_eq!(a.daemon.goto, Some([1.0, 0.75, 0.25]));
    // A flag that conflicts with a file key replaces it.
    let a: JservodArgs = parse_with_file("jservod", &words(&["--track", "paper"]), &f).unwrap();
    assert_eq!(
        (a.daemon.goto, a.daemon.track),
        (None, Some(TrackArg::Paper))
    );
    // The plant takes its key from the same file and leaves the daemon's.
    let p: PlantSimArgs = parse_with_file("sim", &[], &f).unwrap();
    assert_eq!(p.plant.sensor.noise_m, 1e-4);
    assert!(p.shared.no_rt);
    let _ = std::fs::remove_file(f);
}

#[test]
fn unknown_keys_and_bad_values_name_the_key_and_the_file() {
    for (tag, text, want) in [
        ("typo", "nosie-m = 1e-4\n", "unknown key `nosie-m`"),
        ("neg", "noise-m = -1\n", "key `noise-m`"),
        ("nan", "rate = 5\n", "key `rate`"),
        (
            "switch",
            "no-rt = 1\n",
            "key `no-rt`: must be true or false",
        ),
        ("bool", "rate = true\n", "key `rate`: must be a value"),
        (
            "table",
            "[rate]\nx = 1\n",
            "key `rate`: must be a value, not a table",
        ),
        ("syntax", "rate = = 3\n", "config file"),
    ] {
        let f = file(tag, text);
        let e = parse_with_file::<PlantSimArgs>("sim", &[], &f)
            .and_then(|_| parse_with_file::<JservodArgs>("jservod", &[], &f))
            .expect_err(tag)
            .to_string();
        assert!(e.contains(want), "{tag}: {e}");
        assert!(
            e.contains(&f.display().to_string()),
            "{tag}: names the file: {e}"
        );
        let _ = std::fs::remove_file(f);
    }
    let e = parse_with_file::<JservodArgs>("jservod", &[], Path::new("/nonexistent.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cannot read /nonexistent.toml (a config file)"),
        "{e}"
    );
    let e = parse_with_file::<JservodArgs>("jservod", &[], Path::new("/dev/zero"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a regular file"), "{e}");
}

/// A `--key=value` word of [`EVERY_FLAG`] as a TOML line.
fn toml_line(word: &str) -> (String, String) {
    let w = word.trim_start_matches("--");
    match w.split_once('=') {
        Some((k, v)) => (k.to_owned(), format!("{k} = {v:?}\n")),
        None => (w.to_owned(), format!("{w} = true\n")),
    }
}

/// Every key `jservo config --default` lists works in a file: all of them in one file, and
/// each alone in a file with the others on the command line, give what the flags give. (Keys
/// used to be checked one at a time against the whole command, so `robot-model`, `tip-link`,
/// `base-link` and `group-may-command`, which require each other, were refused.)
#[test]
fn every_key_works_in_a_file_alone_and_with_flags() {
    let every: Vec<&str> = EVERY_FLAG
        .iter()
        .copied()
        .filter(|w| !w.starts_with("--config="))
        .collect();
    let want: UpArgs = parse(&every);
    let template = template();
    let all: String = every.iter().map(|w| toml_line(w).1).collect();
    let f = file("every-key", &all);
    let up: UpArgs = parse_with_file("up", &[], &f).unwrap_or_else(|e| panic!("{e}\n{all}"));
    assert_eq!(up, want);
    for (i, w) in every.iter().enumerate() {
        let (key, line) = toml_line(w);
        assert!(template.contains(&format!("\n#{key} = ")), "{key}");
        let f = file("one-key", &line);
        let rest: Vec<OsString> = every
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, w)| OsString::from(w))
            .collect();
        let up: UpArgs = parse_with_file("up", &rest, &f).unwrap_or_else(|e| panic!("{key}: {e}"));
        assert_eq!(up, want, "{key}");
    }
    let _ = std::fs::remove_file(f);
}

#[test]
fn the_template_lists_every_key_and_uncommented_gives_the_defaults() {
    let t = template();
    for key in all_keys() {
        if key == "config" {
            continue;
        }
        assert!(t.contains(&format!("\n#{key} = ")), "template lacks {key}");
    }
    assert!(
        toml::from_str::<toml::Table>(&t).unwrap().is_empty(),
        "all commented out"
    );
    // Uncomment every key that has a default: the file parses and changes nothing.
    let mut on = String::new();
    let mut no_default = false;
    for line in t.lines() {
        if line == "# (no default)" {
            no_default = true;
        } else if let Some(setting) = line
            .strip_prefix('#')
            .filter(|l| !l.starts_with([' ', '-']))
        {
            if !no_default && !setting.is_empty() {
                on.push_str(setting);
                on.push('\n');
            }
            no_default = false;
        }
    }
    let f = file("template", &on);
    let up: UpArgs = parse_with_file("up", &[], &f).unwrap_or_else(|e| panic!("{e}\n{on}"));
    let mut want: UpArgs = defaults_of();
    want.shared.config = None;
    assert_eq!(up, want, "{on}");
    let _ = std::fs::remove_file(f);
}

#[test]
fn the_ros2_plant_and_bridge_keys_are_known_and_pass_through() {
    let every = [
        "--domain-id=7",
        "--ros-distro=humble",
        "--interface=lo,10.7.0.1",
        "--joint-states=/arm/joint_states",
        "--command-topic=/arm/commands",
        "--command-joints=a,b",
        "--joint-timeout-ms=250",
        "--tip-source=external",
    ];
    let plant: PlantRos2Args = parse(&every);
    assert_eq!(plant.tip_source, crate::args::Ros2TipSource::External);
    let back: PlantRos2Args = parse(
        &plant
            .to_flags()
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert_eq!(back, plant);
    // (The round trip above covers the link's flags: `back == plant` compares them.)
    assert_eq!(plant.link.dds.distro(), Ok(crate::args::RosDistro::Humble));
    assert_eq!(plant.link.dds.interface, ["lo", "10.7.0.1"]);
    // The bridge's keys in a file, with the command line winning.
    let f = file(
        "bridge",
        "domain-id = 9\nros-distro = \"jazzy\"\naccept-commands = true\nrate = 50\n",
    );
    let b: Ros2BridgeArgs = parse_with_file("bridge", &words(&["--rate=20"]), &f).unwrap();
    assert_eq!(
        (b.dds.domain_id, b.accept_commands, b.rate),
        (Some(9), true, 20.0)
    );
    // A bridge key in the daemon's file is the other process's, not an error; a typo is one.
    let d: JservodArgs = parse_with_file("d", &[], &f).unwrap();
    assert_eq!(d.shared.robot, "youbot");
    let typo = file("bridge-typo", "accept-comands = true\n");
    let e = parse_with_file::<Ros2BridgeArgs>("bridge", &[], &typo).unwrap_err();
    assert!(
        e.to_string().contains("unknown key `accept-comands`"),
        "{e}"
    );
    for f in [f, typo] {
        let _ = std::fs::remove_file(f);
    }
}
