"""Drawing the arm in a viser scene: the physical arm, the twin's translucent ghost, the gap colour.

One :class:`ArmView` is one drawing of the URDF arm under its own root frame (viser's
``ViserUrdf`` does the meshes and the joint frames). The monitor makes two: the physical
arm in its own colours and the twin as a translucent blue ghost over it, so where the
two differ the gap is visible in 3D.

The gap indicator grades the current error on the effort channel (q-axis current, or
torque when a log has no current)::

    gap = rms(y_phys - y_twin) / max(rms(y_phys), floor)     over the last GAP_WINDOW_S

    green  gap <  GAP_GREEN_BELOW (10 %)   the twin reproduces the drive
    amber  gap <  GAP_AMBER_BELOW (25 %)   visible mismatch: re-match soon
    red    gap >= GAP_AMBER_BELOW          the twin is not trustworthy: re-match / diagnose

The thresholds follow the matching accuracy the project expects: a matched twin on real
data reaches a few percent (the EMPS reference model has 4-6 % relative force error), so
10 % leaves room for noise, and 25 % means a missing effect or drifted parameters. The
floor (``GAP_FLOOR`` [A or N m], default 0.5) keeps the ratio meaningful near standstill,
where the measured effort itself is close to zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.metrics import rms

GAP_WINDOW_S = 0.5
GAP_GREEN_BELOW = 0.10
GAP_AMBER_BELOW = 0.25
GAP_FLOOR = 0.5

GHOST_RGBA = (0.35, 0.62, 1.0, 0.38)
# A pose is sent only when some joint moved by more than this [rad]: 1e-4 rad moves the
# flange of a ~1.7 m arm by < 0.2 mm, far below a pixel, so nothing visible is dropped.
POSE_TOLERANCE_RAD = 1e-4
GAP_COLOURS = {"green": "#2f9e44", "amber": "#f08c00", "red": "#e03131", "none": "#868e96"}


@dataclass(frozen=True)
class Gap:
    """The graded sim-to-real gap on the effort channel.

    Attributes:
        rms: rms of the effort error over the window [A or N m] (NaN without a twin).
        ratio: rms error relative to max(rms of the measured effort, floor) [-].
        level: "green", "amber", "red", or "none" when there is nothing to compare.
    """

    rms: float
    ratio: float
    level: str

    @property
    def colour(self) -> str:
        """CSS colour of the level."""
        return GAP_COLOURS[self.level]


def grade_gap(measured: np.ndarray, twin: np.ndarray, floor: float = GAP_FLOOR) -> Gap:
    """Grade the effort gap of two aligned series (NaN samples are ignored).

    Args:
        measured: Effort of the physical axis over the window [A or N m].
        twin: Effort of the twin at the same instants [A or N m].
        floor: Smallest denominator [A or N m], so standstill does not inflate the ratio.

    Returns:
        The graded :class:`Gap`; level "none" when no sample pair is finite.
    """
    measured = np.asarray(measured, dtype=float)
    twin = np.asarray(twin, dtype=float)
    ok = np.isfinite(measured) & np.isfinite(twin)
    if not ok.any():
        return Gap(float("nan"), float("nan"), "none")
    gap = rms(measured[ok] - twin[ok])
    ratio = gap / max(rms(measured[ok]), floor)
    level = "green" if ratio < GAP_GREEN_BELOW else "amber" if ratio < GAP_AMBER_BELOW else "red"
    return Gap(gap, ratio, level)


def link_node_names(urdf, root: str) -> dict[str, str]:
    """Viser scene-node name of each joint's child frame, as ``ViserUrdf`` names them.

    Args:
        urdf: The ``yourdfpy.URDF`` (with its visual scene graph).
        root: Root node the URDF was added under (e.g. ``"/arm"``).

    Returns:
        {joint name: node name}, e.g. ``{"joint_1": "/arm/visual/base_link/link_1", ...}``.
    """
    graph = urdf.scene.graph
    names = {}
    for joint_name, joint in urdf.joint_map.items():
        frames, frame = [], joint.child
        while frame != graph.base_frame:
            frames.append(frame)
            frame = graph.transforms.parents[frame]
        names[joint_name] = "/".join([f"{root}/visual", *frames[::-1]])
    return names


MATTE_ROUGHNESS = 0.7

# Display meshes, simplified to this tolerance [m] (see simplify_meshes). In software
# WebGL (SwiftShader) a 3D frame costs by its triangles as much as by its pixels: the two
# arms' 9484 triangles took 24.6 of a frame's 29.7 ms of draw calls (bench/bench_monitor.py
# times each draw call; load ~8). At 4 mm, 66 % of them go (4742 -> 1614 per arm: the
# 48-facet cylinders keep ~12-16 facets where they are large; 12.3 of 17.2 ms), and no
# surface moves by more than 5.6 mm (measured): one CSS pixel in the monitor's default
# view (the arm, ~1.9 m, spans ~320 CSS pixels: ~6 mm each), so an edge shifts by a
# pixel at most at the browser's own resolution and by a third of one at pixel_ratio 0.3.
DISPLAY_TOLERANCE_M = 0.004


def simplify_meshes(urdf, tolerance_m: float = DISPLAY_TOLERANCE_M) -> bool:
    """Replace every visual mesh of the URDF by a simplified copy for display (in place).

    Uses manifold3d's edge collapse: the result keeps a subset of the vertices, stays a
    closed solid, and its surface moves by about ``tolerance_m`` at most (each collapse is
    bounded by it; successive ones can add up: 1.41 x at most on this arm, measured both
    ways by sampling the surfaces). Each link keeps its colour. The URDF's kinematics are
    untouched (only the visual scene's geometry changes).

    Args:
        urdf: The ``yourdfpy.URDF`` with its visual scene (closed, manifold link meshes).
        tolerance_m: Tolerance of each edge collapse [m] (> 0).

    Returns:
        True when simplified; False when manifold3d is not installed (the meshes stay as
        they are: correct, but a 3D frame costs ~1.7x in software WebGL).

    Raises:
        ValueError: ``tolerance_m`` is not positive, or a mesh is not a closed manifold.
    """
    import trimesh

    if not tolerance_m > 0.0:
        raise ValueError(f"simplify_meshes: tolerance_m must be > 0 [m], got {tolerance_m}")
    try:
        import manifold3d
    except ImportError:
        return False
    for name, mesh in list(urdf.scene.geometry.items()):
        solid = manifold3d.Manifold(manifold3d.Mesh(vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
                                                    tri_verts=np.asarray(mesh.faces, dtype=np.uint32)))  # fmt: skip
        if solid.is_empty():
            raise ValueError(f"simplify_meshes: visual mesh {name!r} is not a closed manifold ({solid.status()})")
        out = solid.simplify(tolerance_m).to_mesh()
        simple = trimesh.Trimesh(vertices=np.asarray(out.vert_properties, dtype=float)[:, :3],
                                 faces=np.asarray(out.tri_verts, dtype=np.int64))  # fmt: skip
        if isinstance(mesh.visual, trimesh.visual.ColorVisuals):
            simple.visual = trimesh.visual.ColorVisuals(simple, face_colors=np.tile(mesh.visual.main_color, (len(simple.faces), 1)))
        urdf.scene.geometry[name] = simple
    return True


def matte_materials(urdf) -> None:
    """Give every visual mesh of the URDF a matte, non-metallic material of its own colour (in place).

    The meshes carry plain per-face colours, which glTF (how viser ships meshes) turns into
    its default material: fully metallic. A metal only reflects its surroundings, so
    without viser's environment map (costly per pixel in software WebGL; the monitor
    leaves it off) the arm would look black. Matte materials are lit by plain lights.

    Args:
        urdf: The ``yourdfpy.URDF`` with its visual scene (geometries are replaced).
    """
    import trimesh
    from trimesh.visual.material import PBRMaterial

    for name, mesh in urdf.scene.geometry.items():
        if isinstance(mesh.visual, trimesh.visual.ColorVisuals):
            colour = mesh.visual.main_color  # the links are one colour each
            material = PBRMaterial(baseColorFactor=colour, metallicFactor=0.0, roughnessFactor=MATTE_ROUGHNESS)
            mesh.visual = trimesh.visual.TextureVisuals(material=material)


class ArmView:
    """One drawing of the arm: a root frame with the URDF's meshes and joint frames below.

    Args:
        server: The ``viser.ViserServer``.
        urdf: ``yourdfpy.URDF`` with meshes (two views may share one).
        root: Scene-node name of the root frame, e.g. ``"/arm"``.
        rgba: Colour override (r, g, b, opacity in 0..1) for every mesh, or None to keep
            the URDF's own materials.
        offset: Position of the root frame [m] (to show two arms side by side).
    """

    def __init__(self, server, urdf, root: str, *, rgba=None, offset=(0.0, 0.0, 0.0)) -> None:
        from viser.extras import ViserUrdf

        self.root = root
        self.root_frame = server.scene.add_frame(root, show_axes=False, position=tuple(offset))
        self._view = ViserUrdf(server, urdf, root_node_name=root, mesh_color_override=rgba)
        self.joint_names: tuple[str, ...] = self._view.get_actuated_joint_names()
        self.node_names = link_node_names(urdf, root)
        self.q = np.zeros(len(self.joint_names))
        self._drawn = self.q
        self._joints = self._revolute_joints()
        self._view.update_cfg(self.q)  # every frame's position and rotation once

    def _revolute_joints(self):
        """(frame handle, rotation of the joint origin (w, x, y, z), unit axis, index in q)
        for each actuated joint, or None when one is not a plain revolute joint.

        A revolute joint's frame is its origin rotated about its axis by q, and only the
        rotation changes: :meth:`_send` sets those 6 quaternions directly instead of
        ``ViserUrdf.update_cfg`` (the whole tree's forward kinematics and 16 pose
        setters): 0.6 instead of 3.1 ms of CPU per arm and pose (load average ~5), which
        was the render thread's largest cost.
        """
        from viser import transforms as tf

        frames = dict(zip((j.name for j in self._view._joint_map_values), self._view._joint_frames))
        joints = {j.name: j for j in self._view._joint_map_values}
        out = []
        for k, name in enumerate(self.joint_names):
            joint = joints.get(name)
            if joint is None or joint.type not in ("revolute", "continuous") or joint.mimic is not None:
                return None
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
            axis = np.asarray(joint.axis, dtype=float)
            out.append((frames[name], tf.SO3.from_matrix(origin[:3, :3]).wxyz, axis / np.linalg.norm(axis), k))
        return out

    def _send(self, q: np.ndarray) -> None:
        """Send the pose q [rad] to the browser."""
        if self._joints is None:
            self._view.update_cfg(q)
            return
        for frame, origin_wxyz, axis, k in self._joints:
            half = 0.5 * q[k]
            frame.wxyz = _quat_mul(origin_wxyz, np.array([math.cos(half), *(math.sin(half) * axis)]))

    def set_joints(self, q: np.ndarray) -> None:
        """Pose the arm (a hidden arm only remembers the pose; nothing is sent, nor for a
        pose within :data:`POSE_TOLERANCE_RAD` of the current one).

        Args:
            q: Joint angles in the URDF's actuated-joint order [rad]; NaN entries keep
                the previous angle of that joint.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != self.q.shape:
            raise ValueError(f"ArmView.set_joints: expected {self.q.shape[0]} joint angles, got shape {q.shape}")
        q = np.where(np.isfinite(q), q, self.q)
        if np.max(np.abs(q - self.q), initial=0.0) <= POSE_TOLERANCE_RAD:
            return  # not moved visibly: no message, no 3D frame in the browser
        self.q = q
        if self.root_frame.visible:  # a hidden arm is posed when shown again
            self._drawn = q
            self._send(q)

    @property
    def visible(self) -> bool:
        """Whether this drawing is shown."""
        return bool(self.root_frame.visible)

    @visible.setter
    def visible(self, value: bool) -> None:
        if value and not np.array_equal(self._drawn, self.q):
            self._drawn = self.q
            self._send(self.q)
        self.root_frame.visible = bool(value)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of two quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])  # fmt: skip
