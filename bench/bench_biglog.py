"""Benchmark: ``servotwin match`` and ``servotwin diagnose`` of a 10-minute log at 2 kHz.

Target (issue 14): 1.2 M rows, each command <= 15 s wall and <= 500 MB peak RSS on this
2-core machine. The log: an ER20C-axis-4-like drive (R 0.9 ohm, L 3.5 mH, J 2.4e-4 kg m^2,
B 1e-3 N m s/rad, as ``bench/bench_match.py``) under PI-PI at 10 kHz, simulated by
``twin.effects.simulate_with_effects`` (RK4, independent of the twin's kernel), 0.02 A
current noise in the loop, 17-bit encoder and a filtered speed estimate on the logged
signals, decimated to 2 kHz. Its program is that of a production cell, not of an
identification run: 10 s blocks, each idle (speed 0), cruising (one constant speed) or
stepping (a new random level every 0.25 s), so most of the log carries little information
and the excitation is unevenly spread; the first block steps (a warm-up from 0.5 s at
rest: the short baseline log below starts with excitation, as the matcher's global stage,
which looks at the first second, needs).

Each command runs as a subprocess (``python -m servotwin.cli``) under ``/usr/bin/time -v``
(wall, user + system CPU, peak RSS of that process). Baseline, in the same script: the
same commands on the first 60 s of the same log (below the windowing threshold: the
full-log path); the ratios printed are big / baseline. The load average before each run
is printed (the machine is shared).

Run: ``PYTHONPATH=. python bench/bench_biglog.py [--duration 600] [--keep DIR] [--old-src DIR]``
(``--old-src``: the same big-log commands with an older source tree, e.g. ``git archive main``
unpacked: the full-log path; ratios new / old are printed.)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from twin.axislog import AxisLog, write_axis_log
from twin.effects import CurrentNoise, EncoderQuantization, SpeedEstimation, simulate_with_effects
from twin.params import CascadeGains, FOPIGains, MotorParams

TRUE = MotorParams(R=0.9, L=3.5e-3, Kt=0.58, Ke=0.58 / 1.5, J=2.4e-4, B=1e-3, i_max=16.9)
TRUTH = {"J": TRUE.J, "B": TRUE.B, "R": TRUE.R, "L": TRUE.L}
GAINS = CascadeGains(FOPIGains(10.0, 2500.0), FOPIGains(0.08, 8.0), "pi")
CTRL = {"type": "pi-pi", "dt": 1e-4, "speed": {"kp": 0.08, "ki": 8.0, "lambda": 1.0},
        "current": {"kp": 10.0, "ki": 2500.0, "lambda": 1.0}, "i_max": 16.9}
DT = 1e-4     # control period [s]
STRIDE = 5    # log every 5th control sample: 2 kHz
BLOCK_S = 10.0
STEP_S = 0.25
TARGET_WALL_S, TARGET_RSS_MB = 15.0, 500.0


def production_reference(duration: float, rng: np.random.Generator) -> np.ndarray:
    """Speed reference [rad/s] at the control rate: 10 s blocks idle / cruising / stepping."""
    n = int(round(duration / DT))
    per_block, per_step = int(round(BLOCK_S / DT)), int(round(STEP_S / DT))
    ref = np.zeros(n)
    for b0 in range(0, n, per_block):  # the first block steps (a warm-up), from 0.5 s at rest
        b1 = min(b0 + per_block, n)
        kind = "steps" if b0 == 0 else rng.choice(["idle", "cruise", "steps"], p=[0.4, 0.35, 0.25])
        if kind == "cruise":
            ref[b0:b1] = rng.uniform(-150.0, 150.0)
        elif kind == "steps":
            levels = rng.uniform(-150.0, 150.0, int(math.ceil((b1 - b0) / per_step)))
            ref[b0:b1] = np.repeat(levels, per_step)[: b1 - b0]
    ref[: int(round(0.5 / DT))] = 0.0
    return ref


def make_big_log(duration: float = 600.0, seed: int = 14) -> AxisLog:
    """The benchmark's log (module docstring): ``duration`` s at 2 kHz, seeded."""
    rng = np.random.default_rng(seed)
    ref = production_reference(duration, rng)
    r = simulate_with_effects(TRUE, GAINS, ref, DT, [CurrentNoise(0.02)], rng=rng)
    s, k = r.signals, slice(None, None, STRIDE)
    pos = EncoderQuantization(2 ** 17).quantize(s["position_true"])
    vel = SpeedEstimation(1000.0).estimate(pos, DT)
    cols = {"pos": pos[k], "vel": vel[k], "vel_ref": ref[k], "i_q": s["i_q"][k], "u_q": s["u_q"][k]}
    meta = {"joint_type": "revolute", "side": "motor", "controller": CTRL,
            "motor": {"kt": TRUE.Kt, "ke": TRUE.Ke, "R_nominal": 0.9, "L_nominal": 3.5e-3, "J_rotor": 1.59e-4}}
    return AxisLog.from_arrays(r.t[k], cols, meta)


