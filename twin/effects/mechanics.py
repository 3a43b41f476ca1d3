"""Mechanical effects of the joint: cogging (position ripple), gravity (pose-dependent load)
and the two-mass gear effects backlash (play) and flexibility (compliance).

All torques are at the motor shaft; a gear ratio N relates link and motor side:
theta_motor = N q_link, T_motor = T_link / N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from twin.effects.base import Effect, EffectParam
from twin.errors import ParameterError

G = 9.80665  # standard gravity [m/s^2]


@dataclass(frozen=True)
class Cogging(Effect):
    """Cogging / torque ripple, periodic in motor position.

    T = amplitude * sin(periods * theta_m + phase),
    ``periods`` cycles per mechanical motor revolution (e.g. lcm(slots, 2 p) for
    cogging, 6 p for the 6th-harmonic ripple of a PMSM).

    Args:
        amplitude: Ripple amplitude [N m].
        periods: Ripple periods per motor revolution [-] (whole number >= 1).
        phase: Phase at theta_m = 0 [rad].
    """

    amplitude: float
    periods: float = 36.0
    phase: float = 0.0

    name: ClassVar[str] = "cogging"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("amplitude", "N m", 0.0, 1e3, 0.0, 0.5),
        EffectParam("periods", "1/rev", 1.0, 1e4, 1.0, 1e4, frozen=True),
        EffectParam("phase", "rad", -2 * math.pi, 2 * math.pi, -math.pi, math.pi),
    )

    def _check(self) -> None:
        if self.periods != round(self.periods):
            raise ParameterError(f"Cogging.periods = {self.periods!r} must be a whole number >= 1 "
                                 "(periods per motor revolution)")

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "Cogging":
        """A plausible instance: ripple 0.01-0.06 N m (times ``scale``), 24, 36 or 48 periods per revolution."""
        return cls(rng.uniform(0.01, 0.06) * scale, float(rng.choice([24, 36, 48])),
                   rng.uniform(-math.pi, math.pi))


@dataclass(frozen=True)
class Gravity(Effect):
    """Pose-dependent gravity load of one axis (a point mass on a lever).

    Link side: tau(q) = m g r cos(q + phase), with q = q_offset + theta / gear_ratio the
    link angle for motor-side angle theta. Motor side: T = tau(q) / gear_ratio.
    For the whole arm (other joints, payload) use :class:`TableGravity` from
    ``twin.arm.Arm.gravity_effect``.

    Args:
        mass: Mass [kg].
        radius: Distance of the centre of mass from the axis [m].
        phase: Angle of the lever at q = 0 w.r.t. the horizontal [rad].
        gear_ratio: Motor / link speed ratio N [-] (1 = direct drive).
        q_offset: Link angle at motor angle 0 [rad].
    """

    mass: float
    radius: float
    phase: float = 0.0
    gear_ratio: float = 1.0
    q_offset: float = 0.0

    name: ClassVar[str] = "gravity"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("mass", "kg", 0.0, 1e4, 0.0, 100.0),
        EffectParam("radius", "m", 0.0, 100.0, 0.0, 2.0, frozen=True),
        EffectParam("phase", "rad", -2 * math.pi, 2 * math.pi, -math.pi, math.pi),
        EffectParam("gear_ratio", "-", 0.0, 1e4, 1.0, 1e4, frozen=True, lo_open=True),
        EffectParam("q_offset", "rad", -1e4, 1e4, -1e4, 1e4, frozen=True),
    )

    def link_torque(self, q: np.ndarray) -> np.ndarray:
        """Link-side holding torque m g r cos(q + phase) [N m] at link angle q [rad]."""
        return self.mass * G * self.radius * np.cos(np.asarray(q) + self.phase)

    def table(self, n: int = 4096) -> tuple[np.ndarray, np.ndarray]:
        """(q[n] link angles over one turn [rad], link torque[n] [N m]) for the kernel."""
        q = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        return q, self.link_torque(q)

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0, gear_ratio: float = 80.0) -> "Gravity":
        """A plausible instance: 5-25 kg (times ``scale``) on a 0.05-0.2 m lever behind a ``gear_ratio`` reducer."""
        return cls(rng.uniform(5.0, 25.0) * scale, rng.uniform(0.05, 0.2), rng.uniform(-math.pi, math.pi),
                   gear_ratio)


@dataclass(frozen=True, eq=False)
class TableGravity(Effect):
    """Gravity load from a table over one link turn (e.g. MuJoCo's qfrc_bias of joint 4).

    tau(q) = interp(q mod 2 pi; q_grid, tau_grid) (periodic, linear), motor side
    T = scale * tau(q_offset + theta / gear_ratio) / gear_ratio. ``scale`` (default 1) is
    the fitted parameter (a wrong payload scales the gravity torque).

    Args:
        q_grid: Link angles, increasing, covering [0, 2 pi) uniformly [rad].
        tau_grid: Link-side holding torque at those angles [N m].
        scale: Multiplier [-].
        gear_ratio: Motor / link speed ratio [-].
        q_offset: Link angle at motor angle 0 [rad].
    """

    q_grid: np.ndarray
    tau_grid: np.ndarray
    scale: float = 1.0
    gear_ratio: float = 1.0
    q_offset: float = 0.0

    name: ClassVar[str] = "gravity"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("scale", "-", 0.0, 100.0, 0.0, 3.0),
        EffectParam("gear_ratio", "-", 0.0, 1e4, 1.0, 1e4, frozen=True, lo_open=True),
        EffectParam("q_offset", "rad", -1e4, 1e4, -1e4, 1e4, frozen=True),
    )

    def _check(self) -> None:
        q = np.asarray(self.q_grid, dtype=np.float64)
        t = np.asarray(self.tau_grid, dtype=np.float64)
        if q.ndim != 1 or q.shape != t.shape or q.size < 8:
            raise ParameterError("TableGravity.q_grid and tau_grid must be 1-D of the same length >= 8, "
                                 f"got shapes {q.shape} and {t.shape}")
        dq = 2 * math.pi / q.size
        if not (np.all(np.isfinite(t)) and np.allclose(q, q[0] + dq * np.arange(q.size), atol=1e-9)
                and abs(q[0]) < 1e-12):
            raise ParameterError("TableGravity.q_grid must be uniform on [0, 2 pi) starting at 0 "
                                 "(use np.linspace(0, 2*pi, n, endpoint=False)) with finite tau_grid")
        object.__setattr__(self, "q_grid", q)
        object.__setattr__(self, "tau_grid", t)

    def link_torque(self, q: np.ndarray) -> np.ndarray:
        """Scaled link-side torque at link angle(s) q [N m]."""
        return self.scale * periodic_interp(np.asarray(q, dtype=np.float64), self.tau_grid)

    def table(self, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(q_grid [rad], scaled link torque [N m]) for the kernel (``n`` unused: the table is given)."""
        return self.q_grid, self.scale * self.tau_grid

    @classmethod
    def from_vector(cls, v, **structural):
        """Build from (scale, gear_ratio, q_offset); ``q_grid=`` and ``tau_grid=`` are required keywords."""
        if "q_grid" not in structural or "tau_grid" not in structural:
            raise ParameterError("TableGravity.from_vector needs q_grid= and tau_grid= keywords")
        return super().from_vector(v, **structural)


def periodic_interp(q: np.ndarray, tau_grid: np.ndarray) -> np.ndarray:
    """Periodic linear interpolation of ``tau_grid`` (uniform over [0, 2 pi)) at angles q [rad]."""
    n = tau_grid.size
    x = np.mod(q, 2 * math.pi) * (n / (2 * math.pi))
    i0 = np.floor(x).astype(np.int64) % n
    f = x - np.floor(x)
    return (1.0 - f) * tau_grid[i0] + f * tau_grid[(i0 + 1) % n]


@dataclass(frozen=True)
class Backlash(Effect):
    """Gear play: a dead zone of total ``width`` between motor and load.

    Two-mass model, motor side: the part ``J_load`` of the total inertia sits beyond the
    play, coupled by a stiff contact only while the gap is closed:
        d = theta_m - theta_l,   h = width / 2,
        T_s = k_contact * dz(d) + c_contact * (w_m - w_l) * [|d| > h],
        dz(d) = d - h (d > h), 0 (|d| <= h), d + h (d < -h),
        (J - J_load) dw_m/dt = Kt i - B w_m - T_s - (motor-side effects),
        J_load dw_l/dt = T_s - (load-side torques: gravity, external load).
    While the motor crosses the gap the load does not follow (the dead band on reversal).
    Load-side width b_l at the link is N b_l at the motor.

    Args:
        width: Total play at the motor shaft [rad].
        J_load: Inertia beyond the play, reflected to the motor [kg m^2].
        k_contact: Contact stiffness [N m/rad].
        c_contact: Contact damping [N m s/rad].
    """

    width: float
    J_load: float
    k_contact: float = 2000.0
    c_contact: float = 0.05

    name: ClassVar[str] = "backlash"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("width", "rad", 0.0, 10.0, 0.0, 0.5),
        EffectParam("J_load", "kg m^2", 0.0, 1e4, 1e-5, 1e-2, lo_open=True),
        EffectParam("k_contact", "N m/rad", 0.0, 1e9, 10.0, 1e4, frozen=True, lo_open=True),
        EffectParam("c_contact", "N m s/rad", 0.0, 1e6, 0.0, 1.0, frozen=True),
    )

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0, J_load: float = 1.5e-4) -> "Backlash":
        """A plausible instance: play 0.02-0.12 rad at the motor (times ``scale``), load inertia ``J_load`` [kg m^2]."""
        # 1-5 arcmin at the link of an 80:1 reducer = 0.02-0.12 rad at the motor
        return cls(rng.uniform(0.02, 0.12) * scale, J_load, 2000.0, 0.05)


