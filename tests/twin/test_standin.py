"""The physical stand-in: publishing into a real SQLite store, updates at cycle boundaries,
its drive against the independent ``twin.arm`` drive, its CLI as its own process."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from twin.axislog import AxisLog, read_axis_log
from twin.errors import ParameterError
from twin.params import CascadeGains
from twin.standin import (INIT_GAINS, WORK_POSE, Program, Standin, StandinConfig, gains_from_json,
                          gains_to_json)
from twin.store import Store

SHORT = Program(hold_s=0.15, rest_s=0.1, move_s=0.2)  # a 0.7 s cycle keeps the tests short


@pytest.fixture()
def store(tmp_path):
    s = Store(f"sqlite:///{tmp_path / 'standin.sqlite'}")
    yield s
    s.close()


def _events(store, run_id, kind):
    return [e for e in store.events(run_id) if e["kind"] == kind]


def test_publishes_at_the_set_rate_into_sqlite(store, tmp_path):
    cfg = StandinConfig(duration_s=SHORT.cycle_s, rate_hz=500.0, batch=50, program=SHORT)
    stats = Standin(store, cfg, run_name="rate").run()
    t, cols = store.read_samples(stats.run_id)
    # one whole cycle at 500 Hz: 0.7 s / 2 ms samples, published in batches of 50
    assert t.size == stats.samples == 350
    np.testing.assert_allclose(np.diff(t), 2e-3, atol=1e-9)  # t is rounded to 1 ns per MuJoCo step
    assert set(cols) == {"pos", "vel", "vel_ref", "i_q", "i_q_ref", "u_q", "q1", "q2", "q3", "q4", "q5", "q6"}
    assert all(np.isfinite(v).all() for v in cols.values())
    # vel_ref is the program: +step, rest, -step, rest, move (motor side, rad/s)
    np.testing.assert_array_equal(cols["vel_ref"], SHORT.axis4_ref(t))
    np.testing.assert_allclose(cols["q5"][0], WORK_POSE[4], atol=1e-3)  # the work pose, within the 1 ms sag
    kinds = [e["kind"] for e in store.events(stats.run_id)]
    assert kinds[0] == "standin_started" and kinds[-1] == "standin_stopped"
    assert kinds.count("cycle_start") == kinds.count("cycle_end") == 1
    # the run's meta is a valid axis-log/1 JSON, so the run exports as a log the strict reader takes
    run = next(r for r in store.runs() if r["id"] == stats.run_id)
    AxisLog.from_arrays(t, cols, run["meta"])
    stem = store.run_to_axis_log(stats.run_id, tmp_path / "physical")
    log = read_axis_log(f"{stem}.csv")
    assert log.meta["side"] == "motor" and log.meta["controller"]["speed"]["kp"] == INIT_GAINS.speed.kp
    # the structure its drive runs is declared: the textbook one (no structure keys, no u_max)
    assert "structure" not in log.meta["controller"] and "u_max" not in log.meta["controller"]


def test_updates_apply_only_at_cycle_boundaries(store):
    new = CascadeGains.from_list([7.0, 1800.0, 0.03, 0.9], "pi")
    cfg = StandinConfig(duration_s=3 * SHORT.cycle_s, program=SHORT, effects=())
    standin = Standin(store, cfg, run_name="updates")
    rid = standin.run_id
    pid = store.save_params(rid, "gains", gains_to_json(new), produced_by="test")
    # sent before the run starts: it must still wait for the first cycle boundary
    store.log_event(rid, "update_sent", {"param_id": pid, "gains": gains_to_json(new), "kind": "pi"})
    standin.run()
    applied = _events(store, rid, "update_applied")
    assert len(applied) == 1
    assert applied[0]["payload"]["cycle"] == 1
    assert applied[0]["payload"]["t"] == pytest.approx(SHORT.cycle_s, abs=1e-9)  # exactly the boundary
    starts = {e["payload"]["cycle"]: e["payload"]["gains"] for e in _events(store, rid, "cycle_start")}
    assert gains_gains(starts[0]) == INIT_GAINS and gains_gains(starts[1]) == new == gains_gains(starts[2])
    # The drive really ran the cycle's gains: where the reference jumps (the -step of each
    # cycle), the speed PI's output jumps by kp_s times the jump of its error e = ref - vel
    # (vel = the speed the drive measured, as published). Between the two published samples
    # the integrator sees 1 ms of the rest before the jump (|e| < 1 rad/s): ki_s * 1e-3 * |e|
    # < 1e-3 A, well inside 3 % of the 0.6 .. 1.3 A jump.
    t, cols = store.read_samples(rid)
    e = cols["vel_ref"] - cols["vel"]
    for c, g in ((0, INIT_GAINS), (1, new), (2, new)):
        k = int(np.searchsorted(t, c * SHORT.cycle_s + SHORT.hold_s + SHORT.rest_s - 1e-9))
        kp_seen = (cols["i_q_ref"][k] - cols["i_q_ref"][k - 1]) / (e[k] - e[k - 1])
        assert kp_seen == pytest.approx(g.speed.kp, rel=0.03)


def gains_gains(d):
    return gains_from_json(d)


def test_invalid_update_is_refused_and_the_drive_keeps_its_gains(store):
    cfg = StandinConfig(duration_s=2 * SHORT.cycle_s, program=SHORT, effects=())
    standin = Standin(store, cfg, run_name="refuse")
    store.log_event(standin.run_id, "update_sent", {"param_id": 1, "gains": {"kp_i": 1.0}, "kind": "pi"})
    standin.run()
    refused = _events(store, standin.run_id, "update_refused")
    assert len(refused) == 1 and "kp_s" in refused[0]["payload"]["error"]
    assert not _events(store, standin.run_id, "update_applied")
    assert all(gains_gains(e["payload"]["gains"]) == INIT_GAINS for e in _events(store, standin.run_id, "cycle_start"))


def test_drive_without_effects_agrees_with_the_independent_arm_drive(store):
    """Effects off, the stand-in's dq drive reduces to twin.arm's q-axis drive (other code, same physics).

    Differences left: the d-axis loop (i_d ~ 0 but not exactly: w_e L i_q couples into
    it) and the held-speed scheme being the same. Over the first step both start at rest
    in the same pose with the same gains.
    """
    from twin.arm import ArmPlant

    cfg = StandinConfig(duration_s=SHORT.cycle_s, program=SHORT, effects=())
    stats = Standin(store, cfg, run_name="vs-arm").run()
    t, cols = store.read_samples(stats.run_id)
    n = int(round(SHORT.hold_s / 1e-3))
    plant = ArmPlant.build(pose=WORK_POSE)
    ref = np.full(n * 10, SHORT.step_rad_s)
    resp = plant.simulate(INIT_GAINS, ref)
    w_arm = resp.signals["speed"][::10]
    i_arm = resp.signals["i_q"][::10]
    # dq cross-coupling: i_d stays below ~1e-3 A, its torque-free effect on i_q is second
    # order; 0.5 % of the 41.9 rad/s step and 2 % of the peak current cover it.
    np.testing.assert_allclose(cols["vel"][:n], w_arm, atol=5e-3 * SHORT.step_rad_s)
    np.testing.assert_allclose(cols["i_q"][:n], i_arm, atol=0.02 * np.max(np.abs(i_arm)))


def test_payload_change_is_an_event_and_moves_the_arm_harder(store):
    cfg = StandinConfig(duration_s=2 * SHORT.cycle_s, program=SHORT, effects=(), payload_change_at_s=0.6)
    stats = Standin(store, cfg, run_name="payload").run()
    ev = _events(store, stats.run_id, "payload_changed")
    assert len(ev) == 1 and ev[0]["payload"]["payload_kg"] == 20.0
    assert ev[0]["payload"]["t"] == pytest.approx(0.6, abs=1e-3)  # applied at the next 1 ms MuJoCo step
    t, cols = store.read_samples(stats.run_id)
    # 20 kg off the roll axis (tool sideways) raise axis 4's inertia: the same step takes more
    # current (peak |i_q| over the first step of each cycle).
    k = SHORT.cycle_s
    first = np.abs(cols["i_q"][(t < SHORT.hold_s)]).max()
    second = np.abs(cols["i_q"][(t >= k) & (t < k + SHORT.hold_s)]).max()
    assert second > 1.2 * first


def test_bad_configs_name_the_field():
    with pytest.raises(ParameterError, match="rate_hz"):
        StandinConfig(rate_hz=300.0)
    with pytest.raises(ParameterError, match="payload_after_kg"):
        StandinConfig(payload_after_kg=30.0)
    with pytest.raises(ParameterError, match="fault"):
        StandinConfig(fault=("smoke", 0.0, 1.0))
    with pytest.raises(ParameterError, match="step_rpm"):
        Program(step_rpm=0.0)


@pytest.mark.slow
def test_cli_runs_as_its_own_process(tmp_path):
    url = f"sqlite:///{tmp_path / 'cli.sqlite'}"
    res = subprocess.run([sys.executable, "-m", "servotwin.cli", "standin", "--db", url, "--duration", "0.5",
                          "--fast", "--rate", "250", "--run-name", "proc"], capture_output=True, text=True,
                         timeout=120, env=_env())
    assert res.returncode == 0, res.stdout + res.stderr
    assert "achieved" in res.stdout
    with Store(url) as s:
        run = next(r for r in s.runs() if r["name"] == "proc")
        # whole cycles: the default 2.3 s cycle at 250 Hz
        assert s.sample_count(run["id"]) == round(Program().cycle_s * 250)


def _env():
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([p for p in sys.path if p])
    return env


def test_gains_json_round_trip():
    g = CascadeGains.from_list([7.0, 1800.0, 0.9, 0.02, 0.5, 1.1], "fopi")
    assert gains_from_json(gains_to_json(g)) == g
    assert gains_from_json(gains_to_json(INIT_GAINS)) == INIT_GAINS
    assert math.isclose(gains_to_json(g)["lambda_s"], 1.1)
