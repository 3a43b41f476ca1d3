"""Fit and score: a set of effect forms fitted on the training part by the inverse model and
scored on the held-out part (:class:`Evaluator`), with what a diagnosis computes once per log
(:class:`EvidenceCache`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tuning.diagnose.command import CommandLoop
from tuning.diagnose.forms import Form
from tuning.inverse_model import InverseFit, fit_inverse
from twin.axislog import AxisLog
from twin.errors import DataError, ParameterError
from twin.metrics import rms


@dataclass
class Scored:
    """One model fitted on training and scored on held-out data."""

    forms: tuple
    fit: InverseFit
    rss_train: float  # training residual sum of squares [channel unit^2]
    n_train: int
    n_eff: float  # training samples counted by the noise bandwidth
    p: int  # fitted parameters (J, B, offset and the forms')
    rms_held: float  # held-out gap [channel unit]
    resid_held: np.ndarray


@dataclass
class EvidenceCache:
    """What a diagnosis computes at most once per log, on first use.

    Each item is None until computed and False when it cannot be computed for this log.
    """

    voltage_delay: object = None  # candidates.delay.VoltageDelay: the delay on the voltage equation
    voltage_limit: object = None  # candidates.saturation.VoltageLimit: an applied-voltage limit on it
    wide: object = None  # candidates.cogging.WideEvidence: cogging on the wide band
    flex: object = None  # evidence.flexibility.FlexEvidence: the compliance on the evidence band
    evidence: dict | None = None  # the forward evidence band's inputs (candidates.drive.evidence_inputs)
    play: object = None  # (evidence.play.PlayEvidence, the width scan's second point [rad])
    winding: object = None  # (R [ohm], L [H]) of the winding for the evidence band


class Evaluator:
    """Fits a set of forms on the training log and scores it on the held-out log.

    ``train``, ``held``: the parts as fitted (decimated to the gap's band); ``raw_train``,
    ``raw_held``: the same parts at the log rate (on the command channel: the logged samples,
    whose ``i_q_ref`` the forms replay), ``loop`` / ``loop_design``: the log's current loop
    with the re-matched / datasheet R, L (None on the measured channel); ``warmups``:
    {"train", "held"}: the samples just before each part (a time split), for replays.
    ``cache``: what the candidates compute once per log; ``fits``: fits made so far.
    """

    def __init__(self, train: AxisLog, held: AxisLog, rng: np.random.Generator, *, particles: int, iterations: int,
                 cutoff_hz: float, raw_train: AxisLog | None = None, raw_held: AxisLog | None = None,
                 loop: CommandLoop | None = None, loop_design: CommandLoop | None = None,
                 warmups: dict | None = None):
        self.train, self.held, self.rng = train, held, rng
        self.particles, self.iterations = particles, iterations
        self.cutoff_hz = cutoff_hz
        self.fits = 0
        self.raw_train, self.raw_held = raw_train, raw_held
        self.loop, self.loop_design = loop, loop_design
        self.warmups = {} if warmups is None else warmups
        self.cache = EvidenceCache()

    def applied(self, log: AxisLog, forms: Sequence[Form], which: str) -> AxisLog:
        """``log`` with the forms' transforms applied (channel replacements first)."""
        for f in sorted(forms, key=lambda f: not f.replaces_channel):
            if f.transform is not None:
                log = f.transform(log, which)
        return log

    def score(self, forms: Sequence[Form], fit: InverseFit) -> tuple[float, np.ndarray]:
        """Held-out gap of a fitted model: (rms, residual) [channel unit]."""
        h = self.applied(self.held, forms, "held")
        s = fit.filtered(h)
        r = s.measured - fit.predict_filtered(s)
        # the measured channel of the UNtransformed held-out log is the reference
        return rms(r), r

    def evaluate(self, forms: Sequence[Form]) -> Scored:
        """Fit J, B, offset and the forms' parameters on training, score on held-out."""
        terms = [t for f in forms for t in f.terms]
        tr = self.applied(self.train, forms, "train")
        nonlinear = any(not t.linear for t in terms)
        fit = fit_inverse(tr, extra=terms, rng=self.rng if nonlinear else None, cutoff_hz=self.cutoff_hz,
                          particles=self.particles, iterations=self.iterations)
        self.fits += 1
        rms_h, r_h = self.score(forms, fit)
        resid = fit.residual
        p = 3 + sum(f.k for f in forms)
        n_eff = resid.size * min(1.0, 2.0 * fit.model.cutoff_hz * float(np.median(np.diff(fit.t))))
        return Scored(tuple(forms), fit, float(resid @ resid), resid.size, n_eff, p, rms_h, r_h)


def amplitude_check(form: Form, fit: InverseFit) -> tuple[bool | None, str]:
    """The rule's (c): (amplitude's 95 % interval excludes 0 and no torque is negative, or None when not
    computable; why not)."""
    if not form.amplitude:
        return None, ""
    for name in form.nonneg:
        if fit.params.get(name, 0.0) < 0.0:
            ci = fit.ci95.get(name)
            if ci is None or ci[1] < 0.0:
                return False, f"{name} = {fit.params[name]:.4g} is negative (non-physical)"
    any_known = False
    for name in form.amplitude:
        ci = fit.ci95.get(name)
        if ci is None:
            continue
        any_known = True
        if ci[0] > 0.0 or ci[1] < 0.0:
            return True, ""
    if not any_known:
        return None, "confidence interval not computable"
    return False, "amplitude's 95 % interval includes 0"


def scan_forms(ev: Evaluator, selected: list[Form], forms: list[Form]) -> tuple[Form, Scored]:
    """Best of a grid of linear forms by TRAINING residual (the held-out part is not used to choose)."""
    best = None
    for f in forms:
        try:
            sc = ev.evaluate(selected + [f])
        except (DataError, ParameterError):
            continue
        if best is None or sc.rss_train < best[1].rss_train:
            best = (f, sc)
    if best is None:
        raise DataError("no grid point could be fitted")
    return best
