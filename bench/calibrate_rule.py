"""Calibration of the significance rule: false alarms on effect-free logs of two generators.

Diagnoses effect-free logs (label ``none``) of the project's own benchmark
(``bench/gap_benchmark.py``: ``make_log``, one generator per (seed, label, index)) and of
drivezoo (``../shared/tools/drivezoo --labels none``), one row per log: what was selected
(a false alarm when anything is) and each first-round candidate's judged held-out
reduction, p-value and verdict. With ``--effects`` it also scores top-1 on effect logs
(own benchmark: the hidden label; drivezoo: any of the log's true effects).

Run: ``nice -n 10 python bench/calibrate_rule.py --own-seeds 7,47,83 --zoo-seeds 2027,3001
[--per-seed 1] [--effects] [--json OUT]``. Only development seeds (the evaluation seeds of
docs/diagnosis.md are for the lead's final table).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/calibrate_rule.py``
    sys.path.insert(0, str(REPO_ROOT))

from bench.eval_sources import generate_zoo  # noqa: E402
from bench.gap_benchmark import LABELS, UnstableError, log_rng, make_log  # noqa: E402


def _row(d) -> dict:
    """What one diagnosis says about its first round."""
    return {"selected": list(d.selected),
            "candidates": [{"effect": c.effect, "strength": c.strength, "p": c.p_value,
                            "significant": bool(c.significant), "reason": c.reason} for c in d.candidates]}


def own_row(seed: int, label: str, index: int) -> dict:
    """Diagnose one own-benchmark log (as ``gap_benchmark.diagnose_one``)."""
    from tuning.diagnose import diagnose
    from twin.errors import DataError

    rng = log_rng(seed, label, index)
    for _attempt in range(5):
        try:
            log = make_log(label, rng)
            break
        except UnstableError:
            continue
    t0 = time.perf_counter()
    try:
        d = diagnose(log, None, rng=np.random.default_rng([seed, LABELS.index(label), index, 1]))
    except DataError as exc:
        return {"source": "own", "seed": seed, "label": label, "truth": [label], "refused": str(exc)}
    return {"source": "own", "seed": seed, "label": label, "truth": [] if label == "none" else [label],
            "index": index, "wall_s": time.perf_counter() - t0, **_row(d)}


def zoo_rows(seed: int, per_seed: int, labels: tuple, out: Path) -> list[dict]:
    """Generate and diagnose drivezoo logs of ``labels`` at ``seed``."""
    from tuning.diagnose import diagnose
    from twin.axislog import read_axis_log
    from twin.errors import DataError, LogFormatError

    folder = out / f"zoo{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    answers = generate_zoo(folder, seed, per_seed, labels)
    rows = []
    for name in sorted(answers):
        a = answers[name]
        t0 = time.perf_counter()
        row = {"source": "zoo", "seed": seed, "name": name, "label": a["effect"], "truth": list(a["effects"])}
        try:
            d = diagnose(read_axis_log(folder / f"{name}.csv"), None, rng=np.random.default_rng(0))
            row.update(_row(d), wall_s=time.perf_counter() - t0)
        except (DataError, LogFormatError) as exc:
            row["refused"] = str(exc)
        rows.append(row)
        print(_line(row), flush=True)
    return rows


def _line(r: dict) -> str:
    if r.get("refused"):
        return f"{r['source']} {r['seed']} {r['label']:<18} refused: {r['refused'][:60]}"
    top = r["selected"][0] if r["selected"] else "none"
    cands = " ".join(f"{c['effect'][:5]}:{100 * (c['strength'] or 0):.0f}"
                     f"{'*' if c['significant'] else ''}(p{c['p'] if c['p'] is None else format(c['p'], '.1g')})"
                     for c in r["candidates"])
    return f"{r['source']} {r['seed']} {r['label']:<18} -> {top:<18} {cands}"


def summary(rows: list[dict]) -> str:
    """False alarms and top-1 per source."""
    out = []
    for src in ("own", "zoo"):
        rs = [r for r in rows if r["source"] == src]
        none = [r for r in rs if r["label"] == "none"]
        eff = [r for r in rs if r["label"] != "none"]
        fa = sum(bool(r.get("selected")) for r in none)
        hit = sum(bool(r.get("selected")) and r["selected"][0] in r["truth"] for r in eff)
        out.append(f"{src}: false alarms {fa}/{len(none)}" + (f", top-1 {hit}/{len(eff)}" if eff else ""))
    return "; ".join(out)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--own-seeds", default="7,47,83,2001,2002,2003,2004,2005,2006")
    ap.add_argument("--zoo-seeds", default="2027,2028,2029,3001,3002,3003,3004,3005,3006,3007,3008,3009")
    ap.add_argument("--per-seed", type=int, default=1, help="logs per label and seed")
    ap.add_argument("--effects", action="store_true", help="also the effect labels (top-1)")
    ap.add_argument("--json", dest="json_out")
    a = ap.parse_args(argv)
    own = [int(s) for s in a.own_seeds.split(",") if s]
    zoo = [int(s) for s in a.zoo_seeds.split(",") if s]
    if any(s >= 9300 for s in own) or any(s >= 6000 for s in zoo):
        print("calibrate_rule: evaluation seeds (own >= 9300, drivezoo >= 6000) are not for calibration",
              file=sys.stderr)
        sys.exit(2)
    labels = LABELS if a.effects else ("none",)
    rows = []
    for s in own:
        for lab in labels:
            for i in range(a.per_seed):
                r = own_row(s, lab, i)
                rows.append(r)
                print(_line(r), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for s in zoo:
            rows += zoo_rows(s, a.per_seed, labels, Path(tmp))
    print(summary(rows))
    if a.json_out:
        Path(a.json_out).write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
