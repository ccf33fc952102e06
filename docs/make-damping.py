#!/usr/bin/env python3
"""Measures what the speed-widened damping band (`--speed-damping K`) buys and costs: the
paper's tracking path with real drives through the camera, one step late at 1 kHz and with the
sensor turned 120 degrees; the same path with ideal drives (where the band has little to do);
and regulation through the camera (where it must change nothing), for K = 0 (the fixed band
alone, as before the band existed) to 0.8.

Usage:  cargo build --release && python3 docs/make-damping.py [--jservo PATH] [--seeds N]

Cells are medians over seeds 1..N (default 15) of `steady_rms_error_m` (tracking with real
drives), `rms_error_after_1s_m` (ideal drives) and `error_m` (regulation), with the max/min
ratio over the seeds in brackets for the camera's `stkf`. The default K, 0.4, was chosen on
seeds 6..20 and is shown here on seeds 1..N. Python standard library only.
"""
import argparse
import statistics
from concurrent.futures import ThreadPoolExecutor

from simrun import sim

CAMERA = ["--sensor-rate", "100", "--sensor-latency-ms", "20", "--noise-m", "5e-4",
          "--actuator-tau-ms", "20"]
LATE = ["--delay-steps", "1", "--noise-m", "1e-4"]
TRACK = ["--scenario", "tracking", "--feedforward"]
KS = ["0", "0.2", "0.4", "0.6", "0.8"]
# (column, flags, estimator, key)
CASES = [
    ("camera, `stkf`", CAMERA + TRACK, "stkf", "steady_rms_error_m"),
    ("camera, `model`", CAMERA + TRACK, "model", "steady_rms_error_m"),
    ("camera + 120° yaw, `stkf`", CAMERA + TRACK + ["--sensor-yaw-deg", "120"], "stkf",
     "steady_rms_error_m"),
    ("1 step late, `stkf`", LATE + TRACK, "stkf", "steady_rms_error_m"),
    ("1 step late, `model`", LATE + TRACK, "model", "steady_rms_error_m"),
    ("ideal drives, `stkf`", ["--ideal-drives"] + TRACK, "stkf", "rms_error_after_1s_m"),
    ("ideal drives, `model`", ["--ideal-drives"] + TRACK, "model", "rms_error_after_1s_m"),
    ("camera regulation, `stkf`", CAMERA, "stkf", "error_m"),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--jservo", default="target/release/jservo")
    ap.add_argument("--seeds", type=int, default=15)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    seeds = range(1, a.seeds + 1)
    pool = ThreadPoolExecutor(max_workers=a.jobs)
    runs = {
        (k, i): [pool.submit(sim, a.jservo, flags + ["--estimator", est, "--speed-damping", k,
                                                     "--seed", str(s)]) for s in seeds]
        for k in KS for i, (_, flags, est, _) in enumerate(CASES)
    }
    print("| K | " + " | ".join(c[0] for c in CASES) + " |")
    print("|---" * (len(CASES) + 1) + "|")
    for k in KS:
        cells = []
        for i, (_, _, _, key) in enumerate(CASES):
            v = [f.result()[key] for f in runs[(k, i)]]
            cell = f"{statistics.median(v):.3g}"
            if i == 0:
                cell += f" ({max(v) / min(v):.2f})"
            cells.append(cell)
        print(f"| {k} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
