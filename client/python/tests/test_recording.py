"""jservo.read, jservo.replay and Client.record: recordings through jservo's own reader."""

import numpy as np
import pytest

import jservo
from conftest import run_jservo


@pytest.fixture
def sim_recording(tmp_path):
    path = tmp_path / "run.mcap"
    result = jservo.sim(duration=2, estimator="stkf", record=str(path), seed=4)
    return path, result


def test_read_gives_arrays_per_channel(sim_recording):
    path, result = sim_recording
    rec = jservo.read(path)
    assert rec["complete"] is True
    assert rec["config"]["source"] == "sim"
    est = rec["channels"]["/jservo/estimate"]
    k = len(est["log_time_ns"])
    assert k == result["summary"]["steps"]
    assert est["j_hat"].shape == (k, 3, 8) and est["j_true"].shape == (k, 3, 8)
    # The same Ĵ as the run's arrays.
    assert np.array_equal(est["j_hat"], result["series"]["j_hat"])
    assert est["health"][-1] in ("ok", "innovations-high", "singular")
    tip = rec["channels"]["/jservo/tip"]
    assert tip["log_time_ns"].dtype == np.uint64


def test_replay_is_bit_exact_and_compares_another_estimator(sim_recording):
    path, _ = sim_recording
    same = jservo.replay(path)
    assert same["bit_exact_steps"] == same["steps"] > 0
    cli = run_jservo("replay", str(path), "--json", "--estimator=kf")
    other = jservo.replay(path, estimator="kf")
    import json
    assert other == json.loads(cli.stdout)
    assert other["replayed_estimator"] == "kf" and other["recorded_estimator"] == "stkf"
    with pytest.raises(ValueError, match="outlier-gate"):
        jservo.replay(path, set=["outlier-gate=-3"])


def test_refusals(tmp_path):
    with pytest.raises(ValueError, match="missing.mcap"):
        jservo.read(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError):
        jservo.read(junk)
    with pytest.raises(ValueError):
        jservo.replay(junk)


def test_a_live_recording(live, tmp_path):
    live.up()
    client = jservo.connect(live.name)
    client.goto([1.0, 0.75, 0.3], wait=False)
    path = tmp_path / "live.mcap"
    done = client.record(path, 1.0)
    assert done["steps"] >= 900 and done["dropped"] == 0
    rec = jservo.read(path)
    assert rec["config"]["source"] == "jservod"
    timing = rec["channels"]["/jservo/timing"]
    assert len(timing["log_time_ns"]) == done["steps"]
    # A recording that joins a running loop replays from where it joined, from the estimate
    # recorded there.
    report = jservo.replay(path, estimator="kf")
    assert report["joined_at_step"] == done["first_step"]
    assert "kf predicted the recorded frames" in report["verdict"]
    with pytest.raises(ValueError, match="exists"):
        client.record(path, 1.0)
