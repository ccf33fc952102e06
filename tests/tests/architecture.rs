//! The architecture invariants that a machine can check (docs/ARCHITECTURE.md):
//!
//! - the pure crates (`jservo-model`, `jservo-core`) depend only on maths crates: `cargo tree`
//!   shows no IPC, CLI, serialisation, OS or logging crate (an allowlist, so a new dependency is
//!   a decision that edits this file, never an accident);
//! - their clippy configuration refuses clocks, files, threads and printing (`.ci/run` runs
//!   clippy with `-D warnings`);
//! - no file of the project points at notes outside the repository.

use std::path::{Path, PathBuf};
use std::process::Command;

/// What the pure crates may depend on: linear algebra, numerics, seeded randomness.
const PURE_DEPENDENCIES: &[&str] = &[
    "approx",
    "bytemuck",
    "libm",
    "matrixmultiply",
    "nalgebra",
    "num-complex",
    "num-integer",
    "num-rational",
    "num-traits",
    "ppv-lite86",
    "rand",
    "rand_chacha",
    "rand_core",
    "rand_distr",
    "rawpointer",
    "safe_arch",
    "simba",
    "typenum",
    "wide",
    "zerocopy",
    "jservo-model",
    "jservo-core",
];

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

fn dependencies(krate: &str) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let out = Command::new(cargo)
        .args(["tree", "-p", krate, "-e", "normal", "--prefix", "none"])
        .args(["--offline", "--format", "{p}"])
        .current_dir(workspace())
        .output()
        .expect("cargo tree");
    assert!(
        out.status.success(),
        "cargo tree -p {krate}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut names: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect();
    names.sort();
    names.dedup();
    names
}

#[test]
fn the_pure_crates_depend_only_on_maths() {
    for krate in ["jservo-model", "jservo-core"] {
        let deps = dependencies(krate);
        assert!(deps.contains(&"nalgebra".to_owned()), "{krate}: {deps:?}");
        for d in &deps {
            assert!(
                PURE_DEPENDENCIES.contains(&d.as_str()),
                "{krate} depends on `{d}`, which is not a maths crate: the core must stay \
                 pure (I/O, IPC, CLI and OS belong to jservo-wire, jservo-flags and the \
                 binaries). If `{d}` is maths, add it to PURE_DEPENDENCIES."
            );
        }
    }
    // The edge does depend on them: the check above is not vacuous.
    let wire = dependencies("jservo-wire");
    assert!(wire.contains(&"iceoryx2".to_owned()), "{wire:?}");
}

#[test]
fn the_pure_crates_refuse_clocks_files_threads_and_printing() {
    for dir in ["daemon/core", "plant/model"] {
        let path = workspace().join(dir).join("clippy.toml");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
        let cfg: toml::Table = text.parse().expect("clippy.toml is TOML");
        let paths = |key: &str| -> Vec<String> {
            cfg[key]
                .as_array()
                .unwrap_or_else(|| panic!("{dir}/clippy.toml has no {key}"))
                .iter()
                .map(|v| v["path"].as_str().unwrap().to_owned())
                .collect()
        };
        let methods = paths("disallowed-methods");
        for m in [
            "std::time::Instant::now",
            "std::time::SystemTime::now",
            "std::thread::spawn",
            "std::fs::File::open",
            "std::io::stdout",
        ] {
            assert!(methods.iter().any(|x| x == m), "{dir}: {m} not refused");
        }
        let macros = paths("disallowed-macros");
        assert!(macros.iter().any(|x| x == "std::println"), "{dir}");
    }
}

#[test]
fn nothing_points_outside_the_repository() {
    let out = Command::new("git")
        .args(["ls-files"])
        .current_dir(workspace())
        .output()
        .expect("git ls-files");
    if !out.status.success() {
        eprintln!("not a git checkout: skipped");
        return;
    }
    let mut offenders = Vec::new();
    for file in String::from_utf8_lossy(&out.stdout).lines() {
        if file.ends_with(".lock") || file.ends_with(".ttf") || file.ends_with(".png") {
            continue;
        }
        let Ok(text) = std::fs::read_to_string(workspace().join(file)) else {
            continue;
        };
        // The project's own notes live in docs/; these paths are outside the repository.
        let outside = ["../", "shared", "/"].concat();
        if text.contains(&outside) || text.contains(&["`shared", "/"].concat()) {
            offenders.push(file.to_owned());
        }
    }
    assert!(
        offenders.is_empty(),
        "these files cite notes outside the repository: {offenders:?}"
    );
}

/// Every Rust file of the project, as `git` lists it (the fuzz targets' crate included).
fn rust_files() -> Vec<PathBuf> {
    let out = Command::new("git")
        .args(["ls-files", "*.rs"])
        .current_dir(workspace())
        .output()
        .expect("git ls-files");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| workspace().join(l))
        .collect()
}

