"""The candidate registry: one Candidate per effect of the gap-report vocabulary."""

from __future__ import annotations

from tuning.diagnose.candidates import CANDIDATES
from twin.effects import EFFECT_NAMES


def test_every_effect_name_has_its_candidate_in_vocabulary_order():
    assert tuple(CANDIDATES) == tuple(EFFECT_NAMES)
    for name, cand in CANDIDATES.items():
        assert cand.effect == name
        assert callable(cand.forms) and callable(cand.judge)
