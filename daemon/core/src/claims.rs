//! Who decides a change's fate: the control loop takes it, or the server withdraws it, never
//! both. Without this a change the loop did not take within the server's 500 ms was answered
//! "rejected (it may still apply it)", and a frozen loop applied it when it resumed.
//!
//! Each request id owns one slot (id mod [`SLOTS`]) holding `id << 2 | state`. The server marks
//! it pending before sending; the loop, popping the change, swaps pending → taken and applies
//! it only if that succeeded; the server, on timeout, swaps pending → withdrawn and says
//! "rejected" only if that succeeded. One compare-and-swap on one word decides, so the answer
//! is true whatever the scheduler does. Lock-free and allocation-free on the loop's side. The
//! [`Supervisor`](crate::supervisor::Supervisor) takes the claims (`with_claims`); the daemon's
//! control server marks and withdraws them.

use std::sync::atomic::{AtomicU64, Ordering};

/// Slots: more than the change ring holds (64), so a pending id is never overwritten.
pub const SLOTS: usize = 128;

const PENDING: u64 = 1;
const TAKEN: u64 = 2;
const WITHDRAWN: u64 = 3;

/// The shared slots.
pub struct Claims {
    slots: [AtomicU64; SLOTS],
}

impl Default for Claims {
    fn default() -> Self {
        Claims {
            slots: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }
}

/// What the server's withdrawal found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Withdrawal {
    /// Withdrawn: the loop will never apply it.
    Withdrawn,
    /// Too late: the loop has taken it (it is applied in the step that took it).
    AlreadyTaken,
}

impl Claims {
    fn slot(&self, id: u64) -> &AtomicU64 {
        &self.slots[(id % SLOTS as u64) as usize]
    }

    /// The server: request `id` is about to be sent.
    pub fn pending(&self, id: u64) {
        self.slot(id).store(id << 2 | PENDING, Ordering::SeqCst);
    }

    /// The loop: whether it may apply request `id` (false: withdrawn, or not ours).
    pub fn take(&self, id: u64) -> bool {
        self.slot(id)
            .compare_exchange(
                id << 2 | PENDING,
                id << 2 | TAKEN,
                Ordering::SeqCst,
                Ordering::SeqCst,
            )
            .is_ok()
    }

    /// The server: gives up on request `id` unless the loop has taken it.
    pub fn withdraw(&self, id: u64) -> Withdrawal {
        match self.slot(id).compare_exchange(
            id << 2 | PENDING,
            id << 2 | WITHDRAWN,
            Ordering::SeqCst,
            Ordering::SeqCst,
        ) {
            Ok(_) => Withdrawal::Withdrawn,
            Err(_) => Withdrawal::AlreadyTaken,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_change_is_taken_or_withdrawn_never_both() {
        let c = Claims::default();
        c.pending(7);
        assert!(c.take(7));
        assert_eq!(c.withdraw(7), Withdrawal::AlreadyTaken);
        c.pending(8);
        assert_eq!(c.withdraw(8), Withdrawal::Withdrawn);
        assert!(!c.take(8), "a withdrawn change is never applied");
        // An id the server never sent (or a slot reused by a newer id) is not taken.
        assert!(!c.take(9));
        c.pending(8 + SLOTS as u64);
        assert!(!c.take(8), "the slot belongs to the newer id");
    }

    #[test]
    // The core starts no thread; this test does, because the claims are the one part of the
    // core shared between two threads, and that is what it checks.
    #[allow(clippy::disallowed_methods)]
    fn racing_threads_agree_on_every_outcome() {
        use std::sync::Arc;
        let c = Arc::new(Claims::default());
        for id in 0..2000u64 {
            c.pending(id);
            let loop_side = {
                let c = Arc::clone(&c);
                std::thread::spawn(move || c.take(id))
            };
            let withdrawn = c.withdraw(id) == Withdrawal::Withdrawn;
            let taken = loop_side.join().unwrap();
            assert!(
                taken != withdrawn,
                "id {id}: taken {taken}, withdrawn {withdrawn}"
            );
        }
    }
}
