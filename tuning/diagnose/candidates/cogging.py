"""The cogging candidate: the strongest ripple line in position (order scanned); with a measured
``i_q``, order, amplitude, phase and F-test from a wide band of the measured current."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from tuning.diagnose.candidates.base import NOT_FITTED, ChannelCandidate, not_fitted
from tuning.diagnose.evaluator import Evaluator, Scored, amplitude_check
from tuning.diagnose.forms import Context, Form, filtered_term, make_context
from tuning.diagnose.result import CandidateResult
from tuning.diagnose.rules import (COGGING_MAX_ORDER, COGGING_MIN_ORDER, COGGING_MIN_PERIODS, WIDE_BANDS,
                                   SignificanceRule)
from tuning.diagnose.signals import decimate_log, filled, with_channel, zero_phase_rows
from tuning.inverse_model import InverseFit
from twin.axislog import AxisLog
from twin.effects import effect_torque


def cogging_form(ctx: Context, periods: int, scanned: int) -> Form:
    """Cogging of ``periods`` per revolution, amplitude and phase linear (sine and cosine coefficients)."""
    def fn(p, pos, vel, acc):
        base = effect_torque("cogging", np.array([[1.0, periods, 0.0], [1.0, periods, 0.5 * math.pi]]), pos, vel)
        return p @ base

    big = 10 * ctx.effort_scale + 1.0
    term = filtered_term("cogging", ("a_sin", "a_cos"), (-big, -big), (big, big), fn, ctx, True)

    def physical(P):
        a, b = P["cogging.a_sin"], P["cogging.a_cos"]
        return {"amplitude": math.hypot(a, b), "periods": float(periods), "phase": math.atan2(b, a)}

    return Form("cogging", (term,), k=3, scanned=scanned, physical=physical,
                 amplitude=("cogging.a_sin", "cogging.a_cos"), scan_value={"periods": periods})


def cogging_periods(ctx: Context, base_fit: InverseFit, train: AxisLog) -> tuple[int, int, float]:
    """Periods per revolution of the strongest ripple LINE in the training residual (scan).

    For every order n the residual's energy along the (filtered) sin / cos of n pos is its
    gain; a ripple is a line: its gain stands above its neighbours' (n +- 1, n +- 2), while a
    slow misfit that happens to correlate with position spreads over many neighbouring orders.
    The order with the largest excess over its neighbours wins; orders 1-2 (eccentricity and
    unbalance, gravity-like) are not cogging. Returns (n or 0, grid size, excess relative to
    the median order's gain: the line's height above the floor, comparable across bands).
    """
    s = base_fit.filtered(train)
    r = base_fit.residual
    pos = s.pos
    span = ctx.pos_hi - ctx.pos_lo
    n_max = COGGING_MAX_ORDER
    n_min = max(COGGING_MIN_ORDER, int(math.ceil(2 * math.pi * COGGING_MIN_PERIODS / max(span, 1e-12))))
    if ctx.joint_type != "revolute" or n_min > n_max:
        return 0, 0, 0.0
    orders = np.arange(max(1, n_min - 2), n_max + 3)
    gain = np.empty(orders.size)
    for j, n in enumerate(orders):
        basis = zero_phase_rows(np.vstack([np.sin(n * pos), np.cos(n * pos)]), ctx.dt, ctx.fc)
        q, _ = np.linalg.qr(basis.T)
        gain[j] = float(np.sum((q.T @ r) ** 2))
    best, best_excess = 0, 0.0
    for j, n in enumerate(orders):
        if n < n_min or n > n_max:
            continue
        near = [gain[i] for i in (j - 2, j - 1, j + 1, j + 2) if 0 <= i < orders.size]
        excess = gain[j] - max(near)
        if excess > best_excess:
            best, best_excess = int(n), excess
    floor = float(np.median(gain))  # what a typical order picks up: the residual's floor per order
    return best, n_max - n_min + 1, best_excess / floor if floor > 0 else 0.0


@dataclass(frozen=True)
class WideEvidence:
    """Cogging judged on the measured current in a wide band (step 3).

    Ripple of order n at speed v lies at n |v| / (2 pi): at 24-48 periods per revolution
    and tens of rad/s it is far above the default band (fs / 20, or half the current loop's
    bandwidth on the command channel), so only standstills and reversals show it there.
    The measured ``i_q`` against the measured motion (J acc + B v + offset = Kt i_q + ripple)
    holds up to any frequency, without the current loop: the order is scanned there, in
    each of ``WIDE_BANDS`` (fs / 20, fs / 10, fs / 5; the acceleration noise of a quantized
    encoder grows as f_c^2.5), and the band where the ripple line stands highest above its
    neighbouring orders (``cogging_periods``) gives order, amplitude, phase and F-test.
    """

    periods: int
    scanned: int
    result: CandidateResult  # on the wide band (reduction, p, CI)


def wide_cogging(ev: Evaluator, dt_log: float, rule: SignificanceRule) -> WideEvidence | None:
    """Cogging judged on the measured ``i_q`` in the best of ``WIDE_BANDS`` (``WideEvidence``); None without ``i_q``."""
    raw_tr, raw_he = ev.raw_train, ev.raw_held
    if not (raw_tr.has("i_q") and raw_he.has("i_q")):
        return None
    motion = "pos" if raw_tr.has("pos") else "vel"
    views = [AxisLog.from_arrays(lg.t, {motion: lg.columns[motion], "i_q": lg.columns["i_q"]}, lg.meta)
             for lg in (raw_tr, raw_he)]
    best = None
    for band in WIDE_BANDS:  # the band whose best order removes most of ITS training residual (cross-validated)
        fc_w = band / dt_log
        (tr, m), (he, _) = (decimate_log(v, fc_w) for v in views)
        ev_w = Evaluator(tr, he, ev.rng, particles=ev.particles, iterations=ev.iterations, cutoff_hz=fc_w)
        base = ev_w.evaluate([])
        ctx_w = replace(make_context(tr, base.fit, dt_log), passes=2 if m > 1 else 1)
        n, scanned, gain = cogging_periods(ctx_w, base.fit, tr)
        ev.fits += ev_w.fits
        if n and (best is None or gain > best[0]):
            best = (gain, n, scanned * len(WIDE_BANDS), fc_w, ev_w, base, ctx_w)
    if best is None:
        return None
    _, n, scanned, fc_w, ev_w, base, ctx_w = best
    form = cogging_form(ctx_w, n, scanned)
    sc = ev_w.evaluate([form])
    v = rule.judge(base.resid_held, sc.resid_held, f"measured i_q, {fc_w:.4g} Hz band")
    red, p = v.reduction, v.p
    ci_ok, ci_reason = amplitude_check(form, sc.fit)
    reasons = list(v.reasons)
    if rule.require_ci and ci_ok is False:
        reasons.append(ci_reason)
    params = {k: float(v) for k, v in form.physical(sc.fit.params).items()}
    params["band_hz"] = fc_w
    return WideEvidence(n, scanned, CandidateResult("cogging", params, sc.rms_held, red, not reasons, p, ci_ok,
                                                     "; ".join(reasons)))


def fixed_cogging_form(ev: Evaluator, ctx: Context, amplitude: float, periods: int, phase: float,
                        scanned: int) -> Form:
    """The cogging found on the wide band as a known torque: subtracted from the effort channel
    (computed on the full-rate position, then filtered and decimated like the channel)."""
    meta = dict(ev.raw_train.meta or {})
    kt = float(dict(meta.get("motor") or {}).get("kt", 1.0)) if ctx.channel == "i_q" else 1.0
    ratio = float(meta.get("gear_ratio", 1.0) or 1.0) if str(meta.get("side", "motor")) == "link" else 1.0
    views = {}
    for which, raw in (("train", ev.raw_train), ("held", ev.raw_held)):
        pos = ratio * filled(raw.columns["pos"])
        tau = effect_torque("cogging", np.array([[amplitude, float(periods), phase]]), pos, np.zeros_like(pos))[0]
        corr = AxisLog.from_arrays(raw.t, {"pos": raw.columns["pos"], ctx.channel: tau / kt}, raw.meta)
        views[which] = decimate_log(corr, ev.cutoff_hz)[0].columns[ctx.channel]

    def transform(log: AxisLog, which: str) -> AxisLog:
        return with_channel(log, ctx.channel, np.asarray(log.columns[ctx.channel], dtype=float) - views[which])

    return Form("cogging", (), transform, k=3, scanned=scanned,
                 physical=lambda P: {"amplitude": amplitude, "periods": float(periods), "phase": phase},
                 scan_value={"periods": periods})


def try_wide_cogging(ctx, ev, selected, current: Scored, rule: SignificanceRule, notes: list):
    """Cogging: order, amplitude, phase and the amplitude's interval from the wide band
    (``WideEvidence``, chosen on its training part); the effort model gets that ripple as a
    known torque, and the significance rule judges it in the gap's band (where the gap is
    measured)."""
    if ev.cache.wide is None:
        ev.cache.wide = wide_cogging(ev, ctx.dt_log, rule) or False
    w = ev.cache.wide
    if w is False:
        return CandidateResult("cogging", {}, None, None, False, reason="not applicable to this log"), None, None
    wp = w.result.params
    form = fixed_cogging_form(ev, ctx, wp["amplitude"], w.periods, wp["phase"], w.scanned)
    sc = ev.evaluate(selected + [form])
    v = rule.judge(current.resid_held, sc.resid_held)  # the rule where the gap is measured
    reasons = list(v.reasons)
    if not w.result.significant:  # the interval on the wide band (its held-out figures are not the gap's)
        reasons += [r for r in w.result.reason.split("; ") if not r.startswith("held-out")]
    params = dict(wp, wide_reduction=w.result.reduction)
    return CandidateResult("cogging", params, sc.rms_held, v.reduction, not reasons, v.p, w.result.ci_ok,
                           "; ".join(reasons)), sc, form


class CoggingCandidate(ChannelCandidate):
    """Cogging: on the wide band of the measured current when the log has one (revolute joint),
    else the ripple order scanned in the gap's band."""

    effect = "cogging"

    def forms(self, ctx, ev, selected, current):
        """The strongest ripple line's form (None when no order qualifies)."""
        n, scanned, _ = cogging_periods(ctx, current.fit, ev.applied(ev.train, selected, "train"))
        return (cogging_form(ctx, n, scanned), None) if n else (None, None)

    def judge(self, ctx, ev, selected, current, rule, notes):
        """See :class:`~tuning.diagnose.candidates.base.Candidate`."""
        if ev.raw_train.has("i_q") and ctx.joint_type == "revolute":
            try:
                return try_wide_cogging(ctx, ev, selected, current, rule, notes)
            except NOT_FITTED as exc:
                return not_fitted(self.effect, notes, exc, " on the wide band")
        return super().judge(ctx, ev, selected, current, rule, notes)
