//! The fuzz targets' bodies, one per input a user or a peer can hand jservo: a robot
//! description, a config file, a recording, the setpoint lines of `jservo stream`, a control
//! request off the wire, and a stream of plant measurements into the control loop. Each takes
//! arbitrary bytes and must end without a panic, within its bounds; each checks what must hold
//! whatever the bytes (a decoded request encodes back to itself, the loop never commands a
//! non-finite rate). `tests/fuzz/` runs them under libFuzzer (`cargo +nightly fuzz run
//! --fuzz-dir tests/fuzz TARGET`), and `tests/tests/bad_input.rs` replays the committed corpus
//! through them in every test run.

use std::ffi::OsString;
use std::path::Path;

use jservo_core::estimator::EstimatorKind;
use jservo_core::offline::{self, Scenario, SimSpec};
use jservo_core::request::Context;
use jservo_core::workspace::Workspace;
use jservo_wire::control::ControlRequest;
use jservo_wire::pod::from_bytes;
use jservo_wire::Measurement;

/// A fuzz target's body.
pub type Target = fn(&[u8]);

/// The fuzz targets, by name (their corpus directories under `tests/fuzz/corpus/`).
pub const TARGETS: [(&str, Target); 6] = [
    ("urdf", urdf),
    ("config", config),
    ("mcap", mcap),
    ("stream_line", stream_line),
    ("control_request", control_request),
    ("measurement", measurement),
];

/// A robot description: loads, or is refused with a reason.
pub fn urdf(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    for (base, tip) in [
        (None, "tip"),
        (None, "tool0"),
        (Some("base_link"), "panda_link8"),
    ] {
        if let Ok(chain) = jservo_urdf::chain_from_str(text, base, tip) {
            // A chain that loads has what the loop needs: finite numbers throughout.
            let q = vec![0.0; chain.dof()];
            assert!(chain.forward(&q).iter().all(|v| v.is_finite()));
        }
    }
}

/// A config file, for `jservo up` (every key of every process).
pub fn config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = jservo_flags::config::parse_with_text::<jservo_flags::UpArgs>(
        "up",
        &[] as &[OsString],
        text,
        Path::new("fuzz.toml"),
    );
}

/// A recording, as `replay` and `plot` read it.
pub fn mcap(data: &[u8]) {
    let Ok(rec) = jservo_record::file::Recording::from_bytes(data.to_vec()) else {
        return;
    };
    let _ = rec.summary();
    let _ = rec.config();
    let mut n = 0u64;
    let _ = rec.for_each(|_, _, _| -> Result<(), jservo_record::file::FileError> {
        n += 1;
        Ok(())
    });
}

/// The lines of `jservo stream`'s input.
pub fn stream_line(data: &[u8]) {
    use jservo_wire::setpoints::{next_line, parse_line, MAX_LINE};
    let mut input = std::io::BufReader::new(data);
    let mut buf = Vec::new();
    while let Ok(Some(line)) = next_line(&mut input, &mut buf) {
        if let Ok(Ok(Some((p, v)))) = line.map(|l| parse_line(&l)) {
            assert!(p.iter().chain(&v).all(|x| x.is_finite()));
        }
        assert!(buf.len() <= MAX_LINE + 1);
    }
}

/// A control request's bytes, as the daemon receives them: decoded or refused; a decoded one
/// encodes back to the same wire form, and is checked against a position and a pose loop.
pub fn control_request(data: &[u8]) {
    let size = std::mem::size_of::<ControlRequest>();
    let mut bytes = vec![0u8; size];
    let n = data.len().min(size);
    bytes[..n].copy_from_slice(&data[..n]);
    let req: ControlRequest = from_bytes(&bytes).expect("the right length");
    let Ok(r) = req.request() else {
        return;
    };
    let again = ControlRequest::of(&r).expect("a decoded request encodes");
    // Bit for bit (NaN is not equal to itself, its bits are).
    assert_eq!(
        format!("{:?}", again.request()),
        format!("{:?}", Ok::<_, String>(r.clone()))
    );
    let ws = Workspace::for_youbot(&jservo_model::Youbot::paper());
    for pose in [false, true] {
        let ctx = Context {
            workspace: &ws,
            rate_hz: 1000.0,
            pose,
        };
        if let Ok(Some((change, _))) = r.validate(&ctx) {
            // Whatever reaches the loop is finite.
            assert!(
                !format!("{change:?}").contains("NaN") && !format!("{change:?}").contains("inf"),
                "{change:?}"
            );
        }
    }
}

/// Measurements into the control loop (the youBot, `stkf`), one per 281 bytes: the first
/// byte says whether to make the measurement answer the last command (so it gets past the
/// pairing checks into the estimator and the controller), the rest are its bytes. Whatever
/// they say, the loop commands finite rates, within the drives' limits.
pub fn measurement(data: &[u8]) {
    let size = std::mem::size_of::<Measurement>();
    let spec = SimSpec::paper(Scenario::Regulation, EstimatorKind::Stkf);
    let mut sup = offline::supervisor(&spec).expect("the paper's loop");
    let period = 1_000_000u64;
    let mut now = period;
    let mut last_cmd = 0u64;
    for (k, chunk) in data.chunks(size + 1).enumerate() {
        let mut bytes = vec![0u8; size];
        bytes[..chunk.len() - 1].copy_from_slice(&chunk[1..]);
        let mut m: Measurement = from_bytes(&bytes).expect("the right length");
        if chunk[0] & 1 == 1 {
            m.epoch = 7;
            m.seq = k as u64 + 1;
            m.cmd_epoch = 1;
            m.cmd_seq = last_cmd;
            m.joints = 8;
            m.time_ns = now.saturating_sub(u64::from(chunk[0] >> 1) * 10_000);
        }
        let reading = m.reading::<{ jservo_model::YOUBOT_DOF }>();
        let out = sup.step(now, Some(&reading), [], |_| {});
        assert!(
            out.command
                .omega
                .iter()
                .all(|w| w.is_finite() && w.abs() < 100.0),
            "{:?}",
            out.command
        );
        last_cmd = out.command.seq;
        sup.finish(now + 10_000);
        now += period;
    }
}
