"""Small validated value types shared by the whole twin.

All values are SI unless a field says otherwise. Each class validates itself in
``__post_init__`` with a message naming the field, the value and the valid range.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from twin.errors import ParameterError


def check_range(owner: str, name: str, value: float, lo: float, hi: float,
                *, lo_open: bool = False, hi_open: bool = False) -> float:
    """Return ``float(value)`` or raise ParameterError naming ``owner.name``, value and range."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{owner}.{name} must be a number, got {value!r}") from None
    ok = math.isfinite(v) or (math.isinf(v) and v > 0 and math.isinf(hi))
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ParameterError(f"{owner}.{name} = {value!r} is outside the valid range {lb}{lo:g}, {hi:g}{rb}")
    return v


@dataclass(frozen=True)
class MotorParams:
    """PMSM + reflected load of one joint, seen from the motor side.

    q-axis model (the paper's equations 1-2):
        L di/dt = u - R i - Ke w
        J dw/dt = Kt i - B w - T_load
    with w the motor speed [rad/s].

    Args:
        R: Phase resistance [ohm].
        L: q-axis inductance [H].
        Kt: Torque constant [N m/A] (= 1.5 p psi_f for a dq model with amplitude scaling).
        Ke: Back-EMF constant [V s/rad].
        J: Total inertia at the motor shaft, rotor + reflected load [kg m^2].
        B: Viscous friction at the motor shaft [N m s/rad].
        i_max: Current limit [A] (inf = none).
        u_max: Voltage limit [V] (inf = none).
        pole_pairs: Number of pole pairs [-].
    """

    R: float
    L: float
    Kt: float
    Ke: float
    J: float
    B: float
    i_max: float = math.inf
    u_max: float = math.inf
    pole_pairs: int = 4

    def __post_init__(self) -> None:
        o = type(self).__name__
        for name, lo, hi in (("R", 0.0, 1e3), ("L", 0.0, 10.0), ("Kt", 0.0, 1e3),
                             ("Ke", 0.0, 1e3), ("J", 0.0, 1e4)):
            object.__setattr__(self, name, check_range(o, name, getattr(self, name), lo, hi, lo_open=True))
        object.__setattr__(self, "B", check_range(o, "B", self.B, 0.0, 1e4))
        object.__setattr__(self, "i_max", check_range(o, "i_max", self.i_max, 0.0, math.inf, lo_open=True))
        object.__setattr__(self, "u_max", check_range(o, "u_max", self.u_max, 0.0, math.inf, lo_open=True))
        if int(self.pole_pairs) != self.pole_pairs or self.pole_pairs < 1:
            raise ParameterError(f"{o}.pole_pairs = {self.pole_pairs!r} must be a whole number >= 1")

    def as_dict(self) -> dict:
        """The motor parameters as a plain dict (SI, JSON-able)."""
        return asdict(self)


@dataclass(frozen=True)
class FOPIGains:
    """One fractional PI^lambda loop: C(s) = kp + ki / s^lam.

    lam = 1 is the integer PI. Units depend on the loop: speed loop kp [A/(rad/s)],
    ki [A/(rad/s) s^-lam]; current loop kp [V/A], ki [V/A s^-lam]. For the paper's
    plants, speed is in rpm, so speed-loop gains are per rpm.

    Args:
        kp: Proportional gain (>= 0).
        ki: Integral gain (>= 0).
        lam: Integration order lambda, in (0, 2).
    """

    kp: float
    ki: float
    lam: float = 1.0

    def __post_init__(self) -> None:
        o = type(self).__name__
        object.__setattr__(self, "kp", check_range(o, "kp", self.kp, 0.0, 1e9))
        object.__setattr__(self, "ki", check_range(o, "ki", self.ki, 0.0, 1e12))
        object.__setattr__(self, "lam", check_range(o, "lam", self.lam, 0.0, 2.0, lo_open=True, hi_open=True))

    @property
    def is_integer_order(self) -> bool:
        """True for an integer-order (PI) controller, lambda = 1."""
        return self.lam == 1.0


def PIGains(kp: float, ki: float) -> FOPIGains:
    """An integer-order PI loop (FOPIGains with lam = 1)."""
    return FOPIGains(kp, ki, 1.0)


@dataclass(frozen=True)
class CascadeGains:
    """Cascaded speed -> current controller gains (current loop first in vectors).

    ``kind`` is ``"pi"`` (4 numbers: kp_i, ki_i, kp_s, ki_s) or ``"fopi"`` (6 numbers:
    kp_i, ki_i, lambda_i, kp_s, ki_s, lambda_s).
    """

    current: FOPIGains
    speed: FOPIGains
    kind: str = "fopi"

    KINDS = ("pi", "fopi")

    def __post_init__(self) -> None:
        if self.kind not in self.KINDS:
            raise ParameterError(f"CascadeGains.kind = {self.kind!r}; valid options: {', '.join(self.KINDS)}")
        if self.kind == "pi" and (self.current.lam != 1.0 or self.speed.lam != 1.0):
            raise ParameterError("CascadeGains.kind = 'pi' needs lambda = 1 in both loops")

    @classmethod
    def from_list(cls, values, kind: str) -> "CascadeGains":
        """Build from the CLI / vector order: current loop first (see class docstring)."""
        vals = [float(v) for v in values]
        want = {"pi": 4, "fopi": 6}.get(kind)
        if want is None:
            raise ParameterError(f"controller {kind!r} unknown; valid options: pi, fopi")
        if len(vals) != want:
            order = "kp_i,ki_i,kp_s,ki_s" if kind == "pi" else "kp_i,ki_i,lambda_i,kp_s,ki_s,lambda_s"
            raise ParameterError(f"{kind} needs {want} gains ({order}), got {len(vals)}")
        if kind == "pi":
            return cls(FOPIGains(vals[0], vals[1], 1.0), FOPIGains(vals[2], vals[3], 1.0), "pi")
        return cls(FOPIGains(*vals[0:3]), FOPIGains(*vals[3:6]), "fopi")

    def to_vector6(self) -> list[float]:
        """[kp_i, ki_i, lam_i, kp_s, ki_s, lam_s] (the batched kernel's layout)."""
        c, s = self.current, self.speed
        return [c.kp, c.ki, c.lam, s.kp, s.ki, s.lam]

    def to_list(self) -> list[float]:
        """The CLI order for this kind (4 numbers for pi, 6 for fopi)."""
        v = self.to_vector6()
        return [v[0], v[1], v[3], v[4]] if self.kind == "pi" else v

    def as_dict(self) -> dict:
        """The gains as a plain dict: kp_i, ki_i, kp_s, ki_s (and lambda_i, lambda_s for FOPI)."""
        c, s = self.current, self.speed
        d = {"kp_i": c.kp, "ki_i": c.ki, "kp_s": s.kp, "ki_s": s.ki}
        if self.kind == "fopi":
            d.update(lambda_i=c.lam, lambda_s=s.lam)
        return d


__all__ = ["MotorParams", "FOPIGains", "PIGains", "CascadeGains", "check_range"]
