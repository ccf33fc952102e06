//! The franka-sim test peer: Franka's FCI protocol (robot server version 10) on MuJoCo, a
//! Python package from PyPI that no one here wrote. `tests/peers/franka-sim/setup.sh` installs
//! it into a venv under the build directory (once, whichever test comes first), and each test
//! runs its own server on loopback (the arm's pose carries over between connections), with
//! both of its enforcements on.

use std::net::{Ipv4Addr, SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::Proc;

/// The repository's root.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The venv of `peer` (`franka-sim`, or `pylibfranka`, Franka's own Python client),
/// installed on first use (the installer reuses a venv it made); panics with the installer's
/// output if that fails.
pub fn venv(peer: &str) -> PathBuf {
    crate::install("tests/peers/franka-sim/setup.sh", &[peer])
}

/// A running franka-sim server, stopped when dropped.
pub struct FrankaSim {
    /// One server at a time in this process: MuJoCo in Python takes 14–40 % of a core, and
    /// two or three of them beside the other tests overloaded the physics on 2 cores (it then
    /// runs slower than real time and the robot's cycles come late). Released once the
    /// server has stopped.
    _one_at_a_time: std::sync::MutexGuard<'static, ()>,
    proc: Proc,
    /// Its loopback address.
    pub host: Ipv4Addr,
    /// Its command (TCP) port.
    pub port: u16,
    /// Killed and reaped already ([`FrankaSim::kill9`]).
    killed: bool,
}

impl FrankaSim {
    /// Starts a server with the project's FR3 model and waits until it listens; `extra` are
    /// more flags of `tests/peers/franka-sim/serve.py`.
    pub fn start(extra: &[&str]) -> FrankaSim {
        let port = TcpListener::bind((Ipv4Addr::LOCALHOST, 0))
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        FrankaSim::start_at(Ipv4Addr::LOCALHOST, port, extra)
    }

    /// A server on the robot's own port, 1337, at a loopback address of its own (libfranka
    /// reaches a robot at that port only).
    pub fn start_on_robot_port(extra: &[&str]) -> FrankaSim {
        // One address per server of this process (the tests of one binary run side by side).
        static SERVERS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = SERVERS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let pid = std::process::id();
        let host = Ipv4Addr::new(
            127,
            77 + (n % 8) as u8,
            (pid >> 8) as u8,
            (pid as u8).max(2),
        );
        FrankaSim::start_at(host, jservo_franka::wire::COMMAND_PORT, extra)
    }

    fn start_at(host: Ipv4Addr, port: u16, extra: &[&str]) -> FrankaSim {
        static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());
        // (A test that failed while holding it does not stop the others.)
        let turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
        let python = venv("franka-sim").join("bin/python");
        let mut cmd = Command::new(python);
        cmd.arg(root().join("tests/peers/franka-sim/serve.py"))
            .args(["--host", &host.to_string(), "--port", &port.to_string()])
            .args(extra);
        let proc = Proc::spawn_command(cmd, "franka-sim");
        proc.expect("franka-sim ready on");
        FrankaSim {
            _one_at_a_time: turn,
            proc,
            host,
            port,
            killed: false,
        }
    }

    /// Its command address.
    pub fn addr(&self) -> SocketAddr {
        SocketAddr::from((self.host, self.port))
    }

    /// Sends it signal `sig` (`SIGSTOP`: a server that stops answering).
    pub fn signal(&self, sig: i32) {
        self.proc.signal(sig);
    }

    /// `kill -9` the server, and reap it.
    pub fn kill9(&mut self) {
        self.proc.kill9();
        self.killed = true;
    }

    /// What it logged so far.
    pub fn log(&self) -> String {
        self.proc.stderr()
    }
}

impl Drop for FrankaSim {
    fn drop(&mut self) {
        if self.killed {
            return;
        }
        self.proc.signal(libc::SIGCONT);
        self.proc.signal(libc::SIGINT);
        self.proc.wait();
    }
}
