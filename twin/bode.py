"""Bode plot of both open loops of a :class:`twin.frequency.CascadeAnalysis`, margins marked.

:func:`draw_bode` draws on a matplotlib ``Figure`` the caller made (no pyplot global
state): per loop (speed left, current right) the magnitude of L [dB] with the closed
loop |T| dashed, and the phase of L [deg]; the gain crossover with the phase margin
(an arrow from -180 deg to arg L), the phase crossover with the gain margin (an arrow
from |L| to 0 dB) and the Nyquist frequency pi/dt. An unstable loop is drawn without
margins and titled "unstable". Used by ``servotwin analyze --plot`` and by the reports
(``viewer.figures.bode``).
"""

from __future__ import annotations

import math

import numpy as np

from twin.frequency import CascadeAnalysis, LoopMargins, frequency_grid

PLOT_POINTS_PER_DECADE = 60
"""Plot grid density [points/decade] (the margins come from the exact crossings, not this grid)."""


def _phase_deg(lw: np.ndarray) -> np.ndarray:
    ph = np.degrees(np.unwrap(np.angle(lw)))
    return ph - 360.0 * math.floor((ph[0] + 270.0) / 360.0)       # first sample in [-270, 90)


def _one_loop(ax_mag, ax_ph, name: str, open_loop, closed, m: LoopMargins, dt: float) -> None:
    w = frequency_grid(dt, per_decade=PLOT_POINTS_PER_DECADE)
    lw = open_loop(w)
    mag = 20.0 * np.log10(np.abs(lw))
    ph = _phase_deg(lw)
    ax_mag.semilogx(w, mag, lw=1.5, label="open loop |L|")
    ax_mag.semilogx(w, 20.0 * np.log10(np.abs(closed(w))), "--", lw=1.0, label="closed loop |T|")
    ax_ph.semilogx(w, ph, lw=1.5)
    ax_mag.axhline(0.0, color="k", lw=0.6)
    for ax in (ax_mag, ax_ph):
        ax.axvline(math.pi / dt, color="grey", lw=0.6, ls=":")
        ax.grid(alpha=0.3, which="both")
    title = f"{name} loop" + ("" if m.stable else " (unstable: no margins)")
    ax_mag.set_title(title)
    ax_mag.set_ylabel("magnitude [dB]")
    ax_ph.set_ylabel("phase [deg]")
    ax_ph.set_xlabel("frequency [rad/s]")
    if m.gain_crossover_rad_s is not None:
        wc = m.gain_crossover_rad_s
        p180 = float(np.interp(math.log(wc), np.log(w), ph)) - m.phase_margin_deg
        ax_mag.axvline(wc, color="tab:green", lw=0.8)
        ax_ph.axvline(wc, color="tab:green", lw=0.8)
        ax_ph.axhline(p180, color="k", lw=0.6)
        ax_ph.annotate("", xy=(wc, p180 + m.phase_margin_deg), xytext=(wc, p180),
                       arrowprops={"arrowstyle": "->", "color": "tab:green"})
        left = wc > math.sqrt(w[0] * w[-1]) * 10.0             # near Nyquist: label on the left of the line
        ax_ph.text(wc / 1.15 if left else wc * 1.15, p180 + 0.5 * m.phase_margin_deg,
                   f"PM {m.phase_margin_deg:.1f}° at {wc:.4g} rad/s", color="tab:green", fontsize=8,
                   ha="right" if left else "left")
    if m.phase_crossover_rad_s is not None:
        wp = m.phase_crossover_rad_s
        ax_mag.axvline(wp, color="tab:red", lw=0.8)
        ax_mag.annotate("", xy=(wp, 0.0), xytext=(wp, -m.gain_margin_db),
                        arrowprops={"arrowstyle": "->", "color": "tab:red"})
        ax_mag.text(wp / 1.15, -0.5 * m.gain_margin_db - 0.06 * abs(np.ptp(mag[np.isfinite(mag)])),
                    f"GM {m.gain_margin_db:.1f} dB\nat {wp:.4g} rad/s", color="tab:red", fontsize=8, ha="right",
                    va="top")
    extra = [f"Ms {m.ms:.3f}" if m.ms is not None else None,
             f"BW {m.bandwidth_rad_s:.4g} rad/s" if m.bandwidth_rad_s is not None else None,
             f"slope {m.phase_slope_deg_per_decade:.1f}°/dec" if m.phase_slope_deg_per_decade is not None else None]
    text = ", ".join(e for e in extra if e)
    if text:
        ax_mag.text(0.02, 0.04, text, transform=ax_mag.transAxes, fontsize=8)
    ax_mag.legend(loc="upper right", fontsize=8)


def draw_bode(fig, analysis: CascadeAnalysis, *, title: str | None = None) -> None:
    """Draw the Bode plots of both loops of ``analysis`` on ``fig`` (a 2x2 grid of axes)."""
    axes = fig.subplots(2, 2, sharex="col")
    lp = analysis.loops
    _one_loop(axes[0, 0], axes[1, 0], "speed", lp.speed_open, lp.speed_closed, analysis.speed, lp.dt_speed)
    _one_loop(axes[0, 1], axes[1, 1], "current", lp.current_open, lp.current_closed, analysis.current, lp.dt)
    g = lp.gains
    fig.suptitle(title or f"{lp.plant.name}, {g.kind}: " + ", ".join(f"{k} {v:.4g}" for k, v in g.as_dict().items()),
                 fontsize=9)


def save_bode(path, analysis: CascadeAnalysis, *, dpi: int = 110) -> None:
    """Write the Bode figure of ``analysis`` to ``path`` (format from the extension; Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7), dpi=dpi)
    FigureCanvasAgg(fig)
    draw_bode(fig, analysis)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)


__all__ = ["draw_bode", "save_bode"]
