"""Benchmark: closed-loop matching with the declared drive structure vs ignoring it (drivezoo).

On effect-free drivezoo logs (an independent simulator; answers.json is read HERE only, to
score, never by the product), ``tuning.match.match_log(method="closed_loop")`` runs twice
per log: on the log as written (its ``controller.structure`` / ``u_max`` replayed) and on
the same log with the structure block and u_max removed (the textbook cascade). Prints
R, L, J, B: truth, matched with structure, matched ignoring it, and the relative errors.

    /work/shared/tools/drivezoo /tmp/dz --seed 1234 --labels none --per-label 6
    PYTHONPATH=. python bench/bench_structure_match.py /tmp/dz [--particles 40 --iterations 50]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from tuning.match import match_log
from twin.axislog import read_axis_log

PARAMS = ("R", "L", "J", "B")


def _ignoring(log):
    """The same log with its declared structure removed (what the replay saw before)."""
    meta = copy.deepcopy(dict(log.meta))
    meta["controller"].pop("structure", None)
    meta["controller"].pop("u_max", None)
    return dataclasses.replace(log, meta=meta)


def main(argv=None) -> int:
    """Run the comparison on every log of a drivezoo folder; print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--particles", type=int, default=40)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--limit", type=int, default=None)
    args = ap.parse_args(argv)
    folder = Path(args.folder)
    answers = json.loads((folder / "answers.json").read_text())
    names = sorted(answers)[: args.limit]
    err = {"with": {p: [] for p in PARAMS}, "without": {p: [] for p in PARAMS}}
    print(f"{'log':16s} {'par':3s} {'truth':>11s} {'with struct':>11s} {'err':>8s} {'ignoring':>11s} {'err':>8s}")
    for name in names:
        truth = answers[name]["truth"]
        log = read_axis_log(folder / f"{name}.csv")
        declared = json.dumps(log.meta["controller"].get("structure", {}))
        t0 = time.perf_counter()
        res = {k: match_log(lg, method="closed_loop", params=PARAMS, rng=np.random.default_rng(0),
                            particles=args.particles, iterations=args.iterations)
               for k, lg in (("with", log), ("without", _ignoring(log)))}
        wall = time.perf_counter() - t0
        for p in PARAMS:
            row = [f"{name:16s} {p:3s} {truth[p]:11.4g}"]
            for k in ("with", "without"):
                v = res[k].params[p]
                e = v / truth[p] - 1.0
                err[k][p].append(abs(e))
                row.append(f"{v:11.4g} {100 * e:+7.1f}%")
            print(" ".join(row))
        print(f"{'':16s} declared {declared}  ({wall:.1f} s for both)")
    print("\nmedian |error| over", len(names), "logs:")
    for p in PARAMS:
        print(f"  {p}: with structure {100 * np.median(err['with'][p]):6.2f} %   "
              f"ignoring it {100 * np.median(err['without'][p]):6.2f} %   "
              f"(max {100 * np.max(err['with'][p]):.1f} % / {100 * np.max(err['without'][p]):.1f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
