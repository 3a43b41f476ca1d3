"""The diagnosis' pipeline: :func:`diagnose`, from a log to its :class:`GapDiagnosis`, as named
stages (the method: ``tuning.diagnose``'s docstring): split (training and held-out parts, a big
log's windows), channel (measured effort or the replayed current loop), band (the gap's band,
decimated to it), baseline (the matched twin), stationarity (same plant?), select (forward
selection of effects) and how far (the gap before and after)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from tuning.diagnose.candidates import friction_choice, try_effect, with_effect
from tuning.diagnose.command import command_loop, declared, stable_views
from tuning.diagnose.evaluator import Evaluator
from tuning.diagnose.forms import make_context
from tuning.diagnose.result import CandidateResult, GapDiagnosis
from tuning.diagnose.rules import (BAND_RANGE, CURRENT_LOOP_BAND, DEFAULT_BAND, DEFAULT_HOLDOUT, HOLDOUT_RANGE,
                                   MIN_BAND, SignificanceRule)
from tuning.diagnose.signals import band_for_parts, decimate_log
from tuning.diagnose.split import check_suitable, time_split
from tuning.diagnose.stationarity import check_stationarity
from tuning.regimes import RegimeThresholds, classify_regimes, gap_by_frequency, gap_by_position, gap_by_regime
from tuning.windows import DIAGNOSE_RULE, WindowRule, choose_windows
from twin.axislog import AxisLog
from twin.effects import EFFECT_NAMES
from twin.errors import DataError, ParameterError
from twin.metrics import rms
from twin.params import check_range


def _ci_text(ci) -> str:
    return "[n/a]" if ci is None else f"[{ci[0]:.4g}, {ci[1]:.4g}]"


@dataclass
class _Parts:
    """Stage "split": the training and held-out parts and what precedes each in time."""

    train: AxisLog
    held: AxisLog
    validation: str  # how the held-out part was chosen
    held_first: bool  # a time split that holds out the FIRST part
    warmups: dict  # {"train", "held"}: the samples just before each part, for replays
    windows: object  # tuning.windows' choice for a big log (None: every sample)


def _split(log: AxisLog, validate: AxisLog | None, holdout: float, window_rule: WindowRule | None,
           notes: list) -> _Parts:
    held_first = False
    if validate is None:
        train, held, validation, held_first = time_split(log, holdout)
    else:
        check_suitable(validate, "validation log")
        train, held = log, validate
        validation = f"separate log {validate.path}" if validate.path is not None else "separate validation log"
    # a time split: each part's replays continue from the part before it
    warmups = {"train": held if held_first else None, "held": None if held_first else train} \
        if validate is None else {}
    windows = choose_windows(train, held, window_rule, holdout if validate is None else None)
    if windows is not None:  # each part's window, its replays continued from its lead-in
        w, wh = windows.train, windows.held
        warmups = {"train": train.rows(w.lead_start, w.start) if w.lead else None,
                   "held": held.rows(wh.lead_start, wh.start) if wh.lead else None}
        train, held = train.rows(w.start, w.stop), held.rows(wh.start, wh.stop)
        notes.append(windows.message)
    return _Parts(train, held, validation, held_first, warmups, windows)


@dataclass
class _Channel:
    """Stage "channel": the effort channel's logs at the log rate and the current loop behind them."""

    raw_train: AxisLog  # the channel's training part (on the command channel: the replayed current as i_q)
    raw_held: AxisLog
    loop: object  # CommandLoop of the command channel (re-matched R, L), None on the measured channel
    loop_design: object  # CommandLoop with the datasheet R, L (None without i_q_ref)
    label: str | None  # "i_q_ref" on the command channel


