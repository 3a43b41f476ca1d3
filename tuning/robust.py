"""Robustness to payload: a plant's inertia J scaled by a set of factors, and the sweep report.

A robot joint's inertia grows with payload (axis 4 of the demo: J 2.4e-4 -> 4.7e-4 kg m^2,
a factor ~2). In the coefficient form (:class:`twin.plant_model.Plant`) J appears in the
mechanical path only: a_m = B/J, b_m = Kt/J, g_load = 1/J, so J -> f J divides those three
coefficients by f (the paper plants, which have no explicit J, are scaled the same way:
Fcn2 = b_m/(s + a_m) with the viscous B and the torque constant unchanged). The electrical
path (a_e, b_e, c_emf) and the limits do not change.

``--inertia-range LO,HI`` gives :data:`DEFAULT_POINTS` factors log-spaced in [LO, HI]
(1 is added if it lies inside, so the nominal plant is always one of them); tuning then
minimizes the worst case over the set (``tuning.tune.TuningProblem(inertia=...)``,
``tuning.pareto``), and :mod:`tuning.sweep` reports overshoot, settling time and the
speed-loop margins at each factor for several gain sets side by side.
"""

from __future__ import annotations

import math

import numpy as np

from twin.errors import ParameterError

DEFAULT_POINTS = 5
"""Factors in an ``--inertia-range`` by default."""
#: Coefficient slots (``Plant.coeffs`` layout) that carry 1/J: a_m, b_m, g_load.
J_SLOTS = (3, 4, 5)


def parse_inertia_range(text: str, points: int = DEFAULT_POINTS) -> tuple[float, ...]:
    """``"0.5,2"`` -> the factors on J [-] (log-spaced, ``points`` of them, 1 included if inside).

    Raises:
        ParameterError: not two numbers, not 0 < LO < HI, or points < 2.
    """
    parts = str(text).split(",")
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise ParameterError(f"--inertia-range {text!r}: give two factors on J, LO,HI (e.g. 0.5,2)") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
        raise ParameterError(f"--inertia-range {text!r}: need 0 < LO < HI (factors on J), e.g. 0.5,2")
    if isinstance(points, bool) or int(points) != points or points < 2:
        raise ParameterError(f"--inertia-points {points!r} must be a whole number >= 2")
    f = np.geomspace(lo, hi, int(points))
    if lo < 1.0 < hi and not np.any(np.isclose(f, 1.0, rtol=1e-12)):
        f[np.argmin(np.abs(np.log(f)))] = 1.0   # the nominal plant is always in the set
    return tuple(float(x) for x in f)


def inertia_coeffs(plant, factors) -> np.ndarray:
    """Kernel coefficient rows [m, 8] of ``plant`` with J scaled by each factor [-]."""
    f = np.asarray(factors, dtype=float).ravel()
    if f.size < 1 or not np.all(np.isfinite(f) & (f > 0)):
        raise ParameterError(f"inertia factors {f.tolist()} must be finite and > 0")
    c = np.tile(plant.coeffs(), (f.size, 1))
    c[:, list(J_SLOTS)] /= f[:, None]
    return c


__all__ = ["parse_inertia_range", "inertia_coeffs", "DEFAULT_POINTS", "J_SLOTS"]
