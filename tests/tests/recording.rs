//! Recordings, replay, plots and the live view, on the real binaries: `jservod --record` with a
//! real plant over shared memory, `jservo record` joining a running daemon, `jservo sim
//! --record`, `jservo replay` reproducing the recorded estimate bit for bit, `jservo plot` on a
//! recording, the file read back with the `mcap` crate's reader, and a WebSocket client that
//! subscribes to `jservod --foxglove` and decodes what arrives.

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::path::Path;
use std::time::Instant;

use jservo_core::supervisor::LoopState;
use jservo_tests::{
    code, replay, robot, run, scratch, stderr, stdout, Proc, StatusReader, PATIENCE,
};
use serde_json::Value;

/// Message count per topic, read with the `mcap` crate (not jservo's own reader).
fn messages_per_topic(path: &Path) -> BTreeMap<String, u64> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .expect("an MCAP summary")
        .expect("a finished file has a summary");
    let mut channels: Vec<&str> = summary
        .channels
        .values()
        .map(|c| c.topic.as_str())
        .collect();
    channels.sort();
    let mut want = jservo_tests::RECORDING_TOPICS.to_vec();
    want.sort();
    assert_eq!(channels, want, "the documented channels");
    let mut counts = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.expect("a readable message");
        let v: Value = serde_json::from_slice(&m.data).expect("JSON messages");
        assert!(v.is_object(), "{v}");
        *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
    }
    counts
}

fn json_out(o: &std::process::Output) -> Value {
    serde_json::from_str(stdout(o).trim())
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}\n{}", stdout(o), stderr(o)))
}

/// A list of faults as (kind, step) pairs.
fn kinds_and_steps(faults: &Value) -> Vec<(String, u64)> {
    (faults.as_array().expect("a list of faults").iter())
        .map(|f| {
            (
                f["kind"].as_str().unwrap().to_owned(),
                f["step"].as_u64().unwrap(),
            )
        })
        .collect()
}

/// A daemon and its plant for one test.
fn daemon_and_plant(r: &str, daemon_args: &[&str]) -> (Proc, Proc) {
    let daemon = Proc::spawn(
        "jservod",
        &[&["--robot", r, "--goto", "1,0.75,0.25"][..], daemon_args].concat(),
    );
    daemon.expect("waiting for the plant");
    let plant = Proc::spawn("jservo-plant", &["sim", "--robot", r]);
    (daemon, plant)
}

fn wait_steps(r: &str, steps: u64) {
    StatusReader::new(r).wait(&format!("{steps} steps with the plant"), |st| {
        st.state() == Ok(LoopState::Running) && st.steps >= steps
    });
}

