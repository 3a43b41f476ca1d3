"""Off-screen MuJoCo renders of the arm for reports: key frames, the twin as a ghost.

Headless rendering needs an OpenGL backend chosen BEFORE ``mujoco`` is imported
(``MUJOCO_GL``; PyOpenGL reads ``PYOPENGL_PLATFORM`` once). :func:`select_gl_backend`
does that: it keeps a ``MUJOCO_GL`` the user set; otherwise it probes ``egl`` (Mesa,
Debian ``libegl1 libgl1-mesa-dri``) and then ``osmesa`` (Debian ``libosmesa6``) in a
short child process each (a failed backend cannot be swapped out inside one process)
and sets the first that works. When none works it raises :class:`RenderError` naming
the Debian packages to install.

Images come from the fixed camera ``overview`` of ``models/er20c/scene.xml``. The twin's
ghost: a second, segmentation render of the arm in the twin's pose gives the pixels the
twin's arm covers; they are blended translucent blue over the physical image and
outlined. Decided against drawing a second translucent arm into the same scene (one
model, ``mjv_addGeoms``): where the twin and the machine nearly coincide, which is the
normal case of a matched twin, the two surfaces z-fight into stripes; the overlay
tints the arm evenly instead and is always visible (drawn on top, no depth order).
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from twin.errors import TwinError

GL_BACKENDS = ("egl", "osmesa")
DEBIAN_PACKAGES = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6"}
CAMERA = "overview"
GHOST_RGB = (30.0, 130.0, 255.0)  # ghost colour [0..255]
GHOST_ALPHA = 0.45  # ghost opacity over the physical image [-]
PROBE_TIMEOUT_S = 60.0

_PROBE = """
import mujoco
from mujoco.rendering.classic import gl_context
ctx = gl_context.GLContext(16, 16)
ctx.make_current()
ctx.free()
"""


class RenderError(TwinError):
    """Off-screen rendering is not possible here (no working OpenGL backend)."""


def _gl_env(backend: str) -> dict[str, str]:
    env = dict(os.environ)
    env["MUJOCO_GL"] = backend
    env["PYOPENGL_PLATFORM"] = backend
    return env


def probe_gl_backend(backend: str, env: dict[str, str] | None = None) -> str | None:
    """Try an off-screen GL context of ``backend`` in a child process.

    Args:
        backend: ``egl`` or ``osmesa``.
        env: Environment of the child (default: this one with MUJOCO_GL set).

    Returns:
        None when it works, else the last line of the child's error.
    """
    if backend not in GL_BACKENDS:
        raise RenderError(f"GL backend {backend!r} unknown; valid options: {', '.join(GL_BACKENDS)}")
    child_env = dict(env if env is not None else os.environ)
    child_env.update(MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=child_env, capture_output=True, text=True,
                              timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return f"no answer within {PROBE_TIMEOUT_S:g} s"
    if done.returncode == 0:
        return None
    # the error itself, not what a half-made context's __del__ prints after it
    stderr = done.stderr.split("Exception ignored in")[0]
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit status {done.returncode}"


def _missing_message(errors: dict[str, str]) -> str:
    tried = "; ".join(f"MUJOCO_GL={b}: {e}" for b, e in errors.items())
    pkgs = " ".join(DEBIAN_PACKAGES[b] for b in errors)
    return (f"off-screen rendering is not available ({tried}); install the Debian packages {pkgs} "
            f"(apt-get install {pkgs}), or run the report with --no-render")


def select_gl_backend(candidates: tuple[str, ...] = GL_BACKENDS, env: dict[str, str] | None = None) -> str:
    """Choose the headless GL backend and set MUJOCO_GL / PYOPENGL_PLATFORM for it.

    A ``MUJOCO_GL`` already in the environment, or (for this process) a ``mujoco``
    already imported, is kept as it is (no probe). Otherwise the candidates are probed
    in order.

    Args:
        candidates: Backends to try, in order (subset of :data:`GL_BACKENDS`).
        env: Environment to read and update (default ``os.environ``, this process;
            another dict: an environment prepared for a child process).

    Returns:
        The backend in use.

    Raises:
        RenderError: No candidate works (names the Debian packages to install).
    """
    in_process = env is None
    env = os.environ if env is None else env
    chosen = env.get("MUJOCO_GL", "").strip().lower()
    if chosen or (in_process and "mujoco" in sys.modules):
        if chosen in GL_BACKENDS:
            env.setdefault("PYOPENGL_PLATFORM", chosen)
        return chosen
    errors = {}
    for backend in candidates:
        err = probe_gl_backend(backend, dict(env))
        if err is None:
            env["MUJOCO_GL"] = backend
            env["PYOPENGL_PLATFORM"] = backend
            return backend
        errors[backend] = err
    raise RenderError(_missing_message(errors))


@dataclass(frozen=True)
class Frame:
    """One rendered key frame.

    Attributes:
        t: Time of the frame [s].
        image: RGB pixels, uint8 [height, width, 3].
        ghost: The twin's pose was drawn over the physical one.
        q: Physical joint angles [rad] (6).
        q_twin: The twin's joint angles [rad] (6) or None.
    """

    t: float
    image: np.ndarray
    ghost: bool
    q: np.ndarray
    q_twin: np.ndarray | None = None


def key_frame_indices(q: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` samples evenly spread along the joint-space path of ``q``.

    Evenly in path length (sum of |dq| over the six joints), not in time, so idle spans
    get no frames and a fast swing gets several. First and last samples are included.
    A path of zero length gives evenly spaced times.

    Args:
        q: Joint angles [rad], shape [T, 6].
        count: Frames wanted (>= 1; fewer when T is smaller).
    """
    q = np.asarray(q, dtype=float)
    n = len(q)
    count = int(max(1, min(count, n)))
    steps = np.nan_to_num(np.abs(np.diff(q, axis=0)).sum(axis=1))
    s = np.concatenate([[0.0], np.cumsum(steps)])
    if s[-1] <= 0.0:
        return np.unique(np.linspace(0, n - 1, count).round().astype(int))
    targets = np.linspace(0.0, s[-1], count)
    idx = np.clip(np.searchsorted(s, targets, side="left"), 0, n - 1)
    return np.unique(idx)


