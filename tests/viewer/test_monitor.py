"""Tests of the browser monitor: pure parts directly, the page in a real headless Chromium.

The browser tests start the monitor in-process on a free port, load the page in Debian's
Chromium (tests/viewer/browser.py), and check what a person would see: the three.js
canvas, the arm drawn (pixels change when the server hides it), controls that reach the
server, the replayed joint angle in the browser's scene graph, no console errors, no
request to another host, and a free port after shutdown. The CLI tests run
``servotwin monitor`` as a subprocess (port in use -> exit 2; SIGTERM -> clean exit).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from tests.viewer import browser
from twin.errors import ParameterError
from viewer.monitor import (
    COLUMN_INDEX,
    COLUMNS,
    JOINT_ANGLES,
    TWIN_JOINT_ANGLES,
    PLOT_CLOCK_LABEL,
    LOW_PIXEL_RATIO,
    DemoArmSimulation,
    Monitor,
    MonitorConfig,
    Playback,
    PortInUseError,
    Recording,
    build_monitor,
    check_port_free,
    next_deadline,
    recording_from_columns,
)
from viewer.scene import GAP_AMBER_BELOW, GAP_GREEN_BELOW, grade_gap

REPO = Path(__file__).resolve().parents[2]
GEAR = 80.0
AMPLITUDE = 0.8  # replay log: joint-4 angle q4(t) = AMPLITUDE sin(2 pi F t) [rad]
F = 0.5  # [Hz]
DT = 1e-3  # [s]
# The page renders WebGL in software on 2 shared cores: tests update it at 10 Hz (the
# 40 Hz default is measured by bench/bench_monitor.py) so the browser stays responsive.
TEST_RATE_HZ = 10.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_is_free(port: int) -> bool:
    try:
        check_port_free("127.0.0.1", port)
        return True
    except PortInUseError:
        return False


def q4_exact(t):
    return AMPLITUDE * np.sin(2 * np.pi * F * t)


@pytest.fixture(scope="module")
def replay_log(tmp_path_factory) -> Path:
    """An axis log of joint 4 with a known motion (motor-side pos and vel, i_q)."""
    from twin.axislog import write_axis_log

    t = np.arange(0.0, 4.0, DT)
    q4 = q4_exact(t)
    columns = {
        "pos": GEAR * q4,
        "vel": GEAR * AMPLITUDE * 2 * np.pi * F * np.cos(2 * np.pi * F * t),
        "i_q": 2.0 * np.sin(2 * np.pi * F * t + 0.3),
    }
    meta = {"joint_type": "revolute", "side": "motor", "axis": 4, "gear_ratio": GEAR,
            "motor": {"kt": 0.58}, "source": "test: known sinusoid"}  # fmt: skip
    stem = tmp_path_factory.mktemp("replay") / "sine_axis4"
    return write_axis_log(t, stem, meta, columns=columns)


# ----------------------------------------------------------------------------- pure parts


def test_gap_grade_matches_its_definition():
    t = np.linspace(0.0, 1.0, 1001)
    measured = 2.0 * np.sin(2 * np.pi * 5 * t)
    gap = grade_gap(measured, measured + 0.1)
    # rms of a constant 0.1 A offset is 0.1 A; rms of 2 sin over whole periods is sqrt(2) A
    # (1001 samples incl. both ends: the extra endpoint changes it by < 1e-3 relative).
    assert gap.rms == pytest.approx(0.1, rel=1e-12)
    assert gap.ratio == pytest.approx(0.1 / math.sqrt(2.0), rel=1e-3)
    assert gap.level == "green"
    assert grade_gap(measured, 1.2 * measured).level == "amber"  # ratio 0.2 exactly, between 0.10 and 0.25
    assert grade_gap(measured, 0.5 * measured).level == "red"  # ratio 0.5
    # Near standstill the floor (0.5 A) is the denominator: 0.1 A error -> 0.2 -> amber.
    still = np.zeros(50)
    assert grade_gap(still, still + 0.1).ratio == pytest.approx(0.2, rel=1e-12)
    assert grade_gap(still * np.nan, still).level == "none"
    assert GAP_GREEN_BELOW < GAP_AMBER_BELOW


def test_recording_maps_axis_log_columns_and_interpolates():
    t = np.arange(0.0, 1.0, 0.01)
    pos_link = 0.3 * t
    rec = recording_from_columns(t, {"pos": pos_link, "vel": np.full_like(t, 0.3), "effort": np.ones_like(t)},
                                 {"side": "link", "gear_ratio": GEAR, "axis": 4}, title="ramp")  # fmt: skip
    assert rec.effort_name == "effort" and rec.speed_unit == "rpm"
    # Link-side speed is shown on the motor side: x gear ratio (exact in binary for 0.3*80 up to 1 ulp).
    assert np.allclose(rec.rows[:, COLUMN_INDEX["vel"]], 0.3 * GEAR, rtol=1e-15)
    assert np.array_equal(rec.rows[:, JOINT_ANGLES][:, 3], pos_link)  # link-side pos is the joint angle
    assert np.all(rec.rows[:, JOINT_ANGLES][:, [0, 1, 2, 4, 5]] == 0.0)
    assert np.isnan(rec.rows[:, COLUMN_INDEX["vel_twin"]]).all()  # no twin given
    # Linear interpolation of a linear signal is exact up to rounding.
    assert rec.at(0.505)[JOINT_ANGLES][3] == pytest.approx(0.3 * 0.505, abs=1e-15)
    assert rec.window(0.5, 0.1)[:, 0] == pytest.approx(np.arange(0.40, 0.505, 0.01), abs=1e-12)

    motor = recording_from_columns(t, {"pos": GEAR * pos_link, "i_q": t}, {"side": "motor", "gear_ratio": GEAR},
                                   title="motor side")  # fmt: skip
    assert np.allclose(motor.rows[:, JOINT_ANGLES][:, 3], pos_link, rtol=1e-15, atol=1e-17)  # divided by the ratio
    from twin.errors import LogFormatError

    with pytest.raises(LogFormatError, match="gear_ratio"):
        recording_from_columns(t, {"pos": pos_link, "i_q": t}, {"side": "motor"}, title="no ratio")


def test_live_recording_appends_in_place_and_keeps_a_bounded_span():
    rec = Recording(title="live", live=True, keep_s=1.0)
    t = np.arange(0.0, 3.0, 0.01)
    rows = np.full((len(t), len(COLUMNS)), np.nan)
    rows[:, 0] = t
    held = None
    for start in range(0, len(t), 7):
        rec.append(rows[start : start + 7])
        if start == 70:
            held = rec.rows  # a reader's view stays what it was while appends go on
            held_copy = held.copy()
    assert np.array_equal(held, held_copy, equal_nan=True)
    kept = rec.rows[:, 0]
    assert kept[-1] == t[-1] and np.all(np.diff(kept) > 0)
    assert 1.0 - 0.01 <= kept[-1] - kept[0] <= 1.25  # trimmed to keep_s once it exceeds 1.25 keep_s


def test_playback_clock_advances_loops_and_seeks():
    clock = Playback(1.0, 3.0)
    assert clock.advance(0.5) == pytest.approx(1.5)
    clock.speed = 2.0
    assert clock.advance(0.5) == pytest.approx(2.5)
    assert clock.advance(0.5) == pytest.approx(1.0)  # past the end: back to the start
    clock.playing = False
    assert clock.advance(10.0) == pytest.approx(1.0)
    clock.seek(99.0)
    assert clock.position == 3.0  # clipped to the timeline


def test_config_rejects_out_of_range_values():
    with pytest.raises(ParameterError, match="port"):
        MonitorConfig(port=70000)
    with pytest.raises(ParameterError, match="rate_hz"):
        MonitorConfig(rate_hz=0.0)
    with pytest.raises(ParameterError, match="pixel_ratio"):
        MonitorConfig(pixel_ratio=0.0)
    with pytest.raises(ParameterError, match="mesh_tolerance_m"):
        MonitorConfig(mesh_tolerance_m=0.0)  # 0 is spelled None (full meshes)


def test_render_schedule_keeps_its_rate_when_wake_ups_are_late():
    """Deadlines are k x period: late wake-ups shorten the next wait, they do not add up."""
    period = 0.025
    rng = np.random.default_rng(7)
    deadline = clock = 0.0
    wakes = []
    for _ in range(400):
        clock = max(clock, deadline) + rng.uniform(0.0, 0.8 * period)  # woken late, then the frame's work
        wakes.append(clock)
        deadline = next_deadline(deadline, clock, period)
    # 400 frames in 400 periods plus at most the last lateness (< 1 period): exact schedule,
    # whereas sleeping a full period after each frame would take ~1.4 x as long here.
    assert wakes[-1] == pytest.approx(399 * period, abs=period)
    # A stall of several periods restarts the schedule at once (no burst of catch-up frames).
    assert next_deadline(0.0, 10 * period, period) == 10 * period
    assert next_deadline(0.0, 1.5 * period, period) == period  # less than a period behind: keep the schedule


def test_arm_meshes_get_matte_materials_of_their_own_colour():
    """glTF's default material is fully metallic (black without an environment map): the
    monitor gives each link a non-metallic material of the link's own colour instead."""
    import models

    from viewer.scene import matte_materials

    urdf = models.load_urdf()
    colours = {name: mesh.visual.main_color.copy() for name, mesh in urdf.scene.geometry.items()}
    matte_materials(urdf)
    for name, mesh in urdf.scene.geometry.items():
        material = mesh.visual.material
        assert material.metallicFactor == 0.0
        np.testing.assert_array_equal(material.baseColorFactor, colours[name])  # exact: the same uint8 RGBA
        gltf_material = _glb_json(mesh.export(file_type="glb"))["materials"][0]["pbrMetallicRoughness"]
        assert gltf_material["metallicFactor"] == 0.0  # what viser sends to the browser


