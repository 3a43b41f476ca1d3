"""Fixtures of the monitor's tests: the replay log of a known joint-4 motion, a headless Chromium."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.viewer import browser
from tests.viewer.monitor.common import AMPLITUDE, DT, F, GEAR, q4_exact


@pytest.fixture(scope="session")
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


@pytest.fixture(scope="session")
def chromium():
    with browser.chromium(width=1024, height=720) as context:
        yield context
