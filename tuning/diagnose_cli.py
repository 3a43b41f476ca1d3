"""``servotwin diagnose LOG.csv [--validate OTHER.csv] [--json OUT] [--plots DIR] [--seed S]``.

Where the sim-to-real gap of an axis log lies, which unmodelled effect causes it and how
far it shrinks once added, on held-out data (see :mod:`tuning.diagnose`). Prints a short
table (80 columns); ``--json`` writes ``gap-diagnosis/1``; ``--plots`` writes PNGs. Both
outputs are checked before the work and written at the end, both or neither
(:class:`twin.outputs.OutputPlan`). A log that lacks what a diagnosis needs exits 2 with a message saying what.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    from tuning.windows import MAX_ROWS

    parser.add_argument("log", help="axis log (NAME.csv with NAME.json beside it, axis-log/1); a log of more than "
                        f"{MAX_ROWS:,} samples is diagnosed on its most informative windows (printed; docs/data.md, "
                        "Big logs)")
    parser.add_argument("--validate", metavar="OTHER.csv", default=None,
                        help="held-out log of the same axis (default: hold out the end of LOG)")
    parser.add_argument("--holdout", type=float, default=0.3,
                        help="held-out fraction of LOG when no --validate is given (default 0.3)")
    parser.add_argument("--json", metavar="OUT.json", default=None, help="write the gap-diagnosis/1 report")
    parser.add_argument("--plots", metavar="DIR", default=None, help="write PNG plots into DIR (created if new; its parent must exist)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the PSO stages (default 0)")
    parser.add_argument("--effects", default=None,
                        help="comma-separated subset of effects to try (default: all eight)")


def run(args: argparse.Namespace) -> int:
    """Diagnose the log, print the summary, write the requested files. Returns the exit status."""
    import numpy as np

    from tuning.diagnose import EFFECT_NAMES, diagnose, format_summary, write_plots
    from twin.axislog import read_axis_log
    from twin.errors import ParameterError

    from twin.outputs import OutputPlan

    # both outputs are checked before the work and written at the end, both or neither
    outputs = OutputPlan().file("--json", args.json).folder("--plots", args.plots).check()
    log = read_axis_log(args.log)
    other = read_axis_log(args.validate) if args.validate else None
    effects = EFFECT_NAMES
    if args.effects:
        effects = tuple(e.strip() for e in args.effects.split(",") if e.strip())
        bad = [e for e in effects if e not in EFFECT_NAMES]
        if bad:
            raise ParameterError(f"--effects: unknown {', '.join(bad)}; valid options: {', '.join(EFFECT_NAMES)}")
    diag = diagnose(log, other, rng=np.random.default_rng(args.seed), candidates=effects, holdout=args.holdout)
    print(format_summary(diag))
    with outputs.staging() as stage:
        if args.json:
            stage.json("--json", diag.as_dict())
        names = [p.name for p in write_plots(diag, stage.path("--plots"))] if args.plots else []
    if args.json:
        print(f"report: {args.json}")
    for name in names:
        print(f"plot: {Path(args.plots) / name}")
    return 0
