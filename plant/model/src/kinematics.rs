//! Kinematic models: forward kinematics and the analytic 3×n position Jacobian of a robot tip.
//!
//! Pure maths: no I/O, no allocation after construction. The youBot models follow
//! `docs/youbot.md` exactly: `q = [x, y, phi, q1, q2, q3, q4, q5]`, arm zero = candle,
//! `q2..q4` positive tilt the arm towards the base's +x.

use std::fmt;
use std::str::FromStr;

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector3};

/// Number of joints of the youBot: 3 base DOF + 5 arm joints.
pub const YOUBOT_DOF: usize = 8;

/// Joint positions of a youBot.
pub type YoubotQ = SVector<f64, YOUBOT_DOF>;
/// A vector of `N` joints' positions or rates (m or rad each, in joint-vector order).
pub type JointVector<const N: usize> = SVector<f64, N>;

/// A joint's position range, in metres or radians. Unbounded joints use infinities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimit {
    /// Smallest allowed position.
    pub lower: f64,
    /// Largest allowed position.
    pub upper: f64,
}

impl JointLimit {
    /// A joint without limits (the holonomic base).
    pub const FREE: JointLimit = JointLimit {
        lower: f64::NEG_INFINITY,
        upper: f64::INFINITY,
    };

    /// Symmetric limit given in degrees.
    const fn deg(lower: f64, upper: f64) -> JointLimit {
        JointLimit {
            lower: lower * std::f64::consts::PI / 180.0,
            upper: upper * std::f64::consts::PI / 180.0,
        }
    }

    /// `value` clamped into the range.
    pub fn clamp(&self, value: f64) -> f64 {
        value.clamp(self.lower, self.upper)
    }

    /// Whether `value` lies inside the range (limits included).
    pub fn contains(&self, value: f64) -> bool {
        value >= self.lower && value <= self.upper
    }
}

/// An n-DOF robot whose task-space output is a 3-D tip position.
pub trait Kinematics<const N: usize>: Send + Sync {
    /// Short model name (`youbot-paper`, ...).
    fn name(&self) -> &'static str;
    /// Joint names, in joint-vector order.
    fn joint_names(&self) -> &[&'static str; N];
    /// Each joint's position unit, `rad` (turns) or `m` (translates), in joint-vector order.
    fn joint_units(&self) -> [&'static str; N] {
        ["rad"; N]
    }
    /// Joint position limits, in joint-vector order.
    fn limits(&self) -> &[JointLimit; N];
    /// Largest joint speed the drives reach, m/s or rad/s, in joint-vector order.
    fn velocity_limits(&self) -> [f64; N] {
        [f64::INFINITY; N]
    }
    /// Largest joint acceleration the drives reach, m/s² or rad/s², in joint-vector order.
    fn acceleration_limits(&self) -> [f64; N] {
        [f64::INFINITY; N]
    }
    /// A comfortable posture for the redundant joints to drift back to, and which joints take
    /// part (weight 0: free, e.g. a mobile base); none by default.
    fn posture(&self) -> ([f64; N], [f64; N]) {
        ([0.0; N], [0.0; N])
    }
    /// Tip position in the world frame.
    fn forward(&self, q: &SVector<f64, N>) -> Vector3<f64>;
    /// Position Jacobian `∂p/∂q` (rows x, y, z), analytic.
    fn jacobian(&self, q: &SVector<f64, N>) -> SMatrix<f64, 3, N>;
    /// Both at once (a model may share the work between them: the youBot's trigonometry).
    fn forward_and_jacobian(&self, q: &SVector<f64, N>) -> (Vector3<f64>, SMatrix<f64, 3, N>) {
        (self.forward(q), self.jacobian(q))
    }
    /// The tip's orientation in the world frame, if the model knows it (None: a model of
    /// the position only, like the closed-form youBot's).
    fn orientation(&self, _q: &SVector<f64, N>) -> Option<UnitQuaternion<f64>> {
        None
    }
    /// The angular rows of the geometric Jacobian, `ω = J_ω q̇` in the world frame, if the
    /// model knows the orientation.
    fn angular_jacobian(&self, _q: &SVector<f64, N>) -> Option<SMatrix<f64, 3, N>> {
        None
    }
}

/// The built-in kinematic models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModelKind {
    /// The chain that reproduces the paper's home tip `[0.143, 0, 0.648]` (z = 0 on the floor).
    YoubotPaper,
    /// The literal `youbot_description` URDF chain (z = 0 at `base_link`).
    Youbot,
}

