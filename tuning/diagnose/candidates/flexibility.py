"""The flexibility candidate: a gear compliance, judged on the forward evidence band when the
log has ``u_q`` (``evidence.flexibility``), else the exact resonance term scanned in the
gap's band."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from tuning.diagnose.candidates.base import NOT_FITTED_ON_BAND, ChannelCandidate, not_fitted
from tuning.diagnose.candidates.drive import evidence_inputs, flex_inputs, flex_split
from tuning.diagnose.evaluator import Evaluator, Scored
from tuning.diagnose.evidence.flexibility import J_RATIO, RHO_BOUNDS, ZETA_BOUNDS, flexibility_evidence, \
    resonance_highpass
from tuning.diagnose.forms import Context, Form
from tuning.diagnose.result import CandidateResult
from tuning.diagnose.rules import AT_LOWER_BOUND, AT_UPPER_BOUND, RESONANCE_F_RANGE, RESONANCE_FREQS, RESONANCE_ZETAS, SignificanceRule
from tuning.inverse_model import TorqueTerm
from twin.errors import DataError


def resonance_form(ctx: Context, f0: float, zeta: float, scanned: int) -> Form:
    """Gear compliance in the gap's band: -J_load s^2 / (s^2 + 2 zeta w0 s + w0^2) acc
    (``tuning.diagnose.evidence.flexibility.resonance_highpass``), linear in J_load for the given f0, zeta.

    Linear and time-invariant in the motion, so evaluated on the filtered motion it is
    already filtered like the effort: no parallel filtering (it would filter it twice).
    """
    w0 = 2 * math.pi * f0

    def torque(p, pos, vel, acc):
        return -np.asarray(p)[:, :1] * resonance_highpass(acc, ctx.dt, f0, zeta)[None, :]

    big = 10 * ctx.J + 1e-12
    term = TorqueTerm("flexibility", ("J_load",), (-big,), (big,), torque, True)

    def physical(P):
        jl = P["flexibility.J_load"]
        return {"J_load": jl, "f_load_hz": f0, "zeta": zeta, "stiffness": jl * w0 * w0, "damping": 2 * zeta * w0 * jl}

    return Form("flexibility", (term,), k=3, scanned=scanned, physical=physical,
                 amplitude=("flexibility.J_load",), nonneg=("flexibility.J_load",),
                 scan_value={"f_load_hz": f0, "zeta": zeta})


def resonance_scan(ctx: Context, ev: Evaluator, selected: list[Form], current: Scored):
    """Load frequency and damping of ``resonance_form`` by TRAINING residual: the current
    model's residual projected on each grid point's column (J, B, offset re-matched), the
    best positive J_load kept; f0 from the evidence's lowest load frequency (``flex_split``:
    the speed loop's bandwidth, at least ``RESONANCE_LOWEST_HZ``) to 1.5 f_c."""
    s = current.fit.filtered(ev.applied(ev.train, selected, "train"))
    r = current.fit.residual / s.channel_scale
    q, _ = np.linalg.qr(np.column_stack([s.acc, s.vel, np.ones_like(s.vel)]))
    r = r - q @ (q.T @ r)
    grid = np.geomspace(max(RESONANCE_F_RANGE[0] * ctx.fc, flex_split(ev, ctx)), RESONANCE_F_RANGE[1] * ctx.fc,
                        RESONANCE_FREQS)
    zetas = RESONANCE_ZETAS
    best = None
    for f0 in grid:
        for z in zetas:
            y = -resonance_highpass(s.acc, s.dt, float(f0), z)
            y = y - q @ (q.T @ y)
            yy = float(y @ y)
            if yy > 0 and float(r @ y) > 0 and (best is None or float(r @ y) ** 2 / yy > best[0]):
                best = (float(r @ y) ** 2 / yy, float(f0), z)
    if best is None:
        raise DataError("no load resonance with a positive load inertia fits the training residual")
    f = resonance_form(ctx, best[1], best[2], grid.size * len(zetas))
    return replace(f, scan_value={**f.scan_value, "zeta_top": zetas[-1], "zeta_bottom": zetas[0],
                                  "f_top": float(grid[-1])}), None


