"""The diagnosis for files and people: the ``gap-diagnosis/1`` JSON, the text summary and the plots."""

from __future__ import annotations

import math
import os
import textwrap
from pathlib import Path

import numpy as np

from tuning.diagnose.result import GapDiagnosis


def write_report(diag: GapDiagnosis, path: str | os.PathLike) -> Path:
    """Write the ``gap-diagnosis/1`` JSON atomically (:func:`twin.outputs.write_json_atomic`)."""
    from twin.outputs import write_json_atomic

    return write_json_atomic(path, diag.as_dict())


def _bar(share: float | None, width: int) -> str:
    n = 0 if share is None else int(round(max(0.0, min(1.0, share)) * width))
    return "#" * n


def format_summary(diag: GapDiagnosis, width: int = 80) -> str:
    """The answer for a person: gap share vs time share per regime, candidates, selection (<= 80 cols)."""
    u = diag.unit
    lines = [f"gap diagnosis of {diag.log}"[:width],
             f"held-out: {diag.validation}"[:width],
             *textwrap.wrap(f"windowed: {diag.window['message']}" if diag.window else "", width,
                            subsequent_indent="  "),
             f"channel {diag.channel} [{u}]: baseline rms {diag.baseline['rms']:.4g}"
             f" (nrmse {_pct(diag.baseline['nrmse'])})",
             f"  final rms {diag.final['rms']:.4g} (nrmse {_pct(diag.final['nrmse'])}, "
             f"{_pct(diag.final['reduction'])} less)",
             "",
             "WHERE (held-out)   time   gap  change gap share (#) vs time share (|)",
             ]
    bw = max(10, width - 42)
    for row in diag.where:
        bar = list(_bar(row["gap_share"], bw).ljust(bw))
        k = int(round(row["time_share"] * bw))
        if 0 <= k < bw:
            bar[k] = "|"
        red = row.get("reduction")
        lines.append(f"  {row['regime']:<15}{_pct(row['time_share']):>6}{_pct(row['gap_share']):>6}"
                     f"{_pct(None if red is None else -red):>7}  {''.join(bar)}"[:width])
    freq = diag.by_frequency
    if freq.get("peak_hz") is not None:
        top = max(freq["bands"], key=lambda b: b["power_share"] or 0.0)
        lines.append(f"  spectrum: peak {freq['peak_hz']:.3g} Hz; {_pct(top['power_share'])} of the gap power in "
                     f"{top['lo_hz']:g}-{top['hi_hz']:g} Hz"[:width])
    lines += ["", "WHICH (each alone on the matched twin)",
              f"  {'effect':<19}{'reduction':>9}{'evidence':>10}  signif.  parameters"]
    for c in diag.candidates:
        ps = ", ".join(f"{k}={v:.3g}" for k, v in list(c.params.items())[:3])
        ev = "" if c.evidence is None else _pct(c.evidence)
        lines.append(f"  {c.effect:<19}{_pct(c.reduction):>9}{ev:>10}  {'yes' if c.significant else 'no':<7}  "
                     f"{ps}"[:width])
    if any(c.evidence is not None for c in diag.candidates):
        lines += textwrap.wrap("(reduction: of the held-out gap on the channel; evidence: the held-out reduction "
                               "the rule judged on the effect's own evidence, the voltage equation or the forward "
                               "band)", width, initial_indent="  ", subsequent_indent="  ")
    sel = " + ".join(diag.selected) if diag.selected else "none (nothing significant beyond noise)"
    st = diag.stationarity or {}
    if st.get("same_plant") is False:
        lc = st["level_change"]
        sel = (f"NOT DIAGNOSED: the plant changed at t ~ {lc['t_change']:.3g} s (residual level x{lc['rise']:.1f} "
               "in the same operating states): no effect is blamed; diagnose a stationary stretch")
    lines += ["", *textwrap.wrap(f"SELECTED: {sel}", width, subsequent_indent="  ")]
    return "\n".join(line[:width] for line in lines)


def _pct(x: float | None) -> str:
    return "  n/a" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"


def write_plots(diag: GapDiagnosis, folder: str | os.PathLike) -> list[Path]:
    """PNGs: residual vs time with regimes shaded, gap by regime, by position, spectrum (Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    u = diag.unit
    fig, ax = plt.subplots(figsize=(10, 4))
    colors = plt.cm.tab10(np.arange(len(diag.regimes.names)))
    lab = diag.regimes.labels
    edges = np.flatnonzero(np.diff(lab)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [lab.size]])
    seen = set()
    for s, e in zip(starts, ends):
        k = int(lab[s])
        name = diag.regimes.names[k]
        ax.axvspan(diag.t[s], diag.t[min(e, lab.size - 1)], color=colors[k], alpha=0.15, lw=0,
                   label=None if name in seen else name)
        seen.add(name)
    ax.plot(diag.t, diag.residual_before, lw=0.7, color="k", label="gap, matched twin")
    ax.plot(diag.t, diag.residual_after, lw=0.7, color="C3", label="gap, with " + (" + ".join(diag.selected) or "none"))
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"{diag.channel} gap [{u}]")
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    ax.set_title("held-out gap vs time (regimes shaded)")
    out.append(_save(fig, folder / "gap_vs_time.png"))

    fig, ax = plt.subplots(figsize=(7, 4))
    names = [r["regime"] for r in diag.where]
    x = np.arange(len(names))
    ax.bar(x - 0.2, [r["time_share"] for r in diag.where], 0.4, label="time share")
    ax.bar(x + 0.2, [r["gap_share"] or 0.0 for r in diag.where], 0.4, label="gap share")
    ax.set_xticks(x, names, rotation=20)
    ax.legend()
    ax.set_title("held-out gap by regime")
    out.append(_save(fig, folder / "gap_by_regime.png"))

    fig, ax = plt.subplots(figsize=(7, 4))
    bp = diag.by_position
    ax.bar([0.5 * (b["lo"] + b["hi"]) for b in bp], [b["rms"] for b in bp],
           width=[0.9 * (b["hi"] - b["lo"]) for b in bp])
    ax.set_xlabel("position [rad or m]")
    ax.set_ylabel(f"gap rms [{u}]")
    ax.set_title("held-out gap by position")
    out.append(_save(fig, folder / "gap_by_position.png"))

    from tuning.regimes import residual_spectrum
    fig, ax = plt.subplots(figsize=(7, 4))
    for r, lbl in ((diag.residual_before, "matched twin"), (diag.residual_after, "with selected effects")):
        f, p = residual_spectrum(r, diag.dt)
        ax.loglog(f[1:], p[1:], label=lbl)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(f"gap PSD [{u}^2/Hz]")
    ax.legend()
    ax.set_title("held-out gap spectrum (Welch)")
    out.append(_save(fig, folder / "gap_spectrum.png"))
    return out


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path
