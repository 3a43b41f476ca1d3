"""The saturation candidate: a current limit below the declared ``i_max`` when the speed
loop's output ``i_q_ref`` plateaus there (``CurrentLimit``); a voltage limit judged on the
voltage equation when the log has one (``u_q`` is logged BEFORE the inverter's limit, axis-log spec: the applied voltage is
clip(u_q), and the R-L equation fits better with it where |u_q| exceeds the limit), else the
effort channel clipped at a scanned limit (a current limit), or on the command channel the
replayed loop's voltage clipped (scanned and refined)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from tuning.diagnose.candidates.base import NOT_FITTED, ChannelCandidate, not_applicable, not_fitted
from tuning.diagnose.candidates.delay import has_voltage_equation, voltage_equation
from tuning.diagnose.command import command_view
from tuning.diagnose.evaluator import Evaluator, Scored, scan_forms
from tuning.diagnose.forms import Context, Form
from tuning.diagnose.result import CandidateResult
from tuning.diagnose.rules import (PLATEAU_DOMINANCE, PLATEAU_MAX_SHARE, PLATEAU_RTOL, SATURATION_QUANTILES,
                                   VOLTAGE_LIMIT_CLIPPED, VOLTAGE_LIMIT_FRACTIONS, VOLTAGE_LIMIT_LOGGED,
                                   VOLTAGE_LIMIT_QUANTILES, SignificanceRule)
from tuning.diagnose.signals import decimate_log, filled, with_channel
from twin.metrics import rms
from twin.axislog import AxisLog
from twin.effects import saturate_signal
from twin.errors import DataError, ParameterError


def saturation_form(ctx: Context, limit: float, scanned: int) -> Form:
    """Effort channel clipped at +-limit: a logged command beyond it produced only the limit."""
    ch = ctx.channel

    def transform(log: AxisLog, which: str) -> AxisLog:
        x = np.asarray(log.columns[ch], dtype=float)
        return with_channel(log, ch, saturate_signal(x, [limit])[0])

    key = "i_max" if ch == "i_q" else "effort_max"
    return Form("saturation", (), transform, k=1, scanned=scanned, physical=lambda P: {key: limit},
                 scan_value={"limit": limit}, replaces_channel=True)


def voltage_saturation_form(ev: Evaluator, u_max: float, scanned: int) -> Form:
    """Command channel: the nominal current loop replayed with its voltage clipped at u_max."""
    views = {}
    for which, raw in (("train", ev.raw_train), ("held", ev.raw_held)):
        views[which] = decimate_log(command_view(raw, ev.loop, u_max, warmup=ev.warmups.get(which)),
                                    ev.cutoff_hz)[0].columns["i_q"]

    def transform(log: AxisLog, which: str) -> AxisLog:
        return with_channel(log, "i_q", views[which])

    return Form("saturation", (), transform, k=1, scanned=scanned, physical=lambda P: {"u_max": u_max},
                 scan_value={"u_max": u_max}, replaces_channel=True)


def voltage_saturation_scan(ev: Evaluator, selected: list[Form]) -> tuple[Form, Scored]:
    """The voltage limit u_max of the replayed current loop: grid, then bounded refinement.

    Grid: 0.5-0.95 of the unclipped replay's peak voltage on training, plus the largest
    |u_q| the log itself shows on training (a clamped command plateaus there). Then a
    bounded scalar search between the best point's neighbours, by TRAINING rss. The limit
    must be found finely: where the drive runs at the limit, the current is set by the
    headroom u_max - Ke w - R i, a few % of u_max (a grid point 1.4 % below the true limit
    left a 25 V limit at 64 rad/s, 89 % of the held-out part at the limit, with no headroom:
    held-out -115 %, a seed-83 benchmark log). Bonferroni factor: the grid's size.
    A declared ``controller.u_max`` is part of the replay (the inverter limit): the grid
    lies below it (the top is min(peak, declared limit)).
    """
    u_peak = float(np.max(np.abs(ev.loop.replay(ev.raw_train, warmup=ev.warmups.get("train"))[1])))
    u_decl = ev.loop.declared.u_inv  # a declared inverter limit is in the baseline: look only below it
    u_top = min(u_peak, u_decl)
    grid = u_top * np.array(VOLTAGE_LIMIT_FRACTIONS)
    if ev.raw_train.has("u_q"):
        u_log = float(np.nanmax(np.abs(ev.raw_train.columns["u_q"])))
        if VOLTAGE_LIMIT_LOGGED * u_top < u_log < u_top:
            grid = np.append(grid, u_log)
    grid = np.unique(grid)
    n = grid.size
    scored = {}

    def fit(u: float):
        if u not in scored:
            form = voltage_saturation_form(ev, u, n)
            scored[u] = (form, ev.evaluate(selected + [form]))
        return scored[u]

    rss = []
    for u in grid:
        try:
            rss.append(fit(float(u))[1].rss_train)
        except (DataError, ParameterError):
            rss.append(math.inf)
    k = int(np.argmin(rss))
    if not math.isfinite(rss[k]):
        raise DataError("no voltage limit of the grid could be fitted")
    lo, hi = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, n - 1)])

    def cost(u: float) -> float:
        try:
            return fit(float(u))[1].rss_train
        except (DataError, ParameterError):
            return math.inf
    if hi > lo:
        optimize.minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3 * lo, "maxiter": 12})
    best = min(scored, key=lambda u: scored[u][1].rss_train)
    return scored[best]


@dataclass(frozen=True)
class VoltageLimit:
    """Saturation evidence from the voltage equation: u_q applied as clip(u_q, +-u_max).

    u_max: the limit [V] that best closes the TRAINING voltage equation (R, L re-fitted at
    each: a grid of quantiles of |u_q|, then bounded refinement; chosen on training only, so
    the held-out test needs no grid factor); resid_held: the held-out voltage-equation
    residuals [V] with the training R, L unclipped and clipped at u_max (what the rule
    judges); scanned: grid points; clipped: share of the training samples with |u_q| above
    u_max [-].
    """

    u_max: float
    resid_held: tuple
    scanned: int
    clipped: float

    @property
    def rms_before(self) -> float:
        """Held-out voltage-equation rms without the limit [V]."""
        return rms(self.resid_held[0])

    @property
    def rms_after(self) -> float:
        """Held-out voltage-equation rms with the limit [V]."""
        return rms(self.resid_held[1])

    @property
    def reduction(self) -> float:
        """Held-out reduction of the voltage-equation rms by the limit [-]."""
        return 1.0 - self.rms_after / self.rms_before if self.rms_before > 0 else 0.0

    def verdict(self, rule: SignificanceRule):
        """The rule's (a) and (b) on the held-out voltage equation."""
        return rule.judge(*self.resid_held, "voltage equation")

    def counts(self, rule: SignificanceRule) -> bool:
        """The limit is significant: the rule on the voltage equation and at least
        ``VOLTAGE_LIMIT_CLIPPED`` of the samples clipped."""
        return self.verdict(rule).ok and self.clipped >= VOLTAGE_LIMIT_CLIPPED


