"""How an effect enters the inverse model (:class:`Form`: extra torque terms or a log transform)
and what the forms need to know about the log (:class:`Context`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from tuning.diagnose.rules import SPLIT_DEFAULT, split_frequency
from tuning.diagnose.signals import zero_phase_rows
from tuning.inverse_model import InverseFit, TorqueTerm
from twin.axislog import AxisLog


@dataclass(frozen=True)
class Context:
    """What the effect forms need to know about the log (scales, sides, filter)."""

    dt: float  # sample time of the (decimated) signals fitted [s]
    dt_log: float  # sample time of the log as recorded [s]
    fc: float
    channel: str
    v_scale: float
    pos_lo: float
    pos_hi: float
    J: float
    effort_scale: float  # torque units
    to_link: float  # link angle = pos / to_link
    joint_type: str
    passes: int = 1  # filter passes the measured effort went through (2 when decimated)
    a_scale: float = 0.0  # 99th percentile of |filtered acceleration| [rad/s^2 or m/s^2]
    f_split: float = 0.0  # two-mass split: loosely coupled load (play) below, gear compliance above [Hz]


def two_mass_split(meta: dict, J: float, fc: float) -> float:
    """Frequency [Hz] between a load floating in a play and a gear compliance.

    A commissioned drive keeps its gear resonance well above the speed loop's bandwidth
    kp / (2 pi J) (else the loop excites it); a load that floats in a play couples to the
    motor only in the mean, which a two-mass fit sees as a soft spring IN the speed loop's
    range (15-27 Hz on benchmark backlash logs, real compliances fitted at 57-100 Hz).
    Split at 3 kp / (2 pi J) with ``controller.speed.kp`` as logged; 0.1 f_c when the log
    has no speed-loop gain. On an ``i_q`` log kp is in A/(rad/s) and the bandwidth is
    kp kt / (2 pi J), so this split is 3 / kt times it (kt 0.4-0.8 N m/A on the benchmark:
    4-7x the bandwidth); ``flex_split`` is the 3x one. Both are kept as the flexibility
    evidence's two low edges (the better on training wins); every benchmark figure of
    docs/diagnosis.md was measured with this split as it is.
    """
    try:
        kp = float(meta["controller"]["speed"]["kp"])
    except (KeyError, TypeError, ValueError):
        kp = float("nan")
    if math.isfinite(kp) and kp > 0 and J > 0:
        return split_frequency(kp, J, fc)
    return SPLIT_DEFAULT * fc


def make_context(log: AxisLog, base: InverseFit, dt_log: float) -> Context:
    """The :class:`Context` of a (decimated) log from its baseline fit; ``dt_log``: the log's sample time [s]."""
    s = base.filtered(log)
    meta = dict(log.meta or {})
    side = str(meta.get("side", "motor"))
    ratio = float(meta.get("gear_ratio", 1.0) or 1.0)
    motor_side = side == "motor" or (side == "link" and s.channel == "i_q")
    return Context(s.dt, dt_log, s.cutoff_hz, s.channel, float(np.percentile(np.abs(s.vel), 99)),
                    float(np.min(s.pos)), float(np.max(s.pos)), float(base.params["J"]),
                    float(np.percentile(np.abs(s.tau), 99)), ratio if motor_side else 1.0, s.joint_type,
                    a_scale=float(np.percentile(np.abs(s.acc), 99)),
                    f_split=two_mass_split(meta, float(base.params["J"]), s.cutoff_hz))


@dataclass(frozen=True)
class Form:
    """How one effect enters the inverse model: extra torque terms and/or a log transform."""

    effect: str
    terms: tuple = ()
    transform: Callable[[AxisLog, str], AxisLog] | None = None  # (log, "train" | "held")
    replaces_channel: bool = False  # applied before the other transforms
    k: int = 0  # number of fitted parameters
    scanned: int = 1  # grid points tried (Bonferroni factor)
    physical: Callable[[dict], dict] = None
    amplitude: tuple = ()  # qualified parameter names whose CI must exclude 0
    nonneg: tuple = ()  # qualified names that must not be negative
    scan_value: dict = field(default_factory=dict)


def filtered_term(name: str, pnames, lo, hi, fn, ctx: Context, linear: bool, units=()) -> TorqueTerm:
    """A torque term passed through the measured effort's zero-phase filter (``ctx.passes`` times)."""
    def torque(p, pos, vel, acc):
        out = fn(p, pos, vel, acc)
        for _ in range(ctx.passes):  # as often as the measured effort was filtered
            out = zero_phase_rows(out, ctx.dt, ctx.fc)
        return out
    return TorqueTerm(name, tuple(pnames), tuple(lo), tuple(hi), torque, linear, tuple(units))
