//! What the robot accepts of a joint-velocity stream: [`VelocityLimiter`] turns the daemon's
//! joint rates, which may step, into a 1 kHz velocity command whose velocity, acceleration
//! and jerk stay inside the arm's limits at every cycle, and [`position_bounds`] gives the
//! velocity bounds the FR3 allows at a joint position (the nearer a joint to its limit, the
//! slower it may move towards it). Pure: no clock, no I/O, no allocation.
//!
//! The robot differentiates the commanded velocity itself (backward differences over its 1 ms
//! cycle) and aborts the motion with a reflex when the acceleration or jerk it finds is over
//! its limit (`joint_motion_generator_acceleration_discontinuity` in velocity mode), so the
//! limiter works on the same differences. Towards a target it accelerates as fast as the
//! jerk allows while still able to bring the acceleration back to zero by the time it arrives:
//! `a = sign(e) (√((J dt/2)² + 2 J |e|) − J dt/2)` for the velocity error `e` (the discrete
//! form of `√(2 J |e|)`), within `±A` and within `J dt` of the last cycle's acceleration.
//! A stop is the same with a target of zero: braking never breaks a limit either.
//!
//! [`Motion`] is one joint-velocity motion as an adapter runs it: for each of the robot's
//! states, the command that answers it (the limiter's, within the position bounds), the
//! last one of a stop, or the robot's own end of the motion (a reflex) to recover from.

use crate::wire::{Errors, RobotMode, RobotState, JOINTS};

/// The command cycle, seconds.
pub const CYCLE_S: f64 = 1e-3;

/// Per-joint limits of a velocity stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamLimits {
    /// Velocity, rad/s.
    pub velocity: [f64; JOINTS],
    /// Acceleration, rad/s².
    pub acceleration: [f64; JOINTS],
    /// Jerk, rad/s³.
    pub jerk: [f64; JOINTS],
}

/// The FR3's published joint limits (Franka's FR3 datasheet and description, as libfranka
/// checks them) and the position-based velocity limit's parameters.
pub mod fr3 {
    use super::{StreamLimits, JOINTS};

    /// Joint velocity limits, rad/s.
    pub const VELOCITY: [f64; JOINTS] = [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26];
    /// Joint acceleration limit, rad/s² (every joint).
    pub const ACCELERATION: f64 = 10.0;
    /// Joint jerk limit, rad/s³ (every joint).
    pub const JERK: f64 = 5000.0;
    /// The position range the robot's own velocity limit is computed from, rad: the
    /// hardware's, a little wider than the description's soft limits in fr3.urdf.
    pub const POSITION: [(f64, f64); JOINTS] = [
        (-2.7501, 2.7501),
        (-1.7918, 1.7918),
        (-2.9065, 2.9065),
        (-3.0481, -0.1458),
        (-2.8101, 2.8101),
        (0.54092, 4.5205),
        (-3.0196, 3.0196),
    ];
    /// The position-based velocity limit's offset (rad/s) and deceleration (rad/s²) per joint.
    pub const VELOCITY_OFFSET_DECELERATION: [(f64, f64); JOINTS] = [
        (0.30, 6.0),
        (0.20, 2.585),
        (0.20, 3.5),
        (0.30, 4.0),
        (0.35, 17.0),
        (0.35, 5.5),
        (0.35, 17.0),
    ];

    /// The share of each limit the adapter uses: a margin for the robot's own rounding and
    /// for its clock's jitter between the cycles it differentiates over.
    pub const MARGIN: f64 = 0.8;

    /// The stream limits the adapter keeps to: [`MARGIN`] of the published ones.
    pub fn stream_limits() -> StreamLimits {
        StreamLimits {
            velocity: VELOCITY.map(|v| v * MARGIN),
            acceleration: [ACCELERATION * MARGIN; JOINTS],
            jerk: [JERK * MARGIN; JOINTS],
        }
    }
}

/// The velocity bounds `(lower, upper)` the FR3 allows joint `i` at position `q`, rad/s
/// (libfranka's position-based limit: towards a limit no faster than the robot can brake at
/// its deceleration less an offset; away from it the full velocity). `lower ≤ 0 ≤ upper`.
pub fn position_bounds(i: usize, q: f64) -> (f64, f64) {
    let (lo, hi) = fr3::POSITION[i];
    let (offset, decel) = fr3::VELOCITY_OFFSET_DECELERATION[i];
    let vmax = fr3::VELOCITY[i];
    let towards = |room: f64| (-offset + (2.0 * decel * room.max(0.0)).sqrt()).max(0.0);
    let upper = vmax.min(towards(hi - q));
    let lower = -vmax.min(towards(q - lo));
    if q.is_finite() {
        (lower, upper)
    } else {
        (0.0, 0.0)
    }
}

