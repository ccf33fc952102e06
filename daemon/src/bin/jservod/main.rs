//! `jservod`: the real-time control daemon.
//!
//! The main thread parses flags, starts the control thread `jservo-rt` (see `rt.rs`), prints
//! what that thread reports through a wait-free ring, and on SIGINT/SIGTERM (or after
//! `--duration`) stops it, prints the timing summary and writes the `.hgrm` files.

mod control;
mod rt;
mod stats;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use clap::Parser;
use jservo_daemon::controller::ControllerConfig;
use jservo_daemon::estimator::{EstimatorKind, EstimatorSetup, KalmanConfig};
use jservo_daemon::servo::Servo;
use jservo_daemon::trajectory::Trajectory;
use jservo_daemon::workspace::Workspace;
use jservo_plant::{Kinematics, ModelKind, YoubotQ, YOUBOT_DOF};
use jservo_wire::alloc_count::CountingAlloc;
use jservo_wire::rt::RtOptions;
use jservo_wire::Names;
use nalgebra::Vector3;

use rt::{Event, Goal, LoopConfig, Setup};

/// Counts the control thread's allocations after warm-up (printed in the summary).
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

const EXIT_CODES: &str = "Exit codes: 0 clean stop (SIGINT, SIGTERM or --duration), \
1 failure (IPC error, another jservod already runs for this robot, control thread died), \
2 usage error.";

/// Paper tracking path by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum TrackArg {
    /// The paper's double loop (eq. 26), 10 s per two loops.
    Paper,
}

/// jservod: the real-time task-space controller with online Jacobian estimation.
///
/// Runs a fixed-rate loop (absolute deadlines on CLOCK_MONOTONIC) that reads the plant's newest
/// tip measurement from shared memory, updates the Jacobian estimate, and writes the joint-rate
/// command, with zero heap allocations per step. Under SCHED_FIFO with locked memory where the
/// system allows it (one warning per refusal otherwise). Start a plant with `jservo-plant sim`
/// for the same --robot. Ctrl-C stops it cleanly and prints the timing statistics.
#[derive(Debug, Parser)]
#[command(name = "jservod", version, about, long_about, after_help = EXIT_CODES)]
struct Cli {
    /// Robot name: the services live under `jservo/<robot>/`.
    #[arg(long, default_value = "youbot")]
    robot: String,
    /// Control rate in Hz (50..=10000).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u32).range(50..=10_000))]
    rate: u32,
    /// SCHED_FIFO priority of the control thread (1..=99).
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=99))]
    priority: u8,
    /// Pin the control thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Skip memory locking, SCHED_FIFO and pinning.
    #[arg(long)]
    no_rt: bool,
    /// Start by driving the tip to X,Y,Z (metres, measurement frame).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_vec3, conflicts_with = "track")]
    goto: Option<[f64; 3]>,
    /// Start by following a trajectory.
    #[arg(long, value_enum)]
    track: Option<TrackArg>,
    /// Proportional gain, 1/s: one value or KX,KY,KZ [default: 0.7, or 1.75 with --track].
    #[arg(long, value_parser = parse_gain)]
    kp: Option<[f64; 3]>,
    /// Jacobian estimator: stkf, stkf-paper, kf, broyden, model.
    #[arg(long, default_value = "stkf", value_parser = parse_estimator)]
    estimator: EstimatorKind,
    /// Add the desired tip velocity to the command (on by default with --track).
    #[arg(long)]
    feedforward: bool,
    /// Kinematic model the controller believes in (initial Jacobian, `model` estimator, limits
    /// of the workspace check).
    #[arg(long, default_value = "youbot-paper")]
    nominal_model: ModelKind,
    /// Joint-rate limit on every joint, m/s or rad/s.
    #[arg(long, default_value_t = 5.0, value_parser = positive)]
    max_rate: f64,
    /// Consecutive steps without a fresh measurement before the plant is declared lost and zero
    /// rates are commanded.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    lost_after: u32,
    /// Write wake.hgrm, compute.hgrm, round_trip.hgrm and period.hgrm here at shutdown.
    #[arg(long, value_name = "DIR")]
    hgrm_dir: Option<PathBuf>,
    /// Stop by itself after this many seconds (as if Ctrl-C were pressed).
    #[arg(long, value_name = "S", value_parser = positive)]
    duration: Option<f64>,
    /// Print the state and tip error once a second on stderr.
    #[arg(long)]
    progress: bool,
    /// Wake this many µs before each deadline and spin to it (0..=200; 0 = plain sleep). Buys a
    /// lower, steadier wake-up latency for CPU time.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=200))]
    spin_us: u64,
    /// At shutdown, also write the summary (percentiles, counters, CPU use) as JSON here.
    #[arg(long, value_name = "FILE")]
    summary_json: Option<PathBuf>,
}

