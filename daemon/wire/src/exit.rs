//! The exit codes of every jservo program (`jservod`, `jservo-plant`, `jservo`): one table,
//! applied everywhere, shown in every `--help` ([`TABLE`]) and tested code by code
//! (`tests/tests/output.rs`).

/// Success (also when stdout is closed early, e.g. by `head`).
pub const OK: u8 = 0;
/// The command ran and failed: an I/O or IPC error while running, a write that failed, a
/// request the daemon rejected (the reason is printed; nothing changed).
pub const FAILED: u8 = 1;
/// Usage error, refused before anything runs: a bad flag or value, a bad environment variable
/// (`JSERVO_DOMAIN`, `JSERVO_OWNER`), an input file that cannot be what it is given as (a
/// config, a robot description, a recording, a CSV).
pub const USAGE: u8 = 2;
/// No daemon runs for the robot (or it does not answer).
pub const NO_DAEMON: u8 = 3;
/// A simulation ran but did not reach its goal: its control diverged and was stopped, or a
/// point goal stalled short of the target (results still printed, the cause named).
pub const DIVERGED: u8 = 4;
/// `goto --wait` or `record` did not finish before its timeout.
pub const TIMEOUT: u8 = 5;
/// `goto --wait`: another command replaced the goal before the tip arrived.
pub const OVERTAKEN: u8 = 6;
/// `goto --wait`: the daemon reports the goal is not being reached (the tip error stopped
/// shrinking or grows); the likely cause and what would help are printed.
pub const NOT_REACHED: u8 = 7;
/// `stream` or `goto --wait`: an e-stop latched; the command stopped at once (`jservo release`
/// resumes).
pub const E_STOPPED: u8 = 8;
/// Interrupted (Ctrl-C); what the command started was stopped.
pub const INTERRUPTED: u8 = 130;

/// The table, as every program's `--help` ends.
pub const TABLE: &str = "Exit codes (the same for jservod, jservo-plant and jservo): 0 ok (also \
when stdout is closed early, e.g. by `head`); 1 failed while running: an I/O or IPC error, a write \
that failed, a request the daemon rejected (the reason is printed; nothing changed); 2 usage \
error, refused before anything runs: a bad flag or value, a bad JSERVO_DOMAIN or JSERVO_OWNER, an \
input file that cannot be used (config, robot description, recording, CSV); 3 no daemon running \
for the robot; 4 a simulation did not reach its goal: it diverged (stopped safely) or stalled \
(results and the cause still printed); 5 `goto --wait` or `record` timed out; 6 `goto --wait` \
overtaken by another goal; 7 `goto --wait`: the goal is not being reached (the cause is \
printed); 8 `stream` or `goto --wait` ended by an e-stop; 130 interrupted (what the \
command started was stopped).";
