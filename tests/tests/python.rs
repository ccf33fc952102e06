//! The Python package (`client/python`): built with maturin into a venv of the build
//! directory (`client/python/venv.sh`), then its pytest suite and its example scripts run
//! against the real core, simulator, daemon and plant.

use std::path::{Path, PathBuf};
use std::process::Command;

use clap::Parser;
use jservo_core::estimator::{Estimator, EstimatorKind, EstimatorSetup, Outcome, Sample};
use jservo_core::task::TaskKind;
use jservo_flags::ControlArgs;
use jservo_model::Kinematics;
use jservo_tests::Live;
use nalgebra::{SMatrix, SVector};
use serde_json::json;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The venv with the package built into it (once per run of this binary).
fn venv() -> PathBuf {
    static VENV: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    VENV.get_or_init(|| jservo_tests::install("client/python/venv.sh", &[]))
        .clone()
}

/// The directory of the binaries this test binary runs.
fn bin_dir() -> PathBuf {
    jservo_tests::bin("jservo")
        .parent()
        .expect("a directory")
        .to_path_buf()
}

/// The daemon's control flags at their defaults, as the Python `Estimator` parses them.
#[derive(Parser)]
#[command(no_binary_name = true)]
struct Flags {
    #[command(flatten)]
    control: ControlArgs,
}

/// Aligned samples of a 7-joint arm moving through a fixed linear map with a bend, and what
/// `jservo_core`'s estimators make of them, as the bits of each final Ĵ.
fn write_reference(path: &Path) {
    const N: usize = 7;
    let flags = Flags::try_parse_from(Vec::<String>::new()).expect("the defaults parse");
    assert_eq!(flags.control.task, TaskKind::Position);
    let nominal: std::sync::Arc<dyn Kinematics<N>> = std::sync::Arc::new(
        jservo_model::chain::ChainModel::<N>::new(
            jservo_urdf::chain_from_file(
                &root().join("plant/robots/panda.urdf"),
                None,
                "panda_link8",
            )
            .expect("the Panda"),
            "panda",
        )
        .expect("7 joints"),
    );
    let setup = EstimatorSetup {
        anchored: flags.control.anchored(),
        kalman: flags.control.kalman().expect("the defaults are valid"),
        broyden_gain: 1.0,
        nominal,
        ts: 0.001,
        task: flags.control.pose().expect("the defaults are valid"),
    };
    let j0 = SMatrix::<f64, 3, N>::from_fn(|r, c| 0.1 * (r as f64 + 1.0) - 0.05 * c as f64);
    // A deterministic path, a map that bends along it, and a little "noise" from a fixed
    // sequence: every number is exactly reproducible.
    let (mut xs, mut qs, mut ts) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..1500 {
        let t = k as f64 / 30.0;
        let q = SVector::<f64, N>::from_fn(|i, _| 0.3 * (t * (0.5 + 0.1 * i as f64)).sin());
        let x = SVector::<f64, 3>::from_fn(|r, _| {
            let lin: f64 = (0..N).map(|i| j0[(r, i)] * 1.5 * q[i]).sum();
            lin + 0.05 * (q[r] * q[r + 1]) + 1e-4 * ((k * 7 + r * 13) % 17) as f64 / 17.0
        });
        xs.push(x.as_slice().to_vec());
        qs.push(q.as_slice().to_vec());
        ts.push(t);
    }
    let mut cases = Vec::new();
    for kind in [
        EstimatorKind::Stkf,
        EstimatorKind::Kf,
        EstimatorKind::StkfPaper,
        EstimatorKind::Broyden,
    ] {
        let mut est = Estimator::<N, 3>::new(kind, &setup, j0);
        let mut updates = 0;
        for k in 0..ts.len() {
            let s = Sample {
                tip: SVector::from_column_slice(&xs[k]),
                q: SVector::from_column_slice(&qs[k]),
                time: ts[k],
            };
            updates += usize::from(est.update(&s) == Outcome::Updated);
        }
        assert!(updates > 100, "{kind}: {updates} updates");
        let bits: Vec<String> = (est.jacobian().transpose().as_slice().iter())
            .map(|v| format!("{:016x}", v.to_bits()))
            .collect();
        cases.push(json!({"kind": kind.as_str(), "jacobian_bits": bits, "updates": updates}));
    }
    let j0_rows: Vec<Vec<f64>> = (0..3)
        .map(|r| j0.row(r).iter().copied().collect())
        .collect();
    let doc = json!({"joints": N, "j0": j0_rows, "x": xs, "q": qs, "t": ts, "estimators": cases});
    std::fs::write(path, doc.to_string()).expect("write the reference");
}

/// `python ARGS...` in the venv, with the binaries' directory and `env`; its output, failing
/// the test with it unless it exits 0.
fn python(args: &[&str], env: &[(&str, &Path)]) -> String {
    let mut cmd = Command::new(venv().join("bin/python"));
    cmd.args(args)
        .current_dir(root().join("client/python"))
        .env("JSERVO_BIN_DIR", bin_dir())
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .env("MPLBACKEND", "Agg");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("run the venv's python");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "python {args:?} failed:\n{text}");
    text
}

