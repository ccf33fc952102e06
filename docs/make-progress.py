#!/usr/bin/env python3
"""Measures the goal-progress check (`daemon/core/src/progress.rs`) against the truth of
`jservo sim`: for regulation runs over the failure envelope, the shipped arms and the sensor
cases that used to end far away in silence, how often the loop's verdict at the end (reached,
still moving, stalled, diverging) agrees with where the true tip ended.

Usage:  cargo build --release && python3 docs/make-progress.py [--jservo PATH] [--jobs N]

A run *truly arrived* when its true final error is within the check's own band, max(1 mm,
3 x the sensor's noise): `goto --wait`'s default tolerance, widened where the frames cannot
tell better. A false alarm is a run that truly arrived but was
judged stalled or diverging at the end; a transient alarm one that truly arrived and raised a
`goal-not-reached` fault on the way; a miss a run that did not arrive and was judged reached.
About 1,800 runs; a few minutes on 2 cores. Python standard library only.
"""
import argparse
import collections
from concurrent.futures import ThreadPoolExecutor

from simrun import sim

SEEDS = range(1, 6)
ESTIMATORS = ["stkf", "kf", "stkf-paper", "broyden", "model"]
NOISES_MM = [0, 0.1, 0.5, 1, 2]
LATENCIES = [[], ["--delay-steps", "1"], ["--sensor-latency-ms", "10"],
             ["--sensor-latency-ms", "30"]]
RATES_HZ = [1000, 250, 60]
ROBOTS = [
    ["--robot-model", "plant/robots/ur5e.urdf", "--tip-link", "tool0"],
    ["--robot-model", "plant/robots/panda.urdf", "--tip-link", "panda_link8"],
    ["--robot-model", "plant/robots/youbot.urdf", "--tip-link", "tip_link"],
    ["--robot-model", "plant/robots/planar3r.urdf", "--tip-link", "tool", "--start",
     "0.3,0.6,0.6"],
]
CAMERA = ["--sensor-rate", "30", "--sensor-latency-ms", "30", "--noise-m", "5e-4"]
HARD = [
    ["--sensor-yaw-deg", "100"],
    ["--sensor-yaw-deg", "120"] + CAMERA,
    ["--outlier-prob", "0.05", "--dropout-prob", "0.1", "--sensor-jitter-ms", "2",
     "--encoder-noise-rad", "1e-4"],
    ["--encoder-noise-rad", "1e-4"],
]


def noise_of(args):
    return float(args[args.index("--noise-m") + 1]) if "--noise-m" in args else 0.0


def cases():
    """(group, args) of every run."""
    for est in ESTIMATORS:
        for n in NOISES_MM:
            for lat in LATENCIES:
                for rate in RATES_HZ:
                    yield "envelope (youBot)", lat + ["--estimator", est, "--sensor-rate",
                                                      str(rate), "--noise-m", str(n * 1e-3)]
    for robot in ROBOTS:
        for est in ESTIMATORS:
            for sensor in [[], CAMERA, ["--sensor-yaw-deg", "90"]]:
                yield "arms", robot + sensor + ["--estimator", est]
    for est in ESTIMATORS:
        for hard in HARD:
            yield "hard sensors (youBot)", hard + ["--estimator", est]


def verdict(run):
    p = run["progress"]
    return {"reached": "reached", "moving": "moving", "stalled": "not reaching",
            "diverging": "not reaching"}.get(p, p)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jservo", default="target/release/jservo")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    pool = ThreadPoolExecutor(max_workers=a.jobs)
    jobs = []
    for group, args in cases():
        for seed in SEEDS:
            run_args = args + ["--seed", str(seed)]
            jobs.append((group, run_args, pool.submit(sim, a.jservo, run_args)))
    table = collections.defaultdict(collections.Counter)
    transient, false_alarms, misses, on_the_way = collections.Counter(), [], [], []
    for group, args, f in jobs:
        run = f.result()
        band = max(1e-3, 3 * noise_of(args))
        arrived = not run["diverged"] and run["error_m"] <= band
        v = verdict(run)
        table[(group, arrived)][v] += 1
        if arrived and v == "not reaching":
            false_alarms.append((args, run["error_m"], run["progress_cause"]))
        if arrived and any(x["kind"] == "goal-not-reached" for x in run["faults"]):
            transient[group] += 1
            on_the_way.append((args, run["error_m"]))
        if not arrived and v == "reached":
            misses.append((args, run["error_m"]))
    print("| runs | truly | judged reached | still moving | not reaching | alarms on the way |")
    print("|---|---|---|---|---|---|")
    for (group, arrived), c in sorted(table.items(), key=lambda kv: (kv[0][0], not kv[0][1])):
        print(f"| {group} | {'arrived' if arrived else '**did not arrive**'} | "
              f"{c['reached']} | {c['moving']} | {c['not reaching']} | "
              f"{transient[group] if arrived else '-'} |")
    print(f"\nFalse alarms (arrived, judged not reaching): {len(false_alarms)}")
    for args, e, cause in false_alarms[:20]:
        print(f"- `{' '.join(args)}`: true error {e:.2e} m, cause {cause}")
    print(f"\nAlarms on the way (arrived, a `goal-not-reached` fault before): {len(on_the_way)}")
    for args, e in on_the_way[:20]:
        print(f"- `{' '.join(args)}`: true error at the end {e:.2e} m")
    print(f"\nMisses (did not arrive, judged reached): {len(misses)}")
    for args, e in misses[:20]:
        print(f"- `{' '.join(args)}`: true error {e:.2e} m")


if __name__ == "__main__":
    main()
