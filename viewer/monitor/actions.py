"""The monitor's actions: "Run matching", "Run tuning", "Send gains", and the write guard.

Each action is a function ``action(progress) -> str`` the monitor runs in a worker thread
(``progress(fraction, text)`` updates its bar; the string is a short markdown result).
They share an :class:`ActionState` (the matched plant, the tuned gains, the live run).
:func:`refusal` is the server-side guard: an action that writes to the store
(:func:`writes`) runs only with ``allow_update``, whatever a client sends.

The only module of :mod:`viewer.monitor` that imports :mod:`tuning` (inside the actions,
so the monitor starts without it).
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass

import numpy as np

from viewer.monitor.recording import Recording

ACTION_LABELS = {"match": "Run matching", "tune": "Run tuning", "send": "Send gains"}
MATCH_SEED = 20230167  # matching from the monitor is seeded: the same data give the same result
MATCH_ITERATIONS = 30
MATCH_WINDOW_S = 20.0
TUNE_PARTICLES = 40
TUNE_ITERATIONS = 30


def writes(name: str, store) -> bool:
    """Whether action ``name`` writes to the store: sending gains always; matching and
    tuning when a store is connected (they save their results there)."""
    return name == "send" or store is not None


def refusal(name: str, *, available: Collection[str], store, allow_update: bool) -> str | None:
    """Why action ``name`` may not run (None: it may).

    Checked on the server when a click arrives, not only by disabling the button: viser
    does not enforce ``disabled``, and any websocket client can send a click.

    Args:
        name: "match", "tune" or "send".
        available: The actions this monitor has.
        store: The connected ``twin.store.Store`` or None.
        allow_update: The monitor was started with ``--allow-update``.
    """
    label = ACTION_LABELS[name]
    if name not in available:
        return f"{label} is not available here" + (" (sending needs a live run followed with --db)" if name == "send" else "")
    if writes(name, store) and not allow_update:
        return f"{label} writes to the store; start the monitor with --allow-update to allow it"
    return None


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
    out = closed_loop_batch(plant.coeffs(), rp.gains, rp.ref, rp.dt, stride=rp.stride, structure=rp.structure)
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



@dataclass
class ActionState:
    """What the monitor's actions hand to each other: the matched plant, the tuned gains."""

    plant: object = None  # twin.plants.Plant from the last matching
    gains: object = None  # twin.params.CascadeGains from the last tuning
    run_id: object = None


def match_action(recording: Recording, log=None, *, store=None, state: ActionState):
    """"Run matching": match J, B, R, L on the log (or the recent live window); with a log, the
    matched twin's replay fills the recording's twin columns."""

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


def tune_action(*, store=None, state: ActionState):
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


def send_action(store, state: ActionState, machine=None):
    """"Send gains": the twin loop's update protocol (a ``gains`` parameter set + ``update_sent``); with a
    machine link (:class:`twin.opcua_client.OpcuaLink`) the gains go only through its ApplyGains method."""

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
        sent = {"param_id": pid, "gains": values, "kind": state.gains.kind, "reason": "manual (monitor)",
                "rollback": False}
        if machine is not None:
            accepted, status = machine.apply_gains(pid, state.gains)
            store.log_event(state.run_id, "update_sent", {**sent, "via": "opcua", "accepted": accepted, "status": status})
            progress(1.0)
            if not accepted:
                raise DataError(f"ApplyGains {pid} not accepted by the machine: {status}")
            return f"parameter set {pid} sent by OPC UA ApplyGains: {status}"
        store.log_event(state.run_id, "update_sent", sent)
        progress(1.0)
        return f"sent as parameter set {pid} (event update_sent on run {state.run_id})"

    return action



def monitor_actions(recording: Recording, log=None, *, store=None, state: ActionState,
                    machine=None) -> dict[str, Callable]:
    """The actions of a monitor on ``recording`` (``log``: the axis log it replays, if any):
    matching and tuning always, sending gains with a store on a live run (through ``machine``'s
    ApplyGains when given)."""
    out = {"match": match_action(recording, log, store=store, state=state), "tune": tune_action(store=store, state=state)}
    if store is not None and recording.live:
        out["send"] = send_action(store, state, machine)
    return out
