#!/usr/bin/env python3
"""Measures the real-sensor goals and the failure envelope of docs/results.md with `jservo sim`.

Usage:  cargo build --release && python3 docs/make-envelope.py [--jservo PATH] [--jobs N]
            > /tmp/envelope.md

Every figure is the median over SEEDS runs that differ in the seed of the sensor noise, the
camera's jitter and the other random draws. About 3,500 runs; ~1 minute on 2 cores (a run is
~20 ms). Python standard library only.
"""
import argparse
import json
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

SEEDS = range(1, 6)
ESTIMATORS = ["stkf", "kf", "stkf-paper", "broyden", "model"]
NOISES_MM = [0, 0.1, 0.5, 1, 2]
LATENCIES = [("0", []), ("1 step", ["--delay-steps", "1"]),
             ("10 ms", ["--sensor-latency-ms", "10"]), ("30 ms", ["--sensor-latency-ms", "30"])]
RATES_HZ = [1000, 250, 60]
CAMERA = ["--sensor-rate", "100", "--sensor-latency-ms", "20", "--noise-m", "5e-4",
          "--actuator-tau-ms", "20"]
TRACK = ["--scenario", "tracking", "--feedforward"]
# A regulation run "fails" if it ends further than this from the target, m.
REG_FAIL_M = 2e-3


def sim(jservo, args):
    out = subprocess.run([jservo, "sim", "--json"] + args, capture_output=True, text=True)
    if out.returncode not in (0, 4):
        sys.exit(f"jservo sim {' '.join(args)} failed ({out.returncode}): {out.stderr}")
    return json.loads(out.stdout)


class Runner:
    def __init__(self, jservo, jobs):
        self.jservo = jservo
        self.pool = ThreadPoolExecutor(max_workers=jobs)

    def seeds(self, args):
        """The runs of `args` over SEEDS (submitted now, resolved on use)."""
        return [self.pool.submit(sim, self.jservo, args + ["--seed", str(s)]) for s in SEEDS]


def values(futures, key):
    runs = [f.result() for f in futures]
    return [r[key] if r[key] is not None else float("inf") for r in runs], runs


def med(futures, key):
    v, _ = values(futures, key)
    return statistics.median(v)


def fmt(v):
    if v == float("inf"):
        return "never"
    if v == 0:
        return "0"
    return f"{v:.3g}" if 1e-3 <= abs(v) < 1e4 else f"{v:.1e}"


