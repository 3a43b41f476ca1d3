"""The live sources that fill a :class:`~viewer.monitor.recording.Recording`, and the stored-run replay.

- :class:`DemoArmSimulation`: the built-in source, the MuJoCo arm as the "physical" robot
  (with a payload the twin does not know) and its twin, simulated in real time;
- :class:`StoreFollower`: follows the newest run of a ``twin.store.Store``;
- :func:`recording_from_store`: a stored run as a replay.

Both live sources append rows from their own daemon thread (``start()`` / ``stop()``).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from twin.errors import TwinError
from viewer.monitor.recording import (COLUMN_INDEX, COLUMNS, JOINT_ANGLES, JOINTS, TWIN_JOINT_ANGLES, Recording,
                                      recording_from_columns)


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
                row[COLUMN_INDEX["vel_ref"]] = dq_target[3] * self.gear
                row[COLUMN_INDEX["vel"]] = phys.qvel[3] * self.gear
                row[COLUMN_INDEX["vel_twin"]] = twin.qvel[3] * self.gear
                row[COLUMN_INDEX["effort"]] = phys.actuator_force[3] / (self.gear * self.kt)
                row[COLUMN_INDEX["effort_twin"]] = twin.actuator_force[3] / (self.gear * self.kt)
                row[JOINT_ANGLES] = phys.qpos[:JOINTS]
                row[TWIN_JOINT_ANGLES] = twin.qpos[:JOINTS]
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


def recording_from_store(store, run: str):
    """A replay of a stored run given its id or name; returns (recording, run id)."""
    from twin.errors import StoreError

    runs = list(store.runs())
    chosen = [r for r in runs if str(entry_field(r, "id", "")) == str(run) or entry_field(r, "name", None) == run]
    if not chosen:
        names = ", ".join(f"{entry_field(r, 'id', '?')}:{entry_field(r, 'name', '')}" for r in runs[-10:]) or "none"
        raise StoreError(f"--replay {run}: no run with that id or name in the store; stored runs (newest 10): {names}")
    entry = chosen[-1]
    run_id = entry_field(entry, "id", None)
    meta = dict(entry_field(entry, "meta", None) or entry_field(entry, "metadata", None) or {})
    t, cols = store.read_samples(run_id, source="physical")
    if len(t) == 0:
        raise StoreError(f"--replay {run}: stored run {run_id} has no physical samples yet")
    t_twin, cols_twin = store.read_samples(run_id, source="twin")
    twin = None
    if len(t_twin) >= 2:
        twin = {k: np.interp(t, t_twin, v, left=np.nan, right=np.nan) for k, v in cols_twin.items()}
    return recording_from_columns(t, cols, meta, title=f"store run {run_id} ({entry_field(entry, 'name', '')})", twin=twin), run_id


def entry_field(entry, name: str, default):
    """A field of a store entry (a dict or an object with attributes), ``default`` when absent."""
    if isinstance(entry, dict):
        return entry.get(name, default)
    return getattr(entry, name, default)
