"""Drive effects that act on signals, not as a torque: transport delays and voltage / current limits."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from twin.effects.base import Effect, EffectParam


@dataclass(frozen=True)
class Delay(Effect):
    """Transport delays of the drive.

    command: the inverter applies u(t - command) instead of u(t) (computation + PWM);
    measurement: the drive and the log see y(t - measurement) for every measured signal
    (position, speed, current). In simulation a delay is realized with a ring buffer and
    linear interpolation between samples (fractional delays allowed).

    Args:
        command: Delay of the voltage command [s].
        measurement: Delay of the measured signals [s].
    """

    command: float = 0.0
    measurement: float = 0.0

    name: ClassVar[str] = "delay"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("command", "s", 0.0, 1.0, 0.0, 5e-3),
        EffectParam("measurement", "s", 0.0, 1.0, 0.0, 5e-3),
    )

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "Delay":
        """A plausible instance: command delay 0.1-0.6 ms, measurement delay 0-0.5 ms (both times ``scale``)."""
        return cls(rng.uniform(1e-4, 6e-4) * scale, rng.uniform(0.0, 5e-4) * scale)


@dataclass(frozen=True)
class Saturation(Effect):
    """Voltage and current limits the drive applies (unknown to the twin).

    The inverter clips the q voltage to [-u_max, u_max]; the speed loop clips its
    current reference to [-i_max, i_max] (with the controller's anti-windup). Applied
    together with MotorParams' own limits, the tighter one wins.

    Args:
        u_max: Voltage limit [V] (inf = none).
        i_max: Current limit [A] (inf = none).
    """

    u_max: float = math.inf
    i_max: float = math.inf

    name: ClassVar[str] = "saturation"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("u_max", "V", 0.0, math.inf, 1.0, 600.0, lo_open=True),
        EffectParam("i_max", "A", 0.0, math.inf, 0.5, 50.0, lo_open=True),
    )

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "Saturation":
        """A plausible instance: limits 100-300 V and 5-15 A (divided by ``scale``)."""
        return cls(rng.uniform(100.0, 300.0) / scale, rng.uniform(5.0, 15.0) / scale)

