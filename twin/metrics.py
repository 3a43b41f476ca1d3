"""Step-response metrics and error integrals on explicit time vectors.

Definitions (target value r != 0, response y(t) sampled at strictly increasing t;
y is compared in the direction of r, so negative steps work the same way):

- overshoot_pct: 100 (max(y) - r) / |r| if the peak exceeds r, else 0 [%].
- peak_time_s: time of the first sample where y is largest [s].
- rise_time_s: 10-90 % rise time, t(0.9 r) - t(0.1 r), each the first crossing,
  linearly interpolated between samples [s]; ``math.inf`` if 90 % is never reached.
- settling_time_s: earliest time after which |y - r| <= band |r| holds for every later
  sample; the crossing into the band after the last sample outside it is linearly
  interpolated [s]. ``math.inf`` when the last sample is still outside the band (did
  not settle within the record). JSON writers turn inf into null.
- itae / iae / ise: integral of t|e|, |e|, e^2 over t, trapezoid rule.
- sustained oscillation (:func:`sustained_oscillation`): see its docstring; the
  reporting path (``twin.simulate``) turns it into ``UnstableError``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from twin.errors import ParameterError


@dataclass(frozen=True)
class StepMetrics:
    """Metrics of one step response (see module docstring for the definitions).

    Args:
        overshoot_pct: Overshoot [%] (>= 0).
        peak_time_s: Peak time [s].
        rise_time_s: 10-90 % rise time [s] (inf if never reached).
        settling_time_s: Settling time into the band [s] (inf if not settled).
    """

    overshoot_pct: float
    peak_time_s: float
    rise_time_s: float
    settling_time_s: float

    def __post_init__(self) -> None:
        for name in ("overshoot_pct", "peak_time_s", "rise_time_s", "settling_time_s"):
            v = float(getattr(self, name))
            if math.isnan(v) or v < 0:
                raise ParameterError(f"StepMetrics.{name} = {v!r} must be >= 0 (inf allowed)")
            object.__setattr__(self, name, v)

    def as_dict(self) -> dict:
        """The four metrics as a plain dict (JSON-able)."""
        return asdict(self)


def _check_tv(t, y, what: str = "y") -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if t.ndim != 1 or t.shape != y.shape or t.size < 2:
        raise ParameterError(f"t and {what} must be 1-D arrays of equal length >= 2, got {t.shape} and {y.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ParameterError(f"t and {what} must be finite (simulation diverged or data has gaps)")
    if np.any(np.diff(t) <= 0):
        raise ParameterError("t must be strictly increasing")
    return t, y


def _first_crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    idx = np.nonzero(y >= level)[0]
    if idx.size == 0:
        return math.inf
    k = int(idx[0])
    if k == 0:
        return float(t[0])
    y0, y1 = y[k - 1], y[k]
    return float(t[k - 1] + (level - y0) / (y1 - y0) * (t[k] - t[k - 1]))


def step_metrics(t, y, target: float, band: float = 0.02) -> StepMetrics:
    """Step metrics of response ``y`` toward ``target``.

    Args:
        t: Sample times [s], strictly increasing.
        y: Response (any unit, same as target).
        target: Final value of the step (!= 0).
        band: Settling band as a fraction of |target| (default 0.02 = 2 %).
    """
    t, y = _check_tv(t, y)
    target = float(target)
    if target == 0.0 or not math.isfinite(target):
        raise ParameterError(f"step_metrics target = {target!r} must be finite and non-zero")
    if not (0.0 < band < 1.0):
        raise ParameterError(f"step_metrics band = {band!r} must be in (0, 1)")
    z = y * math.copysign(1.0, target)   # response in the direction of the step
    r = abs(target)
    k_peak = int(np.argmax(z))
    overshoot = max(0.0, 100.0 * (z[k_peak] - r) / r)
    rise = _first_crossing(t, z, 0.9 * r) - _first_crossing(t, z, 0.1 * r)
    if math.isnan(rise):
        rise = math.inf
    dev = np.abs(z - r) - band * r
    outside = np.nonzero(dev > 0)[0]
    if outside.size == 0:
        settle = float(t[0])
    elif outside[-1] == t.size - 1:
        settle = math.inf
    else:
        k = int(outside[-1])
        d0, d1 = dev[k], dev[k + 1]           # d0 > 0 >= d1
        settle = float(t[k] + d0 / (d0 - d1) * (t[k + 1] - t[k]))
    return StepMetrics(overshoot, float(t[k_peak]), max(0.0, rise), settle)


#: Most periods compared by :func:`sustained_oscillation` (the last P against the P before).
OSCILLATION_PERIODS = 3
#: Damping ratio below which an oscillation counts as sustained [-]. A linear mode of
#: damping ratio zeta decays by exp(-2 pi zeta P / sqrt(1 - zeta^2)) over P periods (0.83
#: over 3 periods at 0.01). A limit cycle (ratio ~1) or a growing oscillation (> 1) is
#: far from it, a commissioned loop (zeta 0.3-1) is far on the other side; a loop damped
#: less than 1 % rings for more than 16 periods per e-fold, unusable as a servo.
OSCILLATION_ZETA = 0.01


@dataclass(frozen=True)
class Oscillation:
    """A sustained oscillation found by :func:`sustained_oscillation`.

    Args:
        period_s: Mean period over the last periods [s].
        amplitude: Largest |y - target| over the last periods [unit of y].
        ratio: That amplitude / the largest over the periods before [-] (>= the threshold).
        periods: P, the periods in each of the two windows compared.
        start_s: Start of the periods judged [s].
    """

    period_s: float
    amplitude: float
    ratio: float
    start_s: float
    periods: int


def sustained_oscillation(t, y, target: float, band: float = 0.02, *, periods: int = OSCILLATION_PERIODS,
                          zeta: float = OSCILLATION_ZETA) -> Oscillation | None:
    """The oscillation about ``target`` that does not die out by the end of the record, if any.

    Excursions are the stretches where y leaves the settling band (|y - r| > band |r|);
    consecutive ones on the same side are one. An oscillation is excursions alternating
    above and below the band, two per period. With P = min(``periods``, excursions // 4)
    >= 1, it is sustained when (1) the last excursion lies within one period of the
    record's end (not settled) and (2) the largest |y - r| over the last P periods is at
    least exp(-2 pi zeta P / sqrt(1 - zeta^2)) times that over the P periods before: the
    envelope decays slower than a linear mode of damping ratio ``zeta`` (see
    :data:`OSCILLATION_ZETA`). A monotonic approach (slow settling, a current-limited
    ramp, a reference the voltage limit cannot reach) never alternates, and a damped
    ringing dies out or decays faster: neither counts. Fewer than two periods in the
    record cannot be judged (None).

    Args:
        t: Sample times [s], strictly increasing.
        y: Response (any unit, same as target).
        target: Final value of the step (!= 0).
        band: Settling band as a fraction of |target|: smaller ripple counts as settled.
        periods: P, the periods compared.
        zeta: Damping-ratio threshold [-].

    Returns:
        :class:`Oscillation`, or None when the response is not a sustained oscillation.
    """
    t, y = _check_tv(t, y)
    target = float(target)
    if target == 0.0 or not math.isfinite(target):
        raise ParameterError(f"sustained_oscillation target = {target!r} must be finite and non-zero")
    e = (y - target) * math.copysign(1.0, target)
    side = np.where(e > band * abs(target), 1, np.where(e < -band * abs(target), -1, 0))
    out = np.nonzero(side)[0]
    if out.size == 0:
        return None
    starts = out[np.concatenate(([0], np.nonzero(np.diff(side[out]))[0] + 1))]  # first sample of each excursion
    p = min(int(periods), starts.size // 4)
    if p < 1:
        return None
    n = 2 * p                                       # excursions per window (two per period)
    a, b = starts[-2 * n], starts[-n]
    period = 2.0 * (t[starts[-1]] - t[b]) / (n - 1)
    if t[-1] - t[out[-1]] > period:                 # the last excursion ended a period ago: settled
        return None
    before, last = float(np.max(np.abs(e[a:b]))), float(np.max(np.abs(e[b:])))
    ratio = last / before
    if ratio < math.exp(-2.0 * math.pi * zeta * p / math.sqrt(1.0 - zeta * zeta)):
        return None
    return Oscillation(period_s=float(period), amplitude=last, ratio=ratio, start_s=float(t[b]), periods=p)


def rms(x) -> float:
    """Root mean square of ``x`` [unit of x]; 0.0 for an empty array."""
    return float(np.sqrt(np.mean(np.square(x)))) if np.size(x) else 0.0


def itae(t, e) -> float:
    """Integral of t |e(t)| dt (trapezoid) [unit of e * s^2]."""
    t, e = _check_tv(t, e, "e")
    return float(np.trapezoid(t * np.abs(e), t))


def iae(t, e) -> float:
    """Integral of |e(t)| dt (trapezoid) [unit of e * s]."""
    t, e = _check_tv(t, e, "e")
    return float(np.trapezoid(np.abs(e), t))


def ise(t, e) -> float:
    """Integral of e(t)^2 dt (trapezoid) [unit of e ^2 * s]."""
    t, e = _check_tv(t, e, "e")
    return float(np.trapezoid(e * e, t))


__all__ = ["StepMetrics", "step_metrics", "rms", "Oscillation", "sustained_oscillation", "OSCILLATION_PERIODS",
           "OSCILLATION_ZETA", "itae", "iae", "ise"]
