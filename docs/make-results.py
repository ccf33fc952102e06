#!/usr/bin/env python3
"""Regenerates the tables of docs/results.md from `jservo sim --json`.

Usage:  cargo build --release && python3 docs/make-results.py [--jservo PATH] > /tmp/tables.md

The paper's idealised robot: drives that follow any rate at once (`--ideal-drives`) and a perfect
sensor at the loop rate. Every cell is the median over SEEDS runs that differ only in the seed of
a 0.1 µm measurement noise (single runs of the hard cases are sensitive to round-off); the spread
(min..max) is shown where it matters. Python standard library only.
"""
import argparse
import statistics

from simrun import sim

SEEDS = range(1, 6)
ESTIMATORS = ["stkf", "stkf-paper", "kf", "broyden", "model"]
SCENARIOS = [
    ("regulation", []),
    ("tracking", ["--scenario", "tracking", "--feedforward", "off"]),
    ("tracking + ff", ["--scenario", "tracking", "--feedforward"]),
]
CASES = [
    ("nominal", []),
    ("sensor yaw 45°", ["--sensor-yaw-deg", "45"]),
    ("sensor yaw 100°", ["--sensor-yaw-deg", "100"]),
    ("wrong model", ["--plant-model", "youbot", "--nominal-model", "youbot-paper"]),
]
RATES = [1000, 100]



def cell(runs, key):
    vals = [r[key] for r in runs if r[key] is not None]
    return statistics.median(vals) if vals else None


def fmt(v, digits=3):
    if v is None:
        return "—"
    if v == 0:
        return "0"
    return f"{v:.{digits}g}" if 1e-3 <= abs(v) < 1e4 else f"{v:.1e}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jservo", default="target/release/jservo")
    a = ap.parse_args()
    for case, case_args in CASES:
        print(f"\n### {case}\n")
        print("| scenario | rate | estimator | final error [m] | RMS err after 1 s [m] (min..max) "
              "| max ‖J−Ĵ‖_F | RMS ‖J−Ĵ‖_F | max tr P | diverged |")
        print("|---|---|---|---|---|---|---|---|---|")
        for scen, scen_args in SCENARIOS:
            for rate in RATES:
                for est in ESTIMATORS:
                    runs = [
                        sim(a.jservo, scen_args + case_args + [
                            "--estimator", est, "--rate", str(rate), "--ideal-drives",
                            "--noise-m", "1e-7", "--seed", str(s)])
                        for s in SEEDS
                    ]
                    rms = [r["rms_error_after_1s_m"] for r in runs]
                    div = sum(r["diverged"] for r in runs)
                    print(f"| {scen} | {rate} | {est} | {fmt(cell(runs, 'error_m'))} "
                          f"| {fmt(statistics.median(rms))} ({fmt(min(rms))}..{fmt(max(rms))}) "
                          f"| {fmt(cell(runs, 'jacobian_error_fro_max'))} "
                          f"| {fmt(cell(runs, 'jacobian_error_fro_rms'))} "
                          f"| {fmt(cell(runs, 'trace_p_max'))} | {div}/{len(runs)} |", flush=True)


if __name__ == "__main__":
    main()
