#!/usr/bin/env python3
"""jservo on a ROS 2 graph, measured: the daemon, `jservo-plant ros2` and the bridge
`jservo ros2` on one host, a 500 Hz ros2_control robot on a second and a tip camera on a third
(network namespaces on a bridge; the robot and the camera are Eclipse Cyclone DDS processes,
tests/peers/cyclonedds/), against `jservo sim` with the same camera.

Usage:  cargo build --release --workspace && sudo python3 docs/make-ros2.py [--runs 3]
            [--bridge-rate 100] [--twist] [--latency S] [--endurance S]

Regulation (the default): the youBot 20 cm from its home, the tip from the graph camera only
(30 Hz, 30 ms late, 0.5 mm of noise, Unix-stamped PointStamped). The daemon starts with the
goal (`jservod --goto`), so it first moves every joint for 1 s, as `jservo sim` does. The
status is polled every ~10 ms; the true error is the model's tip at the polled joints
(`jservo-plant kinematics`) against the target. Reported per run: the goal's age at the first
poll within 2 mm (true), the true error after 30 s and the loop's own. The offline case is `jservo sim` to the same
target with the same camera (its CSV's true error), one seed per run.

--twist instead streams 100 Hz twists (5 cm/s along y for 3 s) through the bridge
(--accept-commands) and reports the tip's speed from 1 s to 3 s against the commanded one, and
how long after the last twist the tip stops (under 1 mm/s).

--latency S instead times the commands: from the daemon's loop writing one (its stamp in the
command's layout label) to the robot's process on the other host taking it (a Cyclone listener,
tests/peers/cyclonedds/robot.py --latency-out), over S seconds, against Cyclone's own
`ddsperf` ping-pong between the same two namespaces at the same rate and about the same size
(Debian's cyclonedds-tools, installed by tests/peers/cyclonedds/ddsperf.sh), and against the
same robot taking stamped commands from a Cyclone publisher in Python (peer.py commands: the
link and the robot's own receiving, without jservo), alternating, --runs rounds of each, the plant on any CPU and pinned (--plant-cpu 1: its DDS threads share the
loop's CPU). Both on one kernel clock, so the one-way time needs no clock synchronisation.

--endurance S runs the daemon at 1 kHz with the DDS robot at 500 Hz (plant, bridge and camera
as in the regulation) for S seconds, regulating back and forth between two points every 10 s;
then the same for S seconds without the bridge (the plant takes the model's tip; the camera
still runs, publishing to no one), and then the daemon for S seconds with the simulated plant
and no DDS process at all: the robot's count of commands lost and out of order, the loops'
allocations, and the loop's wake-up p99 of each (`jservo stats`) with their ratios.

Needs root (ip netns) and python3 with venv and PyPI (the Cyclone DDS venv is made by
tests/peers/cyclonedds/setup.sh).
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, ".."))
BIN = os.path.join(ROOT, "target", "release")
PEERS = os.path.join(ROOT, "tests", "peers", "cyclonedds")
MODEL = "base_x,base_y,base_yaw,arm_1,arm_2,arm_3,arm_4,arm_5"
ROBOT_ORDER = "arm_1,arm_2,arm_3,arm_4,arm_5,base_x,base_y,base_yaw"
START_TIP = (0.143, 0.0, 0.648)
TARGET = (START_TIP[0] + 0.1, START_TIP[1] + 0.1, START_TIP[2] - 0.15)
DOMAIN = "7"


def ip(*args):
    subprocess.run(["ip", *args], check=True, capture_output=True)


class Lan:
    """Hosts on one segment: a namespace each, eth0 on a bridge in a switch namespace."""

    def __init__(self, tag, hosts):
        self.sw = f"mkr-{tag}-sw"
        self.hosts = {h: f"mkr-{tag}-{h}" for h in hosts}
        for ns in [self.sw, *self.hosts.values()]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
            ip("netns", "add", ns)
            ip("-n", ns, "link", "set", "lo", "up")
        ip("-n", self.sw, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        ip("-n", self.sw, "link", "set", "br0", "up")
        for i, ns in enumerate(self.hosts.values()):
            ip("-n", self.sw, "link", "add", f"p{i}", "type", "veth", "peer", "name", "eth0",
               "netns", ns)
            ip("-n", self.sw, "link", "set", f"p{i}", "master", "br0", "up")
            ip("-n", ns, "addr", "add", f"10.77.0.{i + 1}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up", "multicast", "on")
            ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")

    def run(self, host, *cmd, **kw):
        return subprocess.Popen(["ip", "netns", "exec", self.hosts[host], *cmd], **kw)

    def close(self):
        for ns in [*self.hosts.values(), self.sw]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def venv_python():
    out = subprocess.run([os.path.join(PEERS, "setup.sh")], check=True, capture_output=True,
                         text=True)
    return os.path.join(out.stdout.strip(), "bin", "python")


def status(robot):
    out = subprocess.run([os.path.join(BIN, "jservo"), "status", "--json", "--robot", robot],
                         capture_output=True, text=True)
    return json.loads(out.stdout) if out.returncode == 0 else None


def jservo(robot, *args):
    return subprocess.run([os.path.join(BIN, "jservo"), *args, "--robot", robot],
                          capture_output=True, text=True)


class Kinematics:
    """`jservo-plant kinematics` as a co-process: the youBot model's tip at joints q."""

    def __init__(self):
        self.p = subprocess.Popen([os.path.join(BIN, "jservo-plant"), "kinematics"],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                  bufsize=1)

    def tip(self, q):
        self.p.stdin.write(json.dumps({"q": q}) + "\n")
        return json.loads(self.p.stdout.readline())["tip"]


