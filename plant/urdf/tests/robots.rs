//! The shipped robot descriptions (`plant/robots/`) against independent references: forward
//! kinematics (position and orientation) against each maker's DH product (a second
//! formulation, written here; the orientation up to the constant rotation between the DH
//! frame and the description's tip frame), the analytic position and pose Jacobians against
//! central differences of the chain's own forward kinematics, on 500 random poses within the
//! limits each; and the errors a bad description gets.

use std::f64::consts::FRAC_PI_2;
use std::path::PathBuf;

use jservo_model::chain::Chain;
use jservo_model::so3;
use jservo_urdf::{chain_from_file, chain_from_str};
use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3, Vector6};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn robot(file: &str, tip: &str) -> Chain {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../robots")
        .join(file);
    chain_from_file(&path, None, tip).unwrap_or_else(|e| panic!("{e}"))
}

fn rz(t: f64) -> Matrix4<f64> {
    let (s, c) = t.sin_cos();
    Matrix4::new(c, -s, 0., 0., s, c, 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.)
}
fn rx(t: f64) -> Matrix4<f64> {
    let (s, c) = t.sin_cos();
    Matrix4::new(1., 0., 0., 0., 0., c, -s, 0., 0., s, c, 0., 0., 0., 0., 1.)
}
fn tz(d: f64) -> Matrix4<f64> {
    Matrix4::new_translation(&Vector3::new(0., 0., d))
}
fn tx(a: f64) -> Matrix4<f64> {
    Matrix4::new_translation(&Vector3::new(a, 0., 0.))
}
/// A transform's position and orientation.
type Pose = (Vector3<f64>, UnitQuaternion<f64>);

fn pose_of(t: &Matrix4<f64>) -> Pose {
    let r = Matrix3::from_fn(|i, j| t[(i, j)]);
    (
        Vector3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    )
}

/// UR5e, standard DH: Rz(θ) Tz(d) Tx(a) Rx(α) per joint.
fn ur5e_dh(q: &[f64]) -> Pose {
    let d = [0.1625, 0., 0., 0.1333, 0.0997, 0.0996];
    let a = [0., -0.425, -0.3922, 0., 0., 0.];
    let al = [FRAC_PI_2, 0., 0., FRAC_PI_2, -FRAC_PI_2, 0.];
    let mut t = Matrix4::<f64>::identity();
    for i in 0..6 {
        t = t * rz(q[i]) * tz(d[i]) * tx(a[i]) * rx(al[i]);
    }
    pose_of(&t)
}

/// Panda, Craig's DH as Franka publishes it: Rx(α) Tx(a) Rz(θ) Tz(d) per joint, then the flange.
fn panda_dh(q: &[f64]) -> Pose {
    let a = [0., 0., 0., 0.0825, -0.0825, 0., 0.088];
    let d = [0.333, 0., 0.316, 0., 0.384, 0., 0.];
    let al = [
        0., -FRAC_PI_2, FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2, FRAC_PI_2,
    ];
    let mut t = Matrix4::<f64>::identity();
    for i in 0..7 {
        t = t * rx(al[i]) * tx(a[i]) * rz(q[i]) * tz(d[i]);
    }
    pose_of(&(t * tz(0.107)))
}

fn planar_closed_form(q: &[f64]) -> Pose {
    let (a, b) = (q[0], q[0] + q[1]);
    let c = b + q[2];
    let p = Vector3::new(
        0.5 * a.cos() + 0.4 * b.cos() + 0.3 * c.cos(),
        0.5 * a.sin() + 0.4 * b.sin() + 0.3 * c.sin(),
        0.,
    );
    (p, UnitQuaternion::from_axis_angle(&Vector3::z_axis(), c))
}

