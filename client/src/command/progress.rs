//! Progress for anything that takes longer than a moment (`bench step`, `sim` of a long run,
//! `down` waiting for the daemon's summary): one line on stderr, redrawn in place on a terminal.
//!
//! Silent for the first second, so quick commands stay quiet; silent when stderr is not a
//! terminal, so pipes, logs and `--json` on stdout are untouched. `JSERVO_PROGRESS=always`
//! prints it anyway, from the first tick on (as plain lines, one per second, when stderr is not
//! a terminal); `JSERVO_PROGRESS=never` turns it off.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Quiet this long after the start (on a terminal).
const QUIET: Duration = Duration::from_secs(1);

/// How often a terminal line is redrawn, and a plain line written.
const EVERY_TTY: Duration = Duration::from_millis(200);
const EVERY_PLAIN: Duration = Duration::from_secs(1);

/// Where progress goes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Off,
    Tty,
    Plain,
}

fn mode() -> Mode {
    let tty = std::io::stderr().is_terminal();
    match std::env::var("JSERVO_PROGRESS").as_deref() {
        Ok("never") => Mode::Off,
        Ok("always") if !tty => Mode::Plain,
        _ if tty => Mode::Tty,
        _ => Mode::Off,
    }
}

/// A progress line for one job.
pub struct Progress {
    what: String,
    mode: Mode,
    started: Instant,
    last: Option<Instant>,
    drawn: bool,
}

impl Progress {
    /// Progress for `what` (`"jservo bench step"`), starting now.
    pub fn start(what: &str) -> Progress {
        Progress {
            what: what.to_owned(),
            mode: mode(),
            started: Instant::now(),
            last: None,
            drawn: false,
        }
    }

    /// Reports `done` of 1 (when known) and what is happening; cheap enough to call often
    /// (it returns at once unless a line is due).
    pub fn tick(&mut self, done: Option<f64>, doing: &str) {
        if self.mode == Mode::Off {
            return;
        }
        let now = Instant::now();
        let elapsed = now - self.started;
        let every = if self.mode == Mode::Tty {
            EVERY_TTY
        } else {
            EVERY_PLAIN
        };
        let quiet = self.mode == Mode::Tty && elapsed < QUIET;
        if quiet || self.last.is_some_and(|l| now - l < every) {
            return;
        }
        self.last = Some(now);
        let mut line = format!("{}: {:.0} s", self.what, elapsed.as_secs_f64());
        if let Some(f) = done.filter(|f| f.is_finite() && *f >= 0.0) {
            let f = f.min(1.0);
            line += &format!(", {:.0} % done", 100.0 * f);
            if f > 0.0 {
                let left = elapsed.as_secs_f64() * (1.0 - f) / f;
                line += &format!(", ~{left:.0} s left");
            }
        }
        if !doing.is_empty() {
            line += &format!(" ({doing})");
        }
        let mut err = std::io::stderr().lock();
        // Failing to draw progress is no reason to fail the job.
        let _ = match self.mode {
            Mode::Tty => write!(err, "\r\x1b[2K{line}"),
            _ => writeln!(err, "{line}"),
        };
        let _ = err.flush();
        self.drawn = true;
    }

    /// Clears the terminal line (if one was drawn), so the results start on a clean line.
    pub fn finish(self) {}

    /// Clears the line now, so that a message can be printed (the next tick draws it again).
    pub fn clear(&mut self) {
        if self.drawn && self.mode == Mode::Tty {
            let _ = write!(std::io::stderr(), "\r\x1b[2K");
            self.drawn = false;
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.clear();
    }
}