def dist(a, b):
    return sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5


def wait(what, cond, patience=90):
    until = time.time() + patience
    while time.time() < until:
        if cond():
            return
        time.sleep(0.05)
    sys.exit(f"waited {patience} s for {what}")


class Setup:
    """Daemon, plant and bridge on `ctl`, the robot on `arm`, the camera on `cam`."""

    def __init__(self, py, tag, bridge_args=(), daemon_args=(), wait_frames=True, bridge=True):
        self.robot = f"mkr-{os.getpid()}-{tag}"
        self.lan = Lan(f"{os.getpid() % 10000}{tag}", ["ctl", "arm", "cam"])
        self.logs = tempfile.mkdtemp(prefix="make-ros2-")
        log = lambda name: open(os.path.join(self.logs, name), "w")  # noqa: E731
        ns = "/jservo/" + self.robot.replace("-", "_")
        self.procs = [
            self.lan.run("arm", py, os.path.join(PEERS, "robot.py"), "--names", ROBOT_ORDER,
                         "--command-joints", MODEL, "--domain", DOMAIN, stdout=log("robot"),
                         stderr=subprocess.STDOUT),
            self.lan.run("cam", py, os.path.join(PEERS, "camera.py"), "--kinematics",
                         os.path.join(BIN, "jservo-plant"), "--names", MODEL, "--topic",
                         ns + "/tip_measurement", "--domain", DOMAIN, stdout=log("camera"),
                         stderr=subprocess.STDOUT),
            self.lan.run("ctl", os.path.join(BIN, "jservod"), "--robot", self.robot,
                         *daemon_args, stdout=log("jservod"), stderr=subprocess.STDOUT),
            self.lan.run("ctl", os.path.join(BIN, "jservo-plant"), "ros2", "--robot",
                         self.robot, "--domain-id", DOMAIN, "--tip-source",
                         "external" if bridge else "model",
                         stdout=log("plant"), stderr=subprocess.STDOUT),
        ]
        wait("the loop running", lambda: (status(self.robot) or {}).get("state") == "running")
        if bridge:
            self.procs.append(self.lan.run(
                "ctl", os.path.join(BIN, "jservo"), "ros2", "--robot", self.robot, "--domain-id",
                DOMAIN, *bridge_args, stdout=log("bridge"), stderr=subprocess.STDOUT))
        if wait_frames:
            wait("the camera's frames",
                 lambda: (status(self.robot) or {}).get("frames_used", 0) > 30)
        self.ns = ns

    def close(self):
        for p in reversed(self.procs):
            p.send_signal(2)
        for p in reversed(self.procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        self.lan.close()


def regulate_live(py, run, bridge_rate):
    # Started with the goal, as `jservo sim` is: the daemon first moves every joint for 1 s
    # (the youBot starts stretched up, at a singularity no small motion leaves), and the goal's
    # age starts after that, as the simulation's t = 0 does.
    goal = ",".join(f"{v:.5f}" for v in TARGET)
    s = Setup(py, f"r{run}", ("--rate", str(bridge_rate)), ("--goto", goal), wait_frames=False)
    fk = Kinematics()
    try:
        t2, final, age = None, None, -1.0
        until = time.time() + 60
        while age < 30 and time.time() < until:
            st = status(s.robot)
            if st is None or st["exciting"] or st["frames_used"] == 0:
                continue
            age = st["goal_age_s"]
            err = dist(fk.tip(st["q"]), TARGET)
            if t2 is None and err <= 2e-3:
                t2 = age
            final = (err, st["error_m"])
            time.sleep(0.01)
        if t2 is None or t2 > 15:
            print(f"(run {run}: slow; the logs are in {s.logs})", file=sys.stderr)
        return t2, final
    finally:
        s.close()


def regulate_sim(seed):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "run.csv")
        subprocess.run([os.path.join(BIN, "jservo"), "sim", "--target",
                        ",".join(f"{v:.5f}" for v in TARGET), "--sensor-rate", "30",
                        "--sensor-latency-ms", "30", "--noise-m", "5e-4", "--seed", str(seed),
                        "--duration", "30", "--out", path], check=True, capture_output=True)
        t2, final = None, None
        with open(path) as f:
            for row in csv.DictReader(f):
                t = float(row["t_s"])
                err = dist([float(row[f"error_{a}_m"]) for a in "xyz"], (0, 0, 0))
                if t >= 0 and t2 is None and err <= 2e-3:
                    t2 = t
                final = err
        return t2, final


