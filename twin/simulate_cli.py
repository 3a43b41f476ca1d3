"""``servotwin simulate``: a cascaded PI / FOPI speed step on a named plant.

``--plant arm`` runs the MuJoCo arm (``twin.arm.simulate_arm_step``; its drive period
replaces ``--dt``); the other plants run the batched kernel (``twin.simulate``).
Prints a metrics table (fits 80 columns); ``--json OUT`` writes the metrics (atomic:
temporary file + rename), ``--log OUT.csv`` the response as axis-log/1.
"""

from __future__ import annotations

import argparse
import math

from twin.errors import ParameterError
from twin.cli_args import add_loop_arguments, add_structure_arguments, parse_gains, parse_structure
from twin.outputs import OutputPlan


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the command's options."""
    add_loop_arguments(parser)
    parser.add_argument("--step", type=float, default=400.0, help="speed step [rpm] (default 400)")
    parser.add_argument("--duration", type=float, default=0.5, help="simulated time [s] (default 0.5)")
    parser.add_argument("--dt", type=float, default=1e-4, help="loop period [s] (default 1e-4 = 10 kHz)")
    parser.add_argument("--band", type=float, default=0.02, help="settling band fraction (default 0.02)")
    parser.add_argument("--json", dest="json_out", default=None, help="write the metrics as JSON here")
    parser.add_argument("--log", dest="log_out", default=None, help="write the response as axis-log/1 (OUT.csv)")
    add_structure_arguments(parser)


def _json_value(x: float):
    return x if math.isfinite(x) else None


def _table(rows: list[tuple[str, str]], title: str) -> str:
    w = max(len(k) for k, _ in rows)
    lines = [title[:80], "-" * min(80, max(len(title), w + 24))]
    lines += [f"{k:<{w}}  {v}" for k, v in rows]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Simulate, print the table, write the requested files. Returns the exit status."""
    from twin.plants import get_plant
    from twin.simulate import simulate

    plant = get_plant(args.plant)
    gains = parse_gains(args.gains, args.controller)
    for name in ("step", "duration", "dt", "band"):
        if not math.isfinite(getattr(args, name)):
            raise ParameterError(f"--{name} = {getattr(args, name)!r} must be a finite number")
    if not 0.0 < args.band < 1.0:
        raise ParameterError(f"--band = {args.band!r} must be in (0, 1)")
    outputs = OutputPlan().file("--json", args.json_out).axis_log("--log", args.log_out).check()
    structure = parse_structure(getattr(args, "structure", None), getattr(args, "u_max", None), args.dt)
    if hasattr(plant, "drive_dt"):                     # the MuJoCo arm plant (twin.arm.ArmPlant)
        from twin.arm import simulate_arm_step

        if structure is not None:
            raise ParameterError("--structure / --u-max: the arm plant runs its own drive; use another --plant")

        resp = simulate_arm_step(gains, step_rpm=args.step, duration=args.duration, plant=plant)
        args.dt = resp.dt
    else:
        resp = simulate(plant, gains, step_rpm=args.step, duration=args.duration, dt=args.dt,
                        structure=structure)
    m = resp.metrics(args.band)
    ints = resp.error_integrals()
    su = plant.speed_unit
    sq = f"({su})^2" if "/" in su else f"{su}^2"
    rows = [
        ("overshoot", f"{m.overshoot_pct:.3f} %"),
        ("peak time", f"{m.peak_time_s:.4f} s"),
        ("rise time (10-90 %)", f"{m.rise_time_s:.4f} s"),
        (f"settling time ({100 * args.band:g} %)",
         f"{m.settling_time_s:.4f} s" if math.isfinite(m.settling_time_s) else "not settled"),
        ("ITAE", f"{ints['itae']:.6g} {su} * s^2"),
        ("IAE", f"{ints['iae']:.6g} {su} * s"),
        ("ISE", f"{ints['ise']:.6g} {sq} * s"),
    ]
    title = f"servotwin simulate: {plant.name}, {gains.kind}, step {args.step:g} rpm, dt {args.dt:g} s"
    print(_table(rows, title))
    with outputs.staging() as stage:  # both files or neither
        _write_outputs(stage, args, resp, m, ints, plant, gains, su)
    return 0


def _write_outputs(stage, args, resp, m, ints, plant, gains, su) -> None:
    if args.json_out is not None:
        data = {"overshoot_pct": m.overshoot_pct, "peak_time_s": m.peak_time_s,
                "rise_time_s": m.rise_time_s, "settling_time_s": m.settling_time_s, **ints,
                "plant": plant.name, "controller": gains.kind, "gains": gains.as_dict(),
                "speed_unit": su, "step_rpm": args.step, "dt": args.dt, "duration": args.duration,
                "band": args.band}
        stage.json("--json", {k: (_json_value(v) if isinstance(v, float) else v) for k, v in data.items()})
    if args.log_out is not None:
        resp.to_axis_log(stage.path("--log"))


__all__ = ["add_arguments", "run", "parse_gains", "parse_structure"]
