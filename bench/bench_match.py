"""Benchmark: behavioral matching of a 10 s drive log at 2 kHz (target <= 1 s wall, 2 cores (issue 16)).

The log: an ER20C-axis-4-like drive (R 0.9 ohm, L 3.5 mH, J 2.4e-4 kg m^2, B 1e-3
N m s/rad) under PI-PI at 10 kHz, simulated by ``twin.effects.simulate_with_effects``
(RK4, independent of the twin's kernel), 0.02 A current noise in the loop, 17-bit encoder
and a filtered speed estimate on the logged signals, decimated to 2 kHz (20,000 samples).
Nominal values are 10x the truth.

Printed side by side, in the same process:
  1. closed-loop match (PSO 40 x 50 on a 1 s window + least squares on 7 s; 3 s held out),
  2. baseline A: the same PSO stage with a non-batched cost (one kernel call per particle),
  3. baseline B: purely local least squares from the 10x-off start (final errors),
  4. the inverse-model match of the same log, and a full-rate (10 kHz) inverse match.
The machine is shared: figures are noisy (run twice; the second run is printed warm).

Run: ``PYTHONPATH=. python bench/bench_match.py``
"""

from __future__ import annotations

import math
import time

import numpy as np

from tuning.match import _Model, _replay, _swarm_cost, match_log
from tuning.pso import pso
from tuning.space import Param, ParamSpace
from twin.axislog import AxisLog
from twin.effects import CurrentNoise, EncoderQuantization, SpeedEstimation, simulate_with_effects
from twin.kernel import n_threads
from twin.params import CascadeGains, FOPIGains, MotorParams

TRUE = MotorParams(R=0.9, L=3.5e-3, Kt=0.58, Ke=0.58 / 1.5, J=2.4e-4, B=1e-3, i_max=16.9)
TRUTH = {"J": TRUE.J, "B": TRUE.B, "R": TRUE.R, "L": TRUE.L}
GAINS = CascadeGains(FOPIGains(10.0, 2500.0), FOPIGains(0.08, 8.0), "pi")
CTRL = {"type": "pi-pi", "dt": 1e-4, "speed": {"kp": 0.08, "ki": 8.0, "lambda": 1.0},
        "current": {"kp": 10.0, "ki": 2500.0, "lambda": 1.0}, "i_max": 16.9}


def make_log(seed: int = 1, duration: float = 10.0, stride: int = 5) -> AxisLog:
    rng = np.random.default_rng(seed)
    dt = 1e-4
    n_log = int(round(duration / (dt * stride)))
    levels = 40
    seg = np.repeat(rng.uniform(-150, 150, levels), int(math.ceil(n_log / levels)))[:n_log]
    seg[:100] = 0.0
    ref = np.repeat(seg, stride)
    r = simulate_with_effects(TRUE, GAINS, ref, dt, [CurrentNoise(0.02)], rng=rng)
    s, k = r.signals, slice(None, None, stride)
    pos = EncoderQuantization(2 ** 17).quantize(s["position_true"])
    vel = SpeedEstimation(1000.0).estimate(pos, dt)
    cols = {"pos": pos[k], "vel": vel[k], "vel_ref": ref[k], "i_q": s["i_q"][k], "u_q": s["u_q"][k]}
    meta = {"controller": CTRL, "motor": {"kt": TRUE.Kt, "ke": TRUE.Ke}}
    return AxisLog.from_arrays(r.t[k], cols, meta)


def worst_error(params: dict) -> str:
    e = {k: params[k] / v - 1 for k, v in TRUTH.items()}
    return " ".join(f"{k} {100 * x:+.2f}%" for k, x in e.items())


def main() -> None:
    print(f"bench_match: numba threads {n_threads()}; shared machine, figures are noisy")
    log = make_log()
    print(f"log: {log.t.size} samples at {1 / log.dt:.0f} Hz ({log.duration:.1f} s), controller 10 kHz")
    nominal = {k: 10 * v for k, v in TRUTH.items()}
    match_log(make_log(2, 1.0), nominal=nominal, rng=np.random.default_rng(0), particles=4, iterations=2)  # warm-up

    t0 = time.perf_counter()
    res = match_log(log, nominal=nominal, rng=np.random.default_rng(0), particles=40, iterations=50)
    t_match = time.perf_counter() - t0
    print(f"\n1. closed-loop match (PSO 40x50 on 1 s + LS): {t_match:6.2f} s   target <= 1 s")
    print(f"   errors: {worst_error(res.params)}; held-out nrmse {res.validation['nrmse']:.2e}")

    # baseline A: the same PSO stage, cost evaluated one particle per kernel call
    model = _Model("physical", {"R": TRUE.R, "L": TRUE.L, "Kt": TRUE.Kt, "Ke": TRUE.Ke, "J": 0, "B": 0, **nominal},
                   tuple(TRUTH), 16.9, math.inf, "rad/s")
    window = _replay(log, 1.0).truncated(2000)
    space = ParamSpace(Param(k, v / 100, v * 100, log=True) for k, v in nominal.items())
    batched = _swarm_cost(model, window)

    def looped(values):
        return np.array([batched(row[None, :])[0] for row in values])

    for name, cost in (("batched", batched), ("per-particle loop", looped)):
        t0 = time.perf_counter()
        pso(lambda xs: cost(space.physical_matrix(xs)), space.lo, space.hi, particles=40, iterations=50,
            rng=np.random.default_rng(0))
        dt_ = time.perf_counter() - t0
        if name == "batched":
            t_batched = dt_
        print(f"   PSO stage alone, {name:<18}: {dt_:6.2f} s")
    print(f"2. baseline A / batched PSO stage: ratio {dt_ / t_batched:.1f}x")

    t0 = time.perf_counter()
    loc = match_log(log, nominal=nominal, rng=np.random.default_rng(0), global_search=False)
    t_loc = time.perf_counter() - t0
    loc_low = match_log(log, nominal={k: v / 100 for k, v in nominal.items()}, rng=np.random.default_rng(0),
                        global_search=False)
    print(f"3. baseline B, local least squares only: {t_loc:6.2f} s from 10x high: {worst_error(loc.params)}")
    print(f"   from 10x low: {worst_error(loc_low.params)} (train rms {loc_low.train['rms']:.3g} rad/s)")
    print(f"   ratio closed-loop match / local LS wall: {t_match / t_loc:.1f}x")

    t0 = time.perf_counter()
    inv = match_log(log, method="inverse", rng=np.random.default_rng(0))
    t_inv = time.perf_counter() - t0
    print(f"4. inverse model on the 2 kHz log: {t_inv:6.3f} s: J {100 * (inv.params['J'] / TRUE.J - 1):+.2f}% "
          f"B {100 * (inv.params['B'] / TRUE.B - 1):+.2f}% (u_q decimated: R, L not fitted)")
    full = make_log(1, 2.0, 1)
    t0 = time.perf_counter()
    inv_full = match_log(full, method="inverse", rng=np.random.default_rng(0))
    print(f"   inverse model on a 2 s 10 kHz log ({full.t.size} samples): {time.perf_counter() - t0:6.3f} s: "
          f"{worst_error(inv_full.params)}")


if __name__ == "__main__":
    main()
