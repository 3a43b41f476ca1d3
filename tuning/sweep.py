"""The inertia sweep report: overshoot, settling and speed-loop margins of gain sets over J x factors.

``servotwin tune --inertia-range LO,HI`` prints it for the PI seed and the FOPI side by
side (:func:`sweep_text`) and writes it to the tune/1 JSON (``robust.sweep``). The
factors and the scaled plants are :mod:`tuning.robust`'s; the metrics are the tuning
cost's (one kernel pass, ``tuning.tune.BAND``), the margins :func:`tuning.margins.loop_margins`.
"""

from __future__ import annotations

import math

import numpy as np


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

    from tuning.robust import inertia_coeffs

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


__all__ = ["inertia_sweep", "sweep_text"]
