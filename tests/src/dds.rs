//! The ROS 2 side of the bridge's tests: network namespaces the tests make (DDS discovery
//! multicasts on every interface it finds, and this machine's default one leads off it, so
//! every DDS process of a test runs inside one), and Eclipse Cyclone DDS's Python binding from
//! PyPI (`tests/peers/cyclonedds/setup.sh` installs it; `peer.py` declares the ROS 2 messages
//! under their DDS names and echoes or publishes them).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository's root.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A network namespace of the test's own, with only its loopback (up, multicast on); removed
/// when dropped. iceoryx2 works across it (/dev/shm is shared), DDS does not leave it.
pub struct Netns {
    name: String,
}

/// Whether this process may make network namespaces: root, with iproute2 (installed here with
/// apt-get when missing, as root on Debian). CI runs as root; a laptop may not, and the tests
/// that need one say they were skipped.
pub fn netns_allowed() -> bool {
    static ALLOWED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ALLOWED.get_or_init(|| {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            return false;
        }
        let has_ip = || Command::new("ip").arg("-V").output().is_ok();
        if !has_ip() {
            let _ = Command::new("apt-get")
                .args(["install", "-y", "-qq", "iproute2"])
                .output();
        }
        has_ip()
    })
}

fn ip(args: &[&str]) -> Output {
    let o = Command::new("ip").args(args).output().expect("run ip");
    assert!(
        o.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

impl Netns {
    /// A new namespace for `tag` (unique per process).
    pub fn new(tag: &str) -> Netns {
        let name = format!("jsv-{tag}-{}", std::process::id());
        // A namespace left by a killed run of the same pid is replaced.
        let _ = Command::new("ip").args(["netns", "del", &name]).output();
        ip(&["netns", "add", &name]);
        let ns = Netns { name };
        ip(&["netns", "exec", &ns.name, "ip", "link", "set", "lo", "up"]);
        ip(&[
            "netns",
            "exec",
            &ns.name,
            "ip",
            "link",
            "set",
            "lo",
            "multicast",
            "on",
        ]);
        ns
    }

    /// Its name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The IPv4 multicast groups joined on its interface `dev` (`ip maddr`).
    pub fn multicast_groups(&self, dev: &str) -> Vec<String> {
        let o = Command::new("ip")
            .args(["-n", &self.name, "maddr", "show", "dev", dev])
            .output()
            .expect("ip maddr");
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|l| l.trim().strip_prefix("inet "))
            .map(|g| g.split_whitespace().next().unwrap_or("").to_owned())
            .collect()
    }

    /// `program` to run inside it.
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.name]).arg(program);
        c
    }

    /// The interfaces in it, as `ip -o link` names them (only `lo`, unless a test added more).
    pub fn interfaces(&self) -> Vec<String> {
        let o = ip(&["netns", "exec", &self.name, "ip", "-o", "link"]);
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|l| l.split(':').nth(1).map(|s| s.trim().to_owned()))
            .collect()
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip")
            .args(["netns", "del", &self.name])
            .output();
    }
}

/// Hosts on one Ethernet segment, each a namespace with `eth0` (10.77.0.N/24, multicast on,
/// the multicast route through it) on a bridge in a switch namespace of its own: what crosses
/// between them crosses a network, and nothing leaves it. Removed when dropped.
pub struct Lan {
    hosts: Vec<(String, Netns)>,
    switch: Netns,
}

