"""Tests of viewer.monitor.sources: the built-in simulation, the store follower."""

from __future__ import annotations

import numpy as np
import pytest

from tests.viewer.monitor.common import DT, GEAR, q4_exact, store_with_run
from viewer.monitor import COLUMN_INDEX, COLUMNS, JOINT_ANGLES, TWIN_JOINT_ANGLES, DemoArmSimulation, Recording
from viewer.scene import grade_gap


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


def test_store_follower_shows_new_samples_and_fills_the_twin_later(tmp_path):
    from viewer.monitor import StoreFollower

    store, run_id = store_with_run(tmp_path)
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
