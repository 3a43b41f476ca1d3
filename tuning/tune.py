"""Controller optimization by ITAE: tune cascaded PI-PI or FOPI-FOPI gains on a plant.

The cost of a candidate (one PSO particle) is the ITAE of the speed step (integral
t |ref - w| dt over the horizon, plant speed unit) times penalty factors from the same
closed-loop response, all from ONE kernel pass per swarm (``twin.kernel.step_cost_batch``:
ITAE, step metrics and tail error computed while simulating, no stored responses):

- diverged (the kernel's divergence bound) -> +inf;
- not settled / oscillating: e_tail = max |ref - w| / |step| over the last
  ``TAIL_FRACTION`` of the horizon (every sample); if e_tail > band: x (1 + PENALTY (e_tail - band) / band);
- ``max_overshoot_pct``: overshoot above it: x (1 + PENALTY * excess [pp]);
- ``overshoot_cap`` (the FOPI dominance rule, below): the same, 100 times steeper
  (x (1 + 100 PENALTY * excess [pp])), so the swarm ends at or under the cap;
- ``dominate`` (StepMetrics): any of overshoot / peak time / settling time worse than the
  given metrics: x (1 + PENALTY * sum of relative excesses) (used by the Table 1 FOPI
  row: "minimize ITAE without being worse than opt-IOPI on any metric").

The factors are continuous (1 at the constraint boundary), so the swarm can descend
into the feasible region. The plant's current / voltage limits are the kernel's output
clamps with anti-windup, so every candidate is simulated with them.

Search scope. :func:`default_scope` derives one scope from the plant coefficients, by
crossover-frequency ranges (documented there); :func:`trust_region_scope` is a box of
factor ``f`` around running gains (the paper's real-time re-tuning, Table 1). PI and FOPI
use the same scope; FOPI frees lambda_i, lambda_s in ``LAMBDA_RANGE`` (contains 1).
Gains are searched in log10 coordinates (:mod:`tuning.space`).

FOPI contains PI at lambda = 1, so ``tune_controller(kind="fopi")`` first tunes the PI
(same scope, budget and seed) and seeds the FOPI swarm with it, under the dominance rule:
the FOPI run's overshoot is capped (steep penalty) just under the PI's, and a FOPI result worse than that PI on
ITAE or on overshoot is replaced by the PI gains (lambda = 1, said in the message). So
plain ``tune --controller fopi`` never ends worse than ``--controller pi`` on both.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from tuning.pso import METHODS, OptResult, minimize, pso
from tuning.space import Param, ParamSpace
from twin.errors import ParameterError
from twin.metrics import StepMetrics
from twin.params import CascadeGains
from twin.plants import Plant, get_plant
from twin.units import rpm_to_rad_s

KINDS = ("pi", "fopi")
GAIN_NAMES = ("kp_i", "ki_i", "lam_i", "kp_s", "ki_s", "lam_s")
LAMBDA_RANGE = (0.5, 1.5)
TAIL_FRACTION = 0.2
PENALTY = 10.0
BAND = 0.02
CAP_MARGIN_PP = 0.01
"""The FOPI dominance rule aims this far under the PI's overshoot [percentage points]: the
steep penalty's optimum sits a hair above its cap, and the rule accepts no excess at all."""

# default_scope: crossover ranges [rad/s] and PI-zero ranges (ki/kp) [rad/s]
CURRENT_CROSSOVER = (100.0, 1.0e4)
CURRENT_ZERO = (1.0, 1.0e3)
SPEED_CROSSOVER = (1.0, 300.0)
SPEED_ZERO = (0.1, 300.0)


# ----------------------------------------------------------------------------- scopes

def _units(plant: Plant) -> dict[str, str]:
    su = plant.speed_unit
    return {"kp_i": "V/A", "ki_i": "V/(A s^lam)", "lam_i": "-", "kp_s": f"A/({su})",
            "ki_s": f"A/({su} s^lam)", "lam_s": "-"}


