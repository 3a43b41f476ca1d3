"""The recording model: the table of samples the monitor shows, live or replayed.

A :class:`Recording` holds rows of :data:`COLUMNS` (SI: motor-side speed [rad/s], effort
[A] or [N m], joint angles [rad]; NaN where a signal is unknown). :data:`COLUMN_INDEX`
names each column's position in a row; :data:`JOINT_ANGLES` and :data:`TWIN_JOINT_ANGLES`
are the row slices of the six joint angles of the physical arm and of its twin.
:func:`recording_from_columns` maps axis-log/1 columns (a file or a stored run) to one.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

JOINTS = 6
COLUMNS: tuple[str, ...] = (
    "t", "vel_ref", "vel", "vel_twin", "effort", "effort_twin",
    *(f"q{j}" for j in range(1, JOINTS + 1)),
    *(f"q{j}_twin" for j in range(1, JOINTS + 1)),
)  # fmt: skip
COLUMN_INDEX: dict[str, int] = {name: k for k, name in enumerate(COLUMNS)}  # column name -> its position in a row
JOINT_ANGLES = slice(COLUMN_INDEX["q1"], COLUMN_INDEX["q1"] + JOINTS)  # the physical arm's q1..q6 [rad] in a row
TWIN_JOINT_ANGLES = slice(COLUMN_INDEX["q1_twin"], COLUMN_INDEX["q1_twin"] + JOINTS)  # the twin's q1..q6 [rad]


@dataclass
class Recording:
    """Samples the monitor shows: rows of :data:`COLUMNS`, NaN where a signal is unknown.

    Thread-safe: a live source calls :meth:`append` from its thread while the monitor
    reads windows. Rows older than ``keep_s`` behind the newest are dropped.

    Attributes:
        title: What this is (shown in the panel), e.g. the log's file name.
        effort_name: "i_q" (effort in [A]) or "effort" ([N m] or [N]).
        speed_unit: "rpm" (revolute axis, shown in rpm) or "m/s" (prismatic).
        live: True when rows keep arriving (the view follows the newest row).
        keep_s: Span kept in memory for a live recording [s].
    """

    title: str
    effort_name: str = "i_q"
    speed_unit: str = "rpm"
    live: bool = False
    keep_s: float = 120.0
    meta: dict = field(default_factory=dict)
    declared_channels: frozenset[str] | None = None  # a live source that knows what it sends
    time_origin: float = 0.0  # wall clock [s since epoch] of t = 0, for latency figures
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    _seen: frozenset[str] = frozenset()
    # Rows live in _buf[:_n]; appends fill spare capacity (amortized O(rows appended)),
    # so a reader's view of `rows` is never changed under it.
    _buf: np.ndarray = field(default_factory=lambda: np.empty((0, len(COLUMNS))), repr=False)
    _n: int = 0

    @property
    def rows(self) -> np.ndarray:
        """The samples, shape [n, len(COLUMNS)] (a view: do not modify)."""
        return self._buf[: self._n]

    def _replace(self, rows: np.ndarray) -> None:
        """Swap in a new table (caller holds the lock); spare capacity for appends."""
        buf = np.empty((max(2 * len(rows), 1024), len(COLUMNS)))
        buf[: len(rows)] = rows
        self._buf, self._n = buf, len(rows)

    def append(self, rows: np.ndarray) -> None:
        """Append rows (shape [k, len(COLUMNS)], t increasing)."""
        rows = np.atleast_2d(np.asarray(rows, dtype=float))
        if rows.shape[1] != len(COLUMNS):
            raise ValueError(f"Recording.append: rows need {len(COLUMNS)} columns, got {rows.shape[1]}")
        seen = {name for k, name in enumerate(COLUMNS) if np.isfinite(rows[:, k]).any()}
        with self._lock:
            self._seen = self._seen | seen
            n, k = self._n, len(rows)
            if n + k > len(self._buf):
                self._replace(np.concatenate([self._buf[:n], rows]))
            else:
                self._buf[n : n + k] = rows
                self._n = n + k
            data = self._buf[: self._n]
            if self.live and len(data) and data[-1, 0] - data[0, 0] > 1.25 * self.keep_s:
                self._replace(data[data[:, 0] >= data[-1, 0] - self.keep_s])

    @property
    def span(self) -> tuple[float, float]:
        """First and last sample time [s] ((0, 0) while empty)."""
        rows = self.rows
        return (float(rows[0, 0]), float(rows[-1, 0])) if len(rows) else (0.0, 0.0)

    def window(self, t_end: float, span_s: float) -> np.ndarray:
        """Rows with t_end - span_s <= t <= t_end (a view; do not modify)."""
        rows = self.rows
        t = rows[:, 0]
        return rows[np.searchsorted(t, t_end - span_s, "left") : np.searchsorted(t, t_end, "right")]

    def channels(self) -> frozenset[str]:
        """Names of the columns that hold at least one finite sample (all, if declared live)."""
        if self.declared_channels is not None:
            return frozenset(self.declared_channels)
        return self._seen

    def to_axis_log(self, seconds: float | None = None):
        """The physical axis-4 samples (the last ``seconds``, or all) as a ``twin.axislog.AxisLog``.

        Columns (motor side): ``vel``, ``vel_ref`` [rad/s], ``pos`` [rad] (joint angle x
        gear ratio), ``i_q`` [A] or ``effort``, and ``q1..q6`` [rad] when every joint is
        known; metadata from :attr:`meta`.
        """
        from twin.axislog import AxisLog
        from twin.errors import DataError

        rows = self.rows
        if seconds is not None and len(rows):
            rows = rows[rows[:, 0] >= rows[-1, 0] - seconds]
        if len(rows) < 10:
            raise DataError(f"{self.title}: only {len(rows)} samples recorded so far; wait a few seconds")
        meta = {"joint_type": "revolute", "side": "motor", "axis": 4, **self.meta}
        gear = float(meta.get("gear_ratio", 1.0))
        columns = {"pos": rows[:, JOINT_ANGLES.start + 3] * gear, "vel": rows[:, COLUMN_INDEX["vel"]],
                   self.effort_name: rows[:, COLUMN_INDEX["effort"]]}
        if np.isfinite(rows[:, JOINT_ANGLES]).all():
            columns.update({f"q{j}": rows[:, JOINT_ANGLES.start + j - 1] for j in range(1, JOINTS + 1)})
        if np.isfinite(rows[:, COLUMN_INDEX["vel_ref"]]).any():
            columns["vel_ref"] = rows[:, COLUMN_INDEX["vel_ref"]]
        return AxisLog.from_arrays(rows[:, 0], columns, meta)

    def fill_twin(self, twin_rows: np.ndarray) -> None:
        """Fill the twin columns of the rows covered by the twin's own samples.

        Args:
            twin_rows: The twin's samples as rows of :data:`COLUMNS` with the twin's values
                in the PHYSICAL columns (``vel``, ``effort``, ``q1..q6``), t increasing.
        """
        if len(twin_rows) < 2:
            return
        tt = twin_rows[:, 0]
        with self._lock:
            rows = self.rows.copy()
            inside = (rows[:, 0] >= tt[0]) & (rows[:, 0] <= tt[-1])
            pairs = [("vel", "vel_twin"), ("effort", "effort_twin"), *((f"q{j}", f"q{j}_twin") for j in range(1, JOINTS + 1))]
            for src, dst in pairs:
                values = twin_rows[:, COLUMN_INDEX[src]]
                if np.isfinite(values).any():
                    rows[inside, COLUMN_INDEX[dst]] = np.interp(rows[inside, 0], tt, values)
                    self._seen = self._seen | {dst}
            self._replace(rows)

    def set_twin(self, vel: np.ndarray, effort: np.ndarray, q_axis: np.ndarray, axis: int = 4) -> None:
        """Replace the twin's columns of a replay (same length as the rows) [rad/s, A, rad]."""
        with self._lock:
            rows = self.rows.copy()
            rows[:, COLUMN_INDEX["vel_twin"]] = vel
            rows[:, COLUMN_INDEX["effort_twin"]] = effort
            rows[:, TWIN_JOINT_ANGLES] = rows[:, JOINT_ANGLES]
            rows[:, TWIN_JOINT_ANGLES.start + axis - 1] = q_axis
            self._replace(rows)
            self._seen = self._seen | {"vel_twin", "effort_twin", *(f"q{j}_twin" for j in range(1, JOINTS + 1))}

    def at(self, t: float) -> np.ndarray | None:
        """The state at time t, linearly interpolated between samples (None while empty)."""
        rows = self.rows
        if not len(rows):
            return None
        k = int(np.searchsorted(rows[:, 0], t, "right"))
        if k <= 0:
            return rows[0]
        if k >= len(rows):
            return rows[-1]
        a, b = rows[k - 1], rows[k]
        w = (t - a[0]) / (b[0] - a[0])
        return a + w * (b - a)


