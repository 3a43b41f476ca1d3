"""The effect candidates of the diagnosis, one module per effect family, each behind the
:class:`~tuning.diagnose.candidates.base.Candidate` protocol, and their registry keyed by the
gap-report vocabulary (``twin.effects.EFFECT_NAMES``)."""

from __future__ import annotations

from tuning.diagnose.candidates.backlash import BacklashCandidate
from tuning.diagnose.candidates.base import Candidate
from tuning.diagnose.candidates.cogging import CoggingCandidate
from tuning.diagnose.candidates.delay import DelayCandidate
from tuning.diagnose.candidates.flexibility import FlexibilityCandidate
from tuning.diagnose.candidates.friction import (FRICTION_FORMS, CoulombCandidate, StribeckCandidate, friction_choice,
                                               with_effect)
from tuning.diagnose.candidates.gravity import GravityCandidate
from tuning.diagnose.candidates.saturation import SaturationCandidate
from twin.effects import EFFECT_NAMES

_BY_NAME = {c.effect: c for c in (CoulombCandidate(), StribeckCandidate(), BacklashCandidate(), CoggingCandidate(),
                                  GravityCandidate(), DelayCandidate(), SaturationCandidate(),
                                  FlexibilityCandidate())}
CANDIDATES: dict[str, Candidate] = {name: _BY_NAME[name] for name in EFFECT_NAMES}  # every effect has one

__all__ = ["CANDIDATES", "Candidate", "FRICTION_FORMS", "friction_choice", "try_effect", "with_effect"]


def try_effect(effect: str, ctx, ev, selected: list, current, rule, notes: list) -> tuple:
    """Fit one effect on top of ``selected``; return (CandidateResult, scored or None, form)."""
    return CANDIDATES[effect].judge(ctx, ev, selected, current, rule, notes)