fn check(chain: &Chain, reference: fn(&[f64]) -> Pose) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let n = chain.dof();
    let mut j = vec![Vector3::zeros(); n];
    let mut pj = vec![Vector6::zeros(); n];
    let (mut worst_fk, mut worst_j) = (0.0f64, 0.0f64);
    let (mut worst_rot, mut worst_pj) = (0.0f64, 0.0f64);
    // The constant rotation from the DH frame to the description's tip frame.
    let zero = vec![0.0; n];
    let offset = reference(&zero).1.inverse() * chain.orientation(&zero);
    for _ in 0..500 {
        let q: Vec<f64> = chain
            .joints
            .iter()
            .map(|jt| {
                let (lo, hi) = (jt.limit.lower.max(-4.0), jt.limit.upper.min(4.0));
                rng.random_range(lo..hi)
            })
            .collect();
        let (p_ref, r_ref) = reference(&q);
        worst_fk = worst_fk.max((chain.forward(&q) - p_ref).norm());
        worst_rot = worst_rot.max(so3::error(&(r_ref * offset), &chain.orientation(&q)).norm());
        chain.jacobian_into(&q, &mut j);
        chain.pose_jacobian_into(&q, &mut pj);
        for i in 0..n {
            let h = 1e-6;
            let (mut up, mut down) = (q.clone(), q.clone());
            up[i] += h;
            down[i] -= h;
            let fd = (chain.forward(&up) - chain.forward(&down)) / (2.0 * h);
            worst_j = worst_j.max((j[i] - fd).norm());
            // The angular velocity, from the two orientations either side.
            let w = so3::error(&chain.orientation(&up), &chain.orientation(&down)) / (2.0 * h);
            let fd6 = Vector6::new(fd.x, fd.y, fd.z, w.x, w.y, w.z);
            worst_pj = worst_pj.max((pj[i] - fd6).norm());
        }
    }
    assert!(
        worst_rot < 1e-9,
        "{}: orientation off by {worst_rot} rad",
        chain.tip
    );
    assert!(
        worst_pj < 1e-9,
        "{}: pose Jacobian off by {worst_pj}",
        chain.tip
    );
    assert!(
        worst_fk < 1e-9,
        "{}: forward kinematics off by {worst_fk}",
        chain.tip
    );
    assert!(worst_j < 1e-9, "{}: Jacobian off by {worst_j}", chain.tip);
}

#[test]
fn ur5e_matches_its_dh_parameters() {
    let c = robot("ur5e.urdf", "tool0");
    assert_eq!((c.base.as_str(), c.dof()), ("base_link", 6));
    assert_eq!(c.joints[0].name, "shoulder_pan_joint");
    check(&c, ur5e_dh);
}

#[test]
fn panda_matches_its_dh_parameters() {
    let c = robot("panda.urdf", "panda_link8");
    assert_eq!((c.base.as_str(), c.dof()), ("panda_link0", 7));
    assert_eq!(c.joints[3].limit.upper, -0.0698);
    check(&c, panda_dh);
}

#[test]
fn the_planar_arm_matches_its_closed_form() {
    let c = robot("planar3r.urdf", "tool");
    assert_eq!(c.dof(), 3);
    check(&c, planar_closed_form);
}

#[test]
fn a_chain_may_end_at_any_link_and_start_at_any_ancestor() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../robots/ur5e.urdf");
    let c = chain_from_file(&path, Some("upper_arm_link"), "wrist_1_link").unwrap();
    let names: Vec<&str> = c.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["elbow_joint", "wrist_1_joint"]);
}

const TWO_LINKS: &str = r#"<robot name="r">
  <link name="a"/><link name="b"/><link name="c"/>
  <joint name="j1" type="TYPE"><parent link="a"/><child link="b"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1"/></joint>
  EXTRA
</robot>"#;

fn bad(kind: &str, extra: &str, base: Option<&str>, tip: &str) -> String {
    let xml = TWO_LINKS.replace("TYPE", kind).replace("EXTRA", extra);
    chain_from_str(&xml, base, tip).unwrap_err().to_string()
}

