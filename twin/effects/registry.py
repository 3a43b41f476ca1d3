"""The vocabulary of effect names (``../shared/spec/gap-report.md``) and the class behind each.

``EFFECT_NAMES`` are the gap-report effects, ``SENSOR_NAMES`` the sensor models; the
effects split by how the diagnosis forms them: algebraic torques of (pos, vel), dynamic
torques of an integrated load side, and effects on signals.
"""

from __future__ import annotations

import numpy as np

from twin.effects.base import Effect
from twin.effects.drive import Delay, Saturation
from twin.effects.friction import CoulombFriction, StribeckFriction
from twin.effects.mechanics import Backlash, Cogging, Flexibility, Gravity
from twin.effects.sensors import CurrentNoise, EncoderQuantization, SpeedEstimation
from twin.errors import ParameterError

EFFECT_NAMES = ("coulomb_friction", "stribeck_friction", "backlash", "cogging", "gravity",
                "delay", "saturation", "flexibility")
SENSOR_NAMES = ("encoder_quantization", "current_noise", "speed_estimation")
ALGEBRAIC_EFFECTS = ("coulomb_friction", "stribeck_friction", "cogging", "gravity")
DYNAMIC_EFFECTS = ("backlash", "flexibility")
SIGNAL_EFFECTS = ("delay", "saturation")

EFFECT_CLASSES = {c.name: c for c in (CoulombFriction, StribeckFriction, Backlash, Cogging, Gravity,
                                      Delay, Saturation, Flexibility)}
SENSOR_CLASSES = {c.name: c for c in (EncoderQuantization, CurrentNoise, SpeedEstimation)}


def effect_class(name: str) -> type:
    """The dataclass for an effect or sensor ``name`` (Gravity for "gravity")."""
    cls = EFFECT_CLASSES.get(name) or SENSOR_CLASSES.get(name)
    if cls is None:
        raise ParameterError(f"effect {name!r} unknown; valid options: {', '.join(EFFECT_NAMES + SENSOR_NAMES)}")
    return cls


def random_effect(name: str, rng: np.random.Generator, scale: float = 1.0) -> Effect:
    """A physically plausible instance of effect ``name`` (see each class's ``random``)."""
    return effect_class(name).random(rng, scale)
