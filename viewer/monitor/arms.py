"""The 3D scene: lights, floor and camera, the physical arm and over it the twin's ghost."""

from __future__ import annotations

import numpy as np

from viewer.monitor.config import MonitorConfig
from viewer.monitor.recording import JOINT_ANGLES, TWIN_JOINT_ANGLES
from viewer.scene import GHOST_RGBA, ArmView


class ArmScene:
    """The scene of one monitor: both arms, posed together from a row of the recording.

    Args:
        server: The ``viser.ViserServer``.
        urdf: ``yourdfpy.URDF`` of the arm.
        config: Lighting (``environment_map``) and the ghost's offset.
        twin_visible: Show the ghost from the start (the twin has data).
    """

    def __init__(self, server, urdf, config: MonitorConfig, *, twin_visible: bool) -> None:
        self.server = server
        scene = server.scene
        scene.set_up_direction("+z")
        # No shadow maps: with software WebGL each shadow pass costs a large part of a frame.
        scene.configure_default_lights(cast_shadow=False)
        if not config.environment_map:
            # Image-based lighting samples the environment per pixel; a hemisphere light
            # gives the shaded sides the fill it would have given, at almost no cost.
            scene.configure_environment_map(None)
            scene.add_light_hemisphere("/fill", sky_color=(255, 255, 255), ground_color=(90, 90, 100), intensity=1.2,
                                       position=(0.0, 0.0, 1.0))  # direction: from its position to the origin
        # No shadow-catcher plane under the grid: nothing casts shadows, it would only cost pixels.
        self.floor = scene.add_grid("/floor", width=4.0, height=4.0, cell_size=0.25, section_size=1.0, position=(0.0, 0.0, 0.0),
                       shadow_opacity=0.0)  # fmt: skip
        self.arm = ArmView(server, urdf, "/arm")
        self.ghost = ArmView(server, urdf, "/twin", rgba=GHOST_RGBA, offset=config.ghost_offset)
        self.ghost.visible = twin_visible
        cam = server.initial_camera
        cam.position = (2.1, -2.0, 1.55)
        cam.look_at = (0.45, 0.0, 0.8)
        cam.up = (0.0, 0.0, 1.0)

    def pose(self, state: np.ndarray) -> None:
        """Both arms from one row, in one message window (they move together); the ghost
        follows the physical arm in joints the twin does not know."""
        with self.server.atomic():
            physical, twin = state[JOINT_ANGLES], state[TWIN_JOINT_ANGLES]
            self.arm.set_joints(physical)
            self.ghost.set_joints(np.where(np.isfinite(twin), twin, physical))
        self.server.flush()