def default_scope(plant: Plant) -> ParamSpace:
    """The documented default search scope of a plant (FOPI form, 6 parameters).

    Rule (one for every plant, from its coefficients): a PI on the first-order path
    b/(s + a) crosses over near w_c = b kp, so kp_i in CURRENT_CROSSOVER / b_e
    (100 .. 1e4 rad/s) and kp_s in SPEED_CROSSOVER / b_m (1 .. 1e3 rad/s); the PI zero
    ki/kp spans CURRENT_ZERO (1 .. 1e3 rad/s) and SPEED_ZERO (0.1 .. 300 rad/s), so
    ki_i in [kp_i_lo * 1, kp_i_hi * 1e3], ki_s in [kp_s_lo * 0.1, kp_s_hi * 300].
    lambda in LAMBDA_RANGE. The speed crossover stops at 300 rad/s: the MuJoCo ``arm``
    plant moves its mechanics in 1 ms steps (the drive sees the speed one step late),
    valid to ~200 rad/s crossover, and robot axes with elastic reducers are tuned well
    below that anyway. For the paper plant this is kp_i 0.4 .. 40 V/A,
    ki_i 0.4 .. 4e4 V/(A s), kp_s 3.9e-4 .. 0.117 A/rpm, ki_s 3.9e-5 .. 35 A/(rpm s).
    """
    kp_i = (CURRENT_CROSSOVER[0] / plant.b_e, CURRENT_CROSSOVER[1] / plant.b_e)
    kp_s = (SPEED_CROSSOVER[0] / plant.b_m, SPEED_CROSSOVER[1] / plant.b_m)
    u = _units(plant)
    return ParamSpace([
        Param("kp_i", kp_i[0], kp_i[1], u["kp_i"], log=True),
        Param("ki_i", kp_i[0] * CURRENT_ZERO[0], kp_i[1] * CURRENT_ZERO[1], u["ki_i"], log=True),
        Param("lam_i", *LAMBDA_RANGE, u["lam_i"], value=1.0),
        Param("kp_s", kp_s[0], kp_s[1], u["kp_s"], log=True),
        Param("ki_s", kp_s[0] * SPEED_ZERO[0], kp_s[1] * SPEED_ZERO[1], u["ki_s"], log=True),
        Param("lam_s", *LAMBDA_RANGE, u["lam_s"], value=1.0),
    ])


def trust_region_scope(gains: CascadeGains, factor: float = 1.3, *, plant: Plant | None = None,
                       lam_range: tuple[float, float] = LAMBDA_RANGE) -> ParamSpace:
    """A box [g / factor, g * factor] around running gains (log-symmetric), lambda in lam_range.

    Args:
        gains: The running gains (their kp, ki; lambdas ignored).
        factor: Trust-region factor (> 1) [-].
        plant: For unit labels only.
        lam_range: Range of both lambdas (must contain 1).
    """
    if not (math.isfinite(factor) and factor > 1.0):
        raise ParameterError(f"trust-region factor = {factor!r} must be > 1")
    v = gains.to_vector6()
    u = _units(plant) if plant is not None else {n: "" for n in GAIN_NAMES}
    ps = []
    for name, val in zip(GAIN_NAMES, v):
        if name.startswith("lam"):
            ps.append(Param(name, *lam_range, u[name], value=1.0))
        else:
            if val <= 0:
                raise ParameterError(f"trust region needs {name} > 0, got {val:g}")
            ps.append(Param(name, val / factor, val * factor, u[name], log=True, value=val))
    return ParamSpace(ps)


def search_space(scope: ParamSpace, kind: str) -> ParamSpace:
    """The scope as seen for ``kind``: PI freezes both lambdas at 1 (4 free gains)."""
    if kind not in KINDS:
        raise ParameterError(f"controller {kind!r} unknown; valid options: {', '.join(KINDS)}")
    if scope.names != list(GAIN_NAMES):
        raise ParameterError(f"a tuning scope needs the parameters {', '.join(GAIN_NAMES)} in this "
                             f"order, got {', '.join(scope.names)}")
    for lam in ("lam_i", "lam_s"):
        p = scope[lam]
        if not (p.lo <= 1.0 <= p.hi):
            raise ParameterError(f"scope {lam} = [{p.lo:g}, {p.hi:g}] must contain 1 (FOPI contains PI)")
        if p.lo <= 0.0 or p.hi >= 2.0:
            raise ParameterError(f"scope {lam} = [{p.lo:g}, {p.hi:g}] must lie inside (0, 2)")
        if kind == "pi":
            scope = scope.replace(lam, frozen=True, value=1.0)
    return scope


