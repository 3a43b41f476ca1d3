"""The torque forms the gap diagnosis fits: what each effect adds to the rigid q-axis model.

:func:`effect_torque` gives, for a parameter matrix ``params[n, k]`` (columns in
``effect_class(name).param_names()`` order) and measured motion, the torque ``[n, T]``
each parameter row adds. Algebraic effects (coulomb, stribeck, cogging, gravity) are pure
functions of (pos, vel); backlash and flexibility are dynamic (the load side is
integrated, driven by the measured motor motion); delay and saturation act on signals,
not as a torque: :func:`delay_signal` and :func:`saturate_signal`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from twin.effects.friction import smooth_sign
from twin.effects.mechanics import G, periodic_interp
from twin.effects.registry import ALGEBRAIC_EFFECTS, DYNAMIC_EFFECTS, SIGNAL_EFFECTS, effect_class
from twin.errors import ParameterError


def _as_params(name: str, params, k: int) -> np.ndarray:
    p = np.atleast_2d(np.asarray(params, dtype=np.float64))
    if p.ndim != 2 or p.shape[1] != k:
        raise ParameterError(f"effect_torque({name!r}): params must be [n, {k}] "
                             f"({', '.join(effect_class(name).param_names())}), got shape {p.shape}")
    return p


def effect_torque(name: str, params, pos, vel, acc=None, *, dt: float | None = None,
                  gravity_table: np.ndarray | None = None) -> np.ndarray:
    """Torque [N m] an effect adds to the rigid q-axis model, for n parameter rows.

    Args:
        name: One of ``ALGEBRAIC_EFFECTS + DYNAMIC_EFFECTS``.
        params: Parameter matrix [n, k] in ``effect_class(name).param_names()`` order
            (for "gravity" the :class:`Gravity` columns; with ``gravity_table`` the
            :class:`TableGravity` columns (scale, gear_ratio, q_offset)).
        pos: Measured motor position [T] [rad].
        vel: Measured motor speed [T] [rad/s].
        acc: Motor acceleration [T] [rad/s^2] (dynamic effects; default: gradient of vel).
        dt: Sample time [s] (required by the dynamic effects).
        gravity_table: Optional link torque table [m] [N m] over [0, 2 pi) for gravity.

    Returns:
        float64 [n, T]: load torque at the motor shaft (add to Kt * i_q predicted by the
        twin, i.e. measured Kt i ~ J acc + B vel + effect_torque).

    Dynamic forms (backlash, flexibility): the load side is integrated (semi-implicit
    Euler, sub-stepped so that the contact/spring frequency times the sub-step is <= 0.2,
    motor position interpolated linearly), driven by the measured motor motion, starting
    centred in the gap and at rest relative to the motor; the result is the shaft torque
    T_s minus J_load * acc (the rigid twin already carries J_load in its inertia).
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    vel = np.ascontiguousarray(vel, dtype=np.float64)
    if pos.shape != vel.shape or pos.ndim != 1:
        raise ParameterError(f"effect_torque: pos and vel must be 1-D of equal length, got {pos.shape}, {vel.shape}")
    v = vel[None, :]
    if name == "coulomb_friction":
        p = _as_params(name, params, 3)
        s = smooth_sign(v, p[:, 2:3])
        return np.where(s >= 0, p[:, 0:1] * s, p[:, 1:2] * s)
    if name == "stribeck_friction":
        p = _as_params(name, params, 4)
        return p[:, 0:1] * np.exp(-(np.abs(v) / p[:, 1:2]) ** p[:, 2:3]) * smooth_sign(v, p[:, 3:4])
    if name == "cogging":
        p = _as_params(name, params, 3)
        return p[:, 0:1] * np.sin(p[:, 1:2] * pos[None, :] + p[:, 2:3])
    if name == "gravity":
        if gravity_table is not None:
            p = _as_params(name, params, 3)
            tab = np.asarray(gravity_table, dtype=np.float64)
            q = p[:, 2:3] + pos[None, :] / p[:, 1:2]
            return p[:, 0:1] * periodic_interp(q, tab) / p[:, 1:2]
        p = _as_params(name, params, 5)
        q = p[:, 4:5] + pos[None, :] / p[:, 3:4]
        return p[:, 0:1] * G * p[:, 1:2] * np.cos(q + p[:, 2:3]) / p[:, 3:4]
    if name in DYNAMIC_EFFECTS:
        if dt is None or not dt > 0:
            raise ParameterError(f"effect_torque({name!r}) is dynamic: pass dt > 0 [s]")
        a = np.gradient(vel, dt) if acc is None else np.ascontiguousarray(acc, dtype=np.float64)
        if name == "backlash":
            p = _as_params(name, params, 4)
            half, jl, k, c = p[:, 0] / 2, p[:, 1], p[:, 2], p[:, 3]
        else:
            p = _as_params(name, params, 3)
            half, jl, k, c = np.zeros(p.shape[0]), p[:, 2], p[:, 0], p[:, 1]
        ts = _shaft_torque_batch(half, jl, k, c, pos, vel, dt)
        return ts - jl[:, None] * a[None, :]
    if name in SIGNAL_EFFECTS:
        raise ParameterError(f"effect {name!r} acts on signals, not as a torque: use "
                             f"{'delay_signal' if name == 'delay' else 'saturate_signal'}()")
    raise ParameterError(f"effect {name!r} unknown; valid options: {', '.join(ALGEBRAIC_EFFECTS + DYNAMIC_EFFECTS)}")


