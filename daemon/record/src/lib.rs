//! Recordings of the control loop: every step on disk as MCAP, the container Foxglove, the
//! ROS 2 tools and the `mcap` CLI open.
//!
//! - [`Step`], [`ControlRecord`] and [`EventRecord`] are what the control thread hands over:
//!   `Copy` values, pushed into preallocated rings ([`recorder`]), so recording costs the loop a
//!   copy and never an allocation, a lock or a system call.
//! - [`codec`] turns them into one JSON message per channel ([`channels`]); every number is
//!   written so that reading it back gives the same bits (replay depends on it).
//! - [`file`] writes and reads the MCAP file; [`recorder`] is the non-real-time writer thread.
//!
//! Recordings are the same kind of file whether `jservod --record`, `jservo record` or
//! `jservo sim --record` wrote them; `docs/recordings.md` lists the channels.
#![warn(missing_docs)]

pub mod channels;
pub mod codec;
pub mod file;
pub mod recorder;
pub mod replay;

use jservo_core::supervisor::{Command, ControlMsg, Event, LoopStatus, Reading, StepOutput};

/// One step's timing on the live loop, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// Wake-up latency (wake − deadline).
    pub wake_ns: u64,
    /// Compute time (wake → command written).
    pub compute_ns: u64,
    /// Round trip of the command the plant answered this step (None: no answer this step).
    pub round_trip_ns: Option<u64>,
    /// Time since the previous wake-up (None on the first step).
    pub period_ns: Option<u64>,
}

/// What only a simulator knows: the true tip and Jacobian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth<const N: usize> {
    /// The true tip, in the measurement frame, m.
    pub tip: [f64; 3],
    /// The true Jacobian, row-major.
    pub jacobian: [[f64; N]; 3],
}

/// Everything recorded of one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step<const N: usize> {
    /// Step index, from 0.
    pub step: u64,
    /// The command epoch of the daemon (readings answering it are its own).
    pub epoch: u64,
    /// The step's deadline, ns (the loop's clock).
    pub deadline_ns: u64,
    /// When the loop woke and ran the step (`Supervisor::step`'s `now`), ns.
    pub wake_ns: u64,
    /// When the step's work was done (`Supervisor::finish`'s `done`), ns.
    pub done_ns: u64,
    /// The reading the step was given.
    pub reading: Option<Reading<N>>,
    /// The command it sent.
    pub command: Command<N>,
    /// A fresh, valid reading was used.
    pub fresh: bool,
    /// The loop's status after the step.
    pub status: LoopStatus<N>,
    /// The estimate Ĵ after the step, row-major.
    pub j_hat: [[f64; N]; 3],
    /// The estimator's latest innovation (m for the anchored filters, m/s for the velocity
    /// form).
    pub innovation: [f64; 3],
    /// Timing (live loop only).
    pub timing: Option<Timing>,
    /// Truth (simulator only).
    pub truth: Option<Truth<N>>,
}

impl<const N: usize> Step<N> {
    /// The record of the step whose output is `out` and whose status is `status`, with the
    /// estimate of `sup` (call after `Supervisor::step`, and `finish(done_ns)`).
    #[allow(clippy::too_many_arguments)]
    pub fn capture<const M: usize>(
        sup: &jservo_core::supervisor::Supervisor<N, M>,
        status: &LoopStatus<N>,
        out: &StepOutput<N>,
        reading: Option<&Reading<N>>,
        epoch: u64,
        deadline_ns: u64,
        wake_ns: u64,
        done_ns: u64,
    ) -> Step<N> {
        let est = sup.servo().estimator();
        // The position rows (the pose task's orientation rows are not recorded yet).
        let j_hat = rows_of(&jservo_core::task::position_rows(est.jacobian()));
        Step {
            step: status.counters.steps.saturating_sub(1),
            epoch,
            deadline_ns,
            wake_ns,
            done_ns,
            reading: reading.copied(),
            command: out.command,
            fresh: out.fresh,
            status: *status,
            j_hat,
            innovation: est.diagnostics().innovation.into(),
            timing: None,
            truth: None,
        }
    }
}

/// A 3×n matrix as rows.
pub fn rows_of<const N: usize>(m: &nalgebra::SMatrix<f64, 3, N>) -> [[f64; N]; 3] {
    let mut out = [[0.0; N]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    out
}

/// A change the loop applied, at the step it applied it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlRecord {
    /// Step index.
    pub step: u64,
    /// The step's time, ns.
    pub time_ns: u64,
    /// The change, with its request id.
    pub msg: ControlMsg,
}

/// Something the loop's rules reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventRecord {
    /// Step index.
    pub step: u64,
    /// The loop's clock, ns.
    pub time_ns: u64,
    /// The event.
    pub event: Event,
}
