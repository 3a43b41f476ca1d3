"""The closed-loop replay runs the declared structure; simulate --log writes it (round trip)."""

import dataclasses
import json

import numpy as np
import pytest

from servotwin.cli import main as cli_main
from tuning.match import _loop_reference, match_log, prepare_replay
from twin.axislog import read_axis_log
from twin.params import CascadeGains
from twin.simulate import simulate
from twin.structure import TEXTBOOK, DriveStructure

STRUCT = DriveStructure(bemf_feedforward=True, speed_loop_dt=2e-4, voltage_delay_s=1e-4, u_max=150.0)


def test_simulate_log_round_trip_and_replay_sees_the_structure(tmp_path):
    g = CascadeGains.from_list([10.0, 2000.0, 0.05, 1.0], "pi")
    resp = simulate("er20c-axis4", g, step_rpm=400.0, duration=0.2, dt=1e-4, structure=STRUCT)
    stem = resp.to_axis_log(tmp_path / "s")
    log = read_axis_log(stem.with_suffix(".csv"))
    back = DriveStructure.from_meta(log.meta["controller"])
    assert back.as_meta() == STRUCT.as_meta()
    rp = prepare_replay(log, 1.0)
    assert np.array_equal(rp.structure, STRUCT.vector(1e-4, ke=log.meta["motor"]["ke"]))
    # the replay of the true plant with the declared structure reproduces the log (same kernel)
    from twin.kernel import closed_loop_batch
    from twin.plants import get_plant
    o = closed_loop_batch(get_plant("er20c-axis4").coeffs(), rp.gains, rp.ref, rp.dt, stride=rp.stride,
                          structure=rp.structure)
    assert np.max(np.abs(o.i_q[0] - rp.i_q)) < 1e-6 * np.max(np.abs(rp.i_q))   # CSV rounding only
    plain = dataclasses.replace(log, meta={**log.meta, "controller": {
        k: v for k, v in log.meta["controller"].items() if k not in ("structure", "u_max")}})
    assert np.array_equal(prepare_replay(plain, 1.0).structure, TEXTBOOK)


def test_match_with_the_declared_structure_recovers_the_plant(tmp_path):
    g = CascadeGains.from_list([10.0, 2000.0, 0.05, 1.0], "pi")
    resp = simulate("er20c-axis4", g, step_rpm=400.0, duration=0.3, dt=1e-4, structure=STRUCT)
    log = read_axis_log(resp.to_axis_log(tmp_path / "m").with_suffix(".csv"))
    from twin.axis4 import ER20C_AXIS4
    truth = {"R": ER20C_AXIS4.R, "L": ER20C_AXIS4.L, "J": ER20C_AXIS4.J}
    r = match_log(log, method="closed_loop", params=("J", "R", "L"), rng=np.random.default_rng(0),
                  particles=20, iterations=20)
    for k, v in truth.items():
        assert abs(r.params[k] / v - 1) < 0.02, (k, r.params[k], v)   # noise-free own log: within 2 %


def test_loop_reference_holds_steps_and_interpolates_profiles():
    steps = np.array([0.0, 0.0, 5.0, 5.0, 5.0, -5.0, -5.0])
    assert np.array_equal(_loop_reference(steps, 4), np.repeat(steps, 4))
    ramp = np.array([0.0, 0.0, 1.0, 2.0, 3.0, 3.0])
    out = _loop_reference(ramp, 2)
    assert np.allclose(out, [0, 0, 0, 0.5, 1, 1.5, 2, 2.5, 3, 3, 3, 3])


def test_simulate_cli_bad_structure_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "s.csv"
    rc = cli_main(["simulate", "--plant", "er20c-axis4", "--controller", "pi", "--gains", "10,2000,0.05,1",
                   "--structure", json.dumps({"voltage_delay_s": -1}), "--log", str(out)])
    assert rc == 2
    assert "controller.structure.voltage_delay_s" in capsys.readouterr().err
    assert not out.exists() and not out.with_suffix(".json").exists()
