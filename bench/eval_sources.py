"""Evaluation on three sources side by side: the own benchmark, drivezoo, the real data.

A measured baseline of the diagnosis and of behavioral matching (issue 16, part 5), with
nothing of either changed:

(a) the project's own benchmark (``bench/gap_benchmark.py``: its ``diagnose_one`` and
    ``score``), at an evaluation seed (not 7, 47, 83, the development seeds);
(b) drivezoo (``../shared/tools/drivezoo``, an independent simulator) at a seed nobody
    develops on, scored with its ``answers.json``: top-1 = the first selected effect is
    one of the log's true effects; recall = share of all true effects selected; false
    alarms = effect-free logs with any selection; top-1 also on the logs whose most
    visible true effect has ``visibility`` >= ``--vis-min``;
(c) EMPS (fit on DATA_EMPS, validated on DATA_EMPS_PULSES) and KUKA KR300 axes 1-3
    (trajectory A, time split): what is selected, the held-out reduction.
Plus matching on drivezoo effect-free logs that carry ``u_q`` and ``i_q``: per parameter
R, L, J, B the median |relative error| against the truth, the share within 2 % (20 % for
B) and the share of 95 % intervals that cover the truth, for ``servotwin match``'s
default method (``auto``) and ``--method inverse``.

A log the diagnosis refuses (DataError, LogFormatError) is a row "refused" with its reason.

Run: ``nice -n 10 python bench/eval_sources.py [--per-label 3] [--per-effect 2]
[--seed-own 9201] [--seed-zoo 5101] [--jobs 2] [--json OUT] [--out DIR]``. The defaults
(27 drivezoo logs, 18 own, 3 matched logs x 2 methods, EMPS, KUKA 1-3) took 364 s wall with
``--jobs 2`` on 2 shared cores (load 4-5); each log depends only on (seed, label, index),
so a smaller run's logs are a subset of a larger one's, with the same answers.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:  # run as ``python bench/eval_sources.py``
    sys.path.insert(0, str(REPO_ROOT))

from bench.gap_benchmark import LABELS, diagnose_one, score  # noqa: E402

DEV_SEEDS = (7, 47, 83)
MATCH_PARAMS = ("R", "L", "J", "B")
MATCH_TOL = {"R": 0.02, "L": 0.02, "J": 0.02, "B": 0.20}  # issue 16's "must hold" figures
MATCH_METHODS = ("auto", "inverse")


def drivezoo_path() -> Path:
    """The drivezoo executable: ``$DRIVEZOO``, else ``../shared/tools/drivezoo`` beside the checkout."""
    return Path(os.environ.get("DRIVEZOO", REPO_ROOT.parent / "shared" / "tools" / "drivezoo"))


def shared_data_path() -> Path:
    """The real data: ``$SERVOTWIN_SHARED_DATA``, else ``../shared/data`` beside the checkout."""
    return Path(os.environ.get("SERVOTWIN_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))


def generate_zoo(out: Path, seed: int, per_label: int, labels: tuple[str, ...] = LABELS) -> dict:
    """Write drivezoo logs into ``out`` and return its answers.json (name -> answer)."""
    cmd = [sys.executable, str(drivezoo_path()), str(out), "--seed", str(seed), "--per-label", str(per_label),
           "--labels", ",".join(labels)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "answers.json").read_text())


def zoo_answers(zoo_dir: Path, args) -> dict:
    """Generate the run's drivezoo logs: ``--per-label`` of each effect label and ``--none-per-label``
    effect-free ones (in a subfolder when the counts differ; each answer then names its folder
    as ``_dir``). Returns name -> answer."""
    effects = tuple(x for x in args.labels if x != "none")
    with_none = "none" in args.labels
    if not with_none or args.none_per_label == args.per_label:
        return generate_zoo(zoo_dir, args.seed_zoo, args.per_label, args.labels) if args.per_label > 0 else {}
    answers = generate_zoo(zoo_dir, args.seed_zoo, args.per_label, effects) if effects and args.per_label else {}
    if args.none_per_label > 0:
        none_dir = zoo_dir / "none"
        none_dir.mkdir(exist_ok=True)
        answers.update({n: {**a, "_dir": str(none_dir)}
                        for n, a in generate_zoo(none_dir, args.seed_zoo, args.none_per_label, ("none",)).items()})
    return answers


# ----------------------------------------------------------------------------- workers


def zoo_diagnose(path: str) -> dict:
    """Diagnose one drivezoo log (the CLI's defaults: time split, all effects, seed 0)."""
    from tuning.diagnose import diagnose
    from twin.axislog import read_axis_log
    from twin.errors import DataError, LogFormatError

    name = Path(path).stem
    t0 = time.perf_counter()
    try:
        d = diagnose(read_axis_log(path), None, rng=np.random.default_rng(0))
    except (DataError, LogFormatError) as exc:
        return {"name": name, "selected": None, "refused": str(exc), "wall_s": time.perf_counter() - t0}
    return {"name": name, "selected": list(d.selected), "refused": None, "final_reduction": d.final["reduction"],
            "first_round": {c.effect: c.strength for c in d.candidates}, "wall_s": time.perf_counter() - t0}


def zoo_match(path: str, method: str) -> dict:
    """``servotwin match`` on one drivezoo log (the CLI's defaults, seed 0): params and 95 % intervals."""
    from tuning.match import match_log
    from twin.axislog import read_axis_log
    from twin.errors import TwinError

    t0 = time.perf_counter()
    try:
        r = match_log(read_axis_log(path), method=method, rng=np.random.default_rng(0))
    except TwinError as exc:
        return {"name": Path(path).stem, "method": method, "refused": str(exc)}
    return {"name": Path(path).stem, "method": method, "used": r.method, "refused": None,
            "params": {k: r.params.get(k) for k in MATCH_PARAMS},
            "ci95": {k: (list(r.ci95[k]) if r.ci95.get(k) is not None else None) for k in MATCH_PARAMS},
            "wall_s": time.perf_counter() - t0}


def real_diagnose(which: str) -> dict:
    """EMPS (``emps``: fit DATA_EMPS, validate on DATA_EMPS_PULSES) or KUKA axis k (``kuka1``..``kuka3``:
    trajectory A, the last 30 % held out), all candidates, seed 0."""
    from tuning.diagnose import diagnose
    from twin.errors import DataError, LogFormatError
    from twin.importers import emps_log, kuka_logs

    data = shared_data_path()
    t0 = time.perf_counter()
    try:
        if which == "emps":
            d = diagnose(emps_log(data / "emps" / "DATA_EMPS.mat"), emps_log(data / "emps" / "DATA_EMPS_PULSES.mat"),
                         rng=np.random.default_rng(0))
        else:
            log = kuka_logs(data / "kuka_kr300" / "recorded_FF_A_08ms.mat")[int(which[-1]) - 1]
            d = diagnose(log, None, rng=np.random.default_rng(0))
    except (DataError, LogFormatError, OSError) as exc:
        return {"source": which, "selected": None, "refused": str(exc)}
    first = {c.effect: c.strength for c in d.candidates}
    return {"source": which, "selected": list(d.selected), "refused": None, "final_reduction": d.final["reduction"],
            "first_round": first, "coulomb_first_round": first.get("coulomb_friction"),
            "wall_s": time.perf_counter() - t0}


def own_one(job: tuple[int, str, int]) -> dict:
    """One log of the own benchmark (``gap_benchmark.diagnose_one``)."""
    (lab, top, red), line = diagnose_one(job)
    return {"label": lab, "top1": top, "reduction": red, "line": line.strip()}


def _call(task: tuple) -> tuple[str, dict]:
    kind, args = task
    fn = {"own": own_one, "zoo": zoo_diagnose, "match": zoo_match, "real": real_diagnose}[kind]
    return kind, fn(*args)


def run_tasks(tasks: list[tuple], jobs: int, quiet: bool = False, partial: str | None = None) -> dict[str, list[dict]]:
    """Run ``(kind, args)`` tasks in ``jobs`` processes; results by kind.

    Progress: a bar on a terminal, else a line on stderr at every 5 % (a long run in the
    background shows where it is). ``partial``: each finished result is appended to this JSON
    lines file as it comes (``{"kind", "result"}``), so a run that dies keeps what it did."""
    from tuning.progress import ProgressBar

    out: dict[str, list[dict]] = {"own": [], "zoo": [], "match": [], "real": []}
    bar = ProgressBar(len(tasks), "eval sources", quiet=quiet, leave=True)
    plain = not quiet and not sys.stderr.isatty()
    step, t0 = max(1, len(tasks) // 20), time.perf_counter()
    sink = open(partial, "a", encoding="utf-8") if partial else None

    def done(kind: str, res: dict) -> None:
        out[kind].append(res)
        bar.update()
        if sink is not None:
            sink.write(json.dumps({"kind": kind, "result": res}, default=str) + "\n")
            sink.flush()
        n = sum(len(v) for v in out.values())
        if plain and (n % step == 0 or n == len(tasks)):
            print(f"eval sources: {n}/{len(tasks)} done, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    try:
        if jobs <= 1:
            for t in tasks:
                done(*_call(t))
        else:
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(jobs) as pool:
                futs = [pool.submit(_call, t) for t in tasks]
                for f in as_completed(futs):
                    done(*f.result())
    finally:
        bar.close()
        if sink is not None:
            sink.close()
    return out


# ----------------------------------------------------------------------------- scoring


def score_zoo(answers: dict, outcomes: list[dict], vis_min: float = 0.05) -> dict:
    """Score drivezoo diagnoses against answers.json.

    Args:
        answers: name -> answer (``effects``: true effects, first = the label; ``visibility``).
        outcomes: per log ``{"name", "selected": list or None (refused), "refused": reason or None}``.
        vis_min: Visibility level of the restricted top-1 (a log counts there when its most
            visible true effect reaches it).

    Returns:
        ``per_label``: label -> n, hits (top-1), top1, found / true (recall), refused, vis_n,
        vis_hits, named (what was named instead on a miss: Counter as dict; ``none``, ``refused``);
        ``totals``: the same over effect logs, plus false_alarms / n_none over effect-free logs.
    """
    rows: dict[str, dict] = {}
    for o in outcomes:
        ans = answers[o["name"]]
        true = list(ans["effects"])
        lab = true[0] if true else "none"
        r = rows.setdefault(lab, {"n": 0, "hits": 0, "found": 0, "true": 0, "refused": 0, "vis_n": 0,
                                  "vis_hits": 0, "false_alarms": 0, "named": Counter()})
        r["n"] += 1
        sel = o.get("selected")
        if sel is None:
            r["refused"] += 1
        sel = sel or []
        if not true:
            if sel:
                r["false_alarms"] += 1
                r["named"][sel[0]] += 1
            continue
        hit = bool(sel) and sel[0] in true
        r["hits"] += hit
        r["true"] += len(true)
        r["found"] += len(set(sel) & set(true))
        vis = max((ans.get("visibility") or {}).get(e) or 0.0 for e in true)
        if vis >= vis_min:
            r["vis_n"] += 1
            r["vis_hits"] += hit
        if not hit:
            r["named"]["refused" if o.get("selected") is None else (sel[0] if sel else "none")] += 1
    eff = [r for lab, r in rows.items() if lab != "none"]
    tot = {k: sum(r[k] for r in eff) for k in ("n", "hits", "found", "true", "refused", "vis_n", "vis_hits")}
    none = rows.get("none", {"n": 0, "false_alarms": 0, "refused": 0})
    tot.update(false_alarms=none["false_alarms"], n_none=none["n"], refused_none=none["refused"],
               top1=tot["hits"] / tot["n"] if tot["n"] else None,
               recall=tot["found"] / tot["true"] if tot["true"] else None,
               vis_top1=tot["vis_hits"] / tot["vis_n"] if tot["vis_n"] else None, vis_min=vis_min)
    for r in rows.values():
        r["top1"] = r["hits"] / r["n"] if r["n"] else None
        r["recall"] = r["found"] / r["true"] if r["true"] else None
        r["named"] = dict(r["named"].most_common())
    return {"per_label": {lab: rows[lab] for lab in LABELS if lab in rows}, "totals": tot}


def score_own(results: list[dict]) -> dict:
    """The own benchmark's ``score`` plus, per label, what a miss named instead."""
    s = score([(r["label"], r["top1"], r["reduction"]) for r in results])
    for lab, row in s["per_effect"].items():
        miss = Counter(r["top1"] for r in results if r["label"] == lab and r["top1"] != lab)
        if lab == "none":
            miss.pop("refused", None)
        row["hits"] = round(row["top1"] * row["n"])
        row["named"] = dict(miss.most_common())
    s["refused_lines"] = [r["line"] for r in results if r["top1"] == "refused"]
    return s


def score_match(answers: dict, results: list[dict]) -> dict:
    """Matching against the truth, per method and parameter.

    Args:
        answers: name -> answer (``truth``: R, L, J, B; J_m + J_l when J is absent).
        results: per log and method ``{"name", "method", "params", "ci95", "refused"}``.

    Returns:
        method -> {"n", "refused", param -> {"n", "median_abs_err", "within", "tol", "covered", "ci_n"}}:
        ``within`` / ``covered`` are shares of the logs where the parameter was identified
        (``n``); an interval missing counts as not covering.
    """
    out: dict[str, dict] = {}
    for m in sorted({r["method"] for r in results}, key=lambda m: (m != "auto", m)):
        rows = [r for r in results if r["method"] == m]
        ok = [r for r in rows if not r.get("refused")]
        table: dict = {"n": len(rows), "refused": len(rows) - len(ok)}
        for p in MATCH_PARAMS:
            errs, cov = [], []
            for r in ok:
                truth = answers[r["name"]]["truth"]
                tv = truth.get(p)
                if tv is None and p == "J" and "J_m" in truth:
                    tv = truth["J_m"] + truth.get("J_l", 0.0)
                est = (r.get("params") or {}).get(p)
                if tv is None or est is None or not math.isfinite(est):
                    continue
                errs.append(abs(est / tv - 1.0))
                ci = (r.get("ci95") or {}).get(p)
                cov.append(ci is not None and None not in ci and ci[0] <= tv <= ci[1])
            table[p] = {"n": len(errs), "tol": MATCH_TOL[p],
                        "median_abs_err": float(np.median(errs)) if errs else None,
                        "within": float(np.mean([e <= MATCH_TOL[p] for e in errs])) if errs else None,
                        "covered": float(np.mean(cov)) if cov else None}
        out[m] = table
    return out


# ----------------------------------------------------------------------------- table


def _frac(a: int, b: int) -> str:
    return f"{a}/{b}" if b else "-"


def _named(d: dict, width: int) -> str:
    s = ", ".join(f"{k} {v}" for k, v in d.items())
    return s if len(s) <= width else s[:width - 1] + "~"


def format_table(own: dict | None, zoo: dict | None, real: list[dict], match: dict | None, vis_min: float) -> str:
    """The side-by-side table (fits 100 columns)."""
    lines = [f"{'label':<18}{'own top-1':>10}{'zoo top-1':>10}{'recall':>8}{f'vis>={vis_min:.0%}':>9}"
             f"{'ref.':>5}  named instead (own | zoo)", "-" * 99]
    op = (own or {}).get("per_effect", {})
    zp = (zoo or {}).get("per_label", {})
    for lab in LABELS:
        o, z = op.get(lab), zp.get(lab)
        if o is None and z is None:
            continue
        if lab == "none":
            cells = (_frac(own["false_alarms_none"], o["n"]) if o else "-",
                     _frac(z["false_alarms"], z["n"]) if z else "-", "", "", str(z["refused"]) if z else "-")
            name = "none (false al.)"
        else:
            cells = (_frac(o["hits"], o["n"]) if o else "-", _frac(z["hits"], z["n"]) if z else "-",
                     _frac(z["found"], z["true"]) if z else "-", _frac(z["vis_hits"], z["vis_n"]) if z else "-",
                     str(z["refused"]) if z else "-")
            name = lab
        miss = (_named(o["named"], 20) or "-") if o else "-"
        zmiss = (_named(z["named"], 34 - len(miss)) or "-") if z else "-"
        lines.append(f"{name:<18}{cells[0]:>10}{cells[1]:>10}{cells[2]:>8}{cells[3]:>9}{cells[4]:>5}  "
                     f"{miss} | {zmiss}")
    lines.append("-" * 99)
    t = (zoo or {}).get("totals", {})
    own_hits = sum(r["hits"] for k, r in op.items() if k != "none")
    own_n = sum(r["n"] for k, r in op.items() if k != "none")
    lines.append(f"{'total (effects)':<18}{_frac(own_hits, own_n):>10}{_frac(t.get('hits', 0), t.get('n', 0)):>10}"
                 f"{_frac(t.get('found', 0), t.get('true', 0)):>8}"
                 f"{_frac(t.get('vis_hits', 0), t.get('vis_n', 0)):>9}{t.get('refused', 0):>5}")

    def pct(x):
        return "-" if x is None else f"{100 * x:.1f} %"

    lines.append(f"{'  in %':<18}{pct(own_hits / own_n if own_n else None):>10}{pct(t.get('top1')):>10}"
                 f"{pct(t.get('recall')):>8}{pct(t.get('vis_top1')):>9}")
    if real:
        lines += ["", f"{'real data':<10}{'selected (in order)':<48}{'1st-round Coulomb':>18}{'final':>9}",
                  "-" * 99]
        for r in sorted(real, key=lambda r: r["source"]):
            if r.get("refused"):
                lines.append(f"{r['source']:<10}refused: {r['refused'][:80]}")
                continue
            lines.append(f"{r['source']:<10}{', '.join(r['selected']) or 'none':<48}"
                         f"{pct(r.get('coulomb_first_round')):>18}{pct(r.get('final_reduction')):>9}")
    if match:
        lines += ["", "matching on drivezoo effect-free logs with u_q, i_q: median |err| / within tol / "
                  "95 % CI covers", "-" * 99]
        lines.append(f"{'method':<10}{'logs':>5}  (each: median |err|, share within tol, CI coverage)")
        lines.append(f"{'':<15}" + "".join(f"{p + ' (' + format(MATCH_TOL[p], '.0%') + ')':>21}"
                                                         for p in MATCH_PARAMS))
        for m, tab in match.items():
            cells = []
            for p in MATCH_PARAMS:
                c = tab[p]
                if not c["n"]:
                    cells.append(f"{'n/a':>21}")
                    continue
                cells.append(f"{100 * c['median_abs_err']:>8.1f}%{100 * c['within']:>5.0f}%{100 * c['covered']:>5.0f}%")
            lines.append(f"{m:<10}{str(tab['n'] - tab['refused']) + '/' + str(tab['n']):>5}" + "".join(cells))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- main


def build_tasks(args, zoo_dir: Path | None, answers: dict) -> list[tuple]:
    """Every (kind, args) job of a run: zoo logs first (the longest), then own, matching, real."""
    tasks: list[tuple] = []
    if answers:
        where = {n: Path(a.get("_dir", zoo_dir)) for n, a in answers.items()}
        tasks += [("zoo", (str(where[n] / f"{n}.csv"),)) for n in answers]
        for n, a in answers.items():
            if not a["effects"] and not {"u_q", "i_q"} & set(a.get("dropped_columns") or []):
                tasks += [("match", (str(where[n] / f"{n}.csv"), m)) for m in MATCH_METHODS]
    if args.per_effect > 0:
        tasks += [("own", ((args.seed_own, lab, i),)) for lab in LABELS for i in range(args.per_effect)]
    if not args.no_real:
        tasks += [("real", (w,)) for w in ("emps", "kuka1", "kuka2", "kuka3")]
    return tasks


def parse_args(argv=None) -> argparse.Namespace:
    """Command-line options (checked before anything is generated)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-label", type=int, default=3, help="drivezoo logs per label (default 3; 0: none)")
    ap.add_argument("--none-per-label", type=int, default=None,
                    help="drivezoo effect-free logs (default: --per-label); the issue asks for >= 40")
    ap.add_argument("--per-effect", type=int, default=2, help="own-benchmark logs per label (default 2; 0: none)")
    ap.add_argument("--seed-own", type=int, default=9201, help="own benchmark seed (default 9201)")
    ap.add_argument("--seed-zoo", type=int, default=5101, help="drivezoo seed (default 5101)")
    ap.add_argument("--vis-min", type=float, default=0.05,
                    help="visibility level of the restricted zoo top-1 (default 0.05)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--json", dest="json_out", default=None, help="write every figure here (JSON)")
    ap.add_argument("--out", default=None, help="keep the drivezoo logs in this folder (default: a temp folder)")
    ap.add_argument("--labels", default=",".join(LABELS), help="drivezoo labels (default all)")
    ap.add_argument("--no-real", action="store_true", help="skip EMPS and KUKA")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--partial", default=None, help="append each finished result to this JSON lines file as it comes")
    a = ap.parse_args(argv)
    if a.none_per_label is None:
        a.none_per_label = a.per_label
    if a.jobs < 1 or a.per_label < 0 or a.none_per_label < 0 or a.per_effect < 0 or not 0.0 <= a.vis_min < 1.0:
        ap.error("--jobs must be >= 1, --per-label and --per-effect >= 0, --vis-min within [0, 1)")
    a.labels = tuple(x.strip() for x in a.labels.split(",") if x.strip())
    if any(x not in LABELS for x in a.labels):
        ap.error(f"--labels: valid labels are {', '.join(LABELS)}")
    if a.seed_own in DEV_SEEDS:
        print(f"warning: seed {a.seed_own} is a development seed ({DEV_SEEDS}); not an evaluation", file=sys.stderr)
    return a


def main(argv=None) -> dict:
    """Run the three sources and print the table; returns every figure (the ``--json`` document)."""
    a = parse_args(argv)
    t0 = time.perf_counter()
    tmp = None
    if a.out:
        zoo_dir = Path(a.out)
        zoo_dir.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="eval-sources-")
        zoo_dir = Path(tmp.name)
    try:
        answers = zoo_answers(zoo_dir, a)
        res = run_tasks(build_tasks(a, zoo_dir, answers), a.jobs, a.quiet, a.partial)
    finally:
        if tmp is not None:
            tmp.cleanup()
    zoo = score_zoo(answers, res["zoo"], a.vis_min) if answers else None
    own = score_own(res["own"]) if res["own"] else None
    match = score_match(answers, res["match"]) if res["match"] else None
    wall = time.perf_counter() - t0
    print(format_table(own, zoo, res["real"], match, a.vis_min))
    for line in (own or {}).get("refused_lines", []):
        print("own refused:", line[:86])
    for o in res["zoo"]:
        if o["refused"]:
            print(f"zoo refused: {o['name']} ({answers[o['name']]['effect']}): {o['refused']}"[:99])
    zoo_walls = sorted(o["wall_s"] for o in res["zoo"])
    if zoo_walls:
        print(f"drivezoo diagnosis wall per log: median {zoo_walls[len(zoo_walls) // 2]:.1f} s, "
              f"max {zoo_walls[-1]:.1f} s ({len(zoo_walls)} logs)")
    print(f"\nown benchmark: seed {a.seed_own}, {a.per_effect} per label; drivezoo: seed {a.seed_zoo}, "
          f"{a.per_label} per label ({a.none_per_label} effect-free)\n{a.jobs} jobs; {wall:.0f} s wall; load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    doc = {"args": vars(a), "wall_s": wall, "own": own, "own_logs": res["own"], "zoo": zoo,
           "zoo_logs": [{**o, "truth_effects": answers[o["name"]]["effects"],
                         "visibility": answers[o["name"]].get("visibility"),
                         "dropped_columns": answers[o["name"]].get("dropped_columns"),
                         "log_rate_hz": answers[o["name"]].get("log_rate_hz")} for o in res["zoo"]],
           "real": res["real"], "match": match, "match_logs": res["match"]}
    if a.json_out:
        from twin.jsonio import write_json_atomic

        write_json_atomic(a.json_out, doc)
    return doc


if __name__ == "__main__":
    main()
