"""Forward simulation of one closed-loop drive with any list of effects switched on.

:func:`pack_effects` resolves the effect dataclasses into the packed vector of
:mod:`twin.effects.kernels` (:class:`EffectsSetup`); :func:`simulate_with_effects` runs
the numba kernel on it and returns a ``twin.simulate.Response``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from twin.effects.base import Effect
from twin.effects.kernels import (EP_BACKLASH_HALF_WIDTH, EP_COGGING_AMPLITUDE, EP_COGGING_PERIODS,
                                  EP_COGGING_PHASE, EP_COULOMB_ON_LOAD, EP_COULOMB_TAU_NEG, EP_COULOMB_TAU_POS,
                                  EP_COULOMB_V_EPS, EP_DELAY_COMMAND, EP_DELAY_MEASUREMENT, EP_ENCODER_COUNTS,
                                  EP_GRAVITY_GEAR_RATIO, EP_GRAVITY_ON, EP_GRAVITY_Q_OFFSET, EP_I_MAX, EP_J_LOAD,
                                  EP_SHAFT_DAMPING, EP_SHAFT_STIFFNESS, EP_SIZE, EP_SPEED_FILTER_ALPHA,
                                  EP_STRIBECK_ON_LOAD, EP_STRIBECK_SHAPE, EP_STRIBECK_TAU_S, EP_STRIBECK_V_EPS,
                                  EP_STRIBECK_V_S, EP_TWO_MASS, EP_U_MAX, simulate_kernel)
from twin.errors import ParameterError, UnstableError
from twin.fractional import integrator_coefficients
from twin.params import MotorParams, check_range
from twin.plant_model import Plant
from twin.response import Response


@dataclass(frozen=True)
class EffectsSetup:
    """Everything the forward kernel needs, resolved from a list of effects (see :func:`pack_effects`)."""

    ep: np.ndarray          # packed scalars, slots EP_* of twin.effects.kernels
    grav_table: np.ndarray  # link torque over one turn [N m] (length 1 if off)
    J_m: float              # motor-side inertia (J - J_load if two-mass) [kg m^2]
    noise_std: float        # current noise std [A]


def _unique_by_name(effects: Sequence[Effect]) -> dict[str, Effect]:
    """Effect name -> instance; rejects non-effects and a name given twice."""
    seen = {}
    for e in effects:
        if not isinstance(e, Effect):
            raise ParameterError(f"simulate_with_effects: {e!r} is not an effect; use the classes of twin.effects")
        if e.name in seen:
            raise ParameterError(f"simulate_with_effects: effect {e.name!r} given twice; combine into one instance")
        seen[e.name] = e
    return seen


def pack_effects(motor, effects: Sequence[Effect], dt: float) -> EffectsSetup:
    """Resolve a list of effects (at most one per name) into the kernel's packed form.

    Args:
        motor: MotorParams of the drive (J is the TOTAL inertia at the motor shaft).
        effects: Effect and sensor instances.
        dt: Control period [s] (delays are converted to samples).
    """
    ep = np.zeros(EP_SIZE)
    ep[EP_COULOMB_V_EPS] = ep[EP_STRIBECK_V_EPS] = 1.0
    ep[EP_STRIBECK_V_S] = ep[EP_STRIBECK_SHAPE] = ep[EP_GRAVITY_GEAR_RATIO] = 1.0
    ep[EP_U_MAX] = motor.u_max
    ep[EP_I_MAX] = motor.i_max
    grav = np.zeros(1)
    J_m, noise = motor.J, 0.0
    seen = _unique_by_name(effects)
    for name, e in seen.items():
        if name == "coulomb_friction":
            ep[[EP_COULOMB_TAU_POS, EP_COULOMB_TAU_NEG, EP_COULOMB_V_EPS]] = e.tau_pos, e.tau_neg, e.v_eps
            ep[EP_COULOMB_ON_LOAD] = 1.0 if e.side == "load" else 0.0
        elif name == "stribeck_friction":
            ep[[EP_STRIBECK_TAU_S, EP_STRIBECK_V_S, EP_STRIBECK_SHAPE, EP_STRIBECK_V_EPS]] = (
                e.tau_s, e.v_s, e.shape, e.v_eps)
            ep[EP_STRIBECK_ON_LOAD] = 1.0 if e.side == "load" else 0.0
        elif name == "cogging":
            ep[[EP_COGGING_AMPLITUDE, EP_COGGING_PERIODS, EP_COGGING_PHASE]] = e.amplitude, e.periods, e.phase
        elif name == "gravity":
            grav = np.ascontiguousarray(e.table()[1], dtype=np.float64)
            ep[[EP_GRAVITY_ON, EP_GRAVITY_GEAR_RATIO, EP_GRAVITY_Q_OFFSET]] = 1.0, e.gear_ratio, e.q_offset
        elif name == "delay":
            ep[EP_DELAY_COMMAND], ep[EP_DELAY_MEASUREMENT] = e.command / dt, e.measurement / dt
        elif name == "saturation":
            ep[EP_U_MAX] = min(motor.u_max, e.u_max)
            ep[EP_I_MAX] = min(motor.i_max, e.i_max)
        elif name == "encoder_quantization":
            ep[EP_ENCODER_COUNTS] = e.counts_per_rev
        elif name == "current_noise":
            noise = e.std
        elif name == "speed_estimation":
            ep[EP_SPEED_FILTER_ALPHA] = e.alpha(dt)
    fl, bl = seen.get("flexibility"), seen.get("backlash")
    if fl is not None and bl is not None and fl.J_load != bl.J_load:
        raise ParameterError(f"Backlash.J_load = {bl.J_load:g} and Flexibility.J_load = {fl.J_load:g} must be "
                             "equal when both are on (one load inertia beyond the gear)")
    if fl is not None or bl is not None:
        jl = (fl or bl).J_load
        k, c = (fl.stiffness, fl.damping) if fl is not None else (bl.k_contact, bl.c_contact)
        if jl >= motor.J:
            raise ParameterError(f"J_load = {jl:g} kg m^2 must be below the total inertia J = {motor.J:g} kg m^2 "
                                 "(J_load is the part of J beyond the gear)")
        J_m = motor.J - jl
        ep[[EP_TWO_MASS, EP_J_LOAD, EP_SHAFT_STIFFNESS, EP_SHAFT_DAMPING, EP_BACKLASH_HALF_WIDTH]] = (
            1.0, jl, k, c, (bl.width / 2 if bl is not None else 0.0))
    return EffectsSetup(ep=ep, grav_table=grav, J_m=J_m, noise_std=noise)


_SIGNALS = (("speed", "rad/s"), ("speed_true", "rad/s"), ("i_q", "A"), ("i_q_true", "A"),
            ("i_q_ref", "A"), ("u_q", "V"), ("u_applied", "V"), ("position", "rad"),
            ("position_true", "rad"), ("load_torque", "N m"), ("position_load", "rad"),
            ("speed_load", "rad/s"))


def _substeps(motor, setup: EffectsSetup, dt: float) -> int:
    """RK4 sub-steps so that (fastest rate) x (sub-step) <= 0.5 (well inside RK4's stability)."""
    ep = setup.ep
    j_min = min(setup.J_m, ep[EP_J_LOAD]) if ep[EP_TWO_MASS] > 0 else setup.J_m
    rates = [motor.R / motor.L, (motor.Kt * motor.Ke / motor.L) ** 0.5 / motor.J ** 0.5]
    if ep[EP_COULOMB_TAU_POS] > 0 or ep[EP_COULOMB_TAU_NEG] > 0:
        rates.append(max(ep[EP_COULOMB_TAU_POS], ep[EP_COULOMB_TAU_NEG]) / ep[EP_COULOMB_V_EPS] / j_min)
    if ep[EP_STRIBECK_TAU_S] > 0:
        rates.append(ep[EP_STRIBECK_TAU_S] / ep[EP_STRIBECK_V_EPS] / j_min)
    if ep[EP_TWO_MASS] > 0:
        k, c, jl = ep[EP_SHAFT_STIFFNESS], ep[EP_SHAFT_DAMPING], ep[EP_J_LOAD]
        inv = 1.0 / setup.J_m + 1.0 / jl
        rates += [math.sqrt(k * inv), c * inv]
    return max(1, int(math.ceil(dt * max(rates) / 0.5)))


def simulate_with_effects(motor, gains, ref, dt: float, effects: Sequence[Effect] = (), *,
                          rng: np.random.Generator | None = None, load=None):
    """Closed-loop simulation of one drive with any combination of effects switched on.

    The cascade (speed FOPI -> i_q reference, clamped at i_max -> current FOPI -> u_q,
    clamped at u_max, conditional-integration anti-windup) runs once per control period
    ``dt`` with the SAME numba sample function as ``twin.kernel`` (``twin.kernel.fopi_step``,
    section coefficients from ``twin.fractional.integrator_coefficients``); the plant (q-axis motor, rigid or
    two-mass, plus effect torques) is integrated with RK4 over sub-steps with the applied
    voltage held (zero-order hold). Row k holds the signals at t_k = k dt (the state
    before the k-th control update, the outputs of that update).

    Measured signals (what a drive would log): ``position`` (quantized with an encoder),
    ``i_q`` (with noise), ``speed`` (true speed, or the estimate from position with an
    encoder / SpeedEstimation), all delayed by Delay.measurement; ``u_q`` is the command,
    ``u_applied`` what the inverter applies (Delay.command). ``load_torque`` is the torque
    the motor shaft sees from friction, cogging and the load (shaft torque if two-mass).
    ``*_true`` are the physical values, ``position_load`` / ``speed_load`` the load side
    (equal to the motor's without backlash / flexibility).

    Args:
        motor: MotorParams (or a Plant with ``.motor``; speed in rad/s).
        gains: CascadeGains (SI: speed loop A/(rad/s), current loop V/A).
        ref: Speed reference [T] [rad/s] at the control rate.
        dt: Control period [s].
        effects: Effects and sensor models (at most one per name).
        rng: Seeded generator (needed only with CurrentNoise).
        load: External load torque [T] [N m] at the motor shaft (load side), or None.

    Returns:
        ``twin.simulate.Response`` with the signals above and their units.

    Raises:
        ParameterError: invalid input; UnstableError: the loop diverged.
    """
    m = getattr(motor, "motor", motor)
    if not isinstance(m, MotorParams):
        raise ParameterError("simulate_with_effects needs MotorParams (or a physical Plant built with "
                             "Plant.from_motor); the paper plants have no physical torque scale")
    ref = np.ascontiguousarray(ref, dtype=np.float64)
    if ref.ndim != 1 or ref.size < 2 or not np.all(np.isfinite(ref)):
        raise ParameterError(f"simulate_with_effects: ref must be a finite 1-D array (>= 2 samples), got {ref.shape}")
    check_range("simulate_with_effects", "dt", dt, 0.0, 1.0, lo_open=True)
    T = ref.size
    load = np.zeros(T) if load is None else np.ascontiguousarray(load, dtype=np.float64)
    if load.shape != (T,):
        raise ParameterError(f"simulate_with_effects: load must have the shape of ref ({T},), got {load.shape}")
    setup = pack_effects(m, effects, dt)
    if setup.noise_std > 0:
        if rng is None:
            raise ParameterError("simulate_with_effects: CurrentNoise needs rng= (a seeded numpy Generator)")
        noise = rng.normal(0.0, setup.noise_std, T)
    else:
        noise = np.zeros(T)
    g = gains.to_vector6()
    d_i, al_i, be_i = integrator_coefficients(g[2], dt)
    d_s, al_s, be_s = integrator_coefficients(g[5], dt)
    motor6 = np.array([m.R, m.L, m.Kt, m.Ke, m.B, 0.0])
    gains5 = np.array([g[0], g[1], g[3], g[4], 0.0])
    out = np.zeros((T, 13))
    nsub = _substeps(m, setup, dt)
    n_done = simulate_kernel(motor6, gains5, float(d_i), al_i, be_i, float(d_s), al_s, be_s, ref, load,
                              float(dt), nsub, setup.J_m, setup.ep, setup.grav_table, noise, out)
    if out[n_done - 1, 12] > 0:
        raise UnstableError(f"simulate_with_effects: the loop diverged at t = {n_done * dt:.4g} s "
                            f"(gains {gains.to_list()}); reduce the gains or check the effects")
    signals = {"speed_ref": ref.copy()}
    units = {"speed_ref": "rad/s"}
    for j, (name, unit) in enumerate(_SIGNALS):
        signals[name] = out[:, j].copy()
        units[name] = unit
    plant = motor if isinstance(motor, Plant) else Plant.from_motor(m, name="effects")
    return Response(t=np.arange(T) * dt, signals=signals, units=units, plant=plant, gains=gains, dt=float(dt),
                    meta={"effects": [e.name for e in effects]})

