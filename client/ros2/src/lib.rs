//! jservo on a ROS 2 graph over DDS, with no ROS installation: the messages as their DDS types
//! ([`msg`]), the names and QoS on the wire and one participant's readers and writers
//! ([`graph`], over rustdds), and the bridge's rules, pure ([`bridge`]): what the daemon's
//! status becomes on the graph, and what the graph may ask of the daemon. `jservo ros2` is the
//! process around them.
#![warn(missing_docs)]

pub mod bridge;
pub mod graph;
pub mod msg;
