//! `jservo-plant sim`: the robot as its own process, driven by the daemon's commands over
//! iceoryx2 shared memory.
//!
//! One loop thread (`jservo-plant`): wait for the command event (or the watchdog deadline) with
//! `ppoll`; on each wake-up, run the robot up to now under the command in force (the real time
//! since the last wake-up, as real drives do), then take the newest command and write the
//! measurement: the encoders now, and the sensor's newest frame with the time it was captured.
//! The robot's clock runs on CLOCK_MONOTONIC from the loop's start, so every stamp is on the
//! daemon's clock too. If no command comes for `--watchdog-ms`, the robot is stopped and the
//! measurement flagged `WATCHDOG` until commands return.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{anyhow, Context, Result};
use jservo_model::{Robot, RobotState};
use jservo_wire::connect::{self, Connection};
use jservo_wire::rt::{self, RtOptions};
use jservo_wire::{
    alloc_count, flags, monotonic_ns, wait_readable, Command, Measurement, Mode, Names,
};
use nalgebra::SVector;

/// Commands processed before the loop counts allocations (first notifications allocate).
const WARMUP_COMMANDS: u64 = 200;
/// Longest single wait, so a stop request is seen promptly even without commands.
const MAX_WAIT_NS: u64 = 20_000_000;
/// Longest stretch the robot is run in one piece, seconds (a stalled host is not a reason to
/// integrate one rate for a second).
const MAX_STEP_S: f64 = 0.1;

/// How long the plant keeps its listener after its goodbye measurement, ms: far longer than
/// the daemon's read-to-notify time, so the daemon has seen the goodbye before its notifier
/// finds the listener gone.
const LEAVING_GRACE_MS: u64 = 5;

/// The watchdog waits at least this many of the daemon's command periods.
pub const WATCHDOG_PERIODS: u64 = 3;

/// The watchdog for a daemon whose commands come every `period_ns` (0: not known yet): the
/// configured one, or `WATCHDOG_PERIODS` periods if that is longer. A period beyond a second is
/// no period a control loop runs at and is not trusted to stretch the watchdog.
pub fn watchdog_for(configured_ns: u64, period_ns: u64) -> u64 {
    let period = if period_ns <= 1_000_000_000 {
        period_ns
    } else {
        0
    };
    configured_ns.max(WATCHDOG_PERIODS * period)
}

/// Settings of the loop.
pub struct LoopOptions {
    /// Robot name (service prefix).
    pub names: Names,
    /// Stop the robot after this long without a command, ns.
    pub watchdog_ns: u64,
    /// Real-time settings for the loop thread.
    pub rt: RtOptions,
}

/// What the loop did, printed at exit.
#[derive(Debug, Default, Clone, Copy)]
pub struct LoopSummary {
    /// Commands applied.
    pub commands: u64,
    /// Commands refused (non-finite rates, a period outside 0.1..100 ms, or rates for another
    /// joint count): zero rates applied.
    pub refused: u64,
    /// Times the watchdog stopped the robot.
    pub watchdog_trips: u64,
    /// Joint-steps stopped at a limit.
    pub clamped: u64,
    /// Allocations and frees on the loop thread after warm-up (None if warm-up never ended).
    pub allocations: Option<(u64, u64)>,
    /// Where the tip really was at the end (a simulation's truth; None for hardware).
    pub true_tip: Option<[f64; 3]>,
}

fn measurement<const N: usize>(
    seq: u64,
    cmd: &Command,
    state: &RobotState<N>,
    executed: &SVector<f64, N>,
    t0: u64,
    flag_bits: u32,
) -> Measurement {
    let ns = |t: f64| t0 + (t.max(0.0) * 1e9).round() as u64;
    let mut m = Measurement::NONE;
    m.seq = seq;
    m.cmd_seq = cmd.seq;
    m.cmd_epoch = cmd.epoch;
    m.time_ns = ns(state.time);
    let f = &state.frame;
    m.tip = [f.tip.x, f.tip.y, f.tip.z];
    let mut orientation = 0;
    if let Some(r) = f.orientation {
        let c = r.coords;
        m.tip_orientation = [c.x, c.y, c.z, c.w];
        orientation = flags::ORIENTATION;
    }
    m.tip_seq = f.seq;
    m.tip_time_ns = if f.seq == 0 { 0 } else { ns(f.time) };
    for i in 0..N.min(m.q.len()) {
        m.q[i] = state.q[i];
        m.executed[i] = executed[i];
    }
    m.flags = flag_bits | orientation;
    m.joints = N as u32;
    m
}

