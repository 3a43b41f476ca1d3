"""The formats ``servotwin report`` reads, as declarative specs, and their validation.

Each result JSON a command writes (``match/1``: :meth:`tuning.match.MatchResult.as_dict`;
``gap-diagnosis/1``: ../shared/spec/gap-report.md and
:meth:`tuning.diagnose.GapDiagnosis.as_dict`; ``tune/1`` / a single tune result and
``table1/1``: :mod:`tuning.table1`; ``demo/1``: :func:`tuning.demo.demo_json`) is
checked against its spec before a report is built: types, finiteness (the project writes
a value it cannot compute as ``null``, never NaN or Infinity), required fields and
enumerations. :func:`validate` raises :class:`twin.errors.DataError` naming the file,
the field path (``params.J``, ``where.0.regime``) and the problem. Fields a spec does not
name are allowed (newer writers may add some); a field it names must have its type.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from twin.errors import DataError


# ----------------------------------------------------------------------------- spec types
@dataclass(frozen=True)
class Num:
    """A finite number (not a bool); ``null``: None allowed; ``integer``: a whole number."""

    null: bool = False
    integer: bool = False
    lo: float | None = None


@dataclass(frozen=True)
class Str:
    """A string; ``choices``: the allowed values; ``null``: None allowed."""

    null: bool = False
    choices: tuple[str, ...] | None = None


@dataclass(frozen=True)
class Bool:
    """A boolean; ``null``: None allowed."""

    null: bool = False


@dataclass(frozen=True)
class Arr:
    """A list of ``item``; ``null``: None allowed; ``size``: exact length."""

    item: Any
    null: bool = False
    size: int | None = None


@dataclass(frozen=True)
class Obj:
    """An object: ``fields`` name -> spec, ``required`` names that must be there; ``values``:
    the spec of every value (a mapping of free keys such as parameter names)."""

    fields: Mapping[str, Any] = field(default_factory=dict)
    required: tuple[str, ...] = ()
    values: Any = None
    null: bool = False


ANY = object()
"""Any JSON value (not checked beyond being valid JSON)."""


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    return "a list" if isinstance(v, list) else "an object"


def _check(v: Any, spec: Any, path: str, problems: list[str]) -> None:
    if spec is ANY:
        return
    if v is None:
        if not getattr(spec, "null", False):
            problems.append(f"{path or 'the document'}: is null, expected {_want(spec)}")
        return
    if isinstance(spec, Num):
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not ok:
            problems.append(f"{path}: wrong type, expected {_want(spec)}, got {_kind(v)}")
        elif not math.isfinite(v):
            problems.append(f"{path}: {v!r} is not a finite number (the project writes a value it cannot compute "
                            "as null)")
        elif spec.integer and float(v) != int(v):
            problems.append(f"{path}: expected a whole number, got {v!r}")
        elif spec.lo is not None and v < spec.lo:
            problems.append(f"{path}: {v!r} is below the valid minimum {spec.lo:g}")
    elif isinstance(spec, Str):
        if not isinstance(v, str):
            problems.append(f"{path}: wrong type, expected {_want(spec)}, got {_kind(v)}")
        elif spec.choices is not None and v not in spec.choices:
            problems.append(f"{path}: {v!r} is not one of {', '.join(spec.choices)}")
    elif isinstance(spec, Bool):
        if not isinstance(v, bool):
            problems.append(f"{path}: wrong type, expected true or false, got {_kind(v)}")
    elif isinstance(spec, Arr):
        if not isinstance(v, list):
            problems.append(f"{path}: wrong type, expected a list, got {_kind(v)}")
            return
        if spec.size is not None and len(v) != spec.size:
            problems.append(f"{path}: expected a list of {spec.size}, got {len(v)} items")
            return
        for i, item in enumerate(v):
            _check(item, spec.item, f"{path}.{i}" if path else str(i), problems)
    elif isinstance(spec, Obj):
        if not isinstance(v, dict):
            problems.append(f"{path or 'the document'}: wrong type, expected an object, got {_kind(v)}")
            return
        for name in spec.required:
            if name not in v:
                problems.append(f"{_join(path, name)}: missing (a required field)")
        for name, item in v.items():
            sub = spec.fields.get(name, spec.values)
            if sub is not None:
                _check(item, sub, _join(path, str(name)), problems)
    else:  # pragma: no cover - a programming error in a spec
        raise TypeError(f"unknown spec {spec!r}")


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _want(spec: Any) -> str:
    if isinstance(spec, Num):
        return "a whole number" if spec.integer else "a finite number"
    if isinstance(spec, Str):
        return "a string" if spec.choices is None else "one of " + ", ".join(spec.choices)
    if isinstance(spec, Arr):
        return "a list"
    if isinstance(spec, Obj):
        return "an object"
    return "a value"


# ----------------------------------------------------------------------------- the formats
NUM, NUM0 = Num(), Num(null=True)
INT, INT0 = Num(integer=True), Num(integer=True, null=True)
STR, STR0 = Str(), Str(null=True)
NUMS0 = Arr(NUM0)
NOTES = Arr(STR)
CONTROLLERS = ("pi", "fopi")
METRICS = Obj({k: NUM0 for k in ("overshoot_pct", "peak_time_s", "settling_time_s", "rise_time_s")})
GAINS = Obj(values=NUM)

_EFFECTS = ("coulomb_friction", "stribeck_friction", "backlash", "cogging", "gravity", "delay", "saturation",
            "flexibility")
"""The fixed vocabulary of ../shared/spec/gap-report.md (``twin.effects.EFFECT_NAMES``)."""

MATCH = Obj({
    "format": Str(choices=("match/1",)),
    "params": Obj(values=NUM0),
    "ci95": Obj(values=Arr(NUM0, null=True, size=2)),
    "units": Obj(values=STR),
    "nominal": Obj(values=NUM0),
    "train": Obj({"rms": NUM0, "nrmse": NUM0}, null=True),
    "validation": Obj({"rms": NUM0, "nrmse": NUM0}, null=True),
    "channel": STR0, "wall_s": NUM0, "method": STR0, "history": NUMS0, "log": STR0, "notes": NOTES,
}, required=("format", "params"))

_GAP = {"rms": NUM0, "nrmse": NUM0}
DIAGNOSE = Obj({
    "format": Str(choices=("gap-diagnosis/1",)),
    "log": STR0, "validation": STR0, "channel": STR, "unit": STR0,
    "baseline": Obj(_GAP, required=("rms", "nrmse")),
    "where": Arr(Obj({"regime": STR, "time_share": NUM0, "gap_share": NUM0, "rms_before": NUM0, "rms_after": NUM0,
                      "reduction": NUM0}, required=("regime", "time_share", "gap_share"))),
    "candidates": Arr(Obj({"effect": Str(choices=_EFFECTS), "params": Obj(values=NUM0), "rms_after": NUM0,
                           "reduction": NUM0, "significant": Bool(), "p_value": NUM0, "reason": STR0},
                          required=("effect", "reduction", "significant"))),
    "selected": Arr(Str(choices=_EFFECTS)),
    "final": Obj({**_GAP, "reduction": NUM0, "params": Obj(values=Obj(values=NUM0))},
                 required=("rms", "nrmse", "reduction")),
    "by_position": Arr(Obj({"lo": NUM0, "hi": NUM0, "rms": NUM0}), null=True),
    "by_frequency": Obj({"bands": Arr(Obj({"lo_hz": NUM0, "hi_hz": NUM0, "power_share": NUM0})), "peak_hz": NUM0},
                        null=True),
    "by_frequency_after": Obj({"bands": Arr(Obj({"lo_hz": NUM0, "hi_hz": NUM0, "power_share": NUM0})),
                               "peak_hz": NUM0}, null=True),
    "rounds": Arr(Obj({"rms_before": NUM0, "on_top_of": Arr(STR),
                       "tried": Arr(Obj({"effect": STR, "reduction": NUM0, "significant": Bool(null=True)}))})),
    "notes": NOTES,
}, required=("format", "baseline", "where", "candidates", "final"))

_LOOP = Obj({"stable": Bool(), "notes": NOTES, **{k: NUM0 for k in (
    "gain_margin_db", "phase_margin_deg", "gain_crossover_rad_s", "phase_crossover_rad_s", "ms", "bandwidth_rad_s",
    "phase_slope_deg_per_decade", "spectral_radius", "dt", "nyquist_rad_s")}}, required=("stable",))
ANALYSIS = Obj({"format": Str(choices=("analysis/1",)), "plant": STR, "controller": Str(choices=CONTROLLERS),
                "gains": GAINS, "speed_unit": STR0, "dt": NUM0, "timing": ANY, "speed_loop": _LOOP,
                "current_loop": _LOOP},
               required=("format", "speed_loop", "current_loop"), null=True)
"""``servotwin analyze --json`` (twin.frequency), also the ``analysis`` block of tune/1."""
_ARM = Obj({"metrics": Obj({k: NUM0 for k in ("overshoot_pct", "peak_time_s", "settling_time_s", "rise_time_s")},
                           null=True), "note": STR0}, null=True)
TUNE = Obj({
    "format": Str(choices=("tune/1",)),
    "gains": GAINS, "itae": NUM0, "metrics": METRICS, "history": NUMS0, "plant": STR,
    "controller": Str(choices=CONTROLLERS), "optimizer": STR0, "evaluations": INT0, "wall_s": NUM0, "cost": NUM0,
    "message": STR0, "arm_verification": _ARM, "seed": INT0, "step_rpm": NUM0, "duration": NUM0, "dt": NUM0,
    "analysis": ANALYSIS, "margins": ANY, "robust": Obj({"inertia_factors": NUMS0, "objective": STR0,
                                                         "sweep": Obj({"factors": NUMS0}, values=ANY)}, null=True),
}, required=("gains", "itae", "metrics", "history", "plant", "controller"))

_FRONT = Obj({"controller": Str(choices=CONTROLLERS),
               "points": Arr(Obj({"gains": GAINS, "objectives": Obj(values=NUM), "pm_deg": NUM0, "gm_db": NUM0,
                                  "ms": NUM0}, required=("objectives",))),
               "evaluations": INT0, "wall_s": NUM0, "feasible_in_population": ANY, "closest": ANY, "history": NUMS0},
              required=("controller", "points"))
PARETO = Obj({
    "format": Str(choices=("tune/1",)), "mode": Str(choices=("pareto",)), "plant": STR, "seed": INT0,
    "step_rpm": NUM0, "duration": NUM0, "dt": NUM0,
    "pareto": Obj({"objectives": Arr(STR), "constraints": ANY, "optimizer": STR0, "budget": ANY,
                   "inertia_factors": ANY, "fronts": Obj(values=_FRONT), "comparison": ANY},
                  required=("objectives", "fronts")),
}, required=("format", "mode", "plant", "pareto"))
"""``servotwin tune --pareto --json`` (tuning.pareto): the fronts of PI and FOPI."""
PARETO_KEY = "tune/1 pareto"
"""The spec key of a tune/1 document with ``"mode": "pareto"``."""
_PAPER_ROW = Obj({k: NUM for k in ("overshoot_pct", "peak_time_s", "settling_time_s")}, null=True)
TABLE1 = Obj({
    "format": Str(choices=("table1/1",)),
    "rows": Arr(Obj({"plant": STR, "row": STR, "controller": Str(choices=CONTROLLERS), "gains": GAINS, "itae": NUM0,
                     "metrics": METRICS, "evaluations": INT0, "wall_s": NUM0, "history": NUMS0, "paper": _PAPER_ROW},
                    required=("plant", "row", "gains", "metrics"))),
    "paper": Obj({"rows": Obj(values=_PAPER_ROW), "improvement_pct": Obj(values=NUM0)}),
    "improvement_pct": Obj(values=Obj(values=NUM0)),
    "checks": Obj(values=Obj(values=Bool(null=True))),
    "init_fit": Obj({"method": STR0, "cost": NUM0, "gains": GAINS}),
    "scope": Obj({"factor": NUM0}),
    "budget": Obj({"particles": INT0, "iterations": INT0, "seed": INT0}),
}, required=("format", "rows"))

_STEP = Obj({"t": NUMS0, "vel": NUMS0, "vel_twin": NUMS0, "target": NUM0}, null=True)
_MATCHED = Obj({"cycle": INT0, "params": Obj(values=NUM0), "ci95": Obj(values=Arr(NUM0, null=True, size=2)),
                "history": NUMS0}, null=True)
DEMO = Obj({
    "format": Str(choices=("demo/1",)),
    "db_url": STR0, "run_id": INT0, "run_name": STR0, "axis_log": STR0, "wall_s": NUM0,
    "program": Obj({k: NUM0 for k in ("step_rpm", "hold_s", "rest_s", "move_s", "cycle_s")}),
    "payload": Obj({"t_change_s": NUM0, "kg_before": NUM0, "kg_after": NUM0, "cycle": INT0}),
    "table": Obj({"rows": Arr(Obj({
        "name": STR, "available": Bool(), "note": STR0,
        "verdict": Str(null=True, choices=("verified_on_physical", "rejected_on_twin", "rolled_back")),
        "kind": STR0, "cycle": INT0, "overshoot_pct": NUM0, "peak_time_s": NUM0, "peak_time_meaningful": Bool(null=True),
        "settling_time_s": NUM0, "rise_time_s": NUM0, "itae": NUM0, "step": _STEP},
        required=("name", "available")))}, required=("rows",)),
    "matched": Obj({"before_payload": _MATCHED, "after_payload": _MATCHED, "all": Arr(_MATCHED)}),
    "tuning": Arr(Obj({"cycle": INT0, "kind": STR0, "history": NUMS0})),
    "cycles": Arr(Obj({"cycle": INT0, "gap": NUM0, "gap_i_q": NUM0, "itae": NUM0, "metrics": METRICS,
                       "gains": Obj({"kind": STR0}, null=True)})),
    "timeline": Arr(Obj({"t_s": NUM0, "kind": STR, "payload": Obj(null=True)}, required=("kind",))),
    "diagnosis": Obj(DIAGNOSE.fields, required=DIAGNOSE.required, null=True),
}, required=("format", "table"))

SPECS = {"match/1": MATCH, "gap-diagnosis/1": DIAGNOSE, "tune/1": TUNE, None: TUNE, "table1/1": TABLE1,
         "demo/1": DEMO, PARETO_KEY: PARETO}
"""Format -> spec (None: a single tune result without a format field)."""

REQUIRED = {fmt: tuple(k for k in spec.required if k != "format") for fmt, spec in SPECS.items()}
"""Top-level fields each format must have (checked first, for a short message)."""

MAX_LISTED = 3


def validate(data: Any, fmt: str | None, source: str) -> None:
    """Check ``data`` against the spec of ``fmt``; raises DataError naming ``source``, field and problem."""
    problems: list[str] = []
    _check(data, SPECS[fmt], "", problems)
    if problems:
        more = f" (and {len(problems) - MAX_LISTED} more)" if len(problems) > MAX_LISTED else ""
        raise DataError(f"{source}: not a valid {fmt or 'tune'} file: {'; '.join(problems[:MAX_LISTED])}{more}; "
                        "write it again with the servotwin command")


__all__ = ["validate", "SPECS", "REQUIRED", "PARETO_KEY", "Num", "Str", "Bool", "Arr", "Obj", "ANY"]
