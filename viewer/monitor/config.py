"""How the monitor serves and what it shows: :class:`MonitorConfig`, checked on creation."""

from __future__ import annotations

from dataclasses import dataclass

from twin.errors import ParameterError
from viewer.scene import DISPLAY_TOLERANCE_M

LOW_PIXEL_RATIO = 0.3  # the low-resolution 3D view for software WebGL (see MonitorConfig.pixel_ratio)


@dataclass(frozen=True)
class MonitorConfig:
    """How the monitor serves and what it shows.

    Attributes:
        host: Interface to bind (127.0.0.1: this machine only; 0.0.0.0: every interface).
        port: TCP port; 0 lets the OS choose a free one.
        allow_update: Allows the actions that write to the store: "Send gains" (it still
            asks for confirmation) and, with a store, "Run matching" / "Run tuning".
        rate_hz: Rate of plot updates sent to the browser [Hz].
        scene_rate_hz: Rate of arm pose updates [Hz] (at most ``rate_hz``). Each makes the
            browser draw 3D frames for 250 ms, so above 4 Hz the view redraws continuously
            either way; with software WebGL a 3D frame costs more than a plot update, and
            the page applies the plots queued behind a pose only at the next 3D frame.
            12 Hz: the plot rate went up by ~30 % against 20 Hz (bench/bench_monitor.py,
            5 interleaved pairs under load), and the arm still moves visibly smoothly
            (axis 4 turns <= 12 degrees between poses at its peak speed).
        pixel_ratio: Resolution of the 3D view relative to CSS pixels [-] (viser's
            ``fixedDpr`` page option, carried in :attr:`viewer.monitor.Monitor.url`). None (default):
            the browser's own, sharp on a GPU (viser lowers it to 0.75 x while frames
            are slow; the page to :data:`LOW_PIXEL_RATIO` below ``min_fps``).
            :data:`LOW_PIXEL_RATIO` (0.3) draws an eleventh of the pixels, blocky
            but readable: in software WebGL every 3D frame's pixels are drawn, resolved
            (4x MSAA) and read back, and the continuously redrawn view takes the CPU the
            plots need (bench/bench_monitor.py, 3 interleaved pairs at load ~10: 0.3
            against 0.35 gave 28.7 vs 25.7 Hz plot updates).
        min_fps: Without ``pixel_ratio``, each page drops its 3D view to
            :data:`LOW_PIXEL_RATIO` when it draws fewer frames per second than this
            (judged over 3 s after the first 3 s; :data:`viewer.monitor.resolution.ADAPT_JS`) and says so in the
            View panel; 0: never (the browser's own resolution stays).
        environment_map: Light the arm with viser's HDRI environment map (image-based
            lighting: costly per pixel in software WebGL) instead of plain lights.
        mesh_tolerance_m: Draw the arms with meshes simplified to this tolerance [m]
            (:func:`viewer.scene.simplify_meshes`; 4 mm: a third of the triangles, no
            visible change); None: the model's full meshes.
        window_s: Time span shown in the plots [s].
        ghost_offset: Offset of the twin's ghost from the physical arm [m] (0: overlaid).
    """

    host: str = "127.0.0.1"
    port: int = 8080
    allow_update: bool = False
    rate_hz: float = 40.0
    scene_rate_hz: float = 12.0
    pixel_ratio: float | None = None
    min_fps: float = 20.0
    environment_map: bool = False
    mesh_tolerance_m: float | None = DISPLAY_TOLERANCE_M
    window_s: float = 5.0
    ghost_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ParameterError(f"monitor port {self.port!r} is out of range; use 0 (any free port) .. 65535")
        if not 1.0 <= self.rate_hz <= 240.0:
            raise ParameterError(f"monitor rate_hz {self.rate_hz} is out of range; use 1 .. 240 Hz")
        if not 1.0 <= self.scene_rate_hz <= 240.0:
            raise ParameterError(f"monitor scene_rate_hz {self.scene_rate_hz} is out of range; use 1 .. 240 Hz")
        if self.pixel_ratio is not None and not 0.1 <= self.pixel_ratio <= 4.0:
            raise ParameterError(f"monitor pixel_ratio {self.pixel_ratio} is out of range; use 0.1 .. 4 or None (adaptive)")
        if not 0.0 <= self.min_fps <= 1000.0:
            raise ParameterError(f"monitor min_fps {self.min_fps} is out of range; use 0 (never lower the resolution) .. 1000")
        if self.mesh_tolerance_m is not None and not 1e-4 <= self.mesh_tolerance_m <= 0.05:
            raise ParameterError(f"monitor mesh_tolerance_m {self.mesh_tolerance_m} is out of range; "
                                 "use 0.0001 .. 0.05 m or None (the full meshes)")
        if not 0.1 <= self.window_s <= 600.0:
            raise ParameterError(f"monitor window_s {self.window_s} is out of range; use 0.1 .. 600 s")
        if len(self.ghost_offset) != 3:
            raise ParameterError(f"monitor ghost_offset {self.ghost_offset!r} must be three numbers [m]")
