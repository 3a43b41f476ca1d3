"""Golden answers: the JSON of simulate, tune, match and diagnose on fixed seeds and logs.

A restructuring must not change what the commands answer. ``record`` runs every case of
:data:`CASES` through the real CLI (``servotwin.cli.main``) and writes the JSON results to
``bench/golden/``; ``check`` runs them again and compares every number.

Inputs: the paper and ER20C plants, the real EMPS axis and KUKA KR300 axes 1 and 3
(``../shared/data``, imported fresh each run), and withheld-effect logs of the gap
benchmark at a development seed (7).

Numbers must be identical, or within ``RTOL`` = 1e-12 relative where an order of
floating-point operations had to change; keys that are not answers (wall time, paths,
code version) are skipped (:data:`VOLATILE`).

The answers are those of ONE machine kind: another CPU (its BLAS kernels and vector width)
moves the match and diagnose figures by ~1e-9 relative (seen 2026-12-22 on an AMD EPYC
against files recorded on the previous machine; simulate and tune stayed identical). Before
checking a change on a new machine, record on the unchanged main there first.

Run: ``PYTHONPATH=. python bench/golden.py record|check [--only NAME]``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "golden"
SHARED = Path(os.environ.get("SERVOTWIN_SHARED_DATA", HERE.parent.parent / "shared" / "data"))
RTOL = 1e-12
BENCH_LABELS = ("none", "coulomb_friction", "stribeck_friction", "delay", "backlash", "flexibility", "cogging",
                "saturation")
VOLATILE = {"wall_s", "elapsed_s", "time_s", "created", "created_at", "timestamp", "version", "code_version",
            "log", "validate", "path", "file", "files", "plots", "source", "cpu_s", "evaluations_per_s"}

# name -> CLI arguments; "{tmp}" is the run's scratch folder (logs made by `prepare`).
CASES: dict[str, list[str]] = {
    "simulate_paper_pi": ["simulate", "--plant", "paper", "--controller", "pi", "--gains", "10,1500,0.0086,0.084"],
    "simulate_paper_fopi": ["simulate", "--plant", "paper", "--controller", "fopi",
                            "--gains", "10,1500,0.95,0.0086,0.084,0.9"],
    "simulate_axis4_pi": ["simulate", "--plant", "er20c-axis4", "--controller", "pi", "--gains", "2.5,650,0.08,2.0"],
    "simulate_arm_pi": ["simulate", "--plant", "arm", "--controller", "pi", "--gains", "2.5,650,0.08,2.0",
                        "--duration", "0.2"],
    "tune_paper_pi": ["tune", "--plant", "paper", "--controller", "pi", "--particles", "30", "--iterations", "15",
                      "--seed", "1", "--quiet"],
    "tune_paper_fopi": ["tune", "--plant", "paper", "--controller", "fopi", "--particles", "30", "--iterations", "15",
                        "--seed", "1", "--quiet"],
    "match_emps": ["match", "{tmp}/DATA_EMPS.csv", "--validate", "{tmp}/DATA_EMPS_PULSES.csv", "--quiet"],
    "match_sim_axis4": ["match", "{tmp}/bench_none.csv", "--quiet"],
    "diagnose_emps": ["diagnose", "{tmp}/DATA_EMPS.csv", "--validate", "{tmp}/DATA_EMPS_PULSES.csv"],
    "diagnose_kuka_axis3": ["diagnose", "{tmp}/recorded_FF_A_08ms_axis3.csv"],
    **{f"diagnose_bench_{label}": ["diagnose", f"{{tmp}}/bench_{label}.csv"]
       for label in BENCH_LABELS},
}


def prepare(tmp: Path) -> None:
    """Write the input logs into ``tmp``: EMPS and KUKA imported, benchmark logs generated."""
    from servotwin.cli import main

    with contextlib.redirect_stdout(io.StringIO()):
        for kind, src in (("emps", SHARED / "emps"), ("kuka", SHARED / "kuka_kr300")):
            if main(["import", kind, str(src), "--out", str(tmp)]) != 0:
                raise SystemExit(f"golden: importing {src} failed")
    sys.path.insert(0, str(HERE))
    import gap_benchmark as gb
    from twin.axislog import write_axis_log

    for label in BENCH_LABELS:
        write_axis_log(gb.make_log(label, gb.log_rng(7, label, 0)), tmp / f"bench_{label}")


def run_case(name: str, tmp: Path) -> dict:
    """One case through the CLI; its ``--json`` result."""
    from servotwin.cli import main

    out = tmp / f"{name}.json"
    argv = [a.replace("{tmp}", str(tmp)) for a in CASES[name]] + ["--json", str(out)]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
        rc = main(argv)
    if rc != 0:
        raise SystemExit(f"golden: {name} exited {rc}: {err.getvalue().strip()}")
    return json.loads(out.read_text())


def compare(a, b, where: str = "") -> list[str]:
    """Differences between golden ``a`` and new ``b`` (numbers within RTOL relative)."""
    if isinstance(a, dict) and isinstance(b, dict):
        diffs = []
        for k in sorted(set(a) | set(b)):
            if k in VOLATILE:
                continue
            if k not in a or k not in b:
                diffs.append(f"{where}/{k}: only in {'golden' if k in a else 'new'}")
            else:
                diffs += compare(a[k], b[k], f"{where}/{k}")
        return diffs
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} -> {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in compare(x, y, f"{where}[{i}]")]
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        if a == b or math.isclose(a, b, rel_tol=RTOL, abs_tol=0.0):
            return []
        return [f"{where}: {a!r} -> {b!r}"]
    if isinstance(a, str) and isinstance(b, str) and ("/" in a or "\\" in a):
        return []  # a path to a scratch file
    return [] if a == b else [f"{where}: {a!r} -> {b!r}"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=("record", "check"))
    p.add_argument("--only", default=None, help="comma list of case names")
    args = p.parse_args(argv)
    names = list(CASES) if args.only is None else args.only.split(",")
    GOLDEN.mkdir(exist_ok=True)
    failed = 0
    with tempfile.TemporaryDirectory(prefix="servotwin-golden-") as d:
        tmp = Path(d)
        prepare(tmp)
        for name in names:
            t0 = time.perf_counter()
            new = run_case(name, tmp)
            path = GOLDEN / f"{name}.json"
            if args.mode == "record":
                path.write_text(json.dumps(new, indent=1, sort_keys=True) + "\n")
                print(f"{name:<28} recorded  {time.perf_counter() - t0:6.1f} s")
                continue
            diffs = compare(json.loads(path.read_text()), new)
            failed += bool(diffs)
            print(f"{name:<28} {'SAME' if not diffs else f'{len(diffs)} DIFFERENT'}  {time.perf_counter() - t0:6.1f} s")
            for line in diffs[:10]:
                print("    " + line)
    if args.mode == "check":
        print(f"{len(names) - failed} of {len(names)} cases give the same answers (rtol {RTOL:g})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
