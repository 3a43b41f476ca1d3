"""``servotwin tune``: tune PI-PI or FOPI-FOPI gains by ITAE, or reproduce the paper's Table 1.

Modes:
- single: ``--plant NAME --controller pi|fopi [--particles 100] [--iterations 50]
  [--seed S] [--optimizer pso|de|cmaes] [--max-overshoot PCT] [--scope SCOPE.yaml]
  [--json OUT] [--plot OUT.png]``
  (progress bar, final table, the gains verified on the MuJoCo arm when ``twin.arm`` exists);
- ``--table1 [--json OUT] [--plot OUT.png]``: the paper's Table 1 for ``paper`` and
  ``paper-matched`` (see :func:`table1` and docs/table1.md), printed side by side with
  the paper's numbers; writes the Figure-12-like PNG (default ``table1.png``) and the
  JSON ``{"format": "table1/1", "rows", "paper", ...}`` (default ``table1.json``);
- ``--batch SPEC.yaml`` or ``--variants payload=0,5,10,20`` / ``--logs FOLDER``: headless
  batch in worker processes (:mod:`tuning.batch`; ``--json`` only, ``--plot`` is refused).

Every output path is checked before the work and all are written together at the end
(:class:`twin.outputs.OutputPlan`).

The JSON of a single run: ``{"gains", "itae", "metrics": {"overshoot_pct", "peak_time_s",
"settling_time_s", "rise_time_s"}, "evaluations", "wall_s", "history", "plant",
"controller", "optimizer", "arm_verification": {...} or null}``; inf / NaN become null.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from twin.errors import ParameterError

#: The paper's Table 1 (Liu et al. 2023): overshoot [%], peak time [s], settling time [s].
PAPER_TABLE1 = {
    "init-IOPI": {"overshoot_pct": 13.8, "peak_time_s": 0.157, "settling_time_s": 0.337},
    "opt-IOPI": {"overshoot_pct": 12.3, "peak_time_s": 0.131, "settling_time_s": 0.301},
    "opt-FOPI": {"overshoot_pct": 8.0, "peak_time_s": 0.108, "settling_time_s": 0.229},
}
PAPER_IMPROVEMENT_PCT = {"overshoot_pct": 42.0, "peak_time_s": 31.2, "settling_time_s": 32.0}
TABLE1_PLANTS = ("paper", "paper-matched")
TABLE1_TRUST_FACTOR = 1.3
METRIC_KEYS = ("overshoot_pct", "peak_time_s", "settling_time_s")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plant", default="paper", help="plant name (paper, paper-matched, er20c-axis4, arm)")
    parser.add_argument("--controller", default="fopi", choices=("pi", "fopi"), help="PI-PI (4 gains) or FOPI-FOPI (6)")
    parser.add_argument("--particles", type=int, default=100, help="PSO swarm size (the paper: 100)")
    parser.add_argument("--iterations", type=int, default=50, help="PSO iterations (the paper: 50)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same result)")
    parser.add_argument("--optimizer", default="pso", help="pso, de or cmaes")
    parser.add_argument("--step", type=float, default=400.0, help="speed step [rpm]")
    parser.add_argument("--duration", type=float, default=0.5, help="horizon [s]")
    parser.add_argument("--dt", type=float, default=1e-4, help="loop period [s]")
    parser.add_argument("--max-overshoot", type=float, default=None, metavar="PCT", help="overshoot limit [%%]")
    parser.add_argument("--scope", type=Path, default=None, metavar="SCOPE.yaml",
                        help="search scope (paramspace/1 YAML, 6 gains); default: the plant's default scope")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the result as JSON")
    parser.add_argument("--plot", type=Path, default=None, metavar="OUT.png", help="step response + convergence")
    parser.add_argument("--table1", action="store_true", help="reproduce the paper's Table 1")
    parser.add_argument("--batch", type=Path, default=None, metavar="SPEC.yaml", help="batch spec (tuning.batch)")
    parser.add_argument("--variants", default=None, metavar="payload=0,5,10,20",
                        help="batch over arm payload variants [kg]")
    parser.add_argument("--logs", type=Path, default=None, metavar="FOLDER", help="batch: match each log, then tune")
    parser.add_argument("--workers", type=int, default=2, help="batch worker processes (0: in-process)")
    parser.add_argument("--no-arm", action="store_true", help="skip the verification on the MuJoCo arm")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


# ----------------------------------------------------------------------------- helpers

from twin.jsonio import clean_json, write_json_atomic  # noqa: E402,F401  (clean_json re-exported)
from twin.outputs import OutputPlan  # noqa: E402


def write_json(path: Path, data: dict) -> None:
    """Atomic JSON (temp file + fsync + rename), inf / NaN as null."""
    write_json_atomic(Path(path), data)


def output_plan(args) -> OutputPlan:
    """``--json`` and ``--plot``, checked now (before the work); written together at the end."""
    return OutputPlan().file("--json", args.json).file("--plot", args.plot).check()


def _fmt(v: float, spec: str) -> str:
    return format(v, spec) if math.isfinite(v) else "inf"


class Progress:
    """A tqdm bar fed by the optimizers' ``callback(iteration, best_cost)``."""

    def __init__(self, total: int, desc: str, quiet: bool = False):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, disable=True if quiet else None, leave=False, ncols=80)  # None: off when not a TTY

    def __call__(self, iteration: int, best: float) -> None:
        if iteration > 0:
            self.bar.update(1)
        self.bar.set_postfix_str(f"best {best:.4g}", refresh=False)

    def close(self) -> None:
        self.bar.close()


