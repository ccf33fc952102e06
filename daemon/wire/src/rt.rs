//! Real-time process setup and pacing: memory locking, SCHED_FIFO, CPU affinity, a pre-faulted
//! stack, and absolute-deadline sleeps (the deadline arithmetic itself is pure:
//! [`jservo_core::pacing`]). Where the system refuses one of these the process runs
//! anyway; each refusal is returned as one warning line.

use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadPriorityValue, ThreadSchedulePolicy,
};

/// What to ask of the system for the calling thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtOptions {
    /// Skip everything (`--no-rt`).
    pub disabled: bool,
    /// SCHED_FIFO priority, 1..=99.
    pub priority: u8,
    /// Pin the thread to this CPU.
    pub cpu: Option<usize>,
}

/// Stack the loop thread touches at start so that its pages are resident (and, with
/// `mlockall`, locked) before the first deadline.
const PREFAULT_STACK: usize = 256 * 1024;

#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; PREFAULT_STACK];
    for i in (0..PREFAULT_STACK).step_by(4096) {
        // SAFETY: in-bounds volatile write to a local buffer.
        unsafe { std::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&buf);
}

/// Applies `opts` to the calling thread. Returns one warning per refused request (empty when
/// everything was granted or `disabled` is set).
pub fn setup_current_thread(opts: &RtOptions) -> Vec<String> {
    let mut warnings = Vec::new();
    if opts.disabled {
        return warnings;
    }
    // SAFETY: plain syscall; no memory is handed over.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        warnings.push(format!(
            "mlockall refused ({}); memory may be paged out",
            std::io::Error::last_os_error()
        ));
    }
    let prio = ThreadPriorityValue::try_from(opts.priority)
        .map(ThreadPriority::Crossplatform)
        .map_err(|e| format!("{e:?}"));
    let result = prio.and_then(|p| {
        set_thread_priority_and_policy(
            thread_native_id(),
            p,
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        )
        .map_err(|e| format!("{e:?}"))
    });
    if let Err(e) = result {
        warnings.push(format!(
            "SCHED_FIFO priority {} refused ({e}); running under the normal scheduler",
            opts.priority
        ));
    }
    if let Some(cpu) = opts.cpu {
        if let Err(w) = pin_current_thread(cpu) {
            warnings.push(w);
        }
    }
    prefault_stack();
    warnings
}

/// Pins the calling thread to `cpu` (threads it starts afterwards inherit that); the warning
/// if the system refuses.
pub fn pin_current_thread(cpu: usize) -> Result<(), String> {
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET stays in bounds for cpu < CPU_SETSIZE.
    let ok = cpu < libc::CPU_SETSIZE as usize
        && unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
        };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "pinning to CPU {cpu} refused ({}); the thread may migrate",
            std::io::Error::last_os_error()
        ))
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute: no drift). Retries on EINTR.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec, null remainder (absolute sleeps need none).
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

pub use jservo_core::pacing::next_deadline;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disabled_asks_for_nothing() {
        let w = setup_current_thread(&RtOptions {
            disabled: true,
            priority: 80,
            cpu: Some(100_000),
        });
        assert!(w.is_empty());
    }

    #[test]
    fn an_impossible_cpu_is_a_warning_not_a_failure() {
        let w = setup_current_thread(&RtOptions {
            disabled: false,
            priority: 1,
            cpu: Some(100_000),
        });
        assert!(w.iter().any(|w| w.contains("CPU 100000")), "{w:?}");
        // Leave the test thread as it was found for the rest of the harness.
        let _ = set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(ThreadPriorityValue::try_from(0u8).unwrap()),
            ThreadSchedulePolicy::Normal(thread_priority::NormalThreadSchedulePolicy::Other),
        );
        // SAFETY: plain syscall.
        unsafe { libc::munlockall() };
    }

    #[test]
    fn sleep_until_reaches_the_deadline() {
        let t0 = crate::monotonic_ns();
        sleep_until(t0 + 2_000_000);
        assert!(crate::monotonic_ns() >= t0 + 2_000_000);
        sleep_until(t0); // a deadline in the past returns at once
    }
}
