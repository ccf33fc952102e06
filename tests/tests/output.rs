//! Output discipline: a command whose reader goes away (`jservo sim | head -c 10`) ends quietly
//! with exit 0, never a panic; `jservo config --default` prints a file the programs accept.

use std::io::{Read, Write};
use std::process::{Command, Stdio};

use jservo_tests::{bin, code, run, scratch, stderr, stdout};

/// Runs `name args`, reads `keep` bytes of its stdout, closes the pipe, and returns the exit
/// code and stderr.
fn closed_early(name: &str, args: &[&str], stdin: &str, keep: usize) -> (i32, String) {
    let mut child = Command::new(bin(name))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut input = child.stdin.take().unwrap();
    let text = stdin.to_owned();
    let feeder = std::thread::spawn(move || {
        let _ = input.write_all(text.as_bytes());
    });
    let mut out = child.stdout.take().unwrap();
    let mut buf = vec![0u8; keep];
    let _ = out.read_exact(&mut buf);
    drop(out);
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let status = child.wait().unwrap();
    let _ = feeder.join();
    (status.code().expect("exited, not killed by a signal"), err)
}

#[test]
fn a_closed_stdout_ends_every_command_quietly_with_exit_0() {
    let many_lines = "{\"q\":[0,0,0,0,0.5,0,0,0]}\n".repeat(20_000);
    for (name, args, input) in [
        ("jservo", &["sim", "--duration", "3"][..], ""),
        ("jservo", &["sim", "--duration", "3", "--json"], ""),
        ("jservo", &["config", "--default"], ""),
        ("jservo", &["--help"], ""),
        ("jservod", &["--help"], ""),
        ("jservo-plant", &["kinematics"], many_lines.as_str()),
    ] {
        for keep in [0, 10] {
            let (code, err) = closed_early(name, args, input, keep);
            assert_eq!(code, 0, "{name} {args:?} (read {keep} bytes): {err}");
            assert!(!err.contains("panicked"), "{name} {args:?}: {err}");
            assert!(err.trim().is_empty(), "{name} {args:?} said: {err}");
        }
    }
}

