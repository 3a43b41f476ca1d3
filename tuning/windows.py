"""Big logs: fit and score on the most informative stretch of each part, not on all of it.

A log of more than ``WindowRule.max_rows`` samples (default 200,000: 100 s at 2 kHz) is
not matched or diagnosed whole; at or below it nothing changes. Above it:

1. The log is split into training and held-out parts exactly as for a small log (the
   caller's time split, or a separate ``--validate`` log): the windows never mix them.
2. In each part ONE contiguous window is kept (every stage -- filters, the closed-loop
   replay, the current-loop replay -- needs contiguous samples): ``train_rows`` samples
   of training, and of the held-out part the same share as the split
   (``train_rows * holdout / (1 - holdout)``; a separate validation log: ``train_rows / 2``).
   The budget is in samples because the cost is: ``MATCH_RULE`` 120,000 (the matcher's
   replays are cheap per sample), ``DIAGNOSE_RULE`` 40,000 (eight effects, scans and PSO
   stages per sample); both fit a 1.2 M-row log in well under 15 s on 2 cores.
3. The window is the one with the most information about the rigid-axis model
   ``effort = J acc + B vel + F_c sign(vel) + offset``: D-optimal design, the largest
   ``log det`` of the normalized information matrix ``sum phi phi^T`` of the regressors
   ``phi = (acc, vel, sign(vel), 1)`` (motion only, from ``pos`` or ``vel``: never the
   effort or the gap, so the choice cannot favour a good fit). Idle or cruising stretches
   (acc ~ 0 or no reversal) have a near-singular matrix and lose to stretches with steps
   and reversals. Candidates start every 1/20 window; ties go to the earliest.
4. Each window is preceded by ``lead_s`` of the same part (a lead-in): replays run over it
   first, so the twin enters the window in the drive's state (the loop forgets its initial
   state within a few closed-loop time constants); the lead-in is never scored. The
   matcher's 1 s global stage takes the most informative second of the training window by
   the same rule (a long window may open with a standstill). The
   stationarity of the plant between the two windows is then checked by the diagnosis as
   for any log (``tuning.diagnose.stationarity``).

The choice is reported as a sentence (``Windows.message``) and a JSON object
(``Windows.as_dict``) by ``servotwin match`` and ``servotwin diagnose``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.errors import ParameterError

__all__ = ["MAX_ROWS", "MATCH_RULE", "DIAGNOSE_RULE", "WindowRule", "Window", "Windows", "informative_window",
           "choose_windows"]

MAX_ROWS = 200_000  # logs with more samples are windowed (the default rule) [-]
BLOCK_S = 0.01  # motion is averaged over 10 ms blocks before differencing (the mechanics' time scale) [s]


@dataclass(frozen=True)
class WindowRule:
    """When and how a big log is windowed (module docstring).

    Args:
        max_rows: A log (both parts of a split together, or either of two separate logs)
            with more samples is windowed [-].
        train_rows: Samples of the training window [-].
        lead_s: Lead-in replayed before each window, not scored [s].
    """

    max_rows: int = MAX_ROWS
    train_rows: int = 40_000
    lead_s: float = 1.0

    def __post_init__(self):
        if not (isinstance(self.max_rows, int) and isinstance(self.train_rows, int)
                and 0 < self.train_rows <= self.max_rows):
            raise ParameterError(f"WindowRule: need integers 0 < train_rows ({self.train_rows!r}) <= max_rows "
                                 f"({self.max_rows!r})")
        if not (isinstance(self.lead_s, (int, float)) and math.isfinite(self.lead_s) and self.lead_s >= 0):
            raise ParameterError(f"WindowRule: lead_s = {self.lead_s!r} must be a number >= 0 [s]")

    def applies(self, n_rows: int) -> bool:
        """True when a log of ``n_rows`` samples is windowed."""
        return n_rows > self.max_rows


MATCH_RULE = WindowRule(train_rows=120_000)  # servotwin match (60 s at 2 kHz)
DIAGNOSE_RULE = WindowRule(train_rows=40_000)  # servotwin diagnose (20 s at 2 kHz)


@dataclass(frozen=True)
class Window:
    """One window: samples ``start:stop`` of its log, scored after ``lead`` samples before it.

    Attributes:
        lead_start: First sample of the lead-in (``start - lead``) [index].
        start, stop: The scored window [index, index).
        score: log det of its normalized information matrix [-] (-inf: singular).
        t0, t1: Its time span [s].
    """

    lead_start: int
    start: int
    stop: int
    score: float
    t0: float
    t1: float

    @property
    def rows(self) -> int:
        """Samples in the window (lead-in excluded)."""
        return self.stop - self.start

    @property
    def lead(self) -> int:
        """Samples of lead-in before the window (replayed, never scored)."""
        return self.start - self.lead_start


def _motion(log, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray, int, float]:
    """(vel, acc) per 10 ms block of samples [lo, hi) [unit/s, unit/s^2], block length, dt [s]."""
    t = np.asarray(log.t[lo:hi])
    dt = float(np.median(np.diff(t[: min(t.size, 10_000)])))
    b = max(1, int(round(BLOCK_S / dt)))
    nb = t.size // b
    use_pos = log.has("pos")
    x = np.asarray(log.columns["pos" if use_pos else "vel"][lo:lo + nb * b], dtype=float)
    bad = ~np.isfinite(x)
    if bad.any():
        idx = np.flatnonzero(~bad)
        x = np.interp(np.arange(x.size), idx, x[idx])
    m = x.reshape(nb, b).mean(axis=1)
    v = np.gradient(m, b * dt) if use_pos else m
    return v, np.gradient(v, b * dt), b, dt


def _window_scores(v: np.ndarray, a: np.ndarray, width: int, first: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """(first block, log det) of every window of ``width`` blocks starting at block >= ``first``."""
    v_s = float(np.percentile(np.abs(v), 99)) or 1.0
    a_s = float(np.percentile(np.abs(a), 99)) or 1.0
    vn = v / v_s
    sg = np.where(np.abs(vn) > 0.05, np.sign(vn), 0.0)  # as the diagnosis counts reversals: beyond 5 %
    phi = np.stack([a / a_s, vn, sg, np.ones_like(vn)])  # [4, blocks]
    iu = np.triu_indices(4)
    c = np.concatenate([np.zeros((10, 1)), np.cumsum(phi[iu[0]] * phi[iu[1]], axis=1)], axis=1)
    starts = np.arange(first, v.size - width + 1, step)
    sums = (c[:, starts + width] - c[:, starts]) / width  # [10, candidates]
    m = np.zeros((starts.size, 4, 4))
    m[:, iu[0], iu[1]] = sums.T
    m[:, iu[1], iu[0]] = sums.T
    sign, logdet = np.linalg.slogdet(m)
    return starts, np.where(sign > 0, logdet, -np.inf)


def informative_window(log, lo: int, hi: int, rows: int, lead_s: float) -> Window:
    """The most informative window of ``rows`` samples of ``log`` within samples [lo, hi).

    Its lead-in lies in [lo, hi) too; a part too short for both shortens the lead-in
    first, then the window.
    """
    v, a, b, dt = _motion(log, lo, hi)
    lead = min(int(round(lead_s / dt)), max(hi - lo - rows, 0))
    rows = min(rows, hi - lo - lead)
    width = rows // b
    first = -(-lead // b)  # the lead-in fits before the window
    start, score = lo + lead, -math.inf
    if width >= 4 and v.size - first >= width:
        starts, scores = _window_scores(v, a, width, first, max(1, width // 20))
        k = int(np.argmax(scores))  # the first of equal maxima
        start, score = min(max(lo + int(starts[k]) * b, lo + lead), hi - rows), float(scores[k])
    stop = start + rows
    return Window(start - lead, start, stop, score, float(log.t[start]), float(log.t[stop - 1]))


@dataclass(frozen=True)
class Windows:
    """The windows chosen for a big log: one of the training part, one of the held-out part.

    Attributes:
        n_rows: Samples of the log (both parts of a split) [-].
        duration_s, rate_hz: Its length [s] and sample rate [Hz].
        train, held: The windows.
        held_log_rows: Samples of a separate validation log (None for a time split) [-].
    """

    n_rows: int
    duration_s: float
    rate_hz: float
    train: Window
    held: Window
    held_log_rows: int | None = None

    @property
    def message(self) -> str:
        """One sentence saying what was used."""
        head = f"log has {self.n_rows:,} rows ({self.duration_s:.0f} s at {self.rate_hz:.4g} Hz)"
        if self.held_log_rows is not None:
            head += f", the validation log {self.held_log_rows:,}"
        parts = [head]
        for name, w in (("fitted on", self.train), ("held-out", self.held)):
            parts.append(f"{name} the most informative {w.rows / self.rate_hz:.3g} s window "
                         f"(t = {w.t0:.6g} .. {w.t1:.6g} s, {w.rows:,} rows, after a {w.lead / self.rate_hz:.3g} s "
                         "lead-in)")
        return "; ".join(parts) + " (windowed above the size limit: docs/data.md, 'Big logs')"

    def as_dict(self) -> dict:
        """JSON object: the rule's outcome (sample indices into each window's log or part, times [s], scores)."""
        def one(w):
            return {"t0": w.t0, "t1": w.t1, "rows": w.rows, "lead_rows": w.lead, "start": w.start, "stop": w.stop,
                    "log_det": w.score if math.isfinite(w.score) else None}
        return {"rows": self.n_rows, "duration_s": self.duration_s, "rate_hz": self.rate_hz,
                "validation_log_rows": self.held_log_rows, "train": one(self.train), "held": one(self.held),
                "message": self.message}


def choose_windows(log, held_log, rule: WindowRule | None, holdout: float | None) -> Windows | None:
    """The windows of a big log (None when ``rule`` does not apply: nothing changes).

    Three cases: ``held_log`` None: ``log`` is split by the caller's rule at ``1 - holdout``
    (training first); ``held_log`` and ``holdout`` given: the two parts of ONE log, split by
    the caller; ``holdout`` None: ``held_log`` is a separate validation log. The rule applies
    when the log (both parts together) or the validation log has more than ``max_rows``.

    Args:
        log: The whole log, or its training part.
        held_log: The held-out part or the validation log, or None.
        rule: The rule; None never windows.
        holdout: Held-out fraction of the split (sets the held-out window's share), or None.
    """
    if rule is None:
        return None
    separate = held_log is not None and holdout is None
    n = len(log) + (0 if held_log is None or separate else len(held_log))
    if not (rule.applies(n) or (separate and rule.applies(len(held_log)))):
        return None
    share = 0.5 if separate else holdout / (1.0 - holdout)
    held_rows = max(1, int(round(rule.train_rows * share)))
    if held_log is None:
        k = int(round((1.0 - holdout) * len(log)))
        w_tr = informative_window(log, 0, k, rule.train_rows, rule.lead_s)
        w_h = informative_window(log, k, len(log), held_rows, rule.lead_s)
    else:
        w_tr = informative_window(log, 0, len(log), rule.train_rows, rule.lead_s)
        w_h = informative_window(held_log, 0, len(held_log), held_rows, rule.lead_s)
    dt = float(np.median(np.diff(log.t[:10_000])))
    return Windows(n, n * dt, 1.0 / dt, w_tr, w_h, len(held_log) if separate else None)
