"""Signatures of the signal effects delay and saturation (twin.effects.drive)."""

from __future__ import annotations

import numpy as np

from tests.twin.effects.loop import DT, run
from twin import effects as fx


def test_delay_is_a_pure_time_shift():
    rng = np.random.default_rng(7)
    ref = np.repeat(rng.uniform(-30.0, 30.0, 40), 250)  # random steps: broadband signals
    for d_samples in (3.0, 7.4):
        r = run(ref, [fx.Delay(command=d_samples * DT, measurement=0.5 * d_samples * DT)])
        for a, b, d in (("u_applied", "u_q", d_samples), ("speed", "speed_true", 0.5 * d_samples)):
            x, y = np.diff(r.signals[a]), np.diff(r.signals[b])
            lags = np.arange(-20, 21)
            xc = [np.dot(x[20:-20], y[20 - L:y.size - 20 - L]) for L in lags]
            lag = lags[int(np.argmax(xc))]
            assert abs(lag - d) <= 1.0, (a, lag, d)  # within one sample
    u = r.signals["u_q"]  # integer part exactly: u_applied[k] interpolates u_q[k-7], u_q[k-8]
    np.testing.assert_allclose(r.signals["u_applied"][100:], 0.6 * u[93:-7] + 0.4 * u[92:-8], atol=1e-9)
    # the signal form used by the diagnosis: a sine delayed by d
    tt = np.arange(2000) * DT
    y = fx.delay_signal(np.sin(50 * tt), [0.0, 2.5e-4], DT)
    np.testing.assert_allclose(y[1, 10:], np.sin(50 * (tt[10:] - 2.5e-4)), atol=3.2e-6)  # linear interp error <= (w dt)^2/8 = 3.1e-6


def test_saturation_clips_at_the_limit():
    r = run(np.full(5000, 150.0), [fx.Saturation(u_max=60.0, i_max=4.0)])
    assert np.max(np.abs(r.signals["i_q_ref"])) == 4.0  # exactly the clamp value
    assert np.max(np.abs(r.signals["u_q"])) == 60.0
    assert np.max(r.signals["i_q"]) < 4.0 * 1.1  # the current loop follows the clipped reference
    sat = fx.saturate_signal(np.linspace(-10, 10, 101), [3.0, 5.0])
    assert sat[0].max() == 3.0 and sat[1].min() == -5.0
