"""``servotwin analyze``: frequency response and margins of the speed and current loops.

``servotwin analyze --plant P --controller pi|fopi --gains G [--dt 1e-4] [--structure JSON]
[--u-max V] [--json OUT] [--plot bode.png]``: the same plant / controller / gains / structure
conventions as ``servotwin simulate`` (:mod:`twin.cli_args`). Prints a table of both loops
(:mod:`twin.frequency`), writes the ``analysis/1`` JSON and the Bode plot
(:mod:`twin.bode`), both checked before the work and written together at the end
(:class:`twin.outputs.OutputPlan`). An unstable loop is a result, not an error: exit 0,
``"stable": false`` and null margins in the JSON, "unstable" in the table. ``--plant arm``
analyses the arm's rigid coefficient-form reduction at its pose at the arm's drive period.
"""

from __future__ import annotations

import argparse
import math

from twin.errors import ParameterError
from twin.outputs import OutputPlan
from twin.cli_args import add_loop_arguments, add_structure_arguments, parse_gains, parse_structure

ROWS = (("stable", "stable", ""), ("gain_margin_db", "gain margin", "dB"), ("phase_margin_deg", "phase margin", "deg"),
        ("gain_crossover_rad_s", "gain crossover", "rad/s"), ("phase_crossover_rad_s", "phase crossover", "rad/s"),
        ("ms", "peak sensitivity Ms", ""), ("bandwidth_rad_s", "bandwidth (-3 dB)", "rad/s"),
        ("phase_slope_deg_per_decade", "phase slope at crossover", "deg/dec"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    add_loop_arguments(parser)
    parser.add_argument("--dt", type=float, default=1e-4, help="loop period [s] (default 1e-4 = 10 kHz)")
    add_structure_arguments(parser)
    parser.add_argument("--json", dest="json_out", default=None, help="write the analysis/1 JSON here")
    parser.add_argument("--plot", dest="plot_out", default=None, help="write the Bode plot here (PNG, SVG, PDF)")


def _cell(key: str, v) -> str:
    if key == "stable":
        return "yes" if v else "UNSTABLE"
    if v is None:
        return "-"
    return f"{v:.4g}" if abs(v) >= 1e3 else f"{v:.3f}"


def analysis_table(data: dict) -> str:
    """The printed table of an ``analysis/1`` dict (<= 80 columns), notes below."""
    title = f"servotwin analyze: {data['plant']}, {data['controller']}, dt {data['dt']:g} s"
    lines = [title[:80], "-" * 66, f"{'quantity':<34}{'speed loop':>16}{'current loop':>16}"]
    for key, label, unit in ROWS:
        name = f"{label} [{unit}]" if unit else label
        lines.append(f"{name:<34}{_cell(key, data['speed_loop'][key]):>16}{_cell(key, data['current_loop'][key]):>16}")
    for loop in ("speed_loop", "current_loop"):
        for n in data[loop]["notes"]:
            lines.append(f"{loop.split('_')[0]}: {n}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Analyse, print the table, write the requested files. Returns the exit status."""
    from twin.frequency import analyze
    from twin.plants import get_plant

    gains = parse_gains(args.gains, args.controller)
    if not (math.isfinite(args.dt) and 0.0 < args.dt <= 0.01):
        raise ParameterError(f"--dt = {args.dt!r} s is outside (0, 0.01]; use e.g. 1e-4 (10 kHz)")
    outputs = OutputPlan().file("--json", args.json_out).file("--plot", args.plot_out).check()
    structure = parse_structure(args.structure, args.u_max, args.dt)
    plant = get_plant(args.plant)
    if hasattr(plant, "drive_dt") and structure is not None:
        raise ParameterError("--structure / --u-max: the arm plant runs its own drive; use another --plant")
    dt = float(getattr(plant, "drive_dt", args.dt))      # the MuJoCo arm runs its drive at its own period
    result = analyze(plant, gains, dt, structure=structure)
    data = result.as_dict()
    if hasattr(plant, "drive_dt"):
        data["notes"] = [f"arm: the rigid coefficient-form reduction of axis 4 at its pose, at the arm's drive "
                         f"period {dt:g} s (not the multibody MuJoCo model)"]
    print(analysis_table(data))
    with outputs.staging() as stage:  # both files or neither
        if args.plot_out is not None:
            from twin.bode import save_bode

            save_bode(stage.path("--plot"), result)
        if args.json_out is not None:
            stage.json("--json", data)
    for opt, path in (("figure", args.plot_out), ("json", args.json_out)):
        if path is not None:
            print(f"{opt}: {path}")
    return 0


__all__ = ["add_arguments", "run", "analysis_table"]