def _channel(train: AxisLog, held: AxisLog, warmups: dict, notes: list) -> _Channel:
    loop, why = command_loop(train)
    loop_h = command_loop(held)[0] if loop is not None else None
    loop_design = loop  # datasheet R, L (L sets the current loop's design bandwidth)
    views = None
    if loop is not None and loop_h is not None and train.has("u_q") and train.has("i_q"):
        # re-match R, L of the current loop: the inverse model's voltage equation on training
        m = loop.rematched(train)
        views = stable_views(train, held, m, replace(loop_h, R=m.R, L=m.L), warmups)
        if views is not None:
            loop, loop_h = m, replace(loop_h, R=m.R, L=m.L)
            notes.append(f"current loop re-matched from u_q: R = {m.R:.4g} ohm, L = {m.L:.4g} H")
        else:
            notes.append(f"current loop re-matched from u_q (R = {m.R:.4g} ohm, L = {m.L:.4g} H) replays unstable: "
                         "nominal R, L kept")
    if loop is not None and loop_h is not None and views is None:
        views = stable_views(train, held, loop, loop_h, warmups)
        if views is None:
            notes.append("the nominal current loop replays unstable: the gap is measured on i_q instead")
            loop = None
    if loop is not None and loop_h is not None:
        raw_train, raw_held = views
        notes.append("channel i_q_ref: the logged current reference through the log's own current loop "
                     "(controller.current, motor R_nominal, L_nominal, ke) is the twin's current")
        channel_label = "i_q_ref"
    else:
        raw_train, raw_held, loop = train, held, None
        channel_label = None
        if why != "no i_q_ref column":
            notes.append(why + "; the gap is measured on the measured channel")
    return _Channel(raw_train, raw_held, loop, loop_design, channel_label)


def _band(ch: _Channel, band: float, dt_log: float, notes: list) -> float:
    """Stage "band": the gap's band f_c [Hz]."""
    fc = band / dt_log  # the band the gap is measured in: default fs / 20 (the inverse model's)
    loop, loop_design = ch.loop, ch.loop_design
    if loop is not None:
        # keep the band below the current loop's own bandwidth (~kp / L): above it the replayed
        # current loop, not the mechanics, dominates the gap (false alarms otherwise); the
        # larger of the datasheet and re-matched L (the narrower band), but not below fs / 80
        # (a re-matched L that absorbed a delay can be 10x the datasheet's)
        f_cl = loop.kp / max(loop.L, loop_design.L) / (2 * math.pi)
        if CURRENT_LOOP_BAND * f_cl < fc:
            fc = max(CURRENT_LOOP_BAND * f_cl, MIN_BAND / dt_log)
            notes.append(f"band limited to {fc:.4g} Hz: half the current loop's bandwidth ({f_cl:.4g} Hz), "
                         f"at least fs * {MIN_BAND:g}")
    return band_for_parts(fc, band / dt_log, min(ch.raw_train.t.size, ch.raw_held.t.size), dt_log, notes)


def _plant_change(stationarity: dict, notes: list) -> str:
    """Stage "stationarity": why nothing is judged when the plant changed ('' when it did not)."""
    if stationarity.get("same_plant") is not False:
        return ""
    lc = stationarity["level_change"]
    changed = (f"not judged: the plant changed (the {stationarity['channel']} residual of the model fitted on "
               f"training rose {lc['rise']:.1f}x at t = {lc['t_change']:.4g} s in the same operating states "
               f"and stayed there through the held-out part)")
    jr = (stationarity.get("rematched") or {}).get("J")
    jtxt = (f"; J re-matched on the held-out part {jr['held']:.4g} {_ci_text(jr['held_ci95'])} vs "
            f"{jr['train']:.4g} {_ci_text(jr['train_ci95'])} on training" if jr else "")
    notes.append(f"NOT A DIAGNOSIS: training and held-out parts do not come from the same plant: {changed[12:]}"
                 f"{jtxt}; no effect is blamed for that; diagnose a stationary stretch of the log (or pass "
                 "--validate with a log of the same plant)")
    return changed


@dataclass
class _Selection:
    """Stage "select": what forward selection kept, and every round it tried."""

    current: object  # Scored: the model with the selected effects
    selected: list  # their forms
    names: list  # their effect names
    rounds: list
    first_round: list  # CandidateResult of each effect alone on the matched twin