# ----------------------------------------------------------------------------- cost

def batch_step_metrics(y: np.ndarray, target: float, dt: float, band: float = BAND):
    """Vectorized step metrics of rows y [n, T] (same definitions as ``twin.metrics``).

    Returns:
        (overshoot_pct [n], peak_time_s [n], settling_time_s [n]); settling inf when the
        last sample is outside the band.
    """
    sgn = math.copysign(1.0, target)
    r = abs(target)
    z = y * sgn
    k_peak = np.argmax(z, axis=1)
    overshoot = np.maximum(0.0, 100.0 * (z[np.arange(len(z)), k_peak] - r) / r)
    dev = np.abs(z - r) - band * r
    out = dev > 0
    T = z.shape[1]
    any_out = out.any(axis=1)
    last = T - 1 - np.argmax(out[:, ::-1], axis=1)
    settle = np.zeros(len(z))
    ok = any_out & (last < T - 1)
    rows = np.nonzero(ok)[0]
    d0 = dev[rows, last[rows]]
    d1 = dev[rows, last[rows] + 1]
    settle[rows] = (last[rows] + d0 / (d0 - d1)) * dt
    settle[any_out & (last == T - 1)] = math.inf
    return overshoot, k_peak * dt, settle


@dataclass
class TuningProblem:
    """The vectorized tuning cost on one plant (search coordinates of ``space``).

    Args:
        plant: The plant.
        space: Search space (from :func:`search_space`).
        step_rpm: Speed step [rpm].
        duration: Horizon [s].
        dt: Loop period [s].
        max_overshoot_pct: Optional overshoot limit [%].
        dominate: Optional metrics the result must not be worse than.
        load: Optional load torque samples [T] [N m].
        overshoot_cap: Optional hard-ish overshoot limit [%] (steep penalty; the FOPI rule).
        inertia: Optional factors on J [-] (:mod:`tuning.robust`): the cost of a candidate
            is then the WORST (largest) penalized cost over the scaled plants.
    """

    plant: Plant
    space: ParamSpace
    step_rpm: float = 400.0
    duration: float = 0.5
    dt: float = 1e-4
    max_overshoot_pct: float | None = None
    dominate: StepMetrics | None = None
    load: np.ndarray | None = None
    inertia: tuple[float, ...] | None = None
    overshoot_cap: float | None = None
    coeffs: np.ndarray = field(init=False)
    ref: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        for name, v in (("step_rpm", self.step_rpm), ("duration", self.duration), ("dt", self.dt)):
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ParameterError(f"tuning {name} = {v!r} must be a finite number")
        if self.step_rpm == 0:
            raise ParameterError("tuning step_rpm must be non-zero")
        if not (0.0 < self.dt <= 0.01) or not (10 * self.dt <= self.duration <= 100.0):
            raise ParameterError(f"tuning dt = {self.dt!r} s must be in (0, 0.01] and duration = "
                                 f"{self.duration!r} s in [10 dt, 100]")
        if self.max_overshoot_pct is not None and not (self.max_overshoot_pct >= 0):
            raise ParameterError(f"max_overshoot_pct = {self.max_overshoot_pct!r} must be >= 0")
        n = int(round(self.duration / self.dt)) + 1  # same samples as twin.simulate
        if self.inertia is None:
            self.coeffs = self.plant.coeffs()
        else:
            from tuning.robust import inertia_coeffs

            self.coeffs = inertia_coeffs(self.plant, self.inertia)
        self.ref = np.full(n, float(self.plant.speed_from_rad_s(rpm_to_rad_s(float(self.step_rpm)))))

    @property
    def target(self) -> float:
        """Final speed reference [plant speed unit]."""
        return float(self.ref[-1])

    def gains_matrix(self, x: np.ndarray) -> np.ndarray:
        """Search vectors [n, dim] -> kernel gains [n, 6]."""
        return self.space.physical_matrix(np.atleast_2d(x))

    @property
    def n_plants(self) -> int:
        """Plant rows per candidate (1, or the number of inertia factors)."""
        return 1 if self.coeffs.ndim == 1 else self.coeffs.shape[0]

    def step_cost(self, g: np.ndarray):
        """One kernel pass: ``twin.kernel.StepCost`` of kernel gains g [n, 6].

        With ``inertia`` the rows are [n * m]: candidate k at factor j is row k m + j.
        """
        from twin.kernel import step_cost_batch

        m = self.n_plants
        c = self.coeffs
        if m > 1:
            g = np.atleast_2d(g)
            c = np.tile(c, (g.shape[0], 1))
            g = np.repeat(g, m, axis=0)
        return step_cost_batch(c, g, self.ref, self.dt, load=self.load, band=BAND,
                               tail_start=int((1.0 - TAIL_FRACTION) * self.ref.size), target=self.target)

    def factors(self, sc) -> np.ndarray:
        """Penalty factors [n] (>= 1; inf where diverged) from a ``twin.kernel.StepCost``."""
        f = 1.0 + PENALTY * np.maximum(0.0, sc.tail_err - BAND) / BAND
        if self.max_overshoot_pct is not None:
            f *= 1.0 + PENALTY * np.maximum(0.0, sc.overshoot_pct - self.max_overshoot_pct)
        if self.overshoot_cap is not None:
            f *= 1.0 + 100.0 * PENALTY * np.maximum(0.0, sc.overshoot_pct - self.overshoot_cap)
        if self.dominate is not None:
            d = self.dominate
            st = sc.settle_time
            ex = (np.maximum(0.0, sc.overshoot_pct - d.overshoot_pct) / max(d.overshoot_pct, 1.0)
                  + np.maximum(0.0, sc.peak_time - d.peak_time_s) / d.peak_time_s
                  + np.where(np.isfinite(st), np.maximum(0.0, st - d.settling_time_s), np.inf)
                  / d.settling_time_s)
            f *= 1.0 + PENALTY * 10.0 * ex
        f[sc.diverged] = math.inf
        return f

    def penalty(self, g: np.ndarray) -> np.ndarray:
        """Penalty factors [n] (>= 1; inf where diverged) of kernel gains g [n, 6]."""
        return self.factors(self.step_cost(g))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.gains_cost(self.gains_matrix(x))

    def gains_cost(self, g: np.ndarray) -> np.ndarray:
        """Penalized cost [n] of kernel gains g [n, 6] (worst case over the inertias)."""
        sc = self.step_cost(g)
        with np.errstate(invalid="ignore"):
            c = sc.itae * self.factors(sc)
        c[np.isnan(c)] = math.inf
        return c.reshape(-1, self.n_plants).max(axis=1)   # the worst case over the inertias