def test_display_meshes_stay_close_to_the_model_with_a_third_of_the_triangles():
    """simplify_meshes against the model's own meshes (the truth): distances sampled both
    ways, closed solids, colours kept."""
    import trimesh

    import models
    from viewer.scene import DISPLAY_TOLERANCE_M, simplify_meshes

    urdf = models.load_urdf()
    full = {name: mesh.copy() for name, mesh in urdf.scene.geometry.items()}
    assert simplify_meshes(urdf, DISPLAY_TOLERANCE_M)
    n_full = sum(len(m.faces) for m in full.values())
    n_display = sum(len(m.faces) for m in urdf.scene.geometry.values())
    assert n_display < 0.4 * n_full  # 4742 -> 1614 triangles for this arm
    for name, mesh in urdf.scene.geometry.items():
        truth = full[name]
        assert mesh.is_watertight
        np.testing.assert_array_equal(mesh.visual.main_color, truth.visual.main_color)  # the link's uint8 RGBA
        for a, b in ((mesh, truth), (truth, mesh)):  # each surface's points to the other surface
            points, _ = trimesh.sample.sample_surface_even(a, 5000, seed=3)
            distance = trimesh.proximity.closest_point(b, points)[1]
            # manifold3d bounds each edge collapse by the tolerance; collapses next to each
            # other can add up (1.41 x measured on this arm): 2 x is the bound we accept.
            assert distance.max() < 2.0 * DISPLAY_TOLERANCE_M, name
    with pytest.raises(ValueError, match="tolerance_m"):
        simplify_meshes(urdf, 0.0)