#[test]
fn bad_descriptions_are_errors_that_name_the_element() {
    let e = bad("revolute", "", None, "nowhere");
    assert!(
        e.contains("tip link `nowhere`") && e.contains("a, b, c"),
        "{e}"
    );
    let e = bad("planar", "", Some("a"), "b");
    assert!(e.contains("joint `j1`") && e.contains("Planar"), "{e}");
    let e = bad(
        "revolute",
        r#"<joint name="j2" type="fixed"><parent link="c"/><child link="b"/></joint>"#,
        Some("a"),
        "b",
    );
    assert!(e.contains("link `b`") && e.contains("loop"), "{e}");
    let e = bad("revolute", "", Some("a"), "c");
    assert!(
        e.contains("no chain from base link `a` to tip link `c`"),
        "{e}"
    );
    let e = bad("revolute", "", None, "b");
    assert!(e.contains("2 root links"), "{e}");
    let e = bad("fixed", "", Some("a"), "b");
    assert!(e.contains("no moving joint"), "{e}");
    let e = bad(
        "revolute",
        r#"<joint name="j2" type="prismatic"><parent link="b"/><child link="c"/>
           <axis xyz="0 0 0"/><limit lower="0" upper="1" velocity="1"/></joint>"#,
        Some("a"),
        "c",
    );
    assert!(e.contains("joint `j2` has a zero axis"), "{e}");
    let e = chain_from_str("<robot", None, "b").unwrap_err().to_string();
    assert!(e.starts_with("not a URDF"), "{e}");
}

/// The youBot as a URDF (base as three joints) is today's closed-form `youbot` model.
#[test]
fn the_youbot_urdf_is_the_youbot_model() {
    use jservo_model::{Kinematics, Youbot, YoubotQ};
    let c = robot("youbot.urdf", "tip_link");
    assert_eq!(c.dof(), 8);
    let model = Youbot::urdf();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut cols = vec![Vector3::zeros(); 8];
    let (mut fk, mut jac) = (0.0f64, 0.0f64);
    for _ in 0..500 {
        let q: Vec<f64> = (0..8)
            .map(|i| {
                let l = model.limits()[i];
                rng.random_range(l.lower.max(-2.0)..l.upper.min(2.0))
            })
            .collect();
        let qv = YoubotQ::from_column_slice(&q);
        fk = fk.max((c.forward(&q) - model.forward(&qv)).norm());
        c.jacobian_into(&q, &mut cols);
        let j = model.jacobian(&qv);
        for (i, col) in cols.iter().enumerate() {
            jac = jac.max((col - j.column(i)).norm());
        }
    }
    assert!(fk < 1e-9 && jac < 1e-9, "forward {fk}, Jacobian {jac}");
    for (i, l) in model.limits().iter().enumerate().skip(3) {
        assert!(
            (c.joints[i].limit.lower - l.lower).abs() < 1e-12,
            "joint {i}"
        );
        assert!(
            (c.joints[i].limit.upper - l.upper).abs() < 1e-12,
            "joint {i}"
        );
    }
    assert!((c.forward(&[0.0; 8]) - Vector3::new(0.198, 0.0, 0.581)).norm() < 1e-12);
}

