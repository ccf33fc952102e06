//! The plant's side of the loop as pure rules: [`PlantLoop`]. Every plant process (the
//! simulator `jservo-plant sim`, a hardware adapter) is I/O around it: wait for a command or
//! the watchdog's deadline ([`PlantLoop::wait_ns`]), run the robot up to now under the
//! command in force ([`PlantLoop::catch_up`]), hand it the newest command
//! ([`PlantLoop::step`]), and publish what it says. It holds:
//!
//! - which command is new (a daemon's `(epoch, seq)`; a restarted daemon has a newer epoch);
//! - the **refusals**: rates for another joint count (told once per daemon), non-finite
//!   rates, a hold: zero rates are applied;
//! - the **watchdog**: no new command for the configured time, or three of the daemon's
//!   periods if that is longer, stops the robot and flags the measurement until commands
//!   return (never before the first command);
//! - the **executed rates**: the encoders' motion over the real time between two published
//!   measurements.
//!
//! Time is an argument (ns on the process's clock); nothing here reads a clock or does I/O.

use nalgebra::SVector;

use crate::robot::{Robot, RobotState};

/// The watchdog waits at least this many of the daemon's command periods.
pub const WATCHDOG_PERIODS: u64 = 3;
/// Longest single wait, ns, so a stop request is seen promptly even without commands.
pub const MAX_WAIT_NS: u64 = 20_000_000;
/// Longest stretch the robot is run in one piece, seconds (a stalled host is not a reason to
/// integrate one rate for a second).
pub const MAX_STEP_S: f64 = 0.1;

/// The watchdog for a daemon whose commands come every `period_ns` (0: not known yet): the
/// configured one, or [`WATCHDOG_PERIODS`] periods if that is longer. A period beyond a
/// second is no period a control loop runs at and is not trusted to stretch the watchdog.
pub fn watchdog_for(configured_ns: u64, period_ns: u64) -> u64 {
    let period = if period_ns <= 1_000_000_000 {
        period_ns
    } else {
        0
    };
    configured_ns.max(WATCHDOG_PERIODS.saturating_mul(period))
}

/// A daemon's command as the plant reads it (the wire's, in this robot's size).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantCommand<const N: usize> {
    /// The writing daemon's epoch.
    pub epoch: u64,
    /// Its number (0: no command yet).
    pub seq: u64,
    /// When the daemon wrote it, on its CLOCK_MONOTONIC, ns.
    pub sent_ns: u64,
    /// The daemon's period, ns (stretches the watchdog of a slow loop).
    pub period_ns: u64,
    /// The daemon's joint count (another than `N` is refused).
    pub joints: u32,
    /// Run the rates (false: hold).
    pub run: bool,
    /// The rates, in this robot's joint order (the first `N` slots of the wire's).
    pub rates: [f64; N],
}

impl<const N: usize> PlantCommand<N> {
    /// No command.
    pub const NONE: PlantCommand<N> = PlantCommand {
        epoch: 0,
        seq: 0,
        sent_ns: 0,
        period_ns: 0,
        joints: 0,
        run: false,
        rates: [0.0; N],
    };
}

/// What the loop tells the process, to say on its log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantEvent {
    /// Commands came back after the watchdog stopped the robot.
    CommandsResumed,
    /// No command for this long (ns): the robot was stopped.
    WatchdogStopped {
        /// The watchdog in force.
        after_ns: u64,
    },
    /// A daemon of another joint count: its commands are refused (once per daemon).
    WrongJointCount {
        /// The daemon's joint count.
        daemon: u32,
    },
}

/// A measurement to publish.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Publish<const N: usize> {
    /// The robot's state now.
    pub state: RobotState<N>,
    /// The rates it executed since the last published measurement.
    pub executed: SVector<f64, N>,
    /// The command it answers (its epoch and number).
    pub answers: (u64, u64),
    /// The watchdog has the robot stopped.
    pub watchdog: bool,
    /// A joint hit a limit while the command ran.
    pub clamped: bool,
}

/// What the loop did, for the exit summary.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct PlantCounts {
    /// Commands applied (of this robot's joint count).
    pub commands: u64,
    /// Commands refused (non-finite rates, or rates for another joint count): zero applied.
    pub refused: u64,
    /// Times the watchdog stopped the robot.
    pub watchdog_trips: u64,
    /// Joint-steps stopped at a limit.
    pub clamped: u64,
}

/// The plant's rules; see the module documentation.
#[derive(Debug, Clone)]
pub struct PlantLoop<const N: usize> {
    configured_watchdog_ns: u64,
    watchdog_ns: u64,
    /// The command in force (`NONE` before the first).
    last: PlantCommand<N>,
    last_cmd_ns: u64,
    held: SVector<f64, N>,
    watchdog: bool,
    /// The epoch of a daemon refused for its joint count (told once).
    wrong_daemon: Option<u64>,
    /// Joints clamped since the last publish.
    clamped_since: u32,
    /// The state last published, for the executed rates.
    published: Option<RobotState<N>>,
    counts: PlantCounts,
}

impl<const N: usize> PlantLoop<N> {
    /// A loop with a watchdog of `watchdog_ns` (stretched to three of the daemon's periods),
    /// started at `now_ns`.
    pub fn new(watchdog_ns: u64, now_ns: u64) -> PlantLoop<N> {
        PlantLoop {
            configured_watchdog_ns: watchdog_ns,
            watchdog_ns,
            last: PlantCommand::NONE,
            last_cmd_ns: now_ns,
            held: SVector::zeros(),
            watchdog: false,
            wrong_daemon: None,
            clamped_since: 0,
            published: None,
            counts: PlantCounts::default(),
        }
    }

