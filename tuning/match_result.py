"""The result of behavioral matching (``MatchResult``), its ``match/1`` JSON and its store record.

``match/1`` (written by ``servotwin match --json``, read by ``servotwin report --match``):
``params``, ``ci95`` (null = not identified), ``units``, ``nominal``, ``train`` /
``validation`` gaps, ``channel``, ``method`` (the way the match ran), ``methods`` (per
parameter, the method whose value is reported: ``equation_error``, ``closed_loop`` or
``inverse``), ``cross_check`` (per parameter, both methods' values and intervals where both
ran), ``history``, ``log``, ``window``, ``notes``. No NaN: null with a note.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from twin.plants import Plant

__all__ = ["MatchResult", "save_result", "COEFF_PARAMS", "UNITS"]

COEFF_PARAMS = ("a_e", "b_e", "c_emf", "a_m", "b_m", "g_load")
UNITS = {"J": "kg m^2", "B": "N m s/rad", "R": "ohm", "L": "H", "Kt": "N m/A", "Ke": "V s/rad",
         "a_e": "1/s", "b_e": "A/(V s)", "c_emf": "A/(s speed)", "a_m": "1/s", "b_m": "speed/(A s)",
         "g_load": "speed/(N m s)", "offset": "N m"}


@dataclass(frozen=True)
class MatchResult:
    """Result of :func:`match_log`.

    Attributes:
        params: Matched values by name (SI; see ``UNITS``; prismatic axes: J = mass
            [kg], B = viscous coefficient [N s/m]).
        ci95: 95 % interval (lo, hi) per matched parameter (None if not computable).
        train: ``{"rms", "nrmse"}`` on the training part (channel: ``channel``).
        validation: ``{"rms", "nrmse"}`` on the held-out part (None if none was possible).
        history: Best cost per PSO iteration (the paper's Figure 7; entry 0 = initial swarm).
        wall_s: Wall time [s].
        method: ``closed_loop`` or ``inverse``.
        plant: The matched drive as a ``twin.plants.Plant`` (None if the log lacks what a
            plant needs, e.g. Kt).
        channel: Channel of train / validation (``speed`` [rad/s], ``i_q`` [A], ``effort``).
        nominal: Starting values used (for the matched parameters).
        notes: What the caller should know.
        window: The windows a big log was matched and scored on
            (``tuning.windows.Windows.as_dict``), None when the whole log was used.
        methods: Per parameter, the method whose value is reported: ``equation_error``,
            ``closed_loop`` or ``inverse`` (module docstring, "Which value is reported").
        cross_check: Per parameter the other method's value and interval
            (``{"equation_error": v, "equation_error_ci95": [lo, hi], "closed_loop": v,
            "closed_loop_ci95": [lo, hi]}``) where both ran; empty otherwise.
    """

    params: dict[str, float]
    ci95: dict[str, tuple[float, float] | None]
    train: dict
    validation: dict | None
    history: tuple[float, ...]
    wall_s: float
    method: str
    plant: Plant | None
    channel: str
    nominal: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    window: dict | None = None
    methods: dict[str, str] = field(default_factory=dict)
    cross_check: dict[str, dict] = field(default_factory=dict)

    def as_dict(self, log_path: str | None = None) -> dict:
        """The ``match/1`` JSON document (no NaN: null, with a note)."""
        notes = list(self.notes)

        def num(v, what):
            if v is None:
                return None
            v = float(v)
            if not math.isfinite(v):
                notes.append(f"{what} is not finite ({v}); written as null")
                return None
            return v

        def metrics(d, what):
            return None if d is None else {k: num(d.get(k), f"{what}.{k}") for k in ("rms", "nrmse")}

        params = {k: num(v, k) for k, v in self.params.items()}
        if not any(k in params for k in COEFF_PARAMS):  # physical: J, B, R, L always present
            for k in ("J", "B", "R", "L"):
                if k not in params:
                    params[k] = None
                    notes.append(f"{k} was not identified from this log; written as null")
        return {
            "format": "match/1",
            "params": params,
            "ci95": {k: (None if v is None else [num(v[0], f"ci95.{k}"), num(v[1], f"ci95.{k}")])
                     for k, v in self.ci95.items()},
            "units": {k: UNITS.get(k, "") for k in params},
            "nominal": {k: num(v, f"nominal.{k}") for k, v in self.nominal.items()},
            "train": metrics(self.train, "train"),
            "validation": metrics(self.validation, "validation"),
            "channel": self.channel,
            "wall_s": num(self.wall_s, "wall_s"),
            "method": self.method,
            "methods": {k: self.methods.get(k, self.method) for k in params if params[k] is not None},
            "cross_check": {k: {m: (None if v is None else [num(x, f"cross_check.{k}") for x in v]
                                    if isinstance(v, (tuple, list)) else num(v, f"cross_check.{k}"))
                                for m, v in d.items()} for k, d in self.cross_check.items()},
            "history": [num(v, "history") for v in self.history],
            "log": None if log_path is None else str(log_path),
            "window": self.window,
            "notes": notes,
        }


def save_result(store, run_id: int | None, result: MatchResult, source: str = "") -> int:
    """Store a match result as a ``drive`` parameter set; returns its id.

    Args:
        store: A ``twin.store.Store`` or its URL.
        run_id: The run the log belongs to (None: not tied to a run).
        result: The match result.
        source: Where the log came from (kept in the notes).
    """
    if isinstance(store, str):
        from twin.store import Store

        with Store(store) as s:
            return save_result(s, run_id, result, source)
    doc = result.as_dict(source or None)
    notes = (f"train {doc['train']}, held-out {doc['validation']}, ci95 {doc['ci95']}"
             + (f", log {source}" if source else ""))
    return int(store.save_params(run_id, "drive", doc["params"], produced_by=f"servotwin match ({result.method})",
                                 notes=notes))