@dataclass(frozen=True)
class Flexibility(Effect):
    """Gear compliance: two masses coupled by a spring-damper (motor side).

        T_s = k (theta_m - theta_l) + c (w_m - w_l),
        (J - J_load) dw_m/dt = Kt i - B w_m - T_s - (motor-side effects),
        J_load dw_l/dt = T_s - (load-side torques).
    Undamped resonance (motor torque -> motor speed, anti-resonance sqrt(k / J_load)):
        w_r = sqrt(k (1 / J_m + 1 / J_load)),  J_m = J - J_load.
    With Backlash also on, the spring has the backlash dead zone (Backlash.J_load must
    then equal Flexibility.J_load; its contact k, c are not used).

    Args:
        stiffness: Torsional stiffness at the motor shaft [N m/rad].
        damping: Shaft damping [N m s/rad].
        J_load: Load inertia reflected to the motor [kg m^2].
    """

    stiffness: float
    damping: float
    J_load: float

    name: ClassVar[str] = "flexibility"
    PARAMS: ClassVar[tuple[EffectParam, ...]] = (
        EffectParam("stiffness", "N m/rad", 0.0, 1e9, 1.0, 1e4, lo_open=True),
        EffectParam("damping", "N m s/rad", 0.0, 1e6, 0.0, 1.0),
        EffectParam("J_load", "kg m^2", 0.0, 1e4, 1e-5, 1e-2, lo_open=True),
    )

    def resonance(self, J_total: float) -> float:
        """Undamped resonance sqrt(k (1/J_m + 1/J_load)) [rad/s] for total inertia J [kg m^2]."""
        jm = J_total - self.J_load
        if jm <= 0:
            raise ParameterError(f"Flexibility.J_load = {self.J_load:g} must be below the total inertia "
                                 f"J = {J_total:g} kg m^2")
        return math.sqrt(self.stiffness * (1.0 / jm + 1.0 / self.J_load))

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0, J_load: float = 1.5e-4) -> "Flexibility":
        """A plausible instance: resonance 80-250 Hz (stiffness / ``scale``), load inertia ``J_load`` [kg m^2]."""
        # resonance 80..250 Hz for J_m ~ J_load ~ 1.5e-4 kg m^2
        f = rng.uniform(80.0, 250.0)
        k = (2 * math.pi * f) ** 2 / (2.0 / J_load) / scale
        return cls(k, rng.uniform(0.002, 0.01), J_load)

