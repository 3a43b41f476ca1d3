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
``tuning.pareto``), and :func:`inertia_sweep` reports overshoot, settling time and the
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


def inertia_sweep(plant, gain_sets: dict, factors, *, step_rpm: float = 400.0, duration: float = 0.5,
                  dt: float = 1e-4) -> dict:
    """Overshoot [%], settling time [s] and speed-loop margins of each gain set at each factor.

    Args:
        plant: The nominal plant.
        gain_sets: ``{label: CascadeGains}`` (e.g. the PI and the FOPI result).
        factors: Factors on J [-].

    Returns:
        ``{"factors": [...], label: {"overshoot_pct", "settling_time_s", "peak_time_s", "itae",
        "pm_deg", "gm_db", "ms", "stable"}}`` (lists over the factors; None where undefined).
    """
    from tuning.margins import loop_margins
    from tuning.tune import BAND, TAIL_FRACTION
    from twin.kernel import step_cost_batch
    from twin.units import rpm_to_rad_s

    c = inertia_coeffs(plant, factors)
    n = int(round(duration / dt)) + 1
    ref = np.full(n, float(plant.speed_from_rad_s(rpm_to_rad_s(float(step_rpm)))))
    out: dict = {"factors": [float(x) for x in factors]}

    def clean(a):
        return [float(v) if math.isfinite(v) else None for v in np.asarray(a, dtype=float)]
    for label, g in gain_sets.items():
        v = np.asarray(g.to_vector6(), dtype=float)
        sc = step_cost_batch(c, np.tile(v, (len(c), 1)), ref, dt, band=BAND,
                             tail_start=int((1.0 - TAIL_FRACTION) * n))
        mg = loop_margins(None, g.kind, v, dt=dt, coeffs=c)
        out[label] = {"overshoot_pct": clean(sc.overshoot_pct), "peak_time_s": clean(sc.peak_time),
                      "settling_time_s": clean(sc.settle_time), "itae": clean(sc.itae),
                      "pm_deg": clean(mg.pm_deg[0]), "gm_db": clean(mg.gm_db[0]), "ms": clean(mg.ms[0]),
                      "stable": [bool(s) for s in mg.stable[0]]}
    return out


def sweep_text(sweep: dict) -> str:
    """The sweep as a table (<= 80 columns): one line per factor, the gain sets side by side."""
    labels = [k for k in sweep if k != "factors"]

    def f(v, spec):
        return "-" if v is None else format(v, spec)
    hdr = f"{'J x':>5}" + "".join(f"{'|':>2}{lab[:6] + ' OS%':>11}{'Ts s':>7}{'PM':>6}{'GM':>5}{'Ms':>5}"
                                  for lab in labels)
    lines = ["inertia sweep (speed loop; OS overshoot, Ts settling 2 %, PM deg, GM dB)", hdr[:80],
             "-" * min(len(hdr), 80)]
    for k, fac in enumerate(sweep["factors"]):
        row = f"{fac:5.2f}"
        for lab in labels:
            s = sweep[lab]
            row += (f"{'|':>2}{f(s['overshoot_pct'][k], '11.2f')}{f(s['settling_time_s'][k], '7.3f')}"
                    f"{f(s['pm_deg'][k], '6.1f')}{f(s['gm_db'][k], '5.1f')}{f(s['ms'][k], '5.2f')}")
        lines.append(row[:80])
    return "\n".join(lines)


__all__ = ["parse_inertia_range", "inertia_coeffs", "inertia_sweep", "sweep_text", "DEFAULT_POINTS"]
