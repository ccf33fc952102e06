//! The plant's rules on a fake clock: time is a counter, the robot a [`SimPlant`] with ideal
//! drives.

use super::*;
use crate::{PlantOptions, SimPlant, Youbot, YoubotQ, YOUBOT_DOF};

const N: usize = YOUBOT_DOF;
const MS: u64 = 1_000_000;
const WATCHDOG: u64 = 20 * MS;

fn robot() -> SimPlant<N> {
    let opts = PlantOptions {
        ideal_drives: true,
        ..PlantOptions::default()
    };
    SimPlant::new(Box::new(Youbot::paper()), YoubotQ::zeros(), &opts).unwrap()
}

fn cmd(seq: u64, rates: [f64; N]) -> PlantCommand<N> {
    PlantCommand {
        epoch: 5,
        seq,
        sent_ns: seq * MS,
        period_ns: MS,
        joints: N as u32,
        run: true,
        rates,
    }
}

/// The robot's clock is the loop's, in seconds from 0.
fn wake(
    l: &mut PlantLoop<N>,
    r: &mut SimPlant<N>,
    now: u64,
    c: &PlantCommand<N>,
) -> (Option<Publish<N>>, Vec<PlantEvent>) {
    l.catch_up(r, now as f64 * 1e-9);
    let mut events = Vec::new();
    let p = l.step(now, r, c, |e| events.push(e));
    (p, events)
}

#[test]
fn a_new_command_is_run_and_its_executed_rates_measured() {
    let (mut l, mut r) = (PlantLoop::<N>::new(WATCHDOG, 0), robot());
    let first = l.start(&mut r);
    assert_eq!(first.answers, (0, 0));
    let mut rates = [0.0; N];
    rates[0] = 0.1;
    let (p, ev) = wake(&mut l, &mut r, MS, &cmd(1, rates));
    assert!(ev.is_empty());
    let p = p.expect("a new command is answered");
    assert_eq!(p.answers, (5, 1));
    // The next wake-up runs the robot under it for the real time between.
    let (p2, _) = wake(&mut l, &mut r, 3 * MS, &cmd(2, rates));
    let p2 = p2.unwrap();
    assert!((p2.executed[0] - 0.1).abs() < 1e-9, "{}", p2.executed[0]);
    assert!(
        (p2.state.q[0] - 0.2e-3).abs() < 1e-12,
        "2 ms at 0.1 m/s: {}",
        p2.state.q[0]
    );
    // The same command again is nothing new.
    assert_eq!(wake(&mut l, &mut r, 4 * MS, &cmd(2, rates)).0, None);
    assert_eq!(l.counts().commands, 2);
}

#[test]
fn refused_commands_hold_the_robot_still() {
    let (mut l, mut r) = (PlantLoop::<N>::new(WATCHDOG, 0), robot());
    l.start(&mut r);
    let mut bad = [0.0; N];
    bad[1] = f64::NAN;
    let (p, _) = wake(&mut l, &mut r, MS, &cmd(1, bad));
    assert!(p.is_some(), "a refused command is answered too");
    // A daemon of another robot: refused, told once per daemon.
    let mut other = cmd(2, [0.5; N]);
    other.joints = 7;
    let (_, ev) = wake(&mut l, &mut r, 2 * MS, &other);
    assert_eq!(ev, vec![PlantEvent::WrongJointCount { daemon: 7 }]);
    other.seq = 3;
    let (_, ev) = wake(&mut l, &mut r, 3 * MS, &other);
    assert!(ev.is_empty(), "told once");
    // A hold is not a refusal.
    let mut hold = cmd(4, [0.5; N]);
    hold.run = false;
    wake(&mut l, &mut r, 4 * MS, &hold);
    let (p, _) = wake(&mut l, &mut r, 10 * MS, &cmd(5, [0.0; N]));
    assert_eq!(
        p.unwrap().state.q,
        SVector::<f64, N>::zeros(),
        "never moved"
    );
    assert_eq!(l.counts().refused, 3);
    assert_eq!(l.counts().commands, 3, "the other robot's are not ours");
}

