#!/usr/bin/env python3
"""The FR3 through its own protocol, with physics in the loop, against the kinematic
simulator on the same arm: `jservo up --plant franka` on a franka-sim server (the FCI
protocol on MuJoCo, both enforcements on; one server per run, since the arm's pose carries
over between connections), next to `jservo sim --robot-model plant/robots/fr3.urdf` from the
same start to the same target.

Usage:  cargo build --release --workspace && python3 docs/make-franka.py [--estimators stkf,model]
            [--endurance 600] [--official 20] [--cycle 15 [--spin-us 150]] [--camera]

Regulation: 5 cm and 20 cm from franka-sim's home pose, tip from the robot (the end effector
it reports, moved 0.107 m to the flange). The status is polled every ~5 ms: the time to
within 1 mm (the first poll at or under it) and the error after 40 s. Tracking: a 5 cm circle
at a 5 s period around the home tip, the steady rms from 3 s after the start, read after 25 s.
Prints a markdown table, and the adapter's link counts of each run. --endurance S instead
tracks the circle for S seconds and reports the robot's success rate, polled once a second;
--official S alternates pylibfranka (Franka's own client, a zero-velocity loop) and the adapter
holding still on one server, S seconds each, twice, and reports each one's lowest success rate;
--camera regulates 5 cm through the uncalibrated camera (--tip-source camera, turned 90
degrees, 100 Hz, 20 ms, 0.5 mm) and reports the estimated and the true error (the FR3 model at
the reported joints); --cycle S alternates them the same way (six rounds) and measures each one's cycle cost on the wire (a state datagram
leaving the server to the command answering it, kernel-stamped on loopback; needs root).
Needs python3 with venv and PyPI (tests/peers/franka-sim/setup.sh installs the peers).
"""
import argparse
import json
import os
import socket
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..")
BIN = os.path.join(ROOT, "target", "release")
FR3 = os.path.join(ROOT, "plant", "robots", "fr3.urdf")
# franka-sim's start: the model's home keyframe.
HOME_Q = "0,0,0,-1.5708,0,1.5708,0.7853"


