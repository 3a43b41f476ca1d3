"""Speed of the gap diagnosis: a 10 s log at 2 kHz, all eight candidates (target <= 10 s wall).

Side by side in the same process:

* ``diagnose`` as shipped: fitted and scored on the filtered band decimated to 4 f_c
  (:func:`tuning.diagnose.decimate_log`), PSO budget 20 x 15 per nonlinear effect;
* baseline: the same candidates fitted one by one on the full-rate samples (no
  decimation: ``decimate_log`` replaced by the identity), same PSO budget.

The ratio baseline / shipped is printed. The machine is shared: figures are noisy, run
it twice. ``PYTHONPATH=. python bench/bench_diagnose.py [--seed S]``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import tuning.diagnose as D
from bench.gap_benchmark import make_log


def _timed(log, seed: int) -> tuple[float, float, list]:
    t0, c0 = time.perf_counter(), time.process_time()
    d = D.diagnose(log, None, rng=np.random.default_rng(seed))
    return time.perf_counter() - t0, time.process_time() - c0, d.selected


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--effect", default="coulomb_friction")
    a = ap.parse_args()
    log = make_log(a.effect, np.random.default_rng(a.seed), duration=10.0, dt=5e-4)
    print(f"log: {len(log)} samples, {log.duration:.1f} s at {1 / log.dt:.0f} Hz, hidden {a.effect}")
    _timed(log.slice_time(0.0, 1.0), a.seed)  # compile the numba kernels once (not timed)
    wall, cpu, sel = _timed(log, a.seed)
    print(f"shipped  (decimated band, all 8 candidates): {wall:6.2f} s wall, {cpu:6.2f} s CPU -> {sel}")
    original = D.decimate_log
    # every module of the package that decimates (the pipeline, the candidates, stationarity)
    users = [m for name, m in sorted(sys.modules.items())
             if name.startswith("tuning.diagnose.") and getattr(m, "decimate_log", None) is original]
    for m in users:
        m.decimate_log = lambda lg, fc: (lg, 1)
    try:
        wall_b, cpu_b, sel_b = _timed(log, a.seed)
    finally:
        for m in users:
            m.decimate_log = original
    print(f"baseline (full rate, one by one):            {wall_b:6.2f} s wall, {cpu_b:6.2f} s CPU -> {sel_b}")
    print(f"ratio baseline / shipped: {wall_b / wall:.1f}x wall, {cpu_b / cpu:.1f}x CPU; "
          f"target <= 10 s wall: {'met' if wall <= 10 else 'NOT met'}")


if __name__ == "__main__":
    main()
