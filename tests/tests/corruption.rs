//! A corrupt shared-memory file of a running robot, one at a time, every file of its domain:
//! 64 bytes flipped, or the file truncated to nothing. Whatever iceoryx2 makes of it, the robot
//! must end up safe and said so, no jservo command may hang, and `down` then `up` must bring
//! the robot back without anyone removing files by hand.
//!
//! iceoryx2 trusts its segments, so a corrupt one can still crash a process that reads it
//! (`docs/security.md` says what is and is not protected). What this test holds the processes
//! to, per case:
//! - a process that dies says why in its log (its fatal-signal handler, an error, or its
//!   summary); a daemon that crashed leaves a `crash` record for `jservo faults`;
//! - the plant stops the joints when the daemon's commands stop (its watchdog), and a daemon
//!   that outlives its plant reports `plant-lost`;
//! - `jservo status` answers, refuses, or dies with its last words, within its connect deadline;
//! - `jservo down` leaves nothing running, and `jservo up` works again at once; after the
//!   final `down` no file of the robot is left in `/dev/shm`.

use std::os::unix::fs::FileExt;
use std::path::PathBuf;
use std::process::Output;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use jservo_tests::{code, run_env, stderr, stdout, Live, PATIENCE};
use jservo_wire::domain;

/// Cases run at once: each is a daemon and a plant at 1 kHz, mostly asleep.
const AT_ONCE: usize = 3;

#[derive(Clone, Copy, Debug)]
enum Damage {
    /// 64 bytes, each XORed with 0xFF, at offsets spread over the file.
    Flip,
    /// Cut to 0 bytes (a reader's mapping beyond the end faults with SIGBUS).
    Truncate,
}

impl Damage {
    /// The letter the cases' names carry.
    fn letter(self) -> &'static str {
        match self {
            Damage::Flip => "f",
            Damage::Truncate => "t",
        }
    }
}

/// This robot's `/dev/shm` files, sorted by name.
fn shm_files(r: &Live) -> Vec<PathBuf> {
    let prefix = domain::prefix(r.domain.as_deref().expect("a test domain"), &r.name);
    let mut v: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .collect();
    v.sort();
    v
}

/// A file's kind across runs: iceoryx2's type hash and suffix (the ids in between change).
fn kind(robot: &Live, file: &std::path::Path) -> String {
    let name = file.file_name().unwrap().to_string_lossy().into_owned();
    let domain = robot.domain.as_deref().expect("a test domain");
    let rest = &name[domain::prefix(domain, &robot.name).len()..];
    let hash = rest.get(..8).unwrap_or(rest);
    let suffix = rest.rsplit('.').next().unwrap_or("");
    format!("{suffix}:{hash}")
}

/// Whether `pid` runs (a zombie does not).
fn alive(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            s.rsplit(')')
                .next()
                .and_then(|t| t.split_whitespace().next().map(str::to_owned))
        })
        .is_some_and(|state| state != "Z" && state != "X")
}

fn damage(file: &std::path::Path, how: Damage) -> std::io::Result<()> {
    let f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(file)?;
    match how {
        Damage::Truncate => f.set_len(0),
        Damage::Flip => {
            let len = f.metadata()?.len();
            if len == 0 {
                return Ok(());
            }
            for i in 0..64u64 {
                // Spread over the file, the first bytes (headers) included.
                let at = (i * i * 7919 + i) % len;
                let mut b = [0u8];
                f.read_exact_at(&mut b, at)?;
                f.write_all_at(&[b[0] ^ 0xFF], at)?;
            }
            Ok(())
        }
    }
}

/// Why a dead process ended, as its log says: its last words (the signal), an error, or its
/// normal summary; `None` if it says nothing.
fn said_why(program: &str, log: &str) -> Option<String> {
    if let Some(at) = log.find(&format!("{program}: fatal ")) {
        let sig = log[at..].split_whitespace().nth(2).unwrap_or("");
        return Some(sig.to_owned());
    }
    if log.contains(&format!("{program}: error")) {
        return Some("error".into());
    }
    let summary = match program {
        "jservod" => "jservod: stopped after",
        _ => "jservo-plant: stopped\n",
    };
    log.contains(summary).then(|| "exit".into())
}

/// One case: up, damage the `rank`-th file of `kind`, check the outcome, down, up again.
/// Returns a one-line account, or what went wrong.
fn case(domain: &str, tag: &str, target: &(String, usize), how: Damage) -> Result<String, String> {
    let r = Live::in_domain(domain, tag);
    let outcome = check(&r, target, how);
    if outcome.is_err() {
        // Whatever is left of this case, stopped (best effort: the error is what counts).
        let _ = r.jservo(&["down"]);
    }
    outcome
}

