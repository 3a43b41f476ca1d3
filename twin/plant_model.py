"""The q-axis joint-drive plant in the kernel's coefficient form (:class:`Plant`).

Every plant is the paper's equations (1)-(2) (the q-axis reduction of a PMSM with its
reflected load) written with eight coefficients::

    di/dt = -a_e i + b_e u - c_emf w                 (electrical path, Fcn1)
    dw/dt = -a_m w + b_m i - g_load T_load           (mechanical path, Fcn2)

``coeffs() -> [a_e, b_e, c_emf, a_m, b_m, g_load, i_max, u_max]`` is the float64[8]
layout of :mod:`twin.kernel`. For a physical motor (``Plant.from_motor``) a_e = R/L,
b_e = 1/L, c_emf = Ke/L, a_m = B/J, b_m = Kt/J, g_load = 1/J, speed in rad/s. For the
paper's identified transfer functions Fcn1 = b_e/(s + a_e) [A/V] and
Fcn2 = b_m/(s + a_m) [rpm/A], c_emf = 0, no limits, and speed is in rpm (so speed-loop
gains are in A/rpm). The named plants are :mod:`twin.plants` (``get_plant``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.errors import ParameterError
from twin.params import MotorParams, check_range
from twin.units import RPM_PER_RAD_S

SPEED_UNITS = ("rad/s", "rpm")


@dataclass(frozen=True)
class Plant:
    """A q-axis drive plant in the kernel's coefficient form (see module docstring).

    Model::

        di/dt = -a_e i + b_e u - c_emf w
        dw/dt = -a_m w + b_m i - g_load T_load

    Args:
        name: Plant name (for tables and logs).
        a_e: Electrical pole [1/s] (R/L).
        b_e: Input gain [A/(V s)] (1/L).
        c_emf: Back-EMF gain [A/(s * speed unit)] (Ke/L; 0 for the paper plants).
        a_m: Mechanical pole [1/s] (B/J).
        b_m: Torque gain [speed unit/(A s)] (Kt/J).
        g_load: Load gain [speed unit/(N m s)] (1/J). The paper plants have no J, so
            their load is given in equivalent amperes (T_load/Kt) and g_load = b_m.
        i_max: Current (speed-loop output) limit [A] (inf = none).
        u_max: Voltage (current-loop output) limit [V] (inf = none).
        speed_unit: ``"rad/s"`` or ``"rpm"``: the unit of w inside this plant.
        motor: The MotorParams it was built from, if any.
    """

    name: str
    a_e: float
    b_e: float
    c_emf: float
    a_m: float
    b_m: float
    g_load: float
    i_max: float = math.inf
    u_max: float = math.inf
    speed_unit: str = "rad/s"
    motor: MotorParams | None = None

    def __post_init__(self) -> None:
        o = f"Plant({self.name!r})"
        for f in ("a_e", "b_e", "b_m"):
            object.__setattr__(self, f, check_range(o, f, getattr(self, f), 0.0, 1e9, lo_open=True))
        for f in ("c_emf", "a_m", "g_load"):
            object.__setattr__(self, f, check_range(o, f, getattr(self, f), 0.0, 1e9))
        for f in ("i_max", "u_max"):
            object.__setattr__(self, f, check_range(o, f, getattr(self, f), 0.0, math.inf, lo_open=True))
        if self.speed_unit not in SPEED_UNITS:
            raise ParameterError(f"{o}.speed_unit = {self.speed_unit!r}; valid options: {', '.join(SPEED_UNITS)}")

    @classmethod
    def from_motor(cls, motor: MotorParams, name: str = "motor") -> "Plant":
        """The plant of a physical motor (SI, speed in rad/s).

        Args:
            motor: Motor + reflected load parameters (SI).
            name: Plant name.
        """
        m = motor
        return cls(name=name, a_e=m.R / m.L, b_e=1.0 / m.L, c_emf=m.Ke / m.L, a_m=m.B / m.J,
                   b_m=m.Kt / m.J, g_load=1.0 / m.J, i_max=m.i_max, u_max=m.u_max,
                   speed_unit="rad/s", motor=m)

    def coeffs(self) -> np.ndarray:
        """float64[8] ``[a_e, b_e, c_emf, a_m, b_m, g_load, i_max, u_max]`` for the kernel."""
        return np.array([self.a_e, self.b_e, self.c_emf, self.a_m, self.b_m, self.g_load,
                         self.i_max, self.u_max], dtype=np.float64)

    @property
    def speed_scale(self) -> float:
        """Internal speed units per rad/s (1 for SI plants, 60/(2 pi) for rpm plants)."""
        return RPM_PER_RAD_S if self.speed_unit == "rpm" else 1.0

    def speed_from_rad_s(self, x):
        """Convert a speed [rad/s] to this plant's internal unit."""
        return x * self.speed_scale

    def speed_to_rad_s(self, x):
        """Convert a speed in this plant's internal unit to [rad/s]."""
        return x / self.speed_scale


__all__ = ["Plant", "SPEED_UNITS"]
