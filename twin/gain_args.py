"""The ``--plant / --controller / --gains`` conventions shared by ``servotwin simulate`` and ``analyze``.

Gains lists are current loop first: ``kp_i,ki_i,kp_s,ki_s`` (pi) or
``kp_i,ki_i,lambda_i,kp_s,ki_s,lambda_s`` (fopi); speed-loop gains per plant speed unit.
"""

from __future__ import annotations

import argparse
import math

from twin.errors import ParameterError

GAIN_ORDER = {"pi": "kp_i,ki_i,kp_s,ki_s", "fopi": "kp_i,ki_i,lambda_i,kp_s,ki_s,lambda_s"}


def add_loop_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``--plant``, ``--controller`` and ``--gains`` (all required)."""
    from twin.plants import PLANT_NAMES

    parser.add_argument("--plant", required=True, help="one of: " + ", ".join(PLANT_NAMES))
    parser.add_argument("--controller", required=True, help="pi or fopi")
    parser.add_argument("--gains", required=True,
                        help=f"comma list, current loop first: pi {GAIN_ORDER['pi']}; fopi {GAIN_ORDER['fopi']}")


def parse_gains(text: str, kind: str):
    """``"a,b,c,d"`` -> CascadeGains of ``kind`` (ParameterError with the expected order)."""
    from twin.params import CascadeGains

    if kind not in GAIN_ORDER:
        raise ParameterError(f"--controller {kind!r} unknown; valid options: pi, fopi")
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(f"--gains {text!r} must be numbers separated by commas "
                             f"({GAIN_ORDER[kind]})") from None
    if any(not math.isfinite(v) for v in vals):
        raise ParameterError(f"--gains {text!r} holds a non-finite value; give finite numbers ({GAIN_ORDER[kind]})")
    return CascadeGains.from_list(vals, kind)


__all__ = ["GAIN_ORDER", "add_loop_arguments", "parse_gains"]
