"""jservo from Python: the estimators, the simulator, robots and a live client.

Everything here calls jservo's Rust code (the extension module ``jservo._jservo``); nothing is
reimplemented in Python. See docs/python.md.

    >>> import numpy as np, jservo
    >>> est = jservo.Estimator("stkf", joints=7, rows=3)
    >>> est.update(np.full(7, 1e-3), np.array([1e-4, 0, 0]), 0.001)
    'skipped'
    >>> result = jservo.sim(scenario="regulation", estimator="kf", seed=3)
    >>> result["summary"]["error_m"] < 1e-3
    True
"""

from __future__ import annotations

import difflib
import json
import time
from typing import Any, Iterable, Optional, Sequence

import numpy as np

from . import _jservo
from ._jservo import JservoError, NotReached, Overtaken, Rejected, Robot, shipped_robots

__all__ = [
    "Estimator",
    "Robot",
    "Client",
    "connect",
    "sim",
    "read",
    "replay",
    "shipped_robots",
    "JservoError",
    "Rejected",
    "NotReached",
    "Overtaken",
]
__version__ = _jservo.__version__


def _flags(caller: str, kwargs: dict, known: Sequence[str]) -> list:
    """Keywords as ``--name=value`` words of the command-line flag of the same name.

    ``True`` gives the bare flag, ``False`` and ``None`` leave it out, a sequence is joined with
    commas (``target=(1, 0.75, 0.25)`` is ``--target=1,0.75,0.25``). An unknown keyword is a
    ``TypeError`` naming the close matches; values are checked by the flags' own parsers.
    """
    words = []
    for key, value in kwargs.items():
        flag = key.replace("_", "-")
        if flag not in known:
            names = [k.replace("-", "_") for k in known]
            close = difflib.get_close_matches(key, names, n=3)
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise TypeError(f"{caller}() got an unexpected keyword argument {key!r}{hint}")
        if value is None or value is False:
            continue
        if value is True:
            words.append(f"--{flag}")
        elif isinstance(value, (list, tuple, np.ndarray)):
            words.append(f"--{flag}=" + ",".join(_number(v) for v in value))
        else:
            words.append(f"--{flag}={_number(value)}")
    return words


def _number(v: Any) -> str:
    """A value as the flag parser reads it back exactly (floats by their shortest repr)."""
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return str(v)


_SIM_KEYWORDS = tuple(_jservo.sim_keywords())
_ESTIMATOR_KEYWORDS = tuple(_jservo.estimator_keywords())
_TRACK_KEYWORDS = tuple(_jservo.track_keywords())


def sim(**flags: Any) -> dict:
    """Runs ``jservo sim`` with these flags as keywords (``robot_model=`` is ``--robot-model``).

    Returns ``{"summary": dict, "series": dict of numpy arrays}``: the summary has the same
    names as ``jservo sim --json``; the series has one row per control step (the start-up
    excitation's steps too, at negative ``t``): ``t`` (K,), ``q`` and ``omega`` (K, n),
    ``tip`` (the tip the controller steered on), ``true_tip``, ``target``, ``error``
    (``target − true tip``) and ``innovation`` (K, 3), ``j_hat`` and ``j_true`` (K, 3, n),
    ``lambda`` and ``trace_p`` (K,). ``out=`` and ``record=`` write the CSV and MCAP files as
    the CLI does.
    """
    summary, series = _jservo.sim(_flags("sim", flags, _SIM_KEYWORDS))
    return {"summary": json.loads(summary), "series": series}