/// CPU seconds (user + system) this process has used.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage fills a zeroed struct.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

use jservo_wire::args::{finite, positive, vec3 as parse_vec3};

fn parse_gain(s: &str) -> Result<[f64; 3], String> {
    let v = if s.contains(',') {
        parse_vec3(s)?
    } else {
        [finite(s)?; 3]
    };
    if v.iter()
        .all(|k| *k > 0.0 && *k <= jservo_daemon::controller::MAX_KP)
    {
        Ok(v)
    } else {
        Err(format!(
            "gains must be > 0 and <= {} 1/s, got `{s}`",
            jservo_daemon::controller::MAX_KP
        ))
    }
}

fn parse_estimator(s: &str) -> Result<EstimatorKind, String> {
    s.parse()
        .map_err(|e: jservo_daemon::estimator::UnknownEstimator| e.to_string())
}

fn print_event(e: &Event) {
    match *e {
        Event::PlantConnected { step, tip } => eprintln!(
            "jservod: plant connected at step {step}, tip [{:.4}, {:.4}, {:.4}]",
            tip[0], tip[1], tip[2]
        ),
        Event::PlantLost { step } => {
            eprintln!("jservod: plant-lost at step {step}: no measurement, commanding zero rates")
        }
        Event::PlantBack { step } => eprintln!("jservod: plant back at step {step}, resuming"),
        Event::Rejected { step, why } => {
            eprintln!("jservod: measurement rejected at step {step}: {why:?}")
        }
        Event::PlantWatchdog { step } => {
            eprintln!("jservod: the plant reports its watchdog stopped the robot (step {step})")
        }
        Event::EstimatorReset { total } => {
            eprintln!("jservod: estimator reset to its initial Jacobian ({total} so far)")
        }
        Event::Armed { step } => eprintln!(
            "jservod: warm-up done at step {step}; counting control-thread allocations from here"
        ),
    }
}

