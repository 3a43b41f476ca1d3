"""``servotwin match LOG.csv``: identify the twin's drive parameters from an axis log.

Prints the matched parameters with their 95 % intervals, the method that gave each
(equation error or the closed-loop replay) and the train / held-out gap
(a table that fits 80 columns; a progress bar while the PSO runs). ``--json OUT`` writes
``match/1`` (atomic, no NaN: null + a note), ``--db URL`` stores the result as a
``drive`` parameter set of a new ``recorded`` run. Bad logs exit with status 2 (the
axis-log reader's message).
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

METHOD_LABELS = {"equation_error": "eq-error", "closed_loop": "replay", "inverse": "inverse"}
"""How the table names the method that gave each parameter (``MatchResult.methods``)."""
PRESETS = {"coulomb": "symmetric Coulomb friction Fc sign(v) (inverse way; EMPS-style)"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    from tuning.windows import MAX_ROWS

    parser.add_argument("log", help="axis log (NAME.csv with NAME.json beside it); a log of more than "
                        f"{MAX_ROWS:,} samples is matched on its most informative windows (printed; docs/data.md, Big logs)")
    parser.add_argument("--validate", default=None, help="held-out axis log (default: time split)")
    parser.add_argument("--split", type=float, default=0.7, help="training fraction of the time split (default 0.7)")
    parser.add_argument("--method", choices=("auto", "closed_loop", "inverse"), default="auto",
                        help="closed-loop replay (needs the log's controller) or inverse model (default auto)")
    parser.add_argument("--params", default=None,
                        help="comma-separated names to match (default J,B,R,L; paper plants a_e,b_e,a_m,b_m)")
    parser.add_argument("--plant", default=None, help="starting plant name (e.g. paper) for the nominal values")
    parser.add_argument("--extra", action="append", default=[], choices=sorted(PRESETS),
                        help="extra torque term for the inverse way (repeatable)")
    parser.add_argument("--particles", type=int, default=40, help="PSO particles (default 40)")
    parser.add_argument("--iterations", type=int, default=50, help="PSO iterations (default 50, the paper's)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--json", dest="json_out", default=None, help="write the result as match/1 JSON here")
    parser.add_argument("--db", default=None, help="store URL (e.g. sqlite:///servotwin.sqlite) to save the result")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _fmt(v) -> str:
    if v is None:
        return "-"
    return f"{v:.5g}"


def table(result, log_path: str) -> str:
    """The 80-column result table."""
    lines = [f"servotwin match: {Path(log_path).name} ({result.method}, {result.wall_s:.2f} s)"[:80], "-" * 72]
    lines.append(f"{'parameter':<14}{'value':>12}  {'95 % interval':<27}{'nominal':>10}  {'method':<9}")
    for k, v in result.params.items():
        ci = result.ci95.get(k)
        ci_s = "not identified" if ci is None else f"[{_fmt(ci[0])}, {_fmt(ci[1])}]"
        how = METHOD_LABELS.get(result.methods.get(k, result.method), "")
        lines.append(f"{k[:14]:<14}{_fmt(v):>12}  {ci_s[:27]:<27}{_fmt(result.nominal.get(k)):>10}  {how:<9}")
    lines.append("method: eq-error = equation error, replay = closed-loop replay")
    lines.append("-" * 72)
    unit = {"speed": "rad/s", "i_q": "A"}.get(result.channel, "N m or N")
    for name, m in (("train", result.train), ("held-out", result.validation)):
        if m is None:
            lines.append(f"{name:<10} gap: -")
        else:
            lines.append(f"{name:<10} gap on {result.channel}: rms {_fmt(m.get('rms'))} {unit}, "
                         f"nrmse {_fmt(m.get('nrmse'))}")
    for note in result.notes:
        lines += textwrap.wrap("note: " + note, width=80, subsequent_indent="      ")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Match the log, print the table, write / store the result. Returns the exit status."""
    import numpy as np

    from twin.axislog import read_axis_log
    from twin.errors import ParameterError
    from tuning.inverse_model import coulomb_term
    from tuning.match import match_log
    from tuning.progress import ProgressBar

    from twin.outputs import OutputPlan

    outputs = OutputPlan().file("--json", args.json_out).check()  # fail before the work, not after it
    log = read_axis_log(args.log)
    validate = read_axis_log(args.validate) if args.validate else None
    params = tuple(p.strip() for p in args.params.split(",") if p.strip()) if args.params else None
    if args.particles < 1 or args.iterations < 1:
        raise ParameterError("--particles and --iterations must be >= 1")
    extra = [coulomb_term() for name in args.extra if name == "coulomb"]
    progress = ProgressBar(args.iterations, "PSO", args.quiet)
    try:
        result = match_log(log, validate=validate, params=params, method=args.method, plant=args.plant,
                           particles=args.particles, iterations=args.iterations,
                           rng=np.random.default_rng(args.seed), callback=progress, split=args.split, extra=extra)
    finally:
        progress.close()
    print(table(result, args.log))
    with outputs.staging() as stage:  # the JSON is renamed into place only after the store write succeeded
        if args.json_out:
            stage.json("--json", result.as_dict(args.log))
        _store(args, log, result)
    return 0


def _store(args, log, result) -> None:
    if args.db:
        from twin.store import Store

        from tuning.match import save_result

        with Store(args.db) as store:
            run_id = store.create_run(Path(args.log).stem, "recorded", dict(log.meta), provenance=str(args.log))
            pid = save_result(store, run_id, result, str(args.log))
        print(f"stored: run {run_id}, parameter set {pid}")


__all__ = ["add_arguments", "run", "table"]