/// The pose task's orientation coordinates (the rotation vector from a reference
/// orientation): their Jacobian from the geometric angular rows matches central differences
/// of the coordinates themselves, on the Panda, up to 2.5 rad from the reference.
#[test]
fn the_orientation_chart_has_the_jacobian_it_claims() {
    use jservo_model::chain::ChainModel;
    use jservo_model::Kinematics;
    use nalgebra::SVector;
    let model = ChainModel::<7>::new(robot("panda.urdf", "panda_link8"), "panda").unwrap();
    let q0 = SVector::<f64, 7>::from([0.0, -0.3, 0.0, -2.0, 0.0, 1.9, 0.8]);
    let chart = so3::Chart::new(model.orientation(&q0).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut farthest: f64 = 0.0;
    for _ in 0..200 {
        let q = q0 + SVector::<f64, 7>::from_fn(|_, _| rng.random_range(-1.0..1.0));
        let o = chart.coords(&model.orientation(&q).unwrap());
        if o.norm() > 2.5 {
            continue;
        }
        farthest = farthest.max(o.norm());
        let j = chart.jacobian(&o, &model.angular_jacobian(&q).unwrap());
        for i in 0..7 {
            let h = 1e-6;
            let (mut up, mut down) = (q, q);
            up[i] += h;
            down[i] -= h;
            let fd = (chart.coords(&model.orientation(&up).unwrap())
                - chart.coords(&model.orientation(&down).unwrap()))
                / (2.0 * h);
            assert!((j.column(i) - fd).norm() < 1e-8, "{q:?} joint {i}: {fd:?}");
        }
    }
    assert!(
        farthest > 1.0,
        "the poses reached far from the reference: {farthest}"
    );
}

/// Hostile descriptions end at once with the reason: nesting far past any URDF's (which
/// overflowed the stack of every process that loaded it), non-finite or absurd numbers on the
/// path (each joint named), a file past the size limit, and a file of many joints off the
/// path, which is checked in linear time.
#[test]
fn hostile_descriptions_are_refused_at_load() {
    let deep = format!(
        "<robot name=\"r\">{}{}</robot>",
        "<a>".repeat(100_000),
        "</a>".repeat(100_000)
    );
    let e = chain_from_str(&deep, None, "b").unwrap_err().to_string();
    assert!(e.contains("nested more than 32 deep (line 1)"), "{e}");
    assert_eq!(
        jservo_urdf::nesting_depth(r#"<robot a="<x>"><!-- <b> --><link name="a"/><c></c></robot>"#)
            .unwrap(),
        2
    );
    for (extra, says) in [
        (
            r#"<origin xyz="nan 0 0"/>"#,
            "joint `j1`: <origin xyz> [NaN, 0.0, 0.0]",
        ),
        (r#"<origin xyz="0 0 1e300"/>"#, "within ±100 m"),
        (r#"<origin rpy="0 inf 0"/>"#, "joint `j1`: <origin rpy>"),
    ] {
        let xml = TWO_LINKS
            .replace("TYPE", "revolute")
            .replace("<axis", &format!("{extra}<axis"))
            .replace("EXTRA", "");
        let e = chain_from_str(&xml, Some("a"), "b")
            .unwrap_err()
            .to_string();
        assert!(e.contains(says), "{extra}: {e}");
    }
    let xml = TWO_LINKS
        .replace("TYPE", "revolute")
        .replace("velocity=\"1\"", "velocity=\"1e9\"")
        .replace("EXTRA", "");
    let e = chain_from_str(&xml, Some("a"), "b")
        .unwrap_err()
        .to_string();
    assert!(e.contains("<limit velocity> 1000000000"), "{e}");
    // Namespaces the XML reader cannot print back made it panic (found by fuzzing): now an
    // error like any other.
    for odd in [
        r#"<robot name="r" xmlns="x"><link name="a" :ink="d"/></robot>"#,
        r#"<robot name="r"><link name="a" p:q="d"/></robot>"#,
    ] {
        let e = chain_from_str(odd, None, "a").unwrap_err().to_string();
        assert!(e.starts_with("not a URDF"), "{odd}: {e}");
    }
    // Two <limit>s on one joint (as the maker's youBot gives its wheels): named, with the fix.
    let dup = r#"<robot name="r"><link name="a"/><link name="tip"/>
        <joint name="wheel_joint_fl" type="continuous"><parent link="a"/><child link="tip"/>
        <limit effort="30" velocity="10"/><origin xyz="0 0 0"/><limit effort="30" velocity="10"/>
        </joint></robot>"#;
    let e = chain_from_str(dup, None, "tip").unwrap_err().to_string();
    assert!(
        e.contains("joint `wheel_joint_fl` has 2 <limit> elements") && e.contains("keep one"),
        "{e}"
    );
    let huge = " ".repeat(5 << 20);
    let e = chain_from_str(&huge, None, "b").unwrap_err().to_string();
    assert!(
        e.contains("more than a robot description may be (4 MiB)"),
        "{e}"
    );
    // 20,000 joints off the path: linear checks, so this is quick.
    let mut many = String::from(r#"<robot name="r"><link name="a"/><link name="b"/>"#);
    for i in 0..20_000 {
        many += &format!(
            r#"<link name="x{i}"/><joint name="f{i}" type="fixed"><parent link="a"/><child link="x{i}"/></joint>"#
        );
    }
    many += r#"<joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
        <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1"/></joint></robot>"#;
    let c = chain_from_str(&many, Some("a"), "b").unwrap();
    assert_eq!(c.dof(), 1);
    let e = chain_from_str(&many, Some("a"), "nowhere")
        .unwrap_err()
        .to_string();
    assert!(e.contains("…") && e.len() < 1000, "{e}");
}

/// The maker's youBot, computed here from the maker's own numbers (mas-group
/// `youbot_description`: each joint's origin `xyz` and `rpy`, its axis and its angle
/// `q_urdf = c + s·q` as `robots/youbot.urdf.xacro` and `urdf/youbot_arm/arm.urdf.xacro` give
/// them), with nalgebra's isometries and none of jservo's chain code: both the closed-form
/// `youbot` model and `plant/robots/youbot.urdf` are that chain, to 1e-9 m at 500 poses, and
/// their joint-1 range is the maker's.
#[test]
fn the_youbot_is_the_makers_chain() {
    use jservo_model::{Kinematics, Youbot, YoubotQ};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    let deg = f64::to_radians;
    // One URDF joint: its origin (xyz, rpy), then a turn of `angle` about `axis`.
    let joint = |xyz: [f64; 3], rpy: [f64; 3], axis: Vector3<f64>, angle: f64| {
        Isometry3::from_parts(
            Translation3::new(xyz[0], xyz[1], xyz[2]),
            UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        ) * UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle)
    };
    let (z, y) = (Vector3::z(), Vector3::y());
    let maker = |q: &[f64]| -> Vector3<f64> {
        // q_urdf = c + s·q (the candle is q = 0).
        let c = [170.0, 65.0, -146.0, 102.5, 167.5].map(deg);
        let s = [-1.0, 1.0, 1.0, 1.0, -1.0];
        let u: Vec<f64> = (0..5).map(|i| c[i] + s[i] * q[3 + i]).collect();
        let base = Isometry3::from_parts(
            Translation3::new(q[0], q[1], 0.0),
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(z), q[2]),
        );
        let t = base
            * joint([0.143, 0.0, 0.046], [0.0; 3], z, 0.0)
            * joint([0.024, 0.0, 0.096], [0.0, 0.0, deg(170.0)], -z, u[0])
            * joint([0.033, 0.0, 0.019], [0.0, deg(-65.0), 0.0], y, u[1])
            * joint([0.0, 0.0, 0.155], [0.0, deg(146.0), 0.0], y, u[2])
            * joint([0.0, 0.0, 0.135], [0.0, deg(-102.5), 0.0], y, u[3])
            * joint([-0.002, 0.0, 0.130], [0.0, 0.0, deg(167.5)], -z, u[4]);
        t.translation.vector
    };
    let chain = robot("youbot.urdf", "tip_link");
    let model = Youbot::urdf();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut worst_model, mut worst_urdf) = (0.0f64, 0.0f64);
    for _ in 0..500 {
        let q: Vec<f64> = (0..8)
            .map(|i| {
                let l = model.limits()[i];
                rng.random_range(l.lower.max(-2.0)..l.upper.min(2.0))
            })
            .collect();
        let want = maker(&q);
        worst_model =
            worst_model.max((model.forward(&YoubotQ::from_column_slice(&q)) - want).norm());
        worst_urdf = worst_urdf.max((chain.forward(&q) - want).norm());
    }
    assert!(
        worst_model < 1e-9 && worst_urdf < 1e-9,
        "model {worst_model}, URDF {worst_urdf}"
    );
    // The maker's range for joint 1: [0, 338°] of q_urdf = 170° − q1.
    let l = model.limits()[3];
    assert!((l.lower - deg(170.0 - 338.0)).abs() < 1e-12 && (l.upper - deg(170.0)).abs() < 1e-12);
    assert!((chain.joints[3].limit.lower - l.lower).abs() < 1e-12);
    assert!((chain.joints[3].limit.upper - l.upper).abs() < 1e-12);
}
