"""Friction candidates: Coulomb (symmetric or asymmetric) and Stribeck friction, and which of
the two forward selection keeps when both count."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from tuning.diagnose.candidates.base import NOT_FITTED, ChannelCandidate
from tuning.diagnose.forms import Context, Form, filtered_term
from tuning.diagnose.rules import (AT_UPPER_BOUND, STRIBECK_BIN_MIN, STRIBECK_SHAPES, STRIBECK_SPEED_BINS,
                                   STRIBECK_VS_TOP, SignificanceRule, f_test, held_out_test)
from twin.effects import effect_torque
from twin.errors import DataError


def coulomb_form(ctx: Context, asymmetric: bool = False) -> Form:
    """CoulombFriction. Symmetric: tau_c sign(v) (with the model's offset it already gives
    tau_pos = tau_c + offset, tau_neg = tau_c - offset away from standstill). Asymmetric:
    tau_pos and tau_neg separately (told apart from an offset only by standstill samples;
    kept only when it predicts the held-out part better than the symmetric form by the
    significance rule's test, see ``CoulombCandidate.forms``)."""
    v_eps = max(1e-3 * ctx.v_scale, 1e-12)
    n = "coulomb_friction."
    big = 10 * ctx.effort_scale + 1.0
    if asymmetric:
        def fn(p, pos, vel, acc):
            return effect_torque("coulomb_friction", np.column_stack([p[:, 0], p[:, 1], np.full(p.shape[0], v_eps)]),
                                 pos, vel)
        term = filtered_term("coulomb_friction", ("tau_pos", "tau_neg"), (-big, -big), (big, big), fn, ctx, True)
        return Form("coulomb_friction", (term,), k=2,
                     physical=lambda P: {"tau_pos": P[n + "tau_pos"], "tau_neg": P[n + "tau_neg"], "v_eps": v_eps},
                     amplitude=(n + "tau_pos", n + "tau_neg"), nonneg=(n + "tau_pos", n + "tau_neg"))

    def fn(p, pos, vel, acc):
        rows = np.column_stack([p[:, 0], p[:, 0], np.full(p.shape[0], v_eps)])
        return effect_torque("coulomb_friction", rows, pos, vel)

    term = filtered_term("coulomb_friction", ("tau_c",), (-big,), (big,), fn, ctx, True)
    return Form("coulomb_friction", (term,), k=1,
                 physical=lambda P: {"tau_c": P[n + "tau_c"], "tau_pos": P[n + "tau_c"] + P.get("offset", 0.0),
                                     "tau_neg": P[n + "tau_c"] - P.get("offset", 0.0), "v_eps": v_eps},
                 amplitude=(n + "tau_c",), nonneg=(n + "tau_c",))


def stribeck_form(ctx: Context) -> Form:
    """StribeckFriction: tau_s, v_s, shape fitted by PSO (bounded by the log's effort and speed scales)."""
    v_eps = max(1e-3 * ctx.v_scale, 1e-12)

    def fn(p, pos, vel, acc):
        rows = np.column_stack([p[:, 0], p[:, 1], p[:, 2], np.full(p.shape[0], v_eps)])
        return effect_torque("stribeck_friction", rows, pos, vel)

    term = filtered_term("stribeck_friction", ("tau_s", "v_s", "shape"),
                          (0.0, 0.01 * ctx.v_scale, STRIBECK_SHAPES[0]),
                          (ctx.effort_scale, STRIBECK_VS_TOP * ctx.v_scale, STRIBECK_SHAPES[1]), fn, ctx, False)
    n = "stribeck_friction."
    return Form("stribeck_friction", (term,), k=3,
                 physical=lambda P: {"tau_s": P[n + "tau_s"], "v_s": P[n + "v_s"], "shape": P[n + "shape"],
                                     "v_eps": v_eps},
                 amplitude=(n + "tau_s",), nonneg=(n + "tau_s",))


FRICTION_FORMS = ("coulomb_friction", "stribeck_friction")


def friction_choice(winners: list) -> tuple:
    """The effect forward selection keeps: the significant one with the largest held-out
    reduction, except between the two friction forms. Coulomb and Stribeck friction are two
    shapes of one friction curve (a constant level vs an excess decaying with speed); when
    both are significant, Stribeck goes first only when its low-speed excess is supported by
    the data OVER Coulomb (``excess_supported``, :func:`stribeck_excess`), Coulomb otherwise:
    not by which fits the training part first (a Stribeck excess with a large v_s fits a
    Coulomb level about as well, and its three PSO parameters fit the training noise
    better; KUKA axes 1 and 3 took Stribeck while Coulomb alone did better held-out)."""
    top = winners[0]
    if top[0].effect not in FRICTION_FORMS:
        return top
    other = next((w for w in winners[1:] if w[0].effect in FRICTION_FORMS), None)
    if other is None:
        return top
    strib, coul = (top, other) if top[0].effect == "stribeck_friction" else (other, top)
    return strib if strib[0].params.get("excess_supported", 0.0) > 0 else coul


def with_effect(names: list[str], effect: str) -> tuple[list[str], str]:
    """The selected effect names once forward selection kept ``effect`` on top of ``names``,
    and a note ('' when nothing merged). Coulomb and Stribeck friction are one friction law:
    Stribeck kept on top of Coulomb means its speed dependence removed a significant part of
    the held-out gap the constant level left (the rule on that round), and Coulomb on top of
    Stribeck adds a level to the same law; either way the law is Stribeck's, named once, where
    the first one stood."""
    if effect in FRICTION_FORMS:
        other = next((n for n in names if n in FRICTION_FORMS and n != effect), None)
        if other is not None:
            merged = [("stribeck_friction" if n == other else n) for n in names]
            return merged, (f"{effect} kept on top of {other}: one friction law with a speed-dependent "
                            "excess, reported as stribeck_friction")
    return names + [effect], ""


@dataclass(frozen=True)
class StribeckExcess:
    """The Stribeck excess judged against Coulomb friction (``stribeck_excess``).

    p: nested F-test p of Coulomb + Stribeck against Coulomb alone on training [-].
    reduction: held-out reduction of Coulomb + Stribeck against Coulomb alone [-].
    decay: how much more the excess improves the held-out fit at low speed than at high
        speed, in standard errors [-] (``speed_excess``; speed bins ``STRIBECK_SPEED_BINS``),
        reported (``excess_decay_se``), not required (see :meth:`supported`).
    v_s_at_bound: the fitted v_s at the top of its range (no decay within the log's speeds).
    """

    p: float
    reduction: float
    decay: float | None
    v_s_at_bound: bool

    def supported(self, rule: SignificanceRule) -> bool:
        """The excess counts: significant on training (F-test) with v_s off its bound, and,
        where the held-out part covers both speed bins (``decay`` not None), generalizing
        (held-out reduction over Coulomb >= the rule's least). A held-out part that does not
        cover the speeds (it stands still half the time: a benchmark Stribeck log whose
        Coulomb + Stribeck fit is -18 % held-out by the standstill's extrapolation, p = 1e-178
        on training) cannot judge the speed dependence: the training F-test does. ``decay``
        is reported, not required: a true drivezoo Stribeck excess (1 kHz, seed 3002) fitted
        with a broad v_s helped at every speed alike (-0.06 standard errors) while removing
        30 % held-out; asking its sign, or a shape off its bound, missed it."""
        if not (self.p < rule.alpha and not self.v_s_at_bound):
            return False
        return self.decay is None or self.reduction >= rule.min_reduction


def speed_excess(r_coulomb: np.ndarray, r_both: np.ndarray, vel: np.ndarray, v_scale: float,
                 n_ratio: float = 1.0) -> float | None:
    """Where the Stribeck excess helps, in standard errors [-]: the held-out squared-residual
    gain r_coulomb^2 - r_both^2 [channel unit^2] of Coulomb + Stribeck over Coulomb alone,
    binned by |v| (edges ``STRIBECK_SPEED_BINS`` x ``v_scale``): (mean gain on the low-speed
    bin - mean gain on the high-speed bin) / the standard error of that difference, each bin
    counted as ``n_ratio`` x its samples (the effective share of a band-limited residual).
    A true low-speed excess helps at low speed and not at high speed (a large positive
    value); a fit of noise, or of a slope that B would take, helps everywhere or nowhere.
    None when a bin has fewer than ``STRIBECK_BIN_MIN`` samples (the part does not cover
    the speeds to judge by)."""
    v = np.abs(vel)
    g = r_coulomb ** 2 - r_both ** 2
    lo = (v > STRIBECK_SPEED_BINS[0] * v_scale) & (v < STRIBECK_SPEED_BINS[1] * v_scale)
    hi = v >= STRIBECK_SPEED_BINS[2] * v_scale
    if lo.sum() < STRIBECK_BIN_MIN or hi.sum() < STRIBECK_BIN_MIN:
        return None
    a, b = g[lo], g[hi]
    se = math.sqrt((a.var() / a.size + b.var() / b.size) / max(min(n_ratio, 1.0), 1e-9))
    return float((a.mean() - b.mean()) / se) if se > 0 else 0.0


def stribeck_excess(ctx: Context, ev, selected: list[Form]) -> StribeckExcess:
    """Coulomb + Stribeck fitted against Coulomb alone on top of ``selected``: is the low-speed
    excess supported by the data (training F-test, held-out reduction, decay with speed on the
    held-out part's speed bins)?"""
    # the check leaves the diagnosis' random stream where it was: every other fit (and the
    # answer when Coulomb and Stribeck are not both significant) stays as without it
    state = ev.rng.bit_generator.state
    try:
        coul = ev.evaluate(selected + [coulomb_form(ctx)])
        both = ev.evaluate(selected + [coulomb_form(ctx), stribeck_form(ctx)])
    finally:
        ev.rng.bit_generator.state = state
    p = f_test(coul.rss_train, both.rss_train, 3, min(coul.n_eff, both.n_eff), both.p)
    red = 1.0 - both.rms_held / coul.rms_held if coul.rms_held > 0 else 0.0
    held = ev.applied(ev.held, selected, "held")
    vel = coul.fit.filtered(held).vel
    decay = speed_excess(coul.resid_held, both.resid_held, vel, ctx.v_scale, coul.n_eff / coul.n_train) \
        if vel.size == coul.resid_held.size == both.resid_held.size else None
    v_s = float(both.fit.params.get("stribeck_friction.v_s", 0.0))
    return StribeckExcess(p, red, decay, v_s >= AT_UPPER_BOUND * STRIBECK_VS_TOP * ctx.v_scale)


class CoulombCandidate(ChannelCandidate):
    """Coulomb friction: the symmetric form, or the asymmetric one when it does better."""

    effect = "coulomb_friction"

    def forms(self, ctx, ev, selected, current):
        """The symmetric form, or the asymmetric one when it predicts the held-out part better by
        the rule's test at the default level (``held_out_test``: tau_pos / tau_neg are told
        apart from the offset only by standstill samples, so the asymmetry must generalize)
        and its torques are not negative."""
        sym = coulomb_form(ctx)
        sc_s = ev.evaluate(selected + [sym])
        asym = coulomb_form(ctx, asymmetric=True)
        try:
            sc_a = ev.evaluate(selected + [asym])
        except DataError:  # no standstill: asymmetry and offset cannot be told apart
            return sym, sc_s
        ok = all(sc_a.fit.params[q] >= 0 for q in asym.nonneg)
        better = held_out_test(sc_s.resid_held, sc_a.resid_held) < SignificanceRule().level
        return (asym, sc_a) if (ok and better) else (sym, sc_s)


class StribeckCandidate(ChannelCandidate):
    """Stribeck friction: the extra low-speed friction, fitted by PSO."""

    effect = "stribeck_friction"

    def forms(self, ctx, ev, selected, current):
        """The Stribeck form (not yet fitted)."""
        return stribeck_form(ctx), None

    def judge(self, ctx, ev, selected, current, rule, notes):
        """The channel's judgement, and when it counts without Coulomb friction in the model,
        whether its low-speed excess is supported over Coulomb (``excess_supported``, which
        :func:`friction_choice` reads)."""
        res, sc, form = super().judge(ctx, ev, selected, current, rule, notes)
        if not res.significant or any(f.effect == "coulomb_friction" for f in selected):
            return res, sc, form
        try:
            ex = stribeck_excess(ctx, ev, selected)
        except NOT_FITTED as exc:
            notes.append(f"stribeck_friction: excess over Coulomb not fitted ({exc})")
            return res, sc, form
        params = dict(res.params, excess_over_coulomb=ex.reduction, excess_p=ex.p,
                      excess_supported=float(ex.supported(rule)))
        if ex.decay is not None:
            params["excess_decay_se"] = ex.decay
        return replace(res, params=params), sc, form