def test_arm_sends_a_pose_only_when_a_joint_moved_visibly():
    """Poses within POSE_TOLERANCE_RAD of the drawn one are not sent (no 3D frame for nothing)."""
    import viser

    import models
    from viewer.scene import POSE_TOLERANCE_RAD, ArmView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        arm = ArmView(server, models.load_urdf(), "/arm")
        sent = []
        send = arm._send
        arm._send = lambda q: (sent.append(np.array(q)), send(q))
        q = np.zeros(len(arm.joint_names))
        arm.set_joints(q + 0.5 * POSE_TOLERANCE_RAD)  # below the tolerance: nothing sent
        arm.set_joints(q)  # unchanged: nothing sent
        step = q.copy()
        step[3] = 2.0 * POSE_TOLERANCE_RAD
        arm.set_joints(step)  # one joint moved by more: sent
        arm.set_joints(np.full_like(q, np.nan))  # NaN keeps every joint: nothing sent
        assert len(sent) == 1 and np.array_equal(sent[0], step) and np.array_equal(arm.q, step)
    finally:
        server.stop()


def test_arm_pose_is_the_urdf_forward_kinematics():
    """ArmView sets each joint frame's rotation itself: it must equal yourdfpy's transform
    of that joint (origin rotated about the axis by q) for any pose."""
    import viser
    from viser import transforms as tf

    import models
    from viewer.scene import ArmView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        urdf = models.load_urdf()
        arm = ArmView(server, urdf, "/arm")
        assert arm._joints is not None  # every ER20C joint is revolute: the direct path is used
        joints = {j.name: j for j in urdf.robot.joints}
        for q in np.random.default_rng(11).uniform(-3.0, 3.0, size=(5, len(arm.joint_names))):
            arm.set_joints(q)
            urdf.update_cfg(q)
            for frame, _, _, k in arm._joints:
                joint = joints[arm.joint_names[k]]
                truth = tf.SO3.from_matrix(urdf.get_transform(joint.child, joint.parent)[:3, :3]).wxyz
                # q and -q are the same rotation; 1e-12: float64 round-off of a product of unit quaternions
                assert min(np.abs(frame.wxyz - truth).max(), np.abs(frame.wxyz + truth).max()) < 1e-12
    finally:
        server.stop()