def result_table(res, arm: dict | None) -> str:
    """Final table of one tuning (gains, metrics, arm verification), <= 80 columns."""
    g = res.gains.as_dict()
    lines = [f"servotwin tune: {res.kind} on {res.plant} ({res.method}, {res.evaluations} "
             f"evaluations, {res.wall_s:.2f} s)"[:80], "-" * 72]
    for k, v in g.items():
        lines.append(f"  {k:<10} {v:14.6g}")
    lines.append(f"  {'ITAE':<10} {res.itae:14.6g}")
    lines.append("-" * 72)
    lines.append(f"  {'metric':<22}{'twin (' + res.plant + ')':>24}{'arm (MuJoCo)':>24}")
    m = res.metrics.as_dict()
    am = (arm or {}).get("metrics") or {}
    for key, label, spec in (("overshoot_pct", "overshoot [%]", ".2f"), ("peak_time_s", "peak time [s]", ".4f"),
                             ("rise_time_s", "rise time [s]", ".4f"),
                             ("settling_time_s", "settling time [s]", ".4f")):
        a = _fmt(am[key], spec) if key in am and am[key] is not None else "-"
        lines.append(f"  {label:<22}{_fmt(m[key], spec):>24}{a:>24}")
    if arm is not None and arm.get("note"):
        lines.append(f"  arm: {arm['note']}"[:80])
    lines.append(f"  stop: {res.message}"[:80])
    return "\n".join(lines)


def _plot_single(path: Path, res, resp) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.plot(resp.t, resp.signals["speed_ref"], "k--", lw=1, label="reference")
    a1.plot(resp.t, resp.signals["speed"], lw=1.5, label=f"{res.kind} (tuned)")
    a1.set_xlabel("t [s]")
    a1.set_ylabel(f"speed [{resp.units['speed']}]")
    a1.set_title(f"step response on {res.plant}")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.semilogy(range(len(res.history)), res.history, lw=1.5)
    a2.set_xlabel("iteration")
    a2.set_ylabel("best cost (ITAE)")
    a2.set_title(f"convergence ({res.method})")
    a2.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------------------- Table 1

INIT_CURRENT_KP = 10.0
"""init-IOPI current-loop kp [V/A]: crossover b_e kp = 2500 rad/s on Fcn1 = 250/(s+150)."""