#[test]
fn config_default_prints_every_key_commented_out() {
    let o = run("jservo", &["config", "--default"], "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let text = stdout(&o);
    let table: toml::Table = text.parse().expect("the template is TOML");
    assert!(table.is_empty(), "every key is commented out");
    for key in [
        "rate",
        "estimator",
        "noise-m",
        "plant-priority",
        "watchdog-ms",
        "run-dir",
    ] {
        assert!(text.contains(&format!("\n#{key} = ")), "lacks {key}");
    }
    // Keys of both processes uncommented as printed: jservod takes its own and leaves the
    // plant's. (That every key uncommented gives the defaults is jservo-flags' unit test.)
    let on: String = text
        .lines()
        .filter_map(|l| l.strip_prefix('#'))
        .filter(|l| {
            ["rate = ", "estimator = ", "noise-m = ", "sensor-offset = "]
                .iter()
                .any(|k| l.starts_with(k))
        })
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(on.lines().count(), 4, "{on}");
    let dir = scratch("template");
    let file = dir.join("all.toml");
    std::fs::write(&file, &on).unwrap();
    let robot = jservo_tests::robot("template");
    let o = run(
        "jservod",
        &[
            "--config",
            file.to_str().unwrap(),
            "--robot",
            &robot,
            "--no-rt",
            "--duration",
            "0.2",
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}\n{on}", stderr(&o));
    assert!(stdout(&o).contains("jservod: stopped"), "{}", stdout(&o));
    let _ = std::fs::remove_dir_all(dir);
}

/// Summaries for people give lengths with the SI prefix that fits (`142 mm`, `31.7 µm`), never
/// `1.420e-1 m`; `--json` keeps plain SI numbers.
#[test]
fn sim_summary_numbers_carry_units_that_fit() {
    let o = run("jservo", &["sim", "--duration", "2"], "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let text = stdout(&o);
    for label in ["final error", "error after 1 s      rms"] {
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with(label))
            .unwrap_or_else(|| panic!("no `{label}` in {text}"));
        let value = line.trim_start()[label.len()..].trim_start();
        let (metres, unit) = jservo_core::human::parse_si(value).unwrap();
        assert_eq!(unit, "m", "{line}");
        let mantissa: f64 = value.split_whitespace().next().unwrap().parse().unwrap();
        assert!(
            (1.0..1000.0).contains(&mantissa.abs()) && !value.contains("e-"),
            "{line}"
        );
        assert!(metres > 0.0 && metres < 2.0, "{line}");
    }
    let o = run("jservo", &["sim", "--duration", "2", "--json"], "");
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert!(v["error_m"].is_f64(), "{v}");
    // One feed-forward default everywhere (on); turned off on a moving target, a hint says
    // what that costs.
    assert_eq!(v["feedforward"], true, "{v}");
    let o = run(
        "jservo",
        &[
            "sim",
            "--scenario",
            "tracking",
            "--duration",
            "1",
            "--feedforward",
            "off",
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stdout(&o).contains("hint: feed-forward is off while the target moves"),
        "{}",
        stdout(&o)
    );
    let o = run(
        "jservo",
        &["sim", "--scenario", "tracking", "--duration", "1"],
        "",
    );
    assert!(!stdout(&o).contains("hint"), "{}", stdout(&o));
}

/// Long jobs say how far they are on stderr (on a terminal, or when asked with
/// `JSERVO_PROGRESS=always`); a pipe gets nothing extra, and stdout's JSON is never touched.
#[test]
fn long_jobs_report_progress_on_stderr_only() {
    let args = ["bench", "step", "--steps", "2000", "--json"];
    let o = jservo_tests::run_env("jservo", &args, "", &[("JSERVO_PROGRESS", "always")]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert!(v["ns_per_step"]["stkf"].is_f64(), "{v}");
    let err = stderr(&o);
    assert!(
        err.lines()
            .any(|l| l.starts_with("jservo bench step: ") && l.contains("% done")),
        "{err}"
    );
    // Not a terminal and not asked: nothing on stderr.
    let o = run("jservo", &args, "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(stderr(&o), "", "progress in a pipe");
    let o = jservo_tests::run_env(
        "jservo",
        &["sim", "--duration", "1", "--json"],
        "",
        &[("JSERVO_PROGRESS", "always")],
    );
    assert!(stderr(&o).contains("jservo sim: "), "{}", stderr(&o));
    assert!(serde_json::from_str::<serde_json::Value>(stdout(&o).trim()).is_ok());
}

/// The one exit-code table: every program's `--help` ends with it, and each code it lists
/// that needs no running robot is produced here by a real command (5, 6, 7, 8 and 130 need one:
/// `operator.rs`, `exit_codes_of_a_running_robot` and, for 7,
/// `a_goal_that_is_not_being_reached_is_reported_and_goto_wait_says_why`).
#[test]
fn every_program_keeps_the_one_exit_code_table() {
    for program in ["jservod", "jservo-plant", "jservo"] {
        let o = run(program, &["--help"], "");
        assert_eq!(code(&o), 0, "{program}: {}", stderr(&o));
        let text = stdout(&o).split_whitespace().collect::<Vec<_>>().join(" ");
        let table = jservo_wire::exit::TABLE
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ");
        assert!(
            text.contains(&table),
            "{program} --help lacks the table:\n{text}"
        );
    }
    let dir = scratch("exitcodes");
    let junk = dir.join("junk.txt");
    std::fs::write(&junk, [0xffu8, 0, 1, 2]).unwrap();
    let junk = junk.to_str().unwrap();
    let (replay, plot) = (["replay", junk], ["plot", junk]);
    // (arguments, environment, program, exit code, what stderr says)
    type Case<'a> = (
        &'a [&'a str],
        Vec<(&'a str, &'a str)>,
        &'a str,
        i32,
        &'a str,
    );
    let cases: Vec<Case> = vec![
        (&["config", "--default"], vec![], "jservo", 0, ""),
        (
            &[
                "sim",
                "--duration",
                "0.1",
                "--out",
                "/nonexistent-dir/run.csv",
            ],
            vec![],
            "jservo",
            1,
            "cannot write /nonexistent-dir/run.csv",
        ),
        (
            &["sim", "--rate", "nan"],
            vec![],
            "jservo",
            2,
            "not a finite number",
        ),
        (&replay, vec![], "jservo", 2, "is not an MCAP file"),
        (&plot, vec![], "jservo", 2, "neither a CSV nor an MCAP"),
        (
            &["plot", "/dev/zero"],
            vec![],
            "jservo",
            2,
            "not a regular file",
        ),
        (
            &["sim", "--robot-model", "/dev/zero", "--tip-link", "t"],
            vec![],
            "jservo",
            2,
            "not a regular file",
        ),
        (
            &["status"],
            vec![("JSERVO_DOMAIN", "Not/A/Name")],
            "jservo",
            2,
            "JSERVO_DOMAIN",
        ),
        (
            &["status"],
            vec![("JSERVO_OWNER", "no-such-user-here")],
            "jservo",
            2,
            "no such user",
        ),
        (
            &["--goto", "1,0.75,0.25"],
            vec![("JSERVO_DOMAIN", "Not/A/Name")],
            "jservod",
            2,
            "JSERVO_DOMAIN",
        ),
        (
            &["sim"],
            vec![("JSERVO_DOMAIN", "Not/A/Name")],
            "jservo-plant",
            2,
            "JSERVO_DOMAIN",
        ),
        (
            &["--config", "/dev/zero"],
            vec![],
            "jservod",
            2,
            "not a regular file",
        ),
        (
            &["status", "--robot", "nobody-runs-this-one"],
            vec![],
            "jservo",
            3,
            "",
        ),
        (
            &["sim", "--estimator", "model", "--sensor-yaw-deg", "120"],
            vec![],
            "jservo",
            4,
            "",
        ),
    ];
    for (args, env, program, want, says) in cases {
        let o = jservo_tests::run_env(program, args, "", &env);
        assert_eq!(code(&o), want, "{program} {args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(says),
            "{program} {args:?}: {}",
            stderr(&o)
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}
