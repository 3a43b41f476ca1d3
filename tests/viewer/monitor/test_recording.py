"""Tests of viewer.monitor.recording: axis-log columns to rows, live appends."""

from __future__ import annotations

import numpy as np
import pytest

from tests.viewer.monitor.common import GEAR
from viewer.monitor import COLUMN_INDEX, COLUMNS, JOINT_ANGLES, Recording, recording_from_columns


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
