"""What a log declares (controller.structure, controller.u_max) is part of the twin: the gap
diagnosis replays it and never reports it as a delay or a saturation (issue 16 part 1)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tuning.diagnose import diagnose
from tuning.diagnose.command import Declared, command_loop, current_replay, declared
from twin.axislog import read_axis_log
from twin.fractional import integrator_coefficients
from twin.kernel import closed_loop_record
from twin.params import CascadeGains
from twin.plants import get_plant
from twin.simulate import simulate
from twin.structure import DriveStructure

GAINS = [10.0, 2000.0, 0.05, 1.0]  # the er20c-axis4 gains of tests/tuning/test_match_structure.py


def _structured_log(folder: Path, declare: bool, u_max: float = 30.0, delay: float = 3e-4,
                    duration: float = 2.0, dt: float = 1e-4, seed: int = 0):
    """A project-simulated log (the kernel with a voltage delay and an inverter limit) under
    speed steps of +-60 rad/s; the declaration kept (``declare``) or removed from the JSON."""
    g = CascadeGains.from_list(GAINS, "pi")
    st = DriveStructure(voltage_delay_s=delay, u_max=u_max, dt=dt)
    p = get_plant("er20c-axis4")
    rng = np.random.default_rng(seed)
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    ref = rng.uniform(-60.0, 60.0, 64)[(t / 0.125).astype(int) % 64]
    out, i_ref = closed_loop_record(p.coeffs(), g.to_vector6(), ref, dt, structure=st.vector(dt, ke=p.motor.Ke))
    w, u = out.speed[0], out.u_q[0]
    pos = np.concatenate([[0.0], np.cumsum(0.5 * dt * (w[1:] + w[:-1]))])
    sig = {"speed_ref": ref, "speed": w + rng.normal(0, 0.01, n), "i_q_ref": i_ref[0],
           "i_q": out.i_q[0] + rng.normal(0, 0.003, n), "u_q": u, "position": pos, "load_torque": np.zeros(n)}
    r0 = simulate(p, g, duration=0.01, dt=dt, structure=st)  # the metadata of this plant, gains, structure
    stem = dataclasses.replace(r0, t=t, signals=sig).to_axis_log(folder / ("decl" if declare else "undecl"))
    if not declare:
        path = stem.with_suffix(".json")
        meta = json.loads(path.read_text())
        meta["controller"] = {k: v for k, v in meta["controller"].items() if k not in ("structure", "u_max")}
        path.write_text(json.dumps(meta))
    return read_axis_log(stem.with_suffix(".csv")), float(np.mean(np.abs(u) > u_max))


def test_declared_parts_are_read_and_off_is_the_textbook_replay():
    """The declared delay is whole samples (the kernel's rounding); nothing declared replays bit for bit as before."""
    meta = {"controller": {"dt": 1e-4, "u_max": 300.0,
                           "structure": {"voltage_delay_s": 1.5e-4, "bemf_feedforward": True}},
            "motor": {"ke": 0.4}}
    log = type("L", (), {"meta": meta, "t": np.arange(10) * 1e-4})()
    dc = declared(log)
    assert dc.delay_n == 2 and dc.u_inv == 300.0 and dc.ff_ke == 0.4   # 1.5 samples rounds half up (twin.structure)
    assert "voltage_delay_s 0.0002, u_max 300 V" in dc.note() and "not judged" in dc.note()
    assert not Declared().any and Declared().note() == ""
    rng = np.random.default_rng(1)
    i_ref, w = rng.normal(0, 1, 500), rng.normal(0, 5, 500)
    d, al, be = integrator_coefficients(1.0, 1e-4)
    args = (i_ref, w, 1e-4, 0.9, 3.5e-3, 0.387, 10.0, 2000.0, math.inf, float(d), al, be, 0.7)
    old = current_replay(*args)
    new = current_replay(*args, 0.0, math.inf, 0, math.inf)
    assert np.array_equal(old[0], new[0]) and np.array_equal(old[1], new[1])  # exact: same operations
    # the declared delay of 2 samples: the current lags the undelayed replay
    lag = current_replay(*args[:-1], 0.0, 0.0, math.inf, 2, math.inf)[0]
    assert not np.allclose(lag, current_replay(*args[:-1], 0.0)[0])


def test_replay_with_the_declaration_reproduces_the_kernel_log(tmp_path):
    """The command channel's replay of a declared log is the kernel's current (noise level only)."""
    log, share = _structured_log(tmp_path, True)
    assert 0.0 < share < 0.05   # the limit acts (at the steps), not all the time
    loop, why = command_loop(log)
    assert loop is not None, why
    assert loop.declared.delay_n == 3 and loop.declared.u_inv == 30.0
    i = loop.replay(log)[0]
    # the logged current carries 3 mA noise, the logged speed 0.01 rad/s; the replay starts at
    # i_q_ref[0] (the kernel at 0): compared after the first 10 ms. Without the declaration: far off
    err = np.sqrt(np.mean((i - log.columns["i_q"])[100:] ** 2))
    bare = np.sqrt(np.mean((dataclasses.replace(loop, declared=Declared()).replay(log)[0] - log.columns["i_q"])[100:] ** 2))
    assert err < 0.01 and bare > 5 * err, (err, bare)


@pytest.mark.slow
def test_declared_delay_and_limit_are_not_reported_undeclared_are(tmp_path):
    """(a) declared: neither delay nor saturation selected; (b) the declaration removed: found."""
    log, _ = _structured_log(tmp_path, True)
    d = diagnose(log, None, rng=np.random.default_rng(0))
    assert "delay" not in d.selected and "saturation" not in d.selected
    assert any(n.startswith("declared: voltage_delay_s 0.0003, u_max 30 V") for n in d.notes)
    bare, _ = _structured_log(tmp_path, False)
    d2 = diagnose(bare, None, rng=np.random.default_rng(0))
    # measured (seed 0): delay selected, 0.36 ms for the 0.3 ms undeclared (the limit acts at 0.2 % of samples)
    assert set(d2.selected) & {"delay", "saturation"}
    assert not any(n.startswith("declared:") for n in d2.notes)


@pytest.mark.slow
def test_drivezoo_effect_free_logs_with_declared_structure_no_false_alarm(tmp_path, drivezoo):
    """drivezoo (seed 4242, label none, 3 s): logs declaring a voltage delay or u_max: no delay, no saturation."""
    out = tmp_path / "zoo"
    subprocess.run([str(drivezoo), str(out), "--seed", "4242", "--per-label", "6", "--labels", "none",
                    "--duration", "3", "--drop-share", "0"], check=True, capture_output=True)
    answers = json.loads((out / "answers.json").read_text())  # scoring only: which logs declare what
    names = [n for n, a in answers.items() if isinstance(a, dict) and a.get("effect") == "none"
             and ((a["declared"].get("structure") or {}).get("voltage_delay_s") or a["declared"].get("u_max"))]
    assert len(names) >= 3
    alarms = []
    for name in names:
        d = diagnose(read_axis_log(out / f"{name}.csv"), None, rng=np.random.default_rng(0))
        assert not {"delay", "saturation"} & set(d.selected), (name, d.selected)   # what is declared is not a gap
        assert any(n.startswith("declared:") for n in d.notes)
        alarms += [name] if d.selected else []
    # measured: 0 of 4 name a delay or a saturation; zoo-a134cbaa97 (logged at 1 kHz, slower than its
    # 10 kHz loop) named flexibility (55 % at 56 Hz) until its evidence band used the mean voltage of
    # each log interval, then a 0.25-sample measured-current delay until sub-sample measurement
    # delays were left out on decimated logs (rules.MIN_MEASURED_DELAY_DECIMATED): now none
    assert len(alarms) <= 1, alarms
    shutil.rmtree(out)
