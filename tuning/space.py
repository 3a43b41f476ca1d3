"""Bounded, named parameter vectors: what identification and tuning let an optimizer see.

A :class:`ParamSpace` is an ordered list of :class:`Param` (name, bounds, unit, frozen
flag, log flag, value). The optimizer sees only the *free* parameters, as a vector in
*search coordinates*: the value itself for linear parameters, ``log10(value)`` for
``log=True`` ones. Log scaling is the sensible default for controller gains, whose
plausible ranges span decades (e.g. a current-loop ki from 1 to 1e4 V/(A s)): a uniform
swarm in linear coordinates would put 90 % of its particles in the top decade and almost
never try the small values. Orders such as lambda (0.5 to 1.5) stay linear.

Frozen parameters keep their ``value`` and are filled back in by :meth:`from_vector` and
:meth:`physical_matrix`. YAML (``format: paramspace/1``)::

    format: paramspace/1
    params:
    - {name: kp_s, lo: 0.001, hi: 1.0, unit: A/rpm, log: true, frozen: false, value: null}
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from twin.errors import ParameterError

FORMAT = "paramspace/1"


@dataclass(frozen=True)
class Param:
    """One named, bounded parameter.

    Args:
        name: Identifier (unique within a space).
        lo: Lower bound [unit].
        hi: Upper bound [unit] (> lo).
        unit: Unit label for tables and files (e.g. ``"V/A"``).
        frozen: Keep ``value`` fixed; the optimizer does not see it.
        log: Search in log10 coordinates (needs lo > 0).
        value: Current / nominal value [unit], inside [lo, hi]; needed when frozen.
    """

    name: str
    lo: float
    hi: float
    unit: str = ""
    frozen: bool = False
    log: bool = False
    value: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ParameterError(f"parameter name must be a non-empty string, got {self.name!r}")
        n = self.name
        for field_ in ("lo", "hi"):
            try:
                v = float(getattr(self, field_))
            except (TypeError, ValueError):
                raise ParameterError(f"parameter {n}: {field_} must be a number, got "
                                     f"{getattr(self, field_)!r}") from None
            if not math.isfinite(v):
                raise ParameterError(f"parameter {n}: {field_} = {v} must be finite")
            object.__setattr__(self, field_, v)
        if not self.lo < self.hi:
            raise ParameterError(f"parameter {n}: bounds are inverted or empty (lo = {self.lo:g} >= "
                                 f"hi = {self.hi:g}); give lo < hi")
        if self.log and self.lo <= 0.0:
            raise ParameterError(f"parameter {n}: log scale needs lo > 0, got lo = {self.lo:g}")
        if self.value is not None:
            try:
                v = float(self.value)
            except (TypeError, ValueError):
                raise ParameterError(f"parameter {n}: value must be a number, got {self.value!r}") from None
            if not (math.isfinite(v) and self.lo <= v <= self.hi):
                raise ParameterError(f"parameter {n}: value = {v:g} is outside its bounds "
                                     f"[{self.lo:g}, {self.hi:g}]")
            object.__setattr__(self, "value", v)
        elif self.frozen:
            raise ParameterError(f"parameter {n} is frozen but has no value; give value=")
        object.__setattr__(self, "frozen", bool(self.frozen))
        object.__setattr__(self, "log", bool(self.log))

    def to_search(self, v):
        """Physical value(s) -> search coordinate(s) (log10 if ``log``)."""
        return np.log10(v) if self.log else np.asarray(v, dtype=float)

    def from_search(self, s):
        """Search coordinate(s) -> physical value(s)."""
        return 10.0 ** np.asarray(s, dtype=float) if self.log else np.asarray(s, dtype=float)


class ParamSpace:
    """An ordered set of :class:`Param`; the free ones form the optimizer's vector.

    Args:
        params: The parameters, in order (names unique).
    """

    def __init__(self, params: Iterable[Param]):
        ps = tuple(params)
        if not ps:
            raise ParameterError("a ParamSpace needs at least one parameter")
        for p in ps:
            if not isinstance(p, Param):
                raise ParameterError(f"ParamSpace entries must be Param, got {type(p).__name__}")
        names = [p.name for p in ps]
        dup = sorted({x for x in names if names.count(x) > 1})
        if dup:
            raise ParameterError(f"duplicate parameter names: {', '.join(dup)}")
        self._params = ps
        self._index = {p.name: i for i, p in enumerate(ps)}

    # --- inspection
    @property
    def params(self) -> tuple[Param, ...]:
        """All parameters, frozen ones included, in order."""
        return self._params

    @property
    def names(self) -> list[str]:
        """All parameter names, in order."""
        return [p.name for p in self._params]

    @property
    def free(self) -> list[Param]:
        """The parameters the optimizer sees."""
        return [p for p in self._params if not p.frozen]

    @property
    def free_names(self) -> list[str]:
        """Names of the searched (not frozen) parameters, in order."""
        return [p.name for p in self.free]

    @property
    def dim(self) -> int:
        """Number of free parameters."""
        return len(self.free)

    @property
    def lo(self) -> np.ndarray:
        """Lower bounds of the free parameters in search coordinates [dim]."""
        return np.array([float(p.to_search(p.lo)) for p in self.free])

    @property
    def hi(self) -> np.ndarray:
        """Upper bounds of the free parameters in search coordinates [dim]."""
        return np.array([float(p.to_search(p.hi)) for p in self.free])

    def __len__(self) -> int:
        return len(self._params)

    def __iter__(self):
        return iter(self._params)

    def __getitem__(self, name: str) -> Param:
        try:
            return self._params[self._index[name]]
        except KeyError:
            raise ParameterError(f"no parameter {name!r}; valid names: {', '.join(self.names)}") from None

    def __repr__(self) -> str:
        return f"ParamSpace({list(self._params)!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, ParamSpace) and self._params == other._params

    # --- derived spaces
    def replace(self, name: str, **changes) -> "ParamSpace":
        """A copy with one parameter's fields changed (e.g. ``frozen=True, value=1.0``)."""
        p = self[name]
        return ParamSpace(replace(p, **changes) if q is p else q for q in self._params)

    def with_values(self, values: Mapping[str, float]) -> "ParamSpace":
        """A copy with the given values set (validated against the bounds)."""
        unknown = set(values) - set(self.names)
        if unknown:
            raise ParameterError(f"unknown parameters {sorted(unknown)}; valid names: {', '.join(self.names)}")
        return ParamSpace(replace(p, value=values[p.name]) if p.name in values else p for p in self._params)

    # --- vectors
    def to_vector(self, values: Mapping[str, float] | None = None) -> np.ndarray:
        """Free parameters -> search vector [dim] (from ``values`` or each Param's value).

        Raises:
            ParameterError: a value is missing, not finite or outside its bounds.
        """
        out = []
        for p in self.free:
            v = (values or {}).get(p.name, p.value)
            if v is None:
                raise ParameterError(f"parameter {p.name} has no value; give it in values=")
            v = float(v)
            if not (math.isfinite(v) and p.lo <= v <= p.hi):
                raise ParameterError(f"parameter {p.name}: value = {v:g} is outside its bounds "
                                     f"[{p.lo:g}, {p.hi:g}]")
            out.append(float(p.to_search(v)))
        return np.array(out)

    def from_vector(self, x) -> dict[str, float]:
        """Search vector [dim] -> ``{name: physical value}`` for every parameter (frozen filled)."""
        row = self.physical_matrix(np.asarray(x, dtype=float).reshape(1, -1))[0]
        return dict(zip(self.names, (float(v) for v in row)))

    def physical_matrix(self, x: np.ndarray) -> np.ndarray:
        """Search vectors [n, dim] -> physical values of all parameters [n, len(self)].

        Raises:
            ParameterError: wrong shape or NaN entries (names the parameter).
        """
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ParameterError(f"expected search vectors of shape [n, {self.dim}] "
                                 f"({', '.join(self.free_names)}), got {x.shape}")
        out = np.empty((x.shape[0], len(self._params)))
        j = 0
        for i, p in enumerate(self._params):
            if p.frozen:
                out[:, i] = p.value
                continue
            col = x[:, j]
            if np.isnan(col).any():
                raise ParameterError(f"parameter {p.name}: NaN in the search vector")
            out[:, i] = p.from_search(col)
            j += 1
        return out

    # --- YAML
    def as_dict(self) -> dict:
        """The space as a plain ``paramspace/1`` dict (JSON / YAML-able)."""
        return {"format": FORMAT, "params": [asdict(p) for p in self._params]}

    @classmethod
    def from_dict(cls, d: Mapping) -> "ParamSpace":
        """The space of a ``paramspace/1`` mapping (ParameterError naming what is wrong)."""
        if not isinstance(d, Mapping) or d.get("format") != FORMAT or not isinstance(d.get("params"), list):
            raise ParameterError(f"not a parameter space: expected a mapping with format: {FORMAT} "
                                 "and a params: list")
        allowed = {"name", "lo", "hi", "unit", "frozen", "log", "value"}
        ps = []
        for k, item in enumerate(d["params"]):
            if not isinstance(item, Mapping) or "name" not in item:
                raise ParameterError(f"params[{k}] must be a mapping with at least name, lo, hi")
            extra = set(item) - allowed
            if extra:
                raise ParameterError(f"params[{k}] ({item['name']}): unknown fields {sorted(extra)}; "
                                     f"valid fields: {', '.join(sorted(allowed))}")
            missing = {"lo", "hi"} - set(item)
            if missing:
                raise ParameterError(f"params[{k}] ({item['name']}): missing {sorted(missing)}")
            ps.append(Param(**item))
        return cls(ps)

    def dump_yaml(self, path: str | os.PathLike | None = None) -> str:
        """YAML text; written atomically to ``path`` (temp file + rename) when given."""
        import yaml

        text = yaml.safe_dump(self.as_dict(), sort_keys=False, default_flow_style=None)
        if path is not None:
            path = Path(path)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
            try:
                with os.fdopen(fd, "w") as fh:
                    fh.write(text)
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        return text

    @classmethod
    def load_yaml(cls, source: str | os.PathLike) -> "ParamSpace":
        """From a YAML file path or YAML text.

        Raises:
            ParameterError: unreadable YAML, wrong format or invalid parameters.
        """
        import yaml

        text = source
        if isinstance(source, os.PathLike) or (isinstance(source, str) and "\n" not in source
                                                and Path(source).suffix in (".yaml", ".yml")):
            p = Path(source)
            if not p.is_file():
                raise ParameterError(f"parameter-space file {p} not found")
            text = p.read_text()
        try:
            d = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ParameterError(f"parameter space is not valid YAML: {exc}") from None
        return cls.from_dict(d)


__all__ = ["Param", "ParamSpace", "FORMAT"]
