"""``servotwin import emps|kuka SRC --out DIR``: real data (EMPS, KUKA KR300) to axis-log/1 (:mod:`twin.importers`)."""

from __future__ import annotations

import argparse

from twin.importers import import_logs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    parser.add_argument("kind", choices=("emps", "kuka"), help="data set: emps or kuka (KUKA KR300)")
    parser.add_argument("src", help="a .mat file, or the folder holding the data set's .mat files")
    parser.add_argument("--out", required=True, help="output folder for the axis logs (NAME.csv + NAME.json)")


def run(args: argparse.Namespace) -> int:
    """Convert and write; print one line per log."""
    for stem in import_logs(args.kind, args.src, args.out):
        print(f"wrote {stem}.csv (+ .json)")
    return 0


__all__ = ["add_arguments", "run"]
