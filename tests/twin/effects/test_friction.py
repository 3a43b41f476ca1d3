"""Signatures of the friction effects in the closed loop (twin.effects.friction)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.twin.effects.loop import MOTOR, run, steady
from twin import effects as fx
from twin.params import CascadeGains


def test_coulomb_constant_opposing_asymmetric():
    tp, tn = 0.30, 0.12
    ref = np.concatenate([np.full(6000, 20.0), np.full(6000, -20.0)])
    r = run(ref, [fx.CoulombFriction(tp, tn, v_eps=0.05)])
    i = r.signals["i_q"]
    w = r.signals["speed_true"]
    # steady state: Kt i = B w + T_c; tanh(20/0.05) = 1 to 1e-300, the PI integrator removes the error
    assert steady(i[:6000]) * MOTOR.Kt == pytest.approx(MOTOR.B * 20.0 + tp, rel=1e-4)
    assert steady(i) * MOTOR.Kt == pytest.approx(-MOTOR.B * 20.0 - tn, rel=1e-4)
    tl = r.signals["load_torque"]
    moving = np.abs(w) > 3 * 0.05
    assert np.all(tl[moving & (w > 0)] == pytest.approx(tp, rel=6e-3))  # tanh(3) = 0.995
    assert np.all(tl[moving & (w < 0)] == pytest.approx(-tn, rel=6e-3))
    assert np.sign(tl[5990]) == 1 and np.sign(tl[-10]) == -1  # the sign flips at the reversal


def test_stribeck_higher_at_low_speed():
    e = fx.StribeckFriction(tau_s=0.2, v_s=3.0, shape=2.0, v_eps=0.05)
    c = fx.CoulombFriction.symmetric(0.1, 0.05)
    # the Stribeck slope is negative damping, at most tau_s sqrt(2/e) / v_s = 0.057 N m s/rad: the
    # speed loop must damp more (Kt kp_s = 0.116) or the drive stick-slips (weaker gains do).
    stiff = CascadeGains.from_list([10.5, 2700.0, 0.2, 10.0], "pi")
    extra = []
    for w in (0.5, 2.0, 6.0, 30.0):
        r = run(np.full(8000, w), [c, e], gains=stiff)
        extra.append(steady(r.signals["i_q"]) * MOTOR.Kt - MOTOR.B * w)
        # the Stribeck curve: tau_c + tau_s exp(-(w/v_s)^2), within 1e-3 N m (integrator settled)
        assert extra[-1] == pytest.approx(0.1 + 0.2 * math.exp(-(w / 3.0) ** 2), abs=1e-3)
    assert all(a > b for a, b in zip(extra, extra[1:]))  # strictly higher at lower speed