def fit_voltage_limit(train: AxisLog, held: AxisLog) -> VoltageLimit | None:
    """The applied-voltage limit that best closes the training voltage equation, scored on the
    held-out part (None: no voltage equation, or |u_q| all zero)."""
    u_abs = np.abs(filled(train.columns["u_q"]))
    grid = np.unique(np.quantile(u_abs, VOLTAGE_LIMIT_QUANTILES))
    grid = grid[grid > 0]
    if grid.size == 0:
        return None

    def fit(lim: float):
        eq = voltage_equation(train, 0.0, u_limit=lim)
        if eq is None:
            return None
        a, y, n_eff = eq
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        r = y - a @ coef
        return float(r @ r), coef, n_eff

    base = fit(math.inf)
    if base is None:
        return None
    vals = [fit(float(u))[0] for u in grid]
    k = int(np.argmin(vals))
    best, rss1 = float(grid[k]), vals[k]
    lo, hi = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, grid.size - 1)])
    if hi > lo:
        opt = optimize.minimize_scalar(lambda u: fit(float(u))[0], bounds=(lo, hi), method="bounded",
                                       options={"xatol": 1e-3 * lo, "maxiter": 16})
        if opt.fun < rss1:
            best, rss1 = float(opt.x), float(opt.fun)
    coef1 = fit(best)[1]

    def held_resid(lim: float, coef: np.ndarray) -> np.ndarray:
        a, y, _ = voltage_equation(held, 0.0, u_limit=lim)
        return y - a @ coef

    return VoltageLimit(best, (held_resid(math.inf, base[1]), held_resid(best, coef1)), grid.size,
                        float(np.mean(u_abs > best)))


