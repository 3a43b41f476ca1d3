"""The :class:`Candidate` protocol (how one effect of the vocabulary is fitted and judged on
top of the current model) and :class:`ChannelCandidate`, the judgement on the effort channel
that most effects share."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from tuning.diagnose.evaluator import Scored, amplitude_check
from tuning.diagnose.forms import Context, Form
from tuning.diagnose.result import CandidateResult
from tuning.diagnose.rules import SignificanceRule
from twin.errors import DataError, ParameterError

# what a fit that cannot be made raises: the candidate is then "not identifiable" (with a note)
NOT_FITTED = (DataError, ParameterError, ValueError, FloatingPointError)
NOT_FITTED_ON_BAND = NOT_FITTED + (np.linalg.LinAlgError,)


def not_fitted(effect: str, notes: list, exc: Exception, where: str = "") -> tuple:
    """The trial of an effect whose fit failed: noted, and judged not identifiable."""
    notes.append(f"{effect}: not fitted{where} ({exc})")
    return CandidateResult(effect, {}, None, None, False, reason=f"not identifiable: {exc}"), None, None


def not_applicable(effect: str, reason: str = "not applicable to this log") -> tuple:
    """The trial of an effect that does not apply to this log."""
    return CandidateResult(effect, {}, None, None, False, reason=reason), None, None


class Candidate(Protocol):
    """One effect of the vocabulary (``twin.effects.EFFECT_NAMES``) as the diagnosis tries it."""

    effect: str

    def forms(self, ctx: Context, ev, selected: list[Form], current: Scored) -> tuple:
        """The effect's form given the current model, its grid scanned where it has one:
        (form or None when not applicable, scored or None when not yet fitted)."""

    def judge(self, ctx: Context, ev, selected: list[Form], current: Scored, rule: SignificanceRule,
              notes: list) -> tuple:
        """Fit the effect on top of ``selected`` and judge it: (CandidateResult, scored or None, form)."""


class ChannelCandidate:
    """An effect judged on the effort channel (module docstring of ``tuning.diagnose``, step 4):
    :meth:`SignificanceRule.judge` on the channel's held-out residuals, amplitude interval."""

    effect = ""

    def forms(self, ctx: Context, ev, selected: list[Form], current: Scored) -> tuple:
        """See :class:`Candidate`."""
        raise NotImplementedError

    def scan_reasons(self, form: Form) -> list[str]:
        """Why the scanned form's value is no evidence (at a grid's edge); [] when it is."""
        return []

    def judge(self, ctx: Context, ev, selected: list[Form], current: Scored, rule: SignificanceRule,
              notes: list) -> tuple:
        """See :class:`Candidate`."""
        effect = self.effect
        try:
            form, sc = self.forms(ctx, ev, selected, current)
            if form is None:
                return not_applicable(effect)
            if sc is None:
                sc = ev.evaluate(selected + [form])
        except NOT_FITTED as exc:
            return not_fitted(effect, notes, exc)
        params = {k: float(v) for k, v in form.physical(sc.fit.params).items()}
        v = rule.judge(current.resid_held, sc.resid_held)
        ci_ok, ci_reason = amplitude_check(form, sc.fit)
        reasons = list(v.reasons)
        if rule.require_ci and ci_ok is False:
            reasons.append(ci_reason)
        reasons += self.scan_reasons(form)
        return CandidateResult(effect, params, sc.rms_held, v.reduction, not reasons, v.p, ci_ok,
                               "; ".join(reasons)), sc, form
