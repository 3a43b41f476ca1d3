"""The diagnosis' typed results: one candidate tried (:class:`CandidateResult`) and the answer
(:class:`GapDiagnosis`), from which the ``gap-diagnosis/1`` JSON is built."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FORMAT = "gap-diagnosis/1"


@dataclass(frozen=True)
class CandidateResult:
    """One effect tried on top of a model (step 3).

    Attributes:
        effect: Effect name.
        params: Physical parameters (SI, names as in ``twin.effects`` where they exist).
        rms_after: Held-out gap with the effect added [channel unit].
        reduction: 1 - rms_after / rms_before, rms_before being the gap of the model it was
            added to (the baseline for the first round) [-].
        significant: The significance rule's (a), (b), (c) hold.
        p_value: One-sided p-value of the held-out test on the judged channel (not
            corrected: the rule compares it with level / candidates), None if not computed.
        ci_ok: Amplitude interval excludes 0 (None when not computable).
        reason: Why it is not significant ('' when it is).
        evidence: The held-out reduction the rule judged when the effect is judged on its
            own evidence instead of the channel (a delay: the voltage equation; flexibility
            and backlash: the forward evidence band) [-]; None when that is ``reduction``;
            1 for decisive evidence that no reduction measures (a current limit's plateau on
            ``i_q_ref``, ``candidates.saturation.CurrentLimit``).
    """

    effect: str
    params: dict
    rms_after: float | None
    reduction: float | None
    significant: bool
    p_value: float | None = None
    ci_ok: bool | None = None
    reason: str = ""
    evidence: float | None = None

    @property
    def strength(self) -> float | None:
        """What forward selection ranks by: the judged reduction (``evidence`` or ``reduction``)."""
        return self.reduction if self.evidence is None else self.evidence

    def as_dict(self) -> dict:
        """The candidate's JSON object (``gap-diagnosis/1``)."""
        return {"effect": self.effect, "params": self.params, "rms_after": self.rms_after,
                "reduction": self.reduction, "significant": bool(self.significant),
                "p_value": self.p_value, "ci_excludes_zero": self.ci_ok, "reason": self.reason,
                "evidence_reduction": self.evidence}


@dataclass(frozen=True)
class GapDiagnosis:
    """The answer (see ``shared/spec/gap-report.md``); :meth:`as_dict` gives the JSON.

    Arrays (``t``, residuals, regime labels) are kept for plots; they are not in the JSON.
    ``window``: the windows a big log was diagnosed on (``tuning.windows``), None when the
    whole log was used.
    """

    log: str
    validation: str
    channel: str
    unit: str
    baseline: dict
    where: list
    candidates: list
    selected: list
    final: dict
    by_position: list
    by_frequency: dict
    by_frequency_after: dict
    rounds: list
    matched: dict
    notes: list
    stationarity: dict = field(default_factory=dict)
    t: np.ndarray = field(repr=False, default=None)
    pos: np.ndarray = field(repr=False, default=None)
    residual_before: np.ndarray = field(repr=False, default=None)
    residual_after: np.ndarray = field(repr=False, default=None)
    regimes: object = field(repr=False, default=None)
    dt: float = 0.0
    window: dict | None = None

    def as_dict(self) -> dict:
        """The ``gap-diagnosis/1`` JSON object (no NaN: None, with a note)."""
        notes = list(self.notes)
        d = {"format": FORMAT, "log": self.log, "validation": self.validation, "channel": self.channel,
             "unit": self.unit, "baseline": self.baseline, "where": self.where,
             "candidates": [c.as_dict() for c in self.candidates], "selected": list(self.selected),
             "final": self.final, "by_position": self.by_position, "by_frequency": self.by_frequency,
             "by_frequency_after": self.by_frequency_after, "rounds": self.rounds, "matched": self.matched,
             "stationarity": self.stationarity, "window": self.window}
        d = _finite(d, notes, "")
        d["notes"] = notes
        return d


def _finite(x, notes: list, path: str):
    """Replace non-finite floats by None (noting where), numpy scalars by Python ones."""
    if isinstance(x, dict):
        return {k: _finite(v, notes, f"{path}.{k}" if path else str(k)) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v, notes, f"{path}[{i}]") for i, v in enumerate(x)]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        if not math.isfinite(v):
            notes.append(f"{path}: not computable ({v}); written as null")
            return None
        return v
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
