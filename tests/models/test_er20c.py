"""The ER20C-like arm: it compiles and steps cleanly, MuJoCo and the URDF agree,
gravity torques are plausible, the files regenerate (meshes by geometry), bad files fail clearly."""

from __future__ import annotations

import math
import re
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

import models
from models import build
from models.errors import ModelFileError

G = 9.81


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return models.load_model()


@pytest.fixture(scope="module")
def urdf():
    return models.load_urdf()


def _gravity_at_home(m: mujoco.MjModel) -> np.ndarray:
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)  # qvel = 0, so qfrc_bias is the gravity torque alone
    return d.qfrc_bias.copy()


@pytest.mark.parametrize("scene", [True, False], ids=["scene.xml", "er20c.xml"])
def test_model_steps_two_seconds_under_random_controls_without_warnings(scene, rng):
    model = models.load_model(scene=scene)
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, model.key("home").id)
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    target = d.ctrl.copy()
    steps = int(round(2.0 / model.opt.timestep))
    for k in range(steps):
        if k % 100 == 0:  # a new random set point every 0.1 s, anywhere in the ranges
            target = rng.uniform(lo, hi)
        d.ctrl[:] = target
        mujoco.mj_step(model, d)
    warnings = {mujoco.mjtWarning(i).name: w.number for i, w in enumerate(d.warning) if w.number}
    assert warnings == {}
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    # The joint limits hold: the servos stay within their ctrl range, so within a few
    # degrees of the range (limit constraint softness) at most.
    assert np.all(d.qpos >= model.jnt_range[:, 0] - math.radians(3))
    assert np.all(d.qpos <= model.jnt_range[:, 1] + math.radians(3))


def test_servos_track_a_step_smoothly(model):
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, model.key("home").id)
    d.ctrl[:] += math.radians(10)
    for _ in range(int(round(1.5 / model.opt.timestep))):
        mujoco.mj_step(model, d)
    # 6 Hz critically damped servos settle in ~0.2 s; what remains after 1.5 s is the
    # static error load / kp (gravity / friction over kp < 0.5 deg on every axis).
    assert np.max(np.abs(d.qpos - d.ctrl)) < math.radians(0.5)


def test_names_and_parts_exist(model):
    assert [model.joint(i).name for i in range(model.njnt)] == list(models.JOINT_NAMES)
    assert [model.actuator(i).name for i in range(model.nu)] == list(models.JOINT_NAMES)
    assert model.site("tool0") and model.body("payload") and model.camera("overview")
    sensors = {model.sensor(i).name for i in range(model.nsensor)}
    for j in models.JOINT_NAMES:
        assert {f"{j}_pos", f"{j}_vel", f"{j}_torque"} <= sensors


def test_armature_and_force_range_follow_the_drive_table(model):
    params = models.load_params()
    for k, j in enumerate(models.JOINT_NAMES):
        jp = params["joints"][j]
        n = jp["gear_ratio"]
        # Exact arithmetic written with 12 digits: relative 1e-9 is float formatting only.
        assert model.dof_armature[k] == pytest.approx(jp["motor"]["j_rotor"] * n * n, rel=1e-9)
        assert model.actuator_forcerange[k, 1] == pytest.approx(jp["motor"]["peak_torque"] * n, rel=1e-9)
    # Axis 4: J_rotor 1.59e-4 kg m^2 x 80^2 = 1.0176 kg m^2 (DESIGN.md: ~1 kg m^2).
    assert model.dof_armature[3] == pytest.approx(1.0176, rel=1e-9)


def test_reach_to_wrist_centre_matches_the_kinematic_table(model):
    kin = models.load_params()["kinematics"]
    d = mujoco.MjData(model)
    d.qpos[:] = 0.0
    d.qpos[2] = -math.atan2(kin["d4"], kin["a3"])  # elbow-to-wrist line along the upper arm
    d.qpos[1] = math.pi / 2  # whole arm stretched horizontally forward
    mujoco.mj_kinematics(model, d)
    wrist = d.xpos[model.body("link_5").id]  # joint_5 frame = wrist centre
    reach = math.hypot(wrist[0], wrist[1])
    expected = kin["a1"] + kin["a2"] + math.hypot(kin["a3"], kin["d4"])
    assert expected == pytest.approx(1.713, abs=1e-3)  # the brief's ~1.71 m
    # Pure kinematics: equal to float round-off (1e-9 m).
    assert reach == pytest.approx(expected, abs=1e-9)