def _glb_json(glb: bytes) -> dict:
    """The JSON chunk of a binary glTF (12-byte header, then chunk length, type, data)."""
    import json
    import struct

    (length,) = struct.unpack("<I", glb[12:16])
    return json.loads(glb[20 : 20 + length])


def test_port_in_use_is_detected_before_serving():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(PortInUseError, match=f"port {port} on 127.0.0.1 is already in use"):
            check_port_free("127.0.0.1", port)
    assert port_is_free(port)


def test_viser_moving_to_another_port_is_detected(monkeypatch):
    """Without our own probe viser silently takes the next port: the monitor refuses that."""
    import viewer.monitor.app as monitor_app

    monkeypatch.setattr(monitor_app, "check_port_free", lambda host, port: None)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        rec = recording_from_columns(np.arange(3.0), {"vel": np.zeros(3), "i_q": np.zeros(3)}, {}, title="x")
        with pytest.raises(PortInUseError, match="viser moved to"):
            Monitor(MonitorConfig(port=port), rec).start()
    assert port_is_free(port + 1)  # the server viser opened on the next port was stopped again


def test_demo_simulation_reports_consistent_axis4_signals():
    rec = Recording(title="demo", live=True)
    sim = DemoArmSimulation(rec)
    rows = sim.step_rows(3000)  # 3 s of simulated time, no thread
    assert rows.shape[1] == len(COLUMNS) and len(rows) == 3000 // sim.record_every
    # The reference is the derivative of the joint-4 target (x gear): central difference
    # of the analytic target, step 1e-6 s -> truncation error ~1e-9 relative.
    t = 2.5
    h = 1e-6
    fd = (sim.target(t + h)[0][3] - sim.target(t - h)[0][3]) / (2 * h)
    assert sim.target(t)[1][3] == pytest.approx(fd, rel=1e-6, abs=1e-9)
    late = rows[rows[:, 0] > 1.0]
    # The position servos track: the physical speed follows the reference within 20 % of
    # its peak (servo bandwidth 6 Hz vs motion at 0.23 Hz: small lag, plus the payload).
    peak = np.abs(late[:, COLUMN_INDEX["vel_ref"]]).max()
    assert np.abs(late[:, COLUMN_INDEX["vel"]] - late[:, COLUMN_INDEX["vel_ref"]]).max() < 0.2 * peak
    # The unknown payload and friction make a visible effort gap (the point of the demo).
    assert grade_gap(late[:, COLUMN_INDEX["effort"]], late[:, COLUMN_INDEX["effort_twin"]]).level in ("amber", "red")
    assert not np.allclose(late[:, JOINT_ANGLES], late[:, TWIN_JOINT_ANGLES])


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


def _store_with_run(tmp_path):
    from twin.store import Store

    store = Store(f"sqlite:///{tmp_path / 'monitor.sqlite'}")
    meta = {"joint_type": "revolute", "side": "motor", "axis": 4, "gear_ratio": GEAR, "motor": {"kt": 0.58}}
    run_id = store.create_run("standin", "live", meta)
    return store, run_id


