//! Which datagrams on the state port are the robot's next state: [`Intake`] checks each one
//! (its sender, its size, its number) and counts what it refuses. Pure: the socket is the
//! caller's.
//!
//! The robot numbers its states (`message_id`, one per cycle) and sends them from its own
//! address. A datagram from elsewhere, of another size, or not newer than the last state
//! taken (a duplicate, or one overtaken in the network) is skipped and counted; a number
//! that jumps counts the states between as lost. None of them stops the motion by itself:
//! the next good state is answered as usual, and the robot's own
//! `control_command_success_rate` says what the skipped cycles cost.

use std::net::SocketAddr;

use crate::wire::{self, RobotState, STATE_LEN};

/// What the intake refused so far.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct IntakeCounts {
    /// States taken.
    pub taken: u64,
    /// Datagrams from another address than the robot's.
    pub foreign: u64,
    /// Datagrams of another size than a state's (truncated or oversized), or that do not
    /// decode.
    pub malformed: u64,
    /// States not newer than the last taken: duplicates and reordered ones.
    pub stale: u64,
    /// States the robot numbered that never came.
    pub lost: u64,
}

/// The check; see the module documentation.
#[derive(Debug, Clone)]
pub struct Intake {
    robot: SocketAddr,
    last_id: u64,
    counts: IntakeCounts,
}

impl Intake {
    /// An intake for the robot sending from `robot`, whose last state taken is `last_id`.
    pub fn new(robot: SocketAddr, last_id: u64) -> Intake {
        Intake {
            robot,
            last_id,
            counts: IntakeCounts::default(),
        }
    }

    /// The counts so far.
    pub fn counts(&self) -> IntakeCounts {
        self.counts
    }

    /// The state in `datagram` from `from`, if it is the robot's next one (else counted).
    /// `datagram` is what was received into a buffer one byte longer than a state, so that
    /// an oversized datagram shows as one.
    pub fn take(&mut self, datagram: &[u8], from: SocketAddr) -> Option<RobotState> {
        if from != self.robot {
            self.counts.foreign += 1;
            return None;
        }
        if datagram.len() != STATE_LEN {
            self.counts.malformed += 1;
            return None;
        }
        let Ok(s) = wire::decode_state(datagram) else {
            self.counts.malformed += 1;
            return None;
        };
        if s.message_id <= self.last_id {
            self.counts.stale += 1;
            return None;
        }
        self.counts.lost += s.message_id - self.last_id - 1;
        self.last_id = s.message_id;
        self.counts.taken += 1;
        Some(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(id: u64) -> Vec<u8> {
        let mut b = vec![0u8; STATE_LEN];
        b[0..8].copy_from_slice(&id.to_le_bytes());
        b
    }

    #[test]
    fn only_the_robots_next_state_is_taken_and_the_rest_is_counted() {
        let robot: SocketAddr = "10.0.0.2:1338".parse().unwrap();
        let other: SocketAddr = "10.0.0.9:1338".parse().unwrap();
        let mut i = Intake::new(robot, 10);
        assert_eq!(i.take(&state(11), robot).map(|s| s.message_id), Some(11));
        // A duplicate, an older one, a foreign one, a truncated and an oversized one.
        assert!(i.take(&state(11), robot).is_none());
        assert!(i.take(&state(5), robot).is_none());
        assert!(i.take(&state(12), other).is_none());
        assert!(i.take(&state(12)[..100], robot).is_none());
        let mut long = state(12);
        long.push(0);
        assert!(i.take(&long, robot).is_none());
        assert!(i.take(&[], robot).is_none());
        // A jump: three states lost.
        assert_eq!(i.take(&state(15), robot).map(|s| s.message_id), Some(15));
        assert_eq!(
            i.counts(),
            IntakeCounts {
                taken: 2,
                foreign: 1,
                malformed: 3,
                stale: 2,
                lost: 3,
            }
        );
    }
}