@njit(cache=True)
def _shaft_torque_batch(half, jl, k, c, pos, vel, dt):
    n = half.size
    T = pos.size
    out = np.empty((n, T))
    for j in range(n):
        w_nat = math.sqrt(k[j] / jl[j])
        nsub = max(1, int(math.ceil(w_nat * dt / 0.2)))
        h = dt / nsub
        th_l = pos[0]
        w_l = vel[0]
        for t in range(T):
            p0 = pos[t - 1] if t > 0 else pos[0]
            v0 = vel[t - 1] if t > 0 else vel[0]
            ts = 0.0
            for s in range(nsub):
                f = (s + 1) / nsub
                th_m = p0 + f * (pos[t] - p0)
                w_m = v0 + f * (vel[t] - v0)
                d = th_m - th_l
                if d > half[j]:
                    ts = k[j] * (d - half[j]) + c[j] * (w_m - w_l)
                elif d < -half[j]:
                    ts = k[j] * (d + half[j]) + c[j] * (w_m - w_l)
                else:
                    ts = 0.0
                w_l += h * ts / jl[j]
                th_l += h * w_l
            out[j, t] = ts
    return out


def delay_signal(x, delays, dt: float) -> np.ndarray:
    """Delayed copies x(t - d) of a sampled signal for n delays (linear interpolation).

    Args:
        x: Signal [T] sampled at ``dt``.
        delays: Delays [n] [s] (>= 0).
        dt: Sample time [s].

    Returns:
        float64 [n, T]; before the start the first sample is held.
    """
    x = np.asarray(x, dtype=np.float64)
    d = np.atleast_1d(np.asarray(delays, dtype=np.float64))
    if np.any(d < 0) or not np.all(np.isfinite(d)):
        raise ParameterError(f"delay_signal: delays must be finite and >= 0 [s], got {d}")
    t = np.arange(x.size) * dt
    return np.stack([np.interp(t - di, t, x, left=x[0]) for di in d])


def saturate_signal(x, limits) -> np.ndarray:
    """Clip a signal (e.g. predicted i_q [A] or u_q [V]) to +-limit for n limits -> [n, T]."""
    x = np.asarray(x, dtype=np.float64)
    lim = np.atleast_1d(np.asarray(limits, dtype=np.float64))[:, None]
    if np.any(lim <= 0):
        raise ParameterError(f"saturate_signal: limits must be > 0, got {lim.ravel()}")
    return np.clip(x if x.ndim == 2 else x[None, :], -lim, lim)
