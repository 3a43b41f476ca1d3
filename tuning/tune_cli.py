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
- ``--pareto [--objectives overshoot,settling,itae] [--pm-min 45] [--gm-min 8] [--ms-max 1.7]``:
  the Pareto fronts of PI and FOPI (:mod:`tuning.pareto`: NSGA-II, same scope, budget and
  constraints), their hypervolumes and where each family dominates; ``--plot`` draws the
  fronts, ``--json`` writes ``{"format": "tune/1", "mode": "pareto", "pareto": {...}}``;
- ``--inertia-range LO,HI [--inertia-points 5]`` (single or ``--pareto``): tune for the
  worst case over J scaled by the factors (:mod:`tuning.robust`); a single run then prints
  overshoot, settling and margins over the range for the PI and the FOPI side by side;
- ``--batch SPEC.yaml`` or ``--variants payload=0,5,10,20`` / ``--logs FOLDER``: headless
  batch in worker processes (:mod:`tuning.batch`; ``--json`` only, ``--plot`` is refused).

Every output path is checked before the work and all are written together at the end
(:class:`twin.outputs.OutputPlan`).

The JSON of a single run: ``{"gains", "itae", "metrics": {"overshoot_pct", "peak_time_s",
"settling_time_s", "rise_time_s"}, "evaluations", "wall_s", "history", "plant",
"controller", "optimizer", "arm_verification": {...} or null, "analysis": {...}, "margins": {...},
"robust": {...} or null}`` (``analysis``: the tuned gains' frequency analysis,
:meth:`twin.frequency.CascadeAnalysis.as_dict`; ``margins``: the speed loop's PM, GM, Ms of
``tuning.margins``); inf / NaN become null.
"""

from __future__ import annotations

import argparse
import math
import textwrap
from pathlib import Path

from tuning.progress import ProgressBar
from tuning.table1 import TABLE1_PLANTS, plot_table1, table1, table1_text
from twin.errors import ParameterError
from twin.outputs import OutputPlan


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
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
    parser.add_argument("--pareto", action="store_true",
                        help="Pareto fronts of PI and FOPI (NSGA-II; population --particles, --iterations + 1 generations)")
    parser.add_argument("--objectives", default=None, metavar="overshoot,settling,itae",
                        help="--pareto objectives (overshoot, peak, settling, itae)")
    parser.add_argument("--pm-min", type=float, default=45.0, metavar="DEG", help="--pareto: phase margin >= DEG")
    parser.add_argument("--gm-min", type=float, default=8.0, metavar="DB", help="--pareto: gain margin >= DB")
    parser.add_argument("--ms-max", type=float, default=1.7, metavar="MS", help="--pareto: peak sensitivity <= MS")
    parser.add_argument("--inertia-range", default=None, metavar="LO,HI",
                        help="tune for the worst case over J x factors in [LO, HI] (e.g. 0.5,2)")
    parser.add_argument("--inertia-points", type=int, default=5, help="factors in --inertia-range")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


# ----------------------------------------------------------------------------- output

def output_plan(args) -> OutputPlan:
    """``--json`` and ``--plot``, checked now (before the work); written together at the end."""
    return OutputPlan().file("--json", args.json).file("--plot", args.plot).check()


def _fmt(v: float, spec: str) -> str:
    return format(v, spec) if math.isfinite(v) else "inf"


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
    lines += textwrap.wrap(f"stop: {res.message}", 78, initial_indent="  ", subsequent_indent="    ")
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

# ----------------------------------------------------------------------------- run

def _run_table1(args) -> int:
    args.plot = args.plot or Path("table1.png")  # Table 1 always writes its figure and JSON
    args.json = args.json or Path("table1.json")
    outputs = output_plan(args)
    total = len(TABLE1_PLANTS) * 2 * args.iterations
    bar = ProgressBar(total, "table1", args.quiet)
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


def _run_batch(args) -> int:
    """``servotwin tune --batch SPEC.yaml | --variants payload=... | --logs FOLDER``."""
    import yaml

    from tuning.batch import jobs_from_spec, log_jobs, run_batch, summary_table, variant_jobs

    if args.plot is not None:
        raise ParameterError(f"--plot {args.plot}: a batch writes no figure; drop --plot (the batch JSON is --json)")
    outputs = OutputPlan().file("--json", args.json).check()  # before the batch, not after it
    d = {"controller": args.controller, "particles": args.particles, "iterations": args.iterations,
         "seed": args.seed, "method": args.optimizer, "step_rpm": args.step, "duration": args.duration,
         "dt": args.dt, "max_overshoot_pct": args.max_overshoot, "verify_arm": not args.no_arm}
    jobs: list[dict] = []
    if args.batch is not None:
        if not args.batch.is_file():
            raise ParameterError(f"--batch {args.batch}: file not found")
        try:
            spec = yaml.safe_load(args.batch.read_text())
        except yaml.YAMLError as exc:
            raise ParameterError(f"--batch {args.batch}: not valid YAML: {exc}") from None
        jobs += jobs_from_spec(spec, base=args.batch.parent)
    if args.variants is not None:
        key, _, vals = args.variants.partition("=")
        if key.strip() != "payload" or not vals:
            raise ParameterError(f"--variants {args.variants!r}: use payload=0,5,10,20 (kg)")
        try:
            payloads = [float(v) for v in vals.split(",")]
        except ValueError:
            raise ParameterError(f"--variants {args.variants!r}: payloads must be numbers (kg)") from None
        plant = args.plant if args.plant != "paper" else "arm"
        jobs += variant_jobs(payloads, plant=plant, **d)
    if args.logs is not None:
        jobs += log_jobs(args.logs, **d)
    batch = run_batch(jobs, workers=args.workers, progress=not args.quiet)
    print(summary_table(batch))
    with outputs.staging() as stage:
        if args.json is not None:
            stage.json("--json", batch)
    if args.json is not None:
        print(f"json: {args.json}")
    return 0 if all(r["status"] == "ok" for r in batch["results"]) else 1


def _inertia(args):
    from tuning.robust import parse_inertia_range

    if args.inertia_range is None:
        return None
    return parse_inertia_range(args.inertia_range, args.inertia_points)


def _margins_dict(plant, gains) -> dict:
    from tuning.margins import loop_margins

    m = loop_margins(plant, gains.kind, gains.to_vector6())
    fin = [None if not math.isfinite(float(a[0])) else float(a[0]) for a in m]
    return {"loop": "speed", "stable": bool(m.stable[0]), "pm_deg": fin[0], "gm_db": fin[1], "ms": fin[2],
            "note": "tuning.margins (stand-in for the issue-17 analysis module)"
                    + ("" if m.stable[0] else "; the small-signal loop is unstable: no margins")}


def _run_pareto(args) -> int:
    """``servotwin tune --pareto``: PI and FOPI fronts, same scope, budget and constraints."""
    import numpy as np

    from tuning.pareto import Constraints, compare_fronts, pareto_front, pareto_text, parse_objectives, plot_fronts
    from twin.plants import get_plant

    if args.max_overshoot is not None:
        raise ParameterError("--max-overshoot is not used by --pareto (overshoot is an objective); drop it")
    objectives = parse_objectives(args.objectives)
    cons = Constraints(args.pm_min, args.gm_min, args.ms_max)
    inertia = _inertia(args)
    plant = get_plant(args.plant)
    scope = None
    if args.scope is not None:
        from tuning.space import ParamSpace

        scope = ParamSpace.load_yaml(args.scope)
    outputs = output_plan(args)
    bar = ProgressBar(2 * args.iterations, "pareto", args.quiet)
    fronts = {}
    try:
        for kind in ("pi", "fopi"):
            fronts[kind] = pareto_front(plant, kind, objectives=objectives, constraints=cons, scope=scope,
                                        pop_size=args.particles, generations=args.iterations + 1, seed=args.seed,
                                        step_rpm=args.step, duration=args.duration, dt=args.dt, inertia=inertia,
                                        callback=bar)
    finally:
        bar.close()
    cmp_ = compare_fronts(fronts["pi"], fronts["fopi"])
    print(f"servotwin tune --pareto on {plant.name}: population {args.particles}, {args.iterations + 1} "
          f"generations, seed {args.seed}"[:80])
    print(pareto_text(fronts["pi"], fronts["fopi"], cmp_))
    block = {"objectives": list(objectives), "constraints": cons.as_dict(), "optimizer": "pymoo NSGA-II",
             "budget": {"pop_size": args.particles, "generations": args.iterations + 1,
                        "evaluations_per_family": fronts["pi"].evaluations},
             "inertia_factors": None if inertia is None else list(inertia),
             "fronts": {k: f.as_dict() for k, f in fronts.items()}, "comparison": cmp_}
    with outputs.staging() as stage:
        if args.plot is not None:
            plot_fronts(stage.path("--plot"), fronts["pi"], fronts["fopi"])
        if args.json is not None:
            stage.json("--json", {"format": "tune/1", "mode": "pareto", "plant": plant.name, "seed": args.seed,
                                  "step_rpm": args.step, "duration": args.duration, "dt": args.dt,
                                  "pareto": block})
    if args.plot is not None:
        print(f"figure: {args.plot}")
    if args.json is not None:
        print(f"json: {args.json}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Tune one plant, Table 1 or a batch (module docstring). Returns the exit status."""
    import numpy as np

    if args.particles < 1:
        raise ParameterError(f"--particles {args.particles} must be >= 1")
    if args.iterations < 1:
        raise ParameterError(f"--iterations {args.iterations} must be >= 1")
    if args.table1:
        if args.pareto or args.inertia_range is not None:
            raise ParameterError("--table1 makes its own fronts on the nominal plants; drop --pareto / --inertia-range")
        return _run_table1(args)
    batch = args.batch is not None or args.variants is not None or args.logs is not None
    if batch and (args.pareto or args.inertia_range is not None):
        raise ParameterError("--batch / --variants / --logs tune one controller per job; drop --pareto / --inertia-range")
    if args.pareto:
        return _run_pareto(args)
    if batch:
        return _run_batch(args)
    inertia = _inertia(args)
    outputs = output_plan(args)
    from tuning.pso import METHODS
    from tuning.tune import TuningProblem, evaluate, search_space, tune_controller, verify_on_arm
    from twin.frequency import analyze
    from twin.plants import get_plant

    if args.optimizer not in METHODS:
        raise ParameterError(f"--optimizer {args.optimizer!r} unknown; valid options: {', '.join(METHODS)}")
    plant = get_plant(args.plant)
    scope = None
    if args.scope is not None:
        from tuning.space import ParamSpace

        scope = ParamSpace.load_yaml(args.scope)
    runs = 2 if args.controller == "fopi" else 1
    bar = ProgressBar(runs * (args.iterations + 1) if args.optimizer == "pso" else 0, f"tune {args.controller}",
                   args.quiet)
    try:
        res = tune_controller(plant, args.controller, step_rpm=args.step, duration=args.duration, dt=args.dt,
                              particles=args.particles, iterations=args.iterations, method=args.optimizer,
                              rng=np.random.default_rng(args.seed), max_overshoot_pct=args.max_overshoot,
                              scope=scope, callback=bar, inertia=inertia)
    finally:
        bar.close()
    arm = None if args.no_arm else verify_on_arm(res.gains, plant, step_rpm=args.step, duration=args.duration)
    print(result_table(res, arm))
    margins = _margins_dict(plant, res.gains)
    print(f"  speed loop: PM {margins['pm_deg'] or float('nan'):.1f} deg, GM {margins['gm_db'] or float('nan'):.1f} dB, "
          f"Ms {margins['ms'] or float('nan'):.2f}" if margins["stable"] else "  speed loop: unstable (small signal)")
    robust = None
    if inertia is not None:
        from tuning.sweep import inertia_sweep, sweep_text

        sets = {res.kind.upper(): res.gains}
        if res.seed is not None:
            sets = {"PI": res.seed.gains, "FOPI": res.gains}
        robust = {"inertia_factors": list(inertia), "objective": "worst case over the factors",
                  "sweep": inertia_sweep(plant, sets, inertia, step_rpm=args.step, duration=args.duration, dt=args.dt)}
        print(sweep_text(robust["sweep"]))
    with outputs.staging() as stage:  # both files or neither
        if args.plot is not None:
            prob = TuningProblem(plant, search_space(res.scope, res.kind), args.step, args.duration, args.dt)
            _, _, _, resp = evaluate(prob, res.gains)
            _plot_single(stage.path("--plot"), res, resp)
        if args.json is not None:
            stage.json("--json", {"format": "tune/1", **res.as_dict(), "arm_verification": arm, "seed": args.seed,
                                  "step_rpm": args.step, "duration": args.duration, "dt": args.dt,
                                  "analysis": analyze(plant, res.gains, args.dt).as_dict(),
                                  "margins": margins, "robust": robust})
    if args.plot is not None:
        print(f"figure: {args.plot}")
    if args.json is not None:
        print(f"json: {args.json}")
    return 0
