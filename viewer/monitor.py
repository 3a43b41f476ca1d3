"""The browser 3D monitor: the arm live or replayed, its twin as a ghost, live plots, controls.

A :class:`Monitor` serves one viser page (bound to 127.0.0.1 unless told otherwise):

- the ER20C-like arm from the URDF and, over it, the twin as a translucent ghost;
- a gap indicator on the effort channel (colour graded, see :mod:`viewer.scene`);
- live uPlot charts: axis-4 speed reference / physical / twin [rpm], i_q of both [A];
- the 3D view at the browser's own resolution, lowered by each page that draws too few
  frames per second (``MonitorConfig.min_fps``), or at a fixed ``pixel_ratio``;
- replay controls (play / pause, speed, timeline scrubber) when replaying;
- drive parameters and controller gains with their history (from the store), and buttons
  that run matching and tuning in a worker thread (progress shown) and send gains (after
  a confirmation modal). An action that writes to the store (sending gains; matching and
  tuning when a store is connected: they save their results) runs only with
  ``allow_update``; the server refuses it otherwise, whatever a client sends.

Data come from a :class:`Recording`: a table of samples in :data:`COLUMNS` (SI: motor-side
speed [rad/s], effort [A] or [N m], joint angles [rad]). A replay has the whole table; a
live source (:class:`DemoArmSimulation`, :class:`StoreFollower`) appends rows from its own
thread while the monitor's render thread draws the newest ones at ``rate_hz``. Nothing
heavy runs on viser's event loop: GUI callbacks only set flags or start worker threads.
"""

from __future__ import annotations

import ipaddress
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from twin.errors import ParameterError, TwinError
from viewer.scene import (DISPLAY_TOLERANCE_M, GAP_WINDOW_S, GHOST_RGBA, ArmView, Gap, grade_gap, matte_materials,
                          simplify_meshes)

from twin.units import RPM_PER_RAD_S

JOINTS = 6
COLUMNS: tuple[str, ...] = (
    "t", "vel_ref", "vel", "vel_twin", "effort", "effort_twin",
    *(f"q{j}" for j in range(1, JOINTS + 1)),
    *(f"q{j}_twin" for j in range(1, JOINTS + 1)),
)  # fmt: skip
COL = {name: k for k, name in enumerate(COLUMNS)}
Q = slice(COL["q1"], COL["q1"] + JOINTS)
Q_TWIN = slice(COL["q1_twin"], COL["q1_twin"] + JOINTS)

PLAYBACK_SPEEDS = ("0.1x", "0.25x", "0.5x", "1x", "2x", "5x")
MAX_PLOT_POINTS = 400
PLOT_CLOCK_LABEL = "sample time t [s]"  # the hidden series carrying each point's absolute time
UPSCALE_CSS = "canvas { image-rendering: pixelated; }"  # how the page scales canvases up (see Monitor._build_panels)
LOW_PIXEL_RATIO = 0.3  # the low-resolution 3D view for software WebGL (see MonitorConfig.pixel_ratio)
ADAPT_WARMUP_MS = 3000.0  # the page's first seconds (meshes uploaded, panels built) are not judged
ADAPT_WINDOW_MS = 3000.0  # the frame rate is judged over this span
# The page's own choice of resolution (see MonitorConfig.min_fps), run in each browser
# (viser's RunJavascriptMessage). It counts requestAnimationFrame callbacks: a browser
# draws them at the display's rate (60/s) unless its main thread is saturated, which
# in software WebGL the continuously redrawn 3D view does (bench/bench_monitor.py: 7 3D
# frames/s at the browser's own resolution). Below min_fps it sets viser's fixedDpr (its
# dev-settings store, as the ?fixedDpr= option does) and says so in the View panel.
# A gap over 500 ms (a hidden tab) restarts the window.
ADAPT_JS = """(() => {
  if (window.__servotwinAdapt) return;
  const low = %(low)s, minFps = %(min_fps)s, warmup = %(warmup)s, span = %(span)s;
  const state = window.__servotwinAdapt = {fps: null, ratio: null};
  const settings = () => window.__viserTestpoints && window.__viserTestpoints.devSettings;
  let first = null, start = null, last = null, frames = 0;
  const tick = (now) => {
    const store = settings();
    if (store && store.get().fixedDpr !== null) { state.ratio = store.get().fixedDpr; return; }  // fixed: keep it
    if (first === null) first = now;
    if (last !== null && now - last > 500) { start = null; }
    last = now;
    if (now - first < warmup) { requestAnimationFrame(tick); return; }
    if (start === null) { start = now; frames = 0; }
    frames += 1;
    if (now - start >= span) {
      state.fps = 1000 * frames / (now - start);
      if (store && state.fps < minFps) {
        store.set({fixedDpr: low});
        state.ratio = low;
        const css = document.createElement("style");
        css.textContent = "%(upscale)s";
        document.head.appendChild(css);
        const note = document.getElementById("servotwin-resolution");
        if (note) note.textContent = `3D view at ${low} x resolution: this page drew ${state.fps.toFixed(0)} frames/s ` +
          `at the browser's own (below ${minFps}). Sharp always: start the monitor with --min-fps 0.`;
        return;
      }
      start = now; frames = 0;
    }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
})();"""
ACTION_LABELS = {"match": "Run matching", "tune": "Run tuning", "send": "Send gains"}


class PortInUseError(TwinError):
    """The monitor's TCP port is taken by another program."""


