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

Two uses read the same dataclasses:

1. forward simulation: :func:`simulate_with_effects` (closed-loop drive
   with any list of effects switched on);
2. gap diagnosis: :func:`effect_torque` gives, for a parameter matrix ``params[n, k]``
   (columns in ``cls.param_names()`` order) and measured motion, the torque ``[n, T]``
   each parameter row adds to the rigid q-axis model. Algebraic effects (coulomb,
   stribeck, cogging, gravity) are pure functions of (pos, vel); backlash and
   flexibility are dynamic (the load side is integrated, driven by the measured motor
   motion, see :func:`effect_torque`); delay and saturation act on signals, not as a
   torque: :func:`delay_signal` and :func:`saturate_signal`.

Each class exposes ``PARAMS`` (name, unit, valid range, default fitting bounds, frozen
flag), ``param_names()``, ``units()``, ``bounds() -> (lo[k], hi[k])``, ``frozen()``,
``to_vector()``, ``from_vector(v)`` and ``random(rng, scale=1.0)`` (a physically
plausible instance for an ER20C-like axis-4 drive; ``scale`` multiplies magnitudes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Sequence

import numpy as np
from numba import njit

from twin.errors import ParameterError
from twin.kernel import fopi_step  # the numba FOPI sample (same discretization as the twin)
from twin.params import check_range

G = 9.80665  # standard gravity [m/s^2]

EFFECT_NAMES = ("coulomb_friction", "stribeck_friction", "backlash", "cogging", "gravity",
                "delay", "saturation", "flexibility")
SENSOR_NAMES = ("encoder_quantization", "current_noise", "speed_estimation")
ALGEBRAIC_EFFECTS = ("coulomb_friction", "stribeck_friction", "cogging", "gravity")
DYNAMIC_EFFECTS = ("backlash", "flexibility")
SIGNAL_EFFECTS = ("delay", "saturation")


@dataclass(frozen=True)
class Param:
    """Description of one effect parameter.

    Args:
        name: Field name.
        unit: Unit string (SI).
        lo, hi: Valid range (validation).
        fit_lo, fit_hi: Default fitting bounds (a sub-range of the valid range).
        frozen: True if the parameter is structural and normally not fitted
            (its fitting bounds then equal its value: see :meth:`Effect.bounds`).
        lo_open: True if ``lo`` itself is not allowed.
    """

    name: str
    unit: str
    lo: float
    hi: float
    fit_lo: float
    fit_hi: float
    frozen: bool = False
    lo_open: bool = False


class Effect:
    """Mixin for effect / sensor dataclasses (validation, vectors, bounds)."""

    name: ClassVar[str] = ""
    PARAMS: ClassVar[tuple[Param, ...]] = ()

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for p in self.PARAMS:
            v = check_range(owner, p.name, getattr(self, p.name), p.lo, p.hi, lo_open=p.lo_open)
            object.__setattr__(self, p.name, v)
        self._check()

    def _check(self) -> None:
        """Extra cross-field validation (overridden where needed)."""
        side = getattr(self, "side", "motor")
        if side not in ("motor", "load"):
            raise ParameterError(f"{type(self).__name__}.side = {side!r}; valid options: motor, load")

    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        return tuple(p.name for p in cls.PARAMS)

    @classmethod
    def units(cls) -> dict[str, str]:
        return {p.name: p.unit for p in cls.PARAMS}

    @classmethod
    def frozen(cls) -> np.ndarray:
        """Boolean mask [k]: structural parameters that fitting should keep fixed."""
        return np.array([p.frozen for p in cls.PARAMS], dtype=bool)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Default fitting bounds (lo[k], hi[k]); frozen parameters are pinned at their value."""
        v = self.to_vector()
        lo = np.array([p.fit_lo for p in self.PARAMS])
        hi = np.array([p.fit_hi for p in self.PARAMS])
        fz = self.frozen()
        lo[fz] = v[fz]
        hi[fz] = v[fz]
        return lo, hi

    def to_vector(self) -> np.ndarray:
        return np.array([getattr(self, p.name) for p in self.PARAMS], dtype=np.float64)

    @classmethod
    def from_vector(cls, v: Sequence[float], **structural):
        """Build from a vector in ``param_names()`` order (validated).

        ``structural`` passes fields that are not parameters (e.g. a gravity table).
        """
        v = np.asarray(v, dtype=np.float64).ravel()
        if v.size != len(cls.PARAMS):
            raise ParameterError(f"{cls.__name__}.from_vector needs {len(cls.PARAMS)} values "
                                 f"({', '.join(cls.param_names())}), got {v.size}")
        return cls(**{p.name: float(x) for p, x in zip(cls.PARAMS, v)}, **structural)

    def as_dict(self) -> dict:
        return {p.name: getattr(self, p.name) for p in self.PARAMS}


def _smooth_sign(vel: np.ndarray, v_eps) -> np.ndarray:
    return np.tanh(vel / v_eps)


# --------------------------------------------------------------------------- friction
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("tau_pos", "N m", 0.0, 1e3, 0.0, 2.0),
        Param("tau_neg", "N m", 0.0, 1e3, 0.0, 2.0),
        Param("v_eps", "rad/s", 0.0, 1e3, 0.02, 2.0, frozen=True, lo_open=True),
    )

    @classmethod
    def symmetric(cls, tau_c: float, v_eps: float = 0.2) -> "CoulombFriction":
        return cls(tau_c, tau_c, v_eps)

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "CoulombFriction":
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("tau_s", "N m", 0.0, 1e3, 0.0, 2.0),
        Param("v_s", "rad/s", 0.0, 1e4, 0.2, 50.0, lo_open=True),
        Param("shape", "-", 0.0, 10.0, 0.5, 3.0, lo_open=True),
        Param("v_eps", "rad/s", 0.0, 1e3, 0.02, 2.0, frozen=True, lo_open=True),
    )

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "StribeckFriction":
        return cls(rng.uniform(0.05, 0.3) * scale, rng.uniform(2.0, 15.0), rng.choice([1.0, 2.0]), 0.2)


# --------------------------------------------------------------------------- position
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("amplitude", "N m", 0.0, 1e3, 0.0, 0.5),
        Param("periods", "1/rev", 1.0, 1e4, 1.0, 1e4, frozen=True),
        Param("phase", "rad", -2 * math.pi, 2 * math.pi, -math.pi, math.pi),
    )

    def _check(self) -> None:
        if self.periods != round(self.periods):
            raise ParameterError(f"Cogging.periods = {self.periods!r} must be a whole number >= 1 "
                                 "(periods per motor revolution)")

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "Cogging":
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("mass", "kg", 0.0, 1e4, 0.0, 100.0),
        Param("radius", "m", 0.0, 100.0, 0.0, 2.0, frozen=True),
        Param("phase", "rad", -2 * math.pi, 2 * math.pi, -math.pi, math.pi),
        Param("gear_ratio", "-", 0.0, 1e4, 1.0, 1e4, frozen=True, lo_open=True),
        Param("q_offset", "rad", -1e4, 1e4, -1e4, 1e4, frozen=True),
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("scale", "-", 0.0, 100.0, 0.0, 3.0),
        Param("gear_ratio", "-", 0.0, 1e4, 1.0, 1e4, frozen=True, lo_open=True),
        Param("q_offset", "rad", -1e4, 1e4, -1e4, 1e4, frozen=True),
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
        return self.scale * _periodic_interp(np.asarray(q, dtype=np.float64), self.tau_grid)

    def table(self, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self.q_grid, self.scale * self.tau_grid

    @classmethod
    def from_vector(cls, v, **structural):
        if "q_grid" not in structural or "tau_grid" not in structural:
            raise ParameterError("TableGravity.from_vector needs q_grid= and tau_grid= keywords")
        return super().from_vector(v, **structural)


def _periodic_interp(q: np.ndarray, tau_grid: np.ndarray) -> np.ndarray:
    n = tau_grid.size
    x = np.mod(q, 2 * math.pi) * (n / (2 * math.pi))
    i0 = np.floor(x).astype(np.int64) % n
    f = x - np.floor(x)
    return (1.0 - f) * tau_grid[i0] + f * tau_grid[(i0 + 1) % n]


# --------------------------------------------------------------------------- signal effects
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("command", "s", 0.0, 1.0, 0.0, 5e-3),
        Param("measurement", "s", 0.0, 1.0, 0.0, 5e-3),
    )

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "Delay":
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("u_max", "V", 0.0, math.inf, 1.0, 600.0, lo_open=True),
        Param("i_max", "A", 0.0, math.inf, 0.5, 50.0, lo_open=True),
    )

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "Saturation":
        return cls(rng.uniform(100.0, 300.0) / scale, rng.uniform(5.0, 15.0) / scale)


# --------------------------------------------------------------------------- two-mass effects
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("width", "rad", 0.0, 10.0, 0.0, 0.5),
        Param("J_load", "kg m^2", 0.0, 1e4, 1e-5, 1e-2, lo_open=True),
        Param("k_contact", "N m/rad", 0.0, 1e9, 10.0, 1e4, frozen=True, lo_open=True),
        Param("c_contact", "N m s/rad", 0.0, 1e6, 0.0, 1.0, frozen=True),
    )

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0, J_load: float = 1.5e-4) -> "Backlash":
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
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("stiffness", "N m/rad", 0.0, 1e9, 1.0, 1e4, lo_open=True),
        Param("damping", "N m s/rad", 0.0, 1e6, 0.0, 1.0),
        Param("J_load", "kg m^2", 0.0, 1e4, 1e-5, 1e-2, lo_open=True),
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
        # resonance 80..250 Hz for J_m ~ J_load ~ 1.5e-4 kg m^2
        f = rng.uniform(80.0, 250.0)
        k = (2 * math.pi * f) ** 2 / (2.0 / J_load) / scale
        return cls(k, rng.uniform(0.002, 0.01), J_load)


# --------------------------------------------------------------------------- sensors
@dataclass(frozen=True)
class EncoderQuantization(Effect):
    """Incremental encoder: measured angle = floor(theta / q) q, q = 2 pi / counts_per_rev.

    Args:
        counts_per_rev: Counts per motor revolution [-] (after quadrature), whole number.
    """

    counts_per_rev: float

    name: ClassVar[str] = "encoder_quantization"
    PARAMS: ClassVar[tuple[Param, ...]] = (
        Param("counts_per_rev", "1/rev", 1.0, 1e9, 1.0, 1e9, frozen=True),
    )

    def _check(self) -> None:
        if self.counts_per_rev != round(self.counts_per_rev):
            raise ParameterError(f"EncoderQuantization.counts_per_rev = {self.counts_per_rev!r} "
                                 "must be a whole number")

    @property
    def step(self) -> float:
        """Quantization step [rad]."""
        return 2 * math.pi / self.counts_per_rev

    def quantize(self, theta: np.ndarray) -> np.ndarray:
        return np.floor(np.asarray(theta) / self.step) * self.step

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "EncoderQuantization":
        return cls(float(rng.choice([4096, 16384, 65536])))


@dataclass(frozen=True)
class CurrentNoise(Effect):
    """White Gaussian noise on the measured q-axis current (seeded rng in the simulation).

    Args:
        std: Standard deviation [A].
    """

    std: float

    name: ClassVar[str] = "current_noise"
    PARAMS: ClassVar[tuple[Param, ...]] = (Param("std", "A", 0.0, 1e3, 0.0, 1.0),)

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "CurrentNoise":
        return cls(rng.uniform(0.01, 0.05) * scale)


@dataclass(frozen=True)
class SpeedEstimation(Effect):
    """Speed from position: backward difference + first-order low-pass.

        w_raw[k] = (p[k] - p[k-1]) / dt,
        w_est[k] = w_est[k-1] + a (w_raw[k] - w_est[k-1]),  a = 1 - exp(-2 pi f_c dt),
    p the (quantized, if EncoderQuantization is on) measured position. This estimate is
    what the speed loop sees and what is logged as speed.

    Args:
        cutoff_hz: Filter cut-off f_c [Hz].
    """

    cutoff_hz: float = 1000.0

    name: ClassVar[str] = "speed_estimation"
    PARAMS: ClassVar[tuple[Param, ...]] = (Param("cutoff_hz", "Hz", 0.0, 1e6, 10.0, 5e3, lo_open=True),)

    def alpha(self, dt: float) -> float:
        return 1.0 - math.exp(-2 * math.pi * self.cutoff_hz * dt)

    def estimate(self, pos: np.ndarray, dt: float, w0: float = 0.0) -> np.ndarray:
        """Filtered backward-difference speed [rad/s] of positions ``pos[T]`` [rad]."""
        return _speed_filter(np.asarray(pos, dtype=np.float64), dt, self.alpha(dt), w0)

    @classmethod
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "SpeedEstimation":
        return cls(rng.uniform(500.0, 2000.0))


@njit(cache=True)
def _speed_filter(pos, dt, a, w0):
    out = np.empty_like(pos)
    w = w0
    out[0] = w
    for k in range(1, pos.size):
        w += a * ((pos[k] - pos[k - 1]) / dt - w)
        out[k] = w
    return out


EFFECT_CLASSES = {c.name: c for c in (CoulombFriction, StribeckFriction, Backlash, Cogging, Gravity,
                                      Delay, Saturation, Flexibility)}
SENSOR_CLASSES = {c.name: c for c in (EncoderQuantization, CurrentNoise, SpeedEstimation)}


def effect_class(name: str) -> type:
    """The dataclass for an effect or sensor ``name`` (Gravity for "gravity")."""
    cls = EFFECT_CLASSES.get(name) or SENSOR_CLASSES.get(name)
    if cls is None:
        raise ParameterError(f"effect {name!r} unknown; valid options: {', '.join(EFFECT_NAMES + SENSOR_NAMES)}")
    return cls


# --------------------------------------------------------------------------- diagnosis forms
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
        s = _smooth_sign(v, p[:, 2:3])
        return np.where(s >= 0, p[:, 0:1] * s, p[:, 1:2] * s)
    if name == "stribeck_friction":
        p = _as_params(name, params, 4)
        return p[:, 0:1] * np.exp(-(np.abs(v) / p[:, 1:2]) ** p[:, 2:3]) * _smooth_sign(v, p[:, 3:4])
    if name == "cogging":
        p = _as_params(name, params, 3)
        return p[:, 0:1] * np.sin(p[:, 1:2] * pos[None, :] + p[:, 2:3])
    if name == "gravity":
        if gravity_table is not None:
            p = _as_params(name, params, 3)
            tab = np.asarray(gravity_table, dtype=np.float64)
            q = p[:, 2:3] + pos[None, :] / p[:, 1:2]
            return p[:, 0:1] * _periodic_interp(q, tab) / p[:, 1:2]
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


# --------------------------------------------------------------------------- forward simulation
# Slots of the packed effect vector the kernel reads (one float64 array, no Python objects).
_EP = {n: i for i, n in enumerate((
    "tau_pos", "tau_neg", "veps_c",            # coulomb (0 = off)
    "tau_s", "v_s", "shape", "veps_s",         # stribeck
    "cog_amp", "cog_n", "cog_phase",           # cogging
    "grav_on", "grav_ratio", "grav_q0",        # gravity (table separately)
    "two_mass", "J_l", "k_s", "c_s", "half",   # backlash / flexibility
    "d_cmd", "d_meas",                         # delays [samples]
    "u_max", "i_max",                          # effective limits
    "counts", "est_alpha",                     # encoder counts/rev (0 = off), speed filter (0 = off)
    "fric_load_c", "fric_load_s",              # 1: coulomb / stribeck act on the load mass
))}


@dataclass(frozen=True)
class EffectsSetup:
    """Everything the forward kernel needs, resolved from a list of effects (see :func:`pack_effects`)."""

    ep: np.ndarray          # packed scalars, slots _EP
    grav_table: np.ndarray  # link torque over one turn [N m] (length 1 if off)
    J_m: float              # motor-side inertia (J - J_load if two-mass) [kg m^2]
    noise_std: float        # current noise std [A]


def pack_effects(motor, effects: Sequence[Effect], dt: float) -> EffectsSetup:
    """Resolve a list of effects (at most one per name) into the kernel's packed form.

    Args:
        motor: MotorParams of the drive (J is the TOTAL inertia at the motor shaft).
        effects: Effect and sensor instances.
        dt: Control period [s] (delays are converted to samples).
    """
    ep = np.zeros(len(_EP))
    ep[_EP["veps_c"]] = ep[_EP["veps_s"]] = 1.0
    ep[_EP["v_s"]] = ep[_EP["shape"]] = ep[_EP["grav_ratio"]] = 1.0
    ep[_EP["u_max"]] = motor.u_max
    ep[_EP["i_max"]] = motor.i_max
    grav = np.zeros(1)
    J_m, noise = motor.J, 0.0
    seen = {}
    for e in effects:
        if not isinstance(e, Effect):
            raise ParameterError(f"simulate_with_effects: {e!r} is not an effect; use the classes of twin.effects")
        if e.name in seen:
            raise ParameterError(f"simulate_with_effects: effect {e.name!r} given twice; combine into one instance")
        seen[e.name] = e
    for name, e in seen.items():
        if name == "coulomb_friction":
            ep[[_EP["tau_pos"], _EP["tau_neg"], _EP["veps_c"]]] = e.tau_pos, e.tau_neg, e.v_eps
            ep[_EP["fric_load_c"]] = 1.0 if e.side == "load" else 0.0
        elif name == "stribeck_friction":
            ep[[_EP["tau_s"], _EP["v_s"], _EP["shape"], _EP["veps_s"]]] = e.tau_s, e.v_s, e.shape, e.v_eps
            ep[_EP["fric_load_s"]] = 1.0 if e.side == "load" else 0.0
        elif name == "cogging":
            ep[[_EP["cog_amp"], _EP["cog_n"], _EP["cog_phase"]]] = e.amplitude, e.periods, e.phase
        elif name == "gravity":
            grav = np.ascontiguousarray(e.table()[1], dtype=np.float64)
            ep[[_EP["grav_on"], _EP["grav_ratio"], _EP["grav_q0"]]] = 1.0, e.gear_ratio, e.q_offset
        elif name == "delay":
            ep[_EP["d_cmd"]], ep[_EP["d_meas"]] = e.command / dt, e.measurement / dt
        elif name == "saturation":
            ep[_EP["u_max"]] = min(motor.u_max, e.u_max)
            ep[_EP["i_max"]] = min(motor.i_max, e.i_max)
        elif name == "encoder_quantization":
            ep[_EP["counts"]] = e.counts_per_rev
        elif name == "current_noise":
            noise = e.std
        elif name == "speed_estimation":
            ep[_EP["est_alpha"]] = e.alpha(dt)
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
        ep[[_EP["two_mass"], _EP["J_l"], _EP["k_s"], _EP["c_s"], _EP["half"]]] = (
            1.0, jl, k, c, (bl.width / 2 if bl is not None else 0.0))
    return EffectsSetup(ep=ep, grav_table=grav, J_m=J_m, noise_std=noise)


@njit(cache=True)
def _interp_hist(hist, k, d):
    """hist at fractional sample index k - d (linear); before the start: hist[0]."""
    x = k - d
    if x <= 0.0:
        return hist[0]
    i0 = int(math.floor(x))
    f = x - i0
    if f == 0.0:
        return hist[i0]
    return (1.0 - f) * hist[i0] + f * hist[i0 + 1]


@njit(cache=True)
def _load_side_torque(th, ep, grav, t_ext):
    """Load-side torque at the motor shaft: gravity(theta) + external [N m]."""
    tq = t_ext
    if ep[10] > 0.0:  # grav_on
        ratio = ep[11]
        n = grav.size
        x = ((ep[12] + th / ratio) % (2.0 * math.pi)) * (n / (2.0 * math.pi))
        i0 = int(math.floor(x))
        f = x - i0
        i0 = i0 % n
        tq += ((1.0 - f) * grav[i0] + f * grav[(i0 + 1) % n]) / ratio
    return tq


@njit(cache=True)
def _friction(w, ep, which):
    """Coulomb + Stribeck torque [N m] at speed w; which: 0 all, 1 motor-side ones, 2 load-side ones."""
    tq = 0.0
    if (ep[0] > 0.0 or ep[1] > 0.0) and (which == 0 or (ep[24] > 0.0) == (which == 2)):
        s = math.tanh(w / ep[2])
        tq += ep[0] * s if s >= 0.0 else ep[1] * s
    if ep[3] > 0.0 and (which == 0 or (ep[25] > 0.0) == (which == 2)):
        tq += ep[3] * math.exp(-(abs(w) / ep[4]) ** ep[5]) * math.tanh(w / ep[6])
    return tq


@njit(cache=True)
def _motor_side_torque(th, w, ep):
    """Friction (motor side) + cogging at the motor shaft [N m]."""
    tq = _friction(w, ep, 1 if ep[13] > 0.0 else 0)  # rigid drive: every friction on the one mass
    if ep[7] > 0.0:
        tq += ep[7] * math.sin(ep[8] * th + ep[9])
    return tq


@njit(cache=True)
def _shaft_torque(d, dw, k, c, half):
    if d > half:
        return k * (d - half) + c * dw
    if d < -half:
        return k * (d + half) + c * dw
    return 0.0


@njit(cache=True)
def _deriv(x, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, dx):
    i, w_m, th_m, w_l, th_l = x[0], x[1], x[2], x[3], x[4]
    dx[0] = (u - R * i - Ke * w_m) / L
    tm = Kt * i - B * w_m - _motor_side_torque(th_m, w_m, ep)
    if ep[13] > 0.0:  # two-mass
        ts = _shaft_torque(th_m - th_l, w_m - w_l, ep[15], ep[16], ep[17])
        dx[1] = (tm - ts) / J_m
        dx[3] = (ts - _load_side_torque(th_l, ep, grav, t_ext) - _friction(w_l, ep, 2)) / ep[14]
        dx[4] = w_l
    else:
        dx[1] = (tm - _load_side_torque(th_m, ep, grav, t_ext)) / J_m
        dx[3] = dx[1]
        dx[4] = w_m
    dx[2] = w_m


@njit(cache=True)
def _rk4(x, u, h, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k1, k2, k3, k4, xt):
    _deriv(x, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k1)
    for j in range(5):
        xt[j] = x[j] + 0.5 * h * k1[j]
    _deriv(xt, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k2)
    for j in range(5):
        xt[j] = x[j] + 0.5 * h * k2[j]
    _deriv(xt, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k3)
    for j in range(5):
        xt[j] = x[j] + h * k3[j]
    _deriv(xt, u, R, L, Kt, Ke, B, J_m, ep, grav, t_ext, k4)
    for j in range(5):
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit(cache=True)
def _simulate_kernel(motor6, gains5, d_i, al_i, be_i, d_s, al_s, be_s, ref, load, dt, nsub, J_m,
                     ep, grav, noise, out):
    """Closed-loop drive with effects; out rows (T, 13), see simulate_with_effects."""
    R, L, Kt, Ke, B = motor6[0], motor6[1], motor6[2], motor6[3], motor6[4]
    kp_i, ki_i, kp_s, ki_s = gains5[0], gains5[1], gains5[2], gains5[3]
    T = ref.size
    x = np.zeros(5)
    k1 = np.zeros(5); k2 = np.zeros(5); k3 = np.zeros(5); k4 = np.zeros(5); xt = np.zeros(5)
    ys_i = np.zeros(al_i.size); ys_s = np.zeros(al_s.size)
    st_i = np.array([0.0, 0.0, 0.0, 0.5 * dt]); st_s = np.array([0.0, 0.0, 0.0, 0.5 * dt])
    pos_h = np.zeros(T); i_h = np.zeros(T); w_h = np.zeros(T); u_h = np.zeros(T)
    i_lim, u_lim = ep[21], ep[20]
    counts, est_a = ep[22], ep[23]
    q = 2.0 * math.pi / counts if counts > 0.0 else 0.0
    w_est = 0.0
    pos_prev = 0.0
    h = dt / nsub
    for k in range(T):
        # sensors
        p_raw = math.floor(x[2] / q) * q if q > 0.0 else x[2]
        pos_h[k] = p_raw
        i_h[k] = x[0] + noise[k]
        w_h[k] = x[1]
        p_m = _interp_hist(pos_h, k, ep[19])
        i_m = _interp_hist(i_h, k, ep[19])
        if q > 0.0 or est_a > 0.0:
            w_raw = (p_m - pos_prev) / dt if k > 0 else 0.0
            w_est = w_est + est_a * (w_raw - w_est) if est_a > 0.0 else w_raw
            w_m = w_est
        else:
            w_m = _interp_hist(w_h, k, ep[19])
        pos_prev = p_m
        # cascade: speed loop -> current reference -> current loop -> voltage command
        i_ref = fopi_step(ref[k] - w_m, kp_s, ki_s, i_lim, d_s, al_s, be_s, ys_s, st_s)
        u_cmd = fopi_step(i_ref - i_m, kp_i, ki_i, u_lim, d_i, al_i, be_i, ys_i, st_i)
        u_h[k] = u_cmd
        u_app = _interp_hist(u_h, k, ep[18]) if ep[18] > 0.0 else u_cmd
        if ep[18] > 0.0 and k - ep[18] < 0.0:
            u_app = 0.0  # nothing was commanded before t = 0
        # load torque seen by the motor (for the log)
        tm_side = _motor_side_torque(x[2], x[1], ep)
        if ep[13] > 0.0:
            t_load = tm_side + _shaft_torque(x[2] - x[4], x[1] - x[3], ep[15], ep[16], ep[17])
        else:
            t_load = tm_side + _load_side_torque(x[2], ep, grav, load[k])
        o = out[k]
        o[0] = w_m; o[1] = x[1]; o[2] = i_m; o[3] = x[0]; o[4] = i_ref; o[5] = u_cmd; o[6] = u_app
        o[7] = p_m; o[8] = x[2]; o[9] = t_load; o[10] = x[4]; o[11] = x[3]
        o[12] = 0.0
        for _ in range(nsub):
            _rk4(x, u_app, h, R, L, Kt, Ke, B, J_m, ep, grav, load[k], k1, k2, k3, k4, xt)
        if not (abs(x[1]) < 1e7 and abs(x[0]) < 1e7):
            o[12] = 1.0
            return k + 1
    return T


_SIGNALS = (("speed", "rad/s"), ("speed_true", "rad/s"), ("i_q", "A"), ("i_q_true", "A"),
            ("i_q_ref", "A"), ("u_q", "V"), ("u_applied", "V"), ("position", "rad"),
            ("position_true", "rad"), ("load_torque", "N m"), ("position_load", "rad"),
            ("speed_load", "rad/s"))


def _substeps(motor, setup: EffectsSetup, dt: float) -> int:
    """RK4 sub-steps so that (fastest rate) x (sub-step) <= 0.5 (well inside RK4's stability)."""
    ep = setup.ep
    j_min = min(setup.J_m, ep[_EP["J_l"]]) if ep[_EP["two_mass"]] > 0 else setup.J_m
    rates = [motor.R / motor.L, (motor.Kt * motor.Ke / motor.L) ** 0.5 / motor.J ** 0.5]
    if ep[_EP["tau_pos"]] > 0 or ep[_EP["tau_neg"]] > 0:
        rates.append(max(ep[_EP["tau_pos"]], ep[_EP["tau_neg"]]) / ep[_EP["veps_c"]] / j_min)
    if ep[_EP["tau_s"]] > 0:
        rates.append(ep[_EP["tau_s"]] / ep[_EP["veps_s"]] / j_min)
    if ep[_EP["two_mass"]] > 0:
        k, c, jl = ep[_EP["k_s"]], ep[_EP["c_s"]], ep[_EP["J_l"]]
        inv = 1.0 / setup.J_m + 1.0 / jl
        rates += [math.sqrt(k * inv), c * inv]
    return max(1, int(math.ceil(dt * max(rates) / 0.5)))


def simulate_with_effects(motor, gains, ref, dt: float, effects: Sequence[Effect] = (), *,
                          rng: np.random.Generator | None = None, load=None):
    """Closed-loop simulation of one drive with any combination of effects switched on.

    The cascade (speed FOPI -> i_q reference, clamped at i_max -> current FOPI -> u_q,
    clamped at u_max, conditional-integration anti-windup) runs once per control period
    ``dt`` with the SAME numba sample function as ``twin.kernel`` (``twin.kernel._fopi``,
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
    from twin.errors import UnstableError
    from twin.fractional import integrator_coefficients
    from twin.params import MotorParams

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
    n_done = _simulate_kernel(motor6, gains5, float(d_i), al_i, be_i, float(d_s), al_s, be_s, ref, load,
                              float(dt), nsub, setup.J_m, setup.ep, setup.grav_table, noise, out)
    if out[n_done - 1, 12] > 0:
        raise UnstableError(f"simulate_with_effects: the loop diverged at t = {n_done * dt:.4g} s "
                            f"(gains {gains.to_list()}); reduce the gains or check the effects")
    signals = {"speed_ref": ref.copy()}
    units = {"speed_ref": "rad/s"}
    for j, (name, unit) in enumerate(_SIGNALS):
        signals[name] = out[:, j].copy()
        units[name] = unit
    from twin.plant_model import Plant
    from twin.response import Response

    plant = motor if isinstance(motor, Plant) else Plant.from_motor(m, name="effects")
    return Response(t=np.arange(T) * dt, signals=signals, units=units, plant=plant, gains=gains, dt=float(dt),
                    meta={"effects": [e.name for e in effects]})


def random_effect(name: str, rng: np.random.Generator, scale: float = 1.0) -> Effect:
    """A physically plausible instance of effect ``name`` (see each class's ``random``)."""
    return effect_class(name).random(rng, scale)


EFFECT_SLOTS = _EP
"""Public: slot index of each field in the packed effect vector (``pack_effects``)."""
motor_side_torque = _motor_side_torque
"""Public: numba ``motor_side_torque(theta, w, ep)`` [N m], the friction + cogging torque of a
packed effect vector at motor angle ``theta`` [rad] and speed ``w`` [rad/s]."""

__all__ = ["simulate_with_effects", "pack_effects", "EFFECT_SLOTS", "motor_side_torque", "EffectsSetup", "EFFECT_NAMES", "SENSOR_NAMES",
           "ALGEBRAIC_EFFECTS", "DYNAMIC_EFFECTS", "SIGNAL_EFFECTS",
           "EFFECT_CLASSES", "SENSOR_CLASSES", "Param", "Effect", "CoulombFriction", "StribeckFriction",
           "Cogging", "Gravity", "TableGravity", "Delay", "Saturation", "Backlash", "Flexibility",
           "EncoderQuantization", "CurrentNoise", "SpeedEstimation", "effect_class", "effect_torque",
           "delay_signal", "saturate_signal", "random_effect", "G"]
