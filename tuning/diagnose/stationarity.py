"""Do the training and held-out parts come from the same plant? A state-matched, lasting rise of
the baseline's residual that starts inside training (``check_stationarity``)."""

from __future__ import annotations

import math

import numpy as np

from tuning.diagnose.evaluator import Evaluator, Scored
from tuning.diagnose.rules import (N_CELLS, POS_BINS, STATE_ACCELERATION, STATE_MIN_SAMPLES, STATE_SPEEDS,
                                   STATIONARITY_COVERAGE, STATIONARITY_EXCESS, STATIONARITY_MIN_AFTER,
                                   STATIONARITY_RATIO, STATIONARITY_WINDOWS)
from tuning.diagnose.signals import decimate_log
from tuning.inverse_model import fit_inverse
from twin.axislog import AxisLog
from twin.errors import DataError, ParameterError
from twin.metrics import rms


def _state_cells(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, pos_range: tuple, v_scale: float,
                 a_scale: float) -> np.ndarray:
    """Operating-state cell of each sample [0..N_CELLS-1]: standstill (|v| < 5 % of v_scale) or
    the speed's sign x 3 magnitude bins (5-30-60-100 %), times |acc| below / above 30 % of
    a_scale, times ``POS_BINS`` equal bins of ``pos_range`` (gravity and other pose-dependent
    loads change with the position: a stretch at new positions is not "the same state")."""
    av = np.abs(vel) / max(v_scale, 1e-300)
    mag = np.digitize(av, STATE_SPEEDS)  # 0 standstill, 1..3
    sv = np.where(mag == 0, 0, np.where(vel > 0, mag, mag + 3))  # 0..6
    lo, hi = pos_range
    pb = np.clip(((pos - lo) / max(hi - lo, 1e-300) * POS_BINS).astype(int), 0, POS_BINS - 1)
    return (sv * 2 + (np.abs(acc) > STATE_ACCELERATION * a_scale)) * POS_BINS + pb


def _state_matched_rise(cells_a, r_a, cells_x, r_x, min_n: int = STATE_MIN_SAMPLES) -> tuple[float, float, float]:
    """rms of stretch X relative to what stretch A's residual level per state cell predicts for
    X's mix of states; the share of X's samples in cells both stretches visit; the rms excess
    sqrt(mean(r_x^2) - predicted) over those samples [channel unit]."""
    n_cells = N_CELLS
    na = np.bincount(cells_a, minlength=n_cells)
    msa = np.bincount(cells_a, weights=r_a * r_a, minlength=n_cells) / np.maximum(na, 1)
    nx = np.bincount(cells_x, minlength=n_cells)
    ssx = np.bincount(cells_x, weights=r_x * r_x, minlength=n_cells)
    ok = (na >= min_n) & (nx >= min_n)
    if not ok.any():
        return 1.0, 0.0, 0.0
    pred, ss, n = float(np.sum(nx[ok] * msa[ok])), float(np.sum(ssx[ok])), float(nx[ok].sum())
    rise = math.sqrt(ss / pred) if pred > 0 else 1.0
    return rise, n / max(float(nx.sum()), 1.0), math.sqrt(max(ss - pred, 0.0) / n)


