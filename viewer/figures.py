"""Matplotlib figures of the reports, as PNG bytes (Agg canvas, no pyplot global state).

Figures like the paper's (Liu et al. 2023): step responses init-IOPI / opt-IOPI /
opt-FOPI (Figures 11-13), PSO convergence (Figures 7 and 9), Table 1 against the
paper's numbers; plus matched parameters with their 95 % intervals and the gap
diagnosis by regime, position and frequency. Every function takes plain data (what
the JSON files hold) and returns the PNG file's bytes.
"""

from __future__ import annotations

import io
import math
from typing import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 100
COLORS = {"init-IOPI": "tab:blue", "opt-IOPI": "tab:orange", "opt-FOPI": "tab:green",
          "opt-FOPI (ITAE only)": "tab:olive"}
METRICS = (("overshoot_pct", "overshoot [%]"), ("peak_time_s", "peak time [s]"),
           ("settling_time_s", "settling time [s]"))


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def png(fig: Figure) -> bytes:
    """The figure as PNG bytes (tight layout)."""
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return buf.getvalue()


def image_png(rgb: np.ndarray) -> bytes:
    """An RGB uint8 image [h, w, 3] (e.g. a MuJoCo render) as PNG bytes."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def _finite(v) -> bool:
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v)


def step_responses(curves: Sequence[tuple[str, np.ndarray, np.ndarray]], ref: tuple[np.ndarray, np.ndarray], *,
                   title: str, unit: str) -> bytes:
    """Speed step responses (the paper's Figures 11-13): full horizon and a zoom on the peak.

    Args:
        curves: (label, t [s], speed [unit]) per controller.
        ref: (t [s], reference [unit]).
        title: Figure title.
        unit: Speed unit shown (``rpm`` or ``rad/s``).
    """
    fig = _figure(11, 4.0)
    a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    target = float(np.nanmax(np.abs(ref[1]))) or 1.0
    for ax in (a1, a2):
        ax.plot(ref[0], ref[1], "k--", lw=1, label="reference")
        for label, t, y in curves:
            ax.plot(t, y, lw=1.6, color=COLORS.get(label), label=label)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"speed [{unit}]")
        ax.grid(alpha=0.3)
    a1.set_title(title)
    a1.legend(loc="lower right", fontsize=8)
    peak_t = max(float(t[np.nanargmax(y)]) for _, t, y in curves)
    a2.set_xlim(0.0, min(float(ref[0][-1]), max(3 * peak_t, 1e-3)))
    a2.set_ylim(0.85 * target, 1.2 * target)
    a2.set_title("zoom on overshoot and settling (2 % band)")
    a2.axhspan(0.98 * target, 1.02 * target, color="0.85", zorder=0)
    return png(fig)


def measured_steps(steps: Sequence[tuple[str, Mapping]]) -> bytes:
    """Measured speed steps (solid) and the twin's (dashed) per controller, in rpm.

    Args:
        steps: (label, {"t" [s], "vel" [rad/s], "vel_twin" [rad/s] or None, "target" [rad/s]}).
    """
    from twin.units import RPM_PER_RAD_S

    fig = _figure(11, 4.0)
    a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    target = 0.0
    for label, st in steps:
        t = np.asarray(st["t"], dtype=float)
        t = t - t[0]
        color = COLORS.get(label)
        target = float(st.get("target") or 0.0) * RPM_PER_RAD_S
        for ax in (a1, a2):
            ax.plot(t, np.asarray(st["vel"], dtype=float) * RPM_PER_RAD_S, color=color, lw=1.4, label=f"{label} machine")
            if st.get("vel_twin") is not None:
                vt = np.array([np.nan if v is None else v for v in st["vel_twin"]], dtype=float)
                ax.plot(t, vt * RPM_PER_RAD_S, color=color, lw=1.2, ls="--", label=f"{label} twin")
    for ax in (a1, a2):
        if target:
            ax.axhline(target, color="k", ls=":", lw=1)
        ax.set_xlabel("t from the step [s]")
        ax.set_ylabel("motor speed [rpm]")
        ax.grid(alpha=0.3)
    a1.set_title("speed steps: machine (solid), twin (dashed)")
    a1.legend(fontsize=7, loc="lower right")
    if target:
        a2.set_ylim(0.8 * target, 1.35 * target)
        a2.axhspan(0.98 * target, 1.02 * target, color="0.85", zorder=0)
    a2.set_title("zoom on overshoot and settling (2 % band)")
    return png(fig)


def convergence(histories: Mapping[str, Sequence[float | None]], *, title: str, ylabel: str) -> bytes:
    """Best cost per PSO iteration (the paper's Figures 7 and 9), log scale."""
    fig = _figure(7, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    for label, h in histories.items():
        y = np.array([np.nan if v is None else float(v) for v in h], dtype=float)
        if y.size == 0:
            continue
        positive = np.all(y[np.isfinite(y)] > 0)
        (ax.semilogy if positive else ax.plot)(np.arange(y.size), y, lw=1.6, marker="." if y.size < 30 else None,
                                               color=COLORS.get(label), label=label)
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    if histories:
        ax.legend(fontsize=8)
    return png(fig)


def metrics_vs_paper(rows: Mapping[str, Mapping[str, float]], paper: Mapping[str, Mapping[str, float]], *,
                     title: str) -> bytes:
    """Table 1 as grouped bars: the twin's overshoot / peak / settling time beside the paper's."""
    fig = _figure(11, 3.6)
    labels = list(rows)
    x = np.arange(len(labels))
    for i, (key, name) in enumerate(METRICS):
        ax = fig.add_subplot(1, 3, i + 1)
        twin = [rows[r].get(key) for r in labels]
        pap = [(paper.get(r) or {}).get(key) for r in labels]
        ax.bar(x - 0.2, [v if _finite(v) else 0.0 for v in twin], 0.4, label="twin",
               color=[COLORS.get(r, "tab:gray") for r in labels])
        ax.bar(x + 0.2, [v if _finite(v) else 0.0 for v in pap], 0.4, label="paper", color="0.6", hatch="//")
        ax.set_xticks(x, labels, rotation=15, fontsize=8)
        ax.set_title(name)
        ax.grid(alpha=0.3, axis="y")
        if i == 0:
            ax.legend(fontsize=8)
    fig.suptitle(title)
    return png(fig)


def params_with_intervals(params: Mapping[str, float | None], ci95: Mapping[str, Sequence[float] | None],
                          nominal: Mapping[str, float | None]) -> bytes:
    """Matched parameters with their 95 % intervals and the nominal start, relative to the value.

    The axis is the deviation from the matched value in % (linear) when everything lies
    within a factor 3 of it, else the ratio to it on a log axis.
    """
    names = [k for k, v in params.items() if _finite(v) and v != 0]
    rel: dict[str, dict] = {}
    for k in names:
        v = float(params[k])
        ci = ci95.get(k)
        nom = nominal.get(k)
        rel[k] = {"ci": sorted((ci[0] / v, ci[1] / v)) if ci is not None and _finite(ci[0]) and _finite(ci[1]) else None,
                  "nom": nom / v if _finite(nom) else None}
    ratios = [r for d in rel.values() for r in ((d["ci"] or []) + ([d["nom"]] if d["nom"] is not None else []))]
    log_axis = bool(ratios) and (min(ratios) <= 1 / 3 or max(ratios) >= 3)
    x = (lambda r: r) if log_axis else (lambda r: 100.0 * (r - 1.0))
    fig = _figure(7, 0.6 * max(len(names), 2) + 1.2)
    ax = fig.add_subplot(1, 1, 1)
    for y, k in enumerate(names):
        d = rel[k]
        if d["ci"] is not None:
            ax.plot([x(d["ci"][0]), x(d["ci"][1])], [y, y], color="tab:blue", lw=5, solid_capstyle="butt",
                    label="95 % interval" if y == 0 else None)
        ax.plot([x(1.0)], [y], "o", color="k", ms=4, label="matched" if y == 0 else None)
        if d["nom"] is not None:
            ax.plot([x(d["nom"])], [y], "x", color="tab:red", ms=8, label="nominal start" if y == 0 else None)
    ax.set_yticks(range(len(names)), names)
    if log_axis:
        ax.set_xscale("log")
        ax.set_xlabel("value / matched value [-]")
    else:
        ax.set_xlabel("deviation from the matched value [%]")
    ax.set_title("matched parameters: 95 % intervals and the nominal start")
    ax.grid(alpha=0.3, which="both", axis="x")
    if names:
        ax.legend(fontsize=8, loc="best")
    return png(fig)


def signals(t: np.ndarray, channels: Mapping[str, tuple[np.ndarray, str]], *, twin: Mapping[str, np.ndarray] | None = None,
            title: str = "") -> bytes:
    """Recorded channels over time, one panel each; the twin's where given (dashed)."""
    names = list(channels)
    fig = _figure(11, 1.9 * max(len(names), 1) + 0.6)
    axes = [fig.add_subplot(len(names), 1, i + 1) for i in range(len(names))] if names else []
    step = max(1, len(t) // 20000)  # plot at most ~20k points per channel
    for ax, name in zip(axes, names):
        y, unit = channels[name]
        ax.plot(t[::step], np.asarray(y)[::step], lw=0.8, color="k", label="physical" if twin else name)
        if twin is not None and name in twin:
            ax.plot(t[::step], np.asarray(twin[name])[::step], lw=0.8, color="tab:blue", ls="--", label="twin")
            ax.legend(fontsize=7, loc="upper right")
        ax.set_ylabel(f"{name} [{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
    if axes:
        axes[-1].set_xlabel("t [s]")
        axes[0].set_title(title)
    return png(fig)


def gap_by_regime(where: Sequence[Mapping]) -> bytes:
    """Where: time share vs gap share per regime, and rms before / after per regime."""
    fig = _figure(11, 3.8)
    names = [w["regime"] for w in where]
    x = np.arange(len(names))
    a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    a1.bar(x - 0.2, [w.get("time_share") or 0.0 for w in where], 0.4, label="time share")
    a1.bar(x + 0.2, [w.get("gap_share") or 0.0 for w in where], 0.4, label="gap share")
    a1.set_xticks(x, names, rotation=15, fontsize=8)
    a1.set_title("held-out gap by regime (share of squared gap)")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3, axis="y")
    a2.bar(x - 0.2, [w.get("rms_before") or 0.0 for w in where], 0.4, label="matched twin", color="0.4")
    a2.bar(x + 0.2, [w.get("rms_after") or 0.0 for w in where], 0.4, label="with selected effects", color="tab:red")
    a2.set_xticks(x, names, rotation=15, fontsize=8)
    a2.set_title("gap rms per regime, before / after")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3, axis="y")
    return png(fig)


def gap_by_position(by_position: Sequence[Mapping], unit: str) -> bytes:
    """Held-out gap rms per position bin (a pose-dependent gap: gravity, cogging)."""
    fig = _figure(7, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    centres = [0.5 * (b["lo"] + b["hi"]) for b in by_position]
    widths = [0.9 * (b["hi"] - b["lo"]) for b in by_position]
    ax.bar(centres, [b.get("rms") or 0.0 for b in by_position], width=widths, color="tab:purple")
    ax.set_xlabel("position [rad or m]")
    ax.set_ylabel(f"gap rms [{unit}]")
    ax.set_title("held-out gap by position")
    ax.grid(alpha=0.3, axis="y")
    return png(fig)


def gap_by_frequency(before: Mapping, after: Mapping | None) -> bytes:
    """Share of the gap power per frequency band, before / after adding the selected effects."""
    fig = _figure(7, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    bands = before.get("bands") or []
    labels = [f"{b['lo_hz']:.3g}-{b['hi_hz']:.3g} Hz" for b in bands]
    x = np.arange(len(bands))
    ax.bar(x - 0.2, [b.get("power_share") or 0.0 for b in bands], 0.4, label="matched twin", color="0.4")
    if after and after.get("bands"):
        ax.bar(x + 0.2, [b.get("power_share") or 0.0 for b in after["bands"]], 0.4, label="with selected effects",
               color="tab:red")
    ax.set_xticks(x, labels, fontsize=8)
    peak = before.get("peak_hz")
    ax.set_title("gap power by frequency band" + (f" (peak {peak:.3g} Hz)" if _finite(peak) else ""))
    ax.set_ylabel("share of gap power [-]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    return png(fig)


def candidate_reductions(candidates: Sequence[Mapping]) -> bytes:
    """Which: held-out gap reduction of each effect alone, significant ones coloured."""
    fig = _figure(7, 0.45 * max(len(candidates), 2) + 1.3)
    ax = fig.add_subplot(1, 1, 1)
    names = [c["effect"] for c in candidates]
    vals = [100.0 * (c.get("reduction") or 0.0) for c in candidates]
    colors = ["tab:green" if c.get("significant") else "0.6" for c in candidates]
    y = np.arange(len(names))
    ax.barh(y, vals, color=colors)
    ax.set_yticks(y, names, fontsize=8)
    ax.invert_yaxis()
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("held-out gap removed [%] (green: significant)")
    ax.set_title("each effect alone on the matched twin")
    ax.grid(alpha=0.3, axis="x")
    return png(fig)


def pareto_fronts(fronts: Mapping[str, Sequence[Sequence[float]]], objectives: Sequence[str]) -> bytes:
    """Pairwise projections of each family's front: ``fronts`` {family: points [n, k]}."""
    pairs = [(a, b) for a in range(len(objectives)) for b in range(a + 1, len(objectives))] or [(0, 0)]
    fig = _figure(4.2 * len(pairs), 3.8)
    for j, (a, b) in enumerate(pairs):
        ax = fig.add_subplot(1, len(pairs), j + 1)
        for name, pts in fronts.items():
            F = np.asarray(pts, dtype=float).reshape(-1, len(objectives))
            ax.scatter(F[:, a], F[:, b], s=12, label=f"{name} ({len(F)})", color=COLORS.get(name))
        ax.set_xlabel(objectives[a])
        ax.set_ylabel(objectives[b])
        ax.grid(alpha=0.3)
        if j == 0:
            ax.legend(fontsize=8)
    return png(fig)


def inertia_sweep(factors: Sequence[float], sets: Mapping[str, Mapping[str, Sequence[float | None]]]) -> bytes:
    """Overshoot [%] and settling time [s] over the inertia factor, one line per gain set."""
    fig = _figure(9, 3.6)
    for j, (key, label) in enumerate((("overshoot_pct", "overshoot [%]"), ("settling_time_s", "settling time [s]"))):
        ax = fig.add_subplot(1, 2, j + 1)
        for name, m in sets.items():
            y = np.array([np.nan if v is None else float(v) for v in m.get(key) or []], dtype=float)
            if y.size == len(factors):
                ax.plot(factors, y, marker="o", lw=1.6, label=name, color=COLORS.get(name))
        ax.set_xscale("log")
        ax.set_xlabel("J factor [-]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    return png(fig)


def bode(analysis) -> bytes:
    """Bode plots of both open loops of a ``twin.frequency.CascadeAnalysis``, margins marked (twin.bode)."""
    from twin.bode import draw_bode

    fig = _figure(11, 7)
    draw_bode(fig, analysis)
    return png(fig)


__all__ = ["png", "image_png", "step_responses", "measured_steps", "convergence", "metrics_vs_paper", "params_with_intervals",
           "signals", "gap_by_regime", "gap_by_position", "gap_by_frequency", "candidate_reductions", "bode"]