# ----------------------------------------------------------------------------- tuning

@dataclass(frozen=True)
class TuneResult:
    """Result of :func:`tune_controller`.

    Attributes:
        gains: Best gains found.
        itae: Their ITAE [plant speed unit * s^2] (without penalty).
        metrics: Their step metrics (2 % band).
        evaluations: Cost evaluations, including the PI seeding run for FOPI.
        wall_s: Wall time [s].
        history: Best cost per iteration (penalized; FOPI: its own run).
        plant: Plant name.
        kind: ``"pi"`` or ``"fopi"``.
        method: Optimizer.
        cost: Best penalized cost (= itae when no constraint is active).
        message: Why the optimizer stopped (+ notes).
        scope: The parameter space searched.
        seed: The PI result used to seed a FOPI run (None for PI).
    """

    gains: CascadeGains
    itae: float
    metrics: StepMetrics
    evaluations: int
    wall_s: float
    history: np.ndarray
    plant: str
    kind: str
    method: str
    cost: float
    message: str
    scope: ParamSpace
    seed: "TuneResult | None" = None

    def as_dict(self) -> dict:
        """The result as a plain dict (JSON-able): gains, ITAE, metrics, budget, history."""
        return {"gains": self.gains.as_dict(), "itae": self.itae,
                "metrics": {k: self.metrics.as_dict()[k] for k in
                            ("overshoot_pct", "peak_time_s", "settling_time_s", "rise_time_s")},
                "evaluations": self.evaluations, "wall_s": self.wall_s,
                "history": [float(h) for h in self.history], "plant": self.plant,
                "controller": self.kind, "optimizer": self.method, "cost": self.cost,
                "message": self.message,
                "pi_seed": None if self.seed is None else {"gains": self.seed.gains.as_dict(),
                                                           "itae": self.seed.itae}}