#[test]
fn a_live_recording_opens_replays_bit_for_bit_and_plots() {
    let dir = scratch("rec-live");
    let file = dir.join("live.mcap");
    let r = robot("rec-live");
    let (mut daemon, mut plant) = daemon_and_plant(&r, &["--record", file.to_str().unwrap()]);
    wait_steps(&r, 4000);
    assert_eq!(daemon.stop(), 0, "{}", daemon.stderr());
    plant.stop();
    let out = daemon.stdout();
    // The loop did not allocate with the recording on, and nothing was lost.
    assert!(
        out.contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{out}"
    );
    assert!(out.contains(" 0 records dropped"), "{out}");

    let counts = messages_per_topic(&file);
    let steps = counts["/jservo/input"];
    assert!(steps >= 4000, "{counts:?}");
    for t in [
        "/jservo/tip",
        "/jservo/joints",
        "/jservo/estimate",
        "/jservo/state",
    ] {
        assert_eq!(counts[t], steps, "{t}: {counts:?}");
    }
    assert_eq!(counts["/jservo/config"], 1);
    assert!(counts["/jservo/event"] >= 1, "plant-connected: {counts:?}");

    // With the recorded estimator: the same Ĵ, bit for bit, in every step.
    let f = file.to_str().unwrap();
    let v = replay(f, &[]);
    assert_eq!(v["steps"].as_u64(), Some(steps), "{v}");
    assert_eq!(v["bit_exact_steps"].as_u64(), Some(steps), "{v}");
    assert_eq!(v["j_difference_fro"]["max"].as_f64(), Some(0.0), "{v}");
    assert!(v["gap_at_step"].is_null());
    assert_eq!(
        v["verdict"],
        format!("reproduced bit for bit in all {steps} steps"),
        "{v}"
    );

    // Another estimator on the same data: a different estimate, measured against it.
    let v = replay(f, &["--estimator", "broyden"]);
    assert_eq!(v["replayed_estimator"], "broyden");
    assert!(v["bit_exact_steps"].as_u64().unwrap() < steps, "{v}");
    assert!(v["j_difference_fro"]["max"].as_f64().unwrap() > 1e-3, "{v}");
    assert!(v["prediction_error_replayed_m"]["count"].as_u64().unwrap() > 1000);
    // One line that answers the question, on the one figure both estimators share a unit in.
    let verdict = v["verdict"].as_str().unwrap();
    assert!(
        verdict.starts_with("broyden predicted the recorded frames ")
            && verdict.contains(" the recorded stkf: prediction error rms "),
        "{verdict}"
    );

    let plots = dir.join("plots");
    let o = run("jservo", &["plot", f, "--out", plots.to_str().unwrap()], "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for png in [
        "tip.png",
        "error.png",
        "jacobian.png",
        "path.png",
        "filter.png",
    ] {
        let p = plots.join(png);
        assert!(
            std::fs::metadata(&p).is_ok_and(|m| m.len() > 10_000),
            "{png}"
        );
    }
    // A live run has no true Jacobian: no figure pretends otherwise.
    assert!(!plots.join("jacobian_error.png").exists());
}

