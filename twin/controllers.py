"""Discrete PI and fractional PI^lambda controllers, cascaded speed -> current.

C(s) = kp + ki / s^lam at the loop period dt, with the discretization of
:mod:`twin.fractional` (Oustaloup sections + Tustin; lam = 1 is the Tustin PI)::

    I[n] = I[n-1] + (dt/2) (v[n] + v[n-1]),   v = s^(1-lam) e   (v = e for lam = 1)
    u[n] = clamp(kp e[n] + ki I[n], -limit, +limit)

Anti-windup by conditional integration (clamping): on a sample where the unclamped
output is beyond the limit AND the integrator increment pushes it further out, the
integrator keeps its previous value (the s^mu sections still advance: they are a
bounded filter, not an accumulator). The cascade clamps the speed-loop output i_ref to
+-i_max and the current-loop output u to +-u_max.

These are pure-Python per-sample classes: the slow reference of :mod:`twin.kernel`
(same arithmetic, same order), used by tests and the benchmark. Production simulation
goes through the kernel.
"""

from __future__ import annotations

import math

import numpy as np

from twin.errors import ParameterError
from twin.fractional import FractionalIntegrator, GLIntegrator
from twin.params import CascadeGains, FOPIGains

METHODS = ("oustaloup", "gl")


def _clamp(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


class PIController:
    """Integer-order PI with a Tustin integrator, output clamp and conditional integration.

    Args:
        kp: Proportional gain [output/input].
        ki: Integral gain [output/(input s)].
        dt: Loop period [s].
        limit: Output limit (symmetric, > 0; inf = none) [output unit].
    """

    def __init__(self, kp: float, ki: float, dt: float, limit: float = math.inf) -> None:
        g = FOPIGains(kp, ki, 1.0)
        if not (dt > 0 and math.isfinite(dt)):
            raise ParameterError(f"PIController.dt = {dt!r} must be a finite positive time step [s]")
        if not limit > 0:
            raise ParameterError(f"PIController.limit = {limit!r} must be > 0 (inf = none)")
        self.kp, self.ki, self.dt, self.limit = g.kp, g.ki, float(dt), float(limit)
        self.reset()

    def reset(self) -> None:
        """Zero the controller's state."""
        self.integral = 0.0
        self.e_prev = 0.0

    def step(self, e: float) -> float:
        """One sample: error ``e`` -> clamped output."""
        i_old = self.integral
        i_c = i_old + 0.5 * self.dt * (e + self.e_prev)
        u = self.kp * e + self.ki * i_c
        if (u > self.limit and i_c > i_old) or (u < -self.limit and i_c < i_old):
            u = self.kp * e + self.ki * i_old
        else:
            self.integral = i_c
        self.e_prev = e
        return _clamp(u, self.limit)


class FOPIController:
    """Fractional PI^lambda, C(s) = kp + ki / s^lam, discrete, clamped, anti-windup.

    Args:
        gains: kp, ki, lam of this loop.
        dt: Loop period [s].
        limit: Output limit (> 0; inf = none) [output unit].
        method: ``"oustaloup"`` (what the kernel runs) or ``"gl"`` (Grünwald–Letnikov,
            full memory, reference only; there anti-windup drops the input sample).
        n_max: Longest run for ``"gl"`` [samples].
    """

    def __init__(self, gains: FOPIGains, dt: float, limit: float = math.inf, *,
                 method: str = "oustaloup", n_max: int = 100_000) -> None:
        if method not in METHODS:
            raise ParameterError(f"FOPIController.method = {method!r}; valid options: {', '.join(METHODS)}")
        if not limit > 0:
            raise ParameterError(f"FOPIController.limit = {limit!r} must be > 0 (inf = none)")
        self.gains, self.dt, self.limit, self.method = gains, float(dt), float(limit), method
        if method == "oustaloup":
            self.op = FractionalIntegrator(gains.lam, dt)
        else:
            self.op = GLIntegrator(gains.lam, dt, n_max)

    def reset(self) -> None:
        """Zero the controller's state."""
        self.op.reset()

    def step(self, e: float) -> float:
        """One sample: error ``e`` -> clamped output."""
        kp, ki, lim = self.gains.kp, self.gains.ki, self.limit
        i_old = self.op.value
        if self.method == "oustaloup":
            i_c, _ = self.op.predict(e)
        else:
            i_c = self.op.predict(e)
        u = kp * e + ki * i_c
        freeze = (u > lim and i_c > i_old) or (u < -lim and i_c < i_old)
        if freeze:
            u = kp * e + ki * i_old
        self.op.step(e, integrate=not freeze)
        if freeze and self.method == "oustaloup":
            self.op.value = i_old
        return _clamp(u, lim)


class CascadeController:
    """Speed loop -> i_ref (clamped to +-i_max) -> current loop -> u (clamped to +-u_max).

    Args:
        gains: Both loops (current first in vectors).
        dt: Period of both loops [s].
        i_max: Current-reference limit [A] (inf = none).
        u_max: Voltage limit [V] (inf = none).
        method: ``"oustaloup"`` or ``"gl"`` (see :class:`FOPIController`).
    """

    def __init__(self, gains: CascadeGains, dt: float, i_max: float = math.inf,
                 u_max: float = math.inf, *, method: str = "oustaloup", n_max: int = 100_000) -> None:
        self.gains = gains
        self.speed = FOPIController(gains.speed, dt, i_max, method=method, n_max=n_max)
        self.current = FOPIController(gains.current, dt, u_max, method=method, n_max=n_max)

    def reset(self) -> None:
        """Zero the controller's state."""
        self.speed.reset()
        self.current.reset()

    def step(self, ref: float, w: float, i: float) -> tuple[float, float]:
        """One sample: speed ref, measured speed w and current i -> (i_ref [A], u [V])."""
        i_ref = self.speed.step(ref - w)
        return i_ref, self.current.step(i_ref - i)


def reference_closed_loop(coeffs, gains: CascadeGains, ref, dt: float, *, load=None,
                          method: str = "oustaloup") -> dict[str, np.ndarray]:
    """Pure-Python per-sample cascaded loop on a coefficient-form plant (slow reference).

    Same timing and plant update as :func:`twin.kernel.closed_loop_batch` (exact ZOH,
    computed here with ``scipy.linalg.expm``), no divergence handling.

    Args:
        coeffs: One plant row [8] (:meth:`twin.plants.Plant.coeffs`).
        gains: Cascade gains.
        ref: Speed reference [T] (plant speed unit).
        dt: Loop period [s].
        load: Load torque [T] [N m] or None.
        method: Fractional operator, ``"oustaloup"`` or ``"gl"``.

    Returns:
        dict with ``speed``, ``i_q``, ``u_q``, ``i_q_ref`` arrays [T].
    """
    from scipy.linalg import expm

    c = np.asarray(coeffs, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    T = ref.size
    load = np.zeros(T) if load is None else np.asarray(load, dtype=np.float64)
    m = np.zeros((4, 4))
    m[0, 0], m[0, 1], m[1, 0], m[1, 1] = -c[0], -c[2], c[4], -c[3]
    m[0, 2], m[1, 3] = c[1], -c[5]
    e = expm(m * dt)
    phi, gam = e[:2, :2], e[:2, 2:]
    ctl = CascadeController(gains, dt, c[6], c[7], method=method, n_max=T + 1)
    out = {k: np.zeros(T) for k in ("speed", "i_q", "u_q", "i_q_ref")}
    i = w = 0.0
    for k in range(T):
        i_ref, u = ctl.step(ref[k], w, i)
        out["speed"][k], out["i_q"][k], out["u_q"][k], out["i_q_ref"][k] = w, i, u, i_ref
        i, w = (phi[0, 0] * i + phi[0, 1] * w + gam[0, 0] * u + gam[0, 1] * load[k],
                phi[1, 0] * i + phi[1, 1] * w + gam[1, 0] * u + gam[1, 1] * load[k])
    return out


__all__ = ["PIController", "FOPIController", "CascadeController", "reference_closed_loop", "METHODS"]