def _resolve_plant(plant) -> Plant:
    if isinstance(plant, str):
        return get_plant(plant)
    if not isinstance(plant, Plant):
        raise ParameterError(f"plant must be a twin.plants.Plant or a plant name, got {type(plant).__name__}")
    return plant


def _to_gains(values: dict, kind: str) -> CascadeGains:
    v = [values[n] for n in GAIN_NAMES]
    if kind == "pi":
        return CascadeGains.from_list([v[0], v[1], v[3], v[4]], "pi")
    return CascadeGains.from_list(v, "fopi")


def evaluate(problem: TuningProblem, gains: CascadeGains):
    """ITAE (kernel, nominal plant), penalized cost (worst case over ``problem.inertia``) and
    full-resolution metrics of one gain set on the nominal plant."""
    from twin.kernel import step_cost_batch
    from twin.simulate import simulate

    g = np.asarray(gains.to_vector6())[None, :]
    it = float(step_cost_batch(problem.plant.coeffs(), g, problem.ref, problem.dt, load=problem.load,
                               band=BAND, target=problem.target).itae[0])
    cost = float(problem.gains_cost(g)[0]) if math.isfinite(it) else math.inf
    resp = simulate(problem.plant, gains, step_rpm=problem.step_rpm, duration=problem.duration,
                    dt=problem.dt, load=problem.load)
    return it, cost, resp.metrics(BAND), resp


def _itae_overshoot(problem: TuningProblem, gains: CascadeGains) -> tuple[float, float]:
    """Kernel ITAE and overshoot [%] of one gain set (worst case over ``problem.inertia``)."""
    sc = problem.step_cost(np.asarray(gains.to_vector6(), dtype=float)[None, :])
    return float(np.max(sc.itae)), float(np.max(sc.overshoot_pct))


