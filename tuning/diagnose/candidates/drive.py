"""What the forward evidence band (``tuning.diagnose.evidence``) needs of a log, shared by the
backlash and flexibility candidates: the winding's R, L, the applied voltage (a delay the
voltage equation shows applied first) and the lowest load frequency."""

from __future__ import annotations

import math

import numpy as np

from tuning.diagnose.candidates.delay import fit_voltage_delay, has_voltage_equation
from tuning.diagnose.candidates.saturation import fit_voltage_limit
from tuning.diagnose.command import declared
from tuning.diagnose.evaluator import Evaluator, Scored
from tuning.diagnose.forms import Context
from tuning.diagnose.rules import (MIN_DELAY_SAMPLES, SignificanceRule, drive_delay_max, speed_loop_split,
                                   split_frequency)
from tuning.diagnose.signals import filled
from tuning.equation_error import fit_voltage_equation, mean_interval_voltage
from tuning.inverse_model import fit_inverse
from twin.effects import delay_signal
from twin.errors import DataError, LogFormatError


def speed_loop_bandwidth(ev: Evaluator, ctx: Context) -> float:
    """The speed loop's bandwidth kp kt / (2 pi J) [Hz] (``controller.speed.kp`` in A/(rad/s)
    on an ``i_q`` log), NaN without a speed-loop gain (or J <= 0)."""
    meta = dict(ev.raw_train.meta or {})
    try:
        kp = float(meta["controller"]["speed"]["kp"]) * float(meta["motor"]["kt"])
    except (KeyError, TypeError, ValueError):
        return math.nan
    return kp / (2 * math.pi * ctx.J) if math.isfinite(kp) and kp > 0 and ctx.J > 0 else math.nan


def flex_split(ev: Evaluator, ctx: Context) -> float:
    """Lowest load frequency [Hz] of the flexibility evidence and of the measured-channel
    resonance scan: the speed loop's bandwidth, at most ``RESONANCE_LOWEST_HZ``
    (``rules.speed_loop_split``); that cap without a speed-loop gain. The flexibility
    evidence also tries the two-mass split ``ctx.f_split`` (the better on training wins)."""
    return speed_loop_split(speed_loop_bandwidth(ev, ctx), ctx.fc)


def play_split(ev: Evaluator, ctx: Context) -> float:
    """The play evidence's split [Hz] (its band starts at half of it): 3x the speed loop's
    bandwidth (``rules.split_frequency``), the two-mass split without a speed-loop gain. A
    band edge, not the boundary between the effects (flexibility's search starts at
    ``flex_split``, below it): a lower band let a 4 kHz benchmark play (seed 1002) go from
    27 % to below the rule."""
    bw = speed_loop_bandwidth(ev, ctx)
    return split_frequency(2 * math.pi * bw * ctx.J, ctx.J, ctx.fc) if math.isfinite(bw) else ctx.f_split


def flex_inputs(ev: Evaluator) -> dict | None:
    """What the forward flexibility evidence needs: pos, i_q, u_q and motor.ke, kt in the log,
    R, L of the winding (the current loop's re-matched ones, else the voltage equation's; on a
    decimated log, whose inverse model has none: :func:`winding_of_intervals`)."""
    tr = ev.raw_train
    motor = dict(dict(tr.meta or {}).get("motor") or {})
    if not all(lg.has(c) for lg in (tr, ev.raw_held) for c in ("pos", "i_q", "u_q")) or \
            motor.get("ke") is None or motor.get("kt") is None:
        return None
    if ev.cache.winding is None:
        if ev.loop is not None:
            R, L = ev.loop.R, ev.loop.L
        else:
            el = fit_inverse(tr).params
            R, L = el.get("R", 0.0), el.get("L", 0.0)
            if not (R > 0 and L > 0):  # a decimated u_q: the voltage equation on the rebuilt interval voltages
                R, L = winding_of_intervals(tr)
        ev.cache.winding = (R, L) if R > 0 and L > 0 else False
    if ev.cache.winding is False:
        return None
    return {"R": ev.cache.winding[0], "L": ev.cache.winding[1], "ke": float(motor["ke"]), "kt": float(motor["kt"])}