impl Lan {
    /// A segment with the hosts `names` (10.77.0.1, .2, ... in that order).
    pub fn new(tag: &str, names: &[&str]) -> Lan {
        let switch = Netns::new(&format!("{tag}-sw"));
        let sw = switch.name().to_owned();
        ip(&[
            "-n",
            &sw,
            "link",
            "add",
            "br0",
            "type",
            "bridge",
            "mcast_snooping",
            "0",
        ]);
        ip(&["-n", &sw, "link", "set", "br0", "up"]);
        let mut hosts = Vec::new();
        for (i, name) in names.iter().enumerate() {
            let host = Netns::new(&format!("{tag}-{name}"));
            let port = format!("p{i}");
            ip(&[
                "-n",
                &sw,
                "link",
                "add",
                &port,
                "type",
                "veth",
                "peer",
                "name",
                "eth0",
                "netns",
                host.name(),
            ]);
            ip(&["-n", &sw, "link", "set", &port, "master", "br0", "up"]);
            let h = host.name().to_owned();
            let addr = format!("10.77.0.{}/24", i + 1);
            ip(&["-n", &h, "addr", "add", &addr, "dev", "eth0"]);
            ip(&["-n", &h, "link", "set", "eth0", "up", "multicast", "on"]);
            ip(&["-n", &h, "route", "add", "224.0.0.0/4", "dev", "eth0"]);
            hosts.push(((*name).to_owned(), host));
        }
        Lan { hosts, switch }
    }

    /// The host `name`.
    pub fn host(&self, name: &str) -> &Netns {
        &self
            .hosts
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no host {name}"))
            .1
    }

    /// Takes host `name`'s link to the switch down (false) or up (true): its cable pulled.
    pub fn cable(&self, name: &str, up: bool) {
        let i = self
            .hosts
            .iter()
            .position(|(n, _)| n == name)
            .expect("a host");
        let port = format!("p{i}");
        let state = if up { "up" } else { "down" };
        ip(&["-n", self.switch.name(), "link", "set", &port, state]);
    }
}

/// The Cyclone DDS venv's python, installed on first use; panics with the installer's output
/// if that fails.
pub fn cyclone_python() -> PathBuf {
    crate::install("tests/peers/cyclonedds/setup.sh", &[]).join("bin/python")
}

/// A file of the Cyclone DDS peer (`tests/peers/cyclonedds/NAME`).
pub fn peer_file(name: &str) -> PathBuf {
    root().join("tests/peers/cyclonedds").join(name)
}

/// `peer.py ARGS...` inside `ns`, to completion.
pub fn peer(ns: &Netns, args: &[&str]) -> Output {
    let mut c = ns.command(cyclone_python());
    c.arg(root().join("tests/peers/cyclonedds/peer.py"))
        .args(args);
    c.output().expect("run the Cyclone DDS peer")
}

/// `peer.py graph NODE DISTRO --domain D` inside `ns`: the node's entry on
/// `ros_discovery_info` read in `distro`'s format, with what Cyclone discovered, as JSON.
pub fn graph(ns: &Netns, domain: u16, node: &str, distro: &str) -> serde_json::Value {
    let d = domain.to_string();
    let o = peer(ns, &["graph", node, distro, "--domain", &d]);
    assert!(
        o.status.success(),
        "graph {node}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON line")
}

/// `peer.py echo TOPIC TYPE --count N --domain D` inside `ns`: the samples, as JSON values.
pub fn echo(
    ns: &Netns,
    domain: u16,
    topic: &str,
    ty: &str,
    count: usize,
) -> Vec<serde_json::Value> {
    let d = domain.to_string();
    let n = count.to_string();
    let o = peer(
        ns,
        &[
            "echo",
            topic,
            ty,
            "--count",
            &n,
            "--domain",
            &d,
            "--timeout",
            "60",
        ],
    );
    assert!(
        o.status.success(),
        "echo {topic}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

/// `peer.py pub TOPIC TYPE JSON --domain D EXTRA...` inside `ns` (it waits up to 60 s for a
/// reader to match, unless EXTRA gives another --timeout).
pub fn publish(ns: &Netns, domain: u16, topic: &str, ty: &str, json: &str, extra: &[&str]) {
    let d = domain.to_string();
    let mut args = vec!["pub", topic, ty, json, "--domain", &d];
    args.extend_from_slice(extra);
    let o = peer(ns, &args);
    assert!(
        o.status.success(),
        "pub {topic}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}