def tune_controller(plant, kind: str = "pi", *, step_rpm: float = 400.0, duration: float = 0.5,
                    dt: float = 1e-4, particles: int = 100, iterations: int = 50,
                    method: str = "pso", rng: np.random.Generator, scope: ParamSpace | None = None,
                    max_overshoot_pct: float | None = None, dominate: StepMetrics | None = None,
                    callback=None, pi_seed: "TuneResult | CascadeGains | None | str" = "auto",
                    load=None, inertia=None, dominance: bool = True, **options) -> TuneResult:
    """Tune cascaded PI-PI or FOPI-FOPI gains on ``plant`` by ITAE (see module docstring).

    FOPI never worse than its PI seed (``dominance=True``, the default when seeded): the
    FOPI swarm is seeded with the PI gains (lambda = 1) and its overshoot capped at the
    PI's minus CAP_MARGIN_PP (``overshoot_cap``, a steep penalty); if the result is still worse than
    the PI on ITAE or on overshoot (kernel numbers, worst case over ``inertia``), the PI
    gains are kept and the message says that lambda stays at 1.

    Args:
        plant: A Plant or plant name.
        kind: ``"pi"`` or ``"fopi"``.
        step_rpm: Speed step [rpm].
        duration: Horizon [s].
        dt: Loop period [s].
        particles: Swarm size (population for DE / CMA-ES budget: particles * (iterations + 1)).
        iterations: PSO iterations.
        method: ``"pso"``, ``"de"`` or ``"cmaes"``.
        rng: Seeded generator.
        scope: Search scope (6 parameters, FOPI form); default :func:`default_scope`.
        max_overshoot_pct: Optional overshoot limit [%].
        dominate: Optional metrics the result must not be worse than.
        callback: ``callback(iteration, best_cost)`` (FOPI: the PI seeding run reports too).
        pi_seed: FOPI only: ``"auto"`` tunes a PI first (same scope/budget/constraints) and
            seeds with it; a TuneResult / CascadeGains seeds with that; None: no seed.
        load: Optional load torque [N m] (array of the horizon's samples).
        inertia: Optional factors on J [-]: minimize the worst case over them (:mod:`tuning.robust`).
        dominance: FOPI with a seed: keep the "not worse than the PI on ITAE and overshoot" rule.
        **options: Passed to the optimizer (e.g. ``constriction=True``).

    Raises:
        ParameterError: unknown plant / kind / method, bad scope, counts or numbers.
    """
    t0 = time.perf_counter()
    p = _resolve_plant(plant)
    if kind not in KINDS:
        raise ParameterError(f"controller {kind!r} unknown; valid options: {', '.join(KINDS)}")
    if method not in METHODS:
        raise ParameterError(f"optimizer {method!r} unknown; valid options: {', '.join(METHODS)}")
    for name, v in (("particles", particles), ("iterations", iterations)):
        if isinstance(v, bool) or not float(v).is_integer() or int(v) < 1:
            raise ParameterError(f"{name} = {v!r} must be a whole number >= 1")
    if not isinstance(rng, np.random.Generator):
        raise ParameterError("rng must be a numpy.random.Generator (np.random.default_rng(seed))")
    full_scope = scope if scope is not None else default_scope(p)
    space = search_space(full_scope, kind)
    ld = None if load is None else np.asarray(load, dtype=float)
    inert = None if inertia is None else tuple(float(f) for f in inertia)
    problem = TuningProblem(p, space, step_rpm, duration, dt, max_overshoot_pct, dominate, ld, inert)

    seed_result = None
    seed_gains = None
    x0 = None
    extra_evals = 0
    if kind == "fopi" and pi_seed is not None:
        if isinstance(pi_seed, str):
            if pi_seed != "auto":
                raise ParameterError(f"pi_seed = {pi_seed!r}; valid: 'auto', a TuneResult, CascadeGains or None")
            seed_result = tune_controller(p, "pi", step_rpm=step_rpm, duration=duration, dt=dt,
                                          particles=particles, iterations=iterations, method=method,
                                          rng=rng, scope=full_scope, max_overshoot_pct=max_overshoot_pct,
                                          dominate=dominate, callback=callback, load=load, inertia=inert,
                                          **options)
            seed_gains = seed_result.gains
            extra_evals = seed_result.evaluations
        elif isinstance(pi_seed, TuneResult):
            seed_result, seed_gains = pi_seed, pi_seed.gains
        elif isinstance(pi_seed, CascadeGains):
            seed_gains = pi_seed
        else:
            raise ParameterError("pi_seed must be 'auto', a TuneResult, CascadeGains or None")
        seed_gains = _to_gains(dict(zip(GAIN_NAMES, seed_gains.to_vector6())), "fopi")  # lambda = 1
        vals = dict(zip(GAIN_NAMES, seed_gains.to_vector6()))
        try:
            x0 = space.to_vector(vals)
        except ParameterError:
            x0 = None  # seed outside this scope: run unseeded (noted in the message)
    rule = dominance and seed_gains is not None
    if rule:
        seed_itae, seed_os = _itae_overshoot(problem, seed_gains)
        if math.isfinite(seed_os):
            problem = TuningProblem(p, space, step_rpm, duration, dt, max_overshoot_pct, dominate, ld, inert,
                                    overshoot_cap=max(0.0, seed_os - CAP_MARGIN_PP))

    budget = int(particles) * (int(iterations) + 1)
    if method == "pso":
        opt: OptResult = pso(problem, space.lo, space.hi, particles=particles, iterations=iterations,
                             rng=rng, callback=callback, x0=x0, **options)
    else:
        opt = minimize(problem, space.lo, space.hi, method=method, budget=budget, rng=rng,
                       callback=callback, x0=x0, **options)
    message = opt.message
    if not math.isfinite(opt.cost) and not rule:
        raise ParameterError(f"no stable gains found in the scope on plant {p.name!r} ({message}); "
                             "widen or move the scope, or raise the budget")
    gains = _to_gains(space.from_vector(opt.x), kind) if math.isfinite(opt.cost) else seed_gains
    if kind == "fopi" and x0 is None and pi_seed is not None:
        message += "; PI seed outside the scope, not used"
    if rule:
        it_f, os_f = _itae_overshoot(problem, gains)
        if not (it_f <= seed_itae and os_f <= seed_os):
            gains = seed_gains
            message += (f"; FOPI kept at the PI seed (lambda stays at 1): the best FOPI found "
                        f"(ITAE {it_f:.4g}, overshoot {os_f:.2f} %) is not better than the PI on both")
        elif gains.current.lam == 1.0 and gains.speed.lam == 1.0:
            message += "; lambda stays at 1: no FOPI beat the PI seed"
    it, cost, metrics, _ = evaluate(problem, gains)
    return TuneResult(gains=gains, itae=it, metrics=metrics, evaluations=opt.evaluations + extra_evals,
                      wall_s=time.perf_counter() - t0, history=opt.history, plant=p.name, kind=kind,
                      method=method, cost=cost, message=message, scope=full_scope, seed=seed_result)


