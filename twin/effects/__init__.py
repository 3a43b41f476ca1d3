"""The one library of unmodelled effects of a joint drive (and its sensor models).

Every effect is a small frozen dataclass with physical parameters (SI, validated) and a
fixed ``name`` from the gap-report vocabulary (``../shared/spec/gap-report.md``):

========================  ==========================================================
``coulomb_friction``      :class:`CoulombFriction`  (asymmetric allowed)
``stribeck_friction``     :class:`StribeckFriction` (extra friction at low speed)
``backlash``              :class:`Backlash`         (dead zone between motor and load)
``cogging``               :class:`Cogging`          (ripple periodic in motor position)
``gravity``               :class:`Gravity` (m g r cos) / :class:`TableGravity`
                          (any pose-dependent table, e.g. from MuJoCo via ``twin.arm``)
``delay``                 :class:`Delay`            (command and/or measurement)
``saturation``            :class:`Saturation`       (voltage and current limits)
``flexibility``           :class:`Flexibility`      (two-mass gear compliance)
========================  ==========================================================

Sensor models (not gap-report effects, but composable the same way):
:class:`EncoderQuantization`, :class:`CurrentNoise`, :class:`SpeedEstimation`.

Conventions (all quantities at the MOTOR shaft, like ``twin.params.MotorParams``):
    J dw/dt = Kt i - B w - T_load,   T_load = sum of effect torques [N m].
With Backlash or Flexibility on, the drive becomes a two-mass system (J_m = J - J_load
on the motor, J_load beyond the gear): cogging acts on the motor, gravity and the
external load on the load mass, friction on the side its ``side`` field names.
An effect torque is a load torque: positive means the motor has to push positively to
overcome it (friction opposes motion, so its torque has the sign of the speed). A gear
ratio N relates link and motor side: theta_motor = N q_link, T_motor = T_link / N.

The package, one concept per module:

- :mod:`~twin.effects.base`: :class:`EffectParam` (one parameter: unit, range, fitting
  bounds, frozen) and the :class:`Effect` mixin (validation, vectors, bounds, the
  ``random(rng, scale=1.0)`` protocol);
- :mod:`~twin.effects.friction`, :mod:`~twin.effects.mechanics` (cogging, gravity,
  backlash, flexibility), :mod:`~twin.effects.drive` (delay, saturation),
  :mod:`~twin.effects.sensors`: the dataclasses by family;
- :mod:`~twin.effects.registry`: the names (``EFFECT_NAMES`` ...), :func:`effect_class`,
  :func:`random_effect`;
- :mod:`~twin.effects.forms`: the torque forms the gap diagnosis fits
  (:func:`effect_torque`, :func:`delay_signal`, :func:`saturate_signal`);
- :mod:`~twin.effects.kernels`: the packed effect vector (named slots ``EP_*``) and the
  numba kernels of the forward simulation;
- :mod:`~twin.effects.simulator`: :func:`pack_effects` and :func:`simulate_with_effects`
  (closed-loop drive with any list of effects switched on).
"""

from twin.effects.base import Effect, EffectParam
from twin.effects.drive import Delay, Saturation
from twin.effects.forms import delay_signal, effect_torque, saturate_signal
from twin.effects.friction import CoulombFriction, StribeckFriction
from twin.effects.kernels import EFFECT_SLOTS, motor_side_torque
from twin.effects.mechanics import G, Backlash, Cogging, Flexibility, Gravity, TableGravity
from twin.effects.registry import (ALGEBRAIC_EFFECTS, DYNAMIC_EFFECTS, EFFECT_CLASSES, EFFECT_NAMES,
                                   SENSOR_CLASSES, SENSOR_NAMES, SIGNAL_EFFECTS, effect_class, random_effect)
from twin.effects.sensors import CurrentNoise, EncoderQuantization, SpeedEstimation
from twin.effects.simulator import EffectsSetup, pack_effects, simulate_with_effects

__all__ = ["simulate_with_effects", "pack_effects", "EFFECT_SLOTS", "motor_side_torque", "EffectsSetup",
           "EFFECT_NAMES", "SENSOR_NAMES", "ALGEBRAIC_EFFECTS", "DYNAMIC_EFFECTS", "SIGNAL_EFFECTS",
           "EFFECT_CLASSES", "SENSOR_CLASSES", "EffectParam", "Effect", "CoulombFriction", "StribeckFriction",
           "Cogging", "Gravity", "TableGravity", "Delay", "Saturation", "Backlash", "Flexibility",
           "EncoderQuantization", "CurrentNoise", "SpeedEstimation", "effect_class", "effect_torque",
           "delay_signal", "saturate_signal", "random_effect", "G"]
