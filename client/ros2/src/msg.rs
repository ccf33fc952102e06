//! The ROS 2 messages the bridge speaks, as the CDR their DDS types are: each struct's fields in
//! the order of its `.msg` file, with the DDS type name every ROS 2 middleware gives it
//! (`pkg/msg/T` is `pkg::msg::dds_::T_`). Serialised by rustdds's CDR serializer, so the
//! bytes are what rclcpp and Cyclone DDS read.

use serde::{Deserialize, Serialize};

/// A message type with its DDS type name.
pub trait Message:
    Serialize + for<'de> Deserialize<'de> + Clone + std::fmt::Debug + 'static
{
    /// `pkg::msg::dds_::T_`.
    const TYPE: &'static str;
}

macro_rules! message {
    ($t:ident, $name:literal) => {
        impl Message for $t {
            const TYPE: &'static str = $name;
        }
    };
}

/// `builtin_interfaces/Time`: seconds and nanoseconds, on the sender's clock (ROS time is Unix
/// time unless a simulation clock is in use).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, 0 to 999 999 999.
    pub nanosec: u32,
}

impl Time {
    /// The time `unix_s` seconds after the epoch (before 1970 or after 2106: clamped).
    pub fn from_secs(unix_s: f64) -> Time {
        let s = unix_s.clamp(0.0, i32::MAX as f64);
        let sec = s.floor();
        Time {
            sec: sec as i32,
            nanosec: (((s - sec) * 1e9) as u32).min(999_999_999),
        }
    }

    /// As seconds.
    pub fn secs(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
}

/// `std_msgs/Header`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct Header {
    /// When the data was taken.
    pub stamp: Time,
    /// The frame it is in.
    pub frame_id: String,
}
message!(Header, "std_msgs::msg::dds_::Header_");

/// `sensor_msgs/JointState`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad or m.
    pub position: Vec<f64>,
    /// Rates, rad/s or m/s.
    pub velocity: Vec<f64>,
    /// Efforts (none here).
    pub effort: Vec<f64>,
}
message!(JointState, "sensor_msgs::msg::dds_::JointState_");

/// `geometry_msgs/Point`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct Point {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

impl Point {
    /// As an array.
    pub fn xyz(&self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }

    /// From an array.
    pub fn of([x, y, z]: [f64; 3]) -> Point {
        Point { x, y, z }
    }
}

/// `geometry_msgs/Vector3` has the same layout as a point.
pub type Vector3 = Point;

/// `geometry_msgs/Quaternion`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Quaternion {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Quaternion {
    /// As `[x, y, z, w]`.
    pub fn xyzw(&self) -> [f64; 4] {
        [self.x, self.y, self.z, self.w]
    }
}

/// `geometry_msgs/Pose`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseStamped`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}
message!(PoseStamped, "geometry_msgs::msg::dds_::PoseStamped_");

/// `geometry_msgs/PointStamped`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct PointStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The point.
    pub point: Point,
}
message!(PointStamped, "geometry_msgs::msg::dds_::PointStamped_");

/// `geometry_msgs/Twist`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct Twist {
    /// m/s.
    pub linear: Vector3,
    /// rad/s.
    pub angular: Vector3,
}

/// `geometry_msgs/TwistStamped`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct TwistStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The twist.
    pub twist: Twist,
}
message!(TwistStamped, "geometry_msgs::msg::dds_::TwistStamped_");

/// `std_msgs/MultiArrayDimension`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct MultiArrayDimension {
    /// What the dimension is.
    pub label: String,
    /// Its size.
    pub size: u32,
    /// Its stride (the size of this dimension times those after it).
    pub stride: u32,
}

/// `std_msgs/MultiArrayLayout`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct MultiArrayLayout {
    /// The dimensions, outermost first.
    pub dim: Vec<MultiArrayDimension>,
    /// Where the data starts.
    pub data_offset: u32,
}

/// `std_msgs/Float64MultiArray`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct Float64MultiArray {
    /// The layout.
    pub layout: MultiArrayLayout,
    /// The numbers.
    pub data: Vec<f64>,
}
message!(Float64MultiArray, "std_msgs::msg::dds_::Float64MultiArray_");

/// `std_msgs/Int8`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct Int8 {
    /// The number.
    pub data: i8,
}
message!(Int8, "std_msgs::msg::dds_::Int8_");

/// `std_msgs/Bool`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct Bool {
    /// The value.
    pub data: bool,
}
message!(Bool, "std_msgs::msg::dds_::Bool_");

/// `std_msgs/Empty`: DDS has no empty structs, so every ROS 2 middleware gives it one byte.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Default)]
pub struct Empty {
    /// Always 0.
    pub structure_needs_at_least_one_member: u8,
}
message!(Empty, "std_msgs::msg::dds_::Empty_");

/// `diagnostic_msgs/KeyValue`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct KeyValue {
    /// The key.
    pub key: String,
    /// The value, as text.
    pub value: String,
}

