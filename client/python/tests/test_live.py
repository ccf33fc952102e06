"""jservo.connect: the real daemon and plant, started with `jservo up`."""

import os

import pytest

import jservo
from conftest import run_jservo


def rss_kib():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def test_no_daemon_is_a_connection_error():
    client = jservo.connect("py-nobody-here")
    with pytest.raises(ConnectionError, match="no jservod is running"):
        client.status()
    with pytest.raises(ConnectionError):
        client.goto([1.0, 0.75, 0.25])


def test_a_session(live):
    live.up()
    client = jservo.connect(live.name)
    st = client.status()
    assert st["state"] == "running"
    # The same fields as `jservo status --json`.
    assert set(st) == set(live.status_json())
    arrived = client.goto([1.0, 0.75, 0.25], tolerance=2e-3, timeout=60)
    assert arrived.startswith("arrived: error")
    assert client.status()["error_m"] <= 2e-3
    # Refusals carry the daemon's reason.
    with pytest.raises(jservo.Rejected, match="reach|workspace|outside"):
        client.goto([9.0, 9.0, 9.0])
    with pytest.raises(jservo.Rejected):
        client.gains(-1)
    # A bad wait is refused before the goal is sent.
    with pytest.raises(ValueError, match="tolerance must be a positive number"):
        client.goto([1.0, 0.7, 0.3], tolerance=-1)
    assert client.status()["target"] == [1.0, 0.75, 0.25]
    assert "gains" in client.gains(2.0).lower() or client.status()["kp"] == [2.0, 2.0, 2.0]
    assert client.estimator("kf", outlier_gate=16)
    assert client.status()["estimator"] == "kf"
    client.track("circle", center=(0.9, 0.7, 0.3), radius=0.05, period=10)
    assert client.status()["goal"] == "circle"
    # The e-stop: goals refused until released.
    client.stop()
    with pytest.raises(jservo.Rejected, match="stop"):
        client.goto([1.0, 0.75, 0.25], wait=False)
    client.release()
    assert client.goto([1.0, 0.75, 0.3], tolerance=2e-3, timeout=60).startswith("arrived")


def test_status_leaks_nothing_and_survives_a_restart(live):
    live.up()
    client = jservo.connect(live.name)
    for _ in range(200):
        client.status()
    before = rss_kib()
    for _ in range(1000):
        client.status()
    grown = rss_kib() - before
    assert grown < 512, f"1,000 status() calls grew the RSS by {grown} KiB"
    live.down()
    with pytest.raises(ConnectionError):
        client.status()
    with pytest.raises(ConnectionError):
        client.goto([1.0, 0.75, 0.25])
    live.up()
    assert client.status()["state"] == "running"
    assert client.goto([1.0, 0.75, 0.25], tolerance=2e-3, timeout=60).startswith("arrived")


def test_a_stream(live):
    live.up()
    client = jservo.connect(live.name)
    client.goto([1.0, 0.75, 0.25], tolerance=2e-3, timeout=60)
    points = [((1.0, 0.75, 0.25 + 0.0005 * k), (0, 0, 0.05)) for k in range(100)]
    assert client.stream(points, rate_hz=100) == 100
    # At its end the robot holds where the tip is: no stream-timeout.
    st = client.status()
    assert st["goal"] == "point"
    assert st["target"][2] > 0.25 + 0.0005 * 50
    assert "stream-timeout" not in run_jservo("faults", "--robot", live.name).stdout
