"""Speed step on the paper's plant: init-IOPI (integer PI-PI) beside a fractional FOPI-FOPI.

Run: ``PYTHONPATH=. python examples/03_fopi_step.py [--out FOLDER] [--step RPM] [--duration S]``

1. Both gain sets run a 400 rpm speed step on the ``paper`` plant (Liu et al. 2023:
   Fcn1 = 250/(s+150), Fcn2 = 2563.72/(s+2.06) rpm/A; speed in rpm inside, so the
   speed-loop gains are A/rpm) with ``twin.simulate`` at 10 kHz: the same batched kernel
   that tuning uses.
2. The step metrics (2 % band) and error integrals are printed side by side, with the
   paper's Table 1 rows beside them (only meaningful with the default 400 rpm, 0.5 s).
3. ``OUT/fopi_step.png`` shows the two speed responses and their current references,
   ``OUT/fopi_step.json`` holds the numbers.

The gains are inputs, not results: init-IOPI is the fit to the paper's init row
(docs/table1.md: kp_i 10 V/A, ki_i 1500 V/(A s), kp_s 0.00856 A/rpm, ki_s 0.0844 A/(rpm s)),
the FOPI set is the opt-FOPI row of ``servotwin tune --table1 --seed 0`` (paper plant).
Give your own with ``--pi-gains`` / ``--fopi-gains`` (current loop first).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from twin import CascadeGains, TwinError
from twin.jsonio import write_json_atomic

# `from twin import simulate` returns the module, not the function (see examples/README.md)
from twin.simulate import simulate

INIT_IOPI = "10,1500,0.00856,0.0844"  # kp_i, ki_i, kp_s, ki_s
OPT_FOPI = "6.9206,1723.4,1.2105,0.012829,0.056473,0.50028"  # kp_i, ki_i, lambda_i, kp_s, ki_s, lambda_s
PAPER = {"init-IOPI": (13.8, 0.157, 0.337), "opt-FOPI": (8.0, 0.108, 0.229)}  # Table 1: OS %, Tp s, Ts s


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=None, help="output folder (default: a new temporary folder)")
    p.add_argument("--step", type=float, default=400.0, help="speed step [rpm] (default 400, the paper's)")
    p.add_argument("--duration", type=float, default=0.5, help="simulated time [s] (default 0.5)")
    p.add_argument("--pi-gains", default=INIT_IOPI, help=f"kp_i,ki_i,kp_s,ki_s (default init-IOPI {INIT_IOPI})")
    p.add_argument("--fopi-gains", default=OPT_FOPI,
                   help=f"kp_i,ki_i,lambda_i,kp_s,ki_s,lambda_s (default opt-FOPI {OPT_FOPI})")
    return p.parse_args(argv)


def gains(text: str, kind: str) -> CascadeGains:
    return CascadeGains.from_list([float(v) for v in text.split(",")], kind)


def plot(path: Path, responses: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    first = next(iter(responses.values()))
    a1.plot(first.t, first.signals["speed_ref"], "k--", lw=1, label="reference")
    for label, r in responses.items():
        a1.plot(r.t, r.signals["speed"], lw=1.5, label=label)
        a2.plot(r.t, r.signals["i_q_ref"], lw=1.2, label=label)
    a1.set_ylabel(f"speed [{first.units['speed']}]")
    a1.set_title(f"speed step on plant {first.plant.name!r}")
    a2.set_ylabel("i_q reference [A]")
    a2.set_xlabel("t [s]")
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="servotwin-03-"))
    out.mkdir(parents=True, exist_ok=True)
    try:
        sets = {"init-IOPI": gains(args.pi_gains, "pi"), "opt-FOPI": gains(args.fopi_gains, "fopi")}
        responses = {k: simulate("paper", g, step_rpm=args.step, duration=args.duration) for k, g in sets.items()}
    except (TwinError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    rows = {k: (r.metrics(), r.error_integrals()) for k, r in responses.items()}
    print(f"{args.step:g} rpm step on plant 'paper', {args.duration:g} s at 10 kHz, 2 % band")
    print(f"{'':<22}" + "".join(f"{k:>14}{'paper':>8}" for k in rows))
    lines = [("overshoot [%]", "overshoot_pct", ".2f", 0), ("peak time [s]", "peak_time_s", ".4f", 1),
             ("settling time [s]", "settling_time_s", ".4f", 2), ("rise time [s]", "rise_time_s", ".4f", None)]
    for label, key, spec, col in lines:
        cells = ""
        for k, (m, _) in rows.items():
            paper = "-" if col is None else f"{PAPER[k][col]:g}"
            cells += f"{format(m.as_dict()[key], spec):>14}{paper:>8}"
        print(f"{label:<22}{cells}")
    print(f"{'ITAE [rpm s^2]':<22}" + "".join(f"{e['itae']:>14.4g}{'':>8}" for _, e in rows.values()))
    print(f"{'peak |i_q_ref| [A]':<22}"
          + "".join(f"{abs(r.signals['i_q_ref']).max():>14.3f}{'':>8}" for r in responses.values()))
    for k, g in sets.items():
        print(f"{k} gains: " + ", ".join(f"{n} {v:.5g}" for n, v in g.as_dict().items()))

    png = out / "fopi_step.png"
    plot(png, responses)
    doc = {"plant": "paper", "step_rpm": args.step, "duration_s": args.duration,
           "rows": {k: {"gains": sets[k].as_dict(), "metrics": m.as_dict(), **e} for k, (m, e) in rows.items()},
           "paper_table1": {k: dict(zip(("overshoot_pct", "peak_time_s", "settling_time_s"), v))
                            for k, v in PAPER.items()}}
    write_json_atomic(out / "fopi_step.json", doc)
    print(f"wrote {png} and {out / 'fopi_step.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
