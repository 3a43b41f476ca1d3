"""The saturation candidate: the effort channel clipped at a scanned limit, or on the command
channel the replayed loop's voltage clipped (scanned and refined)."""

from __future__ import annotations

import math

import numpy as np
from scipy import optimize

from tuning.diagnose.candidates.base import ChannelCandidate
from tuning.diagnose.command import command_view
from tuning.diagnose.evaluator import Evaluator, Scored, scan_forms
from tuning.diagnose.forms import Context, Form
from tuning.diagnose.rules import SATURATION_QUANTILES, VOLTAGE_LIMIT_FRACTIONS, VOLTAGE_LIMIT_LOGGED
from tuning.diagnose.signals import decimate_log, with_channel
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


class SaturationCandidate(ChannelCandidate):
    """Saturation: the replayed loop's voltage limit on the command channel, else the channel's."""

    effect = "saturation"

    def forms(self, ctx, ev, selected, current):
        """The best limit of a grid by training residual (None when the channel is all zero)."""
        if ev.loop is not None:
            return voltage_saturation_scan(ev, selected)
        raw = np.abs(np.asarray(ev.train.columns[ctx.channel], dtype=float))
        raw = raw[np.isfinite(raw)]
        qs = np.quantile(raw, SATURATION_QUANTILES)
        grid = np.unique(qs[qs > 0])
        if grid.size == 0:
            return None, None
        f, sc = scan_forms(ev, selected, [saturation_form(ctx, float(s), grid.size) for s in grid])
        return f, sc
