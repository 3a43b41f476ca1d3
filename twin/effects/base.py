"""The parameter base every effect and sensor dataclass builds on.

:class:`EffectParam` describes one physical parameter (unit, valid range, default fitting
bounds, frozen flag); :class:`Effect` is the mixin that validates a dataclass against its
``PARAMS`` and converts it to and from parameter vectors. Every concrete class also
follows the ``random(rng, scale=1.0)`` protocol: a physically plausible instance for an
ER20C-like axis-4 drive, ``scale`` multiplying the magnitudes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Sequence

import numpy as np

from twin.errors import ParameterError
from twin.params import check_range


@dataclass(frozen=True)
class EffectParam:
    """Description of one effect parameter.

    (``tuning.space.Param`` is a different thing: a bounded entry of a search space.)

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
    PARAMS: ClassVar[tuple[EffectParam, ...]] = ()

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
    def random(cls, rng: np.random.Generator, scale: float = 1.0) -> "Effect":
        """A physically plausible instance (ER20C-like axis 4); ``scale`` multiplies magnitudes [-]."""
        raise NotImplementedError(f"{cls.__name__}.random")

    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        """Parameter names in vector order."""
        return tuple(p.name for p in cls.PARAMS)

    @classmethod
    def units(cls) -> dict[str, str]:
        """Parameter name -> unit string (SI)."""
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
        """Parameter values [k] in ``param_names()`` order (float64, SI)."""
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
        """Parameter name -> value (SI)."""
        return {p.name: getattr(self, p.name) for p in self.PARAMS}
