#!/usr/bin/env python3
"""The FR3 through its own protocol, with physics in the loop, against the kinematic
simulator on the same arm: `jservo up --plant franka` on a franka-sim server (the FCI
protocol on MuJoCo, both enforcements on; one server per run, since the arm's pose carries
over between connections), next to `jservo sim --robot-model plant/robots/fr3.urdf` from the
same start to the same target.

Usage:  cargo build --release --workspace && python3 docs/make-franka.py [--estimators stkf,model]
            [--endurance 600] [--official 20]

Regulation: 5 cm and 20 cm from franka-sim's home pose, tip from the robot (the end effector
it reports, moved 0.107 m to the flange). The status is polled every ~5 ms: the time to
within 1 mm (the first poll at or under it) and the error after 40 s. Tracking: a 5 cm circle
at a 5 s period around the home tip, the steady rms from 3 s after the start, read after 25 s.
Prints a markdown table, and the adapter's link counts of each run. --endurance S instead
tracks the circle for S seconds and reports the robot's success rate, polled once a second;
--official S alternates pylibfranka (Franka's own client, a zero-velocity loop) and the adapter
holding still on one server, S seconds each, twice, and reports each one's lowest success rate.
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

    def __init__(self, server, name, estimator):
        self.name = name
        jservo("up", "--robot", name, "--plant", "franka",
               "--robot-ip", f"{server.host}:{server.port}", "--flange-offset-m", "0.107",
               "--estimator", estimator)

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


def mm(v):
    return "-" if v is None else f"{v * 1e3:.3f}"


def s(v):
    return "never" if v is None else f"{v:.2f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--estimators", default="stkf,model")
    ap.add_argument("--endurance", type=float, metavar="S")
    ap.add_argument("--official", type=float, metavar="S")
    a = ap.parse_args()
    venv = subprocess.run([os.path.join(ROOT, "tests", "peers", "franka-sim", "setup.sh")],
                          capture_output=True, text=True, check=True).stdout.strip()
    if a.endurance:
        return endurance(venv, a.endurance)
    if a.official:
        return official(venv, a.official)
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
