//! `jservo sim --out` then `jservo plot`: a CSV of every step and the paper-like figures.

use jservo_tests::{code, run, scratch, stderr, stdout};

#[test]
fn sim_csv_then_plot_writes_every_figure() {
    let dir = scratch("plot");
    let csv = dir.join("run.csv");
    let o = run(
        "jservo",
        &[
            "sim",
            "--scenario",
            "tracking",
            "--duration",
            "2",
            "--out",
            csv.to_str().unwrap(),
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    for col in [
        "t", "xd", "x", "ex", "q_arm_1", "w_base_x", "jhat_z7", "j_x0", "vx", "lambda", "trace_p",
    ] {
        assert!(header.contains(&col), "CSV lacks column {col}");
    }
    // One row per step: the 1 s start-up excitation (negative times), then the 2 s asked for.
    assert_eq!(lines.count(), 3000, "one row per step");

    let figs = dir.join("figs");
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
    let listed = stdout(&o);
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
