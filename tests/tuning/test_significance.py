"""The significance rule's held-out test is calibrated by construction: on residuals where the
candidate is truly absent its rejection rate at level a is at most a plus its binomial margin,
for white, AR(1) and band-limited residuals (what the diagnosis' decimated band leaves)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from tuning.diagnose.rules import SignificanceRule, autocorrelation_time, held_out_test

REPS = 1000  # replications per case
N_HELD = 400  # held-out samples: a 4 s benchmark log's held-out part decimated to 4 f_c (1.2 s x 400 Hz ~ 480)
LEVELS = (0.1, 0.05, 0.01)


def margin(a: float, n: int) -> float:
    """One-sided binomial margin of an empirical rate at level a over n draws: 3.1 standard
    deviations (a chance of 1e-3 that a calibrated test exceeds it; with 3 levels x 3
    cases, a false failure about once in 100 seeds, and the seeds are fixed)."""
    return 3.1 * math.sqrt(a * (1 - a) / n)


def ar1(rng, n, phi):
    """AR(1) noise, unit innovations, its start-up dropped."""
    return signal.lfilter([1.0], [1.0, -phi], rng.standard_normal(n + 200))[200:]


def band(rng, n, wn=0.5):
    """White noise zero-phase filtered below wn x Nyquist (the gap's band at 4 f_c: wn = 0.5)."""
    sos = signal.butter(4, wn, output="sos")
    return signal.sosfiltfilt(sos, rng.standard_normal(n + 400))[200:-200]


CASES = {"white": lambda rng, n: rng.standard_normal(n), "ar0.9": lambda rng, n: ar1(rng, n, 0.9),
         "band": band}


@pytest.mark.parametrize("case", sorted(CASES))
def test_equal_accuracy_rejects_at_most_the_level(case):
    """H0 exactly (mean d = 0): r0, r1 independent draws of the same noise: the p-values are
    ~uniform, so the rejection rate at a is a within its binomial margin (both sides: the
    test is neither over- nor far under-sized)."""
    rng = np.random.default_rng(16)
    gen = CASES[case]
    p = np.array([held_out_test(gen(rng, N_HELD), gen(rng, N_HELD)) for _ in range(REPS)])
    for a in LEVELS:
        rate = float(np.mean(p < a))
        assert rate <= a + margin(a, REPS), (case, a, rate)
        # under-sized by more than half the level would waste power (batch means with >= 8 batches)
        assert rate >= 0.5 * a - margin(a, REPS), (case, a, rate)


def test_absent_candidate_fitted_on_training_is_rejected_at_most_at_the_level():
    """The diagnosis' situation: a candidate column x (a smooth, trajectory-like signal)
    fitted by least squares on the TRAINING part of pure AR(1) residuals, then scored on
    the held-out part: its estimation error only adds to r1 (E d < 0), so the rejection
    rate at a stays below a + margin (it is conservative)."""
    rng = np.random.default_rng(7)
    n_tr, n_h = 1000, N_HELD
    t = np.arange(n_tr + n_h) * 2.5e-3
    p = []
    for _ in range(REPS):
        x = np.sin(2 * math.pi * 1.3 * t + rng.uniform(0, 2 * math.pi)) + 0.5 * np.sign(np.sin(2 * math.pi * 0.7 * t))
        y = ar1(rng, n_tr + n_h, 0.9)
        beta = float(x[:n_tr] @ y[:n_tr] / (x[:n_tr] @ x[:n_tr]))
        p.append(held_out_test(y[n_tr:], y[n_tr:] - beta * x[n_tr:]))
    p = np.array(p)
    for a in LEVELS:
        assert float(np.mean(p < a)) <= a + margin(a, REPS)


def test_a_present_effect_is_found_and_the_rule_reports_it():
    """Power: an effect that removes ~40 % of the held-out rms (y = c x + AR(1) noise, x
    with ~23 periods in the held-out part) is significant below the rule's per-test level
    (0.01 / 8 candidates: 1.25e-3) with a margin; the rule's
    reduction is 1 - rms1 / rms0 exactly."""
    rng = np.random.default_rng(3)
    t = np.arange(1400) * 2.5e-3
    x = np.sin(2 * math.pi * 23.3 * t)  # ~23 periods in the held-out second, several per batch
    y = 0.9 * x + ar1(rng, t.size, 0.9) * 0.25
    beta = float(x[:1000] @ y[:1000] / (x[:1000] @ x[:1000]))
    r0, r1 = y[1000:], y[1000:] - beta * x[1000:]
    rule = SignificanceRule().for_round(8)
    v = rule.judge(r0, r1)
    assert v.reduction == pytest.approx(1 - math.sqrt(np.mean(r1 ** 2) / np.mean(r0 ** 2)), rel=1e-12)
    assert v.reduction > 0.3 and v.p < 1e-4 and v.ok
    # the same residuals swapped: the effect makes the prediction worse, p ~ 1, not significant
    w = rule.judge(r1, r0)
    assert w.p > 0.99 and not w.ok and len(w.reasons) == 2


def test_practical_floor_rejects_a_tiny_but_certain_improvement():
    """(b): a 1 % reduction that the test finds certain (noise-free) does not count."""
    r0 = np.sin(np.linspace(0, 40, 800))
    v = SignificanceRule().judge(r0, 0.99 * r0)
    assert v.p < 1e-9 and not v.ok and "reduction" in v.reasons[0]


def test_autocorrelation_time_of_ar1_matches_the_closed_form():
    """AR(1): tau = (1 + phi) / (1 - phi) (19 at phi 0.9). Tolerance 10 %: the windowed
    estimator's standard error on 2e5 samples is ~ tau sqrt(2 (2M + 1) / N) ~ 4 % (M ~ 5 tau),
    plus the window's bias ~ exp(-5)."""
    rng = np.random.default_rng(0)
    for phi in (0.0, 0.5, 0.9):
        tau = autocorrelation_time(ar1(rng, 200_000, phi))
        assert tau == pytest.approx((1 + phi) / (1 - phi), rel=0.10)


def test_rule_refuses_a_bad_level():
    with pytest.raises(Exception, match="level"):
        SignificanceRule(level=0.0)
    assert SignificanceRule(level=0.02).for_round(4).alpha == pytest.approx(0.005)