def test_store_follower_shows_new_samples_and_fills_the_twin_later(tmp_path):
    from viewer.monitor import StoreFollower

    store, run_id = _store_with_run(tmp_path)
    t = np.arange(0.0, 1.0, DT)
    q4 = q4_exact(t)
    store.append_samples(run_id, t, {"pos": GEAR * q4, "vel": np.gradient(GEAR * q4, t), "i_q": np.sin(t)})
    follower = StoreFollower(store)
    assert follower.poll() == len(t)
    rec = follower.recording
    assert f"store run {run_id}" in rec.title
    assert np.array_equal(rec.rows[:, 0], t)
    # pos on the motor side / gear ratio is the joint angle (exact up to one rounding).
    assert np.allclose(rec.rows[:, JOINT_ANGLES][:, 3], q4, rtol=1e-15, atol=1e-16)
    assert np.isnan(rec.rows[:, COLUMN_INDEX["vel_twin"]]).all()
    assert follower.poll() == 0  # nothing new: nothing read twice

    # The twin loop writes its samples for the first half later: they fill those rows.
    half = t[t < 0.5]
    store.append_samples(run_id, half, {"vel": np.full_like(half, 3.0), "i_q": np.full_like(half, 0.25)}, source="twin")
    t2 = np.arange(1.0, 1.5, DT)
    store.append_samples(run_id, t2, {"pos": GEAR * q4_exact(t2), "vel": np.zeros_like(t2), "i_q": np.zeros_like(t2)})
    assert follower.poll() == len(t2)
    twin_vel = rec.rows[:, COLUMN_INDEX["vel_twin"]]
    inside = rec.rows[:, 0] <= half[-1]
    assert np.all(twin_vel[inside] == 3.0) and np.isnan(twin_vel[~inside]).all()
    assert {"vel_twin", "effort_twin"} <= rec.channels()


def test_stored_run_replays_with_its_twin_and_send_writes_the_update_protocol(tmp_path):
    from viewer.monitor import ActionState, send_action
    from twin.params import CascadeGains, PIGains

    store, run_id = _store_with_run(tmp_path)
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

    store, run_id = _store_with_run(tmp_path)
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


def test_monitor_is_sharp_by_default_and_says_so(replay_log):
    """No fixedDpr in the URL by default (the browser's own resolution); the low-resolution
    mode is asked for, carried in the URL, and the page names the one in use."""
    for ratio, option in ((None, ""), (0.3, "?fixedDpr=0.3")):
        monitor = build_monitor(MonitorConfig(port=0, rate_hz=TEST_RATE_HZ, pixel_ratio=ratio), replay=str(replay_log))
        monitor.start()
        try:
            assert monitor.url == f"http://127.0.0.1:{monitor.port}/{option}"
            text = monitor.resolution_html.content
            if ratio is None:
                assert "browser's own resolution; it drops to 0.3 x if this page draws fewer than 20 frames/s" in text
            else:
                assert "0.3 x resolution" in text and "without --pixel-ratio" in text
        finally:
            monitor.stop()
    assert MonitorConfig().pixel_ratio is None
    with pytest.raises(ParameterError, match="min_fps"):
        MonitorConfig(min_fps=-1.0)


# ----------------------------------------------------------------------------- CLI


