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
