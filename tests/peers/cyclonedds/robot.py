"""A ros2_control robot for jservo's tests, over Eclipse Cyclone DDS: what a
forward_command_controller (velocity interface) and a joint_state_broadcaster do with ideal
drives. At --rate it integrates the newest velocity command (std_msgs/Float64MultiArray on
--command-topic, in --command-joints' order) into its joints, holds still when commands are
older than --timeout, and publishes sensor_msgs/JointState on --joint-states with its joints
in --names' order (plus a joint no model has, as real robots often list a gripper).

    robot.py --names a,b,c [--command-joints c,a,b] [--q0 0,0,0] [--rate 500] [--timeout 0.1]

On SIGTERM or SIGINT it prints one JSON line: the commands received and the joints now.
"""

import argparse
import json
import os
import signal
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from peer import Float64MultiArray, Header, JointState, Time, qos  # noqa: E402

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
    a = ap.parse_args()
    names = a.names.split(",")
    controller = a.command_joints.split(",") if a.command_joints else names
    q = [float(x) for x in a.q0.split(",")] if a.q0 else [0.0] * len(names)
    index = [names.index(j) for j in controller]
    dp = DomainParticipant(a.domain)
    reader = DataReader(dp, Topic(dp, "rt" + a.command_topic, Float64MultiArray), qos=qos(False))
    writer = DataWriter(dp, Topic(dp, "rt" + a.joint_states, JointState), qos=qos(False))
    done = []
    signal.signal(signal.SIGTERM, lambda *_: done.append(1))
    signal.signal(signal.SIGINT, lambda *_: done.append(1))
    v, heard, received, refused = [0.0] * len(names), 0.0, 0, 0
    dt = 1.0 / a.rate
    nxt = time.monotonic()
    while not done:
        now = time.monotonic()
        for c in reader.take(N=64):
            if not isinstance(c, Float64MultiArray):
                continue  # a writer gone (an invalid sample says so)
            if len(c.data) != len(controller):
                refused += 1
                continue
            received += 1
            heard = now
            for k, i in enumerate(index):
                v[i] = c.data[k]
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
    print(json.dumps({"received": received, "refused": refused, "q": q}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