def try_voltage_limit(ctx, ev, selected, current: Scored, rule: SignificanceRule, notes: list):
    """Saturation judged on the voltage equation (``VoltageLimit``): the significance rule on
    its held-out residuals (as a delay is judged there) and at least ``VOLTAGE_LIMIT_CLIPPED``
    of the samples clipped. The effort model then gets the
    replayed current loop with its voltage clipped there (command channel), or keeps the
    measured current (which already is what the clipped voltage drove).
    Returns (CandidateResult, scored, form), or None when the evidence is not significant
    (the caller then tries the current-limit and replay forms)."""
    if ev.cache.voltage_limit is None:
        ev.cache.voltage_limit = fit_voltage_limit(ev.raw_train, ev.raw_held) or False
    vl = ev.cache.voltage_limit
    if vl is False:
        return None
    v = vl.verdict(rule)
    red, p = v.reduction, v.p
    if not vl.counts(rule):
        notes.append(f"saturation: voltage limit {vl.u_max:.4g} V on the voltage equation not significant "
                     f"({red:.1%} held-out, p = {p:.2g}, {vl.clipped:.1%} clipped)")
        return None
    form = voltage_saturation_form(ev, vl.u_max, vl.scanned) if ev.loop is not None else \
        Form("saturation", (), k=1, scanned=vl.scanned, physical=lambda P: {"u_max": vl.u_max},
             scan_value={"u_max": vl.u_max})
    sc = ev.evaluate(selected + [form])
    params = {"u_max": vl.u_max, "clipped_share": vl.clipped, "voltage_rms_before": vl.rms_before,
              "voltage_rms_after": vl.rms_after,
              "effort_reduction": 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else 0.0}
    res = CandidateResult("saturation", params, sc.rms_held, params["effort_reduction"], True, p, None, "",
                          evidence=red)
    return res, sc, form


@dataclass(frozen=True)
class CurrentLimit:
    """Saturation evidence from the speed loop's output: ``i_q_ref`` (the current reference the
    speed loop computed, axis-log spec) clipped at +-i_lim below the declared ``i_max``.

    A computed reference has no noise: unclipped, it takes one value at a time and repeats it
    only while held between speed-loop updates (or by its quantization). Clipped, it sits at
    exactly its largest |value| for a share of the log. Nothing in the mechanics shows a current
    limit (the current that flowed moved the axis: the effort channel is consistent with it);
    the speed loop's output does. The training part gives i_lim (its largest |i_q_ref|); the
    held-out part must not exceed it (one sample beyond refutes the limit).

    i_lim: the limit [A]; clipped: share of the training samples at it [-]; dominance: the
    samples at it over the most repeated other value's count [-]; declared: the declared
    ``controller.i_max`` [A] (None: none declared); held_clipped, held_beyond: shares of the
    held-out samples at and beyond it [-].
    """

    i_lim: float
    clipped: float
    dominance: float
    declared: float | None
    held_clipped: float
    held_beyond: float

    def reasons(self) -> list[str]:
        """Why the plateau is no undeclared current limit ([] when it is one)."""
        out = []
        if self.declared is not None and self.i_lim >= self.declared * (1.0 - PLATEAU_RTOL):
            out.append(f"i_q_ref peaks at the declared i_max {self.declared:.4g} A (part of the twin)")
        if not VOLTAGE_LIMIT_CLIPPED <= self.clipped < PLATEAU_MAX_SHARE:
            out.append(f"{self.clipped:.1%} of i_q_ref at its peak {self.i_lim:.4g} A: no clip")
        if self.dominance < PLATEAU_DOMINANCE:
            out.append(f"its peak repeats only {self.dominance:.1f}x as often as other values")
        if self.held_beyond > 0.0:
            out.append(f"{self.held_beyond:.1%} of the held-out i_q_ref beyond {self.i_lim:.4g} A")
        return out


