//! The last words of a process that dies of a fatal signal (SIGSEGV, SIGBUS, SIGILL, SIGFPE).
//!
//! iceoryx2 trusts the contents of its shared-memory segments: one that a buggy or compromised
//! process of the same user corrupted can make a reader fault, and a fault is no panic (no
//! unwinding, no `Drop`, no final command). What can still be done, from a signal handler and
//! so with async-signal-safe calls only: say on stderr what happened and what to do, append a
//! fault record (the daemon's faults file, opened beforehand) so that `jservo faults` shows the
//! crash, then let the default action end the process (the exit status still names the
//! signal). The robot's safety does not depend on this: the plant's watchdog stops the joints
//! when the daemon's commands stop, and a plant that dies moves nothing (a hardware adapter's
//! drives must stop without commands too; `docs/hardware-adapter.md`). Restarting needs no
//! cleanup: the first process of the robot to start again clears its domain
//! (`domain.rs`).

use std::os::fd::{IntoRawFd, RawFd};
use std::sync::OnceLock;

struct LastWords {
    /// `"<program>: fatal "`, then the signal's name, then `text`.
    program: Vec<u8>,
    text: Vec<u8>,
    /// Where the fault record goes (`-1`: nowhere), and its kind and recovery.
    record_fd: RawFd,
    record_tail: Vec<u8>,
}

static LAST_WORDS: OnceLock<LastWords> = OnceLock::new();

/// What a hardware adapter does first when the process dies of a fatal signal (0: nothing).
static LAST_ACT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Registers the robot's last act: called first by the fatal-signal handler, before the last
/// words, so that a plant that crashes commands zero motion (a panic stops the robot through
/// the loop's own `stop()`; a fatal signal cannot run that). `act` runs in a signal handler:
/// it may only make async-signal-safe calls, e.g. `write(2)` of a zero-velocity frame prepared
/// beforehand on a socket opened beforehand. No locks, no allocation, no formatting. A second
/// call replaces the first.
pub fn set_last_act(act: extern "C" fn()) {
    LAST_ACT.store(act as usize, std::sync::atomic::Ordering::SeqCst);
}

/// Installs the handler (once per process; a second call changes nothing). `program` names
/// the process in the message, `text` says what it means for the robot and what to do;
/// `faults`, when given, is the file (opened for appending) that gets a record of the crash:
/// `{"time_unix_s":…,"kind":"crash","step":0,"recovery":<recovery>,"signal":…}`.
pub fn install(program: &str, text: &str, faults: Option<(std::fs::File, &str)>) {
    let (record_fd, record_tail) = match faults {
        Some((file, recovery)) => (
            file.into_raw_fd(),
            format!(
                ",\"kind\":\"crash\",\"step\":0,\"recovery\":{}}}\n",
                serde_json::Value::String(recovery.to_owned())
            )
            .into_bytes(),
        ),
        None => (-1, Vec::new()),
    };
    let words = LastWords {
        program: format!("{program}: fatal ").into_bytes(),
        text: format!(": {text}\n").into_bytes(),
        record_fd,
        record_tail,
    };
    if LAST_WORDS.set(words).is_err() {
        return;
    }
    for sig in [libc::SIGSEGV, libc::SIGBUS, libc::SIGILL, libc::SIGFPE] {
        // SAFETY: a zeroed sigaction is valid; the handler only makes async-signal-safe calls
        // and reads LAST_WORDS, which is set before the handler is installed and never again.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_fatal as *const () as usize;
            // The default action comes back at once (the fault repeats on return and ends the
            // process as it would have); on the alternate stack Rust gives each thread, so a
            // stack overflow is reported too.
            action.sa_flags = libc::SA_SIGINFO | libc::SA_RESETHAND | libc::SA_ONSTACK;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut());
        }
    }
}

fn signal_name(sig: libc::c_int) -> &'static [u8] {
    match sig {
        libc::SIGSEGV => b"SIGSEGV (invalid memory access; a corrupt shared-memory file?)",
        libc::SIGBUS => b"SIGBUS (a shared-memory file shrank under it?)",
        libc::SIGILL => b"SIGILL",
        libc::SIGFPE => b"SIGFPE",
        _ => b"signal",
    }
}

fn write_all(fd: RawFd, mut bytes: &[u8]) {
    while !bytes.is_empty() {
        // SAFETY: write(2) is async-signal-safe; the buffer outlives the call.
        let n = unsafe { libc::write(fd, bytes.as_ptr().cast(), bytes.len()) };
        if n <= 0 {
            return;
        }
        bytes = &bytes[n as usize..];
    }
}

