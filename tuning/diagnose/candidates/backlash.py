"""The backlash candidate: a load in a play with a plastic contact (``evidence.play.play_basis``),
linear in J_load, the width scanned and refined on the effort channel; judged on the forward
evidence band when the channel's play form does not count."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import optimize

from tuning.diagnose.candidates.base import NOT_FITTED_ON_BAND, ChannelCandidate
from tuning.diagnose.candidates.drive import evidence_inputs, flex_inputs, play_split
from tuning.diagnose.evaluator import Evaluator, Scored, scan_forms
from tuning.diagnose.evidence.flexibility import J_RATIO
from tuning.diagnose.evidence.play import play_basis, play_evidence
from tuning.diagnose.forms import Context, Form
from tuning.diagnose.result import CandidateResult
from tuning.diagnose.rules import (PLAY_BAND, PLAY_MAX_PRISMATIC, PLAY_MAX_REVOLUTE, PLAY_MAX_TRAVEL, PLAY_RANGE,
                                   PLAY_WIDTHS, SignificanceRule)
from tuning.diagnose.signals import decimate_log, filled, zero_phase_rows
from tuning.inverse_model import TorqueTerm, filtered_motion
from twin.axislog import AxisLog
from twin.errors import DataError, ParameterError


def parts_joined(ev: Evaluator, dt: float) -> bool:
    """The held-out part follows the training part in time (a time split, last part held out)."""
    return abs(float(ev.raw_held.t[0]) - float(ev.raw_train.t[-1]) - dt) < 0.5 * dt


def play_motion(ev: Evaluator, ctx: Context) -> tuple:
    """Full-rate motor speed and acceleration the play model is driven by, per log.

    The position (motor side) zero-phase filtered at ``PLAY_BAND`` f_c (below 0.45 fs) at
    the LOG rate: the impacts fall between the decimated samples, so the play is
    integrated at the log's sample time. When the held-out part follows the training part
    in time (a time split), the held-out load starts where the training part left it
    (the model runs over both); a separate validation log starts settled.
    Returns ((vel, acc) training, (vel, acc) held-out, dt_log, joined).
    """
    tr, he = ev.raw_train, ev.raw_held
    dt = ctx.dt_log
    fb = min(PLAY_BAND * ctx.fc, 0.45 / dt)
    meta = dict(tr.meta or {})
    ratio = float(meta.get("gear_ratio", 1.0) or 1.0) if (str(meta.get("side", "motor")) == "link"
                                                           and ctx.channel == "i_q") else 1.0

    def motion(logs):
        parts = []
        for lg in logs:
            if lg.has("pos"):
                parts.append(ratio * filled(lg.columns["pos"]))
            else:
                v = ratio * filled(lg.columns["vel"])
                parts.append(np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
                             + (parts[-1][-1] if parts else 0.0))
        p = zero_phase_rows(np.concatenate(parts), dt, fb)
        v = np.gradient(p, dt)
        return v, np.gradient(v, dt)

    joined = parts_joined(ev, dt)
    if joined:
        v, a = motion((tr, he))
        k = tr.t.size
        return (v[:k], a[:k]), (v[k:], a[k:]), dt, True
    return motion((tr,)), motion((he,)), dt, False


def play_form(ev: Evaluator, ctx: Context, motion: tuple, width: float, scanned: int) -> Form:
    """Backlash as a load in a play (``play_basis``), linear in J_load, ``width`` scanned.

    The basis is computed on the full-rate motion (``play_motion``), then passed through
    the channel's own processing (filtered at f_c and decimated like the effort channel,
    then filtered again by the inverse model), so it is compared with what the filters
    left of the impacts in the measurement.
    """
    (v_tr, a_tr), (v_h, a_h), dt, joined = motion
    half = 0.5 * width
    if joined:
        b = play_basis(np.concatenate([v_tr, v_h]), np.concatenate([a_tr, a_h]), dt, half)
        b_tr, b_h = b[:v_tr.size], b[v_tr.size:]
    else:
        b_tr, b_h = play_basis(v_tr, a_tr, dt, half), play_basis(v_h, a_h, dt, half)
    scale = max(float(np.max(np.abs(b_tr))), 1e-300)  # unit peak: the channel's plausibility check
    kt = float(dict(dict(ev.raw_train.meta or {}).get("motor") or {}).get("kt", 1.0)) if ctx.channel == "i_q" else 1.0
    views = []
    for raw, b in ((ev.raw_train, b_tr), (ev.raw_held, b_h)):
        cols = {c: raw.columns[c] for c in ("pos", "vel") if raw.has(c)}
        cols[ctx.channel] = b / (scale * kt)
        dec = decimate_log(AxisLog.from_arrays(raw.t, cols, raw.meta), ev.cutoff_hz)[0]
        fs = filtered_motion(dec, ev.cutoff_hz)
        views.append((fs.pos, fs.tau * scale))  # torque units per unit J_load

    def torque(p, pos, vel, acc):
        for pos_k, tau_k in views:
            if pos_k.shape == pos.shape and np.array_equal(pos_k, pos):
                return np.asarray(p)[:, :1] * tau_k[None, :]
        raise DataError("backlash play model: no motion of this log")

    big = 10 * abs(ctx.J) + 1e-12
    term = TorqueTerm("backlash", ("J_load",), (-big,), (big,), torque, True)

    def physical(P):
        return {"width": width, "J_load": P["backlash.J_load"]}

    return Form("backlash", (term,), k=2, scanned=scanned, physical=physical,
                 amplitude=("backlash.J_load",), nonneg=("backlash.J_load",), scan_value={"width": width})


def play_scan(ev: Evaluator, ctx: Context, selected: list[Form], grid: np.ndarray) -> tuple[Form, Scored]:
    """The play width by TRAINING residual: the grid, then a bounded refinement between the
    best point's neighbours (the fit is sharp in the width: 0.8x the true play removed about
    half of what the true one did on three benchmark logs). The Bonferroni factor counts
    every width tried."""
    motion = play_motion(ev, ctx)
    best_f, best = scan_forms(ev, selected, [play_form(ev, ctx, motion, float(w), grid.size) for w in grid])
    k = int(np.argmin(np.abs(grid - best_f.scan_value["width"])))
    lo, hi = math.log(grid[max(k - 1, 0)]), math.log(grid[min(k + 1, grid.size - 1)])
    tried = {}

    def rss(x: float) -> float:
        f = play_form(ev, ctx, motion, math.exp(x), grid.size)
        try:
            sc = ev.evaluate(selected + [f])
        except (DataError, ParameterError):
            return math.inf
        tried[x] = (f, sc)
        return sc.rss_train

    optimize.minimize_scalar(rss, bounds=(lo, hi), method="bounded", options={"xatol": 0.01, "maxiter": 8})
    n = grid.size + len(tried)
    if tried:
        x = min(tried, key=lambda q: tried[q][1].rss_train)
        if tried[x][1].rss_train < best.rss_train:
            best_f, best = tried[x]
    # the second grid point: a best width below it sits at the scan's lower edge (checked in try_effect)
    return replace(best_f, scanned=n, scan_value={**best_f.scan_value, "width_edge": float(grid[1])}), best


def play_widths(ctx: Context) -> np.ndarray:
    """Plays scanned [rad or m]: ``PLAY_WIDTHS`` geometric, 1-100 % of min(5 % of the travel,
    0.5 rad) (1 % of the travel on a prismatic joint)."""
    span = max(ctx.pos_hi - ctx.pos_lo, 1e-12)
    w_hi = min(PLAY_MAX_TRAVEL * span, PLAY_MAX_REVOLUTE if ctx.joint_type == "revolute" else PLAY_MAX_PRISMATIC * span)
    return np.geomspace(w_hi / PLAY_RANGE, w_hi, PLAY_WIDTHS)


def try_play_evidence(ctx, ev, selected, current: Scored, rule: SignificanceRule, res: CandidateResult):
    """Backlash judged on the forward evidence band (``tuning.diagnose.evidence.play``) when the command
    channel's play form was not significant (``res``): the play predicting the band-passed
    motor position from the current rebuilt from u_q, vs the rigid plant: the significance
    rule on the held-out output errors (the candidate's ``evidence_reduction``); J_load's interval
    above 0; the band's inertia within ``J_RATIO`` of the matched J; the width above the
    scan's second point. The effort model then gets the command channel's play form at that
    width (J_load re-matched; its channel reduction is the candidate's ``reduction``).
    Returns (result, scored, form) when significant there, else None (``res`` stands)."""
    if ev.cache.play is None:
        grid = play_widths(ctx)
        ev_in = evidence_inputs(ctx, ev, current, rule)
        e = play_evidence(ev_in["train"], ev_in["held"], f_split=play_split(ev, ctx), widths=grid,
                          joined=parts_joined(ev, ctx.dt_log),
                          **ev_in["drive"])
        ev.cache.play = (e, float(grid[1])) if e is not None else False
    if ev.cache.play is False:
        return None
    e, edge = ev.cache.play
    v = rule.judge(*e.resid_held, f"output error, {e.band[0]:.4g}-{e.band[1]:.4g} Hz")
    red, p = v.reduction, v.p
    ci_ok = None if e.J_load_ci is None else bool(e.J_load_ci[0] > 0.0)
    reasons = list(v.reasons)
    if rule.require_ci and ci_ok is not True:
        reasons.append("J_load: 95 % interval includes 0 (output error)")
    if not (math.isfinite(e.J) and J_RATIO[0] <= e.J / ctx.J <= J_RATIO[1]):
        reasons.append(f"the band's inertia {e.J:.3g} disagrees with the matched J = {ctx.J:.3g} "
                       f"(outside {J_RATIO[0]:g}-{J_RATIO[1]:g}x)")
    if e.width < edge:
        reasons.append(f"play width {e.width:.3g} rad at the scan's lower edge (< {edge:.3g} rad): no play resolved")
    if reasons:
        return None
    f = play_form(ev, ctx, play_motion(ev, ctx), e.width, e.scanned)
    sc = ev.evaluate(selected + [f])
    params = {"width": e.width, "J_load": e.J_load, "J_band": e.J, "band_lo_hz": e.band[0], "band_hi_hz": e.band[1],
              "evidence_rms_reduction": e.rms_reduction,
              "voltage_delay": ev.cache.evidence["delay"], "command_channel_reduction": res.reduction,
              "effort_reduction": 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else None,
              "J_load_effort": sc.fit.params["backlash.J_load"]}
    f = replace(f, physical=lambda P: dict(params))
    return CandidateResult("backlash", params, sc.rms_held, params["effort_reduction"], True, p, ci_ok, "",
                           evidence=red), sc, f


class BacklashCandidate(ChannelCandidate):
    """Backlash: the play form on the effort channel; when that does not count and the log has
    the evidence band's inputs, the play on the evidence band (``try_play_evidence``)."""

    effect = "backlash"

    def forms(self, ctx, ev, selected, current):
        """The play form at the width that fits training best (grid, then refinement)."""
        if not ctx.J > 0:
            raise DataError(f"the matched inertia J = {ctx.J:.3g} is not positive: no load inertia to split off")
        # the play alone: the two-mass spring below the split (a floating load coupled in the
        # mean) was the false alarm on effect-free logs (25 %, docs/diagnosis.md)
        return play_scan(ev, ctx, selected, play_widths(ctx))

    def scan_reasons(self, form):
        """A width below the scan's second point: no play resolved."""
        edge = form.scan_value.get("width_edge")
        if edge is not None and form.scan_value["width"] < edge:
            # like a damping ratio at its bound: the data want a play below what the scan resolves,
            # i.e. a correction at every reversal, not a play (an effect-free 8 kHz log: 24 %)
            return [f"play width {form.scan_value['width']:.3g} rad at the scan's lower edge "
                    f"(< {edge:.3g} rad): no play resolved"]
        return []

    def judge(self, ctx, ev, selected, current, rule, notes):
        """See :class:`~tuning.diagnose.candidates.base.Candidate`."""
        res, sc, form = super().judge(ctx, ev, selected, current, rule, notes)
        if sc is not None and not res.significant and ctx.J > 0 and flex_inputs(ev) is not None:
            try:
                on_band = try_play_evidence(ctx, ev, selected, current, rule, res)
            except NOT_FITTED_ON_BAND as exc:
                notes.append(f"backlash: not fitted on the evidence band ({exc})")
                on_band = None
            if on_band is not None:
                return on_band
        return res, sc, form
