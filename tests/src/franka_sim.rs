//! The franka-sim test peer: Franka's FCI protocol (robot server version 10) on MuJoCo, a
//! Python package from PyPI that no one here wrote. `tests/peers/franka-sim/setup.sh` installs
//! it into a venv under the build directory (once, whichever test comes first), and each test
//! runs its own server on loopback (the arm's pose carries over between connections), with
//! both of its enforcements on.

use std::net::{Ipv4Addr, SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use crate::Proc;

/// The repository's root.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The peer's venv, installed on first use; panics with the installer's output if that fails.
pub fn venv() -> &'static Path {
    static VENV: OnceLock<PathBuf> = OnceLock::new();
    VENV.get_or_init(|| {
        let out = Command::new(root().join("tests/peers/franka-sim/setup.sh"))
            .output()
            .expect("run tests/peers/franka-sim/setup.sh");
        assert!(
            out.status.success(),
            "installing franka-sim failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
    })
}

/// A running franka-sim server, stopped when dropped.
pub struct FrankaSim {
    proc: Proc,
    /// Its command (TCP) port on 127.0.0.1.
    pub port: u16,
}

impl FrankaSim {
    /// Starts a server with the project's FR3 model and waits until it listens; `extra` are
    /// more flags of `tests/peers/franka-sim/serve.py`.
    pub fn start(extra: &[&str]) -> FrankaSim {
        let python = venv().join("bin/python");
        let port = TcpListener::bind((Ipv4Addr::LOCALHOST, 0))
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let mut cmd = Command::new(python);
        cmd.arg(root().join("tests/peers/franka-sim/serve.py"))
            .args(["--port", &port.to_string()])
            .args(extra);
        let proc = Proc::spawn_command(cmd, "franka-sim");
        proc.expect("franka-sim ready on");
        FrankaSim { proc, port }
    }

    /// Its command address.
    pub fn addr(&self) -> SocketAddr {
        SocketAddr::from((Ipv4Addr::LOCALHOST, self.port))
    }

    /// Sends it signal `sig` (`SIGSTOP`: a server that stops answering).
    pub fn signal(&self, sig: i32) {
        self.proc.signal(sig);
    }

    /// What it logged so far.
    pub fn log(&self) -> String {
        self.proc.stderr()
    }
}

impl Drop for FrankaSim {
    fn drop(&mut self) {
        self.proc.signal(libc::SIGCONT);
        self.proc.signal(libc::SIGINT);
        self.proc.wait();
    }
}