/// `n` in decimal into `buf`, returning the digits (no allocation: for the handler).
fn decimal(mut n: u64, buf: &mut [u8; 20]) -> &[u8] {
    let mut i = buf.len();
    loop {
        i -= 1;
        buf[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            return &buf[i..];
        }
    }
}

/// The record's bytes, but for the time and tail: `{"time_unix_s":<t>,"signal":<sig>`.
fn record_head(unix_s: u64, sig: libc::c_int, buf: &mut [u8; 96]) -> &[u8] {
    let mut len = 0;
    let mut put = |b: &[u8]| {
        let n = b.len().min(buf.len() - len);
        buf[len..len + n].copy_from_slice(&b[..n]);
        len += n;
    };
    let mut digits = [0u8; 20];
    put(b"{\"time_unix_s\":");
    put(decimal(unix_s, &mut digits));
    put(b",\"signal\":");
    put(decimal(sig as u64, &mut digits));
    &buf[..len]
}

extern "C" fn on_fatal(sig: libc::c_int, _info: *mut libc::siginfo_t, _ctx: *mut libc::c_void) {
    let act = LAST_ACT.load(std::sync::atomic::Ordering::SeqCst);
    if act != 0 {
        // SAFETY: only set_last_act stores here, from an `extern "C" fn()`.
        let act: extern "C" fn() = unsafe { std::mem::transmute::<usize, extern "C" fn()>(act) };
        act();
    }
    let Some(w) = LAST_WORDS.get() else {
        return;
    };
    write_all(2, &w.program);
    write_all(2, signal_name(sig));
    write_all(2, &w.text);
    if w.record_fd >= 0 {
        // SAFETY: clock_gettime is async-signal-safe; `ts` is a valid out-pointer.
        let mut ts: libc::timespec = unsafe { std::mem::zeroed() };
        unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
        let mut buf = [0u8; 96];
        // One write per part; the file is opened for appending, and nothing else of this
        // process writes it any more.
        write_all(
            w.record_fd,
            record_head(ts.tv_sec.max(0) as u64, sig, &mut buf),
        );
        write_all(w.record_fd, &w.record_tail);
    }
    // A fault repeats on return and meets the default action; a signal sent by `kill` does
    // not, so it is raised again (blocked until the handler returns).
    // SAFETY: raise is async-signal-safe.
    unsafe { libc::raise(sig) };
}

#[cfg(test)]
mod tests {
    use super::*;

    extern "C" fn last_act() {
        write_all(2, b"LAST ACT: zero velocity sent\n");
    }

    /// In a child process (this test binary again): the last act, then the last words, then
    /// the death by the signal itself.
    #[test]
    fn the_last_act_comes_before_the_last_words_and_the_signal_still_kills() {
        if std::env::var_os("JSERVO_FATAL_CHILD").is_some() {
            install("child", "the robot was stopped first", None);
            set_last_act(last_act);
            // SAFETY: raise is a plain syscall; the handler ends the process.
            unsafe { libc::raise(libc::SIGSEGV) };
            unreachable!("the default action ends the process");
        }
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "fatal::tests::the_last_act_comes_before_the_last_words_and_the_signal_still_kills",
                "--exact",
                "--nocapture",
                "--test-threads=1",
            ])
            .env("JSERVO_FATAL_CHILD", "1")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(out.status.signal(), Some(libc::SIGSEGV), "{err}");
        let act = err.find("LAST ACT").expect("the last act ran");
        let words = err.find("child: fatal SIGSEGV").expect("the last words");
        assert!(act < words, "{err}");
        assert!(err.contains("the robot was stopped first"), "{err}");
    }

    #[test]
    fn the_record_is_one_json_line() {
        let mut buf = [0u8; 96];
        let head = record_head(1_781_234_567, libc::SIGSEGV, &mut buf).to_vec();
        let tail = ",\"kind\":\"crash\",\"step\":0,\"recovery\":\"restart \\\"it\\\"\"}\n";
        let line = [head.as_slice(), tail.as_bytes()].concat();
        let v: serde_json::Value = serde_json::from_slice(&line).unwrap();
        assert_eq!(v["time_unix_s"], 1_781_234_567u64);
        assert_eq!(v["signal"], 11);
        assert_eq!(v["kind"], "crash");
        assert_eq!(v["recovery"], "restart \"it\"");
        let mut d = [0u8; 20];
        assert_eq!(decimal(0, &mut d), b"0");
        assert_eq!(decimal(u64::MAX, &mut d), b"18446744073709551615");
    }
}