/// `diagnostic_msgs/DiagnosticStatus`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct DiagnosticStatus {
    /// [`diagnostic_level`].
    pub level: u8,
    /// What is described.
    pub name: String,
    /// One line.
    pub message: String,
    /// The hardware's id.
    pub hardware_id: String,
    /// The figures.
    pub values: Vec<KeyValue>,
}

/// `DiagnosticStatus` levels.
pub mod diagnostic_level {
    /// Fine.
    pub const OK: u8 = 0;
    /// Works, with a warning.
    pub const WARN: u8 = 1;
    /// Does not work.
    pub const ERROR: u8 = 2;
    /// No data.
    pub const STALE: u8 = 3;
}

/// `diagnostic_msgs/DiagnosticArray`.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
pub struct DiagnosticArray {
    /// Stamp.
    pub header: Header,
    /// One status per part.
    pub status: Vec<DiagnosticStatus>,
}
message!(
    DiagnosticArray,
    "diagnostic_msgs::msg::dds_::DiagnosticArray_"
);

/// An entity id of the ROS graph (`rmw_dds_common/Gid`): a DDS GUID's 16 bytes, in the size
/// of the distribution's wire format.
pub trait Gid:
    Serialize + for<'de> Deserialize<'de> + Clone + Copy + std::fmt::Debug + PartialEq + Send + 'static
{
    /// The id of the entity with this GUID.
    fn of(guid: [u8; 16]) -> Self;
}

/// `rmw_dds_common/Gid` from Iron on: `uint8[16]`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct Gid16(pub [u8; 16]);

impl Gid for Gid16 {
    fn of(guid: [u8; 16]) -> Self {
        Gid16(guid)
    }
}

/// `rmw_dds_common/Gid` up to Humble: `char[24]`, the GUID's 16 bytes and 8 zeros.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct Gid24(pub [u8; 24]);

impl Gid for Gid24 {
    fn of(guid: [u8; 16]) -> Self {
        let mut g = [0; 24];
        g[..16].copy_from_slice(&guid);
        Gid24(g)
    }
}

/// `rmw_dds_common/NodeEntitiesInfo`: a node and the readers and writers it has.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct NodeEntitiesInfo<G> {
    /// `/jservo`.
    pub node_namespace: String,
    /// `fr3`.
    pub node_name: String,
    /// Its readers (subscriptions).
    pub reader_gid_seq: Vec<G>,
    /// Its writers (publishers).
    pub writer_gid_seq: Vec<G>,
}

/// `rmw_dds_common/ParticipantEntitiesInfo`, on the DDS topic `ros_discovery_info`: the nodes
/// a participant holds (what `ros2 node list` and `ros2 node info` read).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct ParticipantEntitiesInfo<G> {
    /// The participant.
    pub gid: G,
    /// Its nodes.
    pub node_entities_info_seq: Vec<NodeEntitiesInfo<G>>,
}

impl Message for ParticipantEntitiesInfo<Gid16> {
    const TYPE: &'static str = PARTICIPANT_ENTITIES_INFO;
}
impl Message for ParticipantEntitiesInfo<Gid24> {
    const TYPE: &'static str = PARTICIPANT_ENTITIES_INFO;
}

const PARTICIPANT_ENTITIES_INFO: &str = "rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_";

#[cfg(test)]
mod tests {
    use super::*;
    use rustdds::no_key::SerializerAdapter;
    use rustdds::CDRSerializerAdapter;

    fn cdr<T: Message>(v: &T) -> Vec<u8> {
        CDRSerializerAdapter::<T>::to_bytes(v).unwrap().to_vec()
    }

    fn info<G: Gid>() -> ParticipantEntitiesInfo<G> {
        let guid: [u8; 16] = std::array::from_fn(|i| i as u8 + 1);
        ParticipantEntitiesInfo {
            gid: G::of(guid),
            node_entities_info_seq: vec![NodeEntitiesInfo {
                node_namespace: "/jservo".into(),
                node_name: "fr3".into(),
                reader_gid_seq: vec![G::of([7; 16])],
                writer_gid_seq: vec![G::of([8; 16]), G::of([9; 16])],
            }],
        }
    }

    #[test]
    fn graph_ids_are_fixed_arrays_of_the_distributions_size() {
        // gid, then one node: its two strings (length, bytes, NUL), one reader, two writers.
        let strings = (4 + 8) + (4 + 4);
        for (bytes, id) in [(cdr(&info::<Gid24>()), 24), (cdr(&info::<Gid16>()), 16)] {
            assert_eq!(
                bytes.len(),
                id + 4 + strings + (4 + id) + (4 + 2 * id),
                "{id}"
            );
            assert_eq!(
                &bytes[..16],
                &std::array::from_fn::<u8, 16, _>(|i| i as u8 + 1)
            );
            assert!(
                bytes[16..id].iter().all(|b| *b == 0),
                "{id}: zeros after the GUID"
            );
            // The node count, little-endian, right after the id.
            assert_eq!(bytes[id..id + 4], [1, 0, 0, 0]);
            assert_eq!(&bytes[id + 8..id + 16], b"/jservo\0");
        }
    }
}