def jservo(*args, check=True):
    out = subprocess.run([os.path.join(BIN, "jservo"), *args], capture_output=True, text=True)
    if check and out.returncode != 0:
        sys.exit(f"jservo {' '.join(args)} failed ({out.returncode}): {out.stdout}{out.stderr}")
    return out


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A franka-sim server on loopback for one run."""

    def __init__(self, venv, host="127.0.0.1", port=None):
        self.host, self.port = host, port or free_port()
        self.log = open(f"/tmp/franka-sim-{self.port}.log", "w")
        self.proc = subprocess.Popen(
            [os.path.join(venv, "bin", "python"),
             os.path.join(ROOT, "tests", "peers", "franka-sim", "serve.py"),
             "--host", host, "--port", str(self.port)],
            stdout=subprocess.PIPE, stderr=self.log, text=True)
        line = self.proc.stdout.readline()
        if "ready" not in line:
            sys.exit(f"franka-sim did not start: {line}")

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=10)
        self.log.close()


class Robot:
    """`jservo up --plant franka` on a server, brought down at the end."""

    def __init__(self, server, name, estimator, extra=()):
        self.name = name
        jservo("up", "--robot", name, "--plant", "franka",
               "--robot-ip", f"{server.host}:{server.port}", "--flange-offset-m", "0.107",
               "--estimator", estimator, *extra)

    def status(self):
        return json.loads(jservo("status", "--json", "--robot", self.name).stdout)

    def down(self):
        jservo("down", "--robot", self.name)
        run_dir = f"/tmp/jservo-{os.getuid()}/{self.name}"
        base = os.environ.get("XDG_RUNTIME_DIR")
        if base:
            run_dir = os.path.join(base, "jservo", self.name)
        try:
            with open(os.path.join(run_dir, "jservo-plant.log")) as f:
                return [l.strip() for l in f if l.startswith("  ")]
        except OSError:
            return []


def regulate(venv, estimator, offset, seconds=40.0):
    server = Server(venv)
    try:
        return regulate_on(server, estimator, offset, seconds)
    finally:
        server.stop()


def regulate_on(server, estimator, offset, seconds):
    robot = Robot(server, f"mkfr-{os.getpid()}-{estimator}-{int(offset * 100)}", estimator)
    tip = robot.status()["tip"]
    target = [tip[0], tip[1] + offset, tip[2]]
    jservo("goto", *[f"{v:.5f}" for v in target], "--robot", robot.name)
    start = time.monotonic()
    within = None
    while time.monotonic() - start < seconds:
        e = robot.status()["error_m"]
        if within is None and e is not None and e <= 1e-3:
            within = time.monotonic() - start
        time.sleep(0.005)
    final = robot.status()["error_m"]
    link = robot.down()
    sim = json.loads(jservo("sim", "--json", "--robot-model", FR3, "--tip-link", "fr3_link8",
                            "--start", HOME_Q, "--target", ",".join(f"{v:.5f}" for v in target),
                            "--estimator", estimator, "--duration", str(seconds)).stdout)
    return within, final, sim["time_to_1mm_s"], sim["error_m"], link


def track(venv, estimator, seconds=25.0):
    server = Server(venv)
    try:
        return track_on(server, estimator, seconds)
    finally:
        server.stop()


def track_on(server, estimator, seconds):
    robot = Robot(server, f"mkfr-{os.getpid()}-{estimator}-circle", estimator)
    tip = robot.status()["tip"]
    jservo("track", "circle", "--center", ",".join(f"{v:.5f}" for v in tip), "--radius", "0.05",
           "--period", "5", "--robot", robot.name)
    time.sleep(seconds)
    st = robot.status()
    link = robot.down()
    return st["steady_rms_error_m"], link


def endurance(venv, seconds):
    server = Server(venv)
    try:
        robot = Robot(server, f"mkfr-{os.getpid()}-endurance", "stkf")
        tip = robot.status()["tip"]
        jservo("track", "circle", "--center", ",".join(f"{v:.5f}" for v in tip), "--radius",
               "0.05", "--period", "5", "--robot", robot.name)
        start, rates = time.monotonic(), []
        while time.monotonic() - start < seconds:
            st = robot.status()
            if st["link_success_rate"] is not None and time.monotonic() - start > 2:
                rates.append(st["link_success_rate"])
            time.sleep(1.0)
        rms = robot.status()["steady_rms_error_m"]
        link = robot.down()
    finally:
        server.stop()
    print(f"{seconds:.0f} s of the 5 cm circle at 5 s (stkf): steady rms {mm(rms)} mm; success "
          f"rate mean {sum(rates) / len(rates):.4f}, lowest {min(rates):.3f}, "
          f"{sum(r < 0.999 for r in rates)} of {len(rates)} samples under 0.999")
    print("; ".join(" ".join(l.split()) for l in link))


OFFICIAL = """
import sys, time, pylibfranka
robot = pylibfranka.Robot(sys.argv[1], pylibfranka.RealtimeConfig.kIgnore)
control = robot.start_joint_velocity_control(pylibfranka.ControllerMode.JointImpedance)
lowest, cycles, start = 1.0, 0, time.time()
while True:
    state, _ = control.readOnce()
    cycles += 1
    if cycles > 100:
        lowest = min(lowest, state.control_command_success_rate)
    v = pylibfranka.JointVelocities([0.0] * 7)
    v.motion_finished = time.time() - start > float(sys.argv[2])
    control.writeOnce(v)
    if v.motion_finished:
        break
