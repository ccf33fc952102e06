"""jservo.sim: `jservo sim`'s run, with the same summary and the steps as arrays."""

import json

import numpy as np
import pytest

import jservo
from conftest import ROOT, run_jservo


def test_the_same_run_as_the_cli():
    flags = dict(estimator="kf", seed=7, duration=3, sensor_rate=100, noise_m=5e-4)
    result = jservo.sim(**flags)
    cli = run_jservo(
        "sim", "--json", "--estimator=kf", "--seed=7", "--duration=3",
        "--sensor-rate=100", "--noise-m=0.0005",
    )
    assert result["summary"] == json.loads(cli.stdout)


def test_the_arrays(tmp_path):
    csv = tmp_path / "run.csv"
    result = jservo.sim(duration=2, out=str(csv))
    s, summary = result["series"], result["summary"]
    k = len(s["t"])
    assert k == summary["steps"] and k > 2000
    assert s["q"].shape == (k, 8) and s["omega"].shape == (k, 8)
    assert s["j_hat"].shape == (k, 3, 8) and s["j_true"].shape == (k, 3, 8)
    for name in ["tip", "true_tip", "target", "error", "innovation"]:
        assert s[name].shape == (k, 3), name
    # The excitation runs at negative task times, then the regulation from 0 to 2 s.
    assert s["t"][0] < 0 and abs(s["t"][-1] - 2.0) < 2e-3
    assert np.allclose(s["error"], s["target"] - s["true_tip"])
    # The CSV of the same run (`out=`, as `jservo sim --out`) holds the same numbers.
    table = np.genfromtxt(csv, delimiter=",", names=True)
    assert np.array_equal(table["t_s"], s["t"])
    assert np.array_equal(table["q_arm_1_rad"], s["q"][:, 3])
    assert np.array_equal(table["error_z_m"], s["error"][:, 2])


def test_another_robot():
    urdf = str(ROOT / "plant/robots/ur5e.urdf")
    result = jservo.sim(robot_model=urdf, tip_link="tool0", duration=2, estimator="broyden")
    assert result["summary"]["plant_model"] == "ur5e"
    assert result["series"]["j_hat"].shape[1:] == (3, 6)


def test_a_flag_of_every_kind():
    result = jservo.sim(target=(1.0, 0.7, 0.3), feedforward="off", ideal_drives=True, duration=1)
    assert result["summary"]["ideal_drives"] is True
    assert result["summary"]["feedforward"] is False


def test_refusals():
    with pytest.raises(TypeError, match="did you mean 'estimator'"):
        jservo.sim(estimater="kf")
    with pytest.raises(ValueError, match="--duration"):
        jservo.sim(duration=-1)
    with pytest.raises(ValueError, match="unknown|invalid value"):
        jservo.sim(estimator="kalman")
    with pytest.raises(ValueError, match="tip-link|tip_link"):
        jservo.sim(robot_model=str(ROOT / "plant/robots/ur5e.urdf"))