/// The limiter's state: the last commanded velocity and its acceleration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityLimiter {
    limits: StreamLimits,
    v: [f64; JOINTS],
    a: [f64; JOINTS],
}

impl VelocityLimiter {
    /// A limiter starting at the velocities `v0` (the robot's at the start of a motion) with
    /// no acceleration.
    pub fn new(limits: StreamLimits, v0: [f64; JOINTS]) -> VelocityLimiter {
        VelocityLimiter {
            limits,
            v: v0.map(|v| if v.is_finite() { v } else { 0.0 }),
            a: [0.0; JOINTS],
        }
    }

    /// The last command.
    pub fn velocity(&self) -> &[f64; JOINTS] {
        &self.v
    }

    /// Whether the command is at rest (zero velocity and acceleration): a motion may end.
    pub fn at_rest(&self) -> bool {
        self.v.iter().chain(&self.a).all(|x| *x == 0.0)
    }

    /// The next cycle's command towards `target` (rad/s; a non-finite rate counts as zero),
    /// each joint within `bounds` (its velocity range now, `lower ≤ 0 ≤ upper`) as far as the
    /// acceleration and jerk limits let it get there.
    pub fn next(&mut self, target: &[f64; JOINTS], bounds: &[(f64, f64); JOINTS]) -> [f64; JOINTS] {
        let dt = CYCLE_S;
        for i in 0..JOINTS {
            let (j, amax, vmax) = (
                self.limits.jerk[i],
                self.limits.acceleration[i],
                self.limits.velocity[i],
            );
            let (lo, hi) = (bounds[i].0.max(-vmax), bounds[i].1.min(vmax));
            let u = if target[i].is_finite() {
                target[i]
            } else {
                0.0
            };
            let e = u.clamp(lo.min(0.0), hi.max(0.0)) - self.v[i];
            let half = 0.5 * j * dt;
            let want = e.signum() * ((half * half + 2.0 * j * e.abs()).sqrt() - half);
            let a = want
                .clamp(-amax, amax)
                .clamp(self.a[i] - j * dt, self.a[i] + j * dt);
            let v = self.v[i] + a * dt;
            // Arriving: land on the target in this cycle whenever the acceleration that takes
            // is within the jerk of the last one and can itself be zeroed in the next (a
            // dead-beat end: the square-root law alone never closes an error whose step is
            // below its rounding, 1e-20 rad/s, say).
            let landing = e / dt;
            let (v, a) = if e != 0.0
                && (landing - self.a[i]).abs() <= j * dt
                && landing.abs() <= (j * dt).min(amax)
            {
                (self.v[i] + e, landing)
            } else {
                (v, a)
            };
            // At rest on the target: exactly there, not a rounding's width off.
            if e == 0.0 && self.a[i].abs() <= j * dt {
                self.a[i] = 0.0;
            } else {
                self.v[i] = v;
                self.a[i] = a;
            }
        }
        self.v
    }
}

/// Reflexes an adapter recovers from before it gives up (a robot that keeps stopping the
/// motion needs a person).
pub const MAX_REFLEXES: u64 = 3;

/// The robot's `control_command_success_rate` is over its last 100 cycles: it is taken from a
/// motion's 100th state on.
const RATE_WINDOW: u64 = 100;

/// What to do with one of the robot's states.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Answer {
    /// Send this velocity command under the state's number; `finished` on the last one of a
    /// stop (the motion then ends).
    Command {
        /// The joint rates, rad/s.
        dq: [f64; JOINTS],
        /// `motion_generation_finished`.
        finished: bool,
    },
    /// The robot ended the motion itself: recover and start another, unless `give_up`
    /// (more than [`MAX_REFLEXES`], or during a stop).
    Reflex {
        /// Its errors now.
        errors: Errors,
        /// What caused the reflex.
        reasons: Errors,
        /// Do not recover.
        give_up: bool,
    },
}

/// One joint-velocity motion, state by state; see the module documentation.
#[derive(Debug, Clone)]
pub struct Motion {
    limiter: VelocityLimiter,
    braking: bool,
    states: u64,
    reflexes: u64,
    lowest_success_rate: f64,
}

impl Motion {
    /// A motion of the FR3 starting at its velocities `v0`, within [`fr3::stream_limits`].
    pub fn new(v0: [f64; JOINTS]) -> Motion {
        Motion {
            limiter: VelocityLimiter::new(fr3::stream_limits(), v0),
            braking: false,
            states: 0,
            reflexes: 0,
            lowest_success_rate: 1.0,
        }
    }

    /// Brake to rest from the next state on, and end the motion there.
    pub fn stop(&mut self) {
        self.braking = true;
    }

    /// After a reflex the robot has recovered from: a new motion from its velocities `v0`.
    pub fn restart(&mut self, v0: [f64; JOINTS]) {
        self.limiter = VelocityLimiter::new(fr3::stream_limits(), v0);
    }