fn check(r: &Live, target: &(String, usize), how: Damage) -> Result<String, String> {
    let (daemon, plant) = r.try_up(&["--no-rt"])?;
    let files: Vec<PathBuf> = shm_files(r)
        .into_iter()
        .filter(|f| kind(r, f) == target.0)
        .collect();
    let Some(file) = files.get(target.1.min(files.len().saturating_sub(1))) else {
        return Err(format!("no {} file this run", target.0));
    };
    damage(file, how).map_err(|e| format!("damaging {}: {e}", file.display()))?;

    // Three clients read the robot through the damaged domain at once: each answers, refuses,
    // or dies with its last words; none hangs (run_env fails the test past PATIENCE; the
    // client's own deadline is 15 s).
    let (domain, name) = (r.domain.as_deref().expect("a test domain"), r.name.as_str());
    let status = || {
        let t = Instant::now();
        let args = ["status", "--json", "--robot", name];
        let o = run_env("jservo", &args, "", &[("JSERVO_DOMAIN", domain)]);
        (o, t.elapsed())
    };
    let reads: Vec<(Output, Duration)> = std::thread::scope(|s| {
        let readers: Vec<_> = (0..3).map(|_| s.spawn(status)).collect();
        readers.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut answers = Vec::new();
    for (o, took) in reads {
        match o.status.code() {
            Some(c @ (0 | 1 | 3)) => answers.push(c.to_string()),
            Some(c) => return Err(format!("status exit {c}: {}", stderr(&o))),
            None if stderr(&o).contains("jservo: fatal ") => answers.push("sig".into()),
            None => return Err(format!("status died silently: {}", stderr(&o))),
        }
        if took > Duration::from_secs(30) {
            return Err(format!("status took {took:?}"));
        }
    }

    // The robot is safe, and whoever died said why.
    let mut deaths = Vec::new();
    for (pid, program) in [(daemon, "jservod"), (plant, "jservo-plant")] {
        if !alive(pid) {
            match said_why(program, &r.log(program)) {
                Some(why) => deaths.push(format!("{program} {why}")),
                None => return Err(format!("{program} died silently: {}", r.log(program))),
            }
        }
    }
    if r.log("jservod").contains("jservod: fatal ") {
        let o = r.jservo(&["faults", "--json"]);
        if !stdout(&o).contains("\"crash\"") {
            return Err(format!("a crash without its record: {}", stdout(&o)));
        }
    }
    let until = Instant::now() + PATIENCE;
    loop {
        let (d, p) = (alive(daemon), alive(plant));
        let plant_stopped = !p || r.log("jservo-plant").contains("watchdog: no command");
        let plant_reported = || {
            let o = r.jservo(&["status", "--json"]);
            stdout(&o).contains("\"plant-lost\"") || o.status.code() != Some(0)
        };
        // Daemon gone: the plant's watchdog must have stopped the joints. Plant gone, daemon
        // alive: its status says plant-lost (or the daemon cannot be read through the damage).
        let safe = match (d, p) {
            (false, _) => plant_stopped,
            (true, false) => plant_reported(),
            (true, true) => true,
        };
        if safe {
            break;
        }
        if Instant::now() > until {
            return Err(format!(
                "not safe after {PATIENCE:?}: daemon alive {d}, plant alive {p}\n{}\n{}",
                r.log("jservod"),
                r.log("jservo-plant")
            ));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let outcome = if deaths.is_empty() {
        "both run".to_owned()
    } else {
        format!("died: {}", deaths.join(", "))
    };

    // Down leaves nothing running; up works at once, without cleanup by hand.
    let o = r.jservo(&["down"]);
    if !matches!(o.status.code(), Some(0 | 3)) {
        return Err(format!("down: {:?} {}", o.status, stderr(&o)));
    }
    let until = Instant::now() + PATIENCE;
    while alive(daemon) || alive(plant) {
        if Instant::now() > until {
            return Err("down left a process running".into());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let (daemon2, plant2) = r
        .try_up(&["--no-rt"])
        .map_err(|e| format!("restart: {e}"))?;
    let o = r.jservo(&["status", "--json"]);
    let restarted = o.status.code() == Some(0) && stdout(&o).contains("\"running\"");
    let o2 = r.jservo(&["down"]);
    if !restarted {
        return Err(format!(
            "after restart, status: {}{}",
            stdout(&o),
            stderr(&o)
        ));
    }
    if o2.status.code() != Some(0) || alive(daemon2) || alive(plant2) {
        return Err(format!("down after restart: {}", stderr(&o2)));
    }
    // The last process out left nothing in /dev/shm.
    let left = shm_files(r);
    if !left.is_empty() {
        return Err(format!("left behind after down: {left:?}"));
    }
    Ok(format!("{outcome}, status {}", answers.join("/")))
}

#[test]
fn flipping_bytes_of_any_shared_memory_file_leaves_the_robot_safe_and_restartable() {
    corrupt_every_file(Damage::Flip);
}

#[test]
fn truncating_any_shared_memory_file_leaves_the_robot_safe_and_restartable() {
    corrupt_every_file(Damage::Truncate);
}

/// Every file of a running robot's domain damaged by `how`, one case per file, a few cases
/// at once (the two kinds of damage are two tests, so the harness runs them side by side).
fn corrupt_every_file(how: Damage) {
    let domain = format!("t{}-corrupt-{}", std::process::id(), how.letter());
    // The files a running robot has, by kind and rank.
    let reference = Live::in_domain(&domain, &format!("ref-{}", how.letter()));
    reference.try_up(&["--no-rt"]).unwrap();
    let files = shm_files(&reference);
    let mut targets: Vec<(String, usize)> = Vec::new();
    for f in &files {
        let k = kind(&reference, f);
        let rank = targets.iter().filter(|t| t.0 == k).count();
        targets.push((k, rank));
    }
    assert_eq!(code(&reference.jservo(&["down"])), 0);
    assert!(
        targets.len() >= 10,
        "a running robot has its blackboards, events and management segment: {files:?}"
    );
    let mut work: Vec<(usize, Damage)> = (0..targets.len()).map(|i| (i, how)).collect();
    work.reverse();
    let work = Mutex::new(work);
    let results = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..AT_ONCE {
            s.spawn(|| loop {
                let Some((i, how)) = work.lock().unwrap().pop() else {
                    return;
                };
                let tag = format!("c{i}{}", how.letter());
                let r = case(&domain, &tag, &targets[i], how);
                results.lock().unwrap().push((i, how, r));
            });
        }
    });
    let mut results = results.into_inner().unwrap();
    results.sort_by_key(|(i, _, _)| *i);
    let mut failed = Vec::new();
    for (i, how, r) in &results {
        let t = &targets[*i];
        match r {
            Ok(account) => println!("{:<26} #{} {how:?}: {account}", t.0, t.1),
            Err(e) => failed.push(format!("{} #{} {how:?}: {e}", t.0, t.1)),
        }
    }
    assert_eq!(results.len(), targets.len());
    assert!(failed.is_empty(), "{}", failed.join("\n\n"));
}

/// The last words, deterministically: a fatal signal sent to the daemon, then to the plant.
#[test]
fn a_fatal_signal_leaves_last_words_a_crash_record_and_a_stopped_robot() {
    let domain = format!("t{}-fatal", std::process::id());
    let r = Live::in_domain(&domain, "fatal");
    let (daemon, plant) = r.try_up(&["--no-rt"]).unwrap();
    // SAFETY: plain syscall on the daemon `up` started.
    unsafe { libc::kill(daemon, libc::SIGSEGV) };
    jservo_tests::wait_until("the plant's watchdog stops the joints", || {
        r.log("jservo-plant").contains("watchdog: no command")
    });
    // The watchdog (20 ms) can trip while the dying daemon is still writing its last words.
    jservo_tests::wait_until("the daemon gone", || !alive(daemon));
    let log = r.log("jservod");
    assert!(
        log.contains("jservod: fatal SIGSEGV") && log.contains("the plant's watchdog stops"),
        "{log}"
    );
    let o = r.jservo(&["faults", "--json"]);
    let faults: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    let crash = faults
        .as_array()
        .and_then(|a| a.iter().find(|f| f["kind"] == "crash"))
        .unwrap_or_else(|| panic!("no crash record: {faults}"));
    assert_eq!(crash["signal"], libc::SIGSEGV);
    assert!(crash["time_unix_s"].as_u64().unwrap() > 1_700_000_000);
    // `down` says the daemon did not stop normally, with its last words.
    let o = r.jservo(&["down"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stdout(&o).contains("did not stop normally") && stdout(&o).contains("fatal SIGSEGV"),
        "{}",
        stdout(&o)
    );
    assert!(!alive(plant));

    // Now the plant: the daemon holds in plant-lost and says so.
    let (daemon, plant) = r.try_up(&["--no-rt"]).unwrap();
    // SAFETY: as above, the plant `up` started.
    unsafe { libc::kill(plant, libc::SIGBUS) };
    jservo_tests::wait_until("the daemon reports plant-lost", || {
        stdout(&r.jservo(&["status", "--json"])).contains("\"plant-lost\"")
    });
    assert!(alive(daemon) && !alive(plant));
    assert!(
        r.log("jservo-plant").contains("jservo-plant: fatal SIGBUS"),
        "{}",
        r.log("jservo-plant")
    );
    assert_eq!(code(&r.jservo(&["down"])), 0);
}