@dataclass(frozen=True)
class MonitorConfig:
    """How the monitor serves and what it shows.

    Attributes:
        host: Interface to bind (127.0.0.1: this machine only; 0.0.0.0: every interface).
        port: TCP port; 0 lets the OS choose a free one.
        allow_update: Allows the actions that write to the store: "Send gains" (it still
            asks for confirmation) and, with a store, "Run matching" / "Run tuning".
        rate_hz: Rate of plot updates sent to the browser [Hz].
        scene_rate_hz: Rate of arm pose updates [Hz] (at most ``rate_hz``). Each makes the
            browser draw 3D frames for 250 ms, so above 4 Hz the view redraws continuously
            either way; with software WebGL a 3D frame costs more than a plot update, and
            the page applies the plots queued behind a pose only at the next 3D frame.
            12 Hz: the plot rate went up by ~30 % against 20 Hz (bench/bench_monitor.py,
            5 interleaved pairs under load), and the arm still moves visibly smoothly
            (axis 4 turns <= 12 degrees between poses at its peak speed).
        pixel_ratio: Resolution of the 3D view relative to CSS pixels [-] (viser's
            ``fixedDpr`` page option, carried in :attr:`Monitor.url`). None (default):
            the browser's own, sharp on a GPU (viser lowers it to 0.75 x while frames
            are slow; the page to :data:`LOW_PIXEL_RATIO` below ``min_fps``).
            :data:`LOW_PIXEL_RATIO` (0.3) draws an eleventh of the pixels, blocky
            but readable: in software WebGL every 3D frame's pixels are drawn, resolved
            (4x MSAA) and read back, and the continuously redrawn view takes the CPU the
            plots need (bench/bench_monitor.py, 3 interleaved pairs at load ~10: 0.3
            against 0.35 gave 28.7 vs 25.7 Hz plot updates).
        min_fps: Without ``pixel_ratio``, each page drops its 3D view to
            :data:`LOW_PIXEL_RATIO` when it draws fewer frames per second than this
            (judged over 3 s after the first 3 s; :data:`ADAPT_JS`) and says so in the
            View panel; 0: never (the browser's own resolution stays).
        environment_map: Light the arm with viser's HDRI environment map (image-based
            lighting: costly per pixel in software WebGL) instead of plain lights.
        mesh_tolerance_m: Draw the arms with meshes simplified to this tolerance [m]
            (:func:`viewer.scene.simplify_meshes`; 4 mm: a third of the triangles, no
            visible change); None: the model's full meshes.
        window_s: Time span shown in the plots [s].
        ghost_offset: Offset of the twin's ghost from the physical arm [m] (0: overlaid).
    """

    host: str = "127.0.0.1"
    port: int = 8080
    allow_update: bool = False
    rate_hz: float = 40.0
    scene_rate_hz: float = 12.0
    pixel_ratio: float | None = None
    min_fps: float = 20.0
    environment_map: bool = False
    mesh_tolerance_m: float | None = DISPLAY_TOLERANCE_M
    window_s: float = 5.0
    ghost_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ParameterError(f"monitor port {self.port!r} is out of range; use 0 (any free port) .. 65535")
        if not 1.0 <= self.rate_hz <= 240.0:
            raise ParameterError(f"monitor rate_hz {self.rate_hz} is out of range; use 1 .. 240 Hz")
        if not 1.0 <= self.scene_rate_hz <= 240.0:
            raise ParameterError(f"monitor scene_rate_hz {self.scene_rate_hz} is out of range; use 1 .. 240 Hz")
        if self.pixel_ratio is not None and not 0.1 <= self.pixel_ratio <= 4.0:
            raise ParameterError(f"monitor pixel_ratio {self.pixel_ratio} is out of range; use 0.1 .. 4 or None (adaptive)")
        if not 0.0 <= self.min_fps <= 1000.0:
            raise ParameterError(f"monitor min_fps {self.min_fps} is out of range; use 0 (never lower the resolution) .. 1000")
        if self.mesh_tolerance_m is not None and not 1e-4 <= self.mesh_tolerance_m <= 0.05:
            raise ParameterError(f"monitor mesh_tolerance_m {self.mesh_tolerance_m} is out of range; "
                                 "use 0.0001 .. 0.05 m or None (the full meshes)")
        if not 0.1 <= self.window_s <= 600.0:
            raise ParameterError(f"monitor window_s {self.window_s} is out of range; use 0.1 .. 600 s")
        if len(self.ghost_offset) != 3:
            raise ParameterError(f"monitor ghost_offset {self.ghost_offset!r} must be three numbers [m]")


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
        columns = {"pos": rows[:, Q.start + 3] * gear, "vel": rows[:, COL["vel"]], self.effort_name: rows[:, COL["effort"]]}
        if np.isfinite(rows[:, Q]).all():
            columns.update({f"q{j}": rows[:, Q.start + j - 1] for j in range(1, JOINTS + 1)})
        if np.isfinite(rows[:, COL["vel_ref"]]).any():
            columns["vel_ref"] = rows[:, COL["vel_ref"]]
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
                values = twin_rows[:, COL[src]]
                if np.isfinite(values).any():
                    rows[inside, COL[dst]] = np.interp(rows[inside, 0], tt, values)
                    self._seen = self._seen | {dst}
            self._replace(rows)

    def set_twin(self, vel: np.ndarray, effort: np.ndarray, q_axis: np.ndarray, axis: int = 4) -> None:
        """Replace the twin's columns of a replay (same length as the rows) [rad/s, A, rad]."""
        with self._lock:
            rows = self.rows.copy()
            rows[:, COL["vel_twin"]] = vel
            rows[:, COL["effort_twin"]] = effort
            rows[:, Q_TWIN] = rows[:, Q]
            rows[:, Q_TWIN.start + axis - 1] = q_axis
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
            rows[:, COL["vel" + suffix]] = np.asarray(vel, dtype=float) * to_motor
        if src.get(effort_name) is not None:
            rows[:, COL["effort" + suffix]] = src[effort_name]
        q = slice(COL["q1" + suffix], COL["q1" + suffix] + JOINTS)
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
        rows[:, COL["vel_ref"]] = np.asarray(columns["vel_ref"], dtype=float) * to_motor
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


class Playback:
    """The replay clock: position on the timeline, play / pause, speed; loops at the end.

    Args:
        start: First sample time [s].
        end: Last sample time [s].
    """

    def __init__(self, start: float, end: float) -> None:
        self.start, self.end = float(start), float(end)
        self.position = self.start
        self.playing = True
        self.speed = 1.0
        self._lock = threading.Lock()

    def advance(self, wall_dt: float) -> float:
        """Move on by wall_dt [s] x speed when playing; return the position [s]."""
        with self._lock:
            if self.playing:
                self.position += wall_dt * self.speed
                if self.position > self.end:
                    self.position = self.start
            return self.position

    def seek(self, position: float) -> None:
        """Jump to a time [s] (clipped to the timeline)."""
        with self._lock:
            self.position = min(max(float(position), self.start), self.end)