def fit_current_limit(train: AxisLog, held: AxisLog) -> CurrentLimit | None:
    """The plateau of |i_q_ref| on training, checked on the held-out part (None: no i_q_ref, or
    all zero)."""
    if not (train.has("i_q_ref") and held.has("i_q_ref")):
        return None
    x = np.abs(np.asarray(train.columns["i_q_ref"], dtype=float))
    x = x[np.isfinite(x)]
    y = np.abs(np.asarray(held.columns["i_q_ref"], dtype=float))
    y = y[np.isfinite(y)]
    if x.size == 0 or y.size == 0 or not np.max(x) > 0:
        return None
    lim = float(np.max(x))
    at = x >= lim * (1.0 - PLATEAU_RTOL)
    counts = np.unique(x[~at], return_counts=True)[1]
    decl = (train.meta.get("controller") or {}).get("i_max")
    return CurrentLimit(lim, float(np.mean(at)), float(np.sum(at)) / max(int(counts.max()) if counts.size else 1, 1),
                        None if decl is None else float(decl), float(np.mean(y >= lim * (1.0 - PLATEAU_RTOL))),
                        float(np.mean(y > lim * (1.0 + PLATEAU_RTOL))))


def try_current_limit(ev, selected, current: Scored, notes: list):
    """Saturation from the speed loop's output (``CurrentLimit``): decisive when it holds (a
    continuous reference cannot sit at one value below its declared limit), so it ranks first
    (``evidence`` 1); the effort model is unchanged (the logged current already is what the
    limit let through). Returns (CandidateResult, scored, form), or None when i_q_ref shows no
    undeclared limit (the caller then tries the voltage limit)."""
    cl = fit_current_limit(ev.raw_train, ev.raw_held)
    if cl is None:
        return None
    why = cl.reasons()
    if why:
        if cl.clipped >= VOLTAGE_LIMIT_CLIPPED and cl.dominance >= PLATEAU_DOMINANCE:
            notes.append("saturation: i_q_ref plateau not an undeclared current limit: " + "; ".join(why))
        return None
    form = Form("saturation", (), k=1, scanned=1, physical=lambda P: {"i_max": cl.i_lim},
                scan_value={"i_max": cl.i_lim})
    sc = ev.evaluate(selected + [form])
    params = {"i_max": cl.i_lim, "clipped_share": cl.clipped, "held_clipped_share": cl.held_clipped,
              "effort_reduction": 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else 0.0}
    notes.append(f"saturation: i_q_ref sits at {cl.i_lim:.4g} A on {cl.clipped:.1%} of training and "
                 f"{cl.held_clipped:.1%} of held-out samples, below the declared i_max "
                 f"({'none' if cl.declared is None else f'{cl.declared:.4g} A'}): an undeclared current limit")
    return CandidateResult("saturation", params, sc.rms_held, params["effort_reduction"], True, None, None, "",
                           evidence=1.0), sc, form


class SaturationCandidate(ChannelCandidate):
    """Saturation: a voltage limit on the voltage equation when the log has one and it shows
    there; else the replayed loop's voltage limit on the command channel, else the channel's."""

    effect = "saturation"

    def judge(self, ctx, ev, selected, current, rule, notes):
        """See :class:`~tuning.diagnose.candidates.base.Candidate`."""
        if not any(f.effect == "saturation" for f in selected):
            out = try_current_limit(ev, selected, current, notes)
            if out is not None:
                return out
        if has_voltage_equation(ev.raw_train) and not any(f.effect == "saturation" for f in selected):
            try:
                out = try_voltage_limit(ctx, ev, selected, current, rule, notes)
            except NOT_FITTED as exc:
                return not_fitted(self.effect, notes, exc, " on the voltage equation")
            if out is not None:
                return out
        if ev.loop is None and ctx.channel == "i_q":
            return not_applicable(self.effect, "no limit shown: i_q_ref shows no plateau below the declared i_max "
                                  "and the voltage equation no significant voltage limit (or the log lacks them); "
                                  "the measured current is what flowed, limited or not")
        return super().judge(ctx, ev, selected, current, rule, notes)

    def forms(self, ctx, ev, selected, current):
        """The best limit of a grid by training residual (None when the channel is all zero)."""
        if ev.loop is not None:
            return voltage_saturation_scan(ev, selected)
        # (on the measured current, ``judge`` stops before: that current is what flowed, limited
        # or not, and the motion follows it; clipping it models no limit, it only trims the
        # peaks the model misses, e.g. a play's impacts)
        raw = np.abs(np.asarray(ev.train.columns[ctx.channel], dtype=float))
        raw = raw[np.isfinite(raw)]
        qs = np.quantile(raw, SATURATION_QUANTILES)
        grid = np.unique(qs[qs > 0])
        if grid.size == 0:
            return None, None
        f, sc = scan_forms(ev, selected, [saturation_form(ctx, float(s), grid.size) for s in grid])
        return f, sc
