"""The parameter base and the registry of effect names (twin.effects.base, .registry)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.twin.effects.loop import run
from twin import effects as fx
from twin.errors import ParameterError


def test_names_and_metadata():
    assert fx.EFFECT_NAMES == ("coulomb_friction", "stribeck_friction", "backlash", "cogging", "gravity",
                               "delay", "saturation", "flexibility")
    rng = np.random.default_rng(0)
    for name in fx.EFFECT_NAMES + fx.SENSOR_NAMES:
        cls = fx.effect_class(name)
        e = fx.random_effect(name, rng)
        assert e.name == name
        v = e.to_vector()
        assert v.shape == (len(cls.param_names()),) and set(cls.units()) == set(cls.param_names())
        lo, hi = e.bounds()
        assert np.all(lo <= v) and np.all(v <= hi), (name, lo, v, hi)  # a random draw lies in its own bounds
        assert cls.from_vector(v) == e  # round trip is exact (same floats)


def test_validation_messages():
    with pytest.raises(ParameterError, match=r"CoulombFriction.tau_pos = -1"):
        fx.CoulombFriction(-1.0, 0.1)
    with pytest.raises(ParameterError, match="whole number"):
        fx.Cogging(0.1, 36.5)
    with pytest.raises(ParameterError, match="valid options"):
        fx.effect_class("magic")
    with pytest.raises(ParameterError, match=r"\[n, 3\]"):
        fx.effect_torque("coulomb_friction", np.ones((2, 2)), np.zeros(5), np.zeros(5))
    with pytest.raises(ParameterError, match="given twice"):
        run(np.zeros(10), [fx.CoulombFriction(0.1, 0.1), fx.CoulombFriction(0.2, 0.2)])
    with pytest.raises(ParameterError, match="must be below the total inertia"):
        run(np.zeros(10), [fx.Flexibility(10.0, 0.0, 1.0)])
    with pytest.raises(ParameterError, match="rng"):
        run(np.zeros(10), [fx.CurrentNoise(0.1)])
