"""Which samples a diagnosis can use: the suitability check of a log and the time split into a
training and a held-out part."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tuning.diagnose.rules import (CONSTANT_SPEED_DEVIATION, CONSTANT_SPEED_SHARE, DEFAULT_HOLDOUT, HELD_FIRST_MOVING,
                                   MIN_DURATION_PERIODS, MIN_SAMPLES, REVERSAL_SPEED)
from tuning.inverse_model import filtered_motion
from twin.axislog import AxisLog
from twin.errors import DataError, LogFormatError, ParameterError


def motion_view(log: AxisLog) -> AxisLog:
    """The log with only its motion and effort columns (no copy): what the suitability check and
    the time split filter. Their speed is the same (it comes from pos or vel alone); dropping
    u_q skips the voltage equation's splines (a 1.2 M-row log: ~300 MB and seconds)."""
    return replace(log, columns={c: a for c, a in log.columns.items() if c in ("pos", "vel", "i_q", "effort")})


def check_suitable(log: AxisLog, what: str = "log") -> None:
    """Raise DataError / LogFormatError saying what the log lacks for a diagnosis.

    Checks: an effort channel (``i_q`` or ``effort``), a motion channel, enough samples,
    actual motion, and speed variation (constant speed alone cannot separate inertia
    from friction).
    """
    where = f"{what} {log.path}" if log.path is not None else what
    if not (log.has("i_q") or log.has("effort")):
        raise LogFormatError(f"{where}: no effort channel ('i_q' or 'effort'); the diagnosis measures the gap on "
                             "the effort (position tracking hides model error behind the feedback loop)")
    if not (log.has("pos") or log.has("vel")):
        raise LogFormatError(f"{where}: no motion channel ('pos' or 'vel'); the twin predicts effort from motion")
    if len(log) < MIN_SAMPLES:
        raise DataError(f"{where}: {len(log)} samples; a diagnosis needs at least {MIN_SAMPLES} "
                        "(training and held-out parts must each survive the filter transients)")
    s = filtered_motion(motion_view(log))
    v = s.vel
    v_s = float(np.percentile(np.abs(v), 99))
    span = float(np.ptp(s.pos))
    if v_s <= 0 or span <= 0 or not np.isfinite(v_s):
        raise DataError(f"{where}: the axis does not move (speed ~ 0 throughout); record a motion "
                        "(reversals, accelerations) to diagnose")
    dur = float(s.t[-1] - s.t[0])
    if dur * s.cutoff_hz < MIN_DURATION_PERIODS / max(1.0 - DEFAULT_HOLDOUT, 0.1):
        raise DataError(f"{where}: {dur:.3g} s of usable samples; a diagnosis needs at least "
                        f"{MIN_DURATION_PERIODS / (1 - DEFAULT_HOLDOUT) / s.cutoff_hz:.3g} s at this sample rate")
    dev = np.abs(v - np.median(v))
    if np.mean(dev > CONSTANT_SPEED_DEVIATION * v_s) < CONSTANT_SPEED_SHARE:
        raise DataError(f"{where}: constant speed only (speed varies by < 10 % on 98 % of the samples); inertia, "
                        "friction and offset cannot be separated; record accelerations and reversals")


def _reversals(log: AxisLog, v_scale: float) -> tuple[int, float]:
    """Speed reversals of a log (sign changes between excursions beyond 5 % of v_scale) and
    the share of its samples beyond that speed."""
    v = filtered_motion(motion_view(log)).vel
    moving = np.abs(v) > REVERSAL_SPEED * v_scale
    sg = np.sign(v[moving])
    return int(np.sum(sg[1:] != sg[:-1])), float(np.mean(moving))


def time_split(log: AxisLog, holdout: float) -> tuple[AxisLog, AxisLog, str, bool]:
    """(train, held, validation text, held_first): the last ``holdout`` of the log held out,
    or the FIRST when the first part has no speed reversal and the rest does (and the first
    ``holdout`` moves on at least half of its samples: a standstill validates nothing).

    Friction changes sign with the speed: on a training part that never reverses it is
    collinear with the offset (tau_c sign(v) = const), its fit is arbitrary and fails on a
    held-out part that reverses (development log: Coulomb -197 % held-out, the log missed).
    The choice uses the motion only (never the gap).
    """
    train, held = log.split(1.0 - holdout)
    v_scale = float(np.percentile(np.abs(filtered_motion(motion_view(log)).vel), 99))
    last = (train, held, f"time split: the last {holdout:.0%} of the log (t >= {held.t[0]:.6g} s) held out; "
            f"fitted on the first {1 - holdout:.0%}", False)
    try:
        if _reversals(train, v_scale)[0] > 0 or _reversals(held, v_scale)[0] == 0:
            return last
        held2, train2 = log.split(holdout)
        if _reversals(train2, v_scale)[0] == 0 or _reversals(held2, v_scale)[1] < HELD_FIRST_MOVING:
            return last
    except (DataError, ParameterError):  # a part too short for the filter: keep the default
        return last
    return (train2, held2, f"time split: the first {holdout:.0%} of the log (t < {train2.t[0]:.6g} s) held out; "
            f"fitted on the last {1 - holdout:.0%} (the first {1 - holdout:.0%} has no speed reversal, the rest "
            "has: friction's sign change is identifiable only where the speed reverses)", True)
