"""Tests of viewer.monitor.network: the port probe."""

from __future__ import annotations

import socket

import pytest

from tests.viewer.monitor.common import port_is_free
from viewer.monitor import PortInUseError, check_port_free


def test_port_in_use_is_detected_before_serving():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(PortInUseError, match=f"port {port} on 127.0.0.1 is already in use"):
            check_port_free("127.0.0.1", port)
    assert port_is_free(port)