def _urdf_joint_map(urdf):
    return {j.name: j for j in urdf.robot.joints if j.type == "revolute"}


def test_mujoco_and_urdf_agree_on_joints_and_masses(model, urdf):
    joints = _urdf_joint_map(urdf)
    assert list(joints) == list(models.JOINT_NAMES)
    for k, name in enumerate(models.JOINT_NAMES):
        uj = joints[name]
        # Both files are written from the same numbers with 12 digits: 1e-9.
        np.testing.assert_allclose(uj.axis, model.jnt_axis[k], atol=1e-9)
        np.testing.assert_allclose([uj.limit.lower, uj.limit.upper], model.jnt_range[k], atol=1e-9)
        assert uj.limit.effort == pytest.approx(model.actuator_forcerange[k, 1], rel=1e-9)
    for link in build.LINKS:
        ul = urdf.link_map[link]
        bid = model.body(link).id
        assert ul.inertial.mass == pytest.approx(model.body_mass[bid], rel=1e-9)
        # Full inertia tensor: MuJoCo stores it diagonalised (body_inertia in the frame
        # body_iquat); rebuild it and compare with the URDF tensor (1e-9 kg m^2: the files
        # hold 9 decimals, the eigen-decomposition adds round-off far below that).
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.body_iquat[bid])
        rot = rot.reshape(3, 3)
        mj_tensor = rot @ np.diag(model.body_inertia[bid]) @ rot.T
        np.testing.assert_allclose(ul.inertial.inertia, mj_tensor, atol=1e-8)
        np.testing.assert_allclose(ul.inertial.origin[:3, 3], model.body_ipos[bid], atol=1e-9)


def test_urdf_meshes_load(urdf):
    meshes = urdf.scene.geometry
    assert len(meshes) == len(build.LINKS)
    for mesh in meshes.values():
        assert len(mesh.faces) > 20 and mesh.is_watertight


def test_tool0_pose_agrees_at_random_configurations(model, urdf, rng):
    d = mujoco.MjData(model)
    site = model.site("tool0").id
    for _ in range(60):
        q = rng.uniform(model.jnt_range[:, 0], model.jnt_range[:, 1])
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        urdf.update_cfg(q)
        t = urdf.get_transform("tool0", "base_link")
        # Same chain, two implementations: equal to float round-off; the brief's 1e-6.
        np.testing.assert_allclose(d.site_xpos[site], t[:3, 3], atol=1e-6)
        r_err = d.site_xmat[site].reshape(3, 3).T @ t[:3, :3]
        angle = math.acos(max(-1.0, min(1.0, (np.trace(r_err) - 1) / 2)))
        assert angle < 1e-6


def test_gravity_torques_at_home_are_plausible(model):
    tau = np.abs(_gravity_at_home(model))
    assert np.argmax(tau) == 1  # axis 2 carries the most
    assert tau[5] == min(tau)  # axis 6 the least (payload-free flange on its axis)
    assert tau[5] < 1e-9  # symmetric about its own axis: zero to round-off
    # Order of magnitude of a 20 kg / 1.7 m arm's shoulder load without payload:
    # forearm + wrist (45 kg) about 0.6 m out -> a few hundred N m.
    assert 100.0 < tau[1] < 1000.0


@pytest.mark.parametrize("mass, com", [(10.0, (0.0, 0.0, 0.1)), (20.0, (0.05, -0.02, 0.15))])
def test_payload_adds_m_g_x_to_axis_2(model, mass, com):
    loaded = models.load_model(payload_kg=mass, payload_com=com)
    d = mujoco.MjData(loaded)
    mujoco.mj_resetDataKeyframe(loaded, d, loaded.key("home").id)
    mujoco.mj_forward(loaded, d)
    payload_x = d.xipos[loaded.body("payload").id][0]  # world x of the payload's centre
    shoulder_x = d.xanchor[loaded.joint("joint_2").id][0]
    delta = _gravity_at_home(loaded) - _gravity_at_home(model)
    assert loaded.body_mass[loaded.body("payload").id] == mass
    # Gravity torque is linear in mass: axis-2 torque grows by exactly m g dx (1e-6 N m:
    # round-off of sums of ~1e3 N m terms).
    assert -delta[1] == pytest.approx(mass * G * (payload_x - shoulder_x), abs=1e-6)
    # And the payload centre is where the tool0 frame puts it: the offset rotates with tool0.
    site = d.site_xpos[loaded.site("tool0").id] + d.site_xmat[loaded.site("tool0").id].reshape(3, 3) @ com
    np.testing.assert_allclose(d.xipos[loaded.body("payload").id], site, atol=1e-9)


