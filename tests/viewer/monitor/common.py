"""Helpers shared by the monitor's tests: the replay log's known motion, free ports, a stored run."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np

from viewer.monitor import PortInUseError, check_port_free

REPO = Path(__file__).resolve().parents[3]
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



def store_with_run(tmp_path):
    """A fresh SQLite store (in tmp_path) with one live run of the stand-in; returns (store, run id)."""
    from twin.store import Store

    store = Store(f"sqlite:///{tmp_path / 'monitor.sqlite'}")
    meta = {"joint_type": "revolute", "side": "motor", "axis": 4, "gear_ratio": GEAR, "motor": {"kt": 0.58}}
    run_id = store.create_run("standin", "live", meta)
    return store, run_id

