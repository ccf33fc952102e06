//! Typed faults with the history that led to them (libfranka's model): which events of the
//! loop are faults, how they recover, and a fixed-size ring of the last [`HISTORY`] steps that
//! a fault carries. Pure and allocation-free: the [`Supervisor`](crate::supervisor::Supervisor)
//! keeps the ring and the debounce and raises the faults, offline and live alike; the daemon's
//! main thread writes them to disk.

use crate::health::Health;
use crate::supervisor::{Event, LoopState};

/// The room for a robot fault's name (in the plant's measurement, a fault's record), bytes.
pub const ROBOT_FAULT_LEN: usize = 96;

/// A robot fault's name as the measurement carries it: `text` cut at [`ROBOT_FAULT_LEN`]
/// bytes (on a character boundary), NUL-padded. Allocation-free.
pub fn robot_fault_name(text: &str) -> [u8; ROBOT_FAULT_LEN] {
    let mut out = [0u8; ROBOT_FAULT_LEN];
    let mut end = text.len().min(ROBOT_FAULT_LEN);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

/// A fault's detail made of `parts` in a row, cut as [`robot_fault_name`] cuts (no
/// allocation: it is made in the control step).
pub fn detail(parts: &[&str]) -> [u8; ROBOT_FAULT_LEN] {
    let mut out = [0u8; ROBOT_FAULT_LEN];
    let mut at = 0;
    for part in parts {
        let piece = robot_fault_name(part);
        let len = robot_fault_text(&piece).len().min(ROBOT_FAULT_LEN - at);
        out[at..at + len].copy_from_slice(&piece[..len]);
        at += len;
    }
    out
}

/// The text of a name [`robot_fault_name`] made (empty: none; invalid UTF-8 up to where it
/// is valid).
pub fn robot_fault_text(name: &[u8; ROBOT_FAULT_LEN]) -> &str {
    let end = name.iter().position(|b| *b == 0).unwrap_or(ROBOT_FAULT_LEN);
    match std::str::from_utf8(&name[..end]) {
        Ok(s) => s,
        Err(e) => std::str::from_utf8(&name[..e.valid_up_to()]).unwrap_or(""),
    }
}

/// Steps of history a fault carries.
pub const HISTORY: usize = 50;

/// The same kind of fault is recorded at most once per this many steps (a plant that flickers
/// between lost and back would otherwise fill the record).
pub const DEBOUNCE_STEPS: u64 = 1000;

crate::named_enum! {
    /// What went wrong.
    pub enum FaultKind: "fault" {
        /// No measurement for `lost_after` steps: zero rates commanded. Recovers by itself
        /// when readings come back.
        PlantLost = 1 => "plant-lost",
        /// A measurement or tip frame was refused (not finite, from the future, a jump).
        /// Recovers by itself: the next believable reading is used.
        MeasurementRejected = 2 => "measurement-rejected",
        /// The estimator's own checks failed (innovations too high, or rank lost short of the
        /// goal). Recovers when they pass again; `jservo reset-estimator` restarts it from the
        /// nominal model.
        EstimatorUnhealthy = 3 => "estimator-unhealthy",
        /// The plant's watchdog stopped the robot (commands stopped coming). Recovers with the
        /// next command.
        PlantWatchdog = 4 => "plant-watchdog",
        /// A setpoint stream went silent: holding where the tip is. A new goal or stream moves
        /// it again.
        StreamTimeout = 5 => "stream-timeout",
        /// An operator's e-stop. Needs `jservo release`, which holds where the tip stopped.
        EStop = 6 => "e-stop",
        /// The robot itself stopped the motion (a reflex or an error its plant names). The
        /// plant recovers the robot and starts a new motion.
        RobotFault = 7 => "robot-fault",
        /// No tip frame for the sensor timeout: zero rates. Recovers by itself when frames
        /// come again.
        SensorLost = 8 => "sensor-lost",
        /// A point goal is not being reached: its error stopped shrinking or grows, whatever
        /// the estimator says (see [`crate::progress`]); the record names the likely cause.
        /// Clears when the error shrinks again, or with a new goal.
        GoalNotReached = 9 => "goal-not-reached",
    }
}

impl FaultKind {
    /// Its place in [`FaultKind::ALL`].
    pub fn index(self) -> usize {
        FaultKind::ALL.iter().position(|k| *k == self).unwrap_or(0)
    }

    /// The fault an event of the loop is, with its step, if it is one.
    pub fn of(e: &Event) -> Option<(FaultKind, u64)> {
        match *e {
            Event::PlantLost { step } => Some((FaultKind::PlantLost, step)),
            Event::Rejected { step, .. } => Some((FaultKind::MeasurementRejected, step)),
            Event::Health { step, health } if health != Health::Ok => {
                Some((FaultKind::EstimatorUnhealthy, step))
            }
            Event::PlantWatchdog { step } => Some((FaultKind::PlantWatchdog, step)),
            Event::StreamTimeout { step } => Some((FaultKind::StreamTimeout, step)),
            Event::EStop { step } => Some((FaultKind::EStop, step)),
            Event::RobotFault { step, .. } => Some((FaultKind::RobotFault, step)),
            Event::SensorLost { step } => Some((FaultKind::SensorLost, step)),
            Event::Progress { step, progress, .. } if progress.failing() => {
                Some((FaultKind::GoalNotReached, step))
            }
            _ => None,
        }
    }

    /// How it clears, for people.
    pub fn recovery(self) -> &'static str {
        match self {
            FaultKind::PlantLost => "clears by itself when the plant's readings come back",
            FaultKind::MeasurementRejected => "clears by itself with the next believable reading",
            FaultKind::EstimatorUnhealthy => {
                "clears when the estimator's checks pass again; `jservo reset-estimator` restarts it"
            }
            FaultKind::PlantWatchdog => "clears with the next command",
            FaultKind::StreamTimeout => "the robot holds; a new goal or stream moves it again",
            FaultKind::EStop => "needs `jservo release` (the robot then holds where it stopped)",
            FaultKind::RobotFault => {
                "the plant recovers the robot and starts a new motion (at most 3 times)"
            }
            FaultKind::SensorLost => "clears by itself when the sensor's frames come again",
            FaultKind::GoalNotReached => {
                "clears when the tip error shrinks again, or with a new goal; the cause says \
                 what would help"
            }
        }
    }
}