/// Tidy, as rust-analyzer's `xtask tidy` is: every module says what it is for in its first
/// line (`//!`), and no test sleeps a fixed time to let something happen: every sleep in a
/// test is the pause of a poll loop that checks a deadline (`until`, `PATIENCE`, `Instant`),
/// or a peer's pacing marked `// pacing: why` on the line before.
#[test]
fn tidy_every_module_is_documented_and_tests_wait_for_conditions() {
    let files = rust_files();
    if files.is_empty() {
        eprintln!("not a git checkout: skipped");
        return;
    }
    let mut undocumented = Vec::new();
    let mut fixed_sleeps = Vec::new();
    for f in &files {
        let Ok(text) = std::fs::read_to_string(f) else {
            continue;
        };
        let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
        if !first.starts_with("//!") {
            undocumented.push(f.display().to_string());
        }
        let rel = f.strip_prefix(workspace()).unwrap_or(f);
        // The tests and their helpers (not the hostile peer's binary, which holds on purpose).
        if !rel.starts_with("tests") || rel.starts_with("tests/src/bin") {
            continue;
        }
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            if !code.contains("thread::sleep(") || code.contains('"') {
                continue;
            }
            // A peer the test plays paces itself at a rate, and says so.
            if i > 0 && lines[i - 1].trim_start().starts_with("// pacing:") {
                continue;
            }
            // The loop the sleep is in: the nearest line above, less indented, that opens one.
            let indent = line.len() - line.trim_start().len();
            let start = (0..i).rev().find(|&j| {
                let l = lines[j];
                let d = l.len() - l.trim_start().len();
                let t = l.trim_start();
                d < indent
                    && (t.starts_with("loop")
                        || t.starts_with("while ")
                        || t.starts_with("for ")
                        || t.contains("= loop {")
                        || t.contains("=> loop {")
                        || t.contains("move || loop {"))
            });
            let polls = start.is_some_and(|s| {
                lines[s..i].iter().any(|l| {
                    ["until", "PATIENCE", "Instant", "deadline", "give_up"]
                        .iter()
                        .any(|w| l.contains(w))
                })
            });
            if !polls {
                fixed_sleeps.push(format!("{}:{}", rel.display(), i + 1));
            }
        }
    }
    assert!(
        undocumented.is_empty(),
        "modules without a `//!` line: {undocumented:?}"
    );
    assert!(
        fixed_sleeps.is_empty(),
        "sleeps that are not a poll loop's pause (wait for a condition under a deadline \
         instead): {fixed_sleeps:?}"
    );
}

/// The direct dependencies of `krate`.
fn direct_dependencies(krate: &str) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let out = Command::new(cargo)
        .args(["tree", "-p", krate, "-e", "normal", "--depth", "1"])
        .args(["--prefix", "none", "--offline", "--format", "{p}"])
        .current_dir(workspace())
        .output()
        .expect("cargo tree");
    assert!(out.status.success(), "cargo tree -p {krate}");
    let mut names: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .filter(|n| n != krate)
        .collect();
    names.sort();
    names.dedup();
    names
}

/// The wire contract is iceoryx2, the core's types and the OS glue every process needs (the
/// clock, real-time setup, histograms, the iceoryx2 configuration as TOML, the status as
/// JSON): never a CLI, a recording, a robot description or a plotting crate.
#[test]
fn the_wire_crate_takes_only_iceoryx2_the_core_and_os_glue() {
    const WIRE: &[&str] = &[
        "hdrhistogram",
        "iceoryx2",
        "iceoryx2-bb-system-types",
        "jservo-core",
        "libc",
        "serde_json",
        "thread-priority",
        "toml",
    ];
    for d in direct_dependencies("jservo-wire") {
        assert!(
            WIRE.contains(&d.as_str()),
            "jservo-wire depends on `{d}`: the wire contract takes only iceoryx2, the core and \
             OS glue (if `{d}` is OS glue, add it to WIRE)"
        );
    }
}

/// The client is an operator's program: it prints, parses, plots and talks to the daemon, and
/// leaves every piece of maths (kinematics, filters, the step benchmark's kernels, a run's
/// set-up on another arm) to the libraries, so those are what a test or a binding can reuse.
#[test]
fn the_client_takes_no_maths_crate() {
    const MATHS: &[&str] = &[
        "nalgebra",
        "simba",
        "num-traits",
        "rand",
        "rand_distr",
        "ndarray",
    ];
    for d in direct_dependencies("jservo-client") {
        assert!(
            !MATHS.contains(&d.as_str()),
            "jservo-client depends on `{d}`: its maths belongs in jservo_core or jservo_model"
        );
    }
}