    /// The counts so far.
    pub fn counts(&self) -> PlantCounts {
        self.counts
    }

    /// The watchdog in force, ns.
    pub fn watchdog_ns(&self) -> u64 {
        self.watchdog_ns
    }

    /// The command in force: what a published measurement answers.
    pub fn answering(&self) -> (u64, u64) {
        (self.last.epoch, self.last.seq)
    }

    /// How long the process may wait now for the next command, ns: until the watchdog is due
    /// (at least 1 ns), at most [`MAX_WAIT_NS`].
    pub fn wait_ns(&self, now_ns: u64) -> u64 {
        if self.watchdog {
            return MAX_WAIT_NS;
        }
        self.last_cmd_ns
            .saturating_add(self.watchdog_ns)
            .saturating_sub(now_ns)
            .clamp(1, MAX_WAIT_NS)
    }

    /// Takes `cmd` as seen without running it: what the command board held before this plant
    /// started is old (a new command starts the run).
    pub fn seen(&mut self, cmd: &PlantCommand<N>) {
        self.last = *cmd;
    }

    /// Whether `cmd` is one the loop has not seen yet.
    pub fn is_new(&self, cmd: &PlantCommand<N>) -> bool {
        cmd.seq != 0 && (cmd.epoch, cmd.seq) != (self.last.epoch, self.last.seq)
    }

    /// Runs `robot` up to `robot_time_s` (its own clock, now) under the rates in force, in
    /// pieces of at most [`MAX_STEP_S`].
    pub fn catch_up(&mut self, robot: &mut dyn Robot<N>, robot_time_s: f64) {
        let mut behind = robot_time_s - robot.read().time;
        while behind > 0.0 {
            let dt = behind.min(MAX_STEP_S);
            self.clamped_since += robot.apply(&self.held, dt).clamped_joints;
            behind -= dt;
        }
    }

    /// The first measurement, before any command: the robot as it is, holding still.
    pub fn start(&mut self, robot: &mut dyn Robot<N>) -> Publish<N> {
        self.still(robot, false)
    }

    /// One wake-up at `now_ns` with the newest command `cmd`: takes it if it is new (refused
    /// rates become zero), or trips the watchdog if it is due. Returns the measurement to
    /// publish (None: nothing new to say); events go to `events`.
    pub fn step(
        &mut self,
        now_ns: u64,
        robot: &mut dyn Robot<N>,
        cmd: &PlantCommand<N>,
        mut events: impl FnMut(PlantEvent),
    ) -> Option<Publish<N>> {
        let watchdog_bit;
        if self.is_new(cmd) {
            self.last = *cmd;
            self.last_cmd_ns = now_ns;
            self.watchdog_ns = watchdog_for(self.configured_watchdog_ns, cmd.period_ns);
            if self.watchdog {
                self.watchdog = false;
                events(PlantEvent::CommandsResumed);
            }
            let ours = cmd.joints as usize == N;
            if !ours && self.wrong_daemon != Some(cmd.epoch) {
                self.wrong_daemon = Some(cmd.epoch);
                events(PlantEvent::WrongJointCount { daemon: cmd.joints });
            }
            let finite = cmd.rates.iter().all(|w| w.is_finite());
            self.held = if cmd.run && finite && ours {
                SVector::from(cmd.rates)
            } else {
                if cmd.run || !ours {
                    self.counts.refused += 1;
                }
                SVector::zeros()
            };
            robot.commanded(&self.held, cmd.seq, cmd.sent_ns);
            if ours {
                self.counts.commands += 1;
            }
            watchdog_bit = false;
        } else if !self.watchdog
            && self.last.seq != 0
            && now_ns >= self.last_cmd_ns.saturating_add(self.watchdog_ns)
        {
            // (Before the first command the joints are held still: nothing to stop.)
            self.watchdog = true;
            self.counts.watchdog_trips += 1;
            self.held = SVector::zeros();
            robot.stop();
            events(PlantEvent::WatchdogStopped {
                after_ns: self.watchdog_ns,
            });
            watchdog_bit = true;
        } else {
            return None;
        }
        Some(self.publish(robot, watchdog_bit))
    }

    /// The last measurement of a plant that leaves: the robot stopped, nothing executed.
    pub fn goodbye(&mut self, robot: &mut dyn Robot<N>) -> Publish<N> {
        self.held = SVector::zeros();
        robot.stop();
        self.still(robot, self.watchdog)
    }

    /// The robot as it is, published with nothing executed and nothing clamped.
    fn still(&mut self, robot: &mut dyn Robot<N>, watchdog: bool) -> Publish<N> {
        let state = robot.read();
        self.published = Some(state);
        Publish {
            state,
            executed: SVector::zeros(),
            answers: self.answering(),
            watchdog,
            clamped: false,
        }
    }

    fn publish(&mut self, robot: &mut dyn Robot<N>, watchdog: bool) -> Publish<N> {
        let state = robot.read();
        let executed = match self.published {
            Some(p) if state.time > p.time => (state.q - p.q) / (state.time - p.time),
            _ => SVector::zeros(),
        };
        let clamped = self.clamped_since > 0;
        self.counts.clamped += u64::from(self.clamped_since);
        self.clamped_since = 0;
        self.published = Some(state);
        Publish {
            state,
            executed,
            answers: self.answering(),
            watchdog,
            clamped,
        }
    }
}

#[cfg(test)]
mod tests;
