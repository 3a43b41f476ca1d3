"""Tests of viewer.monitor.config: MonitorConfig's checks."""

from __future__ import annotations

import pytest

from twin.errors import ParameterError
from viewer.monitor import MonitorConfig


def test_config_rejects_out_of_range_values():
    with pytest.raises(ParameterError, match="port"):
        MonitorConfig(port=70000)
    with pytest.raises(ParameterError, match="rate_hz"):
        MonitorConfig(rate_hz=0.0)
    with pytest.raises(ParameterError, match="pixel_ratio"):
        MonitorConfig(pixel_ratio=0.0)
    with pytest.raises(ParameterError, match="mesh_tolerance_m"):
        MonitorConfig(mesh_tolerance_m=0.0)  # 0 is spelled None (full meshes)