def read(path) -> dict:
    """Reads an MCAP recording (``jservod --record``, ``jservo record``, ``sim --record``)
    with jservo's own reader: ``{"config": dict, "complete": bool, "channels": {topic:
    {field: array}}}``. Each channel (``/jservo/tip``, ``/jservo/estimate``, ...; see
    docs/recordings.md) has ``log_time_ns`` and one entry per field: numbers and vectors as
    float arrays (K,) and (K, n), matrices as (K, rows, n) (non-finite values are NaN/inf),
    integers as int arrays, flags as bool arrays, text and objects as lists; an object's
    numeric fields are flattened as ``"object.field"``. The configuration message is
    ``config``. A file cut short is read to its last whole chunk (``complete`` is False)."""
    channels, complete = _jservo.read_channels(str(path))
    out = {"config": None, "complete": complete, "channels": {}}
    for topic, times, messages in channels:
        rows = [json.loads(m) for m in messages]
        if topic == "/jservo/config":
            out["config"] = rows[0]
            continue
        table = {"log_time_ns": np.array(times, dtype=np.uint64)}
        table.update(_columns(rows))
        out["channels"][topic] = table
    return out


def _columns(rows: list, prefix: str = "") -> dict:
    """Messages (dicts) to one column per field, as arrays where the values allow."""
    keys = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    out = {}
    for k in keys:
        values = [r.get(k) for r in rows]
        name = prefix + k
        if all(isinstance(v, dict) for v in values):
            out[name] = values
            numeric = _columns(values, name + ".")
            out.update({n: c for n, c in numeric.items() if isinstance(c, np.ndarray)})
        else:
            out[name] = _array(values)
    return out


def _array(values: list):
    """Values of one field as an array, or the list itself (text, mixed, missing values)."""
    if all(isinstance(v, bool) for v in values):
        return np.array(values, dtype=bool)
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return np.array(values, dtype=np.int64)
    non_finite = ("NaN", "Infinity", "-Infinity")
    scalar = all(isinstance(v, (int, float)) or v in non_finite for v in values)
    nested = all(isinstance(v, list) for v in values)
    if scalar or nested:
        try:
            return np.array(values, dtype=np.float64)
        except (ValueError, TypeError):
            return values
    return values


def replay(path, *, estimator: Optional[str] = None, set: Optional[Sequence[str]] = None) -> dict:
    """``jservo replay``: re-runs the recorded loop on the recorded inputs, with the recorded
    estimator or ``estimator``, and filter settings ``set`` (``["outlier-gate=16", ...]``).
    Returns the report ``jservo replay --json`` prints (``bit_exact_steps``,
    ``j_difference_fro``, the innovations and prediction errors of both). With the recorded
    estimator and settings a replay that differs from the recording raises
    ``jservo.JservoError``, as the CLI exits 1."""
    flags = [str(path)]
    if estimator is not None:
        flags.append(f"--estimator={estimator}")
    for setting in set or []:
        flags.append(f"--set={setting}")
    return json.loads(_jservo.replay(flags))


