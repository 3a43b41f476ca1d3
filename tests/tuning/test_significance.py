"""The significance rule's held-out test is calibrated by construction: on residuals where the
candidate is truly absent (fitted on a training part of pure noise) its rejection rate at level
a is at most a plus its binomial margin, for white, AR(1) and band-limited residuals (what the
diagnosis' decimated band leaves) and for ripple, friction-like and slow candidates."""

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


NOISES = {"white": lambda rng, n: rng.standard_normal(n), "ar0.9": lambda rng, n: ar1(rng, n, 0.9),
          "band": band}
N_TRAIN = 1000  # training samples the absent candidate is fitted on
DT = 2.5e-3  # decimated sample time [s] (4 f_c at f_c = 100 Hz)


def candidate_column(rng, kind: str, n: int) -> np.ndarray:
    """An effect's regressor over training + held-out: a ripple (sine, ~5 periods per held-out
    second), a friction-like sign at a few reversals (sparse: most of it at the switches),
    or a slow random process (a load-dependent term)."""
    t = np.arange(n) * DT
    if kind == "sine":
        return np.sin(2 * math.pi * 5.3 * t + rng.uniform(0, 2 * math.pi))
    if kind == "sparse":
        return np.tanh(20 * np.sin(2 * math.pi * 0.7 * t + rng.uniform(0, 2 * math.pi)))
    return band(rng, n, 0.05)


def absent_candidate_p(rng, noise: str, kind: str) -> float:
    """The diagnosis' situation with the candidate truly absent: pure noise residuals, the
    candidate's amplitude fitted by least squares on the TRAINING part, the held-out part
    judged by the rule's test (r0: residual without it, r1: with it)."""
    x = candidate_column(rng, kind, N_TRAIN + N_HELD)
    y = NOISES[noise](rng, N_TRAIN + N_HELD)
    beta = float(x[:N_TRAIN] @ y[:N_TRAIN] / (x[:N_TRAIN] @ x[:N_TRAIN]))
    return held_out_test(y[N_TRAIN:], y[N_TRAIN:] - beta * x[N_TRAIN:])


@pytest.mark.parametrize("noise", sorted(NOISES))
def test_absent_candidate_rejects_at_most_the_level(noise):
    """H0 (the effect absent, its prediction independent of the held-out noise): for each
    kind of candidate the rejection rate at a is at most a + its binomial margin, and at
    least half of a minus it (p ~ uniform: the test is not far under-sized either, which
    would waste power)."""
    rng = np.random.default_rng(16)
    for kind in ("sine", "sparse", "slow"):
        p = np.array([absent_candidate_p(rng, noise, kind) for _ in range(REPS)])
        for a in LEVELS:
            rate = float(np.mean(p < a))
            assert rate <= a + margin(a, REPS), (noise, kind, a, rate)
            assert rate >= 0.5 * a - margin(a, REPS), (noise, kind, a, rate)


@pytest.mark.parametrize("kind", ["sine", "sparse"])
def test_a_present_effect_is_found_and_the_rule_reports_it(kind):
    """Power: an effect that removes 27-41 % of the held-out rms (y = c x + AR(1) noise; x a
    ripple, or a friction-like sign acting mostly at a few reversals, where a loss-differential
    test with batch means had no power) is significant at the rule's per-test level
    (0.01 / 8 candidates: 1.25e-3; measured p 4-5e-4: 400 samples of AR(1) at phi 0.9 hold
    ~20 independent ones, so 8 batches and Student t with 7 dof); the rule's reduction is
    1 - rms1 / rms0 exactly."""
    rng = np.random.default_rng(3)
    x = candidate_column(rng, kind, N_TRAIN + N_HELD)
    y = 0.7 * x + 0.25 * ar1(rng, x.size, 0.9)
    beta = float(x[:N_TRAIN] @ y[:N_TRAIN] / (x[:N_TRAIN] @ x[:N_TRAIN]))
    r0, r1 = y[N_TRAIN:], y[N_TRAIN:] - beta * x[N_TRAIN:]
    rule = SignificanceRule().for_round(8)
    v = rule.judge(r0, r1)
    assert v.reduction == pytest.approx(1 - math.sqrt(np.mean(r1 ** 2) / np.mean(r0 ** 2)), rel=1e-12)
    assert v.reduction > 0.2 and v.p < rule.alpha and v.ok, v
    # the same residuals swapped (the "effect" undoes the fit): -e does not explain r1 (p not
    # small: measured 0.40 and 0.81) and the rms grows: not significant on both counts
    w = rule.judge(r1, r0)
    assert w.p > rule.alpha and w.reduction < 0 and not w.ok and len(w.reasons) == 2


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
