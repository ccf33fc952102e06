//! The operator's side of the contract: requests a client sends to the daemon (iceoryx2
//! request-response on `jservo/<robot>/control`, answered by a non-real-time thread of the
//! daemon) and the status the control thread publishes every step (blackboard
//! `jservo/<robot>/status`, read by clients without bothering the daemon).

use iceoryx2::prelude::ZeroCopySend;

use crate::connect::Stamped;

/// Bytes of text in a request or response.
pub const TEXT: usize = 240;

/// What a request asks for (`ControlRequest::kind`).
pub mod kind {
    /// Is anybody there? (no change)
    pub const PING: u32 = 1;
    /// New setpoint `values[0..3]`.
    pub const GOTO: u32 = 2;
    /// The paper's tracking path.
    pub const TRACK_PAPER: u32 = 3;
    /// A circle: centre `values[0..3]`, radius `values[3]`, period `values[4]`.
    pub const TRACK_CIRCLE: u32 = 4;
    /// Stop where the tip is.
    pub const HOLD: u32 = 5;
    /// Gains `values[0..3]`.
    pub const GAINS: u32 = 6;
    /// Switch estimator to the one named in `text`.
    pub const ESTIMATOR: u32 = 7;
    /// Restart the estimator from the nominal Jacobian at the current pose.
    pub const RESET_ESTIMATOR: u32 = 8;
    /// Feed-forward on (`values[0]` = 1) or off (0).
    pub const FEEDFORWARD: u32 = 9;
    /// Timing percentiles now; `values[0]` = 1 resets them afterwards; a non-empty `text` is a
    /// directory to write `.hgrm` files into.
    pub const STATS: u32 = 10;
}

/// Response codes (`ControlResponse::code`).
pub mod code {
    /// Done.
    pub const ACCEPTED: u32 = 0;
    /// Refused; nothing changed; `message` says why.
    pub const REJECTED: u32 = 1;
}

/// A client's request.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.ControlRequest.v1")]
pub struct ControlRequest {
    /// One of [`kind`].
    pub kind: u32,
    /// Padding, 0.
    pub reserved: u32,
    /// Numeric arguments.
    pub values: [f64; 8],
    /// Length of `text` in bytes.
    pub text_len: u32,
    /// Padding, 0.
    pub reserved2: u32,
    /// UTF-8 argument (estimator name, directory).
    pub text: [u8; TEXT],
}

impl Default for ControlRequest {
    fn default() -> Self {
        ControlRequest {
            kind: 0,
            reserved: 0,
            values: [0.0; 8],
            text_len: 0,
            reserved2: 0,
            text: [0; TEXT],
        }
    }
}

impl ControlRequest {
    /// A request of `kind` with numeric `values` (the rest zero).
    pub fn new(kind: u32, values: &[f64]) -> ControlRequest {
        let mut r = ControlRequest {
            kind,
            ..ControlRequest::default()
        };
        let n = values.len().min(8);
        r.values[..n].copy_from_slice(&values[..n]);
        r
    }

    /// Sets the text argument; false if it does not fit.
    pub fn set_text(&mut self, text: &str) -> bool {
        let b = text.as_bytes();
        if b.len() > TEXT {
            return false;
        }
        self.text[..b.len()].copy_from_slice(b);
        self.text_len = b.len() as u32;
        true
    }

    /// The text argument, if it is valid UTF-8 of a valid length.
    pub fn text(&self) -> Option<&str> {
        let n = self.text_len as usize;
        if n > TEXT {
            return None;
        }
        std::str::from_utf8(&self.text[..n]).ok()
    }
}

/// Percentiles of one timing series in a [`ControlResponse`], µs: p50, p90, p99, p99.9, p99.99,
/// max, count.
pub type SeriesStats = [f64; 7];

/// The daemon's answer.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.ControlResponse.v1")]
pub struct ControlResponse {
    /// One of [`code`].
    pub code: u32,
    /// Length of `message`.
    pub message_len: u32,
    /// The control step at which the change took effect (0 if none).
    pub step: u64,
    /// What changed, or why nothing did.
    pub message: [u8; TEXT],
    /// For [`kind::STATS`]: wake-up, compute, round trip, period.
    pub stats: [SeriesStats; 4],
}

impl Default for ControlResponse {
    fn default() -> Self {
        ControlResponse {
            code: code::REJECTED,
            message_len: 0,
            step: 0,
            message: [0; TEXT],
            stats: [[0.0; 7]; 4],
        }
    }
}