impl ModelKind {
    /// Every built-in model, in the order `--help` lists them.
    pub const ALL: [ModelKind; 2] = [ModelKind::YoubotPaper, ModelKind::Youbot];
    /// The model used unless another is chosen: the one that reproduces the paper.
    pub const DEFAULT: ModelKind = ModelKind::YoubotPaper;
    /// Their command-line names, in the same order.
    pub const NAMES: [&'static str; 2] = ["youbot-paper", "youbot"];

    /// The model's command-line name.
    pub fn as_str(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The model's kinematics.
    pub fn build(self) -> Youbot {
        match self {
            ModelKind::YoubotPaper => Youbot::paper(),
            ModelKind::Youbot => Youbot::urdf(),
        }
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Error for an unknown model name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownModel(pub String);

impl fmt::Display for UnknownModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown model `{}` (expected one of: {})",
            self.0,
            ModelKind::NAMES.join(", ")
        )
    }
}

impl std::error::Error for UnknownModel {}

impl FromStr for ModelKind {
    type Err = UnknownModel;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ModelKind::ALL
            .into_iter()
            .find(|m| m.as_str() == s)
            .ok_or_else(|| UnknownModel(s.to_owned()))
    }
}

/// Geometric parameters of the closed-form youBot chain (see `docs/youbot.md`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YoubotParams {
    /// Height of the base frame above world z = 0.
    pub base_h: f64,
    /// Arm plate position in the base frame (x).
    pub mx: f64,
    /// Arm plate position in the base frame (y).
    pub my: f64,
    /// Arm plate position in the base frame (z).
    pub mz: f64,
    /// Offset of the joint-1 axis along base x from the arm plate.
    pub j1x: f64,
    /// Arm plate to joint 2, along joint-1 axis.
    pub d1: f64,
    /// Horizontal shoulder offset (joint 1 axis → joint 2 axis).
    pub a1: f64,
    /// Joint 2 → joint 3.
    pub a2: f64,
    /// Joint 3 → joint 4.
    pub a3: f64,
    /// Joint 4 → tip, along the stretched arm.
    pub d5: f64,
    /// Joint 4 → tip, across the stretched arm.
    pub e5: f64,
}

/// Joint names shared by both youBot models.
pub const YOUBOT_JOINT_NAMES: [&str; YOUBOT_DOF] = [
    "base_x", "base_y", "base_yaw", "arm_1", "arm_2", "arm_3", "arm_4", "arm_5",
];

/// Each joint's position unit: the base translates along x and y (m), everything else turns.
pub const YOUBOT_JOINT_UNITS: [&str; YOUBOT_DOF] =
    ["m", "m", "rad", "rad", "rad", "rad", "rad", "rad"];

/// Joint limits in the `q` convention (candle = 0), shared by both models. The maker's
/// description (mas-group `youbot_description`, `urdf/youbot_arm/arm.urdf.xacro` and
/// `limits.urdf.xacro`) gives each joint a range `[0, L]` in its own angle `q_urdf`, with the
/// candle at `c = [170, 65, -146, 102.5, 167.5]°` and `q = s·(q_urdf − c)`, `s = [-1, 1, 1, 1,
/// -1]`: joint 1's `[0, 338°]` is `q1 ∈ [-168°, +170°]`, joint 2's `[0, 155°]` is `[-65°,
/// +90°]`, and so on (`docs/youbot.md`).
pub const YOUBOT_LIMITS: [JointLimit; YOUBOT_DOF] = [
    JointLimit::FREE,
    JointLimit::FREE,
    JointLimit::FREE,
    JointLimit::deg(-168.0, 170.0),
    JointLimit::deg(-65.0, 90.0),
    JointLimit::deg(-151.0, 146.0),
    JointLimit::deg(-102.5, 102.5),
    JointLimit::deg(-167.5, 167.5),
];

/// Joint speed limits, m/s and rad/s: the base's 0.8 m/s is KUKA's figure for the omnidirectional
/// platform, its yaw rate our choice (a 0.5 m reach then sweeps at 0.75 m/s); every arm joint
/// 90°/s, KUKA's figure for the arm.
pub const YOUBOT_VELOCITY_LIMITS: [f64; YOUBOT_DOF] = [
    0.8,
    0.8,
    1.5,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
];

/// Joint acceleration limits, m/s² and rad/s² (our choice: KUKA gives none; the base's 1.5 m/s²
/// is what its wheels transmit without slipping on a smooth floor, the arm's 6 rad/s² reaches
/// full speed in a quarter second).
pub const YOUBOT_ACCELERATION_LIMITS: [f64; YOUBOT_DOF] = [1.5, 1.5, 3.0, 6.0, 6.0, 6.0, 6.0, 6.0];

