//! Requests: every kind through its wire form and back, and each refusal with its reason.

use super::*;
use jservo_model::Youbot;

fn ws() -> Workspace {
    Workspace::for_youbot(&Youbot::paper())
}

fn wire(kind: RequestKind, values: &[f64], text: &str) -> WireForm {
    let mut v = [0.0; 8];
    v[..values.len()].copy_from_slice(values);
    WireForm {
        kind: kind.code(),
        values: v,
        text: text.to_owned(),
    }
}

/// The wire form of `kind` checked against a youBot loop at 1 kHz (`pose`: a pose loop).
fn check(
    kind: RequestKind,
    v: &[f64],
    text: &str,
    pose: bool,
) -> Result<Option<(Change, String)>, String> {
    let ws = ws();
    let ctx = Context {
        workspace: &ws,
        rate_hz: 1000.0,
        pose,
    };
    Request::decode(&wire(kind, v, text))?.validate(&ctx)
}

/// Every request, encoded and decoded, is itself.
#[test]
fn every_request_round_trips_through_its_wire_form() {
    let settings = PathSettings {
        kp: Some([1.0, 2.0, 3.0]),
        feedforward: Some(false),
    };
    let all = [
        Request::Ping,
        Request::Goto([1.0, 0.75, 0.25]),
        Request::GotoPose {
            position: [1.0, 0.0, 0.3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        },
        Request::TrackPaper(PathSettings::default()),
        Request::TrackPaper(settings),
        Request::TrackCircle {
            center: [0.5, 0.0, 0.3],
            radius: 0.2,
            period: 5.0,
            settings,
        },
        Request::Swing {
            axis: [0.0, 0.0, 1.0],
            amplitude: 0.3,
            period: 10.0,
        },
        Request::Hold,
        Request::Gains([1.0, 1.5, 2.0]),
        Request::Estimator(EstimatorKind::Kf),
        Request::Filter("outlier-gate=30".into()),
        Request::ResetEstimator,
        Request::Feedforward(true),
        Request::Stats {
            reset: true,
            hgrm_dir: Some("/tmp/h".into()),
        },
        Request::Stop,
        Request::Release,
        Request::Stream {
            position: [1.0, 0.0, 0.3],
            velocity: [0.1, 0.0, 0.0],
        },
        Request::Record {
            file: Some("/tmp/r.mcap".into()),
            seconds: 10.0,
        },
        Request::Record {
            file: None,
            seconds: 0.0,
        },
    ];
    let mut kinds: Vec<RequestKind> = all.iter().map(Request::kind).collect();
    kinds.dedup();
    assert_eq!(kinds.len(), RequestKind::ALL.len(), "every kind is here");
    for r in all {
        assert_eq!(Request::decode(&r.encode()).as_ref(), Ok(&r));
    }
}

#[test]
fn bad_requests_are_refused_with_a_reason() {
    use RequestKind as K;
    for (kind, v, text, want) in [
        (K::Goto, &[f64::NAN, 0.0, 0.3][..], "", "finite"),
        (K::Goto, &[1.0, 0.0, -0.3], "", "below the floor"),
        (K::Goto, &[1.0, 0.0, 2.0], "", "above the arm"),
        (K::Gains, &[1.0, 0.0, 1.0], "", "gains"),
        (K::Gains, &[1.0, f64::INFINITY, 1.0], "", "gains"),
        (K::Feedforward, &[0.5], "", "0 or 1"),
        (
            K::TrackCircle,
            &[0.0, 0.0, 0.3, 0.2, 0.1],
            "",
            "use --period >= 1.571 s",
        ),
        // 6.28 m/s: the arm could start it, the 0.8 m/s base could never keep it up.
        (
            K::TrackCircle,
            &[0.0, 0.0, 0.3, 5.0, 5.0],
            "",
            "needs 6.28 m/s, but the robot can keep up at most 0.8 m/s",
        ),
        (K::TrackCircle, &[0.0, 0.0, 0.3, -1.0, 5.0], "", "radius"),
        (K::TrackCircle, &[9.9, 0.0, 0.3, 1.0, 10.0], "", "workspace"),
        (
            K::TrackPaper,
            &[],
            "feedforward=maybe",
            "feedforward=on|off",
        ),
        (K::Estimator, &[], "ekf", "unknown estimator"),
        (K::Filter, &[], "nonsense", "key=value"),
        (K::Stats, &[2.0], "", "reset must be 0 or 1"),
        (K::Stats, &[0.0], "relative/dir", "absolute path"),
        (K::Record, &[-1.0], "/tmp/x.mcap", "duration"),
        (K::Record, &[1.0], "x.mcap", "absolute path"),
        (K::Stop, &[], "junk", "takes no text"),
        (
            K::Stream,
            &[1.0, 0.75, 0.25, 9.0, 0.0, 0.0],
            "",
            "setpoint velocity",
        ),
    ] {
        let err = check(kind, v, text, false).expect_err(want);
        assert!(err.contains(want), "{kind}: {err} should mention {want}");
    }
    let unknown = WireForm {
        kind: 99,
        values: [0.0; 8],
        text: String::new(),
    };
    assert!(Request::decode(&unknown)
        .unwrap_err()
        .contains("unknown request kind"));
    let long = wire(K::Filter, &[], &"x".repeat(TEXT + 1));
    assert!(Request::decode(&long).unwrap_err().contains("longer than"));
}

/// A target orientation: only a pose daemon takes one, and only a unit quaternion of
/// finite numbers (normalised as it is taken), with its position inside the workspace.
#[test]
fn a_pose_target_is_checked() {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let good = [1.0, 0.75, 0.25, 0.0, 0.0, h, h];
    let e = check(RequestKind::GotoPose, &good, "", false).unwrap_err();
    assert!(e.contains("--task pose"), "{e}");
    for (v, why) in [
        ([1.0, 0.75, 0.25, 0.0, 0.0, 0.0, 0.0], "unit quaternion"),
        ([1.0, 0.75, 0.25, 0.0, 0.0, 0.9, 0.9], "unit quaternion"),
        (
            [1.0, 0.75, 0.25, f64::NAN, 0.0, 0.0, 1.0],
            "unit quaternion",
        ),
        ([1.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0], "reach"),
    ] {
        let e = check(RequestKind::GotoPose, &v, "", true).unwrap_err();
        assert!(e.contains(why), "{v:?}: {e}");
    }
    let (change, what) = check(RequestKind::GotoPose, &good, "", true)
        .unwrap()
        .unwrap();
    let Change::GotoPose {
        position,
        orientation,
    } = change
    else {
        panic!("{change:?}");
    };
    assert_eq!(position, Vector3::new(1.0, 0.75, 0.25));
    assert!((orientation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-7);
    assert!(what.contains("yaw 1.5708"), "{what}");
}

/// A swinging orientation: only for a pose daemon, a non-zero axis (normalised), 0 to 1.5
/// rad, a positive period; amplitude 0 keeps the orientation still.
#[test]
fn a_swing_is_checked() {
    let swing = |v: &[f64], pose| check(RequestKind::Swing, v, "", pose);
    let e = swing(&[0.0, 0.0, 1.0, 0.3, 10.0], false).unwrap_err();
    assert!(e.contains("--task pose"), "{e}");
    for (v, why) in [
        ([0.0, 0.0, 0.0, 0.3, 10.0], "axis"),
        ([0.0, 0.0, 1.0, 2.0, 10.0], "1.5 rad"),
        ([0.0, 0.0, 1.0, 0.3, 0.0], "period"),
        ([0.0, f64::NAN, 1.0, 0.3, 10.0], "finite"),
    ] {
        let e = swing(&v, true).unwrap_err();
        assert!(e.contains(why), "{v:?}: {e}");
    }
    let (change, _) = swing(&[0.0, 0.0, 2.0, 0.3, 10.0], true).unwrap().unwrap();
    assert_eq!(
        change,
        Change::Orientation(OrientationPath::Swing {
            axis: Vector3::z(),
            amplitude: 0.3,
            period: 10.0
        })
    );
    let (still, _) = swing(&[0.0; 5], true).unwrap().unwrap();
    assert_eq!(still, Change::Orientation(OrientationPath::Fixed));
}

#[test]
fn good_requests_become_changes() {
    let (c, _) = check(RequestKind::Goto, &[1.0, 0.75, 0.25], "", false)
        .unwrap()
        .unwrap();
    assert_eq!(c, Change::Goto(Vector3::new(1.0, 0.75, 0.25)));
    let (c, _) = check(RequestKind::Estimator, &[], "kf", false)
        .unwrap()
        .unwrap();
    assert_eq!(c, Change::Estimator(EstimatorKind::Kf));
    assert!(check(RequestKind::Ping, &[], "", false).unwrap().is_none());
    let (c, what) = check(
        RequestKind::TrackPaper,
        &[2.0, 2.0, 2.0],
        "feedforward=on",
        false,
    )
    .unwrap()
    .unwrap();
    assert!(
        matches!(
            c,
            Change::TrackWith {
                kp: Some(_),
                feedforward: Some(true),
                ..
            }
        ),
        "{c:?}"
    );
    assert!(what.contains("kp [2, 2, 2] and feed-forward on"), "{what}");
}