class ArmRenderer:
    """Renders the arm from the fixed ``overview`` camera.

    Args:
        width, height: Image size [px] (at most the model's off-screen buffer, 1280 x 960).
        payload_kg: Payload at the flange [kg] (drawn as the model's payload body).

    Raises:
        RenderError: No GL backend works (names the Debian package to install).
    """

    def __init__(self, width: int = 640, height: int = 480, *, payload_kg: float = 0.0):
        select_gl_backend()
        import mujoco

        import models

        self._mj = mujoco
        self.model = models.load_model(scene=True, payload_kg=payload_kg)
        buf = self.model.vis.global_
        if not (16 <= width <= buf.offwidth and 16 <= height <= buf.offheight):
            raise RenderError(f"render size {width}x{height} px is outside 16..{buf.offwidth} x 16..{buf.offheight}")
        try:
            self.renderer = mujoco.Renderer(self.model, height, width)
        except Exception as exc:  # the GL context could not be made (missing library, no device)
            backend = os.environ.get("MUJOCO_GL", "") or "glfw (MUJOCO_GL unset)"
            raise RenderError(f"MuJoCo could not create an off-screen GL context with MUJOCO_GL={backend} ({exc}); "
                              f"set MUJOCO_GL=egl (Debian {DEBIAN_PACKAGES['egl']}) or MUJOCO_GL=osmesa "
                              f"(Debian {DEBIAN_PACKAGES['osmesa']}) before starting Python") from None
        self.data = mujoco.MjData(self.model)
        self.ghost_data = mujoco.MjData(self.model)
        self.home = self.model.key("home").qpos.copy()
        self._arm_geoms = np.flatnonzero(self.model.geom_bodyid > 0)  # every geom but the world's (floor)

    def _pose(self, data, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=float)
        data.qpos[:] = self.home
        ok = np.isfinite(q[:6])
        data.qpos[:6][ok] = q[:6][ok]
        self._mj.mj_forward(self.model, data)

    def render(self, q: np.ndarray, q_twin: np.ndarray | None = None) -> np.ndarray:
        """One image of the arm at joint angles ``q`` [rad] (6), the twin's ``q_twin`` as a ghost.

        Returns:
            RGB uint8 [height, width, 3].
        """
        self._pose(self.data, q)
        self.renderer.update_scene(self.data, camera=CAMERA)
        image = self.renderer.render().copy()
        if q_twin is None:
            return image
        mask = self.arm_mask(q_twin)
        out = image.astype(float)
        out[mask] = (1.0 - GHOST_ALPHA) * out[mask] + GHOST_ALPHA * np.asarray(GHOST_RGB)
        inner = mask.copy()  # outline = mask minus its 4-neighbour erosion
        inner[1:, :] &= mask[:-1, :]
        inner[:-1, :] &= mask[1:, :]
        inner[:, 1:] &= mask[:, :-1]
        inner[:, :-1] &= mask[:, 1:]
        out[mask & ~inner] = GHOST_RGB
        return out.round().astype(np.uint8)

    def arm_mask(self, q: np.ndarray) -> np.ndarray:
        """Pixels the arm covers at joint angles ``q`` [rad] (bool [height, width]; a segmentation render)."""
        mj = self._mj
        self._pose(self.ghost_data, q)
        self.renderer.update_scene(self.ghost_data, camera=CAMERA)
        self.renderer.enable_segmentation_rendering()
        try:
            seg = self.renderer.render()
        finally:
            self.renderer.disable_segmentation_rendering()
        ids, types = seg[..., 0], seg[..., 1]
        return (types == int(mj.mjtObj.mjOBJ_GEOM)) & np.isin(ids, self._arm_geoms)

    def key_frames(self, t: np.ndarray, q: np.ndarray, q_twin: np.ndarray | None = None, count: int = 6) -> list[Frame]:
        """Render ``count`` key frames of a motion (see :func:`key_frame_indices`).

        Args:
            t: Sample times [s], shape [T].
            q: Physical joint angles [rad], shape [T, 6] (NaN: joint held at home).
            q_twin: The twin's joint angles [rad], shape [T, 6], or None (no ghost).
            count: Frames wanted.
        """
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != 6 or len(q) != len(t) or len(q) == 0:
            raise RenderError(f"key frames need q of shape [len(t), 6], got {q.shape} for {len(t)} times")
        frames = []
        for k in key_frame_indices(q, count):
            qt = None if q_twin is None else np.asarray(q_twin[k], dtype=float)
            if qt is not None and not np.all(np.isfinite(qt)):
                qt = None
            frames.append(Frame(float(t[k]), self.render(q[k], qt), qt is not None, q[k].copy(), qt))
        return frames

    def close(self) -> None:
        """Free the GL context."""
        self.renderer.close()

    def __enter__(self) -> "ArmRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def joint_angles_from_columns(columns: dict, meta: dict, n: int, home: np.ndarray | None = None) -> np.ndarray | None:
    """Joint angles [rad] [n, 6] of a log: ``q1..q6`` when present, else the logged axis from ``pos``.

    The logged axis (``meta["axis"]``, default 4) follows ``pos`` (divided by
    ``gear_ratio`` when measured on the motor side); the other joints stay at ``home``
    (NaN when no home is given: the renderer holds them at its home pose).
    Returns None for a prismatic axis or a log without either.
    """
    if all(f"q{j}" in columns for j in range(1, 7)):
        return np.column_stack([np.asarray(columns[f"q{j}"], dtype=float) for j in range(1, 7)])
    if meta.get("joint_type", "revolute") != "revolute" or columns.get("pos") is None:
        return None
    axis = int(meta.get("axis", 4))
    if not 1 <= axis <= 6:
        return None
    gear = meta.get("gear_ratio")
    if meta.get("side", "motor") == "motor":
        if gear is None:
            return None
        scale = 1.0 / float(gear)
    else:
        scale = 1.0
    q = np.full((n, 6), np.nan) if home is None else np.tile(np.asarray(home[:6], dtype=float), (n, 1))
    q[:, axis - 1] = np.asarray(columns["pos"], dtype=float) * scale
    return q


__all__ = ["ArmRenderer", "Frame", "RenderError", "select_gl_backend", "probe_gl_backend", "key_frame_indices",
           "joint_angles_from_columns", "GL_BACKENDS", "DEBIAN_PACKAGES", "CAMERA"]