    /// The answer to state `s`, with the rates `target` asked for (ignored once stopping).
    pub fn answer(&mut self, s: &RobotState, target: &[f64; JOINTS]) -> Answer {
        self.states += 1;
        if self.states > RATE_WINDOW {
            self.lowest_success_rate = self.lowest_success_rate.min(s.control_command_success_rate);
        }
        if !s.errors.is_empty() || s.robot_mode == RobotMode::Reflex {
            self.reflexes += 1;
            return Answer::Reflex {
                errors: s.errors,
                reasons: s.reflex_reason,
                give_up: self.reflexes > MAX_REFLEXES || self.braking,
            };
        }
        let bounds: [(f64, f64); JOINTS] = std::array::from_fn(|i| position_bounds(i, s.q[i]));
        let target = if self.braking { &[0.0; JOINTS] } else { target };
        let dq = self.limiter.next(target, &bounds);
        Answer::Command {
            dq,
            finished: self.braking && self.limiter.at_rest(),
        }
    }

    /// The command that ends a stop, to repeat until the robot says the motion ended (None
    /// when not stopping: a reflex's end needs no command).
    pub fn last_command(&self) -> Option<[f64; JOINTS]> {
        self.braking.then_some(*self.limiter.velocity())
    }

    /// Reflexes so far.
    pub fn reflexes(&self) -> u64 {
        self.reflexes
    }

    /// The lowest success rate the robot reported, from a motion's 100th state on (1 before).
    pub fn lowest_success_rate(&self) -> f64 {
        self.lowest_success_rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FREE: [(f64, f64); JOINTS] = [(-10.0, 10.0); JOINTS];

    /// Uniform numbers in [-1, 1) from a linear congruential generator: the same every run.
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    /// Runs `cycles` cycles towards `target(k)` and checks every difference the robot takes.
    fn run(
        lim: &mut VelocityLimiter,
        cycles: usize,
        target: impl Fn(usize) -> [f64; JOINTS],
    ) -> Vec<[f64; JOINTS]> {
        let l = lim.limits;
        let mut out = vec![*lim.velocity()];
        let mut last_a = lim.a;
        for k in 0..cycles {
            let v = lim.next(&target(k), &FREE);
            let prev = out[out.len() - 1];
            for i in 0..JOINTS {
                let a = (v[i] - prev[i]) / CYCLE_S;
                let jerk = (a - last_a[i]) / CYCLE_S;
                assert!(
                    a.abs() <= l.acceleration[i] * (1.0 + 1e-9),
                    "cycle {k} joint {i}: a {a}"
                );
                assert!(
                    jerk.abs() <= l.jerk[i] * (1.0 + 1e-6),
                    "cycle {k} joint {i}: jerk {jerk}"
                );
                assert!(
                    v[i].abs() <= l.velocity[i] * (1.0 + 1e-12),
                    "cycle {k}: v {}",
                    v[i]
                );
                last_a[i] = a;
            }
            out.push(v);
        }
        out
    }

    #[test]
    fn a_step_is_followed_within_the_limits_and_arrives_exactly() {
        let mut lim = VelocityLimiter::new(fr3::stream_limits(), [0.0; JOINTS]);
        let step = [0.5, -0.5, 0.1, 0.0, 1.0, -2.0, 0.02];
        let v = run(&mut lim, 1500, |_| step);
        assert_eq!(v[v.len() - 1], step);
        assert!(lim.a.iter().all(|a| *a == 0.0), "{:?}", lim.a);
        // 0 to 0.5 rad/s at 8 rad/s² and 4000 rad/s³: about 0.5/8 + 8/4000 s = 65 ms.
        let reached = v.iter().position(|v| v[0] == 0.5).unwrap();
        assert!((60..=75).contains(&reached), "{reached} cycles");
    }

    #[test]
    fn a_stop_brakes_within_the_limits_and_rests_at_zero() {
        let lim_now = fr3::stream_limits();
        let mut lim = VelocityLimiter::new(lim_now, [0.0; JOINTS]);
        run(&mut lim, 400, |_| [1.5; JOINTS]);
        let v = run(&mut lim, 600, |_| [0.0; JOINTS]);
        assert_eq!(v[v.len() - 1], [0.0; JOINTS]);
        assert!(lim.at_rest());
        // Never past zero the other way by more than a jerk step's worth.
        assert!(v.iter().flatten().all(|x| *x >= -1e-3), "overshoot");
    }

    #[test]
    fn a_reversal_and_noisy_targets_stay_within_the_limits() {
        let mut lim = VelocityLimiter::new(fr3::stream_limits(), [0.0; JOINTS]);
        let mut noise = uniform(12345);
        let targets: Vec<[f64; JOINTS]> = (0..3000)
            .map(|k| {
                let base = if k < 1500 { 1.0 } else { -1.0 };
                [(); JOINTS].map(|_| base + 0.3 * noise())
            })
            .collect();
        run(&mut lim, 3000, |k| targets[k]);
        // A non-finite target is zero.
        let v = run(&mut lim, 1500, |_| [f64::NAN; JOINTS]);
        assert_eq!(v[v.len() - 1], [0.0; JOINTS]);
    }

    #[test]
    fn from_any_state_a_stop_comes_to_rest() {
        let mut unit = uniform(99);
        let l = fr3::stream_limits();
        for case in 0..2000 {
            // A rounding's width from rest too (seen on the robot: -1.8e-20 rad/s for good).
            let scale = [1.0, 1e-3, 1e-9, 1e-20][case % 4];
            let mut lim = VelocityLimiter::new(l, [(); JOINTS].map(|_| unit() * scale));
            lim.a = [(); JOINTS].map(|_| unit() * l.acceleration[0] * scale.min(1.0));
            let mut k = 0;
            while !lim.at_rest() {
                lim.next(&[0.0; JOINTS], &FREE);
                k += 1;
                assert!(
                    k < 3000,
                    "case {case}: not at rest: v {:?} a {:?}",
                    lim.v,
                    lim.a
                );
            }
        }
    }

    /// A state of the arm in motion with the success rate `rate`, no error.
    fn state(rate: f64) -> RobotState {
        let mut s = crate::wire::decode_state(&[0u8; crate::wire::STATE_LEN]).unwrap();
        s.q = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0];
        s.robot_mode = RobotMode::Move;
        s.control_command_success_rate = rate;
        s
    }

