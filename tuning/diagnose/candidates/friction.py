"""Friction candidates: Coulomb (symmetric or asymmetric) and Stribeck friction, and which of
the two forward selection keeps when both count."""

from __future__ import annotations

import numpy as np

from tuning.diagnose.candidates.base import ChannelCandidate
from tuning.diagnose.forms import Context, Form, filtered_term
from tuning.diagnose.rules import SignificanceRule, held_out_test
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
                          (0.0, 0.01 * ctx.v_scale, 0.8), (ctx.effort_scale, 0.4 * ctx.v_scale, 2.5), fn, ctx, False)
    n = "stribeck_friction."
    return Form("stribeck_friction", (term,), k=3,
                 physical=lambda P: {"tau_s": P[n + "tau_s"], "v_s": P[n + "v_s"], "shape": P[n + "shape"],
                                     "v_eps": v_eps},
                 amplitude=(n + "tau_s",), nonneg=(n + "tau_s",))


FRICTION_FORMS = ("coulomb_friction", "stribeck_friction")


def friction_choice(winners: list) -> tuple:
    """The effect forward selection keeps: the significant one with the largest held-out
    reduction, except between the two friction forms. Coulomb and Stribeck friction are two
    shapes of one friction curve (a constant level vs one decaying with speed); when both
    are significant, the one that fits the TRAINING part better goes first: their held-out
    reductions differ by how the curve extrapolates to the held-out part's speeds, the
    training fit by its shape. Measured on 57 development logs (seeds 5-83): the smaller
    training rss names the hidden friction in 56, the larger held-out reduction in 54
    (a Stribeck log whose held-out part stood still half the time went to Coulomb)."""
    top = winners[0]
    if top[0].effect in FRICTION_FORMS:
        other = next((w for w in winners[1:] if w[0].effect in FRICTION_FORMS), None)
        if other is not None and other[1] is not None and top[1] is not None \
                and other[1].rss_train < top[1].rss_train:
            return other
    return top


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
