"""Pareto fronts of PI-PI and FOPI-FOPI tuning (pymoo NSGA-II on the batched kernel).

Problem. The search coordinates of :func:`tuning.tune.search_space` (log10 gains, linear
lambdas; PI freezes both lambdas at 1), the same scope for both families. Objectives
(minimized, chosen by name from :data:`OBJECTIVES`, default overshoot, settling, itae):
overshoot [%], peak time [s], settling time (2 % band) [s] and ITAE [speed unit s^2] of
the 400 rpm step, from ONE kernel pass per population (``twin.kernel.step_cost_batch``,
the tuning cost's pass). With an inertia set (:mod:`tuning.robust`) every objective is
the worst case over the scaled plants.

Constraints (g <= 0 feasible, each scaled by its limit so violations are comparable):
speed-loop phase margin >= ``pm_min_deg`` (default 45 deg), gain margin >= ``gm_min_db``
(8 dB), peak sensitivity Ms <= ``ms_max`` (1.7), all with the definitions of
:func:`tuning.margins.loop_margins` (worst case over the inertia set); the step settles
(tail error <= the 2 % band, the tuning cost's tail rule). A diverged candidate, or one
that meets all of these but whose closed loop is unstable (eigenvalues of the closed-loop
matrix), violates every constraint by :data:`UNSTABLE_VIOLATION`; a diverged or unsettled
candidate's objectives are :data:`WORST`. To save time the eigenvalue test runs on the
final population, not in every generation: a loop that settles inside the band, meets
the margins and is still unstable (only a mode slower than the horizon could) may steer
the search, but never reaches the reported front.

Optimizer. pymoo's NSGA-II (Deb et al. 2002; SBX crossover, polynomial mutation,
crowding-distance survival), population ``pop_size``, ``generations`` generations
(evaluations = pop_size * generations, the initial population included), vectorized:
the whole population in one call. Same seed, same front.

Comparison (:func:`compare_fronts`). Hypervolume (pymoo ``HV``) of each feasible front in
normalized objectives f' = (f - ideal) / (nadir - ideal) with ideal and nadir the
per-objective min and max over the UNION of both fronts, and the common reference point
f' = REF_POINT (1.1 in each objective: the nadir plus 10 %); so HV is a fraction of
the box [0, 1.1]^k, comparable between the two families. Coverage C(A, B) (Zitzler
1999): the fraction of B's front weakly dominated by some point of A. "Where": the
non-dominated front of the union, each point labelled with its family, and per family
the range of each objective it covers on that union front.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from twin.errors import ParameterError

#: Objective name -> (StepCost attribute or "itae", unit, label).
OBJECTIVES = {
    "overshoot": ("overshoot_pct", "%", "overshoot [%]"),
    "peak": ("peak_time", "s", "peak time [s]"),
    "settling": ("settle_time", "s", "settling time [s]"),
    "itae": ("itae", "speed unit s^2", "ITAE"),
}
DEFAULT_OBJECTIVES = ("overshoot", "settling", "itae")
WORST = 1e6
"""Objective value given to an unstable / diverged / never-settling candidate."""
UNSTABLE_VIOLATION = 10.0
"""Scaled violation of every constraint for an unstable candidate."""
REF_POINT = 1.1
"""Hypervolume reference point in normalized objectives (nadir of both fronts + 10 %)."""


def parse_objectives(text: str | None) -> tuple[str, ...]:
    """``"overshoot,settling,itae"`` -> names (validated; at least 2, no duplicates)."""
    if text is None:
        return DEFAULT_OBJECTIVES
    names = tuple(t.strip() for t in str(text).split(",") if t.strip())
    bad = [n for n in names if n not in OBJECTIVES]
    if bad:
        raise ParameterError(f"--objectives: unknown objective {bad[0]!r}; valid options: {', '.join(OBJECTIVES)}")
    if len(names) < 2 or len(set(names)) != len(names):
        raise ParameterError(f"--objectives {text!r}: give at least 2 different objectives, e.g. overshoot,settling")
    return names


@dataclass(frozen=True)
class Constraints:
    """Speed-loop limits of the Pareto search (None: that constraint is off).

    Args:
        pm_min_deg: Minimum phase margin [deg].
        gm_min_db: Minimum gain margin [dB].
        ms_max: Maximum peak sensitivity [-] (> 1).
    """

    pm_min_deg: float | None = 45.0
    gm_min_db: float | None = 8.0
    ms_max: float | None = 1.7

    def __post_init__(self) -> None:
        for name, lo, hi in (("pm_min_deg", 0.0, 90.0), ("gm_min_db", 0.0, 60.0), ("ms_max", 1.0, 10.0)):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo < v <= hi):
                raise ParameterError(f"constraint {name} = {v!r} must be in ({lo:g}, {hi:g}]")

    NAMES = ("phase margin", "gain margin", "Ms", "settling")

    def as_dict(self) -> dict:
        """The limits as a plain dict (settle_band: the tuning cost's band, a fraction of the step)."""
        from tuning.tune import BAND

        return {"pm_min_deg": self.pm_min_deg, "gm_min_db": self.gm_min_db, "ms_max": self.ms_max,
                "settle_band": BAND}


class StepObjectives:
    """Objectives [n, k] and scaled constraint values [n, 4] of kernel gain rows (module docstring).

    Args:
        problem: A ``tuning.tune.TuningProblem`` (plant, space, step, horizon, inertia set).
        kind: ``"pi"`` or ``"fopi"``.
        objectives: Names from :data:`OBJECTIVES`.
        constraints: The limits.
    """

    def __init__(self, problem, kind: str, objectives=DEFAULT_OBJECTIVES, constraints: Constraints = Constraints()):
        self.problem = problem
        self.kind = kind
        self.objectives = tuple(objectives)
        self.constraints = constraints
        self.evaluations = 0

    check_stability = True
    """Run the eigenvalue test in every call (:func:`pareto_front` turns it off during the
    search and applies it to the final front)."""

    def mark_unstable(self, g, G, pm, gm, ms) -> np.ndarray:
        """Eigenvalue test of the rows that meet every constraint; unstable ones become infeasible
        (G = UNSTABLE_VIOLATION, margins NaN), in place. Returns their indices."""
        from tuning.margins import closed_loop_stable

        m = self.problem.n_plants
        c = self.problem.coeffs.reshape(m, -1)
        cand = np.nonzero(np.all(G <= 0.0, axis=1))[0]
        if cand.size == 0:
            return cand
        ok = closed_loop_stable(np.tile(c, (cand.size, 1)), np.repeat(g[cand], m, axis=0),
                                self.problem.dt).reshape(cand.size, m).all(axis=1)
        bad = cand[~ok]
        G[bad] = UNSTABLE_VIOLATION
        pm[bad] = gm[bad] = ms[bad] = math.nan
        return bad

    def __call__(self, g: np.ndarray):
        """(F [n, k], G [n, 4], margins [n, 3] = worst pm, gm, ms) of gain rows g [n, 6].

        Margins are NaN where a row diverged or (with ``check_stability``, among the rows
        that meet every other constraint) where the closed loop is unstable; an infeasible
        row's margins come from its frequency response alone (they only rank infeasible rows).
        """
        from tuning.margins import response_margins
        from tuning.tune import BAND

        g = np.atleast_2d(g)
        n, m = g.shape[0], self.problem.n_plants
        self.evaluations += n
        sc = self.problem.step_cost(g)
        bad = (sc.diverged | ~np.isfinite(sc.settle_time) | ~np.isfinite(sc.itae)).reshape(n, m).any(axis=1)
        F = np.empty((n, len(self.objectives)))
        for j, name in enumerate(self.objectives):
            attr = OBJECTIVES[name][0]
            v = np.asarray(getattr(sc, attr), dtype=float).reshape(n, m)
            F[:, j] = v.max(axis=1)
        F[bad | ~np.all(np.isfinite(F), axis=1)] = WORST
        c = self.problem.coeffs.reshape(m, -1)
        k = self.constraints
        G = np.full((n, 4), UNSTABLE_VIOLATION)
        pm, gm, ms = (np.full(n, math.nan) for _ in range(3))
        live = ~(sc.diverged.reshape(n, m).any(axis=1))     # a diverged row is infeasible anyway
        if live.any():
            mg = response_margins(c, g[live], self.problem.dt)
            pm[live], gm[live], ms[live] = mg.pm_deg.min(axis=1), mg.gm_db.min(axis=1), mg.ms.max(axis=1)
        with np.errstate(invalid="ignore"):
            G[:, :3] = 0.0
            if k.pm_min_deg is not None:
                G[:, 0] = (k.pm_min_deg - np.minimum(pm, 180.0)) / k.pm_min_deg
            if k.gm_min_db is not None:
                G[:, 1] = (k.gm_min_db - np.minimum(gm, 100.0)) / k.gm_min_db
            if k.ms_max is not None:
                G[:, 2] = (ms - k.ms_max) / k.ms_max
            tail = np.asarray(sc.tail_err, dtype=float).reshape(n, m).max(axis=1)
            G[:, 3] = np.minimum((tail - BAND) / BAND, UNSTABLE_VIOLATION)
        G[~np.isfinite(G)] = UNSTABLE_VIOLATION
        if self.check_stability:
            self.mark_unstable(g, G, pm, gm, ms)
        return F, G, np.column_stack([pm, gm, ms])


@dataclass(frozen=True)
class ParetoFront:
    """The feasible non-dominated set of one family.

    Attributes:
        kind: ``"pi"`` or ``"fopi"``.
        objectives: Objective names.
        gains: Kernel gain rows [k, 6].
        F: Objective values [k, n_obj] (worst case over the inertia set).
        margins: Worst-case [pm_deg, gm_db, ms] [k, 3].
        evaluations: Candidates evaluated (each over the whole inertia set).
        wall_s: Wall time [s].
        feasible: Feasible candidates in the final population.
        closest: If no candidate is feasible: ``{"gains", "violation", "binding"}`` of the
            least-violating one (else None).
        history: With ``score``: the lowest score of a feasible member per generation
            (entry 0: the initial population; inf while none is feasible), else empty.
    """

    kind: str
    objectives: tuple
    gains: np.ndarray
    F: np.ndarray
    margins: np.ndarray
    evaluations: int
    wall_s: float
    feasible: int
    closest: dict | None = None
    history: tuple = ()

    def as_dict(self) -> dict:
        """JSON-able: one entry per front point (gains, objectives, margins)."""
        from tuning.tune import GAIN_NAMES

        pts = []
        for g, f, m in zip(self.gains, self.F, self.margins):
            pts.append({"gains": dict(zip(GAIN_NAMES, map(float, g))),
                        "objectives": dict(zip(self.objectives, map(float, f))),
                        "pm_deg": _num(m[0]), "gm_db": _num(m[1]), "ms": _num(m[2])})
        return {"controller": self.kind, "points": pts, "evaluations": self.evaluations,
                "wall_s": self.wall_s, "feasible_in_population": self.feasible, "closest": self.closest,
                "history": [float(h) for h in self.history]}


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def non_dominated(F: np.ndarray) -> np.ndarray:
    """Indices of the rows of F [n, k] that no other row dominates (pymoo's sorting)."""
    from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

    if len(F) == 0:
        return np.zeros(0, dtype=int)
    return np.asarray(NonDominatedSorting().do(np.asarray(F, dtype=float), only_non_dominated_front=True),
                      dtype=int)


def _pymoo_problem(obj: StepObjectives, lo, hi):
    from pymoo.core.problem import Problem

    space = obj.problem.space

    class _Tuning(Problem):
        def __init__(self):
            super().__init__(n_var=len(lo), n_obj=len(obj.objectives), n_ieq_constr=4, xl=lo, xu=hi)

        def _evaluate(self, x, out, *args, **kwargs):
            F, G, _ = obj(space.physical_matrix(np.atleast_2d(x)))
            out["F"] = F
            out["G"] = G

    return _Tuning()


def pareto_front(plant, kind: str, *, objectives=DEFAULT_OBJECTIVES, constraints: Constraints = Constraints(),
                 scope=None, pop_size: int = 100, generations: int = 100, seed: int = 0,
                 step_rpm: float = 400.0, duration: float = 0.5, dt: float = 1e-4, inertia=None,
                 callback=None, score=None) -> ParetoFront:
    """NSGA-II front of one family on ``plant`` (module docstring).

    Args:
        plant: A Plant or plant name.
        kind: ``"pi"`` or ``"fopi"``.
        objectives: Names from :data:`OBJECTIVES`.
        constraints: Speed-loop limits.
        scope: 6-gain scope (default ``tuning.tune.default_scope``).
        pop_size: Population [-].
        generations: Generations, the initial population counted (evaluations = pop_size * generations).
        seed: Random seed.
        step_rpm, duration, dt: Step [rpm], horizon [s], loop period [s].
        inertia: Optional factors on J [-] (worst case).
        callback: ``callback(generation, feasible)`` after each generation (0 = the initial
            population; feasible = feasible members of the population).
        score: Optional ``score(F[n, k]) -> [n]``: its lowest value over the feasible
            members is recorded per generation (``ParetoFront.history``, a convergence curve).

    Raises:
        ParameterError: bad names / counts, or no candidate meets the constraints (the
            message gives the closest point and the binding constraint).
    """
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.config import Config
    from pymoo.core.callback import Callback
    from pymoo.optimize import minimize

    from tuning.tune import TuningProblem, default_scope, search_space
    from twin.plants import get_plant

    Config.warnings["not_compiled"] = False
    t0 = time.perf_counter()
    p = get_plant(plant) if isinstance(plant, str) else plant
    objectives = parse_objectives(",".join(objectives))
    for name, v in (("pop_size", pop_size), ("generations", generations)):
        if isinstance(v, bool) or int(v) != v or v < (4 if name == "pop_size" else 1):
            raise ParameterError(f"{name} = {v!r} must be a whole number >= {4 if name == 'pop_size' else 1}")
    space = search_space(scope if scope is not None else default_scope(p), kind)
    prob = TuningProblem(p, space, step_rpm, duration, dt,
                         inertia=None if inertia is None else tuple(inertia))
    obj = StepObjectives(prob, kind, objectives, constraints)
    obj.check_stability = False   # during the search: the eigenvalue test runs on the result below

    history = []

    class _CB(Callback):
        def notify(self, algorithm):
            cv = algorithm.pop.get("CV").ravel()
            if score is not None:
                Fp = algorithm.pop.get("F")[cv <= 0.0]
                history.append(float(np.min(score(Fp))) if len(Fp) else math.inf)
            if callback is not None:
                callback(algorithm.n_gen - 1, float(np.sum(cv <= 0.0)))

    res = minimize(_pymoo_problem(obj, space.lo, space.hi), NSGA2(pop_size=int(pop_size)),
                   ("n_gen", int(generations)), seed=int(seed), verbose=False, callback=_CB())
    pop = res.pop
    X, F, G = pop.get("X"), pop.get("F"), np.array(pop.get("G"), dtype=float)
    nan = np.full(len(X), math.nan)
    obj.mark_unstable(space.physical_matrix(X), G, nan.copy(), nan.copy(), nan.copy())
    cv = np.maximum(G, 0.0).sum(axis=1)
    feas = cv <= 0.0
    closest = None
    if not feas.any():
        k = int(np.argmin(cv))
        names = Constraints.NAMES
        j = int(np.argmax(G[k]))
        _, _, mg = obj(space.physical_matrix(X[k:k + 1]))
        from tuning.tune import GAIN_NAMES

        gk = space.physical_matrix(X[k:k + 1])[0]
        closest = {"gains": dict(zip(GAIN_NAMES, map(float, gk))), "violation": float(cv[k]),
                   "binding": names[j], "pm_deg": _num(mg[0, 0]), "gm_db": _num(mg[0, 1]), "ms": _num(mg[0, 2])}
        raise ParameterError(
            f"no {kind} gain set meets the constraints ({_limits_text(constraints)}); closest: PM "
            f"{_fmt(mg[0, 0])} deg, GM {_fmt(mg[0, 1])} dB, Ms {_fmt(mg[0, 2])}; binding: {names[j]}; "
            "relax that constraint (--pm-min / --gm-min / --ms-max) or widen the scope")
    Xf, Ff = X[feas], F[feas]
    nd = non_dominated(Ff)
    Xf, Ff = Xf[nd], Ff[nd]
    _, uniq = np.unique(np.round(Ff, 12), axis=0, return_index=True)
    Xf, Ff = Xf[np.sort(uniq)], Ff[np.sort(uniq)]
    gains = space.physical_matrix(Xf)
    obj.check_stability = True
    _, _, margins = obj(gains)
    obj.evaluations -= len(gains)  # the re-evaluation for the margins is bookkeeping, not search
    order = np.argsort(Ff[:, 0])
    return ParetoFront(kind, objectives, gains[order], Ff[order], margins[order], obj.evaluations,
                       time.perf_counter() - t0, int(feas.sum()), closest, tuple(history))


def _fmt(v) -> str:
    return f"{v:.3g}" if math.isfinite(v) else "n/a (unstable)"


def _limits_text(c: Constraints) -> str:
    parts = []
    if c.pm_min_deg is not None:
        parts.append(f"PM >= {c.pm_min_deg:g} deg")
    if c.gm_min_db is not None:
        parts.append(f"GM >= {c.gm_min_db:g} dB")
    if c.ms_max is not None:
        parts.append(f"Ms <= {c.ms_max:g}")
    return ", ".join(parts + ["settled"])


def hypervolume(F: np.ndarray, ideal, nadir, ref: float = REF_POINT) -> float:
    """pymoo HV of F [n, k] in normalized objectives (f - ideal) / (nadir - ideal), reference point ``ref``."""
    from pymoo.indicators.hv import HV

    ideal = np.asarray(ideal, dtype=float)
    span = np.asarray(nadir, dtype=float) - ideal
    span = np.where(span > 0, span, 1.0)
    Fn = (np.asarray(F, dtype=float) - ideal) / span
    Fn = Fn[np.all(Fn < ref, axis=1)]
    if len(Fn) == 0:
        return 0.0
    return float(HV(ref_point=np.full(Fn.shape[1], float(ref)))(Fn))


def coverage(A: np.ndarray, B: np.ndarray) -> float:
    """Zitzler's C(A, B): fraction of rows of B weakly dominated by some row of A (minimization)."""
    if len(B) == 0:
        return 0.0
    dom = np.all(A[:, None, :] <= B[None, :, :], axis=2).any(axis=0)
    return float(dom.mean())


def compare_fronts(pi: ParetoFront, fopi: ParetoFront) -> dict:
    """Hypervolumes (common reference), coverage both ways and where each family dominates."""
    U = np.vstack([pi.F, fopi.F])
    fam = np.array(["pi"] * len(pi.F) + ["fopi"] * len(fopi.F))
    ideal, nadir = U.min(axis=0), U.max(axis=0)
    nd = non_dominated(U)
    where = {}
    for name in ("pi", "fopi"):
        pts = U[nd][fam[nd] == name]
        where[name] = {"points_on_union_front": int(len(pts)),
                       "share": float(len(pts) / max(len(nd), 1)),
                       "ranges": {o: ([float(pts[:, j].min()), float(pts[:, j].max())] if len(pts) else None)
                                  for j, o in enumerate(pi.objectives)}}
    return {"objectives": list(pi.objectives), "ideal": ideal.tolist(), "nadir": nadir.tolist(),
            "reference_point_normalized": REF_POINT,
            "reference_point": (ideal + REF_POINT * (nadir - ideal)).tolist(),
            "hypervolume": {"pi": hypervolume(pi.F, ideal, nadir), "fopi": hypervolume(fopi.F, ideal, nadir)},
            "coverage": {"fopi_over_pi": coverage(fopi.F, pi.F), "pi_over_fopi": coverage(pi.F, fopi.F)},
            "union_front": where}


def pareto_text(pi: ParetoFront, fopi: ParetoFront, cmp: dict) -> str:
    """Summary (<= 80 columns): front sizes, hypervolumes, coverage, where each family wins."""
    lines = [f"Pareto fronts ({', '.join(cmp['objectives'])}; NSGA-II, {pi.evaluations} + {fopi.evaluations} "
             "evaluations)"[:80]]
    hv = cmp["hypervolume"]
    for fr in (pi, fopi):
        lines.append(f"  {fr.kind:<5} {len(fr.F):4d} points, HV {hv[fr.kind]:.4f}, {fr.wall_s:.2f} s"[:80])
    c = cmp["coverage"]
    lines.append(f"  coverage: FOPI covers {100 * c['fopi_over_pi']:.0f} % of the PI front, PI covers "
                 f"{100 * c['pi_over_fopi']:.0f} % of the FOPI front")
    lines.append("  HV reference point (normalized 1.1 = the joint nadir + 10 %):")
    lines.append("    " + ", ".join(f"{o} {v:.4g}" for o, v in zip(cmp["objectives"], cmp["reference_point"])))
    for name in ("pi", "fopi"):
        w = cmp["union_front"][name]
        lines.append(f"  {name} on the joint front: {w['points_on_union_front']} points ({100 * w['share']:.0f} %)")
        rng = "; ".join(f"{o} {r[0]:.3g}..{r[1]:.3g}" for o, r in w["ranges"].items() if r is not None)
        if rng:
            lines.append(f"    {rng}")
    return "\n".join(line[:80] for line in lines)


def plot_fronts(path, pi: ParetoFront, fopi: ParetoFront, marks: dict | None = None) -> None:
    """Pairwise projections of both fronts (PNG); ``marks``: {label: objective vector} to highlight."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objs = pi.objectives
    pairs = [(a, b) for a in range(len(objs)) for b in range(a + 1, len(objs))]
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.6 * len(pairs), 4.0), squeeze=False)
    for ax, (a, b) in zip(axes[0], pairs):
        for fr, color in ((pi, "tab:orange"), (fopi, "tab:green")):
            ax.scatter(fr.F[:, a], fr.F[:, b], s=12, color=color, label=f"{fr.kind} ({len(fr.F)})")
        for label, v in (marks or {}).items():
            ax.scatter([v[a]], [v[b]], marker="*", s=120, label=label)
        ax.set_xlabel(OBJECTIVES[objs[a]][2])
        ax.set_ylabel(OBJECTIVES[objs[b]][2])
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Pareto fronts, PI vs FOPI (same scope, budget, constraints)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


__all__ = ["OBJECTIVES", "DEFAULT_OBJECTIVES", "Constraints", "StepObjectives", "ParetoFront", "pareto_front",
           "parse_objectives", "non_dominated", "hypervolume", "coverage", "compare_fronts", "pareto_text",
           "plot_fronts"]