/// One step as a fault's history shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepState<const N: usize> {
    /// Step index.
    pub step: u64,
    /// Time of the step, ns (the loop's clock).
    pub time_ns: u64,
    /// Loop state after the step.
    pub state: LoopState,
    /// Measured tip, m.
    pub tip: [f64; 3],
    /// Target, m.
    pub target: [f64; 3],
    /// Tip error, m.
    pub error_m: f64,
    /// Commanded joint rates.
    pub omega: [f64; N],
}

impl<const N: usize> StepState<N> {
    /// Before the first step.
    pub const NONE: StepState<N> = StepState {
        step: 0,
        time_ns: 0,
        state: LoopState::WaitingForPlant,
        tip: [0.0; 3],
        target: [0.0; 3],
        error_m: 0.0,
        omega: [0.0; N],
    };
}

/// The last [`HISTORY`] steps, oldest first when read.
#[derive(Debug, Clone, Copy)]
pub struct History<const N: usize> {
    buf: [StepState<N>; HISTORY],
    next: usize,
    len: usize,
}

impl<const N: usize> Default for History<N> {
    fn default() -> Self {
        History {
            buf: [StepState::NONE; HISTORY],
            next: 0,
            len: 0,
        }
    }
}

impl<const N: usize> History<N> {
    /// Adds a step, forgetting the oldest once full.
    pub fn push(&mut self, s: StepState<N>) {
        self.buf[self.next] = s;
        self.next = (self.next + 1) % HISTORY;
        self.len = (self.len + 1).min(HISTORY);
    }

    /// The steps kept, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &StepState<N>> {
        let start = (self.next + HISTORY - self.len) % HISTORY;
        (0..self.len).map(move |i| &self.buf[(start + i) % HISTORY])
    }

    /// How many steps are kept.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether none is.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// A fault with the steps before it.
#[derive(Debug, Clone, Copy)]
pub struct Fault<const N: usize> {
    /// What.
    pub kind: FaultKind,
    /// The step it happened at.
    pub step: u64,
    /// The steps up to it, oldest first.
    pub history: History<N>,
    /// What the robot called it (a robot fault's name, [`robot_fault_text`]; else all zero).
    pub detail: [u8; ROBOT_FAULT_LEN],
}

/// Which faults to record: each kind at most once per [`DEBOUNCE_STEPS`].
#[derive(Debug, Clone, Copy, Default)]
pub struct Debounce {
    /// The step each kind was last recorded at, in the order of [`FaultKind::ALL`].
    last: [Option<u64>; FaultKind::ALL.len()],
}

impl Debounce {
    /// Whether a fault of `kind` at `step` is recorded (and remembers it if so).
    pub fn admit(&mut self, kind: FaultKind, step: u64) -> bool {
        let slot = &mut self.last[kind.index()];
        let fresh = slot.is_none_or(|s| step >= s + DEBOUNCE_STEPS);
        if fresh {
            *slot = Some(step);
        }
        fresh
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_history_keeps_the_last_steps_in_order() {
        let mut h = History::<2>::default();
        assert!(h.is_empty());
        for k in 0..120u64 {
            h.push(StepState {
                step: k,
                ..StepState::NONE
            });
        }
        let steps: Vec<u64> = h.iter().map(|s| s.step).collect();
        assert_eq!(steps, (70..120).collect::<Vec<_>>());
        assert_eq!(h.len(), HISTORY);
    }

    #[test]
    fn events_become_faults_and_repeats_are_debounced() {
        assert_eq!(
            FaultKind::of(&Event::PlantLost { step: 3 }),
            Some((FaultKind::PlantLost, 3))
        );
        assert_eq!(FaultKind::of(&Event::PlantBack { step: 3 }), None);
        assert_eq!(
            FaultKind::of(&Event::Health {
                step: 1,
                health: Health::Ok
            }),
            None
        );
        let mut d = Debounce::default();
        assert!(d.admit(FaultKind::PlantLost, 10));
        assert!(!d.admit(FaultKind::PlantLost, 500));
        assert!(d.admit(FaultKind::PlantWatchdog, 500), "another kind");
        assert!(d.admit(FaultKind::PlantLost, 10 + DEBOUNCE_STEPS));
        for k in FaultKind::ALL {
            assert!(!k.recovery().is_empty());
        }
    }
}
