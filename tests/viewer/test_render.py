"""Tests of the off-screen MuJoCo renders (viewer.render): real GL contexts, real pixels."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from viewer.render import (ArmRenderer, RenderError, joint_angles_from_columns, key_frame_indices,
                           probe_gl_backend, select_gl_backend)

W, H = 320, 240


@pytest.fixture(scope="module")
def renderer():
    with ArmRenderer(W, H) as r:
        yield r


def _blue(img: np.ndarray) -> int:
    """Pixels where blue clearly dominates (the ghost colour; the sky and floor are dark blue-grey)."""
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return int(np.sum((b > 150) & (b - r > 80)))


def test_key_frames_follow_the_path_not_the_clock():
    q = np.zeros((1001, 6))
    q[500:, 3] = np.linspace(0.0, 2.0, 501)  # idle for 5 s, then joint 4 moves uniformly
    idx = key_frame_indices(q, 5)
    assert idx[0] == 0 and idx[-1] == 1000
    # equal path steps of 0.5 rad on a uniform ramp of 2 rad over samples 500..1000: 625, 750, 875
    # (searchsorted on the cumulative path, exact to one sample)
    assert np.all(np.abs(idx[1:4] - [625, 750, 875]) <= 1)
    assert list(key_frame_indices(np.zeros((11, 6)), 3)) == [0, 5, 10]  # no motion: evenly in time
    assert list(key_frame_indices(np.zeros((2, 6)), 6)) == [0, 1]  # never more frames than samples


@pytest.mark.requires_system("gl")
def test_render_is_not_blank_deterministic_and_moves(renderer):
    home = renderer.home[:6]
    a = renderer.render(home)
    assert a.shape == (H, W, 3) and a.dtype == np.uint8
    assert a.std() > 5.0  # sky, floor grid and arm: far from a flat image (std 0)
    again = renderer.render(home)
    # same pose, same picture: exactly equal from the second render on; the very first
    # render of a context differs by <= 2 levels near the horizon (llvmpipe warm-up)
    assert np.array_equal(again, renderer.render(home))
    assert np.abs(a.astype(int) - again).max() <= 3
    moved = home.copy()
    moved[0] += 1.0  # base swings the whole arm 57 deg
    b = renderer.render(moved)
    assert np.mean(np.any(a != b, axis=2)) > 0.005  # the arm covers >0.5 % of the image and moved


@pytest.mark.requires_system("gl")
def test_ghost_is_drawn_translucent_over_the_arm(renderer):
    home = renderer.home[:6]
    plain = renderer.render(home)
    twin = home.copy()
    twin[1] += 0.5
    twin[3] += 1.0
    ghost = renderer.render(home, twin)
    assert _blue(ghost) > _blue(plain) + 200  # a second, blue arm appears
    same = renderer.render(home, home)  # ghost exactly on the arm: tints it, shape unchanged
    assert _blue(same) > _blue(plain) and not np.array_equal(same, plain)
    assert np.abs(renderer.render(home).astype(int) - plain).max() <= 3  # the ghost does not stay in the scene


@pytest.mark.requires_system("gl")
def test_key_frames_carry_time_pose_and_ghost(renderer):
    t = np.linspace(0.0, 1.0, 50)
    q = np.tile(renderer.home[:6], (50, 1))
    q[:, 0] = np.linspace(0.0, 1.0, 50)
    qt = q.copy()
    qt[:, 3] += 0.3
    qt[-1, 0] = np.nan  # a missing twin sample: that frame has no ghost
    frames = renderer.key_frames(t, q, qt, count=3)
    # a uniform ramp split in two equal path halves: the middle frame at t = 0.5 s to one sample
    assert [f.t for f in frames] == pytest.approx([0.0, 0.5, 1.0], abs=t[1])
    assert [f.ghost for f in frames] == [True, True, False]
    assert frames[-1].q_twin is None and np.allclose(frames[0].q_twin, qt[0])
    with pytest.raises(RenderError, match="shape"):
        renderer.key_frames(t, q[:, :5], None)


def test_joint_angles_from_axis_log_columns():
    pos = np.array([0.0, 80.0, 160.0])  # motor side [rad]
    q = joint_angles_from_columns({"pos": pos}, {"side": "motor", "gear_ratio": 80.0, "axis": 4}, 3)
    assert np.allclose(q[:, 3], [0.0, 1.0, 2.0]) and np.all(np.isnan(q[:, [0, 1, 2, 4, 5]]))  # exact /80
    full = {f"q{j}": np.full(3, 0.1 * j) for j in range(1, 7)}
    assert np.allclose(joint_angles_from_columns(full, {}, 3)[0], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    assert joint_angles_from_columns({"pos": pos}, {"side": "motor"}, 3) is None  # no gear ratio: unknown angle
    assert joint_angles_from_columns({"pos": pos}, {"joint_type": "prismatic"}, 3) is None


def test_size_outside_the_buffer_is_refused():
    with pytest.raises(RenderError, match="outside"):
        ArmRenderer(5000, 100)


def _broken_egl_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["__EGL_VENDOR_LIBRARY_FILENAMES"] = "/nonexistent/egl_vendor.json"  # libglvnd finds no EGL driver
    return env


@pytest.mark.requires_system("egl", "osmesa")
@pytest.mark.slow
def test_backend_probe_falls_back_to_osmesa_and_names_packages():
    assert probe_gl_backend("egl") is None  # this machine has Mesa EGL
    env = _broken_egl_env()
    assert probe_gl_backend("egl", env) is not None
    chosen = dict(env)
    assert select_gl_backend(env=chosen) == "osmesa"  # EGL broken -> the fallback
    assert chosen["MUJOCO_GL"] == "osmesa" and chosen["PYOPENGL_PLATFORM"] == "osmesa"
    with pytest.raises(RenderError, match="libegl1 libgl1-mesa-dri"):
        select_gl_backend(("egl",), env=dict(env))
    kept = {"MUJOCO_GL": "egl"}
    assert select_gl_backend(env=kept) == "egl" and kept["PYOPENGL_PLATFORM"] == "egl"  # user's choice kept


@pytest.mark.requires_system("osmesa", "gl")
@pytest.mark.slow
def test_osmesa_renders_the_same_arm(tmp_path):
    npy = tmp_path / "osmesa.npy"
    code = ("import numpy as np; from viewer.render import ArmRenderer\n"
            f"with ArmRenderer({W}, {H}) as r: np.save({str(npy)!r}, r.render(r.home[:6]))")
    env = dict(os.environ, MUJOCO_GL="osmesa", PYOPENGL_PLATFORM="osmesa",
               PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-500:]
    img = np.load(npy)
    with ArmRenderer(W, H) as r:
        egl = r.render(r.home[:6])
    assert img.shape == egl.shape and img.std() > 5.0
    # both backends are Mesa's llvmpipe rasterizer drawing the same scene: measured
    # identical here; allow the first-render warm-up difference (<= 2 levels) and no more
    # (a 0.3 rad base swing changes 3 % of the pixels by > 40 levels)
    assert np.abs(img.astype(int) - egl).max() <= 3
