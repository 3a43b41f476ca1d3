"""The browser 3D monitor: the arm live or replayed, its twin as a ghost, live plots, controls.

A :class:`Monitor` serves one viser page (bound to 127.0.0.1 unless told otherwise):

- the ER20C-like arm from the URDF and, over it, the twin as a translucent ghost
  (:class:`~viewer.monitor.arms.ArmScene`);
- a gap indicator on the effort channel (colour graded, see :mod:`viewer.scene`);
- live uPlot charts (:class:`~viewer.monitor.plots.LivePlots`): axis-4 speed reference /
  physical / twin [rpm], i_q of both [A];
- the 3D view at the browser's own resolution, lowered by each page that draws too few
  frames per second, or at a fixed ``pixel_ratio`` (:mod:`viewer.monitor.resolution`);
- replay controls (play / pause, speed, timeline scrubber) when replaying;
- drive parameters and controller gains with their history (from the store), and buttons
  that run matching and tuning in a worker thread and send gains after a confirmation
  (:class:`~viewer.monitor.action_panel.ActionPanel`). An action that writes to the store
  runs only with ``allow_update``; the server refuses it otherwise, whatever a client
  sends (:func:`viewer.monitor.actions.refusal`).

The render thread draws the recording's state at ``rate_hz``. Nothing heavy runs on
viser's event loop: GUI callbacks only set flags or start worker threads.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from twin.errors import TwinError
from viewer.monitor import actions as monitor_actions
from viewer.monitor.action_panel import ActionPanel
from viewer.monitor.arms import ArmScene
from viewer.monitor.config import MonitorConfig
from viewer.monitor.network import PortInUseError, check_port_free, listen_addresses, port_in_use_message
from viewer.monitor.playback import PLAYBACK_SPEEDS, Playback, next_deadline
from viewer.monitor.plots import LivePlots
from viewer.monitor.recording import COLUMN_INDEX, Recording
from viewer.monitor.resolution import add_resolution_note, install_resolution_policy
from viewer.monitor.sources import entry_field
from viewer.scene import GAP_WINDOW_S, Gap, grade_gap, matte_materials, simplify_meshes

DRIVE_KEYS = ("J", "B", "R", "L")
GAINS_KEYS = ("kp_i", "ki_i", "lam_i", "kp_s", "ki_s", "lam_s")


class Monitor:
    """The viser monitor for one recording (live or replayed).

    Args:
        config: Serving options.
        recording: What to show. A live recording follows its newest row; a replay gets
            play / pause, speed and a timeline scrubber.
        urdf: ``yourdfpy.URDF`` of the arm (default: ``models.load_urdf()``).
        store: Optional ``twin.store.Store``: the parameter panels show its history.
        actions: Optional {"match": fn, "tune": fn, "send": fn}: each ``fn(progress)``
            runs in a worker thread (``progress(fraction, text)`` updates the bar) and
            returns a short markdown result. One that writes (:meth:`writes`) runs only
            with ``config.allow_update``.
        sources: Live sources started and stopped with the monitor (``start()``, ``stop()``).
    """

    def __init__(
        self,
        config: MonitorConfig,
        recording: Recording,
        *,
        urdf=None,
        store=None,
        actions: dict[str, Callable] | None = None,
        sources: tuple = (),
    ) -> None:
        self.config = config
        self.recording = recording
        self.store = store
        self.actions = dict(actions or {})
        self.sources = tuple(sources)
        self._urdf = urdf
        self.server = None
        self.frames_sent = 0
        self.meshes_simplified = False  # set by start(): False without manifold3d (or mesh_tolerance_m None)
        self.current_time = 0.0
        self._state: np.ndarray | None = None  # the row drawn last (its poses may follow half a period later)
        self.gap = Gap(float("nan"), float("nan"), "none")
        self.playback: Playback | None = None
        self.scene: ArmScene | None = None  # set by start()
        self.live_plots: LivePlots | None = None
        self.action_panel: ActionPanel | None = None
        self._stop = threading.Event()
        self._render_thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The port actually bound."""
        return self.server.get_port()

    @property
    def urls(self) -> list[str]:
        """Addresses to open in a browser, one per address listened on (:func:`listen_addresses`;
        carrying ``pixel_ratio`` as viser's ``fixedDpr`` option)."""
        options = f"?fixedDpr={self.config.pixel_ratio:g}" if self.config.pixel_ratio is not None else ""
        return [f"http://{f'[{a}]' if ':' in a else a}:{self.port}/{options}" for a in listen_addresses(self.config.host)]

    @property
    def url(self) -> str:
        """The first of :attr:`urls`."""
        return self.urls[0]

    def start(self) -> Monitor:
        """Bind the port, build the scene and the panels, start the render thread.

        Raises:
            PortInUseError: the port is taken (viser would silently move to the next one).
        """
        import viser

        if self._urdf is None:
            import models

            self._urdf = models.load_urdf()
        if self.config.mesh_tolerance_m is not None:
            self.meshes_simplified = simplify_meshes(self._urdf, self.config.mesh_tolerance_m)
        if not self.config.environment_map:
            matte_materials(self._urdf)
        check_port_free(self.config.host, self.config.port)
        server = viser.ViserServer(host=self.config.host, port=self.config.port, label="servotwin monitor", verbose=False)
        if self.config.port != 0 and server.get_port() != self.config.port:
            moved_to = server.get_port()
            server.stop()
            raise PortInUseError(port_in_use_message(self.config.host, self.config.port, f"viser moved to {moved_to}"))
        self.server = server
        try:
            self.scene = ArmScene(server, self._urdf, self.config, twin_visible="q4_twin" in self.recording.channels())
            self._build_panels()
        except Exception:
            server.stop()
            raise
        for source in self.sources:
            source.start()
        self._render_thread = threading.Thread(target=self._render_loop, name="monitor-render", daemon=True)
        self._render_thread.start()
        return self

    def stop(self) -> None:
        """Stop sources, the render thread and the server; the port is free afterwards."""
        self._stop.set()
        for source in self.sources:
            source.stop()
        if self._render_thread is not None:
            self._render_thread.join(timeout=5.0)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def wait(self) -> None:
        """Block until :meth:`stop` is called from another thread."""
        self._stop.wait()

    def __enter__(self) -> Monitor:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ parts
    @property
    def arm(self):
        """The physical arm's :class:`viewer.scene.ArmView` (after :meth:`start`)."""
        return self.scene.arm

    @property
    def ghost(self):
        """The twin's ghost, a :class:`viewer.scene.ArmView` (after :meth:`start`)."""
        return self.scene.ghost

    @property
    def plots(self) -> list:
        """The charts as (uplot handle, recording columns, scale, y range) (after :meth:`start`)."""
        return self.live_plots.plots

    @property
    def speed_plot(self):
        """The speed chart's handle (None without data)."""
        return self.live_plots.speed_plot

    @property
    def job(self) -> threading.Thread | None:
        """The worker thread of the last action started (None: none yet)."""
        return self.action_panel.job if self.action_panel is not None else None

    @property
    def status_md(self):
        """The actions' status line (markdown handle)."""
        return self.action_panel.status_md

    @property
    def match_button(self):
        """The "Run matching" button."""
        return self.action_panel.match_button

    @property
    def tune_button(self):
        """The "Run tuning" button."""
        return self.action_panel.tune_button

    @property
    def send_button(self):
        """The "Send gains" button."""
        return self.action_panel.send_button

    # ------------------------------------------------------------------ panels
    def _build_panels(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        # Docked at the right edge, the panel takes its width from the 3D canvas instead of
        # floating over it: fewer pixels to draw per 3D frame, and no arm hidden behind it.
        gui.main_panel.dock_right()
        self.source_md = gui.add_markdown(self._source_text(), order=0)
        self.gap_html = gui.add_html(self._gap_badge(), order=1)
        with gui.add_folder("View", order=2):
            self.show_arm = gui.add_checkbox("Physical arm", initial_value=True)
            self.show_ghost = gui.add_checkbox("Twin ghost", initial_value=self.ghost.visible)
            self.show_arm.on_update(lambda _: setattr(self.arm, "visible", self.show_arm.value))
            self.show_ghost.on_update(lambda _: setattr(self.ghost, "visible", self.show_ghost.value))
            self.resolution_html = add_resolution_note(gui, self.config)
        install_resolution_policy(gui, self.config)
        if not self.recording.live:
            self._build_replay_controls()
        self.live_plots = LivePlots(self.server, self.recording, self.config.window_s)
        with gui.add_folder("Drive parameters (matched)", expand_by_default=False, order=5):
            self.drive_md = gui.add_markdown(self._history_markdown("drive", DRIVE_KEYS))
        with gui.add_folder("Controller gains", expand_by_default=False, order=6):
            self.gains_md = gui.add_markdown(self._history_markdown("gains", GAINS_KEYS))
        self.action_panel = ActionPanel(self.server, self.actions, self.refusal, on_done=self._refresh_history)

    def _source_text(self) -> str:
        rec = self.recording
        return f"**Source:** {rec.title}" + (" (live)" if rec.live else " (replay)")

    def _build_replay_controls(self) -> None:
        gui = self.server.gui
        start, end = self.recording.span
        self.playback = Playback(start, end)
        with gui.add_folder("Replay", order=3):
            self.play_button = gui.add_button("Pause", icon=None)
            self.speed_dropdown = gui.add_dropdown("Speed", PLAYBACK_SPEEDS, initial_value="1x")
            step = max((end - start) / 2000.0, 1e-4)
            self.timeline = gui.add_slider("Time [s]", min=start, max=max(end, start + step), step=step, initial_value=start)

        @self.play_button.on_click
        def _(_) -> None:
            self.playback.playing = not self.playback.playing
            self.play_button.label = "Pause" if self.playback.playing else "Play"

        @self.speed_dropdown.on_update
        def _(_) -> None:
            self.playback.speed = float(self.speed_dropdown.value.rstrip("x"))

        @self.timeline.on_update
        def _(event) -> None:
            if event.client is not None:  # a person dragged it (not our own progress update)
                self.playback.seek(self.timeline.value)

    def _history_markdown(self, kind: str, keys: tuple[str, ...]) -> str:
        """Markdown table of the store's parameter sets of one kind, newest first."""
        if self.store is None:
            return "_No store connected (start with --db URL)._"
        try:
            history = list(self.store.params_history(kind))
        except TwinError as exc:
            return f"_Store unavailable: {exc}_"
        if not history:
            return f"_No {kind} parameter sets stored yet._"
        lines = ["| # | by | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 2)]
        for entry in list(reversed(history))[:8]:
            values = entry_field(entry, "values", {})
            values = values if isinstance(values, dict) else {}
            cells = [f"{values[k]:.4g}" if isinstance(values.get(k), (int, float)) else "-" for k in keys]
            lines.append(f"| {entry_field(entry, 'id', '')} | {entry_field(entry, 'produced_by', '')} | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def _refresh_history(self) -> None:
        """Re-read the parameter history (after an action, which may have saved a set)."""
        if self.store is not None:
            self.drive_md.content = self._history_markdown("drive", DRIVE_KEYS)
            self.gains_md.content = self._history_markdown("gains", GAINS_KEYS)

    # ------------------------------------------------------------------ actions
    def writes(self, name: str) -> bool:
        """Whether action ``name`` writes to the store (:func:`viewer.monitor.actions.writes`)."""
        return monitor_actions.writes(name, self.store)

    def refusal(self, name: str) -> str | None:
        """Why action ``name`` may not run here (None: it may); the server-side guard
        (:func:`viewer.monitor.actions.refusal`), checked when a click arrives."""
        return monitor_actions.refusal(name, available=self.actions, store=self.store, allow_update=self.config.allow_update)

    # ------------------------------------------------------------------ rendering
    def _gap_badge(self) -> str:
        gap = self.gap
        if gap.level == "none":
            text = "no twin data to compare"
        else:
            unit = "A" if self.recording.effort_name == "i_q" else "N m"
            text = f"{gap.rms:.3g} {unit} rms ({100 * gap.ratio:.1f} %)"
        return (
            f'<div id="gap-indicator" data-level="{gap.level}" style="padding:6px 10px;border-radius:6px;'
            f'color:white;font-weight:600;background:{gap.colour}">Gap ({self.recording.effort_name}): {text}</div>'
        )

    def _render_loop(self) -> None:
        """Plots at rate_hz on a fixed schedule (see :func:`next_deadline`); arm poses at
        scene_rate_hz, each half a period after the plots of its frame.

        The half-period offset keeps the two apart on the wire. Sent together (viser
        merges what is queued before its send loop runs, which on a loaded machine it
        often did: 1 plot update in 4), a plot update waits in the page's queue behind
        the pose for the next 3D frame and is drawn one frame later, where the next plot
        update often replaces it unseen. Alone, a plot update is applied on arrival
        whenever no pose is waiting.
        """
        period = 1.0 / self.config.rate_hz
        last = deadline = time.monotonic()
        slow_every = max(1, int(round(self.config.rate_hz / 5.0)))  # gap badge, slider: 5 Hz
        pose_every = max(1, int(round(self.config.rate_hz / min(self.config.scene_rate_hz, self.config.rate_hz))))
        while not self._stop.is_set():
            now = time.monotonic()
            wall_dt, last = now - last, now
            try:
                k = self.frames_sent
                self.render(wall_dt, slow=(k % slow_every == 0), poses=False)
                if k % pose_every == 0 and self._state is not None:
                    self._stop.wait(max(0.0, deadline + 0.5 * period - time.monotonic()))
                    self.scene.pose(self._state)
            except Exception as exc:  # keep serving; show what broke
                if self.server is not None:
                    self.status_md.content = f"_Render error: {type(exc).__name__}: {exc}_"
            now = time.monotonic()
            deadline = next_deadline(deadline, now, period)
            self._stop.wait(max(0.0, deadline - now))

    def render(self, wall_dt: float = 0.0, *, slow: bool = True, poses: bool = True) -> None:
        """Draw the state at the current time: plots, poses (``poses``: at once, after the
        plots), gap and timeline (``slow``). Called by the render thread."""
        rec = self.recording
        if not len(rec.rows):
            return
        if self.playback is not None:
            t = self.playback.advance(wall_dt)
        else:
            t = rec.span[1]
        self._state = state = rec.at(t)
        window = rec.window(t, self.config.window_s)
        # Plots first, flushed as their own message window: the browser applies a window
        # that holds only GUI updates at once, while one with scene updates waits for the
        # next 3D frame (slow with software WebGL), which would hold the plots back too.
        if "q4_twin" in self.live_plots.update(window, t):
            self.show_ghost.value = True  # the twin just arrived (e.g. matching): show its ghost
        self.server.flush()
        if poses:
            self.scene.pose(state)
        if slow:
            gap_rows = rec.window(t, GAP_WINDOW_S)
            self.gap = grade_gap(gap_rows[:, COLUMN_INDEX["effort"]], gap_rows[:, COLUMN_INDEX["effort_twin"]])
            for handle, content in ((self.gap_html, self._gap_badge()), (self.source_md, self._source_text())):
                if handle.content != content:  # the source is named once a store run is found
                    handle.content = content
            if self.playback is not None:
                self.timeline.value = float(min(max(t, self.timeline.min), self.timeline.max))
        self.current_time = t
        self.frames_sent += 1