_FROM_SOURCE = """import sys
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in (getattr(f, "__module__", "") or "")]
sys.path.insert(0, sys.argv[1])
from servotwin.cli import main
sys.exit(main(sys.argv[2:]))"""


def run_measured(args: list[str], src: str | None = None) -> dict:
    """Run ``servotwin ARGS`` under ``/usr/bin/time -v`` (from source tree ``src`` if given):
    wall [s], CPU (user + system) [s], peak RSS [MB], load average before."""
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "servotwin.cli", *args]
    if src:  # the editable install's import hook would win over PYTHONPATH: drop it first
        cmd[3:5] = ["-c", _FROM_SOURCE, src]
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")

    def field(name: str) -> float:
        return float(re.search(rf"{re.escape(name)}: ([0-9.]+)", proc.stderr).group(1))

    cpu = field("User time (seconds)") + field("System time (seconds)")
    return {"wall_s": wall, "cpu_s": cpu, "rss_mb": field("Maximum resident set size (kbytes)") / 1024.0,
            "stdout": proc.stdout, "load": load}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="log length [s] (default 600)")
    ap.add_argument("--keep", default=None, help="write the logs and JSON here (default: a temp dir)")
    ap.add_argument("--old-src", default=None,
                    help="also run the big log with the code of this source tree (e.g. `git archive` of main: "
                         "the full-log path) [slow: minutes]")
    a = ap.parse_args()
    folder = Path(a.keep or tempfile.mkdtemp(prefix="bench_biglog_"))
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    log = make_big_log(a.duration)
    write_axis_log(log, folder / "big.csv")
    write_axis_log(log.slice_time(None, 60.0), folder / "short.csv")
    size_mb = (folder / "big.csv").stat().st_size / 1e6
    print(f"log: {len(log):,} rows ({a.duration:g} s at 2 kHz), {size_mb:.0f} MB, generated in "
          f"{time.perf_counter() - t0:.1f} s; baseline: its first 60 s ({60 * 2000:,} rows)")
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} (shared)")
    rows = []
    for cmd in ("match", "diagnose"):
        runs = [("short", None), ("big", None)] + ([("big-old", a.old_src)] if a.old_src else [])
        for name, src in runs:
            out = folder / f"{cmd}-{name}.json"
            extra = ["--quiet"] if cmd == "match" else []
            log_csv = folder / f"{name.split('-')[0]}.csv"
            rows.append((cmd, name, run_measured([cmd, str(log_csv), "--json", str(out), *extra], src),
                         json.loads(out.read_text())))
    print(f"{'command':<10}{'log':<8}{'load':>5}{'wall s':>8}{'CPU s':>8}{'peak MB':>9}  result")
    base = {}
    for cmd, name, m, doc in rows:
        if cmd == "match":
            res = " ".join(f"{k} {100 * (doc['params'][k] / v - 1):+.1f}%" for k, v in TRUTH.items())
        else:
            res = f"selected {doc['selected'] or ['none']}, J {doc['matched']['final'].get('J', float('nan')):.4g}"
        print(f"{cmd:<10}{name:<8}{m['load']:>5.1f}{m['wall_s']:>8.2f}{m['cpu_s']:>8.2f}{m['rss_mb']:>9.0f}  {res}")
        if name == "short":
            base[cmd] = m
        elif name == "big-old":
            new = next(r[2] for r in rows if r[0] == cmd and r[1] == "big")
            print(f"{'':<17}ratio new/old on the big log: wall {new['wall_s'] / m['wall_s']:.2f}x, CPU "
                  f"{new['cpu_s'] / m['cpu_s']:.2f}x, peak {new['rss_mb'] / m['rss_mb']:.2f}x")
        else:
            b = base[cmd]
            print(f"{'':<17}ratio big/baseline: wall {m['wall_s'] / b['wall_s']:.2f}x, CPU "
                  f"{m['cpu_s'] / b['cpu_s']:.2f}x; target <= {TARGET_WALL_S:g} s, <= {TARGET_RSS_MB:g} MB: "
                  f"{'met' if m['wall_s'] <= TARGET_WALL_S and m['rss_mb'] <= TARGET_RSS_MB else 'NOT met'} "
                  "(wall grows with the load; CPU does not)")
            window = doc.get("window")
            print(f"{'':<17}window: {(window or {}).get('message', '(none recorded)')}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
