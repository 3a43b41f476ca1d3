"""A motor winding driven by a known applied voltage: the closed-form test log of the voltage-equation tests."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from twin.axislog import AxisLog

R, L, KE, DT = 0.9, 3e-3, 0.4, 2.5e-4  # winding [ohm], [H], back-EMF constant [V s/rad], log sample time [s]


def rl_winding_log(applied: Callable[[np.ndarray], np.ndarray], T: int = 8000, dt: float = DT, seed: int = 0,
                   noise: float = 0.0) -> tuple[AxisLog, np.ndarray]:
    """R i + L di/dt + Ke w = applied(u_q), u_q logged as commanded (before the delay or limit
    ``applied`` puts on it); zero-order hold, exact discretization. u_q: a smooth random command
    (sum of sines, 3-150 Hz); w: a slow speed; ``noise``: white current-sensor noise [A].
    Returns the log and u_q [V]."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    u = sum(rng.uniform(0.5, 2.0) * np.sin(2 * np.pi * f * t + rng.uniform(0, 6)) for f in (3.0, 17.0, 61.0, 150.0))
    w = 30 * np.sin(2 * np.pi * 0.7 * t)
    pos = np.cumsum(w) * dt
    u_app = applied(u)
    i = np.zeros(T)
    a = math.exp(-R * dt / L)
    for k in range(T - 1):
        i[k + 1] = a * i[k] + (1 - a) / R * (u_app[k] - KE * w[k])
    i = i + noise * rng.standard_normal(T)
    meta = {"side": "motor", "motor": {"kt": 0.5, "ke": KE}, "controller": {"dt": dt}}
    return AxisLog.from_arrays(t, {"pos": pos, "i_q": i, "u_q": u}, meta), u