    #[test]
    fn a_motion_answers_stops_and_counts_reflexes() {
        let mut m = Motion::new([0.0; JOINTS]);
        // The success rate counts from the 100th state on.
        for k in 0..150 {
            let rate = if k < 100 { 0.0 } else { 0.97 };
            let a = m.answer(&state(rate), &[0.3; JOINTS]);
            assert!(
                matches!(
                    a,
                    Answer::Command {
                        finished: false,
                        ..
                    }
                ),
                "{a:?}"
            );
        }
        assert_eq!(m.lowest_success_rate(), 0.97);
        assert_eq!(m.last_command(), None);
        // A stop brakes to rest and says the last command is the finished one.
        m.stop();
        let mut cycles = 0;
        loop {
            cycles += 1;
            match m.answer(&state(1.0), &[0.3; JOINTS]) {
                Answer::Command { finished: true, dq } => {
                    assert_eq!(dq, [0.0; JOINTS]);
                    break;
                }
                Answer::Command { .. } => assert!(cycles < 1000, "never at rest"),
                a => panic!("{a:?}"),
            }
        }
        assert_eq!(m.last_command(), Some([0.0; JOINTS]));
        // Reflexes: recovered from up to MAX_REFLEXES, then given up; any during a stop too.
        let mut r = Motion::new([0.0; JOINTS]);
        let mut reflex = state(1.0);
        reflex.robot_mode = RobotMode::Reflex;
        reflex.errors = Errors(1 << 15);
        for k in 1..=MAX_REFLEXES + 1 {
            let a = r.answer(&reflex, &[0.0; JOINTS]);
            assert_eq!(
                a,
                Answer::Reflex {
                    errors: Errors(1 << 15),
                    reasons: Errors(0),
                    give_up: k > MAX_REFLEXES
                }
            );
            r.restart([0.0; JOINTS]);
        }
        assert_eq!(r.reflexes(), MAX_REFLEXES + 1);
        m.restart([0.0; JOINTS]);
        assert!(matches!(
            m.answer(&reflex, &[0.0; JOINTS]),
            Answer::Reflex { give_up: true, .. }
        ));
    }

    #[test]
    fn the_fr3_slows_towards_its_limits() {
        // Mid-range: the full velocity both ways.
        assert_eq!(position_bounds(0, 0.0), (-2.62, 2.62));
        // Near the upper limit: slower towards it, full away from it.
        let (lo, hi) = position_bounds(0, 2.70);
        assert!(hi < 0.6 && hi > 0.0 && lo == -2.62, "{lo} {hi}");
        // At or past it: not at all towards it.
        assert_eq!(position_bounds(0, 2.7501).1, 0.0);
        assert_eq!(position_bounds(3, -0.1).1, 0.0);
        assert_eq!(position_bounds(5, f64::NAN), (0.0, 0.0));
        let mut lim = VelocityLimiter::new(fr3::stream_limits(), [0.0; JOINTS]);
        let mut b = FREE;
        b[0] = (-2.62, 0.1);
        for _ in 0..500 {
            lim.next(&[1.0; JOINTS], &b);
        }
        assert_eq!(lim.velocity()[0], 0.1);
    }
}