def fit_init_gains(*, rng, particles: int = 40, iterations: int = 40, target: dict | None = None):
    """PI-PI gains on the ``paper`` plant that reproduce the paper's init-IOPI row.

    The paper does not list them. The current loop is fixed by the textbook rule
    (pole-zero cancellation ki_i = a_e kp_i with a_e = 150 1/s, Fcn1's pole, and
    kp_i = INIT_CURRENT_KP = 10 V/A, i.e. a 2500 rad/s current crossover, a decade above
    the speed loop): the three metrics hardly depend on it. The two speed-loop gains
    (log10 search) minimize the sum of squared relative errors of overshoot, peak time
    and settling time against 13.8 % / 0.157 s / 0.337 s (2 unknowns, 3 metrics: a
    least-squares fit; the residual is reported), by this PSO on full-resolution metrics.

    Returns:
        (CascadeGains, fit dict with the method and residual cost).
    """
    import numpy as np

    from tuning.pso import pso
    from tuning.tune import batch_step_metrics
    from twin.kernel import closed_loop_batch
    from twin.params import CascadeGains
    from twin.plants import get_plant

    target = target or PAPER_TABLE1["init-IOPI"]
    plant = get_plant("paper")
    want = np.array([target[k] for k in METRIC_KEYS])
    dt, n = 1e-4, 5001
    ref = np.full(n, 400.0)  # the paper plant's speed unit is rpm
    kp_i, ki_i = INIT_CURRENT_KP, plant.a_e * INIT_CURRENT_KP

    def gains(x):
        g = 10.0 ** np.atleast_2d(x)
        one = np.ones(len(g))
        return np.column_stack([kp_i * one, ki_i * one, one, g[:, 0], g[:, 1], one])

    def cost(x):
        out = closed_loop_batch(plant.coeffs(), gains(x), ref, dt)
        m = np.column_stack(batch_step_metrics(out.speed, 400.0, dt))
        c = np.sum(((m - want) / want) ** 2, axis=1)
        c[out.diverged | ~np.all(np.isfinite(m), axis=1)] = np.inf
        return c

    res = pso(cost, np.log10([1e-4, 1e-3]), np.log10([1.0, 10.0]), particles=particles,
              iterations=iterations, rng=rng)
    g = gains(res.x)[0]
    init = CascadeGains.from_list([g[0], g[1], g[3], g[4]], "pi")
    return init, {"method": (f"current loop fixed (kp_i = {kp_i:g} V/A, ki_i = a_e kp_i = {ki_i:g}); "
                             f"PSO {particles}x{iterations} of log10(kp_s, ki_s) on the squared relative "
                             "errors of overshoot, peak and settling time"),
                  "cost": res.cost, "evaluations": res.evaluations}