def _level_change(s_tr, r_tr: np.ndarray, s_he, r_he: np.ndarray, scale: float) -> dict:
    """The strongest lasting, state-matched rise of the residual level that starts inside training.

    For each candidate change time t_c on a grid of ``STATIONARITY_WINDOWS`` steps, with at
    least ``STATIONARITY_MIN_AFTER`` steps of training on each side: A = training before
    t_c, B = training after, C = held-out. Each stretch's residual is compared with A's in
    the same operating states (``_state_cells``: standstill, speed sign and size,
    acceleration, position), so an effect that some speeds, reversals or poses excite
    raises B or C only as far as those states are new; rise = min(ratio B / A, ratio C / A), counted where >= half
    of B's and C's samples lie in states A visited; ``excess``: the smaller of B's and C's
    rms excess over A's level, relative to ``scale`` (the measured channel's rms). Returns
    {t_change [s], rise, coverage, excess, judged (some t_c had the coverage)}.
    """
    v_scale = float(np.percentile(np.abs(np.concatenate([s_tr.vel, s_he.vel])), 99))
    a_scale = float(np.percentile(np.abs(np.concatenate([s_tr.acc, s_he.acc])), 99))
    pos_all = np.concatenate([s_tr.pos, s_he.pos])
    pr = (float(np.min(pos_all)), float(np.max(pos_all)))
    c_tr = _state_cells(s_tr.pos, s_tr.vel, s_tr.acc, pr, v_scale, a_scale)
    c_he = _state_cells(s_he.pos, s_he.vel, s_he.acc, pr, v_scale, a_scale)
    t = s_tr.t
    grid = np.linspace(float(t[0]), float(max(t[-1], s_he.t[-1])), STATIONARITY_WINDOWS + 1)[1:-1]
    step = grid[1] - grid[0] if grid.size > 1 else math.inf
    best = {"t_change": None, "rise": 1.0, "coverage": 0.0, "excess": 0.0, "judged": False}
    for tc in grid:
        if tc - t[0] < STATIONARITY_MIN_AFTER * step or t[-1] - tc < STATIONARITY_MIN_AFTER * step:
            continue
        a, b = t < tc, t >= tc
        rb, cov_b, eb = _state_matched_rise(c_tr[a], r_tr[a], c_tr[b], r_tr[b])
        rc, cov_c, ec = _state_matched_rise(c_tr[a], r_tr[a], c_he, r_he)
        if min(cov_b, cov_c) < STATIONARITY_COVERAGE:
            continue
        best["judged"] = True
        rise = min(rb, rc)
        if rise > best["rise"]:
            best.update(t_change=float(tc), rise=rise, coverage=min(cov_b, cov_c),
                        excess=min(eb, ec) / scale if scale > 0 else 0.0)
    return best


def _flipped(s):
    """A filtered log's t, vel, acc, measured in reversed time (t -> -t), for ``_level_change``."""
    from types import SimpleNamespace
    return SimpleNamespace(t=-s.t[::-1], pos=s.pos[::-1], vel=s.vel[::-1], acc=s.acc[::-1],
                           measured=s.measured[::-1])


def check_stationarity(base: Scored, ev: Evaluator, reverse: bool = False) -> dict:
    """Do the training and held-out parts come from the same plant?

    ``_level_change`` on the residual of J, B, offset fitted on training, on the MEASURED
    effort against the measured motion (the mechanics alone: a payload changes them, a
    voltage limit or a delay of the current loop does not); and the same model re-matched
    on the held-out part, for the reader (J, B, offset with 95 % intervals on each part).
    """
    views = []
    for lg in (ev.raw_train, ev.raw_held):
        cols = {c: lg.columns[c] for c in ("pos", "vel", "i_q", "effort") if lg.has(c)}
        views.append(decimate_log(AxisLog.from_arrays(lg.t, cols, lg.meta), ev.cutoff_hz)[0])
    tr, he = views
    fit = fit_inverse(tr, cutoff_hz=ev.cutoff_hz)
    s_tr, s_he = fit.filtered(tr), fit.filtered(he)
    r_he = s_he.measured - fit.predict_filtered(s_he)
    scale = rms(np.concatenate([s_tr.measured, s_he.measured]))
    if reverse:  # the held-out part came first: the same test in reversed time
        lc = _level_change(_flipped(s_tr), fit.residual[::-1], _flipped(s_he), r_he[::-1], scale)
        if lc["t_change"] is not None:
            lc["t_change"] = -lc["t_change"]
    else:
        lc = _level_change(s_tr, fit.residual, s_he, r_he, scale)
    same = not (lc["rise"] >= STATIONARITY_RATIO and lc["excess"] >= STATIONARITY_EXCESS)
    out = {"same_plant": same if lc["judged"] else None, "channel": s_tr.channel, "level_change": lc,
           "rule": {"windows": STATIONARITY_WINDOWS, "min_training_windows_after": STATIONARITY_MIN_AFTER,
                    "rise": STATIONARITY_RATIO, "excess": STATIONARITY_EXCESS}}
    try:
        fit_h = fit_inverse(he, cutoff_hz=ev.cutoff_hz)
        out["rematched"] = {n: {"train": fit.params[n], "held": fit_h.params[n],
                                "train_ci95": fit.ci95.get(n), "held_ci95": fit_h.ci95.get(n)}
                            for n in ("J", "B", "offset") if n in fit.params and n in fit_h.params}
    except (DataError, ParameterError, ValueError) as exc:
        out["rematched"] = None
        out["rematched_reason"] = str(exc)
    if not lc["judged"]:
        out["reason"] = ("not judged: no change time leaves half of the later stretches in operating states "
                         "(speed, acceleration, position cells, >= 10 samples) the earlier training visited")
    return out
