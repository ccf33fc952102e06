//! `jservo sim --out` then `jservo plot`: a CSV of every step and the paper-like figures.

use std::path::Path;

use jservo_tests::{code, run, scratch, stderr, stdout};

/// `jservo sim ARGS --out CSV`, which must succeed.
fn sim_to(csv: &Path, args: &[&str]) {
    let out = ["--out", csv.to_str().unwrap()];
    let o = run("jservo", &[&["sim"][..], args, &out].concat(), "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
}

/// `jservo plot CSV --out FIGS`, which must succeed; its listing of the figures.
fn plot(csv: &Path, figs: &Path) -> String {
    let o = run(
        "jservo",
        &[
            "plot",
            csv.to_str().unwrap(),
            "--out",
            figs.to_str().unwrap(),
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    stdout(&o)
}

#[test]
fn sim_csv_then_plot_writes_every_figure() {
    let dir = scratch("plot");
    let csv = dir.join("run.csv");
    sim_to(&csv, &["--scenario", "tracking", "--duration", "2"]);
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    // Every column says its unit (docs/data-files.md lists them).
    for col in [
        "t_s",
        "target_x_m",
        "tip_x_m",
        "error_x_m",
        "q_base_x_m",
        "q_arm_1_rad",
        "rate_cmd_base_x_m_per_s",
        "rate_cmd_arm_1_rad_per_s",
        "jhat_z_arm_5_m_per_rad",
        "j_x_base_x_m_per_m",
        "innovation_x_m",
        "lambda",
        "trace_p",
    ] {
        assert!(header.contains(&col), "CSV lacks column {col}");
    }
    // One row per step: the 1 s start-up excitation (negative times), then the 2 s asked for.
    assert_eq!(lines.count(), 3000, "one row per step");

    let figs = dir.join("figs");
    let listed = plot(&csv, &figs);
    for name in [
        "tip.png",
        "error.png",
        "joints.png",
        "rates.png",
        "jacobian.png",
        "jacobian_error.png",
        "innovation.png",
        "filter.png",
    ] {
        let path = figs.join(name);
        let bytes = std::fs::read(&path).unwrap_or_else(|_| panic!("{name} not written"));
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name} is not a PNG");
        assert!(bytes.len() > 10_000, "{name} is suspiciously small");
        assert!(listed.contains(name));
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// The `model` estimator keeps no covariance and predicts nothing: its filter figure says so (in
/// the picture and on stdout) instead of being an empty frame.
#[test]
fn a_figure_with_nothing_to_show_says_why() {
    let dir = scratch("plot-model");
    let csv = dir.join("run.csv");
    sim_to(&csv, &["--estimator", "model", "--duration", "1"]);
    let figs = dir.join("figs");
    let listed = plot(&csv, &figs);
    let after_filter = listed.split("filter.png").nth(1).unwrap_or_default();
    assert!(
        after_filter.contains("nothing to show in `trace P (log)`: tr P is zero throughout"),
        "{listed}"
    );
    assert!(
        listed.contains("J-hat equals J throughout"),
        "the model's Ĵ is the truth: {listed}"
    );
    // A file from before the columns carried units is refused with what to do (an input
    // that cannot be used: a usage error, as in the exit-code table).
    std::fs::write(&csv, "t,x\n0,1\n1,2\n").unwrap();
    let o = run("jservo", &["plot", csv.to_str().unwrap()], "");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("re-run `jservo sim --out`"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_dir_all(dir);
}
