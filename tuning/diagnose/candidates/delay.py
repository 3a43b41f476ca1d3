"""The delay candidate: with ``u_q``, ``i_q`` and ``motor.ke``, chosen and judged on the voltage
equation and replayed in the current loop; otherwise the effort channel shifted in time."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from tuning.diagnose.candidates.base import NOT_FITTED, ChannelCandidate
from tuning.diagnose.command import CommandLoop, declared
from tuning.diagnose.evaluator import Evaluator, Scored, scan_forms
from tuning.diagnose.forms import Context, Form
from tuning.diagnose.result import CandidateResult
from tuning.diagnose.rules import (CHANNEL_DELAY_SAMPLES, MEASURED_DELAYS, MIN_DELAY_SAMPLES,
                                   MIN_MEASURED_DELAY_DECIMATED, UNSTABLE_REPLAY, VOLTAGE_BAND, SignificanceRule,
                                   drive_delay_max)
from tuning.diagnose.signals import decimate_log, filled, with_channel
from tuning.inverse_model import filtered_motion, param_intervals
from twin.axislog import AxisLog
from twin.effects import delay_signal
from twin.errors import DataError
from twin.metrics import rms


def delay_form(ctx: Context, d: float, scanned: int, on: str = "measured_motion") -> Form:
    """A measurement delay of ``d`` [s]: the effort channel shifted against the motion.

    ``on="measured_motion"``: pos / vel measured d late (encoder, speed estimation): the
    late motion matches the effort of d earlier, the channel delayed by d (``delay_signal``).
    ``on="measured_current"``: the current measured d late: the motion matches the channel
    d later, the channel advanced by d (the last sample held at the end). Its parameters:
    ``delay`` and ``<on>_delay`` [s] (which signal is late)."""
    ch = ctx.channel

    def transform(log: AxisLog, which: str) -> AxisLog:
        x = np.asarray(log.columns[ch], dtype=float)
        if on == "measured_current":
            t = np.arange(x.size) * ctx.dt
            return with_channel(log, ch, np.interp(t + d, t, x, right=x[-1]))
        return with_channel(log, ch, delay_signal(x, [d], ctx.dt)[0])

    return Form("delay", (), transform, k=1, scanned=scanned, physical=lambda P: {"delay": d, f"{on}_delay": d},
                 scan_value={"delay": d, "on": on})


def measured_delay_scan(ctx: Context, ev: Evaluator, selected: list[Form]) -> tuple[Form, Scored]:
    """The measurement delay (of the motion or of the current, ``delay_form``) that fits the
    training part best: a grid of a quarter sample up to ``CHANNEL_DELAY_SAMPLES`` samples or
    half a period of the band's edge, each direction (Bonferroni: both grids); on a decimated
    log from ``MIN_MEASURED_DELAY_DECIMATED`` samples up."""
    d_max = max(CHANNEL_DELAY_SAMPLES * ctx.dt_log, 0.5 / ctx.fc)
    grid = np.unique(np.concatenate([np.arange(1, 9) * 0.25 * ctx.dt_log, np.geomspace(2.5 * ctx.dt_log, d_max, 12)]))
    control_dt = ((ev.raw_train.meta or {}).get("controller") or {}).get("dt")
    if control_dt is not None and float(control_dt) < 0.99 * ctx.dt_log:
        grid = grid[grid >= MIN_MEASURED_DELAY_DECIMATED * ctx.dt_log * (1 - 1e-9)]
    n = 2 * grid.size
    forms = [delay_form(ctx, float(d), n, on) for on in MEASURED_DELAYS for d in grid]
    return scan_forms(ev, selected, forms)


class MeasuredDelay(ChannelCandidate):
    """A delay of the measured motion or current, judged on the effort channel (the relation of
    effort to motion it shifts: identifiable wherever that relation is fitted)."""

    effect = "delay"

    def forms(self, ctx, ev, selected, current):
        """See :func:`measured_delay_scan`."""
        return measured_delay_scan(ctx, ev, selected)


def command_delay_form(ev: Evaluator, d: float, scanned: int, loop: CommandLoop | None = None) -> Form:
    """Command channel: the voltage applied d late inside the current loop, R and L re-matched
    with the same delay (else L absorbs the lag) unless ``loop`` is given, replayed on both logs."""
    loop = ev.loop.rematched(ev.raw_train, d) if loop is None else loop
    views = {}
    for which, raw in (("train", ev.raw_train), ("held", ev.raw_held)):
        i = loop.replay(raw, None, d, ev.warmups.get(which))[0]
        scale = float(np.nanmax(np.abs(raw.columns["i_q_ref"]))) + 1e-9
        if not (np.all(np.isfinite(i)) and np.max(np.abs(i)) < UNSTABLE_REPLAY * scale):
            return None  # this delay makes the logged (stable) current loop unstable: not a candidate
        cols = {c: raw.columns[c] for c in ("pos", "vel") if raw.has(c)}
        cols["i_q"] = i
        views[which] = decimate_log(AxisLog.from_arrays(raw.t, cols, raw.meta), ev.cutoff_hz)[0].columns["i_q"]

    def transform(log: AxisLog, which: str) -> AxisLog:
        return with_channel(log, "i_q", views[which])

    return Form("delay", (), transform, k=1, scanned=scanned,
                 physical=lambda P: {"delay": d, "R": loop.R, "L": loop.L}, scan_value={"delay": d},
                 replaces_channel=True)


@dataclass(frozen=True)
class VoltageDelay:
    """Delay evidence from the voltage equation u_q(t - d) = R i_q + L di_q/dt + Ke w (step 3).

    A declared voltage delay (``controller.structure.voltage_delay_s``) and inverter limit
    (``controller.u_max``) are part of the baseline: d is the EXTRA delay beyond them.

    A command delay d_c (and a measurement delay d_m of i_q and w) shifts the logged u_q
    against the measured current by d = d_c + d_m; fitted WITHOUT d, R and L absorb part
    of it, and the replayed current loop then mimics the lag in the effort channel (which
    hides it there). So d is chosen on the training voltage equation (R, L re-fitted at
    every d: grid, then bounded refinement), in the band fs / 40 (``VOLTAGE_BAND``), and
    scored by the held-out voltage-equation rms with the training R, L, d against the
    training R, L without delay.
    """

    delay: float  # [s]
    R: float  # [ohm] at that delay
    L: float  # [H] at that delay
    rms_before: float  # held-out voltage-equation rms, no delay [V]
    rms_after: float  # held-out, with the delay [V]
    rss0: float  # training residual sums of squares without / with the delay [V^2]
    rss1: float
    n_eff: float  # training samples counted by the noise bandwidth
    scanned: int  # grid points (Bonferroni factor)
    R_ci: tuple = (-math.inf, math.inf)  # 95 % intervals of R [ohm] and L [H] at that delay (training)
    L_ci: tuple = (-math.inf, math.inf)
    resid_held: tuple = ()  # held-out voltage-equation residuals without / with the delay [V] (the rule's)

    @property
    def reduction(self) -> float:
        """Held-out reduction of the voltage-equation rms by the delay [-]."""
        return 1.0 - self.rms_after / self.rms_before if self.rms_before > 0 else 0.0


def has_voltage_equation(log: AxisLog) -> bool:
    """The log carries what the voltage equation needs: ``u_q``, ``i_q`` and ``motor.ke``."""
    return log.has("u_q") and log.has("i_q") and dict(log.meta.get("motor") or {}).get("ke") is not None


def voltage_equation(log: AxisLog, d: float, band: float = VOLTAGE_BAND, u_limit: float = math.inf):
    """Filtered voltage equation of a full-rate log with u_q applied as the log declares (its
    voltage delay, inverter limit: :func:`~tuning.diagnose.command.declared`), clipped at
    +-``u_limit`` [V] (an undeclared voltage limit, ``candidates.saturation``) and ``d`` [s]
    later (an extra delay): (A, target, n_eff)."""
    dt = float(np.median(np.diff(log.t)))
    dc = declared(log)
    if d > 0 or dc.any or math.isfinite(u_limit):
        u = dc.applied(filled(log.columns["u_q"]))
        if math.isfinite(u_limit):
            u = np.clip(u, -u_limit, u_limit)
        if d > 0:
            u = delay_signal(u, [d], dt)[0]
        log = with_channel(log, "u_q", u)
    s = filtered_motion(log, band / dt)
    if s.u_q is None:
        return None
    ke = float(dict(log.meta.get("motor") or {})["ke"])
    return np.column_stack([s.i_q, s.di_q]), s.u_q - ke * s.w_motor, s.t.size * min(1.0, 2.0 * s.cutoff_hz * s.dt)


def fit_voltage_delay(train: AxisLog, held: AxisLog, d_max: float, band: float = VOLTAGE_BAND) -> VoltageDelay | None:
    """The delay that best closes the training voltage equation, scored on held-out (None: no u_q)."""
    dt = float(np.median(np.diff(train.t)))

    def rss(d: float, ci: bool = False):
        eq = voltage_equation(train, d, band)
        if eq is None:
            return None
        a, y, n_eff = eq
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        r = y - a @ coef
        if ci:  # the inverse model's intervals (correlated residuals: N_eff samples)
            return param_intervals(a, r, coef, n_eff / y.size, ("R", "L"))
        return float(r @ r), coef, n_eff

    base = rss(0.0)
    if base is None:
        return None
    grid = np.unique(np.concatenate([np.arange(1, 8) * 0.25 * dt, np.geomspace(2 * dt, max(16 * dt, d_max), 14)]))
    vals = [rss(float(d))[0] for d in grid]
    k = int(np.argmin(vals))
    lo, hi = (grid[k - 1] if k > 0 else 0.0), (grid[k + 1] if k + 1 < grid.size else grid[k])
    best = float(grid[k])
    if hi > lo:
        opt = optimize.minimize_scalar(lambda d: rss(float(d))[0], bounds=(lo, hi), method="bounded",
                                       options={"xatol": 0.02 * dt})
        if opt.fun < vals[k]:
            best = float(opt.x)
    rss1, coef1, _ = rss(best)
    ci = rss(best, ci=True)

    def held_resid(d: float, coef: np.ndarray) -> np.ndarray:
        a, y, _ = voltage_equation(held, d, band)
        return y - a @ coef

    r0, r1 = held_resid(0.0, base[1]), held_resid(best, coef1)
    return VoltageDelay(best, float(coef1[0]), float(coef1[1]), rms(r0), rms(r1),
                         base[0], rss1, base[2], grid.size, ci["R"] or (-math.inf, math.inf),
                         ci["L"] or (-math.inf, math.inf), (r0, r1))


def try_voltage_delay(ctx, ev, selected, current: Scored, rule: SignificanceRule, notes: list):
    """The delay candidate of the command channel: chosen and judged on the voltage equation
    (``VoltageDelay``), then added to the effort model as the loop's voltage applied late."""
    if ev.cache.voltage_delay is None:
        ev.cache.voltage_delay = fit_voltage_delay(ev.raw_train, ev.raw_held, drive_delay_max(ctx.dt_log)) or False
    vd = ev.cache.voltage_delay
    if vd is False:
        return CandidateResult("delay", {}, None, None, False, reason="no voltage equation (u_q) to fit"), None, None
    form = None
    if ev.loop is not None:  # the loop re-matched with the delay; if that replays unstable, the datasheet loop
        form = command_delay_form(ev, vd.delay, vd.scanned) or \
            command_delay_form(ev, vd.delay, vd.scanned, loop=ev.loop_design)
    if form is None:
        # measured i_q (a delay of every measured signal leaves the effort-motion relation as it
        # is), or no stable replay with it: the delay is kept on the voltage equation's evidence
        form = Form("delay", (), k=1, scanned=vd.scanned, physical=lambda P: {"delay": vd.delay},
                     scan_value={"delay": vd.delay})
    sc = ev.evaluate(selected + [form])
    v = rule.judge(*vd.resid_held, "voltage equation")
    red = v.reduction
    params = {"delay": vd.delay, "R": vd.R, "L": vd.L, "voltage_rms_before": vd.rms_before,
              "voltage_rms_after": vd.rms_after,
              "effort_reduction": 1.0 - sc.rms_held / current.rms_held if current.rms_held > 0 else 0.0}
    if declared(ev.raw_train).delay_s > 0:  # the baseline's delay; "delay" is the extra beyond it
        params["declared_delay"] = declared(ev.raw_train).delay_s
    reasons = list(v.reasons)
    if vd.delay < MIN_DELAY_SAMPLES * ctx.dt_log:
        reasons.append(f"delay {vd.delay:.3g} s < {MIN_DELAY_SAMPLES:g} sample: within the hold / spline "
                       "model of the voltage equation, not resolvable")
    # non-physical only when the data say so (the rule's (c), as for friction): an interval
    # wholly below 0. At a constant speed di/dt is barely excited and L's estimate can fall
    # slightly below 0 while the delay is well determined (a seed-7 benchmark log: d = 0.584 ms
    # for a true 0.583 ms, 73 % of the voltage equation's residual, L = -0.1 mH)
    if vd.R_ci[1] < 0 or vd.L_ci[1] < 0:
        reasons.append(f"R = {vd.R:.3g} ohm, L = {vd.L:.3g} H at this delay: non-physical (95 % interval "
                       f"below 0)")
    res = CandidateResult("delay", params, sc.rms_held, params["effort_reduction"], not reasons, v.p, None,
                          "; ".join(reasons), evidence=red)
    return res, sc, form