def goals(r):
    cam = {e: r.seeds(CAMERA + ["--estimator", e]) for e in ["stkf", "model"]}
    yaw = {e: r.seeds(CAMERA + ["--sensor-yaw-deg", "120", "--estimator", e])
           for e in ["stkf", "model"]}
    camt = {e: r.seeds(CAMERA + TRACK + ["--estimator", e]) for e in ["stkf", "kf", "model"]}
    yawt = r.seeds(CAMERA + TRACK + ["--sensor-yaw-deg", "120"])
    late = ["--delay-steps", "1", "--noise-m", "1e-4"]
    late_r = {e: r.seeds(late + ["--estimator", e]) for e in ["stkf", "model"]}
    late_t = {e: r.seeds(late + TRACK + ["--estimator", e]) for e in ["stkf", "model"]}
    ideal_r = r.seeds(["--ideal-drives"])
    ideal_t = {e: r.seeds(["--ideal-drives"] + TRACK + ["--estimator", e])
               for e in ["stkf", "model"]}

    rows = []

    def row(goal, measured, met):
        rows.append(f"| {goal} | {measured} | {'met' if met else '**missed**'} |")

    e = med(cam["stkf"], "error_m")
    row("camera, regulation: `stkf` final error ≤ 1e-4 m", fmt(e), e <= 1e-4)
    t, m = med(cam["stkf"], "time_to_1mm_s"), med(cam["model"], "time_to_1mm_s")
    row("camera, regulation: within 2 mm by 11 s (measured: within 1 mm)",
        f"{fmt(t)} s (`model` {fmt(m)} s)", t <= 11)
    e = med(yaw["stkf"], "error_m")
    _, ym = values(yaw["model"], "error_m")
    row("camera, 120° sensor yaw: `stkf` ≤ 1e-4 m while `model` fails",
        f"{fmt(e)}; `model` diverged {sum(x['diverged'] for x in ym)}/5",
        e <= 1e-4 and all(x["diverged"] for x in ym))
    s, runs_s = values(camt["stkf"], "steady_rms_error_m")
    m = med(camt["model"], "steady_rms_error_m")
    k = med(camt["kf"], "steady_rms_error_m")
    ratio = statistics.median(s) / m
    row("camera, tracking + ff: `stkf` steady RMS ≤ 1.5× `model`",
        f"{fmt(statistics.median(s))} m vs {fmt(m)} m: {ratio:.2f}× (`kf` {fmt(k)} m)",
        ratio <= 1.5)
    spread = max(s) / min(s)
    row("camera, tracking + ff: max/min over the 5 seeds ≤ 1.5",
        f"{spread:.2f} ({fmt(min(s))}..{fmt(max(s))})", spread <= 1.5)
    y = med(yawt, "steady_rms_error_m")
    row("camera + 120° yaw, tracking + ff: ≤ 2× `model` (without the yaw; it fails with it)",
        f"{fmt(y)} m: {y / m:.2f}×", y / m <= 2)
    e = med(late_r["stkf"], "error_m")
    row("1 kHz, 1 step late, 0.1 mm: regulation ≤ 1e-5 m",
        f"{fmt(e)} (`model` {fmt(med(late_r['model'], 'error_m'))})", e <= 1e-5)
    s, m = med(late_t["stkf"], "steady_rms_error_m"), med(late_t["model"], "steady_rms_error_m")
    row("1 kHz, 1 step late, 0.1 mm: tracking steady RMS ≤ 1.15× `model`",
        f"{fmt(s)} vs {fmt(m)}: {s / m:.2f}×", s / m <= 1.15)
    e = med(ideal_r, "error_m")
    row("ideal sensor and drives: regulation ≤ 1e-4 m", fmt(e), e <= 1e-4)
    s = med(ideal_t["stkf"], "rms_error_after_1s_m")
    m = med(ideal_t["model"], "rms_error_after_1s_m")
    row("ideal sensor and drives: tracking + ff RMS after 1 s ≤ 0.03 m",
        f"{fmt(s)} (`model` {fmt(m)})", s <= 0.03)
    unhealthy = sum(x["estimator_health"] != "ok" for x in runs_s)
    print("| goal | measured (median of 5 seeds) | |")
    print("|---|---|---|")
    print("\n".join(rows))
    print(f"\n(Camera-case tracking runs flagged unhealthy at the end: {unhealthy}/5.)")


def envelope(r, title, scen_args, key):
    print(f"\n### {title}\n")
    for rate in RATES_HZ:
        print(f"\n**Sensor at {rate} Hz** (control at 1 kHz)\n")
        print("| estimator | noise [mm] | " + " | ".join(f"latency {l}" for l, _ in LATENCIES) + " |")
        print("|---|---|" + "---|" * len(LATENCIES))
        cells = {}
        for est in ESTIMATORS:
            for n in NOISES_MM:
                for lname, largs in LATENCIES:
                    args = scen_args + largs + ["--estimator", est, "--sensor-rate", str(rate),
                                                "--noise-m", str(n * 1e-3)]
                    cells[(est, n, lname)] = r.seeds(args)
        for est in ESTIMATORS:
            for n in NOISES_MM:
                out = []
                for lname, _ in LATENCIES:
                    v, runs = values(cells[(est, n, lname)], key)
                    m = statistics.median(v)
                    bad = sum(x["estimator_health"] != "ok" for x in runs)
                    div = sum(x["diverged"] for x in runs)
                    text = fmt(m)
                    if key == "error_m" and m > REG_FAIL_M:
                        text = f"**{text}**"
                    if key != "error_m":
                        floor = statistics.median(values(cells[("model", n, lname)], key)[0])
                        if floor > 0 and m > 2 * floor:
                            text = f"**{text}**"
                    if div:
                        text += f" ({div} div.)"
                    if bad:
                        text += f" ({bad} unh.)"
                    out.append(text)
                print(f"| {est} | {n} | " + " | ".join(out) + " |", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jservo", default="target/release/jservo")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    r = Runner(a.jservo, a.jobs)
    print("## Goals of the real-sensor work (offline)\n")
    goals(r)
    print("\n## Failure envelope\n")
    print(f"Bold: a failure (regulation: final error above {REG_FAIL_M} m; tracking: steady RMS "
          "above twice the exact model's in the same cell). *div.*: runs stopped as diverged; "
          "*unh.*: runs whose estimator was unhealthy at the end.")
    envelope(r, "Regulation to the paper's target: final error [m]", [], "error_m")
    envelope(r, "Tracking the paper's path with feed-forward: steady-state RMS error [m]", TRACK,
             "steady_rms_error_m")


if __name__ == "__main__":
    main()
