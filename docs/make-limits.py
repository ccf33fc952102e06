#!/usr/bin/env python3
"""Measures what the null-space joint-limit avoidance (`--limit-gain`) buys: how close any joint
comes to a position limit, and what it costs in tip error, on 50 random reachable targets and on
the paper's tracking path, with the avoidance off and on.

Usage:  cargo build --release && python3 docs/make-limits.py [--jservo PATH] [--gain G]

Targets: 50 points drawn with a fixed seed from x, y in [-1.2, 1.2] m, z in [0.1, 0.6] m (the
mobile base reaches any x, y; z is what the arm can reach), each a regulation of 15 s from home
with the default sensor and drives. Figures per case: the median and the smallest
`min_limit_distance` (rad: the closest any arm joint came to a limit over the run), the median
final error, and the median steady-state RMS. Python standard library only.
"""
import argparse
import random
import statistics

from simrun import sim



def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--jservo", default="target/release/jservo")
    ap.add_argument("--gain", default="0.5", help="--limit-gain of the 'on' case")
    a = ap.parse_args()
    rng = random.Random(12)
    targets = [
        (round(rng.uniform(-1.2, 1.2), 3), round(rng.uniform(-1.2, 1.2), 3),
         round(rng.uniform(0.1, 0.6), 3))
        for _ in range(50)
    ]
    cases = [("off", ["--limit-gain", "0"]), (f"on (gain {a.gain})", ["--limit-gain", a.gain])]
    print("| runs | avoidance | min distance to a limit: median / smallest [rad] "
          "| final error, median | steady RMS, median | clamps |")
    print("|---|---|---|---|---|---|")
    for name, flags in cases:
        runs = [sim(a.jservo, ["--target=%g,%g,%g" % t] + flags) for t in targets]
        d = [r["min_limit_distance"] for r in runs]
        print(f"| 50 targets | {name} | {statistics.median(d):.3f} / {min(d):.3f} "
              f"| {statistics.median(r['error_m'] for r in runs):.2e} m "
              f"| {statistics.median(r['steady_rms_error_m'] for r in runs):.4f} m "
              f"| {sum(r['joint_clamps'] for r in runs)} |")
    for name, flags in cases:
        runs = [sim(a.jservo, ["--scenario", "tracking", "--seed", str(s)] + flags)
                for s in range(1, 6)]
        d = [r["min_limit_distance"] for r in runs]
        print(f"| tracking, 5 seeds | {name} | {statistics.median(d):.3f} / {min(d):.3f} "
              f"| {statistics.median(r['error_m'] for r in runs):.2e} m "
              f"| {statistics.median(r['steady_rms_error_m'] for r in runs):.4f} m "
              f"| {sum(r['joint_clamps'] for r in runs)} |")


if __name__ == "__main__":
    main()