class DelayCandidate(ChannelCandidate):
    """Delay: of the applied voltage on the voltage equation when the log has one, of the
    measured motion or current on the effort channel (``MeasuredDelay``) where the voltage
    equation shows none or the log has none."""

    effect = "delay"

    def forms(self, ctx, ev, selected, current):
        """The best delay of a grid by training residual: the replayed loop's voltage applied late
        (command channel with u_q), or the effort channel shifted (measured channel)."""
        if ev.loop is not None and ev.raw_train.has("u_q"):
            # drive delays: a fraction of a sample up to a few ms (computation, PWM, fieldbus)
            grid = np.unique(np.concatenate([np.array([0.5, 1.0, 1.5]) * ctx.dt_log,
                                             np.geomspace(2 * ctx.dt_log, drive_delay_max(ctx.dt_log), 10)]))
            forms = [f for f in (command_delay_form(ev, float(d), grid.size) for d in grid) if f is not None]
            if not forms:
                return None, None
            return scan_forms(ev, selected, forms)
        if ev.loop is not None:
            # the channel is the current loop replayed with the DATASHEET R, L (no u_q to re-match
            # them): a shift of it mimics their error. Measured with u_q dropped from benchmark logs
            # (seed 9302): effect-free logs 8.5-20 % "delay", true delays 7-19 %: no rule separates them
            raise DataError("without u_q a delay of the replayed current loop cannot be told from the error of its "
                            "datasheet R, L; log u_q (or pass a log without i_q_ref: the measured current is then "
                            "the channel)")
        return measured_delay_scan(ctx, ev, selected)

    def judge(self, ctx, ev, selected, current, rule, notes):
        """See :class:`~tuning.diagnose.candidates.base.Candidate`. With a voltage equation: the
        applied-voltage delay on it; when that is not significant and the channel is the
        measured current, a measurement delay of the motion or current on the effort channel
        (the voltage equation sees a delayed motion only through the small back-EMF term),
        reported when significant."""
        if not has_voltage_equation(ev.raw_train):
            return super().judge(ctx, ev, selected, current, rule, notes)
        out = try_voltage_delay(ctx, ev, selected, current, rule, notes)
        if out[0].significant or ev.loop is not None:
            # on the command channel a shift of the replayed current mimics the replay's own
            # error (own benchmark seed 2001: an effect-free log 19 %, a backlash log 20 %
            # "measurement delay"); a late current shows on the voltage equation there
            return out
        try:
            alt = MeasuredDelay().judge(ctx, ev, selected, current, rule, notes)
        except NOT_FITTED as exc:
            notes.append(f"delay: measurement delay not fitted ({exc})")
            return out
        return alt if alt[0].significant else out
