//! The benchmarks and the demo run end to end on a fresh build (behaviour only: what they report
//! is not judged here, these VMs are too noisy for timing assertions).

use jservo_tests::{code, robot, run, scratch, stderr, stdout};

#[test]
fn bench_latency_reports_every_series_and_ratio() {
    let dir = scratch("benchlat");
    let o = run(
        "jservo",
        &[
            "bench",
            "latency",
            "--duration",
            "0.5",
            "--placement",
            "split",
            "--json",
            "--out",
            dir.to_str().unwrap(),
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    let p = &v["placements"][0];
    assert_eq!(p["placement"], "split");
    for path in [
        "/timer/wake/p50_us",
        "/ipc/round_trip/p99_us",
        "/product/wake/p50_us",
        "/product/compute/p99_us",
        "/product/round_trip/p50_us",
        "/product/period/count",
        "/product_spin/wake/p50_us",
        "/product_record/wake/p99_us",
        "/product_record/compute/p99_us",
        "/product_record/recording/steps",
        "/ratios/record_compute_p99_over_plain",
        "/goals/recording_drops_nothing",
        "/ratios/wake_p50_product_over_timer",
        "/ratios/round_trip_p50_product_over_ipc",
        "/goals/spin_wake_p50_under_5us",
    ] {
        assert!(p.pointer(path).is_some(), "no {path} in {p}");
    }
    // How many steps fit in 0.5 s is the VM's business; that the product ran is ours.
    assert!(p.pointer("/product/steps").unwrap().as_u64().unwrap() > 0);
    for f in [
        "timer-split.hgrm",
        "ipc-split.hgrm",
        "product-split/wake.hgrm",
        "product-split-record.mcap",
        "latency-split.png",
    ] {
        assert!(dir.join(f).exists(), "{f} not written");
    }
    assert_eq!(p.pointer("/product/joints"), Some(&serde_json::json!(8)));
    // Another arm: the product runs the UR5e's daemon and plant at its 6 joints.
    let ur5e = jservo_tests::robot_file("ur5e.urdf");
    let o = run(
        "jservo",
        &[
            "bench",
            "latency",
            "--duration",
            "0.3",
            "--placement",
            "same-core",
            "--robot-model",
            &ur5e,
            "--tip-link",
            "tool0",
            "--json",
            "--out",
            dir.join("ur5e").to_str().unwrap(),
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    let p = &v["placements"][0];
    assert_eq!(
        p.pointer("/product/joints"),
        Some(&serde_json::json!(6)),
        "{p}"
    );
    assert!(p.pointer("/product/steps").unwrap().as_u64().unwrap() > 0);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn the_demo_runs_regulation_and_tracking_and_stops_everything() {
    let r = robot("demo");
    let dir = scratch("demo");
    let file = dir.join("demo.mcap");
    let o = run(
        "jservo",
        &[
            "demo",
            "--robot",
            &r,
            "--regulation-s",
            "3",
            "--tracking-s",
            "2",
            "--record",
            file.to_str().unwrap(),
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    for want in [
        "== regulation",
        "== tracking",
        "== summary",
        "error_m",
        "steady_rms_error_m",
        "rt allocations",
    ] {
        assert!(out.contains(want), "demo output lacks {want}:\n{out}");
    }
    // Counted once warm-up is over: then zero (on a stalled VM the 5 s may not reach it).
    assert!(
        out.contains("rt allocations 0 allocs, 0 frees") || out.contains("not measured"),
        "{out}"
    );
    // One figure of each kind: no second error, RMS or step count from another source.
    let summary = out.split("== summary").nth(1).unwrap();
    assert_eq!(summary.matches("steps").count(), 1, "{summary}");
    assert_eq!(
        summary.matches("steady_rms_error_m").count(),
        1,
        "{summary}"
    );
    // `down` ran: no daemon is left for the robot.
    let s = run("jservo", &["status", "--robot", &r], "");
    assert_eq!(code(&s), 3, "{}", stderr(&s));

    // The recording opens with the format's own reader, with the documented channels, and
    // holds the demo's switch to tracking as an operator's change.
    let bytes = std::fs::read(&file).expect("the demo's recording");
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished file");
    let mut topics: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    topics.sort();
    let mut want = jservo_tests::RECORDING_TOPICS.to_vec();
    want.sort();
    assert_eq!(topics, want);
    let mut changes = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/jservo/control" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            changes.push(v["change"]["op"].as_str().unwrap().to_owned());
        }
    }
    assert!(
        !changes.is_empty(),
        "the tracking phase's changes are recorded"
    );
    // And its changes replay at their steps: the same estimate, bit for bit.
    let v = jservo_tests::replay(file.to_str().unwrap(), &[]);
    assert_eq!(v["bit_exact_steps"], v["steps"], "{v}");
    let _ = std::fs::remove_dir_all(dir);
}