class Estimator:
    """One of the daemon's Jacobian estimators, on its own.

    ``kind``: ``stkf`` (default), ``kf``, ``stkf-paper``, ``broyden`` or ``model``;
    ``joints``: 1 to 10; ``rows``: 3 (position) or 6 (pose). ``j0`` is the starting Jacobian
    (rows, joints), else ``robot``'s at ``q0``, else zeros; ``model`` needs ``robot``. ``ts``
    is the nominal sample time (``stkf-paper``'s process noise is per step). Other keywords
    are the daemon's estimator flags: ``filter_r``, ``filter_p0``, ``filter_bound``,
    ``sensor_noise_m`` (metres or ``"auto"``), ``outlier_gate``, ``pose_weight``.
    """

    def __init__(
        self,
        kind: str = "stkf",
        *,
        joints: int,
        rows: int = 3,
        j0: Optional[np.ndarray] = None,
        q0: Optional[np.ndarray] = None,
        robot: Optional[Robot] = None,
        ts: float = 0.001,
        **settings: Any,
    ):
        flags = _flags("Estimator", settings, _ESTIMATOR_KEYWORDS)
        j0 = None if j0 is None else np.ascontiguousarray(j0, dtype=np.float64)
        q0 = None if q0 is None else np.ascontiguousarray(q0, dtype=np.float64)
        self._e = _jservo.Estimator(kind, joints, rows, flags, float(ts), j0, q0, robot)

    def update(self, dq, dx, dt: float) -> str:
        """The joints moved by ``dq`` (joints,) and the task coordinates by ``dx`` (rows,)
        over ``dt`` seconds. Returns ``updated``, ``skipped``, ``rejected`` or ``reset``."""
        return self._e.update(_f64(dq), _f64(dx), dt)

    def update_aligned(self, x, q, t: float) -> str:
        """A time-aligned sample: task coordinates ``x`` measured at ``t`` seconds, with the
        joints ``q`` at that instant (what the daemon feeds its estimator)."""
        return self._e.update_aligned(_f64(x), _f64(q), t)

    def update_many(self, dq, dx, dt) -> int:
        """Many displacement steps: ``dq`` (K, joints), ``dx`` (K, rows), ``dt`` (K,).
        Returns how many were updates."""
        return self._e.update_many(_f64(dq, 2), _f64(dx, 2), _f64(dt))

    @property
    def jacobian(self) -> np.ndarray:
        """The estimate Ĵ, (rows, joints)."""
        return self._e.jacobian

    @property
    def covariance(self) -> Optional[np.ndarray]:
        """Covariance of Ĵ's entries in row-major order, (rows·joints,)²; None for
        ``broyden`` and ``model``."""
        return self._e.covariance

    @property
    def position(self) -> Optional[np.ndarray]:
        """The filtered task coordinates at the last sample (``stkf``, ``kf``)."""
        return self._e.position

    @property
    def health(self) -> str:
        """``ok``, ``innovations-high`` or ``singular``, by the daemon's rules."""
        return self._e.health

    @property
    def diagnostics(self) -> dict:
        """Counters and the latest innovation, NIS, σ, λ and trace of P."""
        return self._e.diagnostics

    @property
    def kind(self) -> str:
        return self._e.kind

    @property
    def joints(self) -> int:
        return self._e.joints

    @property
    def rows(self) -> int:
        return self._e.rows

    def set(self, **settings: Any) -> str:
        """Live filter settings of ``stkf`` and ``kf``, as ``jservo estimator --set``:
        ``sensor_noise_m`` (metres or ``"auto"``), ``outlier_gate``, ``q_motion``; from the
        next sample on. Returns what was set."""
        said = [self._e.set_filter(f"{k.replace('_', '-')}={_number(v)}") for k, v in settings.items()]
        return "; ".join(said)

    def reset(self) -> None:
        """Back to the initial Jacobian; the next sample starts afresh."""
        self._e.reset()

    def __repr__(self) -> str:
        return repr(self._e)


def _f64(a, ndim: int = 1) -> np.ndarray:
    out = np.ascontiguousarray(a, dtype=np.float64)
    if out.ndim != ndim:
        raise ValueError(f"expected a {ndim}-D array, got shape {out.shape}")
    return out