/// Runs the plant loop on the calling thread until `stop` is set.
pub fn run<const N: usize>(
    robot: &mut dyn Robot<N>,
    opts: &LoopOptions,
    stop: Arc<AtomicBool>,
) -> Result<LoopSummary> {
    let names = &opts.names;
    let conn = Connection::new(names, "plant").context("connecting to iceoryx2")?;
    if conn.cleaned_dead_nodes > 0 {
        eprintln!(
            "jservo-plant: removed stale resources of {} dead process(es)",
            conn.cleaned_dead_nodes
        );
    }
    let meas_bb = conn.blackboard(&names.measurement(), Measurement::NONE)?;
    let cmd_bb = conn.blackboard(&names.command(), Command::NONE)?;
    let writer = match conn.writer::<Measurement>(&meas_bb, &names.measurement()) {
        Err(connect::ConnectError::AlreadyWritten { .. }) => {
            return Err(anyhow!(
                "another jservo-plant is already running for robot `{}`",
                names.robot()
            ))
        }
        other => other?,
    };
    let mut commands = conn.reader::<Command>(&cmd_bb, &names.command())?;
    let event = conn.event(&names.command_event())?;
    let listener = conn.listener(&event)?;
    let fd = connect::listener_fd(&listener);

    for w in rt::setup_current_thread(&opts.rt) {
        eprintln!("jservo-plant: warning: {w}");
    }
    let simulated_flag = if robot.is_simulated() {
        flags::SIMULATED
    } else {
        0
    };
    // The robot's clock, seconds since it started, maps onto CLOCK_MONOTONIC from here.
    let mut state = robot.read();
    let t0 = monotonic_ns().saturating_sub((state.time * 1e9) as u64);
    let mut seq = 1;
    // Whatever the board holds now is old: a new command (epoch, seq) starts the run.
    let mut last_cmd = commands.rescan();
    let mut published = state;
    writer.update_with_copy(measurement(
        seq,
        &last_cmd,
        &state,
        &SVector::zeros(),
        t0,
        simulated_flag,
    ));
    eprintln!(
        "jservo-plant: robot `{}` {} (watchdog {} ms)",
        names.robot(),
        jservo_wire::PLANT_READY,
        opts.watchdog_ns / 1_000_000
    );

    let mut summary = LoopSummary::default();
    let mut held = SVector::<f64, N>::zeros();
    let mut last_cmd_time = monotonic_ns();
    // The watchdog never fires between two commands of a slow loop: at least
    // WATCHDOG_PERIODS of the period the daemon says it runs at (a 50 Hz loop's 20 ms period
    // against the default 20 ms gave a stop at every command).
    let mut watchdog_ns = opts.watchdog_ns;
    let mut watchdog = false;
    let mut armed = false;
    // The epoch of a daemon refused for its joint count (told once).
    let mut wrong_daemon = None;
    let panic_at = jservo_wire::injected_panic_at("jservo-plant");
    let mut steps = 0u64;
    // A panic anywhere in the loop stops the robot first: its last act is a zero command.
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        while !stop.load(Ordering::Relaxed) {
            steps += 1;
            if panic_at == Some(steps) {
                panic!("injected fault (JSERVO_FAULT): the plant's loop panics at step {steps}");
            }
            let now = monotonic_ns();
            let wait = if watchdog {
                MAX_WAIT_NS
            } else {
                (last_cmd_time + watchdog_ns)
                    .saturating_sub(now)
                    .clamp(1, MAX_WAIT_NS)
            };
            wait_readable(fd, wait);
            connect::drain(&listener);
            // 1. The robot runs up to now under the command in force.
            let now = monotonic_ns();
            let mut behind = now.saturating_sub(t0) as f64 * 1e-9 - robot.read().time;
            let mut clamped = 0;
            while behind > 0.0 {
                let dt = behind.min(MAX_STEP_S);
                clamped += robot.apply(&held, dt).clamped_joints;
                behind -= dt;
            }
            summary.clamped += u64::from(clamped);
            // 2. The newest command.
            let is_new =
                |c: &Command| c.seq != 0 && (c.epoch, c.seq) != (last_cmd.epoch, last_cmd.seq);
            let mut cmd = commands.get();
            if !is_new(&cmd) {
                // Nothing new from the daemon we follow: a restarted daemon writes another slot.
                cmd = commands.rescan();
            }
            let mut publish = None;
            if is_new(&cmd) {
                last_cmd = cmd;
                last_cmd_time = now;
                watchdog_ns = watchdog_for(opts.watchdog_ns, cmd.period_ns);
                if watchdog {
                    watchdog = false;
                    eprintln!("jservo-plant: commands resumed");
                }
                let rates = cmd.rates::<N>();
                let finite = rates.iter().all(|w| w.is_finite());
                let ours = cmd.joints as usize == N;
                if !ours && wrong_daemon != Some(cmd.epoch) {
                    wrong_daemon = Some(cmd.epoch);
                    eprintln!(
                        "jservo-plant: commands for {} joints refused: this plant has {} (start \
                         a daemon of this robot); the joints are held still",
                        cmd.joints, N
                    );
                }
                let run = cmd.mode() == Ok(Mode::Run);
                held = if run && finite && ours {
                    SVector::<f64, N>::from(rates)
                } else {
                    if run || !ours {
                        summary.refused += 1;
                    }
                    SVector::zeros()
                };
                if ours {
                    summary.commands += 1;
                }
                publish = Some(simulated_flag);
                if !armed && summary.commands >= WARMUP_COMMANDS {
                    armed = true;
                    alloc_count::arm(true);
                }
            } else if !watchdog && last_cmd.seq != 0 && now >= last_cmd_time + watchdog_ns {
                // (Before the first command the joints are held still: nothing to stop.)
                watchdog = true;
                summary.watchdog_trips += 1;
                held = SVector::zeros();
                robot.stop();
                publish = Some(simulated_flag | flags::WATCHDOG);
                eprintln!(
                    "jservo-plant: watchdog: no command for {} ms, robot stopped",
                    watchdog_ns / 1_000_000
                );
            }
            // 3. What the encoders and the sensor say now.
            if let Some(mut bits) = publish {
                state = robot.read();
                let dt = state.time - published.time;
                let executed = if dt > 0.0 {
                    (state.q - published.q) / dt
                } else {
                    SVector::zeros()
                };
                if clamped > 0 {
                    bits |= flags::CLAMPED;
                }
                seq += 1;
                writer.update_with_copy(measurement(seq, &last_cmd, &state, &executed, t0, bits));
                published = state;
            }
        }
    }));
    alloc_count::arm(false);
    robot.stop();
    if outcome.is_ok() {
        // Goodbye: the last measurement says the plant is leaving, and the listener stays a
        // little longer, so that the daemon has read it before its notifier finds the
        // listener gone (which allocates inside iceoryx2: booked apart when it knows).
        state = robot.read();
        seq += 1;
        let bits = simulated_flag | flags::LEAVING;
        writer.update_with_copy(measurement(
            seq,
            &last_cmd,
            &state,
            &SVector::zeros(),
            t0,
            bits,
        ));
        std::thread::sleep(std::time::Duration::from_millis(LEAVING_GRACE_MS));
    }
    if let Err(panic) = outcome {
        eprintln!("jservo-plant: the loop panicked (the message is above); the robot was stopped");
        std::panic::resume_unwind(panic);
    }
    summary.true_tip = robot.true_tip().map(Into::into);
    if armed {
        summary.allocations = Some(alloc_count::counts());
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_watchdog_outlasts_three_periods_of_a_slow_loop() {
        let ms = 1_000_000;
        assert_eq!(
            watchdog_for(20 * ms, ms),
            20 * ms,
            "1 kHz: the configured 20 ms"
        );
        assert_eq!(
            watchdog_for(20 * ms, 20 * ms),
            60 * ms,
            "50 Hz: three periods"
        );
        assert_eq!(
            watchdog_for(20 * ms, 0),
            20 * ms,
            "before the first command"
        );
        assert_eq!(
            watchdog_for(20 * ms, u64::MAX),
            20 * ms,
            "a lying period is ignored"
        );
    }
}
