"""The torque forms of the gap diagnosis (twin.effects.forms)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.twin.effects.loop import DT, steady
from twin import effects as fx
from twin.errors import ParameterError


def test_flexibility_dynamic_form_matches_closed_form():
    k, c, jl = 30.0, 0.01, 1.0e-4
    w0, amp = 300.0, 0.01
    t = np.arange(30000) * DT
    pos, vel, acc = amp * np.sin(w0 * t), amp * w0 * np.cos(w0 * t), -amp * w0 ** 2 * np.sin(w0 * t)
    out = fx.effect_torque("flexibility", [[k, c, jl]], pos, vel, acc, dt=DT)[0]
    s = 1j * w0  # steady state: theta_l / theta_m = (k + c s) / (J_l s^2 + c s + k)
    h = (k + c * s) / (jl * s ** 2 + c * s + k)
    want = np.real(jl * s ** 2 * (h - 1.0) * amp * np.exp(1j * (w0 * t - math.pi / 2)))
    tail = slice(20000, None)  # transient decays with time constant 2 J_l / c = 0.02 s
    # semi-implicit Euler at h = dt / nsub (w h <= 0.2): phase error ~ w h / 2 -> ~2 % of the peak
    assert np.max(np.abs(out[tail] - want[tail])) < 0.03 * np.max(np.abs(want))


def test_backlash_dynamic_form():
    k, c, jl, width = 30.0, 0.01, 1.0e-4, 0.05
    t = np.arange(20000) * DT
    pos = 0.01 * np.sin(300.0 * t)
    vel, acc = 3.0 * np.cos(300.0 * t), -900.0 * np.sin(300.0 * t)
    # no play: backlash is the flexibility form with the contact stiffness (same integrator)
    b0 = fx.effect_torque("backlash", [[0.0, jl, k, c]], pos, vel, acc, dt=DT)
    f0 = fx.effect_torque("flexibility", [[k, c, jl]], pos, vel, acc, dt=DT)
    np.testing.assert_allclose(b0, f0, rtol=1e-12, atol=1e-15)
    # a motion that stays inside the play transmits nothing: the load stays put, the effect is -J_l acc
    a = 0.45 * width / 2  # starts at rest, centred: 0 <= pos <= 0.9 width / 2
    p2, v2, a2 = a * (1 - np.cos(300.0 * t)), 300.0 * a * np.sin(300.0 * t), 9e4 * a * np.cos(300.0 * t)
    bw = fx.effect_torque("backlash", [[width, jl, k, c]], p2, v2, a2, dt=DT)
    np.testing.assert_allclose(bw[0], -jl * a2, rtol=1e-12)


def test_effect_torque_batch_matches_single_rows():
    rng = np.random.default_rng(3)
    t = np.arange(3000) * DT
    pos = 3.0 * np.sin(2 * math.pi * 2 * t)
    vel = np.gradient(pos, DT)
    for name in fx.ALGEBRAIC_EFFECTS:
        es = [fx.random_effect(name, rng) for _ in range(4)]
        P = np.stack([e.to_vector() for e in es])
        out = fx.effect_torque(name, P, pos, vel)
        assert out.shape == (4, t.size)
        np.testing.assert_allclose(out[1], fx.effect_torque(name, P[1:2], pos, vel)[0], rtol=1e-14)
    c = fx.CoulombFriction(0.3, 0.1, 0.2)
    out = fx.effect_torque("coulomb_friction", c.to_vector()[None], pos, vel)[0]
    np.testing.assert_allclose(out, np.where(vel >= 0, 0.3, 0.1) * np.tanh(vel / 0.2), rtol=1e-14)
    with pytest.raises(ParameterError, match="delay_signal"):
        fx.effect_torque("delay", [[0.0, 0.0]], pos, vel)
