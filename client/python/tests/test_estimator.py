"""jservo.Estimator: the core's estimators from numpy, bit for bit."""

import json
import os

import numpy as np
import pytest

import jservo


def test_the_rust_cores_results_bit_for_bit():
    """The reference file is written by tests/tests/python.rs from jservo_core directly: the
    same aligned samples through the same estimator give the same bits here."""
    path = os.environ.get("JSERVO_REFERENCE")
    if not path:
        pytest.fail("JSERVO_REFERENCE is not set (tests/tests/python.rs writes it)")
    with open(path) as f:
        ref = json.load(f)
    x = np.array(ref["x"])
    q = np.array(ref["q"])
    t = np.array(ref["t"])
    assert len(ref["estimators"]) == 4
    for case in ref["estimators"]:
        est = jservo.Estimator(case["kind"], joints=ref["joints"], rows=3, j0=np.array(ref["j0"]))
        outcomes = [est.update_aligned(x[k], q[k], t[k]) for k in range(len(t))]
        got = est.jacobian.reshape(-1).view(np.uint64)
        want = np.array([int(h, 16) for h in case["jacobian_bits"]], dtype=np.uint64)
        assert np.array_equal(got, want), case["kind"]
        assert outcomes.count("updated") == case["updates"], case["kind"]
        assert est.diagnostics["updates"] == case["updates"]


def test_the_displacement_form_learns_a_linear_map():
    rng = np.random.default_rng(1)
    j_true = rng.normal(size=(3, 7)) * 0.3
    for kind in ["stkf", "kf", "stkf-paper", "broyden"]:
        est = jservo.Estimator(kind, joints=7, rows=3, sensor_noise_m=1e-6)
        for _ in range(3000):
            dq = rng.normal(size=7) * 1e-3
            est.update(dq, j_true @ dq, 0.001)
        err = np.linalg.norm(est.jacobian - j_true) / np.linalg.norm(j_true)
        assert err < 0.05, (kind, err)
        assert est.health == "ok"


def test_update_many_is_the_same_as_one_by_one():
    rng = np.random.default_rng(2)
    j_true = rng.normal(size=(3, 5))
    dq = rng.normal(size=(500, 5)) * 1e-3
    dx = dq @ j_true.T
    dt = np.full(500, 0.001)
    a = jservo.Estimator("stkf", joints=5)
    b = jservo.Estimator("stkf", joints=5)
    updated = b.update_many(dq, dx, dt)
    outcomes = [a.update(dq[k], dx[k], dt[k]) for k in range(500)]
    assert updated == outcomes.count("updated") > 400
    assert np.array_equal(a.jacobian, b.jacobian)


def test_covariance_and_position():
    est = jservo.Estimator("stkf", joints=4, rows=3)
    assert est.covariance.shape == (12, 12)
    # Rows of the anchored filter's Ĵ share one covariance and are uncorrelated.
    c = est.covariance
    assert np.array_equal(c[:4, :4], c[4:8, 4:8])
    assert not c[:4, 4:8].any()
    assert est.position is None
    est.update(np.full(4, 1e-3), np.array([1e-3, 0, 0]), 0.001)
    assert est.position.shape == (3,)
    assert jservo.Estimator("broyden", joints=4).covariance is None
    paper = jservo.Estimator("stkf-paper", joints=4, rows=3)
    assert paper.covariance.shape == (12, 12)


def test_the_model_estimator_is_the_robots_jacobian():
    robot = jservo.Robot.shipped("ur5e")
    q = np.array([0.1, -1.2, 1.4, -0.3, 1.2, 0.2])
    est = jservo.Estimator("model", joints=6, rows=6, robot=robot, q0=q)
    est.update_aligned(np.zeros(6), q, 0.0)
    assert np.allclose(est.jacobian[:3], robot.jacobian(q)[:3])
    with pytest.raises(ValueError, match="robot="):
        jservo.Estimator("model", joints=6)


def test_the_pose_task_has_six_rows():
    est = jservo.Estimator("kf", joints=7, rows=6)
    assert est.jacobian.shape == (6, 7)
    assert est.update(np.zeros(7), np.zeros(6), 0.001) in ("skipped", "updated")


def test_refusals_say_what_was_expected():
    est = jservo.Estimator("stkf", joints=7)
    with pytest.raises(ValueError, match=r"dq must have shape \(7,\), got \(6,\)"):
        est.update(np.zeros(6), np.zeros(3), 0.001)
    with pytest.raises(ValueError, match=r"dx must have shape \(3,\)"):
        est.update(np.zeros(7), np.zeros(6), 0.001)
    with pytest.raises(ValueError, match=r"j0 must have shape \(3, 7\)"):
        jservo.Estimator("stkf", joints=7, j0=np.zeros((3, 6)))
    with pytest.raises(ValueError, match="joints must be within 1..=10"):
        jservo.Estimator("stkf", joints=11)
    with pytest.raises(ValueError, match="rows must be 3"):
        jservo.Estimator("stkf", joints=4, rows=4)
    with pytest.raises(ValueError, match="unknown estimator"):
        jservo.Estimator("kalman", joints=4)
    with pytest.raises(TypeError, match="did you mean 'sensor_noise_m'"):
        jservo.Estimator("stkf", joints=4, sensor_noise=1e-3)
    with pytest.raises(ValueError, match="filter-r"):
        jservo.Estimator("stkf-paper", joints=4, filter_r=-1)


def test_non_finite_input_changes_nothing():
    est = jservo.Estimator("stkf", joints=3)
    rng = np.random.default_rng(3)
    for _ in range(200):
        dq = rng.normal(size=3) * 1e-3
        est.update(dq, dq, 0.001)
    before = est.jacobian.copy()
    assert est.update(np.array([np.nan, 0, 0]), np.zeros(3), 0.001) == "skipped"
    assert est.update(np.zeros(3), np.array([np.inf, 0, 0]), 0.001) == "skipped"
    assert np.array_equal(est.jacobian, before)
    assert np.isfinite(est.jacobian).all()
    est.reset()
    assert est.diagnostics["resets"] == 1


def test_live_filter_settings():
    est = jservo.Estimator("stkf", joints=3)
    assert est.set(sensor_noise_m=1e-3, outlier_gate=0) == "sensor-noise-m = 0.001 m; outlier-gate = 0"
    with pytest.raises(ValueError, match="unknown filter setting `gain`"):
        est.set(gain=2)
    with pytest.raises(ValueError, match="not broyden's"):
        jservo.Estimator("broyden", joints=3).set(q_motion=0.1)
