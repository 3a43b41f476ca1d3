"""Assembly: the monitor the CLI serves, on a replay, a store's newest run, or the built-in simulation."""

from __future__ import annotations

from viewer.monitor.actions import ActionState, monitor_actions
from viewer.monitor.app import Monitor
from viewer.monitor.config import MonitorConfig
from viewer.monitor.recording import Recording, recording_from_axis_log
from viewer.monitor.sources import DemoArmSimulation, StoreFollower, recording_from_store

WARM_START_S = 5.0  # simulated before serving, so the built-in simulation's plots open full


def build_monitor(config: MonitorConfig, *, replay: str | None = None, db: str | None = None, urdf=None,
                  machine=None) -> Monitor:
    """The monitor the CLI serves: a replay, the store's newest run live, or the built-in simulation.

    Args:
        config: Serving options.
        replay: An axis log (NAME.csv / NAME.json / stem), or with ``db`` a run id or name.
        db: Store URL or SQLite path.
        machine: Optional machine link (:class:`twin.opcua_client.OpcuaLink`): "Send gains" calls its ApplyGains.
        urdf: Arm URDF (default ``models.load_urdf()``).

    Raises:
        twin.errors.LogFormatError: ``replay`` is neither an axis log nor (with ``db``) a run.
        twin.errors.StoreError: the store cannot be opened.
    """
    from pathlib import Path

    from twin.errors import LogFormatError

    store = _open_store(db) if db else None
    state = ActionState()

    def actions(recording: Recording, log=None) -> dict:
        return monitor_actions(recording, log, store=store, state=state, machine=machine)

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
        recording, state.run_id = recording_from_store(store, replay)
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
    """The existing store at ``url`` (the monitor never creates one)."""
    from twin.store import Store

    return Store(url, create=False)  # the store must exist: the monitor never creates one