#[test]
fn jservo_record_joins_a_running_daemon_and_never_overwrites() {
    let dir = scratch("rec-join");
    let r = robot("rec-join");
    let (mut daemon, mut plant) = daemon_and_plant(&r, &[]);
    wait_steps(&r, 500);
    // A relative name: the client makes it absolute for the daemon.
    let o = std::process::Command::new(jservo_tests::bin("jservo"))
        .args([
            "record",
            "--robot",
            &r,
            "--duration",
            "1",
            "joined.mcap",
            "--json",
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v = json_out(&o);
    let steps = v["steps"].as_u64().unwrap();
    assert!(steps > 100, "{v}");
    assert!(
        v["first_step"].as_u64().unwrap() >= 500,
        "joined mid-run: {v}"
    );
    assert_eq!(v["dropped"].as_u64(), Some(0), "{v}");
    let first_step = v["first_step"].clone();
    let file = dir.join("joined.mcap");
    assert_eq!(messages_per_topic(&file)["/jservo/input"], steps);

    // The same name again: refused, the file untouched.
    let before = std::fs::read(&file).unwrap();
    let f = file.to_str().unwrap();
    let o = run(
        "jservo",
        &["record", "--robot", &r, "--duration", "1", f],
        "",
    );
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("exists"), "{}", stderr(&o));
    assert_eq!(std::fs::read(&file).unwrap(), before);

    // Replay starts where the recording joined, from the estimate recorded there, and
    // answers the question it is for: would another estimator have predicted the recorded
    // frames better? Plot takes it too.
    let o = run("jservo", &["replay", f, "--json"], "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v = json_out(&o);
    assert_eq!(v["joined_at_step"], first_step, "{v}");
    assert!(v["steps"].as_u64().unwrap() > 100, "{v}");
    let o = run("jservo", &["replay", f, "--estimator", "kf"], "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("kf predicted the recorded frames") && text.contains("replayed from step"),
        "{text}"
    );
    let o = run(
        "jservo",
        &["plot", f, "--out", dir.join("p").to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));

    // Ctrl-C on a long `jservo record` ends the recording early and still finishes the file.
    let long = dir.join("interrupted.mcap");
    let mut rec = Proc::spawn(
        "jservo",
        &[
            "record",
            "--robot",
            &r,
            "--duration",
            "600",
            long.to_str().unwrap(),
        ],
    );
    jservo_tests::wait_until("the daemon to create the file", || long.exists());
    wait_steps(&r, steps + 1200);
    rec.signal(libc::SIGINT);
    assert_eq!(rec.wait(), 0, "{}", rec.stderr());
    assert!(rec.stdout().contains("recorded"), "{}", rec.stdout());
    assert!(messages_per_topic(&long)["/jservo/input"] > 0);

    // The daemon ran on throughout.
    wait_steps(&r, steps + 1800);
    assert_eq!(daemon.stop(), 0);
    plant.stop();
}

#[test]
fn a_simulated_run_records_the_same_format_and_bad_files_are_refused() {
    let dir = scratch("rec-sim");
    let file = dir.join("sim.mcap");
    let f = file.to_str().unwrap();
    let o = run(
        "jservo",
        &[
            "sim",
            "--duration",
            "3",
            "--noise-m",
            "1e-4",
            "--record",
            f,
            "--json",
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let sim = json_out(&o);
    let counts = messages_per_topic(&file);
    assert_eq!(counts["/jservo/input"], sim["steps"].as_u64().unwrap());

    let v = replay(f, &[]);
    assert_eq!(v["source"], "sim");
    assert_eq!(v["bit_exact_steps"], v["steps"], "{v}");

    // A filter setting changes the estimate from the first step on.
    let changed = replay(f, &["--set", "q-motion=1"]);
    assert!(changed["bit_exact_steps"].as_u64() < v["steps"].as_u64());
    let verdict = changed["verdict"].as_str().unwrap();
    assert!(
        verdict.starts_with("stkf with q-motion=1 predicted"),
        "{verdict}"
    );
    let o = run("jservo", &["replay", f, "--set", "q-motion=-1"], "");
    assert_eq!(code(&o), 2, "{}", stderr(&o));

    // Not a recording, a file cut in half, a missing file: clear errors, no panic.
    let csv = dir.join("run.csv");
    std::fs::write(&csv, "t_s,x\n0,1\n").unwrap();
    let o = run("jservo", &["replay", csv.to_str().unwrap()], "");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("not an MCAP file"), "{}", stderr(&o));
    let bytes = std::fs::read(&file).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let c = cut.to_str().unwrap();
    let o = run("jservo", &["replay", c, "--json"], "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v = json_out(&o);
    assert!(
        v["steps"].as_u64().unwrap() > 100,
        "the whole chunks are read: {v}"
    );
    assert_eq!(v["bit_exact_steps"], v["steps"], "{v}");
    let o = run(
        "jservo",
        &["plot", c, "--out", dir.join("p").to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        dir.join("p").join("jacobian_error.png").exists(),
        "a simulation has the truth"
    );
    let o = run(
        "jservo",
        &["replay", dir.join("none.mcap").to_str().unwrap()],
        "",
    );
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    // A recording that lost steps (a full ring) is replayed up to the first missing one, which
    // it names; what it did replay is still bit for bit.
    let gap = dir.join("gap.mcap");
    {
        let bytes = std::fs::read(&file).unwrap();
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&gap).unwrap(),
        ))
        .unwrap();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            if v["step"].as_u64() == Some(500) {
                continue;
            }
            w.write(&m).unwrap();
        }
        w.finish().unwrap();
    }
    let o = run("jservo", &["replay", gap.to_str().unwrap(), "--json"], "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let v = json_out(&o);
    assert_eq!(v["gap_at_step"].as_u64(), Some(500), "{v}");
    assert_eq!(v["steps"].as_u64(), Some(500), "{v}");
    assert_eq!(v["bit_exact_steps"], v["steps"], "{v}");

    // --record never overwrites.
    let o = run("jservo", &["sim", "--duration", "1", "--record", f], "");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("exists"), "{}", stderr(&o));
}

/// Reads WebSocket messages until `f` returns Some.
fn read_until<T>(
    ws: &mut tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>,
    mut f: impl FnMut(&tungstenite::Message) -> Option<T>,
) -> T {
    let until = Instant::now() + PATIENCE;
    loop {
        assert!(
            Instant::now() < until,
            "no such message within {PATIENCE:?}"
        );
        let m = ws.read().expect("a WebSocket message");
        if let Some(v) = f(&m) {
            return v;
        }
    }
}

#[test]
fn the_foxglove_live_view_serves_messages_that_decode() {
    let r = robot("foxglove");
    let (mut daemon, mut plant) = daemon_and_plant(&r, &["--foxglove", "127.0.0.1:0"]);
    daemon.expect("Foxglove live view on ws://127.0.0.1:");
    let log = daemon.stderr();
    let port: u16 = log
        .split("ws://127.0.0.1:")
        .nth(1)
        .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {log}"));
    wait_steps(&r, 200);

    let mut req = tungstenite::client::IntoClientRequest::into_client_request(format!(
        "ws://127.0.0.1:{port}"
    ))
    .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tungstenite::connect(req).expect("connect to jservod --foxglove");
    // A silent server fails the test instead of hanging it.
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(PATIENCE)).unwrap();
    }
    // The server advertises every recording channel with its JSON Schema.
    let channels: Vec<Value> = read_until(&mut ws, |m| {
        let v: Value = serde_json::from_str(m.to_text().ok()?).ok()?;
        (v["op"] == "advertise").then(|| v["channels"].as_array().unwrap().clone())
    });
    let tip = channels
        .iter()
        .find(|c| c["topic"] == "/jservo/tip")
        .unwrap_or_else(|| panic!("no /jservo/tip in {channels:?}"));
    assert_eq!(tip["encoding"], "json");
    assert_eq!(tip["schemaEncoding"], "jsonschema");
    let schema: Value = serde_json::from_str(tip["schema"].as_str().unwrap()).unwrap();
    assert!(schema["properties"]["error_m"].is_object(), "{schema}");
    let sub = serde_json::json!({
        "op": "subscribe",
        "subscriptions": [{"id": 7, "channelId": tip["id"]}],
    });
    ws.send(tungstenite::Message::text(sub.to_string()))
        .unwrap();
    // Message data: opcode 1, subscription id (u32 LE), log time (u64 LE), the JSON.
    let mut steps = Vec::new();
    while steps.len() < 20 {
        let v: Value = read_until(&mut ws, |m| match m {
            tungstenite::Message::Binary(b) if b.len() > 13 && b[0] == 1 => {
                assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
                Some(serde_json::from_slice(&b[13..]).expect("JSON"))
            }
            _ => None,
        });
        let tip: Vec<f64> = v["tip"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert!(tip.len() == 3 && tip.iter().all(|x| x.is_finite()), "{v}");
        steps.push(v["step"].as_u64().unwrap());
    }
    assert!(
        steps.windows(2).all(|w| w[1] > w[0]),
        "steps in order: {steps:?}"
    );
    // Thousands of steps past warm-up with the client subscribed: the loop allocates nothing.
    wait_steps(&r, steps[0] + 3000);
    drop(ws);
    assert_eq!(daemon.stop(), 0, "{}", daemon.stderr());
    plant.stop();
    assert!(
        daemon
            .stdout()
            .contains("rt allocations        0 allocs, 0 frees after warm-up"),
        "{}",
        daemon.stdout()
    );
}

