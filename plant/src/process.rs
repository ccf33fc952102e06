//! `jservo-plant sim`: the robot as its own process, driven by the daemon's commands over
//! iceoryx2 shared memory.
//!
//! One loop thread (`jservo-plant`): wait for the command event (or the watchdog deadline) with
//! `ppoll`, read the newest command, apply it for the period it names, write the measurement.
//! Its timing follows the daemon's; the simulation needs no clock of its own. If no command comes
//! for `--watchdog-ms`, the robot is stopped and the measurement flagged `WATCHDOG` until commands
//! return.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{anyhow, Context, Result};
use jservo_model::{Robot, RobotState, YOUBOT_DOF};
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
    /// Commands refused (non-finite rates or a period outside 0.1..100 ms): zero rates applied.
    pub refused: u64,
    /// Times the watchdog stopped the robot.
    pub watchdog_trips: u64,
    /// Joint-steps stopped at a limit.
    pub clamped: u64,
    /// Allocations and frees on the loop thread after warm-up (None if warm-up never ended).
    pub allocations: Option<(u64, u64)>,
}

fn measurement<const N: usize>(
    seq: u64,
    cmd: &Command,
    state: &RobotState<N>,
    executed: &SVector<f64, N>,
    flag_bits: u32,
) -> Measurement {
    let mut m = Measurement::NONE;
    m.seq = seq;
    m.cmd_seq = cmd.seq;
    m.cmd_epoch = cmd.epoch;
    m.time_ns = monotonic_ns();
    m.tip = [state.tip.x, state.tip.y, state.tip.z];
    for i in 0..N.min(m.q.len()) {
        m.q[i] = state.q[i];
        m.executed[i] = executed[i];
    }
    m.flags = flag_bits;
    m
}

/// Runs the plant loop on the calling thread until `stop` is set.
pub fn run(
    robot: &mut dyn Robot<YOUBOT_DOF>,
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
    let mut seq = 1;
    let mut state = robot.read();
    // Whatever the board holds now is old: a new command (epoch, seq) starts the run.
    let mut last_cmd = commands.rescan();
    writer.update_with_copy(measurement(
        seq,
        &last_cmd,
        &state,
        &SVector::zeros(),
        simulated_flag,
    ));
    eprintln!(
        "jservo-plant: robot `{}` ready, waiting for commands (watchdog {} ms)",
        names.robot(),
        opts.watchdog_ns / 1_000_000
    );

    let mut summary = LoopSummary::default();
    let mut last_cmd_time = monotonic_ns();
    let mut watchdog = false;
    let mut armed = false;
    while !stop.load(Ordering::Relaxed) {
        let now = monotonic_ns();
        let wait = if watchdog {
            MAX_WAIT_NS
        } else {
            (last_cmd_time + opts.watchdog_ns)
                .saturating_sub(now)
                .clamp(1, MAX_WAIT_NS)
        };
        wait_readable(fd, wait);
        connect::drain(&listener);
        let is_new = |c: &Command| c.seq != 0 && (c.epoch, c.seq) != (last_cmd.epoch, last_cmd.seq);
        let mut cmd = commands.get();
        if !is_new(&cmd) {
            // Nothing new from the daemon we follow: a restarted daemon writes another slot.
            cmd = commands.rescan();
        }
        let now = monotonic_ns();
        if is_new(&cmd) {
            last_cmd = cmd;
            last_cmd_time = now;
            if watchdog {
                watchdog = false;
                eprintln!("jservo-plant: commands resumed");
            }
            let period_ok = (100_000..=100_000_000).contains(&cmd.period_ns);
            let finite = cmd.omega.iter().all(|w| w.is_finite());
            let run = cmd.mode() == Ok(Mode::Run);
            let omega = if run && period_ok && finite {
                SVector::<f64, YOUBOT_DOF>::from_column_slice(&cmd.omega)
            } else {
                if run {
                    summary.refused += 1;
                }
                SVector::zeros()
            };
            let dt = if period_ok {
                cmd.period_ns as f64 * 1e-9
            } else {
                0.0
            };
            let applied = robot.apply(&omega, dt);
            summary.clamped += u64::from(applied.clamped_joints);
            summary.commands += 1;
            state = robot.read();
            let mut bits = simulated_flag;
            if applied.clamped_joints > 0 {
                bits |= flags::CLAMPED;
            }
            seq += 1;
            writer.update_with_copy(measurement(seq, &cmd, &state, &applied.executed, bits));
            if !armed && summary.commands >= WARMUP_COMMANDS {
                armed = true;
                alloc_count::arm(true);
            }
        } else if !watchdog && now >= last_cmd_time + opts.watchdog_ns {
            watchdog = true;
            summary.watchdog_trips += 1;
            robot.stop();
            seq += 1;
            writer.update_with_copy(measurement(
                seq,
                &last_cmd,
                &state,
                &SVector::zeros(),
                simulated_flag | flags::WATCHDOG,
            ));
            eprintln!(
                "jservo-plant: watchdog: no command for {} ms, robot stopped",
                opts.watchdog_ns / 1_000_000
            );
        }
    }
    alloc_count::arm(false);
    robot.stop();
    if armed {
        summary.allocations = Some(alloc_count::counts());
    }
    Ok(summary)
}
