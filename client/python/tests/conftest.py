"""Shared fixtures: where the jservo binaries are, and a live robot of the test's own.

The suite runs from `tests/tests/python.rs` (inside `cargo test`), which sets JSERVO_BIN_DIR to
the directory of the freshly built `jservo`, `jservod` and `jservo-plant`; by hand:

    JSERVO_BIN_DIR=target/debug target/peers/python-dev/bin/python -m pytest client/python/tests
"""

import json
import os
import subprocess
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def jservo_bin() -> Path:
    d = os.environ.get("JSERVO_BIN_DIR")
    if not d:
        pytest.fail("JSERVO_BIN_DIR is not set: it names the directory of the jservo binaries")
    return Path(d) / "jservo"


def run_jservo(*args, check=True, timeout=120):
    """`jservo ARGS...`; its completed process (a failure is reported with its output)."""
    p = subprocess.run(
        [str(jservo_bin()), *args], capture_output=True, text=True, timeout=timeout
    )
    if check and p.returncode != 0:
        pytest.fail(f"jservo {' '.join(args)} exited {p.returncode}:\n{p.stdout}{p.stderr}")
    return p


class LiveRobot:
    """A daemon and simulated plant of this test's own, brought down at the end."""

    count = 0

    def __init__(self, tmp: Path):
        LiveRobot.count += 1
        self.name = f"py{os.getpid()}-{LiveRobot.count}"
        self.run_dir = str(tmp / "run")
        self.up_now = False

    def up(self, *extra):
        run_jservo("up", "--robot", self.name, "--run-dir", self.run_dir, *extra)
        self.up_now = True

    def down(self):
        run_jservo("down", "--robot", self.name, "--run-dir", self.run_dir, check=False)
        self.up_now = False

    def status_json(self) -> dict:
        return json.loads(run_jservo("status", "--json", "--robot", self.name).stdout)


@pytest.fixture
def live(tmp_path):
    robot = LiveRobot(tmp_path)
    yield robot
    if robot.up_now:
        robot.down()