class _DaemonWorker:
    """A source that works in a daemon thread: subclasses set ``self._thread`` (target
    ``self._run``) and ``self._stop`` (a threading.Event) in ``__init__``."""

    _thread: threading.Thread
    _stop: threading.Event

    def start(self):
        """Start the worker thread; returns self."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask the worker to stop and wait for it (at most 2 s)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


class DemoArmSimulation(_DaemonWorker):
    """Built-in live source: the MuJoCo arm as the "physical" robot and its twin, in real time.

    Both are the ER20C-like arm (``models.load_model``) under the same smooth six-joint
    motion of their position servos. The "physical" arm carries a payload the twin does
    not know about (``payload_kg`` at ``payload_com`` in the tool0 frame, off the axis-4
    roll axis, so axis 4 feels its gravity) and ``friction_factor`` x the model's joint
    friction loss, so the ghost lags and the effort gap is visible. Axis-4 signals are
    reported on the motor side: speed = joint speed x gear ratio [rad/s], i_q = joint
    torque / (gear ratio x Kt) [A].

    Args:
        recording: A live :class:`Recording` to append to.
        rate_hz: Rows recorded per second of simulated time [Hz].
        payload_kg: Payload of the "physical" arm [kg] (0..20).
        payload_com: Its centre of mass in the tool0 frame [m].
        friction_factor: Factor on the "physical" arm's joint friction loss [-].
    """

    AMPLITUDE_DEG = np.array([45.0, 15.0, 15.0, 100.0, 35.0, 120.0])
    FREQUENCY_HZ = np.array([0.07, 0.11, 0.09, 0.23, 0.17, 0.29])
    RAMP_S = 2.0

    def __init__(self, recording: Recording, *, rate_hz: float = 200.0, payload_kg: float = 12.0,
                 payload_com=(0.0, 0.12, 0.08), friction_factor: float = 3.0) -> None:
        import mujoco

        import models

        self.recording = recording
        recording.declared_channels = frozenset(COLUMNS)  # it produces every column
        self._mj = mujoco
        params = models.load_params()
        joint4 = params["joints"]["joint_4"]
        self.gear = float(joint4["gear_ratio"])
        self.kt = float(joint4["motor"]["kt_rms"])
        self.home = np.deg2rad(np.asarray(params["home"]["q_deg"], dtype=float))
        self.models = {"physical": models.load_model(scene=False, payload_kg=payload_kg, payload_com=payload_com),
                       "twin": models.load_model(scene=False)}  # fmt: skip
        self.models["physical"].dof_frictionloss[:] *= friction_factor
        recording.meta = {"joint_type": "revolute", "side": "motor", "axis": 4, "gear_ratio": self.gear,
                          "motor": {"kt": self.kt, "J_rotor": float(joint4["motor"]["j_rotor"]),
                                    "R_nominal": float(joint4["motor"]["r_phase"]),
                                    "L_nominal": float(joint4["motor"]["l_q"])},
                          "source": "servotwin monitor built-in simulation (MuJoCo arm with payload)"}
        self.data = {k: mujoco.MjData(m) for k, m in self.models.items()}
        for name, m in self.models.items():
            d = self.data[name]
            d.qpos[:] = self.home
            d.ctrl[:] = self.home
            mujoco.mj_forward(m, d)
        self.dt = float(self.models["physical"].opt.timestep)
        self.record_every = max(1, int(round(1.0 / (rate_hz * self.dt))))
        self.sim_time = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="monitor-demo-sim", daemon=True)

    def target(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint targets [rad] and their rates [rad/s] at time t [s] (smooth start from home)."""
        ramp = min(t / self.RAMP_S, 1.0)
        ramp = ramp * ramp * (3.0 - 2.0 * ramp)  # smoothstep: no jerk at t = 0
        dramp = 6.0 * min(t / self.RAMP_S, 1.0) * (1.0 - min(t / self.RAMP_S, 1.0)) / self.RAMP_S
        w = 2.0 * math.pi * self.FREQUENCY_HZ
        a = np.deg2rad(self.AMPLITUDE_DEG)
        q = self.home + ramp * a * np.sin(w * t)
        dq = ramp * a * w * np.cos(w * t) + dramp * a * np.sin(w * t)
        return q, dq

    def step_rows(self, n_steps: int) -> np.ndarray:
        """Advance both arms n_steps MuJoCo steps; return the rows recorded meanwhile."""
        mj = self._mj
        phys, twin = self.data["physical"], self.data["twin"]
        rows = []
        for _ in range(n_steps):
            q_target, dq_target = self.target(self.sim_time)
            for name in ("physical", "twin"):
                self.data[name].ctrl[:] = q_target
                mj.mj_step(self.models[name], self.data[name])
            self.sim_time += self.dt
            if int(round(self.sim_time / self.dt)) % self.record_every == 0:
                row = np.empty(len(COLUMNS))
                row[0] = self.sim_time
                row[COL["vel_ref"]] = dq_target[3] * self.gear
                row[COL["vel"]] = phys.qvel[3] * self.gear
                row[COL["vel_twin"]] = twin.qvel[3] * self.gear
                row[COL["effort"]] = phys.actuator_force[3] / (self.gear * self.kt)
                row[COL["effort_twin"]] = twin.actuator_force[3] / (self.gear * self.kt)
                row[Q] = phys.qpos[:JOINTS]
                row[Q_TWIN] = twin.qpos[:JOINTS]
                rows.append(row)
        return np.array(rows).reshape(-1, len(COLUMNS))

    def _run(self) -> None:
        start = time.monotonic() - self.sim_time
        self.recording.time_origin = time.time() - self.sim_time  # wall clock of t = 0
        while not self._stop.is_set():
            behind = (time.monotonic() - start) - self.sim_time
            if behind > 0.5:  # the machine stalled: skip ahead instead of bursting
                start += behind
                self.recording.time_origin += behind
                behind = 0.0
            n = int(behind / self.dt)
            if n > 0:
                rows = self.step_rows(n)
                if len(rows):
                    self.recording.append(rows)
            self._stop.wait(0.004)


class StoreFollower(_DaemonWorker):
    """Live source: follows the newest run of a ``twin.store.Store`` (polls new samples by seq).

    Physical samples are shown as they arrive. The twin's samples (source "twin", written
    by the live twin loop, typically one motion cycle later) are filled into the rows
    they belong to when they arrive (linear interpolation on the physical sample times).

    Args:
        store: The ``twin.store.Store``.
        run_id: Run to follow (default: the newest run; re-checked while none exists).
        poll_s: Polling period [s].
    """

    def __init__(self, store, run_id=None, *, poll_s: float = 0.02) -> None:
        self.store = store
        self.run_id = run_id
        self.poll_s = float(poll_s)
        self.recording = Recording(title="store: waiting for a run", live=True)
        self._seq = {"physical": -1, "twin": -1}  # seq of the last sample read, per source
        self.on_run: Callable | None = None  # called with the run id once the run is known
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="monitor-store", daemon=True)

    def poll(self) -> int:
        """Fetch the samples newer than the last seen; returns how many physical rows were added."""
        if self.run_id is None:
            runs = list(self.store.runs())
            if not runs:
                return 0
            self.run_id = runs[-1]["id"]
        if not self.recording.meta:
            run = next((r for r in self.store.runs() if r["id"] == self.run_id), None)
            if run is None:
                return 0
            self.recording.title = f"store run {self.run_id} ({run.get('name', '')})"
            if self.on_run is not None:
                self.on_run(self.run_id)
            self.recording.meta = dict(run.get("meta") or {})
            self.recording.time_origin = float(run.get("created") or 0.0)
        meta, title = self.recording.meta, self.recording.title
        added = 0
        t, cols = self.store.read_samples(self.run_id, "physical", after_seq=self._seq["physical"])
        if len(t):
            self._seq["physical"] += len(t)
            chunk = recording_from_columns(t, cols, meta, title=title)
            self.recording.effort_name = chunk.effort_name
            self.recording.append(chunk.rows)
            added = len(t)
        t, cols = self.store.read_samples(self.run_id, "twin", after_seq=self._seq["twin"])
        if len(t):
            self._seq["twin"] += len(t)
            self.recording.fill_twin(recording_from_columns(t, cols, meta, title=title).rows)
        return added

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.poll()
            except TwinError as exc:
                self.recording.title = f"store error: {exc}"
            self._stop.wait(self.poll_s)


def _recording_from_store(store, run: str):
    """A replay of a stored run given its id or name; returns (recording, run id)."""
    from twin.errors import StoreError

    runs = list(store.runs())
    chosen = [r for r in runs if str(_entry_field(r, "id", "")) == str(run) or _entry_field(r, "name", None) == run]
    if not chosen:
        names = ", ".join(f"{_entry_field(r, 'id', '?')}:{_entry_field(r, 'name', '')}" for r in runs[-10:]) or "none"
        raise StoreError(f"--replay {run}: no run with that id or name in the store; stored runs (newest 10): {names}")
    entry = chosen[-1]
    run_id = _entry_field(entry, "id", None)
    meta = dict(_entry_field(entry, "meta", None) or _entry_field(entry, "metadata", None) or {})
    t, cols = store.read_samples(run_id, source="physical")
    if len(t) == 0:
        raise StoreError(f"--replay {run}: stored run {run_id} has no physical samples yet")
    t_twin, cols_twin = store.read_samples(run_id, source="twin")
    twin = None
    if len(t_twin) >= 2:
        twin = {k: np.interp(t, t_twin, v, left=np.nan, right=np.nan) for k, v in cols_twin.items()}
    return recording_from_columns(t, cols, meta, title=f"store run {run_id} ({_entry_field(entry, 'name', '')})", twin=twin), run_id


