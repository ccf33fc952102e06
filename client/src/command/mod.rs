//! One module per subcommand; `main.rs` dispatches here.

pub mod bench;
pub mod demo;
pub mod plot;
pub mod sim;

/// A value that parsed but cannot be used: reported like a clap usage error (exit code 2).
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}
