"""Compare stkf, kf and broyden over seeds of the camera case: the median tip error against
time, with the spread between the best and worst seed, into a PNG.

    python compare_estimators.py [--seeds 10] [--duration 15] [--out compare.png]
"""

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jservo  # noqa: E402

# A 30 Hz camera, 30 ms late, 0.5 mm noise, drives that lag (the simulator's defaults).
CAMERA = dict(sensor_rate=30, sensor_latency_ms=30, noise_m=5e-4)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--duration", type=float, default=15.0)
    ap.add_argument("--out", default="compare.png")
    args = ap.parse_args()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    styles = [("stkf", "tab:blue", "-"), ("kf", "tab:orange", "--"), ("broyden", "tab:green", "-")]
    for kind, colour, line in styles:
        runs = [
            jservo.sim(estimator=kind, seed=seed, duration=args.duration, **CAMERA)
            for seed in range(args.seeds)
        ]
        t = runs[0]["series"]["t"]
        keep = t >= 0
        err = np.array([np.linalg.norm(r["series"]["error"][keep], axis=1) for r in runs])
        final = np.median([r["summary"]["error_m"] for r in runs])
        ax.semilogy(t[keep], np.median(err, axis=0) * 1e3, color=colour, linestyle=line,
                    label=f"{kind} (median final {final * 1e3:.2f} mm)")
        ax.fill_between(t[keep], err.min(axis=0) * 1e3, err.max(axis=0) * 1e3,
                        color=colour, alpha=0.15, linewidth=0)
        print(f"{kind:8s} final error median {final * 1e3:.3f} mm over {args.seeds} seeds")
    ax.set_xlabel("time since the goal was set (s)")
    ax.set_ylabel("tip error (mm)")
    ax.set_title("Regulation through a 30 Hz, 30 ms, 0.5 mm camera: median and range over seeds")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