def check_port_free(host: str, port: int) -> None:
    """Raise :class:`PortInUseError` when ``host:port`` cannot be bound right now.

    The probe binds like the server does (SO_REUSEADDR, so a port in TIME_WAIT after a
    previous monitor counts as free) and closes again at once.
    """
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ParameterError(f"monitor host {host!r} cannot be resolved ({exc}); use e.g. 127.0.0.1") from exc
    for family, kind, proto, _, address in infos:
        with socket.socket(family, kind, proto) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind(address)
            except OSError as exc:
                raise PortInUseError(_port_message(host, port, str(exc))) from exc


def listen_addresses(host: str) -> list[str]:
    """The addresses a server bound to ``host`` can be reached at, non-loopback first.

    An unspecified host (``0.0.0.0``, ``::`` or empty) is every interface: the IPv4
    addresses of this machine's interfaces (Linux; elsewhere those of its host name),
    plus ``::1`` for ``::``. Any other host is what it resolves to.
    """
    if host in ("", "0.0.0.0", "::"):
        found = _interface_addresses() + (["::1"] if host == "::" else [])
    else:
        try:
            found = [info[4][0] for info in socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)]
        except socket.gaierror as exc:
            raise ParameterError(f"monitor host {host!r} cannot be resolved ({exc}); use e.g. 127.0.0.1") from None
    unique = list(dict.fromkeys(a.split("%")[0] for a in found)) or ["127.0.0.1"]
    return sorted(unique, key=lambda a: ipaddress.ip_address(a).is_loopback)


def _interface_addresses() -> list[str]:
    """IPv4 addresses of the network interfaces (SIOCGIFADDR per interface on Linux)."""
    try:
        import fcntl
        import struct

        addresses = []
        for _, name in socket.if_nameindex():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                try:
                    packed = fcntl.ioctl(probe.fileno(), 0x8915, struct.pack("256s", name[:15].encode()))  # SIOCGIFADDR
                except OSError:  # the interface has no IPv4 address
                    continue
                addresses.append(socket.inet_ntoa(packed[20:24]))
        return addresses or ["127.0.0.1"]
    except (ImportError, OSError, AttributeError):  # not Linux
        try:
            return socket.gethostbyname_ex(socket.gethostname())[2] + ["127.0.0.1"]
        except OSError:
            return ["127.0.0.1"]


def exposure_warning(host: str, *, allow_update: bool) -> str | None:
    """A warning when ``host`` is reachable from other machines (None on loopback only)."""
    addresses = listen_addresses(host)
    outside = [a for a in addresses if not ipaddress.ip_address(a).is_loopback]
    if not outside:
        return None
    can = "watch it, write to the store and send gains (--allow-update)" if allow_update else "watch it"
    return (f"warning: --host {host} listens beyond this machine, at {', '.join(addresses)}: anyone who can reach "
            f"these addresses can {can} (no login); use --host 127.0.0.1 to keep the monitor local")


def _port_message(host: str, port: int, why: str) -> str:
    return (
        f"port {port} on {host} is already in use ({why}); another monitor or program is "
        f"listening there. Choose another port with --port N (or --port 0 for any free one), "
        f"or stop the other program (find it with: ss -ltnp 'sport = :{port}')"
    )


def next_deadline(deadline: float, now: float, period: float) -> float:
    """The render thread's next wake-up on its fixed schedule [s, monotonic clock].

    Deadlines are ``deadline + period``, so a late wake-up (a loaded machine wakes a
    sleeping thread milliseconds late) shortens the next wait instead of stretching every
    period: the mean rate stays ``1 / period``. (The loop that slept a full period after
    each frame's work sent 24.5 frames/s at 40 Hz, measured with the load average near 10
    on this 2-core machine.) More than one period behind (a stall), the
    schedule restarts from ``now``: no burst of back-to-back frames, which the browser
    would only draw as one.

    Args:
        deadline: The deadline just served [s].
        now: The clock after the frame's work [s].
        period: 1 / rate [s].
    """
    deadline += period
    return now if deadline < now - period else deadline