# ----------------------------------------------------------------------------- arm check

def verify_on_arm(gains: CascadeGains, plant: Plant, *, step_rpm: float = 400.0,
                  duration: float = 0.5, payload_kg: float = 0.0) -> dict:
    """Run the gains on the MuJoCo arm (``twin.arm.simulate_arm_step``) and return its metrics.

    Gains tuned on an rpm plant (the paper's) are converted to A/(rad/s) first (the arm
    is SI); the arm's motor differs from the paper's, so expect different numbers.

    Returns:
        ``{"available": bool, "note": str, "metrics": {...} or None, "gains": {...}}``.
    """
    from twin.params import FOPIGains

    k = plant.speed_scale
    g = CascadeGains(gains.current, FOPIGains(gains.speed.kp * k, gains.speed.ki * k, gains.speed.lam),
                     gains.kind)
    note = "speed gains converted from A/rpm to A/(rad/s)" if k != 1.0 else ""
    try:
        from twin.arm import simulate_arm_step
    except ImportError as exc:  # twin.arm not there (yet)
        return {"available": False, "note": f"skipped: twin.arm is not available ({exc})",
                "metrics": None, "gains": g.as_dict()}
    from twin.errors import UnstableError

    arm_plant = plant if type(plant).__name__ == "ArmPlant" else None  # reuse its model and payload
    if arm_plant is not None:
        payload_kg = getattr(arm_plant, "payload_kg", payload_kg)
    try:
        resp = simulate_arm_step(g, step_rpm=step_rpm, duration=duration, payload_kg=payload_kg,
                                 plant=arm_plant)
    except UnstableError as exc:
        return {"available": True, "note": f"unstable on the arm: {exc}", "metrics": None, "gains": g.as_dict()}
    m = resp.metrics(BAND)
    return {"available": True, "note": note, "gains": g.as_dict(),
            "metrics": {"overshoot_pct": m.overshoot_pct, "peak_time_s": m.peak_time_s,
                        "settling_time_s": m.settling_time_s, "rise_time_s": m.rise_time_s},
            "payload_kg": payload_kg}


__all__ = ["TuneResult", "TuningProblem", "tune_controller", "default_scope", "trust_region_scope",
           "search_space", "batch_step_metrics", "verify_on_arm", "evaluate", "KINDS", "GAIN_NAMES",
           "LAMBDA_RANGE"]