/// A small file system of its own (tmpfs), unmounted when the test ends, however it ends.
struct SmallDisk(std::path::PathBuf);

impl SmallDisk {
    /// A tmpfs of `size` at a scratch directory, or why not (not root, no `mount`).
    fn mount(tag: &str, size: &str) -> Result<SmallDisk, String> {
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: cannot mount a small file system".into());
        }
        let dir = scratch(tag);
        let o = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !o.status.success() {
            return Err(format!("mount: {}", stderr(&o)));
        }
        Ok(SmallDisk(dir))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).output();
    }
}

/// A disk that fills during `jservo record`: the daemon says so at once, `record` exits 1
/// with the reason instead of waiting and blaming the daemon, and the steps it reports are
/// the ones the file holds (read back here). On a disk already full, the file that could not
/// be started is removed. The daemon records on afterwards as if nothing happened.
#[test]
fn a_full_disk_is_reported_at_once_and_the_steps_on_it_are_counted_truly() {
    let disk = match SmallDisk::mount("fulldisk", "3m") {
        Ok(d) => d,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    let r = robot("fulldisk");
    let (mut daemon, mut plant) = daemon_and_plant(&r, &[]);
    wait_steps(&r, 100);
    let f = disk.0.join("big.mcap");
    let fs = f.to_str().unwrap();
    let o = run(
        "jservo",
        &["record", fs, "--duration", "600", "--robot", &r],
        "",
    );
    assert_eq!(code(&o), 1, "{}\n{}", stdout(&o), stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("the recording failed") && err.contains("No space left on device"),
        "{err}"
    );
    daemon.expect("jservod: recording failed");
    let said: u64 = err
        .split("recorded ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no step count in {err}"));
    assert!(said > 0, "{err}");
    // Counted with the `mcap` crate's reader, to the last whole chunk of the cut file.
    let bytes = std::fs::read(&f).unwrap();
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let steps_in_file = mcap::MessageStream::new_with_options(&bytes, options)
        .unwrap()
        .map_while(Result::ok)
        .filter(|m| m.channel.topic == "/jservo/state")
        .count() as u64;
    assert_eq!(said, steps_in_file, "{err}");
    // Full to the last byte: nothing can start, and no empty file is left behind.
    std::fs::remove_file(&f).unwrap();
    let filler = disk.0.join("filler");
    let _ = std::fs::write(&filler, vec![0u8; 4 << 20]);
    let g = disk.0.join("none.mcap");
    let o = run(
        "jservo",
        &[
            "record",
            g.to_str().unwrap(),
            "--duration",
            "5",
            "--robot",
            &r,
        ],
        "",
    );
    assert_eq!(code(&o), 1, "{}\n{}", stdout(&o), stderr(&o));
    assert!(
        stderr(&o).contains("No space left on device"),
        "{}",
        stderr(&o)
    );
    assert!(!g.exists(), "an empty file was left behind");
    // The daemon goes on, and records again where there is room.
    std::fs::remove_file(&filler).unwrap();
    let h = disk.0.join("small.mcap");
    let o = run(
        "jservo",
        &[
            "record",
            h.to_str().unwrap(),
            "--duration",
            "0.2",
            "--robot",
            &r,
        ],
        "",
    );
    assert_eq!(code(&o), 0, "{}\n{}", stdout(&o), stderr(&o));
    assert_eq!(daemon.stop(), 0, "{}", daemon.stderr());
    plant.stop();
    drop(disk);
}