/// `png` is a figure: a PNG of some size (an empty plot is under 10 kB).
fn assert_figure(png: &Path) {
    let bytes = std::fs::read(png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
    assert!(
        bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
        "{}: {} bytes",
        png.display(),
        bytes.len()
    );
}

#[test]
fn the_pytest_suite_passes_against_the_real_core_and_daemon() {
    let dir = jservo_tests::scratch("py-suite");
    let reference = dir.join("reference.json");
    write_reference(&reference);
    let out = python(
        &[
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "-rs",
            "tests",
        ],
        &[("JSERVO_REFERENCE", &reference)],
    );
    // Every test ran: none skipped, none deselected.
    let last = out
        .lines()
        .rev()
        .find(|l| l.contains("passed"))
        .unwrap_or("");
    assert!(
        last.contains(" passed") && !last.contains("skipped") && !last.contains("failed"),
        "{out}"
    );
    let passed: usize = last
        .split_whitespace()
        .find_map(|w| w.parse().ok())
        .unwrap_or(0);
    assert!(passed >= 25, "only {passed} Python tests ran:\n{out}");
}

#[test]
fn the_estimator_comparison_example_plots_three_estimators() {
    let dir = jservo_tests::scratch("py-compare");
    let png = dir.join("compare.png");
    let png_s = png.to_str().expect("UTF-8");
    let out = python(
        &[
            "examples/compare_estimators.py",
            "--seeds",
            "3",
            "--duration",
            "4",
            "--out",
            png_s,
        ],
        &[],
    );
    for kind in ["stkf", "kf", "broyden"] {
        assert!(
            out.contains(&format!("{kind:8} final error median")),
            "{out}"
        );
    }
    assert_figure(&png);
}

#[test]
fn the_jacobian_example_plots_a_recorded_run_against_the_truth() {
    let dir = jservo_tests::scratch("py-jacobian");
    let png = dir.join("jacobian.png");
    let out = python(
        &[
            "examples/learned_jacobian.py",
            "--simulate",
            "--out",
            png.to_str().expect("UTF-8"),
        ],
        &[],
    );
    // The estimate starts from the nominal model and learns the turned sensor's Jacobian.
    let line = out
        .lines()
        .find(|l| l.starts_with("‖Ĵ − J‖_F: start"))
        .unwrap_or_else(|| panic!("{out}"));
    let figures: Vec<f64> = line
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter_map(|w| w.parse().ok())
        .collect();
    assert_eq!(figures.len(), 3, "{line}");
    assert!(
        figures[1] < 0.5 * figures[0],
        "Ĵ did not approach J: {line}"
    );
    assert_figure(&png);
}

#[test]
fn the_figure_eight_example_drives_a_live_robot() {
    let live = Live::started("py-eight", &[]);
    let out = python(
        &[
            "examples/figure_eight.py",
            "--robot",
            &live.name,
            "--period",
            "4",
            "--size",
            "0.05",
        ],
        &[],
    );
    assert!(out.contains("streamed 401 setpoints"), "{out}");
    assert_eq!(out.matches("arrived: error").count(), 2, "{out}");
    live.down();
}

/// What the README tells a user: `pip install ./client/python` into a fresh venv (pip fetches
/// maturin itself and builds the wheel, in release), then the package works from anywhere.
#[test]
fn pip_installs_the_package_directory_into_a_fresh_venv() {
    let dir = jservo_tests::scratch("py-pip");
    let venv = dir.join("venv");
    let status = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&venv)
        .status()
        .expect("python3 -m venv");
    assert!(status.success(), "python3 -m venv failed");
    // Its own build directory (the test binary's build may still hold the workspace's), one
    // compiler at a time at the lowest priority: the release build takes minutes of CPU, and
    // the other tests' processes must keep theirs. With both cores (niced all the same) the
    // 500 Hz ROS 2 test robot stalled once more than its test allows, in CI.
    let target = root().join("target/python/pip");
    let out = Command::new("nice")
        .args(["-n", "19"])
        .arg(venv.join("bin/pip"))
        .args(["install", "--quiet", "--disable-pip-version-check"])
        .arg(root().join("client/python"))
        .env("CARGO_TARGET_DIR", &target)
        .env("CARGO_BUILD_JOBS", "1")
        .output()
        .expect("run pip");
    assert!(
        out.status.success(),
        "pip install ./client/python failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let check = "import jservo, numpy as np; \
                 r = jservo.sim(duration=0.5, estimator='kf'); \
                 e = jservo.Estimator('stkf', joints=6); \
                 e.update(np.full(6, 1e-3), np.array([1e-3, 0, 0]), 1e-3); \
                 print(jservo.__file__, r['summary']['steps'], e.jacobian.shape)";
    let out = Command::new(venv.join("bin/python"))
        .args(["-c", check])
        .current_dir(&dir)
        .output()
        .expect("run the venv's python");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Imported from the venv's site-packages, not from the source tree.
    assert!(
        text.contains("site-packages/jservo/__init__.py 1500 (3, 6)"),
        "{text}"
    );
}
