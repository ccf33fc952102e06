#!/usr/bin/env python3
"""Regulation and tracking of the tip's pose (position and orientation, `jservo sim --task
pose`) on the shipped arms that can turn their tip in every direction: estimator x robot x
sensor, the final position and orientation errors of the regulation, and the steady RMS of both
while tracking a 5 cm circle in 10 s (`--scenario tracking`) with the orientation swinging
+-0.3 rad about the sensor's z axis once per loop (`--swing-rad 0.3`), feed-forward on, Kp 1.75.

Usage:  cargo build --release && python3 docs/make-pose.py [--jservo PATH]

Each run: 15 s at 1 kHz after 1 s of excitation, from a bent start (the middle of the limits
is singular for the pose on the UR5e and the youBot) to the default pose (5 cm
along +x, +y and -z less what the arm cannot do, turned 0.3 rad about the sensor's x axis), the
default drives and weight (0.1 m/rad). Sensors: ideal; a camera at 30 Hz, 30 ms late, with
0.5 mm and 5 mrad of noise, its noise learnt online (the default) or given to the filter
(`--sensor-noise-m 5e-4`); a sensor frame turned 90 degrees about z (which the nominal model
does not know). The planar 3R arm is left out: three joints cannot reach a 6-D pose. Last, the
paper's path (`--path paper`) on the youBot, still or swinging, through an ideal sensor, a 10 um
/ 0.1 mrad one (sigma given) and a turned one. Python standard library only.
"""
import argparse

from simrun import sim

ROBOTS = [
    ("UR5e (6)", "plant/robots/ur5e.urdf", "tool0", "0,-1.2,1.4,-1.8,-1.57,0.3"),
    ("Panda (7)", "plant/robots/panda.urdf", "panda_link8", "0,-0.3,0,-2,0,1.9,0.8"),
    ("youBot (8)", "plant/robots/youbot.urdf", "tip_link", "0,0,0,0.5,0.8,-1.6,0.2,0.5"),
]
ESTIMATORS = ["stkf", "kf", "stkf-paper", "broyden", "model"]
SENSORS = [
    ("ideal", []),
    ("camera", ["--sensor-rate", "30", "--sensor-latency-ms", "30", "--noise-m", "5e-4",
                "--noise-rad", "5e-3"]),
    ("camera, σ given", ["--sensor-rate", "30", "--sensor-latency-ms", "30", "--noise-m", "5e-4",
                         "--noise-rad", "5e-3", "--sensor-noise-m", "5e-4"]),
    ("turned 90°", ["--sensor-yaw-deg", "90"]),
]
# The paper's path: the tip moves 0.6 m/s, so a sensor's noise matters at 10 um already.
PATH_SENSORS = [
    ("ideal", []),
    ("0.01 mm, σ given", ["--noise-m", "1e-5", "--noise-rad", "1e-4", "--sensor-noise-m", "1e-5"]),
    ("turned 90°", ["--sensor-yaw-deg", "90"]),
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--jservo", default="target/release/jservo")
    a = ap.parse_args()
    print("Regulation: final position error [m] / orientation error [rad]; bold: above 1 mm or "
          "10 mrad.\n")
    table(a.jservo, [], "error_m", "orientation_error_rad")
    print("\nTracking: steady RMS position error [m] / orientation error [rad] from 3 s; bold: "
          "above 1 mm or 10 mrad.\n")
    table(a.jservo, ["--scenario", "tracking", "--swing-rad", "0.3"],
          "steady_rms_error_m", "steady_rms_orientation_rad")
    print("\nThe paper's path on the youBot: steady RMS position error [m] / orientation error "
          "[rad] from 3 s; bold: above 1 cm or 0.1 rad.\n")
    paper_path(a.jservo)


def paper_path(jservo):
    """The paper's eq. 26 path (two loops of 0.5 m in 10 s, 0-0.25 m high) in the pose task on
    the youBot, from a start on the path with the gripper pitched 47 degrees down, the
    orientation still or swinging +-0.3 rad about the vertical."""
    start = "--start=-0.5093,0.5,0,0,0.5903,1.1179,0.6918,0"
    sensors = PATH_SENSORS
    print("| orientation | estimator | " + " | ".join(name for name, _ in sensors) + " |")
    print("|---|---|" + "---|" * len(sensors))
    for label, swing in [("still", []), ("swinging ±0.3 rad", ["--swing-rad", "0.3"])]:
        for est in ESTIMATORS:
            cells = []
            for _, sensor in sensors:
                d = sim(jservo, ["--robot-model", "plant/robots/youbot.urdf", "--tip-link",
                                 "tip_link", "--task", "pose", "--scenario", "tracking",
                                 "--path", "paper", "--estimator", est, start] + swing + sensor)
                e, o = d["steady_rms_error_m"], d["steady_rms_orientation_rad"]
                cell = f"{e:.1e} / {o:.1e}"
                cells.append(f"**{cell}**" if e > 1e-2 or o > 1e-1 else cell)
            print(f"| {label} | {est} | " + " | ".join(cells) + " |")


def table(jservo, scenario, position_key, turn_key):
    print("| robot | estimator | " + " | ".join(name for name, _ in SENSORS) + " |")
    print("|---|---|" + "---|" * len(SENSORS))
    for label, urdf, tip, start in ROBOTS:
        for est in ESTIMATORS:
            cells = []
            for _, sensor in SENSORS:
                d = sim(jservo, ["--robot-model", urdf, "--tip-link", tip, "--task", "pose",
                                 "--estimator", est, "--start", start] + scenario + sensor)
                e, o = d[position_key], d[turn_key]
                cell = f"{e:.1e} / {o:.1e}"
                cells.append(f"**{cell}**" if e > 1e-3 or o > 1e-2 else cell)
            print(f"| {label} | {est} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