impl ControlResponse {
    /// An answer with `code` and `message` (cut to [`TEXT`] bytes at a character boundary).
    pub fn new(code: u32, message: &str) -> ControlResponse {
        let mut r = ControlResponse {
            code,
            ..ControlResponse::default()
        };
        let mut end = message.len().min(TEXT);
        while !message.is_char_boundary(end) {
            end -= 1;
        }
        r.message[..end].copy_from_slice(&message.as_bytes()[..end]);
        r.message_len = end as u32;
        r
    }

    /// The message text.
    pub fn message(&self) -> &str {
        let n = (self.message_len as usize).min(TEXT);
        std::str::from_utf8(&self.message[..n]).unwrap_or("(invalid message)")
    }
}

/// Goal kinds in [`Status::goal`].
pub mod goal {
    /// Waiting for the first measurement to decide where "here" is.
    pub const NONE: u32 = 0;
    /// A fixed point.
    pub const POINT: u32 = 1;
    /// The paper's path.
    pub const PAPER: u32 = 2;
    /// A circle.
    pub const CIRCLE: u32 = 3;
}

/// What the control thread publishes every step.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("jservo.Status.v1")]
pub struct Status {
    /// The daemon's epoch (set by the blackboard writer).
    pub epoch: u64,
    /// Control steps so far.
    pub steps: u64,
    /// CLOCK_MONOTONIC when written, ns.
    pub time_ns: u64,
    /// CLOCK_MONOTONIC when the loop started, ns.
    pub started_ns: u64,
    /// Loop state: 0 waiting-for-plant, 1 running, 2 plant-lost.
    pub state: u32,
    /// Estimator index in `jservo_daemon::estimator::EstimatorKind::ALL`.
    pub estimator: u32,
    /// [`goal`] kind.
    pub goal: u32,
    /// Feed-forward on (1) or off (0).
    pub feedforward: u32,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Measured tip.
    pub tip: [f64; 3],
    /// Current target.
    pub target: [f64; 3],
    /// ‖target − tip‖, m.
    pub error_m: f64,
    /// RMS error from 1 s after the current goal was set (0 before), m.
    pub rms_error_since_goal_m: f64,
    /// Seconds since the current goal was set.
    pub goal_age_s: f64,
    /// Proportional gains.
    pub kp: [f64; 3],
    /// Fading factor λ.
    pub lambda: f64,
    /// Trace of P.
    pub trace_p: f64,
    /// ‖innovation‖, m/s.
    pub innovation_norm: f64,
    /// Estimator resets.
    pub resets: u64,
    /// Estimator updates.
    pub updates: u64,
    /// Overrun steps.
    pub overruns: u64,
    /// Missed measurements.
    pub misses: u64,
    /// Rejected measurements.
    pub rejected: u64,
    /// Plant losses.
    pub losses: u64,
}

impl Status {
    /// Before the first step.
    pub const NONE: Status = Status {
        epoch: 0,
        steps: 0,
        time_ns: 0,
        started_ns: 0,
        state: 0,
        estimator: 0,
        goal: 0,
        feedforward: 0,
        rate_hz: 0.0,
        tip: [0.0; 3],
        target: [0.0; 3],
        error_m: 0.0,
        rms_error_since_goal_m: 0.0,
        goal_age_s: 0.0,
        kp: [0.0; 3],
        lambda: 1.0,
        trace_p: 0.0,
        innovation_norm: 0.0,
        resets: 0,
        updates: 0,
        overruns: 0,
        misses: 0,
        rejected: 0,
        losses: 0,
    };

    /// The state's name.
    pub fn state_name(&self) -> &'static str {
        match self.state {
            1 => "running",
            2 => "plant-lost",
            _ => "waiting-for-plant",
        }
    }
}

impl Stamped for Status {
    fn epoch(&self) -> u64 {
        self.epoch
    }
    fn set_epoch(&mut self, epoch: u64) {
        self.epoch = epoch;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_round_trips_and_is_bounded() {
        let mut r = ControlRequest::new(kind::ESTIMATOR, &[]);
        assert!(r.set_text("stkf-paper"));
        assert_eq!(r.text(), Some("stkf-paper"));
        assert!(!r.set_text(&"x".repeat(TEXT + 1)));
        r.text_len = 10_000;
        assert_eq!(r.text(), None);
        r.text_len = 2;
        r.text[0] = 0xff;
        assert_eq!(r.text(), None, "invalid UTF-8 is no text");
        let resp = ControlResponse::new(code::REJECTED, &"é".repeat(200));
        assert!(resp.message().len() <= TEXT && resp.message().starts_with('é'));
    }
}
