//! The Franka Control Interface (FCI) protocol, robot server version 10 (the FR3 with
//! libfranka ≥ 0.18), for `jservo-plant franka`.
//!
//! - [`wire`]: the messages as bytes, both ways: the TCP command channel's requests and
//!   replies, the 1 kHz UDP robot state (1377 bytes) and robot command (371 bytes). Pure: no
//!   I/O, no clock, no allocation.
//! - [`intake`]: which datagrams are the robot's next state (sender, size, number), and
//!   counts of the rest. Pure.
//! - [`motion`]: the velocity stream the robot accepts (velocity, acceleration and jerk
//!   limits, the FR3's position-based velocity bounds). Pure.
//! - [`session`]: the TCP command session (connect with the version check, set collision
//!   behaviour, start and stop a joint-velocity motion, error recovery) over `std::net`.
//!
//! Written from Franka's public layouts (`libfranka-common`,
//! `include/research_interface/robot/{service_types.h, rbk_types.h, error.h}`) and not taken
//! from a client crate: `franka-rs` 0.4.0 speaks the same version but runs the loop itself,
//! libfranka's way (a blocking `control` with a callback, its own rate limiter, filter and
//! scheduling), and ends a motion on the first datagram of a wrong size. The adapter needs the
//! opposite: its own 1 kHz loop, and every malformed, stale or duplicate datagram counted and
//! answered with a safe stop it chooses.
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod intake;
pub mod motion;
pub mod session;
pub mod wire;