#[test]
fn the_watchdog_stops_the_robot_once_and_commands_resume_it() {
    let (mut l, mut r) = (PlantLoop::<N>::new(WATCHDOG, 0), robot());
    l.start(&mut r);
    // Before the first command there is nothing to stop, however long it takes.
    assert_eq!(wake(&mut l, &mut r, 500 * MS, &PlantCommand::NONE).0, None);
    let mut rates = [0.0; N];
    rates[0] = 0.2;
    wake(&mut l, &mut r, 501 * MS, &cmd(1, rates));
    assert_eq!(l.wait_ns(505 * MS), 16 * MS, "until the watchdog is due");
    assert_eq!(
        wake(&mut l, &mut r, 520 * MS, &cmd(1, rates)).0,
        None,
        "not yet"
    );
    let (p, ev) = wake(&mut l, &mut r, 521 * MS, &cmd(1, rates));
    assert_eq!(ev, vec![PlantEvent::WatchdogStopped { after_ns: WATCHDOG }]);
    let p = p.unwrap();
    assert!(p.watchdog);
    let stopped_at = p.state.q[0];
    // Stopped: no motion, and said once.
    let (p, ev) = wake(&mut l, &mut r, 600 * MS, &cmd(1, rates));
    assert!(p.is_none() && ev.is_empty());
    assert_eq!(r.encoders()[0], stopped_at);
    let (p, ev) = wake(&mut l, &mut r, 601 * MS, &cmd(2, rates));
    assert_eq!(ev, vec![PlantEvent::CommandsResumed]);
    assert!(!p.unwrap().watchdog);
    assert_eq!(l.counts().watchdog_trips, 1);
}

#[test]
fn a_slow_daemon_stretches_the_watchdog_to_three_periods() {
    assert_eq!(
        watchdog_for(20 * MS, MS),
        20 * MS,
        "1 kHz: the configured 20 ms"
    );
    assert_eq!(
        watchdog_for(20 * MS, 20 * MS),
        60 * MS,
        "50 Hz: three periods"
    );
    assert_eq!(
        watchdog_for(20 * MS, 0),
        20 * MS,
        "before the first command"
    );
    assert_eq!(
        watchdog_for(20 * MS, u64::MAX),
        20 * MS,
        "a lying period is ignored"
    );
    let (mut l, mut r) = (PlantLoop::<N>::new(WATCHDOG, 0), robot());
    l.start(&mut r);
    let mut slow = cmd(1, [0.0; N]);
    slow.period_ns = 20 * MS;
    wake(&mut l, &mut r, MS, &slow);
    assert_eq!(l.watchdog_ns(), 60 * MS);
    assert_eq!(
        wake(&mut l, &mut r, 40 * MS, &slow).0,
        None,
        "no spurious stop"
    );
}

#[test]
fn the_goodbye_stops_the_robot_and_answers_the_last_command() {
    let (mut l, mut r) = (PlantLoop::<N>::new(WATCHDOG, 0), robot());
    l.start(&mut r);
    wake(&mut l, &mut r, MS, &cmd(7, [0.1; N]));
    let g = l.goodbye(&mut r);
    assert_eq!(
        (g.answers, g.executed),
        ((5, 7), SVector::<f64, N>::zeros())
    );
}

/// A simulator that remembers what it was told the moment each command was taken.
struct Relay {
    sim: SimPlant<N>,
    told: Vec<(f64, u64, u64)>,
}

impl Robot<N> for Relay {
    fn read(&mut self) -> RobotState<N> {
        self.sim.read()
    }
    fn apply(&mut self, omega: &SVector<f64, N>, dt: f64) -> crate::sim::Applied<N> {
        Robot::apply(&mut self.sim, omega, dt)
    }
    fn stop(&mut self) {
        self.sim.halt();
    }
    fn commanded(&mut self, rates: &SVector<f64, N>, seq: u64, sent_ns: u64) {
        self.told.push((rates[0], seq, sent_ns));
    }
    fn is_simulated(&self) -> bool {
        true
    }
}

#[test]
fn a_robot_behind_a_link_is_told_each_new_command_once_as_it_is_taken() {
    let mut l = PlantLoop::<N>::new(WATCHDOG, 0);
    let mut r = Relay {
        sim: robot(),
        told: Vec::new(),
    };
    let mut rates = [0.0; N];
    rates[0] = 0.1;
    let mut events = |_| {};
    l.step(MS, &mut r, &cmd(1, rates), &mut events);
    l.step(2 * MS, &mut r, &cmd(1, rates), &mut events);
    rates[0] = f64::NAN;
    l.step(3 * MS, &mut r, &cmd(2, rates), &mut events);
    // Once per command, with its number and the daemon's stamp; a refused one as zeros.
    assert_eq!(r.told, vec![(0.1, 1, MS), (0.0, 2, 2 * MS)]);
}
