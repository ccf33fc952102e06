#!/usr/bin/env python3
"""Regulation of the tip position on every robot shipped in plant/robots/, from its URDF
(`jservo sim --robot-model`): estimator x robot x sensor, final error and steady RMS.

Usage:  cargo build --release && python3 docs/make-robots.py [--jservo PATH]

Each run: 15 s at 1 kHz from the robot's start to a target 5 cm away (the default: +x, +y, -z
less what the arm cannot do from the start), the default drives (URDF speed limits; a URDF has
no acceleration limits). Sensors: ideal; a camera at 30 Hz, 30 ms late, 0.5 mm noise; a sensor
frame turned 90 degrees about z (which the nominal model does not know). The planar arm starts
bent (`--start 0.3,0.6,0.6`): its middle-of-the-limits start is stretched out. Python standard
library only.
"""
import argparse

from simrun import sim

ROBOTS = [
    ("UR5e (6)", "plant/robots/ur5e.urdf", "tool0", []),
    ("Panda (7)", "plant/robots/panda.urdf", "panda_link8", []),
    ("youBot (8)", "plant/robots/youbot.urdf", "tip_link", []),
    ("planar 3R (3)", "plant/robots/planar3r.urdf", "tool", ["--start", "0.3,0.6,0.6"]),
]
ESTIMATORS = ["stkf", "kf", "broyden", "model"]
SENSORS = [
    ("ideal", []),
    ("camera", ["--sensor-rate", "30", "--sensor-latency-ms", "30", "--noise-m", "5e-4"]),
    ("turned 90°", ["--sensor-yaw-deg", "90"]),
]



def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--jservo", default="target/release/jservo")
    a = ap.parse_args()
    print("Final error [m] (steady RMS from 3 s in brackets); bold: above 1 mm.\n")
    print("| robot | estimator | " + " | ".join(name for name, _ in SENSORS) + " |")
    print("|---|---|" + "---|" * len(SENSORS))
    for label, urdf, tip, extra in ROBOTS:
        for est in ESTIMATORS:
            cells = []
            for _, sensor in SENSORS:
                d = sim(a.jservo, ["--robot-model", urdf, "--tip-link", tip, "--estimator", est]
                        + extra + sensor)
                e = d["error_m"]
                cell = f"{e:.1e} ({d['steady_rms_error_m']:.1e})"
                cells.append(f"**{cell}**" if e > 1e-3 else cell)
            print(f"| {label} | {est} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
