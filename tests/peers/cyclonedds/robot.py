"""A ros2_control robot for jservo's tests, over Eclipse Cyclone DDS: what a
forward_command_controller (velocity interface) and a joint_state_broadcaster do with ideal
drives. At --rate it integrates the newest velocity command (std_msgs/Float64MultiArray on
--command-topic, in --command-joints' order) into its joints, holds still when commands are
older than --timeout, and publishes sensor_msgs/JointState on --joint-states with its joints
in --names' order (plus a joint no model has, as real robots often list a gripper).

    robot.py --names a,b,c [--command-joints c,a,b] [--q0 0,0,0] [--rate 500] [--timeout 0.1]
             [--latency-out FILE]

Each command jservo-plant sends is numbered and stamped in its layout's label (`velocity
seq=N sent_ns=T`, T the daemon's CLOCK_MONOTONIC when its loop wrote the command): the robot
counts the numbers missing (lost) and those that came after a later one (out of order). Commands
are taken the moment they arrive (a listener on Cyclone's receive thread), and with
--latency-out each one's arrival minus T (ns; one clock, as the namespaces of one host share it)
is written to FILE, one per line.

On SIGTERM or SIGINT it prints one JSON line: the commands received, lost and out of order, and
the joints now.
"""

import argparse
import json
import os
import signal
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from peer import Float64MultiArray, Header, JointState, Time, qos  # noqa: E402

from cyclonedds.core import Listener  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--names", required=True)
    ap.add_argument("--command-joints")
    ap.add_argument("--q0")
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--timeout", type=float, default=0.1)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--joint-states", default="/joint_states")
    ap.add_argument("--command-topic", default="/forward_velocity_controller/commands")
    ap.add_argument("--latency-out")
    a = ap.parse_args()
    names = a.names.split(",")
    controller = a.command_joints.split(",") if a.command_joints else names
    q = [float(x) for x in a.q0.split(",")] if a.q0 else [0.0] * len(names)
    index = [names.index(j) for j in controller]
    dp = DomainParticipant(a.domain)
    arrived, lock = [], threading.Lock()

    def on_data(r):
        # On Cyclone's receive thread: stamp each command as it arrives.
        now = time.monotonic_ns()
        if r is None:
            return  # the reader is being deleted at exit
        samples = [c for c in r.take(N=64) if isinstance(c, Float64MultiArray)]
        with lock:
            arrived.extend((now, c) for c in samples)

    reader = DataReader(dp, Topic(dp, "rt" + a.command_topic, Float64MultiArray), qos=qos(False),
                        listener=Listener(on_data_available=on_data))
    writer = DataWriter(dp, Topic(dp, "rt" + a.joint_states, JointState), qos=qos(False))
    done = []
    signal.signal(signal.SIGTERM, lambda *_: done.append(1))
    signal.signal(signal.SIGINT, lambda *_: done.append(1))
    v, heard, received, refused = [0.0] * len(names), 0.0, 0, 0
    first_seq, last_seq, lost, out_of_order, latencies = None, 0, 0, 0, []
    dt = 1.0 / a.rate
    nxt = time.monotonic()
    while not done:
        now = time.monotonic()
        with lock:
            batch, arrived[:] = list(arrived), []
        for at_ns, c in batch:
            if len(c.data) != len(controller):
                refused += 1
                continue
            received += 1
            heard = now
            for k, i in enumerate(index):
                v[i] = c.data[k]
            stamp = dict(w.split("=", 1) for w in c.layout.dim[0].label.split()[1:]) \
                if c.layout.dim else {}
            if "seq" in stamp:
                seq = int(stamp["seq"])
                first_seq = seq if first_seq is None else first_seq
                if seq <= last_seq:
                    out_of_order += 1
                else:
                    lost += seq - last_seq - 1 if last_seq else 0
                    last_seq = seq
                latencies.append(at_ns - int(stamp["sent_ns"]))
        speed = v if now - heard <= a.timeout else [0.0] * len(names)
        q = [x + s * dt for x, s in zip(q, speed)]
        t = time.time()
        writer.write(JointState(
            header=Header(stamp=Time(sec=int(t), nanosec=int((t % 1) * 1e9)), frame_id=""),
            name=names + ["gripper_finger"],
            position=q + [0.01],
            velocity=speed + [0.0],
            effort=[],
        ))
        nxt += dt
        pause = nxt - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        else:
            nxt = time.monotonic()
    if a.latency_out:
        with open(a.latency_out, "w") as f:
            f.write("".join(f"{x}\n" for x in latencies))
    print(json.dumps({"received": received, "refused": refused, "lost": lost,
                      "out_of_order": out_of_order, "first_seq": first_seq, "last_seq": last_seq,
                      "q": q}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
