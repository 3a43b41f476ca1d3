"""Match a real servo axis (EMPS): mass, viscous and Coulomb friction beside the published IDIM-LS values.

Run: ``PYTHONPATH=. python examples/05_match_emps.py [--emps ../shared/data/emps] [--out FOLDER]``

1. ``twin.importers.import_logs("emps", ...)`` converts the two EMPS recordings (Janot,
   Gautier, Brunot 2019: a DC motor + ball screw, 24841 samples at 1 kHz each) to
   axis-log/1 in ``OUT/logs/`` (``effort = gtau * vir`` [N], ``pos = qm`` [m]);
   ``twin.read_axis_log`` reads them back.
2. ``tuning.fit_inverse`` (the inverse model: force predicted from the measured motion,
   zero-phase filtered at fs / 20, linear least squares) fits ``M qdd + Fv qd + offset``
   on DATA_EMPS, then again with Coulomb friction ``Fc sign(qd)``; each fit is scored on
   the held-out DATA_EMPS_PULSES (force pulses the fit never saw).
3. The values, their 95 % intervals and the relative force errors are printed beside the
   published IDIM-LS reference (M = 95.11 kg, Fv = 203.5 N s/m, Fc = 20.39 N,
   offset = -3.16 N; 4.08 % / 5.98 % error). ``OUT/match_emps.json`` holds the numbers,
   ``OUT/match_emps.png`` the held-out force, measured vs predicted.

Without Coulomb friction the viscous term absorbs it (Fv about twice the published
value) and the held-out error is 2.7x larger: what ``06_diagnose_emps.py`` finds.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from tuning import fit_inverse
from tuning.inverse_model import coulomb_term
from twin import TwinError, read_axis_log
from twin.importers import import_logs
from twin.jsonio import write_json_atomic

REPO = Path(__file__).resolve().parents[1]
DEFAULT_EMPS = Path(os.environ.get("SERVOTWIN_SHARED_DATA", REPO.parent / "shared" / "data")) / "emps"
#: Janot, Gautier, Brunot (2019), IDIM-LS: our parameter name -> (published name, value, unit)
PUBLISHED = {"J": ("M", 95.11, "kg"), "B": ("Fv", 203.5, "N s/m"), "coulomb.Fc": ("Fc", 20.39, "N"),
             "offset": ("offset", -3.16, "N")}
PUBLISHED_ERROR = {"train": 0.0408, "validation": 0.0598}  # relative force error [-]


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--emps", type=Path, default=DEFAULT_EMPS, help=f"EMPS data folder (default {DEFAULT_EMPS})")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: a new temporary folder)")
    return p.parse_args(argv)


def plot(path: Path, val, fit) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = fit.filtered(val)
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(s.t, s.measured, lw=0.8, color="k", label="measured (filtered)")
    ax.plot(s.t, fit.predict_filtered(s), lw=0.8, color="C3", label="inverse model with Coulomb")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("force [N]")
    ax.set_title("EMPS held-out run (DATA_EMPS_PULSES)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="servotwin-05-"))
    out.mkdir(parents=True, exist_ok=True)
    try:
        stems = {p.name: p for p in import_logs("emps", args.emps, out / "logs")}
        if {"DATA_EMPS", "DATA_EMPS_PULSES"} - stems.keys():
            print(f"error: {args.emps} must hold both DATA_EMPS.mat and DATA_EMPS_PULSES.mat", file=sys.stderr)
            return 2
        est = read_axis_log(f"{stems['DATA_EMPS']}.csv")
        val = read_axis_log(f"{stems['DATA_EMPS_PULSES']}.csv")
        fits = {"M, Fv": fit_inverse(est), "M, Fv, Fc": fit_inverse(est, extra=[coulomb_term()])}
    except TwinError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"EMPS: {len(est)} + {len(val)} samples at {1 / est.dt:.0f} Hz, logs in {out / 'logs'}")

    errors = {k: {"train": f.nrmse, "validation": f.score(val)["nrmse"]} for k, f in fits.items()}
    best = fits["M, Fv, Fc"]
    print(f"\n{'parameter':<16}{'M, Fv':>10}{'M, Fv, Fc':>11}  {'95 % interval':<20}{'published':>10}{'diff':>8}")
    for name, (label, ref, unit) in PUBLISHED.items():
        plain = fits["M, Fv"].params.get(name)
        v = best.params[name]
        lo, hi = best.ci95[name]
        print(f"{label + ' [' + unit + ']':<16}{'-' if plain is None else f'{plain:.2f}':>10}{v:>11.2f}  "
              f"{f'[{lo:.2f}, {hi:.2f}]':<20}{ref:>10.2f}{100 * (v / ref - 1):>7.1f}%")
    for part in ("train", "validation"):
        label = "error, " + ("DATA_EMPS" if part == "train" else "PULSES")
        print(f"{label:<16}" + "".join(f"{100 * errors[k][part]:>{w}.2f}%" for k, w in (("M, Fv", 9), ("M, Fv, Fc", 10)))
              + f"  {'':<20}{100 * PUBLISHED_ERROR[part]:>9.2f}%")
    ratio = errors["M, Fv"]["validation"] / errors["M, Fv, Fc"]["validation"]
    print(f"held-out error without Coulomb friction: {ratio:.1f}x larger")

    png = out / "match_emps.png"
    plot(png, val, best)
    doc = {"data": str(args.emps), "published": {PUBLISHED[k][0]: PUBLISHED[k][1] for k in PUBLISHED},
           "published_error": PUBLISHED_ERROR,
           "fits": {k: {"params": f.params, "ci95": {n: list(c) if c else None for n, c in f.ci95.items()},
                        "error": errors[k], "notes": list(f.notes)} for k, f in fits.items()}}
    write_json_atomic(out / "match_emps.json", doc)
    print(f"wrote {png} and {out / 'match_emps.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