def winding_of_intervals(log) -> tuple[float, float]:
    """(R [ohm], L [H]) of the voltage equation on the mean voltage of each log interval rebuilt
    from the logged current PI (``equation_error.fit_voltage_equation``; decimated logs, whose
    inverse model has no winding), (0, 0) when it is not rebuilt or not fitted."""
    if mean_interval_voltage(log) is None:
        return 0.0, 0.0
    try:
        out = fit_voltage_equation(log)
    except (DataError, LogFormatError):
        return 0.0, 0.0
    if out is None or out[5]:
        return 0.0, 0.0
    return float(out[0].get("R", 0.0)), float(out[0].get("L", 0.0))


def evidence_inputs(ctx, ev, current: Scored, rule: SignificanceRule) -> dict:
    """The forward evidence band's inputs (flexibility, backlash), computed once per log:
    pos, i_q, u_q of both parts at the log rate and the drive (dt, R, L, ke, kt, b = B / J).

    The current is rebuilt from the APPLIED voltage: a delay the voltage equation shows
    (the delay candidate's evidence: the rule's (a) and (b) on the voltage equation, >= MIN_DELAY_SAMPLES) is
    applied to u_q first, with that fit's R, L (a delayed voltage otherwise makes the
    rebuilt current lead the motion: measured 37 % "flexibility" on a delay log); likewise a
    voltage limit it shows (``candidates.saturation.VoltageLimit``, significant): a clipped
    voltage rebuilt unclipped was taken for a two-mass plant (drivezoo saturation logs at
    1 kHz: 43 %, 58 % "flexibility"). A decimated u_q (``controller.dt`` below the log's sample
    time) is replaced by the mean voltage of each log interval rebuilt from the logged current
    PI (``equation_error.mean_interval_voltage``, the training part's PI convention): one
    control sample held over the interval made the rebuilt current wrong at high frequencies,
    which a two-mass plant absorbed (drivezoo effect-free 1 kHz log, seed 3008: 26 % with the
    decimated samples, -3 % with the interval means; docs/diagnosis.md)."""
    if ev.cache.evidence is None:
        inp = flex_inputs(ev)
        R, L, d = inp["R"], inp["L"], 0.0
        if ev.cache.voltage_delay is None and has_voltage_equation(ev.raw_train):
            ev.cache.voltage_delay = fit_voltage_delay(ev.raw_train, ev.raw_held, drive_delay_max(ctx.dt_log)) or False
        vd = ev.cache.voltage_delay
        if vd and rule.judge(*vd.resid_held).ok and vd.delay >= MIN_DELAY_SAMPLES * ctx.dt_log \
                and vd.R > 0 and vd.L > 0:
            R, L, d = vd.R, vd.L, vd.delay
        if ev.cache.voltage_limit is None and has_voltage_equation(ev.raw_train):
            ev.cache.voltage_limit = fit_voltage_limit(ev.raw_train, ev.raw_held) or False
        vl = ev.cache.voltage_limit
        b = max(float(current.fit.params.get("B", 0.0)) / ctx.J, 0.0)
        cols = [{c: filled(lg.columns[c]) for c in ("pos", "i_q", "u_q")} for lg in (ev.raw_train, ev.raw_held)]
        mean_v = mean_interval_voltage(ev.raw_train)  # a decimated u_q: the mean voltage of each interval
        if mean_v is not None:
            held_v = mean_interval_voltage(ev.raw_held, mean_v[0])  # the training part's PI convention
            if held_v is not None:
                cols[0]["u_q"], cols[1]["u_q"] = filled(mean_v[1]), filled(held_v[1])
        dc = declared(ev.raw_train)
        if dc.any:  # the applied voltage: the declared delay and inverter limit first (part of the twin)
            for c in cols:
                c["u_q"] = dc.applied(c["u_q"])
        if vl and vl.counts(rule):  # an undeclared voltage limit the voltage equation shows
            for c in cols:
                c["u_q"] = np.clip(c["u_q"], -vl.u_max, vl.u_max)
        if d > 0:
            for c in cols:
                c["u_q"] = delay_signal(c["u_q"], [d], ctx.dt_log)[0]
        ev.cache.evidence = {"train": cols[0], "held": cols[1], "delay": d,
                       "drive": {"dt": ctx.dt_log, "R": R, "L": L, "ke": inp["ke"], "kt": inp["kt"], "b": b}}
    return ev.cache.evidence
