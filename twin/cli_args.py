"""Command-line conventions shared by ``servotwin simulate`` and ``analyze``.

``--plant / --controller / --gains`` (:func:`add_loop_arguments`, :func:`parse_gains`) and
``--structure / --u-max`` (:func:`add_structure_arguments`, :func:`parse_structure`).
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


def add_structure_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``--structure`` (JSON text or a .json file) and ``--u-max`` [V]."""
    parser.add_argument("--structure", default=None,
                        help="the drive's structure: a JSON object as axis-log controller.structure (text or a "
                             ".json file), e.g. '{\"bemf_feedforward\": true}' (default: the textbook cascade)")
    parser.add_argument("--u-max", dest="u_max", type=float, default=None,
                        help="inverter voltage limit on the applied voltage [V] (controller.u_max; default none)")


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


def parse_structure(text: str | None, u_max: float | None, dt: float):
    """``--structure`` (JSON text or a .json file) and ``--u-max`` [V] -> DriveStructure (None if neither).

    Raises:
        ParameterError: unreadable JSON, an unknown key or a value out of range (naming the key).
    """
    import json
    from pathlib import Path

    from twin.structure import DriveStructure

    if text is None and u_max is None:
        return None
    block = {}
    if text is not None:
        src = Path(text).read_text(encoding="utf-8") if text.strip().endswith(".json") and Path(text).is_file() else text
        try:
            block = json.loads(src)
        except json.JSONDecodeError as exc:
            raise ParameterError(f"--structure is not valid JSON ({exc.msg}); give an object such as "
                                 '\'{"bemf_feedforward": true}\' or a .json file') from None
    ctl = {"structure": block} if text is not None else {}
    if u_max is not None:
        ctl["u_max"] = u_max
    return DriveStructure.from_meta(ctl, dt)


__all__ = ["GAIN_ORDER", "add_loop_arguments", "add_structure_arguments", "parse_gains", "parse_structure"]