def _monitor_process(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.Popen([sys.executable, "-m", "servotwin.cli", "monitor", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


def test_cli_port_in_use_exits_2_with_a_clear_message():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = _monitor_process("--port", str(port))
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert f"port {port} on 127.0.0.1 is already in use" in err and "--port" in err



def test_cli_mesh_tolerance_out_of_range_exits_2_before_serving():
    proc = _monitor_process("--port", "0", "--mesh-tolerance", "100")  # 100 mm: above the 50 mm bound
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert "mesh_tolerance_m" in err and "out of range" in err
    assert "http://" not in out  # refused before any server was started

def test_cli_host_beyond_loopback_warns_with_the_real_addresses(replay_log):
    """--host 0.0.0.0: the URLs of the real addresses on stdout, a warning naming them on
    stderr, and the page is served at a non-loopback address (when the machine has one)."""
    from viewer.monitor import listen_addresses

    addresses = listen_addresses("0.0.0.0")
    outside = [a for a in addresses if a != "127.0.0.1"]
    proc = _monitor_process("--host", "0.0.0.0", "--port", "0", "--replay", str(replay_log))
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "serving" not in line and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()
        port = int(line.rsplit(":", 1)[1].strip(" /\n"))  # the last URL is 127.0.0.1's (loopback last)
        for address in addresses:
            assert f"http://{address}:{port}/" in line
        if outside:
            with urllib.request.urlopen(f"http://{outside[0]}:{port}/", timeout=10) as page:
                assert page.status == 200
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    warnings = [w for w in err.splitlines() if "warning" in w]
    if not outside:  # a machine with loopback only: nothing is reachable from outside
        assert warnings == [], err
        return
    assert len(warnings) == 1 and f"at {', '.join(addresses)}:" in warnings[0] and "--host 127.0.0.1" in warnings[0], err


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_cli_serves_then_stops_cleanly_on_signal(sig):
    port = free_port()
    proc = _monitor_process("--port", str(port))
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "serving" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line  # the real URL is printed
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as page:
            assert page.status == 200
        proc.send_signal(sig)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read()
    assert proc.returncode == 0, err
    assert "warning" not in err  # 127.0.0.1 (the default) is this machine only
    assert port_is_free(port)


# ----------------------------------------------------------------------------- browser


@pytest.fixture(scope="module")
def chromium():
    with browser.chromium(width=1024, height=720) as context:
        yield context


CANVAS_WIDTHS = "() => { const c = window.__viserMutable.canvas; return [c.width, c.getBoundingClientRect().width]; }"


def _canvas(image: np.ndarray) -> np.ndarray:
    """The 3D view left of the control panel (the panel's plots are excluded)."""
    return image[:, :600]


@pytest.mark.browser
@pytest.mark.slow
def test_replay_in_browser_draws_the_logged_motion(chromium, replay_log):
    import models
    from scipy.spatial.transform import Rotation

    urdf = models.load_urdf()
    sent = []

    def send(progress) -> str:  # stands in for the twin loop's gain update (not written yet)
        progress(1.0, "sent")
        sent.append(time.monotonic())
        return "gains sent"

    # The low-resolution mode (the pixel counts below are for it).
    config = MonitorConfig(port=0, rate_hz=TEST_RATE_HZ, allow_update=True, pixel_ratio=LOW_PIXEL_RATIO)
    monitor = build_monitor(config, replay=str(replay_log), urdf=urdf)
    monitor.actions["send"] = send
    monitor.start()
    port = monitor.port
    try:
        assert monitor.url.endswith(f"/?fixedDpr={LOW_PIXEL_RATIO:g}")
        page, record = browser.open_page(chromium, monitor.url)
        joint4_node = monitor.arm.node_names["joint_4"]
        browser.wait_for_node(page, joint4_node)
        # viser read the option: the WebGL canvas is drawn at pixel_ratio x its CSS size.
        width, css_width = page.evaluate(CANVAS_WIDTHS)
        assert width == pytest.approx(LOW_PIXEL_RATIO * css_width, abs=1.0)  # rounded to whole pixels

        # A control in the browser reaches the server: Pause stops the replay clock.
        page.get_by_role("button", name="Pause").click()
        assert browser.wait_until(lambda: not monitor.playback.playing)

        # Seek to a chosen time; the server poses joint 4 as the log says there.
        t_star = 1.2345
        monitor.playback.seek(t_star)
        assert browser.wait_until(lambda: abs(monitor.current_time - t_star) < 1e-12)
        time.sleep(3.0 / monitor.config.rate_hz)
        # Linear interpolation between 1 ms samples of 0.8 sin(pi t): error <= dt^2/8 max|q''|
        # = 1e-6/8 * 0.8 pi^2 ~ 1e-6 rad.
        assert monitor.arm.q[3] == pytest.approx(q4_exact(t_star), abs=2e-6)

        # The browser's scene node of link_4 has the joint's rotation: origin x Rot(axis, q).
        joint = urdf.joint_map["joint_4"]
        expected = Rotation.from_matrix(joint.origin[:3, :3]) * Rotation.from_rotvec(np.asarray(joint.axis) * q4_exact(t_star))
        x, y, z, w = expected.as_quat()
        expected_wxyz = np.array([w, x, y, z])

        def browser_matches() -> bool:
            got = browser.node_local_wxyz(page, joint4_node)
            return min(np.abs(got - expected_wxyz).max(), np.abs(got + expected_wxyz).max()) < 1e-5

        # three.js holds float64 quaternions from float32/float64 wire data; 1e-5 covers
        # float32 rounding (6e-8) of the message and the 2e-6 rad interpolation error.
        assert browser.wait_until(browser_matches, timeout_s=10), browser.node_local_wxyz(page, joint4_node)

        # The arm is drawn: hiding it (server side) changes many pixels of the 3D view.
        shown = _canvas(browser.screenshot(page))
        shown_again = _canvas(browser.screenshot(page))
        still = browser.changed_pixels(shown, shown_again)
        monitor.arm.visible = False
        monitor.ghost.visible = False
        hidden = _canvas(browser.screenshot(page, settle_s=1.0))
        gone = browser.changed_pixels(shown, hidden)
        # The arm covers several % of the 600x720 view; a paused scene is static (few pixels).
        assert gone > 5000 and still < 500, (gone, still)
        Path("/tmp/servotwin-monitor-replay.png").write_bytes(page.screenshot())
        monitor.arm.visible = True
        # ... and moving it changes them too: seek to where q4 differs by 1.3 rad. Axis 4
        # rolls the (nearly round) forearm, so only the wrist and flange change: ~1000 px.
        monitor.playback.seek(0.5)
        moved = _canvas(browser.screenshot(page, settle_s=1.0))
        assert browser.changed_pixels(shown, moved) > 300

        # Sending gains (allowed here) asks first, in a modal; Cancel sends nothing.
        assert not monitor.send_button.disabled
        page.get_by_role("button", name="Send gains").click()
        page.get_by_text("Send gains to the physical controller?").wait_for(timeout=20000)
        page.get_by_role("button", name="Cancel").click()
        assert browser.wait_until(lambda: "cancelled" in monitor.status_md.content)
        assert sent == []
        page.get_by_role("button", name="Send gains").click()
        page.get_by_role("button", name="Send", exact=True).click()
        assert browser.wait_until(lambda: len(sent) == 1 and "done" in monitor.status_md.content, timeout_s=20)

        assert record.console_errors() == []
        assert record.outside_requests() == []
        page.close()
    finally:
        monitor.stop()
    assert port_is_free(port)


@pytest.mark.browser
@pytest.mark.slow
def test_live_demo_in_browser_plots_and_obeys_controls(chromium):
    monitor = build_monitor(MonitorConfig(port=0, rate_hz=TEST_RATE_HZ, min_fps=0.0))  # the browser's own, never lowered
    monitor.start()
    port = monitor.port
    try:
        assert "fixedDpr" not in monitor.url  # sharp by default
        page, record = browser.open_page(chromium, monitor.url)
        browser.wait_for_node(page, monitor.arm.node_names["joint_4"])
        # The browser's own resolution: devicePixelRatio x the CSS size, which viser's
        # adaptive resolution lowers to 0.75 x while frames are slow (as in software WebGL).
        width, css_width = page.evaluate(CANVAS_WIDTHS)
        dpr = page.evaluate("() => window.devicePixelRatio")
        assert 0.75 * dpr * css_width - 1.0 <= width <= dpr * css_width + 1.0  # whole pixels
        page.get_by_text("3D view at the browser's own resolution (--min-fps 0)").wait_for(timeout=20000)  # says which
        # The newest absolute sample time: the last point of the hidden clock series.
        last_x = ("(u) => { const r = window.__viserTestpoints && window.__viserTestpoints.uplots"
                  " && window.__viserTestpoints.uplots[u]; if (!r) return null;"
                  " const d = r.chart.data[r.chart.data.length - 1]; return d.length ? d[d.length - 1] : null; }")  # fmt: skip

        def newest_plotted() -> float | None:  # the chart may be rebuilt (new uuid) as its range grows
            return page.evaluate(last_x, monitor.speed_plot._impl.uuid)

        assert browser.wait_until(lambda: newest_plotted() is not None, timeout_s=30)
        first = newest_plotted()
        # The live plot in the browser moves on with the simulation (by 0.5 s of data).
        assert browser.wait_until(lambda: (newest_plotted() or 0.0) > first + 0.5, timeout_s=30)

        # Clicking the "Physical arm" checkbox in the page hides the arm on the server.
        page.get_by_label("Physical arm").click()
        assert browser.wait_until(lambda: monitor.show_arm.value is False and not monitor.arm.visible)
        # Sending gains is disabled without --allow-update.
        assert monitor.send_button.disabled
        Path("/tmp/servotwin-monitor-live.png").write_bytes(page.screenshot())
        assert record.console_errors() == []
        assert record.outside_requests() == []
        page.close()
    finally:
        monitor.stop()
    assert port_is_free(port)


@pytest.mark.browser
@pytest.mark.slow
def test_page_lowers_its_resolution_below_min_fps_and_says_so(chromium):
    """A page drawing fewer frames/s than min_fps switches its 3D view to LOW_PIXEL_RATIO
    and says so. min_fps 1000: no browser draws that many, so the switch must happen
    (in ~ADAPT_WARMUP_MS + ADAPT_WINDOW_MS); that it does not happen at min_fps 0 is
    the live test above (the canvas stays at the browser's own size)."""
    monitor = build_monitor(MonitorConfig(port=0, rate_hz=TEST_RATE_HZ, min_fps=1000.0))
    monitor.start()
    try:
        page, record = browser.open_page(chromium, monitor.url)
        browser.wait_for_node(page, monitor.arm.node_names["joint_4"])
        page.get_by_text(f"3D view at {LOW_PIXEL_RATIO:g} x resolution: this page drew").wait_for(timeout=30000)
        state = page.evaluate("() => window.__servotwinAdapt")
        assert state["ratio"] == LOW_PIXEL_RATIO and state["fps"] < 1000.0, state
        width, css_width = page.evaluate(CANVAS_WIDTHS)
        assert browser.wait_until(lambda: abs(page.evaluate(CANVAS_WIDTHS)[0] - LOW_PIXEL_RATIO * css_width) <= 1.0)
        assert record.console_errors() == []
        page.close()
    finally:
        monitor.stop()


PAGE_LOADS = 6  # the bug hit ~1 load in 4: six clean loads would occur by chance with p = 0.75^6 = 0.18 each run


@pytest.mark.browser
@pytest.mark.slow
def test_live_plots_draw_lines_on_every_page_load(chromium):
    """Each chart's x scale is the fixed [-window, 0], holds its data, and its canvas shows
    the line colours, on every one of several page loads (H14's bug: ~1 load in 4 froze
    the x axis over a span before the data and drew nothing). At the default 40 Hz, as a
    person gets it: at 10 Hz the old chart seldom showed the bug (0 of 8 loads; at 40 Hz
    1 of 10, its x scale on a 1 s span 6 s before the data, 0 line pixels)."""
    monitor = build_monitor(MonitorConfig(port=0))
    monitor.start()
    window = monitor.config.window_s
    effort = monitor.recording.effort_name
    colours = {title.format(effort=effort): [line[2] for line in lines] for title, _, lines in Monitor.PLOTS}
    try:
        for load in range(PAGE_LOADS):
            page, record = browser.open_page(chromium, monitor.url)

            def states() -> list[dict | None]:
                handles = [plot[0] for plot in monitor.plots]  # the render thread may rebuild the charts
                assert len(handles) == len(colours)  # the demo has every series
                return [browser.chart_state(page, h._impl.uuid, colours[h.title]) for h in handles]

            def drawn(state: dict | None) -> bool:
                return bool(state and state["n"] >= 2 and all(count > 0 for count in state["pixels"]))

            assert browser.wait_until(lambda: all(drawn(s) for s in states()), timeout_s=30), (load, states())
            for state in states():
                # The x scale is exactly the configured range (set as numbers, no rounding).
                assert (state["x_min"], state["x_max"]) == (-window, 0.0), (load, state)
                # The data lie inside it: the newest sample is at x = 0 (live: the newest
                # row is the shown instant), the oldest no more than the window before
                # (1e-9 s: rounding of t - t_now at t ~ 10 s is ~1e-15 s).
                assert -window - 1e-9 <= state["data_min"] < state["data_max"] == 0.0, (load, state)
                for s in state["series"]:
                    if s["label"] == PLOT_CLOCK_LABEL:
                        assert not s["show"]  # the clock series is data only
                        continue
                    i0, i1 = s["idxs"]
                    # uPlot draws the points i0..i1: the whole window is in view.
                    assert (i0, i1) == (0, s["n"] - 1), (load, s)
                # A 2 px line across the ~300 px wide plot covers several hundred pixels of
                # its colour; 100 leaves room for antialiasing, dashes and overlap of the
                # physical and twin lines (the legend's colour markers are not on the canvas).
                assert all(count > 100 for count in state["pixels"]), (load, state)
            assert record.console_errors() == [], load
            page.close()
    finally:
        monitor.stop()