def recording_from_columns(
    t: np.ndarray,
    columns: dict[str, np.ndarray],
    meta: dict,
    *,
    title: str,
    twin: dict[str, np.ndarray] | None = None,
) -> Recording:
    """Map axis-log/1 columns (from a file or a stored run) to a :class:`Recording`.

    Speeds are shown on the motor side: a link-side ``vel`` is multiplied by
    ``gear_ratio``. Joint angles come from ``q1..q6`` when the log has them; otherwise
    the logged axis (``meta["axis"]``, default 4) follows ``pos`` (divided by the gear
    ratio when measured on the motor side) and the other joints stay at zero.

    Args:
        t: Sample times [s].
        columns: axis-log/1 columns (SI, NaN for missing samples).
        meta: The log's metadata (``side``, ``gear_ratio``, ``axis``, ``joint_type``).
        title: Shown in the panel.
        twin: Columns of the twin at the same instants (``vel``, ``i_q``/``effort``,
            ``pos``/``q1..q6``), e.g. a simulated replay or the store's "twin" rows.

    Returns:
        The recording (not live).

    Raises:
        twin.errors.LogFormatError: ``pos`` is on the motor side but no gear ratio is given.
    """
    from twin.errors import LogFormatError

    t = np.asarray(t, dtype=float)
    rows = np.full((len(t), len(COLUMNS)), np.nan)
    rows[:, 0] = t
    revolute = meta.get("joint_type", "revolute") == "revolute"
    side = meta.get("side", "motor")
    gear = meta.get("gear_ratio")
    axis = int(meta.get("axis", 4))
    if side == "link" and gear is None and ("vel" in columns or "vel_ref" in columns):
        gear = 1.0  # no ratio known: show link-side speed as it is
    to_motor = float(gear) if side == "link" else 1.0
    effort_name = "i_q" if "i_q" in columns else "effort"

    def fill(src: dict[str, np.ndarray], suffix: str) -> None:
        vel = src.get("vel")
        if vel is None and src.get("pos") is not None and len(t) > 1:
            vel = np.gradient(np.asarray(src["pos"], dtype=float), t)
        if vel is not None:
            rows[:, COLUMN_INDEX["vel" + suffix]] = np.asarray(vel, dtype=float) * to_motor
        if src.get(effort_name) is not None:
            rows[:, COLUMN_INDEX["effort" + suffix]] = src[effort_name]
        q = slice(COLUMN_INDEX["q1" + suffix], COLUMN_INDEX["q1" + suffix] + JOINTS)
        if not revolute:
            return  # a prismatic axis (EMPS) is not an arm joint: the arm stays at home
        if all(f"q{j}" in src for j in range(1, JOINTS + 1)):
            rows[:, q] = np.column_stack([src[f"q{j}"] for j in range(1, JOINTS + 1)])
        elif src.get("pos") is not None and 1 <= axis <= JOINTS:
            if side == "motor" and gear is None:
                raise LogFormatError(
                    f"{title}: 'pos' is measured on the motor side but the metadata has no "
                    "'gear_ratio'; add gear_ratio to the .json so the joint angle can be shown"
                )
            rows[:, q] = 0.0
            rows[:, q.start + axis - 1] = np.asarray(src["pos"], dtype=float) / (float(gear) if side == "motor" else 1.0)

    fill(columns, "")
    if "vel_ref" in columns:
        rows[:, COLUMN_INDEX["vel_ref"]] = np.asarray(columns["vel_ref"], dtype=float) * to_motor
    if twin:
        fill(twin, "_twin")
    rec = Recording(title=title, effort_name=effort_name, speed_unit="rpm" if revolute else "m/s", meta=dict(meta))
    rec.append(rows)
    return rec


def recording_from_axis_log(log) -> Recording:
    """A replay of a ``twin.axislog.AxisLog`` (physical columns only; no twin)."""
    from pathlib import Path

    title = Path(str(log.path)).name if getattr(log, "path", None) else "axis log"
    return recording_from_columns(log.t, log.columns, log.meta, title=title)
