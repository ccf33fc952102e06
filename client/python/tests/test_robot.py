"""jservo.Robot: forward kinematics, Jacobians and limits from the Rust models."""

import numpy as np
import pytest

import jservo
from conftest import ROOT


def numeric_jacobian(robot, q, h=1e-6):
    cols = []
    for i in range(len(q)):
        dq = np.zeros(len(q))
        dq[i] = h
        cols.append((robot.fk(q + dq)[0] - robot.fk(q - dq)[0]) / (2 * h))
    return np.array(cols).T


@pytest.mark.parametrize("name", ["ur5e", "panda", "fr3", "planar3r", "youbot"])
def test_the_shipped_robots(name):
    robot = jservo.Robot.shipped(name)
    rng = np.random.default_rng(0)
    lo, hi = robot.limits["lower"], robot.limits["upper"]
    finite = np.isfinite(lo) & np.isfinite(hi)
    q = np.where(finite, (np.where(finite, lo, 0) + np.where(finite, hi, 0)) / 2, 0.0) + rng.normal(size=robot.dof) * 0.1
    p, r = robot.fk(q)
    assert p.shape == (3,) and r.shape == (3, 3)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    j = robot.jacobian(q)
    assert j.shape == (3, robot.dof)
    assert np.allclose(j, numeric_jacobian(robot, q), atol=1e-6)
    assert robot.jacobian(q, task="pose").shape == (6, robot.dof)
    assert len(robot.joints) == robot.dof == len(robot.units)


def test_a_urdf_file_is_the_shipped_robot():
    a = jservo.Robot.from_urdf(ROOT / "plant/robots/panda.urdf", tip="panda_link8")
    b = jservo.Robot.shipped("panda")
    q = np.linspace(-0.5, 0.5, 7)
    assert np.array_equal(a.fk(q)[0], b.fk(q)[0])
    assert a.joints == b.joints


def test_the_youbot_models():
    paper = jservo.Robot.youbot()
    assert paper.dof == 8
    p, r = paper.fk(np.zeros(8))
    assert np.allclose(p, [0.143, 0, 0.648], atol=1e-3)
    assert r is None
    with pytest.raises(ValueError, match="no orientations"):
        paper.jacobian(np.zeros(8), task="pose")
    # The URDF chain and the closed form agree.
    urdf = jservo.Robot.shipped("youbot")
    q = np.linspace(-0.3, 0.3, 8)
    assert np.allclose(jservo.Robot.youbot("youbot").jacobian(q), urdf.jacobian(q), atol=1e-9)


def test_refusals():
    robot = jservo.Robot.shipped("ur5e")
    with pytest.raises(ValueError, match=r"q must have shape \(6,\), got \(5,\)"):
        robot.fk(np.zeros(5))
    with pytest.raises(ValueError, match="task must be"):
        robot.jacobian(np.zeros(6), task="orientation")
    with pytest.raises(ValueError, match="no shipped robot `kuka`; shipped: ur5e"):
        jservo.Robot.shipped("kuka")
    with pytest.raises(ValueError, match="nope"):
        jservo.Robot.shipped("ur5e", tip="nope")
    with pytest.raises(ValueError, match="missing.urdf"):
        jservo.Robot.from_urdf("/nonexistent/missing.urdf", tip="tool0")