/// The youBot's comfortable posture: the arm bent forward, the tip ~0.26 m above the floor at
/// ~0.3 m reach (the middle of the paper's working heights), far from every joint limit and
/// from the stretched arm's singularity.
pub const YOUBOT_POSTURE: [f64; YOUBOT_DOF] = [0.0, 0.0, 0.0, 0.0, 0.6, 1.2, 0.6, 0.0];
/// Which joints the posture holds: the arm's; the base (x, y, yaw) is free to go anywhere.
pub const YOUBOT_POSTURE_WEIGHTS: [f64; YOUBOT_DOF] = [0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];

/// A youBot kinematic model: holonomic base (x, y, yaw) carrying the 5-DOF arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Youbot {
    kind: ModelKind,
    /// The chain's geometry.
    pub params: YoubotParams,
}

impl Youbot {
    /// `youbot-paper`: home tip exactly `[0.143, 0, 0.648]`.
    pub fn paper() -> Youbot {
        Youbot {
            kind: ModelKind::YoubotPaper,
            params: YoubotParams {
                base_h: 0.084,
                mx: 0.143,
                my: 0.0,
                mz: 0.046,
                j1x: 0.0,
                d1: 0.115,
                a1: 0.0,
                a2: 0.155,
                a3: 0.135,
                d5: 0.113,
                e5: 0.0,
            },
        }
    }

    /// `youbot`: the maker's chain (mas-group `youbot_description`: the arm mounted at
    /// `(0.143, 0, 0.046)` on `base_link`, joint 1 `(0.024, 0, 0.096)` above that, joint 2
    /// `(0.033, 0, 0.019)` on, then 0.155, 0.135 and `(-0.002, 0, 0.130)` to `arm_link_5`, the
    /// tip); home tip `[0.198, 0, 0.581]` in `base_link` coordinates.
    pub fn urdf() -> Youbot {
        Youbot {
            kind: ModelKind::Youbot,
            params: YoubotParams {
                base_h: 0.0,
                mx: 0.143,
                my: 0.0,
                mz: 0.046,
                j1x: 0.024,
                d1: 0.115,
                a1: 0.033,
                a2: 0.155,
                a3: 0.135,
                d5: 0.130,
                e5: -0.002,
            },
        }
    }

    /// Which built-in model this is.
    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    /// Tip position in the arm's own frame (before the base pose), and the partial derivatives
    /// of that position with respect to the five arm joints.
    fn arm(&self, q: &YoubotQ) -> (Vector3<f64>, [Vector3<f64>; 5]) {
        let p = &self.params;
        let (s1, c1) = q[3].sin_cos();
        let (s2, c2) = q[4].sin_cos();
        let (s23, c23) = (q[4] + q[5]).sin_cos();
        let (s234, c234) = (q[4] + q[5] + q[6]).sin_cos();
        let r = p.a1 + p.a2 * s2 + p.a3 * s23 + p.d5 * s234 + p.e5 * c234;
        let h = p.base_h + p.mz + p.d1 + p.a2 * c2 + p.a3 * c23 + p.d5 * c234 - p.e5 * s234;
        let local = Vector3::new(p.mx + p.j1x + r * c1, p.my + r * s1, h);
        // ∂r/∂q_k and ∂h/∂q_k for q2..q4: each joint moves everything distal to it.
        let r4 = p.d5 * c234 - p.e5 * s234;
        let h4 = -p.d5 * s234 - p.e5 * c234;
        let r3 = r4 + p.a3 * c23;
        let h3 = h4 - p.a3 * s23;
        let r2 = r3 + p.a2 * c2;
        let h2 = h3 - p.a2 * s2;
        let d = [
            Vector3::new(-r * s1, r * c1, 0.0),
            Vector3::new(r2 * c1, r2 * s1, h2),
            Vector3::new(r3 * c1, r3 * s1, h3),
            Vector3::new(r4 * c1, r4 * s1, h4),
            Vector3::zeros(),
        ];
        (local, d)
    }
}

