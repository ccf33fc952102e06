"""Drive a live robot through a figure-eight from Python: go to its centre, then stream the
path's setpoints with their velocities at 100 Hz, and report the tip error seen meanwhile.

Start a robot first (`jservo up`), then:

    python figure_eight.py [--robot youbot] [--period 10] [--loops 1]
"""

import argparse
import math

import numpy as np

import jservo


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="youbot")
    ap.add_argument("--center", default="1.0,0.75,0.25")
    ap.add_argument("--size", type=float, default=0.1, help="half width, metres")
    ap.add_argument("--period", type=float, default=10.0, help="seconds per loop")
    ap.add_argument("--loops", type=int, default=1)
    args = ap.parse_args()
    c = np.array([float(v) for v in args.center.split(",")])
    robot = jservo.connect(args.robot)
    print(robot.goto(c, tolerance=2e-3, timeout=60))
    rate, a, w = 100.0, args.size, 2 * math.pi / args.period

    def path():
        for k in range(int(args.loops * args.period * rate) + 1):
            t = k / rate
            # A lemniscate of Gerono in the horizontal plane.
            p = c + [a * math.sin(w * t), a * math.sin(w * t) * math.cos(w * t), 0.0]
            v = [a * w * math.cos(w * t), a * w * math.cos(2 * w * t), 0.0]
            yield p, v

    errors = []

    def watched():
        for k, sp in enumerate(path()):
            if k % 10 == 0:
                errors.append(robot.status()["error_m"])
            yield sp

    n = robot.stream(watched(), rate_hz=rate)
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    print(f"streamed {n} setpoints; tip error while tracking: RMS {rms * 1e3:.2f} mm, "
          f"max {max(errors) * 1e3:.2f} mm")
    print(robot.goto(c, tolerance=2e-3, timeout=60))


if __name__ == "__main__":
    main()
