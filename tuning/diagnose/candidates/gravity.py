"""The gravity candidate: on the link angle, or on the arm's pose (q2, q3) for axes 2 and 3."""

from __future__ import annotations

import math

import numpy as np

from tuning.diagnose.candidates.base import ChannelCandidate
from tuning.diagnose.evaluator import Evaluator
from tuning.diagnose.forms import Context, Form, filtered_term
from tuning.diagnose.signals import POSE_COLUMNS, filled, zero_phase_rows
from tuning.inverse_model import filtered_motion
from twin.effects import G, effect_torque
from twin.errors import DataError


def gravity_form(ctx: Context) -> Form:
    """Gravity on the link angle, m g r and phase linear (cosine and sine coefficients); None for a prismatic joint."""
    q_range = (ctx.pos_hi - ctx.pos_lo) / ctx.to_link
    if ctx.joint_type != "revolute":
        return None
    r = 1.0 / G  # mass * G * radius = 1: a unit link torque amplitude

    def fn(p, pos, vel, acc):
        # rows: [c_cos, c_sin]; torque = c_cos cos(q) - c_sin sin(q) ... built from Gravity's form
        base = effect_torque("gravity", np.array([[1.0, r, 0.0, ctx.to_link, 0.0],
                                                   [1.0, r, 0.5 * math.pi, ctx.to_link, 0.0]]), pos, vel)
        return p @ base

    big = 10 * ctx.effort_scale * ctx.to_link + 1.0
    term = filtered_term("gravity", ("a_cos", "a_sin"), (-big, -big), (big, big), fn, ctx, True)

    def physical(P):
        a, b = P["gravity.a_cos"], P["gravity.a_sin"]
        # a cos q + b cos(q + pi/2) = A cos(q + phase), A = hypot(a, b), phase = atan2(b, a)
        return {"m_g_r": math.hypot(a, b), "phase": math.atan2(b, a), "gear_ratio": ctx.to_link,
                "link_range": q_range}

    return Form("gravity", (term,), k=2, physical=physical, amplitude=("gravity.a_cos", "gravity.a_sin"))


def pose_gravity_form(ctx: Context, ev: Evaluator) -> Form | None:
    """Gravity of axis 2 or 3 of an arm with parallel axes 2 and 3, from the logged pose.

    The link torque of axis 3 is a cos(q2 + q3) + b sin(q2 + q3) (the forearm and what it
    carries; wrist terms neglected), that of axis 2 the same plus c cos(q2) + d sin(q2)
    (the upper arm): linear in a..d, whose sin / cos pairs absorb the angles' zero offsets.
    Used when the log carries ``q2``, ``q3`` (motor-encoder joint angles [rad]) and
    ``axis`` is 2 or 3; None otherwise (the single-angle form is used). The regressors are
    the filtered angles at the inverse model's samples of the training and held-out logs.
    """
    axis = int(dict(ev.train.meta or {}).get("axis", 0) or 0)
    if axis not in (2, 3) or not all(lg.has(c) for lg in (ev.train, ev.held) for c in POSE_COLUMNS):
        return None
    tables = []
    for lg in (ev.train, ev.held):
        fs = filtered_motion(lg, ev.cutoff_hz)
        q2, q3 = (zero_phase_rows(filled(lg.columns[c]), fs.dt, fs.cutoff_hz)[fs.keep] for c in POSE_COLUMNS)
        angles = ([q2] if axis == 2 else []) + [q2 + q3]
        tables.append((fs.pos, np.vstack([f(a) for a in angles for f in (np.cos, np.sin)])))
    labels = (["q2"] if axis == 2 else []) + ["q2_q3"]

    def fn(p, pos, vel, acc):
        for pos_k, rows in tables:
            if pos_k.shape == pos.shape and np.array_equal(pos_k, pos):
                return p @ rows
        raise DataError("gravity with the arm's pose: no q2, q3 samples for this log")

    pnames = [f"{f}_{a}" for a in labels for f in ("a_cos", "a_sin")]
    big = 10 * ctx.effort_scale * ctx.to_link + 1.0
    term = filtered_term("gravity", pnames, [-big] * len(pnames), [big] * len(pnames), fn, ctx, True)

    def physical(P):
        out = {}
        for a in labels:
            c, sn = P[f"gravity.a_cos_{a}"], P[f"gravity.a_sin_{a}"]
            # c cos x + s sin x = A cos(x - phi): A = hypot(c, s), phi = atan2(s, c) [motor-side torque]
            out[f"amplitude_{a}"], out[f"phase_{a}"] = math.hypot(c, sn), math.atan2(sn, c)
        return out

    return Form("gravity", (term,), k=len(pnames), physical=physical,
                 amplitude=tuple(f"gravity.{n}" for n in pnames))


class GravityCandidate(ChannelCandidate):
    """Gravity: the pose form when the log carries q2, q3 on axis 2 or 3, else the link angle's."""

    effect = "gravity"

    def forms(self, ctx, ev, selected, current):
        """The gravity form (not yet fitted; None on a prismatic joint)."""
        return pose_gravity_form(ctx, ev) or gravity_form(ctx), None