def twist(py):
    s = Setup(py, "tw", ("--accept-commands",))
    try:
        samples, t0 = [], time.time()
        pub = s.lan.run("cam", py, os.path.join(PEERS, "peer.py"), "pub", s.ns + "/delta_twist_cmds",
                        "TwistStamped", '{"twist": {"linear": {"x": 0, "y": 0.05, "z": 0}}}',
                        "--count", "300", "--rate", "100", "--domain", DOMAIN,
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while pub.poll() is None or time.time() - t0 < 8:
            st = status(s.robot)
            if st is not None:
                samples.append((st["uptime_s"], st["tip"][1], st["goal"]))
            time.sleep(0.01)
            if time.time() - t0 > 60:
                break
        streamed = [x for x in samples if x[2] == "stream"]
        if len(streamed) < 10:
            sys.exit(f"the twists never became a stream: {samples[-5:]}")
        start, end = streamed[0][0], streamed[-1][0]
        window = [x for x in streamed if start + 1.0 <= x[0] <= end]
        speed = (window[-1][1] - window[0][1]) / (window[-1][0] - window[0][0])
        after = [x for x in samples if x[0] > end]
        stop_s = None
        for a, b in zip(after, after[1:]):
            if abs(b[1] - a[1]) / max(b[0] - a[0], 1e-6) < 1e-3:
                stop_s = a[0] - end
                break
        return speed, stop_s, end - start
    finally:
        s.close()


def percentile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def ddsperf_round(lan, seconds, size):
    """Cyclone's ping-pong from `ctl` to `arm` at 1 kHz: the round trips' per-second p50 and
    p99 (µs), each the median over the seconds."""
    tool = subprocess.run([os.path.join(PEERS, "ddsperf.sh")], check=True, capture_output=True,
                          text=True).stdout.strip()
    pong = lan.run("arm", tool, "-i", "9", "-D", str(seconds + 5), "pong",
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out = subprocess.run(["ip", "netns", "exec", lan.hosts["ctl"], tool, "-i", "9", "-D",
                          str(seconds), "ping", "1000Hz", "size", str(size)],
                         capture_output=True, text=True).stdout
    pong.send_signal(2)
    pong.wait()
    p50, p99 = [], []
    for line in out.splitlines():
        words = line.split()
        if "50%" in words and "99%" in words:
            p50.append(float(words[words.index("50%") + 1].rstrip("us")))
            p99.append(float(words[words.index("99%") + 1].rstrip("us")))
    if not p50:
        sys.exit(f"ddsperf printed no round trips:\n{out}")
    return percentile(p50, 0.5), percentile(p99, 0.5)


def jservo_round(py, lan, run, seconds, plant_args):
    """The daemon and `jservo-plant ros2` on `ctl`, the robot on `arm`: each command's time
    from the loop to the robot's process (µs), and the robot's counts."""
    robot = f"mkr-{os.getpid()}-lat{run}"
    out = os.path.join(tempfile.mkdtemp(prefix="make-ros2-"), "latency")
    procs = [
        lan.run("arm", py, os.path.join(PEERS, "robot.py"), "--names", ROBOT_ORDER,
                "--command-joints", MODEL, "--domain", DOMAIN, "--latency-out", out,
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True),
        lan.run("ctl", os.path.join(BIN, "jservod"), "--robot", robot,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        lan.run("ctl", os.path.join(BIN, "jservo-plant"), "ros2", "--robot", robot, *plant_args,
                "--domain-id", DOMAIN, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                text=True),
    ]
    wait("the loop running", lambda: (status(robot) or {}).get("state") == "running")
    time.sleep(seconds)  # pacing: the measurement's length
    for p in reversed(procs):
        p.send_signal(15 if p is procs[0] else 2)
    said = json.loads(next(l for l in procs[0].communicate(timeout=30)[0].splitlines()
                           if l.startswith("{")))
    procs[1].wait(timeout=30)
    handoff = next((l.split("write", 1)[1].split("(")[0].strip()
                    for l in procs[2].communicate(timeout=30)[0].splitlines()
                    if "loop to DDS write" in l), "?")
    said["handoff"] = handoff
    with open(out) as f:
        lat = [int(x) / 1e3 for x in f]
    # The first second is matching and warming up.
    lat = lat[1000:]
    return percentile(lat, 0.5), percentile(lat, 0.99), said


def cyclone_round(py, lan, seconds):
    """The same robot taking commands from a Cyclone DDS publisher (peer.py commands, Python)
    on `ctl`: the link and the robot's own receiving without jservo, µs."""
    out = os.path.join(tempfile.mkdtemp(prefix="make-ros2-"), "latency")
    robot = lan.run("arm", py, os.path.join(PEERS, "robot.py"), "--names", ROBOT_ORDER,
                    "--command-joints", MODEL, "--domain", DOMAIN, "--latency-out", out,
                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    subprocess.run(["ip", "netns", "exec", lan.hosts["ctl"], py, os.path.join(PEERS, "peer.py"),
                    "commands", "/forward_velocity_controller/commands", "8", "--rate", "1000",
                    "--seconds", str(seconds), "--domain", DOMAIN], check=True)
    robot.send_signal(15)
    robot.communicate(timeout=30)
    with open(out) as f:
        lat = [int(x) / 1e3 for x in f][1000:]
    return percentile(lat, 0.5), percentile(lat, 0.99)


def latency(py, runs, seconds):
    lan = Lan(f"{os.getpid() % 10000}lat", ["ctl", "arm"])
    try:
        print("| round | sender | → robot p50 | p99 | lost | out of order | "
              "of which loop → DDS write | p50 ratio to ddsperf's one way (rtt/2) |")
        print("|---|---|---|---|---|---|---|---|")
        for run in range(1, runs + 1):
            rounds = [(name, jservo_round(py, lan, run, seconds, args))
                      for name, args in (("jservo, any CPU", ()),
                                         ("jservo, --plant-cpu 1", ("--plant-cpu", "1")))]
            c50, c99 = cyclone_round(py, lan, seconds)
            d50, d99 = ddsperf_round(lan, seconds, 128)
            for name, (j50, j99, said) in rounds:
                print(f"| {run} | {name} | {j50:.0f} µs | {j99:.0f} µs | {said['lost']} | "
                      f"{said['out_of_order']} | {said['handoff']} | {j50 / (d50 / 2):.2f} |")
            print(f"| {run} | Cyclone, Python (peer.py) | {c50:.0f} µs | {c99:.0f} µs | | | | "
                  f"{c50 / (d50 / 2):.2f} |")
            print(f"| {run} | ddsperf round trip (C) | {d50:.0f} µs | {d99:.0f} µs | | | | |",
                  flush=True)
    finally:
        lan.close()


def stats(robot):
    out = jservo(robot, "stats", "--json")
    return json.loads(out.stdout) if out.returncode == 0 else None


def back_and_forth(robot, seconds):
    """Goals every 10 s, alternating between two points, for `seconds`; the loop's stats of
    that time (reset at its start)."""
    other = (START_TIP[0] + 0.05, START_TIP[1] - 0.05, START_TIP[2] - 0.1)
    jservo(robot, "stats", "--reset")
    until, k = time.time() + seconds, 0
    while time.time() < until:
        goal = (TARGET, other)[k % 2]
        jservo(robot, "goto", *[f"{v:.5f}" for v in goal])
        k += 1
        time.sleep(min(10.0, max(0.0, until - time.time())))  # pacing: the goals' period
    return stats(robot), k


def endurance(py, seconds):
    """The whole graph (robot, camera, plant, bridge) for `seconds`, then the same without the
    bridge (the camera's tip then reaches no one: the plant takes the model's), then the daemon
    alone with the simulator and no DDS at all: the robot's counts, the allocations, and the
    loop's wake-up figures of each."""
    goal = ",".join(f"{v:.5f}" for v in TARGET)
    runs = {}
    for name, bridge in (("with the bridge", True), ("without the bridge", False)):
        s = Setup(py, "end" if bridge else "nob", (), ("--goto", goal), wait_frames=bridge,
                  bridge=bridge)
        try:
            time.sleep(5)  # pacing: warm-up, out of the figures
            runs[name], goals = back_and_forth(s.robot, seconds)
        finally:
            s.close()
        logs = {n: open(os.path.join(s.logs, n)).read() for n in ("robot", "plant", "jservod")}
        said = json.loads(next(l for l in logs["robot"].splitlines() if l.startswith("{")))
        line = lambda log, key: next((l.strip() for l in log.splitlines() if key in l), "?")  # noqa
        print(f"{name} ({seconds:.0f} s, {goals} goals): robot received {said['received']} "
              f"commands, {said['lost']} lost, {said['out_of_order']} out of order (numbers "
              f"{said['first_seq']} to {said['last_seq']}); plant {line(logs['plant'], 'velocity commands')}; "
              f"{line(logs['jservod'], 'rt allocations')}; plant {line(logs['plant'], 'loop allocations')}",
              flush=True)
    robot = f"mkr-{os.getpid()}-nodds"
    procs = [subprocess.Popen([os.path.join(BIN, "jservod"), "--robot", robot, "--goto", goal],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
             subprocess.Popen([os.path.join(BIN, "jservo-plant"), "sim", "--robot", robot],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        wait("the loop running", lambda: (status(robot) or {}).get("state") == "running")
        time.sleep(5)  # pacing: warm-up, out of the figures
        runs["no DDS, simulated plant"], _ = back_and_forth(robot, seconds)
    finally:
        for p in reversed(procs):
            p.send_signal(2)
            p.wait(timeout=30)
    for name, st in runs.items():
        w = st["wake"]
        print(f"{name}: wake-up p50 {w['p50_us']:.1f} µs, p99 {w['p99_us']:.1f} µs, "
              f"p99.9 {w['p99_9_us']:.1f} µs, max {w['max_us']:.0f} µs over {w['count']} periods")
    p99 = {k: v["wake"]["p99_us"] for k, v in runs.items()}
    print(f"wake-up p99 ratio, with the bridge to without: "
          f"{p99['with the bridge'] / p99['without the bridge']:.3f}; to no DDS: "
          f"{p99['with the bridge'] / p99['no DDS, simulated plant']:.3f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--twist", action="store_true")
    ap.add_argument("--latency", type=float, metavar="S")
    ap.add_argument("--endurance", type=float, metavar="S")
    ap.add_argument("--bridge-rate", type=float, default=100.0,
                    help="the bridge's --rate (it takes tip measurements once a tick)")
    a = ap.parse_args()
    if os.geteuid() != 0:
        sys.exit("needs root: it makes network namespaces")
    py = venv_python()
    if a.latency:
        latency(py, a.runs, a.latency)
        return
    if a.endurance:
        endurance(py, a.endurance)
        return
    if a.twist:
        speed, stop, streamed = twist(py)
        print(f"twists 5 cm/s along y for {streamed:.2f} s: the tip moved at {speed * 100:.3f} cm/s "
              f"({(speed / 0.05 - 1) * 100:+.1f} %), stopped {stop if stop is None else f'{stop:.3f} s'} "
              "after the last streamed setpoint")
        return
    print("| run | live: to 2 mm | live: true error after 30 s | live: loop's error | "
          "sim: to 2 mm | sim: true error after 30 s |")
    print("|---|---|---|---|---|---|")
    for run in range(1, a.runs + 1):
        t2, (true_err, loop_err) = regulate_live(py, run, a.bridge_rate)
        s2, s_err = regulate_sim(run)
        fmt = lambda t: "never" if t is None else f"{t:.2f} s"  # noqa: E731
        print(f"| {run} | {fmt(t2)} | {true_err * 1e3:.3f} mm | {loop_err * 1e3:.3f} mm | "
              f"{fmt(s2)} | {s_err * 1e3:.3f} mm |", flush=True)


if __name__ == "__main__":
    main()
