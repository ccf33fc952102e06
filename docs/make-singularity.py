#!/usr/bin/env python3
"""Measures what the singularity guard (`--singularity-band`) costs on the paper's scenarios:
the steady-state tip error with the guard on (the default band) and off, the steps it slowed or
halted, and how close the arm itself came to a singularity.

Usage:  cargo build --release && python3 docs/make-singularity.py [--jservo PATH]

Per scenario (regulation, tracking) and estimator: one run with the ideal sensor, and the mean
over six seeds with 10 µm of sensor noise (the tracking error of a learning estimator changes by
tens of per cent with any perturbation of its path, so one run says little; the mean does).
Figures: steady RMS error [m] on / off, the guard's slowed + halted steps (on), and the
smallest σ_min of the true Jacobian over the run (`min_sigma_true`) against the band's 0.04.
Python standard library only.
"""
import argparse
import statistics

from simrun import sim

ESTIMATORS = ["stkf", "kf", "model", "stkf-paper", "broyden"]
SEEDS = range(1, 7)



def case(jservo, args):
    """(steady RMS on, steady RMS off, guard steps, smallest true σ_min) of one setting."""
    on = sim(jservo, args)
    off = sim(jservo, args + ["--singularity-band", "off"])
    steps = on["singularity_slowed_steps"] + on["singularity_halted_steps"]
    return on["steady_rms_error_m"], off["steady_rms_error_m"], steps, on["min_sigma_true"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--jservo", default="target/release/jservo")
    a = ap.parse_args()
    print("| scenario | estimator | sensor | steady RMS on | steady RMS off | on / off "
          "| guard steps | arm's smallest σ_min |")
    print("|---|---|---|---|---|---|---|---|")
    for scenario in ["regulation", "tracking"]:
        for est in ESTIMATORS:
            base = ["--scenario", scenario, "--estimator", est]
            on, off, steps, sigma = case(a.jservo, base)
            print(f"| {scenario} | {est} | ideal | {on:.4f} | {off:.4f} | {on / off:.3f} "
                  f"| {steps} | {sigma:.3f} |")
            runs = [case(a.jservo, base + ["--noise-m", "1e-5", "--seed", str(s)])
                    for s in SEEDS]
            on = statistics.mean(r[0] for r in runs)
            off = statistics.mean(r[1] for r in runs)
            steps = sum(r[2] for r in runs)
            sigma = min(r[3] for r in runs)
            print(f"| {scenario} | {est} | 10 µm, mean of {len(SEEDS)} seeds | {on:.4f} "
                  f"| {off:.4f} | {on / off:.3f} | {steps} | {sigma:.3f} |")


if __name__ == "__main__":
    main()