class Client:
    """A running daemon's client (``jservo.connect``). Refusals raise ``jservo.Rejected``
    with the daemon's reason; no daemon raises ``ConnectionError``. Each request opens what
    it needs afresh, so a client outlives a restart of the daemon."""

    def __init__(self, robot: str = "youbot"):
        self.robot = robot
        self._link = _jservo.Link(robot)

    def status(self) -> dict:
        """The status: the same fields as ``jservo status --json``."""
        return json.loads(self._link.status_json())

    def goto(
        self,
        xyz: Sequence[float],
        *,
        rpy: Optional[Sequence[float]] = None,
        quat: Optional[Sequence[float]] = None,
        wait: bool = True,
        tolerance: float = 1e-3,
        turn_tolerance: float = 0.01,
        timeout: float = 30.0,
    ) -> str:
        """A point goal (m), turned to ``rpy`` (rad) or ``quat`` (x, y, z, w) in the pose
        task. With ``wait``, returns once the tip is within ``tolerance``; raises
        ``TimeoutError``, ``jservo.Overtaken`` or ``jservo.NotReached`` as ``goto --wait``
        exits 5, 6 or 7."""
        position = [float(v) for v in xyz]
        if rpy is not None and quat is not None:
            raise ValueError("give rpy or quat, not both")
        orientation = _jservo.quat_from_rpy([float(v) for v in rpy]) if rpy is not None else quat
        orientation = None if orientation is None else [float(v) for v in orientation]
        until = (float(tolerance), float(turn_tolerance), float(timeout)) if wait else None
        return self._link.goto(position, orientation, until)

    def track(self, path: str = "paper", **flags: Any) -> str:
        """Follow ``paper`` (the paper's path) or a horizontal ``circle``, with ``jservo
        track``'s flags as keywords (``center``, ``radius``, ``period``, ``kp``,
        ``feedforward="on"|"off"|"keep"``, ``swing_rad``, ...) and its defaults."""
        return self._link.track([path] + _flags("track", flags, _TRACK_KEYWORDS))[0]

    def gains(self, kp) -> str:
        """New gains, 1/s: one number or three."""
        return self._link.gains(_gains(kp))[0]

    def estimator(self, kind: Optional[str] = None, **settings: Any) -> str:
        """Switch the estimator and/or change live filter settings (``sensor_noise_m``,
        ``outlier_gate``, ``q_motion``), as ``jservo estimator [KIND] --set key=value``."""
        said = []
        if kind is not None:
            said.append(self._link.estimator(kind)[0])
        for key, value in settings.items():
            said.append(self._link.filter(f"{key.replace('_', '-')}={_number(value)}")[0])
        return "; ".join(said)

    def feedforward(self, on: bool) -> str:
        return self._link.feedforward(bool(on))[0]

    def hold(self) -> str:
        return self._link.hold()[0]

    def stop(self) -> str:
        """E-stop: zero rates in the step that acknowledges it; goals refused until
        ``release``."""
        return self._link.stop()[0]

    def release(self) -> str:
        return self._link.release()[0]

    def reset_estimator(self) -> str:
        return self._link.reset_estimator()[0]

    def stream(self, points: Iterable, rate_hz: Optional[float] = None) -> int:
        """Streams setpoints: each item is ``(x, y, z)`` or ``((x, y, z), (vx, vy, vz))``;
        paced at ``rate_hz`` if given. At the end the robot holds where the tip is, as
        ``jservo stream`` does at the end of its input. Returns how many were applied; a
        refusal raises (and ends the stream)."""
        period = None if rate_hz is None else 1.0 / rate_hz
        applied = [0]
        try:
            self._stream(points, period, applied)
        except BaseException:
            # The hold still follows what was applied; the first failure is the one raised.
            try:
                self._link.stream_end(applied[0])
            except Exception:
                pass
            raise
        self._link.stream_end(applied[0])
        return applied[0]

    def _stream(self, points: Iterable, period: Optional[float], applied: list) -> None:
        next_t = time.monotonic()
        for item in points:
            item = list(item)
            if len(item) == 2 and hasattr(item[0], "__len__"):
                p, v = item
            else:
                p, v = item, (0.0, 0.0, 0.0)
            self._link.stream_point([float(x) for x in p], [float(x) for x in v])
            applied[0] += 1
            if period is not None:
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))

    def record(self, path, seconds: float) -> dict:
        """``jservo record FILE --duration SECONDS``: records the running loop into a new
        file and returns once it is finished, with what ``jservo record --json`` prints."""
        return json.loads(self._link.record(str(path), float(seconds)))

    def answers(self) -> bool:
        """Whether the daemon's control service answers now."""
        return self._link.answers()


def connect(robot: str = "youbot") -> Client:
    """A client of the daemon of ``robot`` (``jservo up --robot NAME``'s name)."""
    return Client(robot)


def _gains(kp) -> list:
    if isinstance(kp, (int, float, np.floating, np.integer)):
        return [float(kp)] * 3
    k = [float(v) for v in kp]
    if len(k) != 3:
        raise ValueError(f"kp must be one number or three, got {len(k)}")
    return k
