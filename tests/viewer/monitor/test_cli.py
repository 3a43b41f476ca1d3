"""Tests of ``servotwin monitor`` (viewer/monitor_cli.py) as a subprocess: port in use and
bad options -> exit 2, the exposure warning, SIGTERM / SIGINT -> clean exit."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from tests.viewer.monitor.common import REPO, free_port, port_is_free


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