def _select(ctx, ev: Evaluator, base, candidates: Sequence[str], rule: SignificanceRule, max_effects: int,
            changed: str, notes: list) -> _Selection:
    current, selected, sel_names, rounds = base, [], [], []
    first_round: list[CandidateResult] = []
    remaining = list(candidates)
    while remaining and len(selected) < max_effects:
        tried = []
        round_rule = rule.for_round(len(remaining))  # Bonferroni by the candidates of this round
        for effect in remaining:
            res, sc, form = try_effect(effect, ctx, ev, selected, current, round_rule, notes)
            tried.append((res, sc, form))
        # by the judged held-out reduction (a delay's is that of the voltage equation, flexibility's
        # that of its evidence band: ``strength``; their ``reduction`` is the channel's, per the spec)
        tried.sort(key=lambda x: (x[0].strength is None, -(x[0].strength or 0.0)))
        if not rounds:
            first_round = [x[0] for x in tried]
        rounds.append({"on_top_of": list(sel_names), "rms_before": current.rms_held,
                       "tried": [{"effect": r.effect, "reduction": r.reduction, "evidence_reduction": r.evidence,
                                  "significant": r.significant}
                                 for r, _, _ in tried]})
        winners = [x for x in tried if x[0].significant]
        if changed:  # a plant change: what each effect would have removed is reported, none is selected
            first_round = [replace(r, significant=False, reason="; ".join(x for x in (changed, r.reason) if x))
                           for r in first_round]
            rounds[-1]["tried"] = [dict(x, significant=False) for x in rounds[-1]["tried"]]
            break
        if not winners:
            break
        res, sc, form = friction_choice(winners)
        selected.append(form)
        sel_names, merged = with_effect(sel_names, res.effect)
        if merged:
            notes.append(merged)
        current = sc
        remaining.remove(res.effect)
        # not retried on top of it: effects that do not apply to this log, and effects that
        # did not reduce the held-out gap at all (on their channel)
        for r, _, _ in tried:
            hopeless = r.rms_after is None or (r.strength or 0.0) <= 0.0
            if hopeless and r.effect in remaining:
                remaining.remove(r.effect)
    return _Selection(current, selected, sel_names, rounds, first_round)


def diagnose(log: AxisLog, validate: AxisLog | None = None, *, rng: np.random.Generator,
             candidates: Sequence[str] = EFFECT_NAMES, rule: SignificanceRule | None = None,
             holdout: float = DEFAULT_HOLDOUT, thresholds: RegimeThresholds | None = None,
             max_effects: int = 3, particles: int = 20, iterations: int = 15, band: float = DEFAULT_BAND,
             window_rule: WindowRule | None = DIAGNOSE_RULE) -> GapDiagnosis:
    """Diagnose the sim-to-real gap of an axis log (module docstring).

    Args:
        log: The training log (the whole log when ``validate`` is None: its last
            ``holdout`` fraction is then held out).
        validate: Optional separate held-out log (another run of the same axis).
        rng: Seeded generator (PSO stages of nonlinear effects).
        candidates: Effect names to try (default: all of ``EFFECT_NAMES``).
        rule: Significance rule.
        holdout: Held-out fraction of ``log`` when ``validate`` is None, in (0.1, 0.6).
        thresholds: Regime split thresholds.
        max_effects: Most effects forward selection may keep.
        particles, iterations: PSO budget per nonlinear fit.
        band: Upper edge of the band the gap is measured in, as a fraction of the sample
            rate (zero-phase filter cut-off f_c = band * fs), in [0.02, 0.2]. The default
            fs / 20 is the inverse model's; a wider band shows more of cogging and
            flexibility but also the current loop's own dynamics (false alarms measured
            at fs / 8 on the benchmark's effect-free logs).
        window_rule: Big logs (more than ``max_rows`` samples, the log or ``validate``)
            are diagnosed on the most informative window of the training part and of the
            held-out part (``tuning.windows``; a note and ``window`` say which); None uses
            every sample.

    Returns:
        GapDiagnosis (``as_dict()`` is the ``gap-diagnosis/1`` JSON).

    Raises:
        DataError, LogFormatError: the log lacks what a diagnosis needs (message says what).
    """
    rule = rule or SignificanceRule()
    for c in candidates:
        if c not in EFFECT_NAMES:
            raise ParameterError(f"candidate {c!r} unknown; valid options: {', '.join(EFFECT_NAMES)}")
    check_range("diagnose", "holdout", holdout, *HOLDOUT_RANGE)
    check_range("diagnose", "band", band, *BAND_RANGE)
    check_suitable(log, "log")
    notes: list[str] = []
    parts = _split(log, validate, holdout, window_rule, notes)
    if declared(parts.train).any:  # run in the replay and the voltage equation, never a candidate's gap
        notes.append(declared(parts.train).note())
    dt_log = float(np.median(np.diff(parts.train.t)))
    ch = _channel(parts.train, parts.held, parts.warmups, notes)
    fc = _band(ch, band, dt_log, notes)
    train, m_tr = decimate_log(ch.raw_train, fc)
    held, m_h = decimate_log(ch.raw_held, fc)
    if m_tr > 1:
        notes.append(f"fitted and scored on the {fc:.4g} Hz band, decimated by {m_tr} (training) / {m_h} (held-out)")

    # baseline: the matched twin (J, B, offset) on training, scored on held-out
    ev = Evaluator(train, held, rng, particles=particles, iterations=iterations, cutoff_hz=fc,
                   raw_train=parts.train, raw_held=parts.held, loop=ch.loop, loop_design=ch.loop_design,
                   warmups=parts.warmups)
    base = ev.evaluate([])
    ctx = replace(make_context(train, base.fit, dt_log), passes=2 if m_tr > 1 else 1)
    s_held = base.fit.filtered(held)

    try:
        stationarity = check_stationarity(base, ev, reverse=parts.held_first)
    except (DataError, ParameterError, ValueError) as exc:
        stationarity = {"same_plant": None, "reason": f"not checked: {exc}"}
    changed = _plant_change(stationarity, notes)
    sel = _select(ctx, ev, base, candidates, rule, max_effects, changed, notes)
    return _how_far(log, parts, ch, ctx, ev, base, sel, s_held, thresholds, rule, stationarity, notes)