fn rot_z(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

impl Kinematics<YOUBOT_DOF> for Youbot {
    fn name(&self) -> &'static str {
        self.kind.as_str()
    }

    fn joint_names(&self) -> &[&'static str; YOUBOT_DOF] {
        &YOUBOT_JOINT_NAMES
    }

    fn joint_units(&self) -> [&'static str; YOUBOT_DOF] {
        YOUBOT_JOINT_UNITS
    }

    fn limits(&self) -> &[JointLimit; YOUBOT_DOF] {
        &YOUBOT_LIMITS
    }

    fn velocity_limits(&self) -> [f64; YOUBOT_DOF] {
        YOUBOT_VELOCITY_LIMITS
    }

    fn acceleration_limits(&self) -> [f64; YOUBOT_DOF] {
        YOUBOT_ACCELERATION_LIMITS
    }

    fn posture(&self) -> ([f64; YOUBOT_DOF], [f64; YOUBOT_DOF]) {
        (YOUBOT_POSTURE, YOUBOT_POSTURE_WEIGHTS)
    }

    fn forward(&self, q: &YoubotQ) -> Vector3<f64> {
        let (local, _) = self.arm(q);
        Vector3::new(q[0], q[1], 0.0) + rot_z(q[2]) * local
    }

    fn jacobian(&self, q: &YoubotQ) -> SMatrix<f64, 3, YOUBOT_DOF> {
        self.forward_and_jacobian(q).1
    }

    fn forward_and_jacobian(&self, q: &YoubotQ) -> (Vector3<f64>, SMatrix<f64, 3, YOUBOT_DOF>) {
        let (local, d) = self.arm(q);
        let rz = rot_z(q[2]);
        let (s, c) = (rz[(1, 0)], rz[(0, 0)]);
        let tip = Vector3::new(q[0], q[1], 0.0) + rz * local;
        let mut j = SMatrix::<f64, 3, YOUBOT_DOF>::zeros();
        j[(0, 0)] = 1.0;
        j[(1, 1)] = 1.0;
        j[(0, 2)] = -s * local.x - c * local.y;
        j[(1, 2)] = c * local.x - s * local.y;
        for (k, dk) in d.iter().enumerate() {
            j.set_column(3 + k, &(rz * dk));
        }
        (tip, j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent forward kinematics: the modified-DH chain of the kinematics notes, as 4×4
    /// homogeneous transforms.
    fn mdh_forward(m: &Youbot, q: &YoubotQ) -> Vector3<f64> {
        use nalgebra::Matrix4;
        use std::f64::consts::FRAC_PI_2;
        fn mdh(alpha: f64, a: f64, theta: f64, d: f64) -> Matrix4<f64> {
            let (sa, ca) = alpha.sin_cos();
            let (st, ct) = theta.sin_cos();
            Matrix4::new(
                ct,
                -st,
                0.0,
                a,
                st * ca,
                ct * ca,
                -sa,
                -sa * d,
                st * sa,
                ct * sa,
                ca,
                ca * d,
                0.0,
                0.0,
                0.0,
                1.0,
            )
        }
        let p = &m.params;
        let mut t = Matrix4::identity();
        t.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(q[0], q[1], 0.0));
        let mut yaw = Matrix4::identity();
        yaw.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot_z(q[2]));
        t *= yaw;
        let mut plate = Matrix4::identity();
        plate.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(
            p.mx + p.j1x,
            p.my,
            p.base_h + p.mz,
        ));
        t *= plate;
        t *= mdh(0.0, 0.0, q[3], p.d1);
        t *= mdh(-FRAC_PI_2, p.a1, q[4] - FRAC_PI_2, 0.0);
        t *= mdh(0.0, p.a2, q[5], 0.0);
        t *= mdh(0.0, p.a3, q[6] + FRAC_PI_2, 0.0);
        t *= mdh(FRAC_PI_2, p.e5, q[7], p.d5);
        Vector3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)])
    }

    /// A small deterministic generator (SplitMix64) so the tests need no RNG crate.
    struct Split(u64);
    impl Split {
        fn unit(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64
        }
        fn config(&mut self) -> YoubotQ {
            YoubotQ::from_fn(|i, _| {
                let l = YOUBOT_LIMITS[i];
                let (lo, hi) = if l.lower.is_finite() {
                    (l.lower, l.upper)
                } else {
                    (-3.0, 3.0)
                };
                lo + (hi - lo) * self.unit()
            })
        }
    }

    #[test]
    fn home_tips_match_the_notes() {
        let q = YoubotQ::zeros();
        let paper = Youbot::paper().forward(&q);
        assert!(
            (paper - Vector3::new(0.143, 0.0, 0.648)).norm() < 1e-12,
            "{paper}"
        );
        let urdf = Youbot::urdf().forward(&q);
        assert!(
            (urdf - Vector3::new(0.198, 0.0, 0.581)).norm() < 1e-12,
            "{urdf}"
        );
    }

    #[test]
    fn arm_horizontal_reference_values() {
        // q2 = 90°: the arm points straight forward at shoulder height.
        let mut q = YoubotQ::zeros();
        q[4] = std::f64::consts::FRAC_PI_2;
        let p = Youbot::paper().forward(&q);
        let want = Vector3::new(0.143 + 0.155 + 0.135 + 0.113, 0.0, 0.084 + 0.046 + 0.115);
        assert!((p - want).norm() < 1e-12, "{p}");
        // URDF chain: shoulder offsets 0.024 + 0.033, plate 0.046, tool 0.130 with a 0.002
        // sideways offset that now points down.
        let p = Youbot::urdf().forward(&q);
        let want = Vector3::new(
            0.143 + 0.024 + 0.033 + 0.155 + 0.135 + 0.130,
            0.0,
            0.046 + 0.115 + 0.002,
        );
        assert!((p - want).norm() < 1e-12, "{p}");
    }

    #[test]
    fn home_pose_is_singular_with_zero_z_row() {
        let j = Youbot::paper().jacobian(&YoubotQ::zeros());
        assert!(j.row(2).norm() < 1e-15);
        let sv = j.singular_values();
        let mut s: Vec<f64> = sv.iter().copied().collect();
        s.sort_by(|a, b| b.partial_cmp(a).unwrap());
        assert!((s[0] - 1.112).abs() < 2e-3, "{s:?}");
        assert!((s[1] - 1.010).abs() < 2e-3, "{s:?}");
        assert!(s[2] < 1e-12, "{s:?}");
    }

    #[test]
    fn signs_follow_the_conventions() {
        let m = Youbot::paper();
        let home = m.forward(&YoubotQ::zeros());
        // q2 positive tilts the arm forward (+x) and lowers the tip.
        let mut q = YoubotQ::zeros();
        q[4] = 0.3;
        let p = m.forward(&q);
        assert!(p.x > home.x && p.z < home.z);
        // q1 positive turns counter-clockwise: a forward-tilted arm swings towards +y.
        q[3] = 0.5;
        assert!(m.forward(&q).y > 0.0);
        // q5 does not move the tip; base yaw turns the whole arm about the base centre.
        let mut q5 = q;
        q5[7] = 1.0;
        assert_eq!(m.forward(&q5), m.forward(&q));
        let mut yaw = YoubotQ::zeros();
        yaw[2] = std::f64::consts::FRAC_PI_2;
        let p = m.forward(&yaw);
        assert!((p - Vector3::new(0.0, 0.143, 0.648)).norm() < 1e-12);
    }

    #[test]
    fn closed_form_matches_the_mdh_chain() {
        let mut rng = Split(7);
        for m in [Youbot::paper(), Youbot::urdf()] {
            for _ in 0..500 {
                let q = rng.config();
                let a = m.forward(&q);
                let b = mdh_forward(&m, &q);
                assert!((a - b).norm() < 1e-12, "{} q={q} {a} vs {b}", m.name());
            }
        }
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let mut rng = Split(11);
        for m in [Youbot::paper(), Youbot::urdf()] {
            for _ in 0..1000 {
                let q = rng.config();
                let j = m.jacobian(&q);
                let h = 1e-6;
                for c in 0..YOUBOT_DOF {
                    let mut qp = q;
                    let mut qm = q;
                    qp[c] += h;
                    qm[c] -= h;
                    let fd = (m.forward(&qp) - m.forward(&qm)) / (2.0 * h);
                    let err = (fd - j.column(c)).norm();
                    assert!(err < 1e-8, "{} column {c} q={q}: err {err}", m.name());
                }
                assert_eq!(j.column(7).norm(), 0.0);
            }
        }
    }

    #[test]
    #[allow(clippy::approx_constant)] // the table's rounded values, on purpose
    fn limits_are_the_documented_ones() {
        let l = &YOUBOT_LIMITS;
        assert!(l[0].contains(1e9) && l[2].contains(-1e9));
        let close = |a: f64, b: f64| (a - b).abs() < 1e-4;
        assert!(close(l[3].lower, -2.9322) && close(l[3].upper, 2.9671));
        assert!(close(l[4].lower, -1.1345) && close(l[4].upper, 1.5708));
        assert!(close(l[5].lower, -2.6354) && close(l[5].upper, 2.5482));
        assert!(close(l[6].lower, -1.7890) && close(l[6].upper, 1.7890));
        assert!(close(l[7].lower, -2.9234) && close(l[7].upper, 2.9234));
        assert_eq!(l[4].clamp(2.0), l[4].upper);
        assert!(!l[4].contains(-1.2));
    }

    #[test]
    fn model_names_round_trip() {
        for m in ModelKind::ALL {
            assert_eq!(m.as_str().parse::<ModelKind>().unwrap(), m);
            assert_eq!(m.build().name(), m.as_str());
        }
        assert!("kuka".parse::<ModelKind>().is_err());
    }
}