def table1(*, seed: int = 0, particles: int = 100, iterations: int = 50, callback=None) -> dict:
    """Compute Table 1: init-IOPI, opt-IOPI, opt-FOPI on ``paper`` and ``paper-matched``.

    Scope (one for both optimized rows, both plants): the trust region of factor 1.3
    around the init-IOPI gains (each kp, ki in [g / 1.3, g * 1.3], log search), both
    lambdas in [0.5, 1.5]. opt-IOPI: ITAE by PSO. opt-FOPI: ITAE by PSO seeded with
    opt-IOPI (lambda = 1) with the constraint "not worse than opt-IOPI on overshoot, peak
    and settling time" (``dominate``); the unconstrained ITAE-only FOPI is reported too.
    Same budget (particles x iterations) and seed for every row.
    """
    import numpy as np

    from tuning.tune import evaluate, trust_region_scope, tune_controller, TuningProblem, search_space
    from twin.plants import get_plant

    init, fit = fit_init_gains(rng=np.random.default_rng(seed))
    rows = []
    responses = {}
    for name in TABLE1_PLANTS:
        plant = get_plant(name)
        scope = trust_region_scope(init, TABLE1_TRUST_FACTOR, plant=plant)
        prob = TuningProblem(plant, search_space(scope, "pi"))
        it0, _, m0, r0 = evaluate(prob, init)
        kw = dict(scope=scope, particles=particles, iterations=iterations, callback=callback)
        pi = tune_controller(plant, "pi", rng=np.random.default_rng(seed), **kw)
        fo = tune_controller(plant, "fopi", rng=np.random.default_rng(seed), pi_seed=pi,
                             dominate=pi.metrics, **kw)
        fo_free = tune_controller(plant, "fopi", rng=np.random.default_rng(seed), pi_seed=pi, **kw)
        probf = TuningProblem(plant, search_space(scope, "fopi"))
        resp = {"init-IOPI": r0}
        entries = [("init-IOPI", init, it0, m0, None)]
        for label, res in (("opt-IOPI", pi), ("opt-FOPI", fo), ("opt-FOPI (ITAE only)", fo_free)):
            _, _, _, r = evaluate(probf if res.kind == "fopi" else prob, res.gains)
            resp[label] = r
            entries.append((label, res.gains, res.itae, res.metrics, res))
        responses[name] = resp
        for label, g, it, m, res in entries:
            rows.append({"plant": name, "row": label, "controller": g.kind, "gains": g.as_dict(),
                         "itae": it, "metrics": m.as_dict(),
                         "evaluations": res.evaluations if res else 0, "wall_s": res.wall_s if res else 0.0,
                         "history": list(res.history) if res else [],
                         "paper": PAPER_TABLE1.get(label)})
    improvement = {}
    for name in TABLE1_PLANTS:
        r = {row["row"]: row["metrics"] for row in rows if row["plant"] == name}
        improvement[name] = {k: 100.0 * (r["init-IOPI"][k] - r["opt-FOPI"][k]) / r["init-IOPI"][k]
                             for k in METRIC_KEYS}
    checks = {}
    for name in TABLE1_PLANTS:
        r = {row["row"]: row for row in rows if row["plant"] == name}
        pi_, fo_ = r["opt-IOPI"], r["opt-FOPI"]
        checks[name] = {"fopi_beats_pi_all_metrics": all(fo_["metrics"][k] < pi_["metrics"][k] for k in METRIC_KEYS),
                        "fopi_beats_pi_itae": fo_["itae"] < pi_["itae"]}
    return {"format": "table1/1", "rows": rows, "paper": {"rows": PAPER_TABLE1, "improvement_pct": PAPER_IMPROVEMENT_PCT},
            "improvement_pct": improvement, "checks": checks, "init_fit": {**fit, "gains": init.as_dict()},
            "scope": {"kind": "trust region around init-IOPI", "factor": TABLE1_TRUST_FACTOR,
                      "lambda": [0.5, 1.5], "params": trust_region_scope(init, TABLE1_TRUST_FACTOR).to_dict()},
            "budget": {"particles": particles, "iterations": iterations, "seed": seed},
            "_responses": responses}


def table1_text(t1: dict) -> str:
    """Table 1 side by side with the paper's numbers (<= 80 columns)."""
    out = ["Table 1 (400 rpm step; 2 % band): twin vs the paper (Liu et al. 2023)"]
    hdr = f"{'row':<21}{'OS %':>7}{'paper':>7}{'Tp s':>8}{'paper':>7}{'Ts s':>8}{'paper':>7}{'ITAE':>10}"
    for name in TABLE1_PLANTS:
        out += ["", f"plant {name}", hdr, "-" * len(hdr)]
        for row in (r for r in t1["rows"] if r["plant"] == name):
            m, p = row["metrics"], row["paper"] or {}

            def pv(k):
                return f"{p[k]:.3g}" if k in p else "-"
            out.append(f"{row['row'][:21]:<21}{m['overshoot_pct']:7.2f}{pv('overshoot_pct'):>7}"
                       f"{m['peak_time_s']:8.4f}{pv('peak_time_s'):>7}{m['settling_time_s']:8.4f}"
                       f"{pv('settling_time_s'):>7}{row['itae']:10.4g}")
        imp = t1["improvement_pct"][name]
        out.append(f"init-IOPI -> opt-FOPI: overshoot -{imp['overshoot_pct']:.1f} %, peak time "
                   f"-{imp['peak_time_s']:.1f} %, settling -{imp['settling_time_s']:.1f} %")
        c = t1["checks"][name]
        out.append(f"opt-FOPI beats opt-IOPI: all 3 metrics {c['fopi_beats_pi_all_metrics']}, "
                   f"ITAE {c['fopi_beats_pi_itae']}")
    pi = PAPER_IMPROVEMENT_PCT
    out.append(f"paper, init-IOPI -> opt-FOPI: overshoot -{pi['overshoot_pct']} %, peak time "
               f"-{pi['peak_time_s']} %, settling -{pi['settling_time_s']} %")
    g = t1["init_fit"]["gains"]
    out.append(f"init-IOPI gains (fit): kp_i {g['kp_i']:.4g}, ki_i {g['ki_i']:.4g}, kp_s {g['kp_s']:.4g}, "
               f"ki_s {g['ki_s']:.4g}"[:80])
    return "\n".join(out)