def _how_far(log: AxisLog, parts: _Parts, ch: _Channel, ctx, ev: Evaluator, base, sel: _Selection, s_held,
             thresholds: RegimeThresholds | None, rule: SignificanceRule, stationarity: dict,
             notes: list) -> GapDiagnosis:
    """Stage "how far": baseline vs final gap, overall, per regime, position and frequency."""
    current, selected = sel.current, sel.selected
    unit = {"i_q": "A"}.get(ctx.channel, "N" if ctx.joint_type == "prismatic" else "N m")
    measured_rms = rms(s_held.measured)
    split = classify_regimes(s_held.t, s_held.vel, s_held.acc, s_held.measured, thresholds)
    r0, r1 = base.resid_held, current.resid_held
    where = gap_by_regime(r0, split, after=r1)
    final = {"rms": current.rms_held, "nrmse": current.rms_held / measured_rms if measured_rms > 0 else None,
             "reduction": 1.0 - current.rms_held / base.rms_held if base.rms_held > 0 else None}
    if sel.names:
        final["params"] = {f.effect: {k: float(v) for k, v in f.physical(current.fit.params).items()}
                           for f in selected}
    matched = {k: current.fit.params[k] for k in ("J", "B", "offset") if k in current.fit.params}
    matched_base = {k: base.fit.params[k] for k in ("J", "B", "offset") if k in base.fit.params}
    windows = parts.windows
    return GapDiagnosis(
        log=str(log.path) if log.path is not None else "in-memory log", validation=parts.validation,
        channel=ch.label or ctx.channel, unit=unit,
        baseline={"rms": base.rms_held, "nrmse": base.rms_held / measured_rms if measured_rms > 0 else None,
                  "params": matched_base},
        where=where, candidates=sel.first_round, selected=sel.names, final=final,
        by_position=gap_by_position(s_held.pos, r0), by_frequency=gap_by_frequency(r0, ctx.dt),
        by_frequency_after=gap_by_frequency(r1, ctx.dt), rounds=sel.rounds,
        matched={"baseline": matched_base, "final": matched, "cutoff_hz": ctx.fc, "fits": ev.fits,
                 "rule": {"test": "held-out forecast encompassing, batch-jackknife variance",
                          "level": rule.level, "bonferroni": "candidates per round",
                          "min_reduction": rule.min_reduction, "require_ci": rule.require_ci}},
        notes=notes, stationarity=stationarity, t=s_held.t, pos=s_held.pos, residual_before=r0, residual_after=r1,
        regimes=split, dt=ctx.dt, window=None if windows is None else windows.as_dict())
