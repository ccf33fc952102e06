#!/usr/bin/env python3
"""Measures the Python package against the Rust code it binds, in one run:

1. `Estimator.update` (3×8 stkf, the displacement form) per call, against the core's
   `Estimator::update` alone on the same samples, timed in Rust (`time_core_update`);
   and `update_many` per step, on the same data.
2. `jservo.sim(...)` (15 s regulation at 1 kHz, its arrays included) against the process
   `jservo sim --json` with the same flags, as a whole.

Usage:  cargo build --release --workspace && client/python/venv.sh --release
        target/peers/python-release/bin/python docs/make-python.py [--runs 7]

Each figure is the median of the runs, which interleave (a host stall hits both sides alike).
The goals (issue: jservo from Python): a Python update costs at most 1.5 µs more than the
Rust step; `update_many` at most 1.2× the Rust cost per step; `jservo.sim` at most 1.2× the
CLI's time.
"""
import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

import jservo

HERE = os.path.dirname(os.path.abspath(__file__))
JSERVO = os.path.join(HERE, "..", "target", "release", "jservo")
STEPS = 20_000


def samples(rng, joints=8):
    j = rng.normal(size=(3, joints)) * 0.3
    dq = rng.normal(size=(STEPS, joints)) * 1e-3
    dx = dq @ j.T + rng.normal(size=(STEPS, 3)) * 1e-5
    dt = np.full(STEPS, 1e-3)
    # The aligned form of the same samples: the sums, after the start sample at 0.
    q = np.vstack([np.zeros(joints), np.cumsum(dq, axis=0)])
    x = np.vstack([np.zeros(3), np.cumsum(dx, axis=0)])
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return dq, dx, dt, x, q, t


def one_estimator_run(rng):
    dq, dx, dt, x, q, t = samples(rng)
    rust = jservo.Estimator("stkf", joints=8)._e.time_core_update(x, q, t)
    est = jservo.Estimator("stkf", joints=8)
    update = est.update
    start = time.perf_counter_ns()
    for k in range(STEPS):
        update(dq[k], dx[k], 1e-3)
    per_call = (time.perf_counter_ns() - start) / STEPS
    many = jservo.Estimator("stkf", joints=8)
    start = time.perf_counter_ns()
    many.update_many(dq, dx, dt)
    per_step_many = (time.perf_counter_ns() - start) / STEPS
    return rust, per_call, per_step_many


SIM_FLAGS = dict(scenario="regulation", duration=15, seed=1)


def cli_sim_s():
    args = [JSERVO, "sim", "--json"] + [f"--{k.replace('_', '-')}={v}" for k, v in SIM_FLAGS.items()]
    start = time.perf_counter()
    out = subprocess.run(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    took = time.perf_counter() - start
    if out.returncode != 0:
        sys.exit(f"{' '.join(args)} exited {out.returncode}: {out.stderr.decode()}")
    return took


def python_sim_s():
    start = time.perf_counter()
    result = jservo.sim(**SIM_FLAGS)
    took = time.perf_counter() - start
    assert result["series"]["j_hat"].shape[0] == result["summary"]["steps"]
    return took


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=7)
    a = ap.parse_args()
    if not os.access(JSERVO, os.X_OK):
        sys.exit(f"{JSERVO} is missing: cargo build --release --workspace")
    rng = np.random.default_rng(0)
    est = [one_estimator_run(rng) for _ in range(a.runs)]
    rust = statistics.median(r[0] for r in est)
    call = statistics.median(r[1] for r in est)
    many = statistics.median(r[2] for r in est)
    sims = []
    for _ in range(a.runs):
        sims.append((cli_sim_s(), python_sim_s()))
    cli = statistics.median(s[0] for s in sims)
    py = statistics.median(s[1] for s in sims)
    print(f"stkf 3x8, {STEPS} steps, median of {a.runs} runs")
    print(f"  Rust Estimator::update          {rust:8.0f} ns")
    print(f"  Python Estimator.update         {call:8.0f} ns   (+{(call - rust) / 1e3:.2f} µs; goal ≤ +1.5 µs)")
    print(f"  Python update_many, per step    {many:8.0f} ns   ({many / rust:.2f}× the Rust step; goal ≤ 1.2×)")
    print(f"15 s regulation at 1 kHz, median of {a.runs} runs")
    print(f"  jservo sim --json (process)     {cli * 1e3:8.1f} ms")
    print(f"  jservo.sim (arrays included)    {py * 1e3:8.1f} ms   ({py / cli:.2f}× the CLI; goal ≤ 1.2×)")


if __name__ == "__main__":
    main()