class Monitor:
    """The viser monitor for one recording (live or replayed).

    Args:
        config: Serving options.
        recording: What to show. A live recording follows its newest row; a replay gets
            play / pause, speed and a timeline scrubber.
        urdf: ``yourdfpy.URDF`` of the arm (default: ``models.load_urdf()``).
        store: Optional ``twin.store.Store``: the parameter panels show its history.
        actions: Optional {"match": fn, "tune": fn, "send": fn}: each ``fn(progress)``
            runs in a worker thread (``progress(fraction, text)`` updates the bar) and
            returns a short markdown result. One that writes (:meth:`writes`) runs only
            with ``config.allow_update``.
        sources: Live sources started and stopped with the monitor (``start()``, ``stop()``).
    """

    def __init__(
        self,
        config: MonitorConfig,
        recording: Recording,
        *,
        urdf=None,
        store=None,
        actions: dict[str, Callable] | None = None,
        sources: tuple = (),
    ) -> None:
        self.config = config
        self.recording = recording
        self.store = store
        self.actions = dict(actions or {})
        self.sources = tuple(sources)
        self._urdf = urdf
        self.server = None
        self.frames_sent = 0
        self.meshes_simplified = False  # set by start(): False without manifold3d (or mesh_tolerance_m None)
        self.current_time = 0.0
        self._state: np.ndarray | None = None  # the row drawn last (its poses may follow half a period later)
        self.gap = Gap(float("nan"), float("nan"), "none")
        self.playback: Playback | None = None
        self.job: threading.Thread | None = None
        self._stop = threading.Event()
        self._render_thread: threading.Thread | None = None
        self._retired: list = []

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The port actually bound."""
        return self.server.get_port()

    @property
    def urls(self) -> list[str]:
        """Addresses to open in a browser, one per address listened on (:func:`listen_addresses`;
        carrying ``pixel_ratio`` as viser's ``fixedDpr`` option)."""
        options = f"?fixedDpr={self.config.pixel_ratio:g}" if self.config.pixel_ratio is not None else ""
        return [f"http://{f'[{a}]' if ':' in a else a}:{self.port}/{options}" for a in listen_addresses(self.config.host)]

    @property
    def url(self) -> str:
        """The first of :attr:`urls`."""
        return self.urls[0]

    def start(self) -> Monitor:
        """Bind the port, build the scene and the panels, start the render thread.

        Raises:
            PortInUseError: the port is taken (viser would silently move to the next one).
        """
        import viser

        if self._urdf is None:
            import models

            self._urdf = models.load_urdf()
        if self.config.mesh_tolerance_m is not None:
            self.meshes_simplified = simplify_meshes(self._urdf, self.config.mesh_tolerance_m)
        if not self.config.environment_map:
            matte_materials(self._urdf)
        check_port_free(self.config.host, self.config.port)
        server = viser.ViserServer(host=self.config.host, port=self.config.port, label="servotwin monitor", verbose=False)
        if self.config.port != 0 and server.get_port() != self.config.port:
            moved_to = server.get_port()
            server.stop()
            raise PortInUseError(_port_message(self.config.host, self.config.port, f"viser moved to {moved_to}"))
        self.server = server
        try:
            self._build_scene()
            self._build_panels()
        except Exception:
            server.stop()
            raise
        for source in self.sources:
            source.start()
        self._render_thread = threading.Thread(target=self._render_loop, name="monitor-render", daemon=True)
        self._render_thread.start()
        return self

    def stop(self) -> None:
        """Stop sources, the render thread and the server; the port is free afterwards."""
        self._stop.set()
        for source in self.sources:
            source.stop()
        if self._render_thread is not None:
            self._render_thread.join(timeout=5.0)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def wait(self) -> None:
        """Block until :meth:`stop` is called from another thread."""
        self._stop.wait()

    def __enter__(self) -> Monitor:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        # No shadow maps: with software WebGL each shadow pass costs a large part of a frame.
        scene.configure_default_lights(cast_shadow=False)
        if not self.config.environment_map:
            # Image-based lighting samples the environment per pixel; a hemisphere light
            # gives the shaded sides the fill it would have given, at almost no cost.
            scene.configure_environment_map(None)
            scene.add_light_hemisphere("/fill", sky_color=(255, 255, 255), ground_color=(90, 90, 100), intensity=1.2,
                                       position=(0.0, 0.0, 1.0))  # direction: from its position to the origin
        # No shadow-catcher plane under the grid: nothing casts shadows, it would only cost pixels.
        self.floor = scene.add_grid("/floor", width=4.0, height=4.0, cell_size=0.25, section_size=1.0, position=(0.0, 0.0, 0.0),
                       shadow_opacity=0.0)  # fmt: skip
        self.arm = ArmView(self.server, self._urdf, "/arm")
        self.ghost = ArmView(self.server, self._urdf, "/twin", rgba=GHOST_RGBA, offset=self.config.ghost_offset)
        self.ghost.visible = "q4_twin" in self.recording.channels()  # shown once the twin has data
        cam = self.server.initial_camera
        cam.position = (2.1, -2.0, 1.55)
        cam.look_at = (0.45, 0.0, 0.8)
        cam.up = (0.0, 0.0, 1.0)

    # ------------------------------------------------------------------ panels
    def _build_panels(self) -> None:
        gui = self.server.gui
        rec = self.recording
        gui.configure_theme(control_width="large", show_share_button=False)
        # Docked at the right edge, the panel takes its width from the 3D canvas instead of
        # floating over it: fewer pixels to draw per 3D frame, and no arm hidden behind it.
        gui.main_panel.dock_right()
        if self.config.pixel_ratio is not None and self.config.pixel_ratio < 1.0:
            # The low-resolution 3D view is scaled up to its CSS size by the browser's
            # compositor on every frame; without a GPU that runs on the CPU, and nearest-
            # neighbour scaling took 3.0 ms per frame against 6.4 ms bilinear (Chromium
            # trace, viz DrawFrame CPU time): crisp blocks instead of blur, half the cost.
            self.canvas_css = gui.add_html(f"<style>{UPSCALE_CSS}</style>", order=-1)
        self.source_md = gui.add_markdown(self._source_text(), order=0)
        self.gap_html = gui.add_html(self._gap_badge(), order=1)
        with gui.add_folder("View", order=2):
            self.show_arm = gui.add_checkbox("Physical arm", initial_value=True)
            self.show_ghost = gui.add_checkbox("Twin ghost", initial_value=self.ghost.visible)
            self.show_arm.on_update(lambda _: setattr(self.arm, "visible", self.show_arm.value))
            self.show_ghost.on_update(lambda _: setattr(self.ghost, "visible", self.show_ghost.value))
            self.resolution_html = gui.add_html(f'<div id="servotwin-resolution" style="font-size:0.85em;opacity:0.8">'
                                                f"{self._resolution_text()}</div>")
        if self.config.pixel_ratio is None and self.config.min_fps > 0:
            from viser import _messages  # viser has no public call for a page script (its plotly setup uses this)

            source = ADAPT_JS % {"low": f"{LOW_PIXEL_RATIO:g}", "min_fps": f"{self.config.min_fps:g}", "upscale": UPSCALE_CSS,
                                 "warmup": f"{ADAPT_WARMUP_MS:g}", "span": f"{ADAPT_WINDOW_MS:g}"}  # fmt: skip
            gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=source))  # kept for late pages
        if not rec.live:
            self._build_replay_controls()
        self._build_plots()
        self._build_parameter_panels()
        self._build_actions()

    def _resolution_text(self) -> str:
        """What resolution the 3D view is drawn at, and how to change it (the page's script
        replaces it when it lowers the resolution)."""
        ratio, low = self.config.pixel_ratio, f"{LOW_PIXEL_RATIO:g}"
        if ratio is not None:
            return (f"3D view at {ratio:g} x resolution (--pixel-ratio {ratio:g}: fast in software WebGL, coarse). "
                    "Sharp on a GPU: start the monitor without --pixel-ratio.")
        if self.config.min_fps > 0:
            return (f"3D view at the browser's own resolution; it drops to {low} x if this page draws fewer than "
                    f"{self.config.min_fps:g} frames/s (no GPU). Fixed: --pixel-ratio {low}, or --min-fps 0 for sharp always.")
        return f"3D view at the browser's own resolution (--min-fps 0). Slow (no GPU)? Start with --pixel-ratio {low}."

    def _source_text(self) -> str:
        rec = self.recording
        return f"**Source:** {rec.title}" + (" (live)" if rec.live else " (replay)")

    def _build_replay_controls(self) -> None:
        gui = self.server.gui
        start, end = self.recording.span
        self.playback = Playback(start, end)
        with gui.add_folder("Replay", order=3):
            self.play_button = gui.add_button("Pause", icon=None)
            self.speed_dropdown = gui.add_dropdown("Speed", PLAYBACK_SPEEDS, initial_value="1x")
            step = max((end - start) / 2000.0, 1e-4)
            self.timeline = gui.add_slider("Time [s]", min=start, max=max(end, start + step), step=step, initial_value=start)

        @self.play_button.on_click
        def _(_) -> None:
            self.playback.playing = not self.playback.playing
            self.play_button.label = "Pause" if self.playback.playing else "Play"

        @self.speed_dropdown.on_update
        def _(_) -> None:
            self.playback.speed = float(self.speed_dropdown.value.rstrip("x"))

        @self.timeline.on_update
        def _(event) -> None:
            if event.client is not None:  # a person dragged it (not our own progress update)
                self.playback.seek(self.timeline.value)

    PLOTS = (
        # (title, unit kind, ((column, label, colour, dashed), ...))
        ("Axis-4 speed", "speed", (("vel_ref", "reference", "#868e96", False), ("vel", "physical", "#e8590c", False),
                                    ("vel_twin", "twin", "#1c7ed6", True))),
        ("Axis-4 {effort}", "effort", (("effort", "physical {effort}", "#e8590c", False),
                                       ("effort_twin", "twin {effort}", "#1c7ed6", True))),
    )  # fmt: skip

    def _build_plots(self) -> None:
        """(Re)build the charts for the series the recording has data for.

        uPlot's auto-range fails on any NaN (the chart stays empty) and a twin sample
        may be missing (NaN) where the physical one exists, so each chart gets a fixed
        y range from the data seen so far (rounded out, 10 % margin); :meth:`render`
        rebuilds the charts when a new series gets data or a value leaves the range
        (new charts, not an option change: that would rebuild the chart in the browser).

        The x axis is time relative to the shown instant, x = t - t_now [s], over the
        fixed range [-window_s, 0]: it never moves, so the browser never rescales it.
        (viser's chart otherwise keeps x as bounds relative to the data's span and, on
        about one page load in four, picked up a bad one at creation: a 1 s span before
        the data, nothing drawn.) A hidden last series, :data:`PLOT_CLOCK_LABEL`, carries
        each point's absolute sample time t [s] (for the latency benchmark and the legend).
        """
        import viser.uplot as uplot

        rec = self.recording
        units = {"speed": rec.speed_unit, "effort": "A" if rec.effort_name == "i_q" else "N m"}
        self._plot_channels = rec.channels()
        self._plots_built = time.monotonic()
        if getattr(self, "_plot_folder", None) is not None:
            # Removed one frame later, after its last update: a remove that overtook an
            # update would make the browser log "update non-existent component".
            self._retired.append(self._plot_folder)
        self._plot_folder = self.server.gui.add_folder("Live plots", order=4)
        self.plots = []
        with self._plot_folder:
            for title, kind, lines in self.PLOTS:
                lines = [line for line in lines if line[0] in self._plot_channels]
                if not lines:
                    continue
                series = [uplot.Series(label="t - t_now [s]")] + [
                    uplot.Series(label=f"{label.format(effort=rec.effort_name)} [{units[kind]}]", stroke=colour, width=2,
                                 **({"dash": (6.0, 3.0)} if dashed else {}))
                    for _, label, colour, dashed in lines
                ] + [uplot.Series(label=PLOT_CLOCK_LABEL, show=False, scale="clock")]  # fmt: skip
                scale = RPM_PER_RAD_S if kind == "speed" and rec.speed_unit == "rpm" else 1.0
                columns = [COL[line[0]] for line in lines]
                y_range = _nice_range(rec.rows[:, columns] * scale, margin=0.5 if rec.live else 0.1)
                empty = tuple(np.zeros(0) for _ in series)
                handle = self.server.gui.add_uplot(
                    data=empty, series=tuple(series), title=title.format(effort=rec.effort_name),
                    scales={"x": {"time": False, "auto": False, "range": (-self.config.window_s, 0.0)},
                            "y": {"auto": False, "range": y_range}, "clock": {"auto": True}},
                    axes=(uplot.Axis(), uplot.Axis(size=64)), aspect=1.6,
                )  # fmt: skip
                self.plots.append((handle, columns, scale, y_range))
        self.speed_plot = self.plots[0][0] if self.plots else None

    def _build_parameter_panels(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Drive parameters (matched)", expand_by_default=False, order=5):
            self.drive_md = gui.add_markdown(self._history_markdown("drive", ("J", "B", "R", "L")))
        with gui.add_folder("Controller gains", expand_by_default=False, order=6):
            self.gains_md = gui.add_markdown(self._history_markdown("gains", ("kp_i", "ki_i", "lam_i", "kp_s", "ki_s", "lam_s")))

    def _history_markdown(self, kind: str, keys: tuple[str, ...]) -> str:
        """Markdown table of the store's parameter sets of one kind, newest first."""
        if self.store is None:
            return "_No store connected (start with --db URL)._"
        try:
            history = list(self.store.params_history(kind))
        except TwinError as exc:
            return f"_Store unavailable: {exc}_"
        if not history:
            return f"_No {kind} parameter sets stored yet._"
        lines = ["| # | by | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 2)]
        for entry in list(reversed(history))[:8]:
            values = _entry_values(entry)
            cells = [f"{values[k]:.4g}" if isinstance(values.get(k), (int, float)) else "-" for k in keys]
            lines.append(f"| {_entry_field(entry, 'id', '')} | {_entry_field(entry, 'produced_by', '')} | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def writes(self, name: str) -> bool:
        """Whether action ``name`` writes to the store: sending gains always; matching and
        tuning when a store is connected (they save their results there)."""
        return name == "send" or self.store is not None

    def refusal(self, name: str) -> str | None:
        """Why action ``name`` may not run here (None: it may). Checked on the server when
        a click arrives, not only by disabling the button: viser does not enforce
        ``disabled``, and any websocket client can send a click."""
        label = ACTION_LABELS[name]
        if name not in self.actions:
            return f"{label} is not available here" + (" (sending needs a live run followed with --db)" if name == "send" else "")
        if self.writes(name) and not self.config.allow_update:
            return f"{label} writes to the store; start the monitor with --allow-update to allow it"
        return None

    def _build_actions(self) -> None:
        gui = self.server.gui
        hints = {"match": "Identify J, B, R, L of the twin from the recent data",
                 "tune": "Optimize the controller gains on the matched twin (ITAE)",
                 "send": "Send the tuned gains to the physical controller"}  # fmt: skip
        buttons = {}
        with gui.add_folder("Actions", order=7):
            for name, label in ACTION_LABELS.items():
                why = self.refusal(name)
                buttons[name] = gui.add_button(label, disabled=why is not None, hint=f"Disabled: {why}" if why else hints[name],
                                               **({"color": "red"} if name == "send" else {}))  # fmt: skip
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.status_md = gui.add_markdown("_Idle._")
        self.match_button, self.tune_button, self.send_button = buttons["match"], buttons["tune"], buttons["send"]
        self.match_button.on_click(lambda _: self._start_job("match"))
        self.tune_button.on_click(lambda _: self._start_job("tune"))
        self.send_button.on_click(lambda event: self._confirm_send(event))

    def _refuse(self, name: str) -> bool:
        """Show (page and stderr) why ``name`` may not run; True when refused."""
        why = self.refusal(name)
        if why is not None:
            self.status_md.content = f"**Refused:** {why}."
            print(f"servotwin monitor: refused a click on {ACTION_LABELS[name]!r}: {why}", file=sys.stderr, flush=True)
        return why is not None

    def _confirm_send(self, event) -> None:
        """Ask the person who clicked (a modal in their browser) before sending gains."""
        if self._refuse("send"):
            return
        target = event.client.gui if event.client is not None else self.server.gui
        with target.add_modal("Send gains to the physical controller?") as modal:
            target.add_markdown("The new gains take effect on the real drive at once. The twin loop verifies "
                                "the response afterwards and rolls back if it got worse.")  # fmt: skip
            confirm = target.add_button("Send", color="red")
            cancel = target.add_button("Cancel")

        @confirm.on_click
        def _(_) -> None:
            modal.close()
            self._start_job("send")

        @cancel.on_click
        def _(_) -> None:
            modal.close()
            self.status_md.content = "_Send cancelled._"

    def _start_job(self, name: str) -> None:
        """Run an action in a worker thread (one at a time), showing progress; refused
        (nothing runs) when :meth:`refusal` says so."""
        if self._refuse(name):
            return
        if self.job is not None and self.job.is_alive():
            self.status_md.content = f"_Busy: wait for the running job to finish before starting {name}._"
            return
        action = self.actions[name]
        buttons = (self.match_button, self.tune_button, self.send_button)
        enabled = [not b.disabled for b in buttons]
        for b in buttons:
            b.disabled = True
        self.progress.value, self.progress.visible = 0.0, True
        self.status_md.content = f"**{name}**: running…"

        def progress(fraction: float, text: str = "") -> None:
            self.progress.value = float(min(max(fraction, 0.0), 1.0) * 100.0)
            if text:
                self.status_md.content = f"**{name}**: {text}"

        def work() -> None:
            try:
                result = action(progress)
                self.status_md.content = f"**{name}** done. {result or ''}"
            except TwinError as exc:
                self.status_md.content = f"**{name}** failed: {exc}"
            except Exception as exc:  # a bug: show it, keep the monitor alive
                self.status_md.content = f"**{name}** crashed: {type(exc).__name__}: {exc}"
            finally:
                self.progress.visible = False
                for b, was_enabled in zip(buttons, enabled):
                    b.disabled = not was_enabled
                if self.store is not None:
                    self.drive_md.content = self._history_markdown("drive", ("J", "B", "R", "L"))
                    self.gains_md.content = self._history_markdown("gains", ("kp_i", "ki_i", "lam_i", "kp_s", "ki_s", "lam_s"))

        self.job = threading.Thread(target=work, name=f"monitor-{name}", daemon=True)
        self.job.start()

    # ------------------------------------------------------------------ rendering
    def _gap_badge(self) -> str:
        gap = self.gap
        if gap.level == "none":
            text = "no twin data to compare"
        else:
            unit = "A" if self.recording.effort_name == "i_q" else "N m"
            text = f"{gap.rms:.3g} {unit} rms ({100 * gap.ratio:.1f} %)"
        return (
            f'<div id="gap-indicator" data-level="{gap.level}" style="padding:6px 10px;border-radius:6px;'
            f'color:white;font-weight:600;background:{gap.colour}">Gap ({self.recording.effort_name}): {text}</div>'
        )

    def _render_loop(self) -> None:
        """Plots at rate_hz on a fixed schedule (see :func:`next_deadline`); arm poses at
        scene_rate_hz, each half a period after the plots of its frame.

        The half-period offset keeps the two apart on the wire. Sent together (viser
        merges what is queued before its send loop runs, which on a loaded machine it
        often did: 1 plot update in 4), a plot update waits in the page's queue behind
        the pose for the next 3D frame and is drawn one frame later, where the next plot
        update often replaces it unseen. Alone, a plot update is applied on arrival
        whenever no pose is waiting.
        """
        period = 1.0 / self.config.rate_hz
        last = deadline = time.monotonic()
        slow_every = max(1, int(round(self.config.rate_hz / 5.0)))  # gap badge, slider: 5 Hz
        pose_every = max(1, int(round(self.config.rate_hz / min(self.config.scene_rate_hz, self.config.rate_hz))))
        while not self._stop.is_set():
            now = time.monotonic()
            wall_dt, last = now - last, now
            try:
                k = self.frames_sent
                self.render(wall_dt, slow=(k % slow_every == 0), poses=False)
                if k % pose_every == 0 and self._state is not None:
                    self._stop.wait(max(0.0, deadline + 0.5 * period - time.monotonic()))
                    self._pose_arms(self._state)
            except Exception as exc:  # keep serving; show what broke
                if self.server is not None:
                    self.status_md.content = f"_Render error: {type(exc).__name__}: {exc}_"
            now = time.monotonic()
            deadline = next_deadline(deadline, now, period)
            self._stop.wait(max(0.0, deadline - now))

    def render(self, wall_dt: float = 0.0, *, slow: bool = True, poses: bool = True) -> None:
        """Draw the state at the current time: plots, poses (``poses``: at once, after the
        plots), gap and timeline (``slow``). Called by the render thread."""
        rec = self.recording
        if not len(rec.rows):
            return
        if self.playback is not None:
            t = self.playback.advance(wall_dt)
        else:
            t = rec.span[1]
        self._state = state = rec.at(t)
        window = rec.window(t, self.config.window_s)
        # Plots first, flushed as their own message window: the browser applies a window
        # that holds only GUI updates at once, while one with scene updates waits for the
        # next 3D frame (slow with software WebGL), which would hold the plots back too.
        self._update_plots(window, t)
        self.server.flush()
        if poses:
            self._pose_arms(state)
        if slow:
            gap_rows = rec.window(t, GAP_WINDOW_S)
            self.gap = grade_gap(gap_rows[:, COL["effort"]], gap_rows[:, COL["effort_twin"]])
            for handle, content in ((self.gap_html, self._gap_badge()), (self.source_md, self._source_text())):
                if handle.content != content:  # the source is named once a store run is found
                    handle.content = content
            if self.playback is not None:
                self.timeline.value = float(min(max(t, self.timeline.min), self.timeline.max))
        self.current_time = t
        self.frames_sent += 1

    def _pose_arms(self, state: np.ndarray) -> None:
        """Both arms in one message window (they move together); the ghost follows the
        physical arm in joints the twin does not know."""
        with self.server.atomic():
            self.arm.set_joints(state[Q])
            self.ghost.set_joints(np.where(np.isfinite(state[Q_TWIN]), state[Q_TWIN], state[Q]))
        self.server.flush()

    def _update_plots(self, window: np.ndarray, t_now: float) -> None:
        """Send the window's samples (decimated) to the charts, x = t - t_now [s]."""
        while self._retired:
            self._retired.pop().remove()
        if len(window) < 2:
            return  # uPlot fails on a one-point x range ("Invalid array length")
        stride = max(1, int(math.ceil(len(window) / MAX_PLOT_POINTS)))
        w = window[::-1][::stride][::-1]  # decimate, keeping the newest sample
        now = time.monotonic()
        outside = now - self._plots_built > 1.0 and any(_leaves(w[:, c] * s, r) for _, c, s, r in self.plots)
        channels = self.recording.channels()
        if channels != self._plot_channels or outside:
            if "q4_twin" in channels - self._plot_channels:
                self.show_ghost.value = True  # the twin just arrived (e.g. matching): show its ghost
            self._build_plots()  # a series got data (the twin after matching) or left the range
        for handle, columns, scale, _ in self.plots:
            handle.data = (w[:, 0] - t_now, *(w[:, columns] * scale).T, w[:, 0])


def _leaves(values: np.ndarray, y_range: tuple[float, float]) -> bool:
    """Whether any finite value lies outside y_range."""
    finite = values[np.isfinite(values)]
    return bool(finite.size) and (finite.min() < y_range[0] or finite.max() > y_range[1])


def _nice_range(values: np.ndarray, margin: float = 0.1) -> tuple[float, float]:
    """A y range over the finite values plus ``margin`` x their span each side, rounded out to a 1-2-5 step."""
    finite = values[np.isfinite(values)]
    if not finite.size:
        return (-1.0, 1.0)
    lo, hi = float(finite.min()), float(finite.max())
    pad = margin * max(hi - lo, 1e-3 * max(abs(lo), abs(hi)), 1e-6)
    lo, hi = lo - pad, hi + pad
    raw = (hi - lo) / 10.0
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)
    return (math.floor(lo / step) * step, math.ceil(hi / step) * step)


def _entry_values(entry) -> dict:
    values = _entry_field(entry, "values", {})
    return values if isinstance(values, dict) else {}


def _entry_field(entry, name: str, default):
    if isinstance(entry, dict):
        return entry.get(name, default)
    return getattr(entry, name, default)


# ---------------------------------------------------------------------------- assembly
MATCH_SEED = 20230167  # matching from the monitor is seeded: the same data give the same result
MATCH_ITERATIONS = 30
MATCH_WINDOW_S = 20.0
WARM_START_S = 5.0


def replay_twin(log, plant) -> dict[str, np.ndarray]:
    """The twin's closed-loop response on a log's own speed reference and logged gains.

    Args:
        log: ``twin.axislog.AxisLog`` with ``vel_ref`` and a ``controller`` section.
        plant: ``twin.plants.Plant`` of the twin (e.g. the matched one).

    Returns:
        {"vel": motor speed [rad/s], "i_q": [A], "pos": joint angle [rad]} at the log's samples.
    """
    from tuning.match import prepare_replay  # the matcher's own log-to-kernel preparation (one definition)
    from twin.kernel import closed_loop_batch

    rp = prepare_replay(log, plant.speed_scale)
    out = closed_loop_batch(plant.coeffs(), rp.gains, rp.ref, rp.dt, stride=rp.stride)
    n = len(log.t)
    vel = np.full(n, np.nan)
    i_q = np.full(n, np.nan)
    m = min(n, out.speed.shape[1])
    vel[:m] = out.speed[0, :m] / rp.scale
    i_q[:m] = out.i_q[0, :m]
    meta = log.meta
    gear = float(meta.get("gear_ratio", 1.0))
    link_vel = np.nan_to_num(vel) / gear
    t = np.asarray(log.t, dtype=float)
    pos0 = 0.0
    if "pos" in log.columns and np.isfinite(log.columns["pos"][0]):
        pos0 = float(log.columns["pos"][0]) / (gear if meta.get("side", "motor") == "motor" else 1.0)
    pos = pos0 + np.concatenate(([0.0], np.cumsum(0.5 * np.diff(t) * (link_vel[1:] + link_vel[:-1]))))
    return {"vel": vel, "i_q": i_q, "pos": pos}


TUNE_PARTICLES = 40
TUNE_ITERATIONS = 30


@dataclass
class ActionState:
    """What the monitor's actions hand to each other: the matched plant, the tuned gains."""

    plant: object = None  # twin.plants.Plant from the last matching
    gains: object = None  # twin.params.CascadeGains from the last tuning
    run_id: object = None


def _match_action(recording: Recording, log=None, *, store=None, state: ActionState):
    """"Run matching": match J, B, R, L on the log (or the recent live window)."""

    def action(progress) -> str:
        from tuning.match import match_log

        data = log if log is not None else recording.to_axis_log(MATCH_WINDOW_S)
        progress(0.0, f"matching on {len(data.t)} samples…")
        result = match_log(
            data, rng=np.random.default_rng(MATCH_SEED), iterations=MATCH_ITERATIONS, store=store, run_id=state.run_id,
            callback=lambda it, best: progress(it / MATCH_ITERATIONS, f"PSO iteration {it}/{MATCH_ITERATIONS}, cost {best:.4g}"),
        )  # fmt: skip
        state.plant = result.plant or state.plant
        if log is not None and result.plant is not None and result.method == "closed_loop":
            twin = replay_twin(log, result.plant)
            recording.set_twin(twin["vel"], twin["i_q"], twin["pos"], int(log.meta.get("axis", 4)))
        cells = ", ".join(f"{k} = {v:.4g}" for k, v in result.params.items())
        val = result.validation or result.train
        return f"{result.method}: {cells}; held-out nrmse {val.get('nrmse', float('nan')):.3g} ({result.channel})"

    return action


def _tune_action(*, store=None, state: ActionState):
    """"Run tuning": PI-PI gains by ITAE on the matched twin (the axis-4 nominal plant before any match)."""

    def action(progress) -> str:
        from tuning.tune import tune_controller
        from twin.plants import get_plant

        plant = state.plant if state.plant is not None else get_plant("er20c-axis4")
        progress(0.0, f"tuning PI-PI on plant {plant.name!r}…")
        result = tune_controller(
            plant, "pi", particles=TUNE_PARTICLES, iterations=TUNE_ITERATIONS, rng=np.random.default_rng(MATCH_SEED),
            callback=lambda it, best: progress(it / TUNE_ITERATIONS, f"PSO iteration {it}/{TUNE_ITERATIONS}, ITAE {best:.4g}"),
        )  # fmt: skip
        state.gains = result.gains
        if store is not None:
            from twin.standin import gains_to_json

            store.save_params(state.run_id, "gains", gains_to_json(result.gains), produced_by="servotwin monitor (tune)",
                              notes=f"ITAE {result.itae:.4g} on {plant.name}")  # fmt: skip
        m = result.metrics
        return (f"{', '.join(f'{k} = {v:.4g}' for k, v in result.gains.as_dict().items())}; overshoot "
                f"{m.overshoot_pct:.1f} %, settling {m.settling_time_s:.3f} s on {plant.name}")  # fmt: skip

    return action


def _send_action(store, state: ActionState):
    """"Send gains": the twin loop's update protocol (a ``gains`` parameter set + ``update_sent``)."""

    def action(progress) -> str:
        from twin.errors import DataError
        from twin.standin import gains_to_json

        if state.gains is None:
            raise DataError("no tuned gains to send yet; run tuning first")
        if state.run_id is None:
            raise DataError("no live run to send to; the monitor is not following a controller's run")
        values = gains_to_json(state.gains)
        pid = store.save_params(state.run_id, "gains", values, produced_by="servotwin monitor (send)",
                                notes="sent by a person from the monitor")  # fmt: skip
        store.log_event(state.run_id, "update_sent", {"param_id": pid, "gains": values, "kind": state.gains.kind,
                                                      "reason": "manual (monitor)", "rollback": False})  # fmt: skip
        progress(1.0)
        return f"sent as parameter set {pid} (event update_sent on run {state.run_id})"

    return action


def build_monitor(config: MonitorConfig, *, replay: str | None = None, db: str | None = None, urdf=None) -> Monitor:
    """The monitor the CLI serves: a replay, the store's newest run live, or the built-in simulation.

    Args:
        config: Serving options.
        replay: An axis log (NAME.csv / NAME.json / stem), or with ``db`` a run id or name.
        db: Store URL or SQLite path.
        urdf: Arm URDF (default ``models.load_urdf()``).

    Raises:
        twin.errors.LogFormatError: ``replay`` is neither an axis log nor (with ``db``) a run.
        twin.errors.StoreError: the store cannot be opened.
    """
    from pathlib import Path

    from twin.errors import LogFormatError

    store = _open_store(db) if db else None
    state = ActionState()

    def actions(recording: Recording, log=None) -> dict[str, Callable]:
        out = {"match": _match_action(recording, log, store=store, state=state), "tune": _tune_action(store=store, state=state)}
        if store is not None and recording.live:
            out["send"] = _send_action(store, state)
        return out

    if replay is not None:
        stem = Path(replay)
        stem = stem.with_suffix("") if stem.suffix in (".csv", ".json") else stem
        if stem.with_suffix(".csv").is_file():
            from twin.axislog import read_axis_log

            log = read_axis_log(stem)
            recording = recording_from_axis_log(log)
            return Monitor(config, recording, urdf=urdf, store=store, actions=actions(recording, log))
        if store is None:
            raise LogFormatError(f"--replay {replay}: no axis log {stem}.csv found; give an axis log "
                                 "(NAME.csv + NAME.json) or a stored run id/name together with --db URL")
        recording, state.run_id = _recording_from_store(store, replay)
        return Monitor(config, recording, urdf=urdf, store=store, actions=actions(recording))
    if store is not None:
        follower = StoreFollower(store)
        monitor = Monitor(config, follower.recording, urdf=urdf, store=store, sources=(follower,),
                          actions=actions(follower.recording))
        follower.on_run = lambda run_id: setattr(state, "run_id", run_id)
        return monitor
    recording = Recording(title="built-in simulation (MuJoCo arm with a payload the twin does not know)", live=True)
    simulation = DemoArmSimulation(recording)
    # Warm start: the first seconds are simulated before serving, so the plots open full
    # (and their ranges fit the motion); the live stream continues from there.
    recording.append(simulation.step_rows(int(round(WARM_START_S / simulation.dt))))
    return Monitor(config, recording, urdf=urdf, sources=(simulation,), actions=actions(recording))


def _open_store(url: str):
    from twin.store import Store

    return Store(url, create=False)  # the store must exist: the monitor never creates one
