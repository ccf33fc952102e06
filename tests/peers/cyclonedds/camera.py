"""A tip camera on the ROS 2 graph for jservo's tests, over Eclipse Cyclone DDS: it sees the
robot's joints (sensor_msgs/JointState), captures the tip --rate times a second (the model's
forward kinematics, from `jservo-plant kinematics`, the project's own), and publishes each
frame --latency-ms later as geometry_msgs/PointStamped, stamped with its capture time (Unix
time, as ROS stamps are) and with Gaussian noise of --noise-m per axis.

    camera.py --kinematics BIN --names a,b,c --topic /jservo/r/tip_measurement
              [--rate 30] [--latency-ms 30] [--noise-m 5e-4] [--seed 1] [--domain 0]

--names is the model's joint order (what the kinematics takes). On SIGTERM it prints one JSON
line: the frames published.
"""

import argparse
import collections
import json
import os
import random
import signal
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from peer import Header, JointState, Point, PointStamped, Time, qos  # noqa: E402

from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--kinematics", required=True)
    ap.add_argument("--names", required=True)
    ap.add_argument("--topic", required=True)
    ap.add_argument("--rate", type=float, default=30.0)
    ap.add_argument("--latency-ms", type=float, default=30.0)
    ap.add_argument("--noise-m", type=float, default=5e-4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--domain", type=int, default=0)
    a = ap.parse_args()
    names = a.names.split(",")
    rng = random.Random(a.seed)
    fk = subprocess.Popen([a.kinematics, "kinematics"], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, text=True, bufsize=1)
    dp = DomainParticipant(a.domain)
    joints = DataReader(dp, Topic(dp, "rt/joint_states", JointState), qos=qos(True))
    writer = DataWriter(dp, Topic(dp, "rt" + a.topic, PointStamped), qos=qos(False))
    done = []
    signal.signal(signal.SIGTERM, lambda *_: done.append(1))
    signal.signal(signal.SIGINT, lambda *_: done.append(1))
    q, flight, published = None, collections.deque(), 0
    period, latency = 1.0 / a.rate, a.latency_ms * 1e-3
    next_capture = time.monotonic()
    while not done:
        for s in joints.take(N=64):
            if isinstance(s, JointState) and all(n in s.name for n in names):
                q = [s.position[s.name.index(n)] for n in names]
        now = time.monotonic()
        if q is not None and now >= next_capture:
            fk.stdin.write(json.dumps({"q": q}) + "\n")
            tip = json.loads(fk.stdout.readline())["tip"]
            seen = [x + rng.gauss(0.0, a.noise_m) for x in tip]
            flight.append((now + latency, time.time(), seen))
            next_capture += period
        while flight and flight[0][0] <= now:
            _, captured, p = flight.popleft()
            writer.write(PointStamped(
                header=Header(stamp=Time(sec=int(captured), nanosec=int((captured % 1) * 1e9)),
                              frame_id=""),
                point=Point(x=p[0], y=p[1], z=p[2])))
            published += 1
        time.sleep(0.001)
    fk.stdin.close()
    print(json.dumps({"published": published}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