/// One set of rules: the faults a live loop raised (its faults file, `jservo faults --json`)
/// are the faults its recording replays to (`jservo replay --json`), kind and step for kind
/// and step. Here an e-stop and a plant killed with `kill -9` (plant-lost).
#[test]
fn a_live_run_and_its_replay_raise_the_same_faults() {
    let r = robot("samefaults");
    let dir = scratch("samefaults");
    let file = dir.join("run.mcap");
    let f = file.to_str().unwrap();
    let (mut daemon, mut plant) = daemon_and_plant(&r, &["--record", f]);
    wait_steps(&r, 700);
    for verb in ["stop", "release"] {
        let o = run("jservo", &[verb, "--robot", &r], "");
        assert_eq!(code(&o), 0, "{verb}: {}", stderr(&o));
    }
    plant.kill9();
    StatusReader::new(&r).wait("the plant lost", |st| {
        st.state() == Ok(LoopState::PlantLost)
    });
    let mut plant = Proc::spawn("jservo-plant", &["sim", "--robot", &r]);
    StatusReader::new(&r).wait("the new plant running", |st| {
        st.state() == Ok(LoopState::Running)
    });
    assert_eq!(daemon.stop(), 0, "{}", daemon.stderr());
    plant.stop();
    let o = run("jservo", &["faults", "--json", "--robot", &r], "");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let live = kinds_and_steps(&json_out(&o));
    let kinds: Vec<&str> = live.iter().map(|(k, _)| k.as_str()).collect();
    assert!(
        kinds.contains(&"e-stop") && kinds.contains(&"plant-lost"),
        "{live:?}"
    );
    let replayed = kinds_and_steps(&replay(f, &[])["faults"]);
    assert_eq!(replayed, live);
    let _ = std::fs::remove_dir_all(dir);
}