fn run(cli: Cli) -> Result<()> {
    let names = Names::new(&cli.robot)?;
    let nominal_model = cli.nominal_model.build();
    let workspace = Workspace::for_youbot(&nominal_model);
    let goal = match (cli.goto, cli.track) {
        (Some(p), _) => {
            let p = Vector3::from(p);
            workspace
                .check(&p)
                .map_err(|e| anyhow!("--goto refused: {e}"))?;
            Goal::Point(p)
        }
        (None, Some(TrackArg::Paper)) => Goal::Track(Trajectory::PAPER),
        (None, None) => Goal::HoldStart,
    };
    let tracking = matches!(goal, Goal::Track(_));
    let period_ns = 1_000_000_000 / u64::from(cli.rate);
    let ts = period_ns as f64 * 1e-9;
    let nominal: Arc<dyn Kinematics<YOUBOT_DOF>> = Arc::new(nominal_model);
    let kp = cli.kp.unwrap_or([if tracking { 1.75 } else { 0.7 }; 3]);
    let mut controller = ControllerConfig::<YOUBOT_DOF>::new(kp[0], cli.max_rate);
    controller.kp = Vector3::from(kp);
    controller.feedforward = cli.feedforward || tracking;
    controller.validate().map_err(|e| anyhow!("{e}"))?;
    let setup = EstimatorSetup {
        kalman: KalmanConfig::default(),
        broyden_gain: 1.0,
        nominal: Arc::clone(&nominal),
        ts,
    };
    let servo = Servo::new(
        cli.estimator,
        setup,
        controller,
        nominal.jacobian(&YoubotQ::zeros()),
    );

    let stop = Arc::new(AtomicBool::new(false));
    let rt_stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing signal handlers")?;
    }
    let (producer, mut consumer) = rtrb::RingBuffer::<Event>::new(1024);
    let (controls_tx, controls_rx) = rtrb::RingBuffer::<rt::ControlMsg>::new(64);
    let (acks_tx, acks_rx) = rtrb::RingBuffer::<rt::Ack>::new(64);
    // 16 s of samples at 1 kHz: the server drains every millisecond.
    let (samples_tx, samples_rx) = rtrb::RingBuffer::<rt::Sample>::new(16_384);
    let channels = rt::Channels {
        events: producer,
        controls: controls_rx,
        acks: acks_tx,
        samples: samples_tx,
    };
    let (ready_tx, ready_rx) = mpsc::channel();
    let cfg = LoopConfig {
        names: names.clone(),
        period_ns,
        lost_after: cli.lost_after,
        servo,
        nominal,
        goal,
        rt: RtOptions {
            disabled: cli.no_rt,
            priority: cli.priority,
            cpu: cli.cpu,
        },
        spin_ns: cli.spin_us * 1000,
    };
    let thread_stop = Arc::clone(&rt_stop);
    let live = Arc::new(rt::Live::default());
    let thread_live = Arc::clone(&live);
    let handle = std::thread::Builder::new()
        .name("jservo-rt".into())
        .spawn(move || rt::run(cfg, thread_stop, thread_live, channels, ready_tx))
        .context("starting the control thread")?;
    match ready_rx.recv() {
        Ok(Setup::Ready { warnings, cleaned }) => {
            if cleaned > 0 {
                eprintln!("jservod: removed stale resources of {cleaned} dead process(es)");
            }
            for w in warnings {
                eprintln!("jservod: warning: {w}");
            }
        }
        Ok(Setup::Failed(e)) => {
            let _ = handle.join();
            bail!("{e}");
        }
        Err(_) => bail!("the control thread died during setup"),
    }
    let server = control::Server {
        names: names.clone(),
        workspace,
        controls: controls_tx,
        acks: acks_rx,
        samples: samples_rx,
        stop: Arc::clone(&rt_stop),
    };
    let server = std::thread::Builder::new()
        .name("jservo-control".into())
        .spawn(move || server.run())
        .context("starting the control server thread")?;
    eprintln!(
        "jservod: robot `{}` at {} Hz, estimator {}, {}; waiting for the plant \
         (jservo-plant sim --robot {})",
        names.robot(),
        cli.rate,
        cli.estimator,
        match goal {
            Goal::HoldStart => "holding the start position".to_owned(),
            Goal::Point(p) => format!("going to [{}, {}, {}]", p.x, p.y, p.z),
            Goal::Track(_) => "tracking the paper's path".to_owned(),
        },
        names.robot()
    );

    let started = Instant::now();
    let limit = cli.duration.map(Duration::from_secs_f64);
    let mut next_progress = 1.0;
    while !stop.load(Ordering::Relaxed) && !handle.is_finished() {
        while let Ok(e) = consumer.pop() {
            print_event(&e);
        }
        let t = started.elapsed().as_secs_f64();
        if cli.progress && t >= next_progress {
            next_progress += 1.0;
            let state = live.state();
            if state == rt::State::WaitingForPlant {
                eprintln!("jservod: t = {t:5.1} s  {}", state.as_str());
            } else {
                eprintln!(
                    "jservod: t = {t:5.1} s  {:<17} error {:.4e} m",
                    state.as_str(),
                    live.error()
                );
            }
        }
        if limit.is_some_and(|d| started.elapsed() >= d) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    rt_stop.store(true, Ordering::Relaxed);
    match server.join() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => eprintln!("jservod: warning: the control server failed: {e:#}"),
        Err(_) => eprintln!("jservod: warning: the control server panicked"),
    }
    let report = handle
        .join()
        .map_err(|_| anyhow!("the control thread panicked"))?
        .ok_or_else(|| anyhow!("the control thread ended without a report"))?;
    while let Ok(e) = consumer.pop() {
        print_event(&e);
    }

    let c = &report.counters;
    let uptime = started.elapsed().as_secs_f64();
    println!("jservod: stopped after {uptime:.1} s; the last command was a hold");
    println!();
    print!("{}", stats::table(&report.timing));
    println!();
    println!("steps                 {}", c.steps);
    println!("overruns              {}", c.overruns);
    println!("missed measurements   {}", c.misses);
    println!("rejected measurements {}", c.rejected);
    println!("plant losses          {}", c.losses);
    println!("estimator updates     {}", c.updates);
    println!("estimator resets      {}", c.resets);
    println!("final state           {}", report.state.as_str());
    println!(
        "final tip             [{:.5}, {:.5}, {:.5}]",
        report.tip.x, report.tip.y, report.tip.z
    );
    println!(
        "final target          [{:.5}, {:.5}, {:.5}]",
        report.target.x, report.target.y, report.target.z
    );
    println!(
        "final error           {:.3e} m",
        (report.target - report.tip).norm()
    );
    match c.rms_error_after_1s() {
        Some(rms) => println!("rms error after 1 s   {rms:.3e} m"),
        None => println!("rms error after 1 s   - (ran less than 1 s with a plant)"),
    }
    match report.allocations {
        Some((a, f)) => {
            println!("rt allocations        {a} allocs, {f} frees after warm-up");
            let (ra, rf) = report.reconnect_allocations;
            if ra + rf > 0 {
                println!(
                    "                      ({ra} allocs, {rf} frees more in steps without a plant's \
                     answer: iceoryx2's notifier dropping or adding a listener)"
                );
            }
        }
        None => println!("rt allocations        not measured (warm-up not reached)"),
    }
    let cpu = cpu_seconds();
    println!(
        "cpu use               {:.1} % of one core ({cpu:.2} s)",
        100.0 * cpu / uptime
    );
    if let Some(path) = &cli.summary_json {
        let series: serde_json::Map<String, serde_json::Value> = report
            .timing
            .series()
            .iter()
            .map(|(file, _, h)| {
                let mut m = serde_json::Map::new();
                for (q, name) in stats::QUANTILES {
                    let v = if h.is_empty() {
                        0.0
                    } else {
                        h.value_at_quantile(q) as f64 / 1000.0
                    };
                    m.insert(format!("{}_us", name.replace('.', "_")), v.into());
                }
                m.insert("max_us".into(), (h.max() as f64 / 1000.0).into());
                m.insert("count".into(), h.len().into());
                (file.to_string(), serde_json::Value::Object(m))
            })
            .collect();
        let doc = serde_json::json!({
            "series": series,
            "steps": c.steps,
            "overruns": c.overruns,
            "misses": c.misses,
            "rejected": c.rejected,
            "estimator_updates": c.updates,
            "estimator_resets": c.resets,
            "final_error_m": (report.target - report.tip).norm(),
            "rms_error_after_1s_m": c.rms_error_after_1s(),
            "rt_allocations": report.allocations.map(|(a, f)| serde_json::json!({"allocs": a, "frees": f})),
            "rt_reconnect_allocations": {"allocs": report.reconnect_allocations.0, "frees": report.reconnect_allocations.1},
            "uptime_s": uptime,
            "cpu_s": cpu,
            "spin_us": cli.spin_us,
        });
        std::fs::write(path, doc.to_string())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(dir) = &cli.hgrm_dir {
        let files = stats::write_hgrm(&report.timing, dir)
            .with_context(|| format!("writing histograms to {}", dir.display()))?;
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("jservod: error: {e:#}");
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("jservod").chain(args.iter().copied()))
    }

    #[test]
    fn defaults_and_flags() {
        let c = parse(&[]).unwrap();
        assert_eq!((c.rate, c.priority, c.lost_after), (1000, 80, 20));
        assert_eq!(c.estimator, EstimatorKind::Stkf);
        let c = parse(&["--goto", "1,0.75,0.25", "--kp", "1,2,3", "--robot", "r1"]).unwrap();
        assert_eq!(c.goto, Some([1.0, 0.75, 0.25]));
        assert_eq!(c.kp, Some([1.0, 2.0, 3.0]));
        assert_eq!(parse(&["--kp", "0.5"]).unwrap().kp, Some([0.5; 3]));
        assert_eq!(
            parse(&["--track", "paper"]).unwrap().track,
            Some(TrackArg::Paper)
        );
    }

    #[test]
    fn bad_flags_are_refused() {
        for args in [
            &["--rate", "10"][..],
            &["--rate", "20000"],
            &["--priority", "0"],
            &["--priority", "100"],
            &["--goto", "1,2"],
            &["--goto", "nan,0,0"],
            &["--kp", "-1"],
            &["--kp", "1,inf,1"],
            &["--estimator", "ekf"],
            &["--goto", "1,0,0.3", "--track", "paper"],
            &["--max-rate", "0"],
            &["--lost-after", "0"],
        ] {
            assert!(parse(args).is_err(), "{args:?}");
        }
    }
}