def try_flexibility(ctx, ev, selected, current: Scored, rule: SignificanceRule, notes: list):
    """Flexibility judged on its evidence band (``tuning.diagnose.evidence.flexibility``): the two-mass plant
    predicting the band-passed motor position from the current rebuilt from u_q, vs the
    rigid plant, on held-out data within an octave of the resonance (the candidate's
    ``evidence_reduction``); F-test on the training output error (Bonferroni by the grid);
    rho's interval excludes 0; zeta and rho off their bounds; the band's inertia agrees with
    the inverse model's. The effort model then gets the compliance at that f0, zeta
    (``resonance_form``, J_load re-matched in the gap's band; its channel reduction is the
    candidate's ``reduction``)."""
    if not ctx.J > 0:
        return CandidateResult("flexibility", {}, None, None, False,
                               reason=f"not identifiable: the matched inertia J = {ctx.J:.3g} is not positive"), \
            None, None
    if ev.cache.flex is None:
        ev_in = evidence_inputs(ctx, ev, current, rule)
        ev.cache.flex = flexibility_evidence(ev_in["train"], ev_in["held"], f_split=(flex_split(ev, ctx), ctx.f_split),
                                       **ev_in["drive"]) or False
    e = ev.cache.flex
    if e is False:
        return CandidateResult("flexibility", {}, None, None, False, reason="not applicable: no band between the "
                               "two-mass split and fs / 10, or too short for it"), None, None
    v = rule.judge(*e.resid_held, f"output error within an octave of {e.f_load:.4g} Hz; band "
                   f"{e.band[0]:.4g}-{e.band[1]:.4g} Hz")
    red, p = v.reduction, v.p
    ci_ok = None if e.rho_ci is None else bool(e.rho_ci[0] > 0.0)
    reasons = list(v.reasons)
    if rule.require_ci and ci_ok is False:
        reasons.append("J_load / J: 95 % interval includes 0")
    if e.zeta >= AT_UPPER_BOUND * ZETA_BOUNDS[1]:
        reasons.append(f"damping ratio at its bound {ZETA_BOUNDS[1]:g}: a broad trend, not a resonance peak")
    if e.zeta <= AT_LOWER_BOUND * ZETA_BOUNDS[0]:
        reasons.append(f"damping ratio at its bound {ZETA_BOUNDS[0]:g}: a line, not a load resonance")
    if e.f_load >= AT_UPPER_BOUND * e.band[1]:
        reasons.append(f"load frequency at the band's top edge {e.band[1]:.4g} Hz: a trend beyond the band, "
                       "not a resonance within it")
    if e.rho >= AT_UPPER_BOUND * RHO_BOUNDS[1]:
        reasons.append(f"J_load / J at its bound {RHO_BOUNDS[1]:g}: no motor left to resonate against")
    # the matched J (the gap's band) lies between the motor's J (1 - rho) and the total J: a
    # band above the resonance sees the motor alone (a 10 s log at 8 kHz, compliance at 117 Hz:
    # fitted at 123 Hz, rho 0.62, band J 2.5x the matched J; its J_load 2.3x the truth)
    hi = J_RATIO[1] / max(1.0 - e.rho, 1e-9)
    if not (e.J > 0 and J_RATIO[0] <= e.J / ctx.J <= hi):
        reasons.append(f"the band's inertia {e.J:.3g} disagrees with the matched J = {ctx.J:.3g} "
                       f"(outside {J_RATIO[0]:g}-{hi:.3g}x): the band is not a two-mass plant")
    w0 = 2 * math.pi * e.f_load
    jl = e.rho * e.J
    params = {"J_load": jl, "J_frac": e.rho, "f_load_hz": e.f_load, "zeta": e.zeta, "stiffness": jl * w0 * w0,
              "damping": 2 * e.zeta * w0 * jl, "J_band": e.J, "band_lo_hz": e.band[0], "band_hi_hz": e.band[1],
              "band_reduction": e.band_reduction,
              "voltage_delay": ev.cache.evidence["delay"]}
    form = resonance_form(ctx, e.f_load, e.zeta, e.scanned)
    sc = ev.evaluate(selected + [form])
    params["effort_reduction"] = 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else None
    params["J_load_effort"] = sc.fit.params["flexibility.J_load"]
    form = replace(form, physical=lambda P: dict(params))
    return CandidateResult("flexibility", params, sc.rms_held, params["effort_reduction"], not reasons, p, ci_ok,
                           "; ".join(reasons), evidence=red), sc, form


class FlexibilityCandidate(ChannelCandidate):
    """Flexibility: on the evidence band when the log has its inputs, else the resonance term
    scanned in the gap's band."""

    effect = "flexibility"

    def forms(self, ctx, ev, selected, current):
        """The resonance form at the load frequency and damping that fit training best."""
        if not ctx.J > 0:
            raise DataError(f"the matched inertia J = {ctx.J:.3g} is not positive: no load inertia to split off")
        return resonance_scan(ctx, ev, selected, current)

    def scan_reasons(self, form):
        """A fit at the scan's edge is no resolved resonance (as on the evidence band): damping
        at the grid's top, a broad trend; at its bottom, a line; the load frequency at the
        grid's top, a trend beyond the band."""
        sv, out = form.scan_value, []
        top = sv.get("zeta_top")
        if top is not None and sv["zeta"] >= top:
            # measured-current logs, u_q and i_q_ref dropped: backlash, cogging and delay logs
            # were taken for 47-127 Hz "compliances" at 23-50 %, every one at zeta 0.15
            out.append(f"damping ratio at the scan's top {top:g}: a broad trend, not a resonance peak")
        bottom = sv.get("zeta_bottom")
        if bottom is not None and sv["zeta"] <= bottom:
            out.append(f"damping ratio at the scan's bottom {bottom:g}: a line, not a load resonance")
        f_top = sv.get("f_top")
        if f_top is not None and sv["f_load_hz"] >= AT_UPPER_BOUND * f_top:
            out.append(f"load frequency at the scan's top {f_top:.4g} Hz: a trend beyond the band, not a resonance")
        return out

    def judge(self, ctx, ev, selected, current, rule, notes):
        """See :class:`~tuning.diagnose.candidates.base.Candidate`."""
        if flex_inputs(ev) is not None:
            try:
                return try_flexibility(ctx, ev, selected, current, rule, notes)
            except NOT_FITTED_ON_BAND as exc:
                return not_fitted(self.effect, notes, exc, " on its evidence band")
        return super().judge(ctx, ev, selected, current, rule, notes)