def plot_table1(path: Path, t1: dict) -> None:
    """The three step responses per plant (like the paper's Figure 12) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    resp = t1["_responses"]
    fig, axes = plt.subplots(1, len(resp), figsize=(6 * len(resp), 4.2), squeeze=False)
    styles = {"init-IOPI": ("tab:blue", "-"), "opt-IOPI": ("tab:orange", "-"), "opt-FOPI": ("tab:green", "-")}
    for ax, (name, rs) in zip(axes[0], resp.items()):
        r0 = rs["init-IOPI"]
        ax.plot(r0.t, r0.signals["speed_ref"], "k--", lw=1, label="reference")
        for label, (color, ls) in styles.items():
            r = rs[label]
            ax.plot(r.t, r.signals["speed"], color=color, ls=ls, lw=1.6, label=label)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("speed [rpm]")
        ax.set_title(f"400 rpm step, plant {name}")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------------------- run

def _run_table1(args) -> int:
    args.plot = args.plot or Path("table1.png")  # Table 1 always writes its figure and JSON
    args.json = args.json or Path("table1.json")
    outputs = output_plan(args)
    total = len(TABLE1_PLANTS) * 3 * args.iterations
    bar = Progress(total, "table1", args.quiet)
    try:
        t1 = table1(seed=args.seed, particles=args.particles, iterations=args.iterations, callback=bar)
    finally:
        bar.close()
    print(table1_text(t1))
    with outputs.staging() as stage:
        plot_table1(stage.path("--plot"), t1)
        stage.json("--json", {k: v for k, v in t1.items() if not k.startswith("_")})
    print(f"figure: {args.plot}")
    print(f"json: {args.json}")
    return 0


def run(args: argparse.Namespace) -> int:
    import numpy as np

    if args.particles < 1:
        raise ParameterError(f"--particles {args.particles} must be >= 1")
    if args.iterations < 1:
        raise ParameterError(f"--iterations {args.iterations} must be >= 1")
    if args.table1:
        return _run_table1(args)
    if args.batch is not None or args.variants is not None or args.logs is not None:
        from tuning.batch import run_cli

        return run_cli(args)
    outputs = output_plan(args)
    from tuning.pso import METHODS
    from tuning.tune import TuningProblem, evaluate, search_space, tune_controller, verify_on_arm
    from twin.plants import get_plant

    if args.optimizer not in METHODS:
        raise ParameterError(f"--optimizer {args.optimizer!r} unknown; valid options: {', '.join(METHODS)}")
    plant = get_plant(args.plant)
    scope = None
    if args.scope is not None:
        from tuning.space import ParamSpace

        scope = ParamSpace.load_yaml(args.scope)
    runs = 2 if args.controller == "fopi" else 1
    bar = Progress(runs * (args.iterations + 1) if args.optimizer == "pso" else 0, f"tune {args.controller}",
                   args.quiet)
    try:
        res = tune_controller(plant, args.controller, step_rpm=args.step, duration=args.duration, dt=args.dt,
                              particles=args.particles, iterations=args.iterations, method=args.optimizer,
                              rng=np.random.default_rng(args.seed), max_overshoot_pct=args.max_overshoot,
                              scope=scope, callback=bar)
    finally:
        bar.close()
    arm = None if args.no_arm else verify_on_arm(res.gains, plant, step_rpm=args.step, duration=args.duration)
    print(result_table(res, arm))
    with outputs.staging() as stage:  # both files or neither
        if args.plot is not None:
            prob = TuningProblem(plant, search_space(res.scope, res.kind), args.step, args.duration, args.dt)
            _, _, _, resp = evaluate(prob, res.gains)
            _plot_single(stage.path("--plot"), res, resp)
        if args.json is not None:
            stage.json("--json", {"format": "tune/1", **res.as_dict(), "arm_verification": arm, "seed": args.seed,
                                  "step_rpm": args.step, "duration": args.duration, "dt": args.dt})
    if args.plot is not None:
        print(f"figure: {args.plot}")
    if args.json is not None:
        print(f"json: {args.json}")
    return 0
