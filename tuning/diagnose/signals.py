"""Signal helpers of the diagnosis: rms, the inverse model's zero-phase filter, gap filling,
and the band the gap is measured in (a log filtered and decimated to it)."""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import signal

from twin.axislog import AxisLog
from tuning.diagnose.rules import BAND_RAISE_STEP, BAND_RAISE_STEPS, DECIMATED_RATE, FILTER_TRANSIENT, MIN_DECIMATED
from twin.errors import DataError

POSE_COLUMNS = ("q2", "q3")  # joint angles [rad] of the arm's pose the gravity of axes 2-3 depends on


@functools.lru_cache(maxsize=64)
def sos(wn: float) -> np.ndarray:
    """4th-order Butterworth low-pass at ``wn`` (fraction of Nyquist), second-order sections (cached)."""
    return signal.butter(4, wn, output="sos")


def zero_phase_rows(x: np.ndarray, dt: float, fc: float) -> np.ndarray:
    """The inverse model's filter (4th-order Butterworth, forward-backward) along the last axis."""
    return signal.sosfiltfilt(sos(round(2.0 * fc * dt, 12)), x, axis=-1)


def filled(x: np.ndarray) -> np.ndarray:
    """Short gaps (NaN) filled by linear interpolation (the inverse model refuses > 5 % missing)."""
    x = np.asarray(x, dtype=float)
    bad = ~np.isfinite(x)
    if bad.any() and not bad.all():
        idx = np.arange(x.size)
        x = x.copy()
        x[bad] = np.interp(idx[bad], idx[~bad], x[~bad])
    return x


def decimate_log(log: AxisLog, cutoff_hz: float) -> tuple[AxisLog, int]:
    """The log's motion and effort channels, zero-phase filtered at ``cutoff_hz`` and decimated.

    The gap is measured below the cut-off f_c, so the samples can be kept at 4 f_c
    (twice the Nyquist rate of the band) without losing any of it: factor
    ``m = floor(fs / (4 f_c))`` (5 for the default f_c = fs / 20). Each kept
    channel (pos or vel, i_q or effort) is first filtered with the inverse model's own
    filter (no aliasing, no phase lag), its transient (2 / (f_c dt) samples) dropped at
    both ends, then every m-th sample is kept. Fitting and
    scoring then cost m times less; the inverse model filters again at f_c (the same
    filter on every signal: the equations still hold exactly between filtered signals).

    Returns:
        (decimated log, m); m = 1 returns the log unchanged.
    """
    dt = float(np.median(np.diff(log.t)))
    m = int(math.floor(1.0 / (DECIMATED_RATE * cutoff_hz * dt) + 1e-3))  # tolerate sample-time jitter
    if m <= 1:
        return log, 1
    keep = [c for c in ("pos", "vel", "i_q", "effort") + POSE_COLUMNS if log.has(c)]
    if "pos" in keep:
        keep = [c for c in keep if c != "vel"]
    if "i_q" in keep:
        keep = [c for c in keep if c != "effort"]
    edge = int(math.ceil(FILTER_TRANSIENT / (cutoff_hz * dt)))  # this filter's transient, dropped at both ends
    if log.t.size <= 2 * edge + MIN_DECIMATED * m:
        raise DataError(f"{log.path or 'axis log'}: {log.t.size} samples are too few for the {cutoff_hz:.4g} Hz band "
                        f"(needs > {2 * edge + MIN_DECIMATED * m})")
    sl = slice(edge, log.t.size - edge, m)
    cols = {c: zero_phase_rows(filled(log.columns[c]), dt, cutoff_hz)[sl] for c in keep}
    return AxisLog.from_arrays(log.t[sl], cols, log.meta, path=log.path), m


def decimation_fits(n: int, dt: float, cutoff_hz: float) -> bool:
    """``decimate_log`` accepts a part of n samples at this band (its transients and 50 samples)."""
    m = int(math.floor(1.0 / (DECIMATED_RATE * cutoff_hz * dt) + 1e-3))
    return m <= 1 or n > 2 * int(math.ceil(FILTER_TRANSIENT / (cutoff_hz * dt))) + MIN_DECIMATED * m


def band_for_parts(fc: float, fc_max: float, n: int, dt: float, notes: list) -> float:
    """The gap's band f_c [Hz], raised (at most to ``fc_max``, the requested band) until the
    shorter part (n samples) holds its filter transients and 50 decimated samples: a band
    narrowed to half the current loop's bandwidth (fs / 80 at least) needs ~17 / f_c
    seconds per part (a 4 s log at 1 kHz: its 1.2 s held-out part fell 10 % short)."""
    if decimation_fits(n, dt, fc):
        return fc
    for k in range(1, BAND_RAISE_STEPS):
        f = fc * BAND_RAISE_STEP ** k
        if f > fc_max:
            break
        if decimation_fits(n, dt, f):
            notes.append(f"band raised from {fc:.4g} to {f:.4g} Hz: the shorter part ({n * dt:.3g} s) is too short "
                         "for the narrower band's filter transients")
            return f
    raise DataError(f"the shorter part of the log ({n} samples, {n * dt:.3g} s) is too short for the gap's "
                    f"{fc:.4g} Hz band (needs about {17.0 / (fc * dt):.0f} samples): record a longer log, pass a "
                    "larger --holdout or a separate --validate log")


def with_channel(log: AxisLog, channel: str, values: np.ndarray) -> AxisLog:
    """The log with column ``channel`` replaced by ``values`` (no path: a derived log)."""
    cols = dict(log.columns)
    cols[channel] = values
    return AxisLog.from_arrays(log.t, cols, log.meta, path=None)
