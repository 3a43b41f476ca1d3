"""The physical side of ``servotwin demo``: the stand-in as a subprocess and the axis-4 log.

The full demo (stand-in + twin loop: match, tune IOPI and FOPI, update, verify, payload
change, re-match, re-tune; Table-1-style results) is :mod:`tuning.demo`, because it
needs ``tuning`` and ``twin`` never imports ``tuning``. This module holds what the demo
needs on the physical side:

* :func:`start_process` + :func:`standin_command`: the stand-in (``servotwin
  standin``) as its own process, the way a real controller runs beside the twin, with
  its output lines forwarded;
* :func:`write_physical_log`: the physical run of axis 4 as the ``axis-log/1`` pair
  ``OUT/demo_axis4.csv`` + ``.json`` (from the store).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Callable, Sequence

LOG_AXIS = 4
LOG_STEM = "demo_axis4"
DB_NAME = "servotwin-demo.sqlite"


def standin_command(url: str, run_name: str, *, duration_s: float, payload_change_at_s: float | None,
                    fast: bool = True, sync_timeout_s: float = 0.0, seed: int = 0,
                    extra: Sequence[str] = ()) -> list[str]:
    """The ``servotwin standin`` command line (this Python, ``-m servotwin.cli``)."""
    cmd = [sys.executable, "-m", "servotwin.cli", "standin", "--db", url, "--run-name", run_name,
           "--duration", repr(float(duration_s)), "--seed", str(int(seed)),
           "--sync-timeout", repr(float(sync_timeout_s))]
    cmd.append("--fast" if fast else "--realtime")
    if payload_change_at_s is not None:
        cmd += ["--payload-change-at", repr(float(payload_change_at_s))]
    return cmd + list(extra)


def start_process(cmd: Sequence[str], *, on_line: Callable[[str], None] | None = None) -> subprocess.Popen:
    """Start a servotwin process (the stand-in, the monitor); its output lines go to ``on_line``.

    The child gets this process's ``sys.path`` on PYTHONPATH, so it imports the same code.
    """
    env = dict(os.environ)
    paths = [p for p in sys.path if p]
    env["PYTHONPATH"] = os.pathsep.join(paths + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    proc = subprocess.Popen(list(cmd), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            bufsize=1)
    sink = on_line or (lambda line: print(line, flush=True))

    def pump() -> None:
        for line in proc.stdout:
            sink(line.rstrip("\n"))

    threading.Thread(target=pump, name="standin-output", daemon=True).start()
    return proc


def write_physical_log(store, run_id: int, out: Path) -> Path:
    """Write the physical samples of the run as axis-log/1 ``OUT/demo_axis4`` (returns the stem)."""
    return store.run_to_axis_log(run_id, Path(out) / LOG_STEM, "physical")


__all__ = ["start_process", "standin_command", "write_physical_log", "LOG_AXIS", "LOG_STEM", "DB_NAME"]
