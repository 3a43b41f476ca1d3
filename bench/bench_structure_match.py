"""Benchmark: matching on drivezoo effect-free logs: per parameter error, method, 95 % interval, covered?

On effect-free drivezoo logs (an independent simulator; answers.json is read HERE only, to
score, never by the product), ``tuning.match.match_log`` (``auto``: equation error first,
then the closed-loop replay, issue 16 part 2) runs on each log as written (its declared
``controller.structure`` / ``u_max`` replayed) from the datasheet values and, with
``--scale 10``, from nominal values 10x off (R, L, J, B all multiplied). With
``--ignoring`` it also runs on the same log with the structure block and u_max removed
(the textbook cascade) and says whether the structure check named a structure.

Prints per log and parameter: truth, matched value, relative error, the method that gave
it, the 95 % interval and whether it covers the truth; then the totals per parameter
(median |error|, share within the issue's tolerance, coverage) over the logs WITH u_q and
i_q (the issue's figures) and over all logs.

    /work/shared/tools/drivezoo /tmp/dz --seed 2027 --labels none --per-label 6
    PYTHONPATH=. python bench/bench_structure_match.py /tmp/dz [--scale 10] [--ignoring]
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
TOL = {"R": 0.02, "L": 0.02, "J": 0.02, "B": 0.20}
"""The issue's accuracy bars (relative)."""


def _ignoring(log):
    """The same log with its declared structure removed (what the replay saw before)."""
    meta = copy.deepcopy(dict(log.meta))
    meta["controller"].pop("structure", None)
    meta["controller"].pop("u_max", None)
    return dataclasses.replace(log, meta=meta)


def _row(name, p, truth, res):
    v, ci = res.params.get(p), res.ci95.get(p)
    if v is None:
        return None, f"{name:16s} {p:3s} {truth:11.4g} {'-':>11s}", False
    e = v / truth - 1.0
    cov = ci is not None and ci[0] <= truth <= ci[1]
    ci_s = "not identified" if ci is None else f"[{ci[0]:.4g}, {ci[1]:.4g}]"
    return e, (f"{name:16s} {p:3s} {truth:11.4g} {v:11.4g} {100 * e:+7.2f}% {res.methods.get(p, res.method):15s} "
               f"{ci_s:25s} {'yes' if cov else 'NO'}"), cov


def _totals(rows, what):
    print(f"\n{what}:")
    n_all = n_cov = 0
    for p in PARAMS:
        e = [abs(r[0]) for r in rows[p] if r[0] is not None]
        cov = sum(bool(r[1]) for r in rows[p])
        n_all += len(rows[p])
        n_cov += cov
        if not e:
            print(f"  {p}: no logs")
            continue
        within = sum(x <= TOL[p] for x in e)
        print(f"  {p}: {len(e)} logs, median |err| {100 * np.median(e):6.2f} %, max {100 * np.max(e):6.1f} %, "
              f"within {100 * TOL[p]:.0f} %: {within}/{len(e)}, 95 % interval covers: {cov}/{len(rows[p])}")
    if n_all:
        print(f"  coverage over all parameters: {n_cov}/{n_all} = {100 * n_cov / n_all:.1f} %")


def main(argv=None) -> int:
    """Run the matching on every log of a drivezoo folder (or several); print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--particles", type=int, default=40)
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--limit", type=int, default=None, help="at most this many logs per folder")
    ap.add_argument("--scale", type=float, default=None, help="start from R, L, J, B = this x the truth")
    ap.add_argument("--ignoring", action="store_true", help="also match with the declared structure removed")
    args = ap.parse_args(argv)
    rows = {"uq": {p: [] for p in PARAMS}, "all": {p: [] for p in PARAMS}}
    print(f"{'log':16s} {'par':3s} {'truth':>11s} {'matched':>11s} {'err':>8s} {'method':15s} "
          f"{'95 % interval':25s} covered")
    for folder in map(Path, args.folders):
        answers = json.loads((folder / "answers.json").read_text())
        for name in sorted(answers)[: args.limit]:
            truth = answers[name]["truth"]
            log = read_axis_log(folder / f"{name}.csv")
            nominal = None if args.scale is None else {p: args.scale * truth[p] for p in PARAMS}
            t0 = time.perf_counter()
            res = match_log(log, rng=np.random.default_rng(0), nominal=nominal, particles=args.particles,
                            iterations=args.iterations)
            wall = time.perf_counter() - t0
            full = "u_q" in log.columns and "i_q" in log.columns
            for p in PARAMS:
                e, line, cov = _row(name, p, truth[p], res)
                print(line)
                for key in ("uq", "all") if full else ("all",):
                    rows[key][p].append((e, cov))
            checks = [n for n in res.notes if n.startswith("structure check")]
            print(f"{'':16s} {folder.name} {answers[name]['log_rate_hz']} Hz log, "
                  f"{'u_q, i_q' if full else 'no u_q'}; {wall:.1f} s; "
                  f"declared {json.dumps(log.meta['controller'].get('structure', {}))}")
            for n in checks:
                print(f"{'':16s} {n[:160]}")
            if args.ignoring and log.meta["controller"].get("structure"):
                ign = match_log(_ignoring(log), rng=np.random.default_rng(0), particles=args.particles,
                                iterations=args.iterations)
                named = [n for n in ign.notes if n.startswith("structure check")]
                print(f"{'':16s} ignoring the declaration: {named[-1][:160] if named else 'no structure note'}")
    _totals(rows["uq"], "logs with u_q and i_q (the issue's figures)")
    _totals(rows["all"], "all logs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
