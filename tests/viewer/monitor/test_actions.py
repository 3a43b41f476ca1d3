"""Tests of viewer.monitor.actions: the twin's replay, sending gains, the write guard
(also against a forged websocket client)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from tests.viewer import browser
from tests.viewer.monitor.common import GEAR, TEST_RATE_HZ, q4_exact, store_with_run
from viewer.monitor import COLUMN_INDEX, Monitor, MonitorConfig, build_monitor, recording_from_columns
from viewer.scene import grade_gap


def test_replayed_twin_reproduces_a_log_of_the_same_plant(tmp_path):
    """The ghost of a replay: the twin's closed loop on the log's reference and gains."""
    from twin.axislog import read_axis_log
    from twin.params import CascadeGains, PIGains
    from twin.plants import get_plant
    from twin.simulate import simulate
    from viewer.monitor import replay_twin

    plant = get_plant("er20c-axis4")
    gains = CascadeGains(PIGains(3.48, 1.5e4), PIGains(0.122, 0.0485), "pi")
    log = read_axis_log(simulate(plant, gains, step_rpm=400.0, duration=0.3).to_axis_log(tmp_path / "step", axis=4, gear_ratio=GEAR))
    twin = replay_twin(log, plant)
    # Same kernel, plant and gains (the log stores them in SI, exact for an SI plant):
    # agreement to rounding, 1e-9 of the 41.9 rad/s step.
    assert np.allclose(twin["vel"], log.columns["vel"], rtol=0, atol=1e-9 * 41.9)
    assert np.allclose(twin["i_q"], log.columns["i_q"], rtol=0, atol=1e-9)
    # The joint angle is the link-side integral of the speed (trapezoid, like the log's pos).
    assert np.allclose(twin["pos"], log.columns["pos"] / GEAR, rtol=0, atol=1e-9)


def test_stored_run_replays_with_its_twin_and_send_writes_the_update_protocol(tmp_path):
    from viewer.monitor import ActionState, send_action
    from twin.params import CascadeGains, PIGains

    store, run_id = store_with_run(tmp_path)
    t = np.arange(0.0, 2.0, 0.01)
    store.append_samples(run_id, t, {"pos": GEAR * q4_exact(t), "vel": np.ones_like(t), "i_q": np.ones_like(t)})
    store.append_samples(run_id, t, {"vel": np.ones_like(t), "i_q": 1.1 * np.ones_like(t)}, source="twin")
    monitor = build_monitor(MonitorConfig(port=0), replay="standin", db=str(store.url))
    rec = monitor.recording
    assert not rec.live and len(rec.rows) == len(t)
    # The twin's i_q (1.1 A vs 1 A): the gap is 0.1 A rms over max(1 A, floor) = 10 % -> amber.
    gap = grade_gap(rec.rows[:, COLUMN_INDEX["effort"]], rec.rows[:, COLUMN_INDEX["effort_twin"]])
    assert gap.ratio == pytest.approx(0.1, rel=1e-9) and gap.level == "amber"

    state = ActionState(gains=CascadeGains(PIGains(10.0, 2000.0), PIGains(0.05, 1.0), "pi"), run_id=run_id)
    assert "update_sent" in send_action(store, state)(lambda *a: None)
    event = store.events(run_id)[-1]
    assert event["kind"] == "update_sent"
    sent = store.params_history("gains", run_id)[-1]
    assert event["payload"]["param_id"] == sent["id"] and sent["values"]["kp_s"] == 0.05


def test_actions_that_write_need_allow_update():
    """Sending always writes; matching and tuning write when a store is connected."""
    rec = recording_from_columns(np.arange(3.0), {"vel": np.zeros(3), "i_q": np.zeros(3)}, {}, title="x")
    actions = {name: (lambda progress: "") for name in ("match", "tune", "send")}
    store = object()  # only its presence matters here
    for config, with_store, refused in (
        (MonitorConfig(), False, {"send"}),  # a replay of a file: matching, tuning write nothing
        (MonitorConfig(), True, {"match", "tune", "send"}),
        (MonitorConfig(allow_update=True), True, set()),
    ):
        monitor = Monitor(config, rec, store=store if with_store else None, actions=actions)
        assert {name for name in actions if monitor.refusal(name)} == refused
        assert all("--allow-update" in monitor.refusal(name) for name in refused)
    assert "not available" in Monitor(MonitorConfig(allow_update=True), rec, actions={}).refusal("send")


async def _forge(port: int, updates: list[tuple[str, dict]]) -> None:
    """Act as a viser client without a browser: the handshake (version subprotocol, the
    first camera message registers the client), then GUI updates as the page sends them
    (a button click is ``{"value": True}``; viser's client checks ``disabled``, its
    server does not)."""
    import asyncio

    import msgspec
    import viser
    import websockets

    camera = {"type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": (2.0, -2.0, 1.5), "fov": 1.0,
              "near": 0.01, "far": 100.0, "image_height": 720, "image_width": 1024, "look_at": (0.0, 0.0, 0.5),
              "up_direction": (0.0, 0.0, 1.0)}  # fmt: skip
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                                  max_size=None) as ws:  # fmt: skip
        await ws.send(msgspec.msgpack.encode(camera))
        for uuid, update in updates:
            await ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": update}))
        await asyncio.sleep(0.5)  # let the server read them before the connection closes


def test_forged_clicks_on_writing_actions_are_refused_on_the_server(tmp_path, capsys):
    """A websocket client clicks the disabled Run matching / Run tuning / Send gains of a
    monitor following a store without --allow-update: no job starts, nothing is written,
    the page and stderr say why. A checkbox toggled in the same connection shows that
    the forged messages do reach the server's callbacks."""
    import asyncio

    store, run_id = store_with_run(tmp_path)
    t = np.arange(0.0, 2.0, 0.01)
    store.append_samples(run_id, t, {"pos": GEAR * q4_exact(t), "vel": np.ones_like(t), "i_q": np.ones_like(t)})
    monitor = build_monitor(MonitorConfig(port=0, rate_hz=TEST_RATE_HZ), db=str(store.url))
    assert set(monitor.actions) == {"match", "tune", "send"}  # all three exist here (a live run with a store)
    monitor.start()
    try:
        buttons = (monitor.match_button, monitor.tune_button, monitor.send_button)
        assert all(b.disabled for b in buttons)
        clicks = [(b._impl.uuid, {"value": True}) for b in buttons]
        asyncio.run(_forge(monitor.port, [*clicks, (monitor.show_arm._impl.uuid, {"value": False})]))
        err = ""

        def handled() -> bool:
            nonlocal err
            err += capsys.readouterr().err
            return not monitor.arm.visible and err.count("servotwin monitor: refused a click") == 3

        assert browser.wait_until(handled, timeout_s=20), err
        for label in ("Run matching", "Run tuning", "Send gains"):
            assert f"refused a click on '{label}': {label} writes to the store; start the monitor with --allow-update" in err
        assert monitor.status_md.content.startswith("**Refused:**") and "--allow-update" in monitor.status_md.content
        assert monitor.job is None  # no worker thread was ever started
    finally:
        monitor.stop()
    assert store.params_history("drive") == [] and store.params_history("gains") == [] and store.events() == []
