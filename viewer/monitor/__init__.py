"""The browser 3D monitor (viser): the arm live or replayed, its twin as a ghost, live plots, controls.

``build_monitor(MonitorConfig(...), replay=, db=)`` gives the :class:`Monitor` the CLI
serves (``servotwin monitor``). The package, one concept per module:

- :mod:`~viewer.monitor.recording`: the table of samples shown (:class:`Recording`,
  its :data:`COLUMNS`), from axis logs or stored runs;
- :mod:`~viewer.monitor.playback`: the replay clock and the render thread's schedule;
- :mod:`~viewer.monitor.sources`: the live sources (the built-in MuJoCo simulation, a
  store's newest run) and the stored-run replay;
- :mod:`~viewer.monitor.config`: :class:`MonitorConfig`;
- :mod:`~viewer.monitor.app`: the :class:`Monitor` (server, panels, render thread), with
  its parts :mod:`~viewer.monitor.arms` (the 3D scene), :mod:`~viewer.monitor.plots`
  (the charts), :mod:`~viewer.monitor.resolution` (the 3D view's resolution, the page's
  own choice) and :mod:`~viewer.monitor.action_panel` (the action buttons);
- :mod:`~viewer.monitor.actions`: matching, tuning, sending gains and the server-side
  write guard :func:`refusal` (the only module here that imports :mod:`tuning`);
- :mod:`~viewer.monitor.network`: the port probe, the reachable addresses, the warning;
- :mod:`~viewer.monitor.build`: :func:`build_monitor`, the assembly.

Importing this package is light (numpy, twin.errors): viser, MuJoCo and tuning are
imported where they are used.
"""

from viewer.monitor.actions import ACTION_LABELS, ActionState, refusal, replay_twin, send_action, writes
from viewer.monitor.app import Monitor
from viewer.monitor.build import build_monitor
from viewer.monitor.config import LOW_PIXEL_RATIO, MonitorConfig
from viewer.monitor.network import PortInUseError, check_port_free, exposure_warning, listen_addresses
from viewer.monitor.playback import PLAYBACK_SPEEDS, Playback, next_deadline
from viewer.monitor.plots import MAX_PLOT_POINTS, PLOT_CLOCK_LABEL
from viewer.monitor.recording import (COLUMN_INDEX, COLUMNS, JOINT_ANGLES, JOINTS, TWIN_JOINT_ANGLES, Recording,
                                      recording_from_axis_log, recording_from_columns)
from viewer.monitor.resolution import ADAPT_JS
from viewer.monitor.sources import DemoArmSimulation, StoreFollower, recording_from_store

__all__ = [
    "ACTION_LABELS", "ADAPT_JS", "COLUMNS", "COLUMN_INDEX", "JOINTS", "JOINT_ANGLES", "LOW_PIXEL_RATIO", "MAX_PLOT_POINTS",
    "PLAYBACK_SPEEDS", "PLOT_CLOCK_LABEL", "TWIN_JOINT_ANGLES",
    "ActionState", "DemoArmSimulation", "Monitor", "MonitorConfig", "Playback", "PortInUseError", "Recording",
    "StoreFollower",
    "build_monitor", "check_port_free", "exposure_warning", "listen_addresses", "next_deadline", "recording_from_axis_log",
    "recording_from_columns", "recording_from_store", "refusal", "replay_twin", "send_action", "writes",
]  # fmt: skip
