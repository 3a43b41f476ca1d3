"""The sensor models in the closed loop (twin.effects.sensors)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from tests.twin.effects.loop import DT, run, steady
from twin import effects as fx


def test_encoder_quantization_step():
    counts = 4096
    r = run(np.full(5000, 10.0), [fx.EncoderQuantization(counts)])
    p, pt = r.signals["position"], r.signals["position_true"]
    step = 2 * math.pi / counts
    steps = np.diff(p)
    nz = np.abs(steps[steps != 0])
    assert nz.min() == pytest.approx(step, rel=1e-9)  # smallest change = one count
    np.testing.assert_allclose(steps / step, np.round(steps / step), atol=1e-6)  # whole counts only
    assert np.all((pt - p >= -1e-12) & (pt - p < step))  # floor quantization


def test_current_noise_std(rng):
    std = 0.05
    r = run(np.full(20000, 10.0), [fx.CurrentNoise(std)], rng=rng)
    n = r.signals["i_q"] - r.signals["i_q_true"]
    N = n.size
    s2 = np.var(n, ddof=1)
    # (N-1) s^2 / std^2 ~ chi2(N-1): two-sided 1e-4 interval, fails by chance once in 10^4 runs
    lo, hi = stats.chi2.ppf([0.5e-4, 1 - 0.5e-4], N - 1) / (N - 1)
    assert lo < s2 / std ** 2 < hi
    r2 = run(np.full(20000, 10.0), [fx.CurrentNoise(std)], rng=np.random.default_rng(12345))
    np.testing.assert_array_equal(r2.signals["i_q"], r.signals["i_q"])  # same seed, same result


def test_speed_estimation_from_quantized_position():
    counts, fc = 16384, 800.0
    r = run(np.full(5000, 20.0), [fx.EncoderQuantization(counts), fx.SpeedEstimation(fc)])
    p = r.signals["position"]
    a = 1.0 - math.exp(-2 * math.pi * fc * DT)
    w = np.zeros(p.size)  # independent loop: backward difference + first-order filter
    for k in range(1, p.size):
        w[k] = w[k - 1] + a * ((p[k] - p[k - 1]) / DT - w[k - 1])
    np.testing.assert_allclose(r.signals["speed"], w, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(fx.SpeedEstimation(fc).estimate(p, DT), w, rtol=1e-12, atol=1e-9)
    assert steady(r.signals["speed"]) == pytest.approx(20.0, rel=2e-3)  # the loop regulates the estimate