def test_payload_arguments_are_checked():
    with pytest.raises(ValueError, match=r"payload_kg = 25.*\[0, 20\]"):
        models.load_model(payload_kg=25.0)
    with pytest.raises(ValueError, match="payload_com"):
        models.load_model(payload_kg=1.0, payload_com=(0.0, 0.0))


def test_model_folder_is_complete():
    for name in ("README.md", "LICENSE", "CHANGELOG.md", "scene.xml", "er20c.xml", "er20c.urdf",
                 "params.toml"):
        assert (models.ER20C_DIR / name).is_file(), name
    sizes = [p.stat().st_size for p in models.ASSETS_DIR.glob("*.stl")]
    assert len(sizes) == len(build.LINKS)
    assert max(sizes) < 300_000 and sum(sizes) < 3_000_000


NUMBER = re.compile(r"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?")


def _surface_distance(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """Distance of each point to the nearest triangle of ``mesh`` (brute force) [m]."""
    tri = np.asarray(mesh.triangles)
    out = np.empty(len(points))
    for i in range(0, len(points), 64):
        p = points[i:i + 64]
        near = trimesh.triangles.closest_point(np.tile(tri, (len(p), 1, 1)), np.repeat(p, len(tri), axis=0))
        out[i:i + 64] = np.linalg.norm(near - np.repeat(p, len(tri), axis=0), axis=1).reshape(len(p), -1).min(axis=1)
    return out


def _assert_same_geometry(committed: Path, generated: Path) -> None:
    """The two STL files are the same solid, however it is triangulated."""
    a, b = trimesh.load(committed), trimesh.load(generated)
    name = committed.name
    # closed solids with the topology of a sphere: the union of overlapping primitives
    assert a.is_watertight and b.is_watertight and a.euler_number == b.euler_number == 2, name
    # manifold3d versions split coplanar regions into different triangles: measured up to
    # 12 % apart (link_3: 1068 committed, 1196 from manifold3d 4.0.0); the count only has
    # to stay in the same range (a shape change or a finer tessellation moves it far more)
    assert abs(len(b.faces) - len(a.faces)) <= 0.25 * len(a.faces), (name, len(a.faces), len(b.faces))
    # build.canonical rounds every vertex to 1e-7 m, so a re-triangulated surface moves
    # by ~1e-7 m (measured <= 1e-7 m, volumes <= 2.3e-8 relative); 1e-6 m / 1e-6 relative
    # is 10x that and far below the model's millimetre features
    assert b.volume == pytest.approx(a.volume, rel=1e-6), name
    assert b.area == pytest.approx(a.area, rel=1e-6), name
    assert np.abs(b.bounds - a.bounds).max() <= 1e-6, name
    assert np.abs(b.center_mass - a.center_mass).max() <= 1e-6, name
    # every vertex of each lies on the other's surface (both ways: nothing added, nothing lost)
    assert _surface_distance(b.vertices, a).max() <= 1e-6, name
    assert _surface_distance(a.vertices, b).max() <= 1e-6, name


def _assert_same_numbers(committed: Path, generated: Path) -> None:
    """Same text but for the numbers; the numbers within tolerance."""
    old, new = committed.read_text(encoding="utf-8"), generated.read_text(encoding="utf-8")
    assert NUMBER.split(old) == NUMBER.split(new), f"{committed} differs from what params.toml generates"
    x = np.array([float(v) for v in NUMBER.findall(old)])
    y = np.array([float(v) for v in NUMBER.findall(new)])
    # the inertials integrate the mesh, so they follow its triangulation: measured <= 2e-8
    # relative; they are written to 9 decimals (near-zero products of inertia move by one
    # step, 1e-9). 1e-6 relative / 1e-8 absolute [m, kg, kg m^2] is far above that and far
    # below any change of params.toml worth making
    bad = ~np.isclose(y, x, rtol=1e-6, atol=1e-8)
    assert not bad.any(), f"{committed}: numbers {x[bad][:5]} now {y[bad][:5]}; run `python -m models.build`"


def test_regenerated_files_equal_the_committed_ones(tmp_path):
    """What ``python -m models.build`` makes today equals the committed files: the scene
    byte for byte; the MJCF / URDF but for mesh-derived inertials within tolerance; the
    meshes by geometry (trimesh / manifold3d versions triangulate the same solid
    differently, so their bytes are not stable across versions)."""
    assert build.main(["--out", str(tmp_path)]) == 0  # the `python -m models.build` entry
    committed = models.ER20C_DIR
    assert (committed / "scene.xml").read_bytes() == (tmp_path / "scene.xml").read_bytes()
    for name in ("er20c.xml", "er20c.urdf"):
        _assert_same_numbers(committed / name, tmp_path / name)
    stls = sorted(p.name for p in (tmp_path / "assets").glob("*.stl"))
    assert stls == sorted(f"{link}.stl" for link in build.LINKS)
    for name in stls:
        _assert_same_geometry(committed / "assets" / name, tmp_path / "assets" / name)


def _copy_model(tmp_path: Path) -> Path:
    target = tmp_path / "er20c"
    shutil.copytree(models.ER20C_DIR, target, ignore=shutil.ignore_patterns("__pycache__"))
    return target


def test_missing_mesh_gives_a_clear_error(tmp_path):
    folder = _copy_model(tmp_path)
    (folder / "assets" / "link_3.stl").unlink()
    with pytest.raises(ModelFileError, match=r"link_3\.stl.*python -m models\.build"):
        models.load_model(path=folder / "scene.xml")
    with pytest.raises(ModelFileError, match=r"link_3\.stl.*missing.*python -m models\.build"):
        models.load_urdf(folder / "er20c.urdf")


def test_corrupt_files_give_a_clear_error(tmp_path):
    folder = _copy_model(tmp_path)
    (folder / "er20c.xml").write_text("<mujoco><worldbody><body", encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"scene\.xml could not be compiled.*python -m models\.build"):
        models.load_model(path=folder / "scene.xml")
    (folder / "er20c.urdf").write_text("<robot name='x'><link", encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"er20c\.urdf could not be parsed"):
        models.load_urdf(folder / "er20c.urdf")
    (folder / "params.toml").write_text("[kinematics\nd1 = ", encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"params\.toml is not valid TOML"):
        models.load_params(folder / "params.toml")
    with pytest.raises(ModelFileError, match=r"missing\.xml is missing"):
        models.load_model(path=folder / "missing.xml")


def test_model_file_error_reaches_the_cli_as_a_twin_error():
    from twin.errors import ModelFileError as Reexported

    assert Reexported is ModelFileError


def _view_fraction(m: mujoco.MjModel, d: mujoco.MjData, points: np.ndarray, camera: str) -> float:
    """Largest |tangent| of ``points`` seen from ``camera`` over the half-view tangent."""
    cam = m.camera(camera).id
    local = (points - d.cam_xpos[cam]) @ d.cam_xmat[cam].reshape(3, 3)  # x right, y up, -z ahead
    assert np.all(local[:, 2] < 0), "a point is behind the camera"
    ty = math.tan(math.radians(m.cam_fovy[cam]) / 2)
    tx = ty * m.vis.global_.offwidth / m.vis.global_.offheight
    return float(max(np.max(np.abs(local[:, 0] / local[:, 2])) / tx,
                     np.max(np.abs(local[:, 1] / local[:, 2])) / ty))


def test_overview_camera_frames_the_whole_arm(model):
    d = mujoco.MjData(model)
    for q in (model.key("home").qpos, np.zeros(6), np.radians([90, 60, -60, 0, 0, 0]),
              np.radians([-90, 60, -60, 0, 0, 0])):
        d.qpos[:] = q
        mujoco.mj_forward(model, d)
        verts = []
        for g in range(model.ngeom):
            mesh = model.geom_dataid[g]
            if mesh < 0:
                continue
            adr, n = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            verts.append(d.geom_xpos[g] + model.mesh_vert[adr:adr + n] @ d.geom_xmat[g].reshape(3, 3).T)
        # Every mesh vertex of the arm inside the 1280 x 960 report image (fraction < 1).
        assert _view_fraction(model, d, np.vstack(verts), "overview") < 1.0
