"""Friction effects: Coulomb (asymmetric, smooth sign) and Stribeck (extra friction at low speed).

Friction is a load torque with the sign of the speed; ``side`` picks the mass of a
two-mass drive it acts on. Viscous friction is not an effect here: it is the twin's own
``MotorParams.B``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from twin.effects.base import Effect, EffectParam


def smooth_sign(vel: np.ndarray, v_eps) -> np.ndarray:
    """Smooth sign tanh(vel / v_eps) [-] of a speed [rad/s] with velocity scale v_eps [rad/s]."""
    return np.tanh(vel / v_eps)


@dataclass(frozen=True)
class CoulombFriction(Effect):
    """Coulomb friction, possibly asymmetric, with a smooth sign.

    T = tau_pos * s  if s >= 0 else tau_neg * s,   s = tanh(w / v_eps),
    so T -> +tau_pos for w >> v_eps and -> -tau_neg for w << -v_eps. ``v_eps`` is the
    velocity scale of the smooth sign (the slope at w = 0 is tau / v_eps): at |w| = 3 v_eps
    the torque is within 0.5 % of its full value. No stiction (see StribeckFriction).

    Args:
        tau_pos: Friction torque magnitude for positive speed [N m].
        tau_neg: Friction torque magnitude for negative speed [N m].
        v_eps: Velocity scale of the smooth sign [rad/s] (motor side).
        side: ``"motor"`` (default) or ``"load"``: which mass of a two-mass model
            (Backlash / Flexibility on) the friction acts on, with that mass's speed;
            irrelevant for a rigid drive. Not a fitted parameter.
    """

    tau_pos: float
    tau_neg: float
    v_eps: float = 0.2
    side: str = "motor"

    name: ClassVar[str] = "coulomb_friction"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("tau_pos", "N m", 0.0, 1e3, 0.0, 2.0),
        EffectParam("tau_neg", "N m", 0.0, 1e3, 0.0, 2.0),
        EffectParam("v_eps", "rad/s", 0.0, 1e3, 0.02, 2.0, frozen=True, lo_open=True),
    )

    @classmethod
    def symmetric(cls, tau_c: float, v_eps: float = 0.2) -> "CoulombFriction":
        """Symmetric friction tau_c [N m] with smooth-sign scale v_eps [rad/s]."""
        return cls(tau_c, tau_c, v_eps)

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "CoulombFriction":
        """A plausible instance: friction 0.05-0.3 N m (times ``scale``), asymmetry up to +-30 %."""
        t = rng.uniform(0.05, 0.3) * scale
        return cls(t, t * rng.uniform(0.7, 1.3), 0.2)


@dataclass(frozen=True)
class StribeckFriction(Effect):
    """Stribeck friction: the extra friction at low speed, on top of Coulomb friction.

    T = tau_s * exp(-(|w| / v_s)^shape) * tanh(w / v_eps).
    It is largest near standstill (-> tau_s) and vanishes for |w| >> v_s, so
    CoulombFriction + StribeckFriction gives the classic Stribeck curve with breakaway
    torque tau_c + tau_s. shape = 2 is Gaussian, 1 exponential.

    Args:
        tau_s: Extra breakaway torque at standstill [N m].
        v_s: Stribeck velocity [rad/s] (motor side).
        shape: Stribeck exponent [-], in (0, 10].
        v_eps: Velocity scale of the smooth sign [rad/s].
        side: ``"motor"`` or ``"load"`` (see CoulombFriction).
    """

    tau_s: float
    v_s: float
    shape: float = 2.0
    v_eps: float = 0.2
    side: str = "motor"

    name: ClassVar[str] = "stribeck_friction"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("tau_s", "N m", 0.0, 1e3, 0.0, 2.0),
        EffectParam("v_s", "rad/s", 0.0, 1e4, 0.2, 50.0, lo_open=True),
        EffectParam("shape", "-", 0.0, 10.0, 0.5, 3.0, lo_open=True),
        EffectParam("v_eps", "rad/s", 0.0, 1e3, 0.02, 2.0, frozen=True, lo_open=True),
    )

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "StribeckFriction":
        """A plausible instance: extra breakaway 0.05-0.3 N m (times ``scale``), v_s 2-15 rad/s, shape 1 or 2."""
        return cls(rng.uniform(0.05, 0.3) * scale, rng.uniform(2.0, 15.0), rng.choice([1.0, 2.0]), 0.2)

