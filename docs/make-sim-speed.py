#!/usr/bin/env python3
"""Measures how much faster than real time the offline simulator runs: the wall time of
`jservo sim --duration 60 --ideal-drives` (the paper's regulation, 60 s after the 1 s of
excitation, 61,000 steps at 1 kHz) as a whole process, N runs, and in the same run the
baseline every process pays, `jservo --version` (start, argument parsing, exit).

Usage:  cargo build --release --workspace && python3 docs/make-sim-speed.py [--runs 60]
            [-- extra sim flags]

Prints min and median of both, and the real-time factor (60 s over the sim's wall time) with
and without the process's start. The runs interleave, so a host stall hits both alike.
Python standard library only.
"""
import argparse
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
JSERVO = os.path.join(HERE, "..", "target", "release", "jservo")
SIMULATED_S = 60.0


def wall(args):
    t = time.perf_counter()
    out = subprocess.run([JSERVO, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    took = time.perf_counter() - t
    if out.returncode != 0:
        sys.exit(f"jservo {' '.join(args)} exited {out.returncode}: {out.stderr.decode()}")
    return took


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=60)
    ap.add_argument("extra", nargs="*", help="more `jservo sim` flags (after --)")
    a = ap.parse_args()
    if not os.access(JSERVO, os.X_OK):
        sys.exit(f"{JSERVO} is missing: run `cargo build --release --workspace` first")
    sim = ["sim", "--duration", str(SIMULATED_S), "--ideal-drives", *a.extra]
    runs, starts = [], []
    for _ in range(a.runs):
        runs.append(wall(sim))
        starts.append(wall(["--version"]))
    lo, med = min(runs), statistics.median(runs)
    s_lo, s_med = min(starts), statistics.median(starts)
    print(f"jservo {' '.join(sim)}: {a.runs} runs")
    print(f"  wall             min {lo * 1e3:6.1f} ms   median {med * 1e3:6.1f} ms")
    print(f"  process start    min {s_lo * 1e3:6.1f} ms   median {s_med * 1e3:6.1f} ms")
    print(f"  real time ×      min-based {SIMULATED_S / lo:5.0f}   median-based {SIMULATED_S / med:5.0f}")
    print(f"  without start ×  min-based {SIMULATED_S / (lo - s_lo):5.0f}   "
          f"median-based {SIMULATED_S / (med - s_med):5.0f}")


if __name__ == "__main__":
    main()