print(lowest)
"""


def official(venv, seconds):
    client = subprocess.run([os.path.join(ROOT, "tests", "peers", "franka-sim", "setup.sh"),
                             "pylibfranka"], capture_output=True, text=True, check=True).stdout.strip()
    # libfranka reaches a robot on port 1337 only: a loopback address of its own.
    server = Server(venv, host="127.0.0.9", port=1337)
    try:
        for k in range(2):
            out = subprocess.run([os.path.join(client, "bin", "python"), "-c", OFFICIAL,
                                  server.host, str(seconds)], capture_output=True, text=True)
            ours = Robot(server, f"mkfr-{os.getpid()}-official-{k}", "stkf")
            time.sleep(seconds)
            link = [l for l in ours.down() if "lowest success rate" in l]
            print(f"run {k + 1}: pylibfranka lowest success rate {float(out.stdout):.3f}; "
                  f"jservo-plant franka {' '.join(link[0].split()[3:]) if link else '?'}")
    finally:
        server.stop()


class Sniffer:
    """The cycle cost as the wire shows it: every state datagram (1377 bytes) and command
    datagram (371 bytes) on loopback, kernel-stamped as it leaves its sender; a command's
    delay is its time minus that of the state with its message_id (each starts with it). One
    measure for any client, jservo's or Franka's. Needs CAP_NET_RAW (root)."""

    STATE, COMMAND = 1377, 371

    def __init__(self):
        import threading
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(3))
        self.sock.bind(("lo", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, 35, 1)  # SO_TIMESTAMPNS
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
        self.sock.settimeout(0.2)
        self.sent, self.delays, self.unanswered, self.running = {}, [], 0, True
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        import struct
        while self.running:
            try:
                data, anc, _, addr = self.sock.recvmsg(4096, socket.CMSG_SPACE(16))
            except socket.timeout:
                continue
            if addr[2] != socket.PACKET_OUTGOING or not anc:
                continue
            sec, nsec = struct.unpack("qq", anc[0][2][:16])
            t = sec + nsec * 1e-9
            ip = data[14:]
            if len(ip) < 20 or ip[9] != 17:
                continue
            payload = ip[(ip[0] & 15) * 4 + 8:]
            if len(payload) == self.STATE:
                self.sent[struct.unpack_from("<Q", payload)[0]] = t
            elif len(payload) == self.COMMAND:
                sent = self.sent.pop(struct.unpack_from("<Q", payload)[0], None)
                if sent is not None:
                    self.delays.append(t - sent)

    def take(self):
        """The delays since the last take, s, sorted; and the states left unanswered."""
        d, self.delays = sorted(self.delays), []
        unanswered, self.sent = len(self.sent), {}
        return d, unanswered

    def stop(self):
        self.running = False
        self.thread.join()


def percentile(sorted_values, p):
    return sorted_values[min(len(sorted_values) - 1, int(p / 100 * len(sorted_values)))]


def cycle(venv, seconds, spin_us=0, rounds=6):
    """The official client and the adapter, S seconds each, in turn, `rounds` times, on one
    server, each holding still (a zero-velocity loop; the adapter under its daemon, as in
    service): host stalls of these VMs fall on both alike. Per client, pooled over rounds."""
    client = subprocess.run([os.path.join(ROOT, "tests", "peers", "franka-sim", "setup.sh"),
                             "pylibfranka"], capture_output=True, text=True, check=True).stdout.strip()
    server = Server(venv, host="127.0.0.9", port=1337)
    sniffer = Sniffer()
    names = ("pylibfranka (libfranka 0.18, Python loop)",
             f"jservo-plant franka (under jservod, --state-spin-us {spin_us})")
    pooled = {n: ([], [], 0, []) for n in names}
    try:
        for k in range(rounds):
            sniffer.take()
            out = subprocess.run([os.path.join(client, "bin", "python"), "-c", OFFICIAL,
                                  server.host, str(seconds)], capture_output=True, text=True)
            d, unanswered = sniffer.take()
            theirs = pooled[names[0]]
            theirs[0].extend(d)
            theirs[1].append(percentile(d, 99) if d else float("nan"))
            theirs[3].append(out.stdout.strip()[:5] or "?")
            pooled[names[0]] = (theirs[0], theirs[1], theirs[2] + unanswered, theirs[3])
            ours = Robot(server, f"mkfr-{os.getpid()}-cycle-{k}", "stkf",
                         ("--state-spin-us", str(spin_us)))
            sniffer.take()
            time.sleep(seconds)
            d, unanswered = sniffer.take()
            link = [l for l in ours.down() if "lowest success rate" in l]
            mine = pooled[names[1]]
            mine[0].extend(d)
            mine[1].append(percentile(d, 99) if d else float("nan"))
            mine[3].append(link[0].split()[3] if link else "?")
            pooled[names[1]] = (mine[0], mine[1], mine[2] + unanswered, mine[3])
    finally:
        sniffer.stop()
        server.stop()
    us = lambda v: f"{v * 1e6:.0f} µs"
    print(f"{rounds} rounds of {seconds:.0f} s each, in turn, on one server:\n")
    print("| client | commands | p50 | p99 | p99.9 | max | p99 per round | unanswered | "
          "lowest success rate per round |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in names:
        d, per_round, unanswered, rates = pooled[name]
        d.sort()
        print(f"| {name} | {len(d)} | {us(percentile(d, 50))} | {us(percentile(d, 99))} | "
              f"{us(percentile(d, 99.9))} | {us(d[-1])} | "
              f"{', '.join(f'{v * 1e6:.0f}' for v in per_round)} | {unanswered} | "
              f"{', '.join(rates)} |")
    a, b = (sorted(pooled[n][0]) for n in names)
    print(f"\np99 ratio, jservo / official: {percentile(b, 99) / percentile(a, 99):.2f} "
          f"(pooled); p50 ratio {percentile(b, 50) / percentile(a, 50):.2f}")


# The uncalibrated camera of the goal: 100 Hz, 20 ms late, 0.5 mm of noise, turned 90 degrees.
CAMERA = ("--tip-source", "camera", "--sensor-yaw-deg", "90", "--sensor-rate", "100",
          "--sensor-latency-ms", "20", "--noise-m", "5e-4")


def true_error(status, target, yaw_deg=90.0):
    """The true tip's distance from the target, both in the camera's frame: the FR3 model at
    the joints the robot reports (its flange, as the adapter's tip), turned by the camera."""
    import math
    out = subprocess.run([os.path.join(BIN, "jservo-plant"), "kinematics", "--robot-model", FR3,
                          "--tip-link", "fr3_link8"], input=json.dumps({"q": status["q"]}),
                         capture_output=True, text=True, check=True).stdout
    x, y, z = json.loads(out)["tip"]
    c, s_ = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    seen = (c * x - s_ * y, s_ * x + c * y, z)
    return math.dist(seen, target)


def camera(venv, estimators, seconds=40.0):
    print("| estimator | 5 cm through the camera: estimated error after 40 s | true error | "
          "within 0.2 mm (estimated) after |")
    print("|---|---|---|---|")
    for est in estimators:
        server = Server(venv)
        try:
            robot = Robot(server, f"mkfr-{os.getpid()}-{est}-camera", est, CAMERA)
            while (robot.status()["frames_used"] or 0) < 10:
                time.sleep(0.05)
            tip = robot.status()["tip"]
            target = [tip[0], tip[1] + 0.05, tip[2]]
            jservo("goto", *[f"{v:.5f}" for v in target], "--robot", robot.name)
            start, within = time.monotonic(), None
            while time.monotonic() - start < seconds:
                e = robot.status()["error_m"]
                if within is None and e is not None and e <= 2e-4:
                    within = time.monotonic() - start
                time.sleep(0.01)
            st = robot.status()
            link = robot.down()
        finally:
            server.stop()
        print(f"| {est} | {mm(st['error_m'])} mm | {mm(true_error(st, target))} mm | "
              f"{s(within)} s |", flush=True)
        keep = [l for l in link if l.split()[0] in ("camera", "lowest", "motion", "reflexes")]
        print("  " + "; ".join(" ".join(l.split()) for l in keep))


def mm(v):
    return "-" if v is None else f"{v * 1e3:.3f}"


def s(v):
    return "never" if v is None else f"{v:.2f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--estimators", default="stkf,model")
    ap.add_argument("--endurance", type=float, metavar="S")
    ap.add_argument("--official", type=float, metavar="S")
    ap.add_argument("--cycle", type=float, metavar="S")
    ap.add_argument("--camera", action="store_true")
    ap.add_argument("--spin-us", type=int, default=0,
                    help="with --cycle: the adapter's --state-spin-us")
    a = ap.parse_args()
    venv = subprocess.run([os.path.join(ROOT, "tests", "peers", "franka-sim", "setup.sh")],
                          capture_output=True, text=True, check=True).stdout.strip()
    if a.endurance:
        return endurance(venv, a.endurance)
    if a.official:
        return official(venv, a.official)
    if a.cycle:
        return cycle(venv, a.cycle, a.spin_us)
    if a.camera:
        return camera(venv, a.estimators.split(","))
    print("| estimator | move | franka-sim: within 1 mm after | final error | jservo sim: within 1 mm after | final error | ratio |")
    print("|---|---|---|---|---|---|---|")
    links = []
    for est in a.estimators.split(","):
        for offset in (0.05, 0.20):
            within, final, sim_within, sim_final, link = regulate(venv, est, offset)
            ratio = f"{within / sim_within:.2f}" if within and sim_within else "-"
            print(f"| {est} | {offset * 100:.0f} cm | {s(within)} s | {mm(final)} mm | "
                  f"{s(sim_within)} s | {mm(sim_final)} mm | {ratio} |", flush=True)
            links.append((f"{est} {offset * 100:.0f} cm", link))
    print()
    print("| estimator | 5 cm circle, 5 s period: steady rms |")
    print("|---|---|")
    for est in a.estimators.split(","):
        rms, link = track(venv, est)
        print(f"| {est} | {mm(rms)} mm |", flush=True)
        links.append((f"{est} circle", link))
    print()
    for what, link in links:
        keep = [l for l in link if l.split()[0] in ("robot", "states", "lowest", "motion", "loop", "foreign", "malformed", "stale")]
        print(f"{what}: " + "; ".join(" ".join(l.split()) for l in keep))


if __name__ == "__main__":
    main()
