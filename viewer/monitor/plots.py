"""The live plots panel: uPlot charts of axis-4 speed and effort, physical against twin."""

from __future__ import annotations

import math
import time

import numpy as np

from twin.units import RPM_PER_RAD_S
from viewer.monitor.recording import COLUMN_INDEX, Recording

MAX_PLOT_POINTS = 400
PLOT_CLOCK_LABEL = "sample time t [s]"  # the hidden series carrying each point's absolute time


class LivePlots:
    """The "Live plots" folder: one chart per quantity, for the series the recording has data for.

    Args:
        server: The ``viser.ViserServer``.
        recording: What is plotted.
        window_s: Time span shown [s].
    """

    PLOTS = (
        # (title, unit kind, ((column, label, colour, dashed), ...))
        ("Axis-4 speed", "speed", (("vel_ref", "reference", "#868e96", False), ("vel", "physical", "#e8590c", False),
                                    ("vel_twin", "twin", "#1c7ed6", True))),
        ("Axis-4 {effort}", "effort", (("effort", "physical {effort}", "#e8590c", False),
                                       ("effort_twin", "twin {effort}", "#1c7ed6", True))),
    )  # fmt: skip

    def __init__(self, server, recording: Recording, window_s: float) -> None:
        self.server = server
        self.recording = recording
        self.window_s = float(window_s)
        self.plots: list = []  # (uplot handle, recording columns, scale, y range) per chart
        self.channels: frozenset[str] = frozenset()  # the recording's channels when the charts were built
        self._built = 0.0
        self._folder = None
        self._retired: list = []
        self.build()

    @property
    def speed_plot(self):
        """The speed chart's handle (None without data)."""
        return self.plots[0][0] if self.plots else None

    def build(self) -> None:
        """(Re)build the charts for the series the recording has data for.

        uPlot's auto-range fails on any NaN (the chart stays empty) and a twin sample
        may be missing (NaN) where the physical one exists, so each chart gets a fixed
        y range from the data seen so far (rounded out, 10 % margin); :meth:`update`
        rebuilds the charts when a new series gets data or a value leaves the range
        (new charts, not an option change: that would rebuild the chart in the browser).

        The x axis is time relative to the shown instant, x = t - t_now [s], over the
        fixed range [-window_s, 0]: it never moves, so the browser never rescales it.
        (viser's chart otherwise keeps x as bounds relative to the data's span and, on
        about one page load in four, picked up a bad one at creation: a 1 s span before
        the data, nothing drawn.) A hidden last series, :data:`PLOT_CLOCK_LABEL`, carries
        each point's absolute sample time t [s] (for the latency benchmark and the legend).
        """
        import viser.uplot as uplot

        rec = self.recording
        units = {"speed": rec.speed_unit, "effort": "A" if rec.effort_name == "i_q" else "N m"}
        self.channels = rec.channels()
        self._built = time.monotonic()
        if self._folder is not None:
            # Removed one frame later, after its last update: a remove that overtook an
            # update would make the browser log "update non-existent component".
            self._retired.append(self._folder)
        self._folder = self.server.gui.add_folder("Live plots", order=4)
        self.plots = []
        with self._folder:
            for title, kind, lines in self.PLOTS:
                lines = [line for line in lines if line[0] in self.channels]
                if not lines:
                    continue
                series = [uplot.Series(label="t - t_now [s]")] + [
                    uplot.Series(label=f"{label.format(effort=rec.effort_name)} [{units[kind]}]", stroke=colour, width=2,
                                 **({"dash": (6.0, 3.0)} if dashed else {}))
                    for _, label, colour, dashed in lines
                ] + [uplot.Series(label=PLOT_CLOCK_LABEL, show=False, scale="clock")]  # fmt: skip
                scale = RPM_PER_RAD_S if kind == "speed" and rec.speed_unit == "rpm" else 1.0
                columns = [COLUMN_INDEX[line[0]] for line in lines]
                y_range = _nice_range(rec.rows[:, columns] * scale, margin=0.5 if rec.live else 0.1)
                empty = tuple(np.zeros(0) for _ in series)
                handle = self.server.gui.add_uplot(
                    data=empty, series=tuple(series), title=title.format(effort=rec.effort_name),
                    scales={"x": {"time": False, "auto": False, "range": (-self.window_s, 0.0)},
                            "y": {"auto": False, "range": y_range}, "clock": {"auto": True}},
                    axes=(uplot.Axis(), uplot.Axis(size=64)), aspect=1.6,
                )  # fmt: skip
                self.plots.append((handle, columns, scale, y_range))

    def update(self, window: np.ndarray, t_now: float) -> frozenset[str]:
        """Send the window's samples (decimated) to the charts, x = t - t_now [s].

        Returns:
            The channels that got data since the charts were last built (they are rebuilt then).
        """
        while self._retired:
            self._retired.pop().remove()
        if len(window) < 2:
            return frozenset()  # uPlot fails on a one-point x range ("Invalid array length")
        stride = max(1, int(math.ceil(len(window) / MAX_PLOT_POINTS)))
        w = window[::-1][::stride][::-1]  # decimate, keeping the newest sample
        now = time.monotonic()
        outside = now - self._built > 1.0 and any(_leaves(w[:, c] * s, r) for _, c, s, r in self.plots)
        channels = self.recording.channels()
        arrived = channels - self.channels
        if channels != self.channels or outside:
            self.build()  # a series got data (the twin after matching) or left the range
        for handle, columns, scale, _ in self.plots:
            handle.data = (w[:, 0] - t_now, *(w[:, columns] * scale).T, w[:, 0])
        return arrived


def _leaves(values: np.ndarray, y_range: tuple[float, float]) -> bool:
    """Whether any finite value lies outside y_range."""
    finite = values[np.isfinite(values)]
    return bool(finite.size) and (finite.min() < y_range[0] or finite.max() > y_range[1])


def _nice_range(values: np.ndarray, margin: float = 0.1) -> tuple[float, float]:
    """A y range over the finite values plus ``margin`` x their span each side, rounded out to a 1-2-5 step."""
    finite = values[np.isfinite(values)]
    if not finite.size:
        return (-1.0, 1.0)
    lo, hi = float(finite.min()), float(finite.max())
    pad = margin * max(hi - lo, 1e-3 * max(abs(lo), abs(hi)), 1e-6)
    lo, hi = lo - pad, hi + pad
    raw = (hi - lo) / 10.0
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)
    return (math.floor(lo / step) * step, math.ceil(hi / step) * step)

