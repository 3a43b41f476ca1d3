"""Where the sim-to-real gap lies: operating regimes, position bins and frequency bands.

The gap (residual ``r = effort_measured - effort_twin``) is split three ways:

* **by operating regime** -- every sample gets exactly one label, by priority:

  1. ``reversal``: the speed passes through the low-speed band with a sign change
     (a real reversal, not chatter at standstill), plus ``reversal_margin`` [s] on
     each side;
  2. ``low_speed``: ``|v| < low_speed_frac * v_scale`` (standstill, creeping);
  3. ``acceleration``: ``|a| > accel_frac * a_scale``;
  4. ``high_effort``: ``|effort| > effort_frac * effort_scale``;
  5. ``constant_speed``: everything else (moving, little acceleration).

  The scales are the log's OWN ranges: the 99th percentile of ``|v|``, ``|a|`` and
  ``|effort|`` (robust to single spikes), so the same thresholds fit a 0.2 m ball screw
  and a 3000 rpm servo motor. ``time_share`` and ``gap_share`` (share of the squared
  gap) each sum to 1 over the split.
* **by position**: equal-width bins over the range of the measured position.
* **by frequency**: the Welch power spectrum of the residual and its share per
  decade band.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from twin.errors import DataError
from twin.metrics import rms
from twin.params import check_range

REGIME_NAMES: tuple[str, ...] = ("reversal", "low_speed", "acceleration", "high_effort", "constant_speed")


@dataclass(frozen=True)
class RegimeThresholds:
    """Thresholds of the regime split, relative to the log's own ranges.

    Args:
        low_speed_frac: ``low_speed`` below this fraction of the speed scale [-].
        accel_frac: ``acceleration`` above this fraction of the acceleration scale [-].
        effort_frac: ``high_effort`` above this fraction of the effort scale [-].
        reversal_margin: Time added on each side of a reversal's low-speed passage [s].
        scale_percentile: Percentile of ``|x|`` that defines a scale [%].
    """

    low_speed_frac: float = 0.05
    accel_frac: float = 0.3
    effort_frac: float = 0.7
    reversal_margin: float = 0.01
    scale_percentile: float = 99.0

    def __post_init__(self) -> None:
        o = type(self).__name__
        for name in ("low_speed_frac", "accel_frac", "effort_frac"):
            object.__setattr__(self, name, check_range(o, name, getattr(self, name), 0.0, 1.0, lo_open=True, hi_open=True))
        object.__setattr__(self, "reversal_margin", check_range(o, "reversal_margin", self.reversal_margin, 0.0, 10.0))
        object.__setattr__(self, "scale_percentile",
                           check_range(o, "scale_percentile", self.scale_percentile, 50.0, 100.0))


@dataclass(frozen=True)
class RegimeSplit:
    """One regime label per sample.

    Attributes:
        labels: Index into ``names`` per sample, int8[T].
        names: The regime names (``REGIME_NAMES``).
        scales: The log's own scales used: ``{"speed", "accel", "effort"}`` [SI].
        thresholds: The thresholds that made the split.
    """

    labels: np.ndarray
    names: tuple[str, ...]
    scales: dict
    thresholds: RegimeThresholds

    def mask(self, name: str) -> np.ndarray:
        """Boolean mask of the samples in regime ``name``."""
        if name not in self.names:
            raise DataError(f"unknown regime {name!r}; valid regimes: {', '.join(self.names)}")
        return self.labels == self.names.index(name)

    def time_shares(self) -> dict[str, float]:
        """Fraction of samples in each regime (sums to 1)."""
        n = self.labels.size
        return {name: float(np.count_nonzero(self.labels == k)) / n for k, name in enumerate(self.names)}


def _scale(x: np.ndarray, percentile: float) -> float:
    return float(np.percentile(np.abs(x), percentile))


def _reversal_mask(t: np.ndarray, vel: np.ndarray, low: float, margin: float) -> np.ndarray:
    """Samples of low-speed passages whose speed sign differs before and after, plus margin."""
    slow = np.abs(vel) < low
    mask = np.zeros(vel.size, dtype=bool)
    edges = np.diff(np.concatenate(([0], slow.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # [start, end)
    # A sign change without any sample inside the band (fast crossing) is a reversal too.
    cross = np.flatnonzero((np.sign(vel[:-1]) * np.sign(vel[1:]) < 0) & ~slow[:-1] & ~slow[1:])
    starts = np.concatenate((starts, cross + 1))
    ends = np.concatenate((ends, cross + 1))
    for s, e in zip(starts, ends):
        if s == 0 or e >= vel.size:
            continue  # begins or ends the log: standstill, not a reversal
        if np.sign(vel[s - 1]) * np.sign(vel[e]) < 0:
            lo = np.searchsorted(t, t[s - 1] - margin, side="left")
            hi = np.searchsorted(t, t[e] + margin, side="right")
            mask[lo:hi] = True
    return mask


def classify_regimes(t: np.ndarray, vel: np.ndarray, acc: np.ndarray, effort: np.ndarray,
                     thresholds: RegimeThresholds | None = None) -> RegimeSplit:
    """Label every sample with one operating regime (see the module docstring).

    Args:
        t: Sample times [s], strictly increasing.
        vel: Axis velocity [rad/s or m/s].
        acc: Axis acceleration [rad/s^2 or m/s^2].
        effort: Measured effort (current [A] or torque/force [N m / N]).
        thresholds: Split thresholds (defaults: ``RegimeThresholds()``).

    Returns:
        The split, with the scales it used.

    Raises:
        DataError: If the arrays differ in length, hold non-finite values, or the log has
            no motion (speed scale 0).
    """
    th = thresholds or RegimeThresholds()
    t, vel, acc, effort = (np.asarray(x, dtype=float) for x in (t, vel, acc, effort))
    if not (t.shape == vel.shape == acc.shape == effort.shape) or t.ndim != 1:
        raise DataError(f"regime split needs 1-D arrays of one length; got t{t.shape}, vel{vel.shape}, "
                        f"acc{acc.shape}, effort{effort.shape}")
    if not all(np.all(np.isfinite(x)) for x in (t, vel, acc, effort)):
        raise DataError("regime split needs finite samples; fill or drop missing samples first")
    v_s, a_s, e_s = (_scale(x, th.scale_percentile) for x in (vel, acc, effort))
    if v_s <= 0.0:
        raise DataError("the log has no motion (speed is zero throughout): no regime split possible")
    low = th.low_speed_frac * v_s
    labels = np.full(t.size, REGIME_NAMES.index("constant_speed"), dtype=np.int8)
    # Assign from lowest to highest priority so the highest priority wins.
    labels[np.abs(effort) > th.effort_frac * e_s] = REGIME_NAMES.index("high_effort")
    labels[np.abs(acc) > th.accel_frac * a_s] = REGIME_NAMES.index("acceleration")
    labels[np.abs(vel) < low] = REGIME_NAMES.index("low_speed")
    labels[_reversal_mask(t, vel, low, th.reversal_margin)] = REGIME_NAMES.index("reversal")
    return RegimeSplit(labels, REGIME_NAMES, {"speed": v_s, "accel": a_s, "effort": e_s}, th)


def gap_by_regime(residual: np.ndarray, split: RegimeSplit, *, after: np.ndarray | None = None) -> list[dict]:
    """Share of time and of squared gap per regime, largest gap share first.

    Args:
        residual: Held-out gap per sample (measured - twin) [effort unit].
        split: The regime split of the same samples.
        after: Optional gap after the selected effects were added (same samples); adds
            ``rms_before``, ``rms_after`` and ``reduction`` per regime.

    Returns:
        ``[{"regime", "time_share", "gap_share", "rms_before"[, "rms_after", "reduction"]}]``
        for the regimes present (time share > 0); ``time_share`` and ``gap_share`` each
        sum to 1. ``gap_share`` is ``None`` if the residual is exactly zero.
    """
    r = np.asarray(residual, dtype=float)
    if r.shape != split.labels.shape:
        raise DataError(f"residual has {r.size} samples, the regime split {split.labels.size}")
    total = float(np.sum(r * r))
    rows = []
    for k, name in enumerate(split.names):
        m = split.labels == k
        n = int(np.count_nonzero(m))
        if n == 0:
            continue
        sq = float(np.sum(r[m] ** 2))
        row = {"regime": name, "time_share": n / r.size, "gap_share": sq / total if total > 0 else None,
               "rms_before": float(np.sqrt(sq / n))}
        if after is not None:
            rms_a = rms(np.asarray(after, dtype=float)[m])
            row["rms_after"] = rms_a
            row["reduction"] = 1.0 - rms_a / row["rms_before"] if row["rms_before"] > 0 else None
        rows.append(row)
    rows.sort(key=lambda d: -(d["gap_share"] or 0.0))
    return rows


def gap_by_position(pos: np.ndarray, residual: np.ndarray, bins: int = 12) -> list[dict]:
    """Share of time and of squared gap per equal-width position bin.

    Args:
        pos: Measured axis position [rad or m].
        residual: Gap per sample [effort unit].
        bins: Number of bins (>= 1).

    Returns:
        ``[{"lo", "hi", "time_share", "gap_share", "rms"}]`` in position order
        (empty bins omitted).
    """
    pos, r = np.asarray(pos, dtype=float), np.asarray(residual, dtype=float)
    if pos.shape != r.shape:
        raise DataError(f"position has {pos.size} samples, residual {r.size}")
    lo, hi = float(np.min(pos)), float(np.max(pos))
    if hi <= lo:
        hi = lo + 1e-12
    edges = np.linspace(lo, hi, int(bins) + 1)
    idx = np.clip(np.searchsorted(edges, pos, side="right") - 1, 0, int(bins) - 1)
    total = float(np.sum(r * r))
    rows = []
    for k in range(int(bins)):
        m = idx == k
        n = int(np.count_nonzero(m))
        if n == 0:
            continue
        sq = float(np.sum(r[m] ** 2))
        rows.append({"lo": float(edges[k]), "hi": float(edges[k + 1]), "time_share": n / r.size,
                     "gap_share": sq / total if total > 0 else None, "rms": float(np.sqrt(sq / n))})
    return rows


def residual_spectrum(residual: np.ndarray, dt: float, *, nperseg: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Welch power spectral density of the gap.

    Args:
        residual: Gap per sample [effort unit].
        dt: Sample time [s].
        nperseg: Welch segment length (default: ~1/8 of the log, at most 4096, >= 16).

    Returns:
        ``(f [Hz], psd [unit^2/Hz])``.
    """
    r = np.asarray(residual, dtype=float)
    if nperseg is None:
        nperseg = int(min(4096, max(16, r.size // 8)))
    return signal.welch(r - r.mean(), fs=1.0 / dt, nperseg=min(nperseg, r.size))


def gap_by_frequency(residual: np.ndarray, dt: float) -> dict:
    """Share of the gap's power per decade band and the spectral peak.

    Args:
        residual: Gap per sample [effort unit].
        dt: Sample time [s].

    Returns:
        ``{"peak_hz", "bands": [{"lo_hz", "hi_hz", "power_share"}]}``; the bands are
        decades from 0.1 Hz to the Nyquist frequency (the first starts at 0 Hz) and
        their shares sum to 1.
    """
    f, p = residual_spectrum(residual, dt)
    nyq = 0.5 / dt
    edges = [0.0] + [10.0 ** k for k in range(0, 6) if 10.0 ** k < nyq] + [nyq * (1 + 1e-9)]
    total = float(np.sum(p))
    bands = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (f >= lo) & (f < hi)
        bands.append({"lo_hz": float(lo), "hi_hz": float(min(hi, nyq)),
                      "power_share": float(np.sum(p[m]) / total) if total > 0 else None})
    peak = float(f[1:][np.argmax(p[1:])]) if f.size > 1 and total > 0 else None
    return {"peak_hz": peak, "bands": bands}
