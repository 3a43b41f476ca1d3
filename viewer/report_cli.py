"""``servotwin report``: one self-contained HTML report of a run or a result JSON.

``servotwin report (RUN_ID | --tune OUT.json | --match OUT.json | --diagnose OUT.json |
--demo OUT.json) --out DIR [--db URL] [--pdf] [--no-render] [--frames N]``

Writes ``DIR/index.html`` (images embedded, no network needed to view it) and with
``--pdf`` also ``DIR/report.pdf`` (headless Chromium). ``DIR`` appears only when the
whole report is written (temporary folder + rename). Bad input (missing file, wrong
``format`` field, unknown run id, no working off-screen renderer) exits with status 2
and one message.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

SOURCES = ("tune", "match", "diagnose", "demo")
FORMATS = {"tune": ("table1/1", "tune/1", None), "match": ("match/1",), "diagnose": ("gap-diagnosis/1",), "demo": ("demo/1",)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("run_id", nargs="?", default=None, help="id of a stored run (see --db)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--tune", metavar="OUT.json", default=None, help="servotwin tune --json / --table1 result")
    group.add_argument("--match", metavar="OUT.json", default=None, help="servotwin match --json result (match/1)")
    group.add_argument("--diagnose", metavar="OUT.json", default=None,
                       help="servotwin diagnose --json result (gap-diagnosis/1)")
    group.add_argument("--demo", metavar="OUT.json", default=None, help="servotwin demo result (demo/1)")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="report folder (index.html)")
    parser.add_argument("--db", default="sqlite:///servotwin.sqlite",
                        help="store URL for RUN_ID (default: %(default)s)")
    parser.add_argument("--pdf", action="store_true", help="also print DIR/report.pdf (headless Chromium)")
    parser.add_argument("--no-render", action="store_true", help="skip the MuJoCo renders")
    parser.add_argument("--frames", type=int, default=6, help="key frames to render, 1-24 (default 6)")


def _open_store(url: str):
    from twin.store import Store

    return Store(url, create=False)  # a reader: never creates a store


def build(args: argparse.Namespace):
    """The :class:`viewer.report.Report` the arguments ask for (nothing written yet)."""
    from twin.errors import DataError, ParameterError
    from viewer import report as rp

    chosen = [s for s in SOURCES if getattr(args, s, None)]
    if args.run_id is not None and chosen:
        raise ParameterError(f"give either RUN_ID or --{chosen[0]}, not both")
    if args.run_id is None and not chosen:
        raise ParameterError("nothing to report: give RUN_ID or one of --tune, --match, --diagnose, --demo")
    render = not args.no_render
    if not 1 <= args.frames <= 24:
        raise ParameterError(f"--frames {args.frames} is outside the valid range 1..24")
    if args.run_id is not None:
        store = _open_store(args.db)
        try:
            return rp.run_report(store, args.run_id, render=render, frames=args.frames)
        finally:
            store.close()
    kind = chosen[0]
    path = getattr(args, kind)
    data = rp.load_json(path, FORMATS[kind])
    try:
        if kind == "tune":
            return rp.tune_report(data, source=str(path))
        builder = {"match": rp.match_report, "diagnose": rp.diagnose_report, "demo": rp.demo_report}[kind]
        return builder(data, source=str(path), render=render, frames=args.frames)
    except (KeyError, TypeError, AttributeError, IndexError) as exc:  # a field of the wrong shape
        raise DataError(f"{path}: a field is missing or has the wrong type ({type(exc).__name__}: {exc}); "
                        f"write the file again with servotwin {kind}") from None


def run(args: argparse.Namespace) -> int:
    """Build and write the report; prints where it went."""
    if not args.no_render and not args.tune:  # tune reports hold no renders
        from viewer.render import select_gl_backend

        select_gl_backend()  # before anything imports mujoco
    from viewer.report import out_plan, write_report

    out_plan(args.out)  # before the work (renders take seconds); written at the end, whole or not at all
    t0 = time.perf_counter()
    report = build(args)
    index = write_report(report, args.out, pdf=args.pdf)
    print(f"report: {index} ({time.perf_counter() - t0:.1f} s)")
    if args.pdf:
        print(f"pdf: {index.parent / 'report.pdf'}")
    return 0


__all__ = ["add_arguments", "run", "build"]
