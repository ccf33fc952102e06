//! One module per subcommand; `main.rs` dispatches here.

pub mod bench;
pub mod columns;
pub mod demo;
pub mod latency;
pub mod link;
pub mod ops;
pub mod plot;
pub mod progress;
pub mod recording;
pub mod ros2;
pub mod sim;
pub mod stream;
pub mod tip_feed;
pub mod updown;

pub use jservo_flags::UsageError;

/// A failure with its own exit code (rejected: 1, no daemon: 3, timeout: 5).
#[derive(Debug)]
pub struct Exit {
    /// Exit code.
    pub code: u8,
    /// One line for stderr.
    pub message: String,
}

impl Exit {
    /// A failure with `code` and `message`.
    pub fn new(code: u8, message: impl Into<String>) -> Exit {
        Exit {
            code,
            message: message.into(),
        }
    }
}

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Exit {}
