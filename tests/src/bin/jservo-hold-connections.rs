//! `jservo-hold-connections tcp HOST:PORT N | unix PATH N [--reconnect]`: a hostile peer for
//! the tests and the flood benchmark. Opens N connections that send nothing and holds them
//! until it is killed; with `--reconnect`, opens a new one for each the daemon hangs up on,
//! so the flood never lets go. Prints `held K` once the N attempts are made (K connected).

use std::io::Read;
use std::net::TcpStream;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;
use std::time::Duration;

enum Conn {
    Tcp(TcpStream),
    Unix(UnixStream),
}

impl Conn {
    fn fd(&self) -> i32 {
        match self {
            Conn::Tcp(s) => s.as_raw_fd(),
            Conn::Unix(s) => s.as_raw_fd(),
        }
    }

    /// Whether the peer has hung up (reads 0 or fails without blocking).
    fn closed(&mut self) -> bool {
        let mut b = [0u8; 64];
        let r = match self {
            Conn::Tcp(s) => s.read(&mut b),
            Conn::Unix(s) => s.read(&mut b),
        };
        match r {
            Ok(0) => true,
            Ok(_) => false,
            Err(e) => e.kind() != std::io::ErrorKind::WouldBlock,
        }
    }
}

fn open(kind: &str, target: &str) -> Option<Conn> {
    let c = match kind {
        "tcp" => Conn::Tcp(
            TcpStream::connect_timeout(&target.parse().ok()?, Duration::from_secs(2)).ok()?,
        ),
        "unix" => Conn::Unix(UnixStream::connect(target).ok()?),
        _ => return None,
    };
    match &c {
        Conn::Tcp(s) => s.set_nonblocking(true).ok()?,
        Conn::Unix(s) => s.set_nonblocking(true).ok()?,
    }
    Some(c)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(kind), Some(target), Some(n)) = (args.first(), args.get(1), args.get(2)) else {
        eprintln!("usage: jservo-hold-connections tcp HOST:PORT N | unix PATH N [--reconnect]");
        std::process::exit(2);
    };
    let n: usize = n.parse().expect("N: a count");
    let reconnect = args.iter().any(|a| a == "--reconnect");
    // As many descriptors as the hard limit allows.
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit/setrlimit read and write the struct.
    unsafe {
        libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim);
        lim.rlim_cur = lim.rlim_max;
        libc::setrlimit(libc::RLIMIT_NOFILE, &lim);
    }
    let mut conns: Vec<Conn> = (0..n).filter_map(|_| open(kind, target)).collect();
    println!("held {}", conns.len());
    loop {
        std::thread::sleep(Duration::from_millis(20));
        if !reconnect {
            continue;
        }
        for c in conns.iter_mut() {
            if c.fd() >= 0 && c.closed() {
                if let Some(fresh) = open(kind, target) {
                    *c = fresh;
                }
            }
        }
    }
}
