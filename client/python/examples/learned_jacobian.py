"""Load a recording and plot the learned Jacobian against the true one, entry by entry.

    python learned_jacobian.py FILE.mcap [--out jacobian.png]
    python learned_jacobian.py --simulate [--out jacobian.png]   # records a run first

A live recording has no true Jacobian (only the simulator knows it): then Ĵ alone is drawn.
"""

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jservo  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?")
    ap.add_argument("--simulate", action="store_true",
                    help="record a run first: the paper's tracking through a camera turned 60°")
    ap.add_argument("--out", default="jacobian.png")
    args = ap.parse_args()
    if args.simulate:
        path = Path(tempfile.mkdtemp()) / "run.mcap"
        # The nominal model's Jacobian is the camera's turned by 60°: the path's motion
        # teaches the filter the true one.
        jservo.sim(scenario="tracking", sensor_rate=30, sensor_latency_ms=30, noise_m=5e-4,
                   sensor_yaw_deg=60, record=str(path))
    elif args.file:
        path = Path(args.file)
    else:
        ap.error("give a recording, or --simulate")
    rec = jservo.read(path)
    est = rec["channels"]["/jservo/estimate"]
    t = est["t"] if "t" in est else np.arange(len(est["log_time_ns"])) * 1e-3
    j_hat = est["j_hat"]
    j_true = est.get("j_true")
    has_truth = isinstance(j_true, np.ndarray) and np.isfinite(j_true).all()
    rows, n = j_hat.shape[1:]
    joints = rec["config"].get("joints") or [f"q{i}" for i in range(n)]
    fig, axes = plt.subplots(rows, 1, figsize=(10, 7), sharex=True)
    colours = plt.cm.tab10(np.linspace(0, 1, 10))[:n]
    for r, ax in enumerate(axes):
        for i in range(n):
            ax.plot(t, j_hat[:, r, i], color=colours[i], label=f"Ĵ {joints[i]}" if r == 0 else None)
            if has_truth:
                ax.plot(t, j_true[:, r, i], color=colours[i], linestyle=":", linewidth=1)
        ax.set_ylabel(f"row {'xyz'[r]} (m per unit)")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time since the loop started (s)")
    title = "learned (solid) against true (dotted) Jacobian" if has_truth else "learned Jacobian"
    axes[0].set_title(f"{title}: {rec['config']['source']}, {est['estimator'][-1]}")
    fig.legend(loc="center right", fontsize=8)
    fig.tight_layout(rect=(0, 0, 0.85, 1))
    fig.savefig(args.out, dpi=110)
    if has_truth:
        err = np.linalg.norm(j_hat - j_true, axis=(1, 2))
        print(f"‖Ĵ − J‖_F: start {err[0]:.3f}, end {err[-1]:.3f}, max {err.max():.3f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
