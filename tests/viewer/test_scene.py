"""Tests of viewer.scene: the gap grade, the arm's materials and display meshes, its poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from viewer.scene import GAP_AMBER_BELOW, GAP_GREEN_BELOW, grade_gap


def test_gap_grade_matches_its_definition():
    t = np.linspace(0.0, 1.0, 1001)
    measured = 2.0 * np.sin(2 * np.pi * 5 * t)
    gap = grade_gap(measured, measured + 0.1)
    # rms of a constant 0.1 A offset is 0.1 A; rms of 2 sin over whole periods is sqrt(2) A
    # (1001 samples incl. both ends: the extra endpoint changes it by < 1e-3 relative).
    assert gap.rms == pytest.approx(0.1, rel=1e-12)
    assert gap.ratio == pytest.approx(0.1 / math.sqrt(2.0), rel=1e-3)
    assert gap.level == "green"
    assert grade_gap(measured, 1.2 * measured).level == "amber"  # ratio 0.2 exactly, between 0.10 and 0.25
    assert grade_gap(measured, 0.5 * measured).level == "red"  # ratio 0.5
    # Near standstill the floor (0.5 A) is the denominator: 0.1 A error -> 0.2 -> amber.
    still = np.zeros(50)
    assert grade_gap(still, still + 0.1).ratio == pytest.approx(0.2, rel=1e-12)
    assert grade_gap(still * np.nan, still).level == "none"
    assert GAP_GREEN_BELOW < GAP_AMBER_BELOW


def test_arm_meshes_get_matte_materials_of_their_own_colour():
    """glTF's default material is fully metallic (black without an environment map): the
    monitor gives each link a non-metallic material of the link's own colour instead."""
    import models

    from viewer.scene import matte_materials

    urdf = models.load_urdf()
    colours = {name: mesh.visual.main_color.copy() for name, mesh in urdf.scene.geometry.items()}
    matte_materials(urdf)
    for name, mesh in urdf.scene.geometry.items():
        material = mesh.visual.material
        assert material.metallicFactor == 0.0
        np.testing.assert_array_equal(material.baseColorFactor, colours[name])  # exact: the same uint8 RGBA
        gltf_material = _glb_json(mesh.export(file_type="glb"))["materials"][0]["pbrMetallicRoughness"]
        assert gltf_material["metallicFactor"] == 0.0  # what viser sends to the browser


def test_display_meshes_stay_close_to_the_model_with_a_third_of_the_triangles():
    """simplify_meshes against the model's own meshes (the truth): distances sampled both
    ways, closed solids, colours kept."""
    import trimesh

    import models
    from viewer.scene import DISPLAY_TOLERANCE_M, simplify_meshes

    urdf = models.load_urdf()
    full = {name: mesh.copy() for name, mesh in urdf.scene.geometry.items()}
    assert simplify_meshes(urdf, DISPLAY_TOLERANCE_M)
    n_full = sum(len(m.faces) for m in full.values())
    n_display = sum(len(m.faces) for m in urdf.scene.geometry.values())
    assert n_display < 0.4 * n_full  # 4742 -> 1614 triangles for this arm
    for name, mesh in urdf.scene.geometry.items():
        truth = full[name]
        assert mesh.is_watertight
        np.testing.assert_array_equal(mesh.visual.main_color, truth.visual.main_color)  # the link's uint8 RGBA
        for a, b in ((mesh, truth), (truth, mesh)):  # each surface's points to the other surface
            points, _ = trimesh.sample.sample_surface_even(a, 5000, seed=3)
            distance = trimesh.proximity.closest_point(b, points)[1]
            # manifold3d bounds each edge collapse by the tolerance; collapses next to each
            # other can add up (1.41 x measured on this arm): 2 x is the bound we accept.
            assert distance.max() < 2.0 * DISPLAY_TOLERANCE_M, name
    with pytest.raises(ValueError, match="tolerance_m"):
        simplify_meshes(urdf, 0.0)


def test_arm_sends_a_pose_only_when_a_joint_moved_visibly():
    """Poses within POSE_TOLERANCE_RAD of the drawn one are not sent (no 3D frame for nothing)."""
    import viser

    import models
    from viewer.scene import POSE_TOLERANCE_RAD, ArmView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        arm = ArmView(server, models.load_urdf(), "/arm")
        sent = []
        send = arm._send
        arm._send = lambda q: (sent.append(np.array(q)), send(q))
        q = np.zeros(len(arm.joint_names))
        arm.set_joints(q + 0.5 * POSE_TOLERANCE_RAD)  # below the tolerance: nothing sent
        arm.set_joints(q)  # unchanged: nothing sent
        step = q.copy()
        step[3] = 2.0 * POSE_TOLERANCE_RAD
        arm.set_joints(step)  # one joint moved by more: sent
        arm.set_joints(np.full_like(q, np.nan))  # NaN keeps every joint: nothing sent
        assert len(sent) == 1 and np.array_equal(sent[0], step) and np.array_equal(arm.q, step)
    finally:
        server.stop()


def test_arm_pose_is_the_urdf_forward_kinematics():
    """ArmView sets each joint frame's rotation itself: it must equal yourdfpy's transform
    of that joint (origin rotated about the axis by q) for any pose."""
    import viser
    from viser import transforms as tf

    import models
    from viewer.scene import ArmView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        urdf = models.load_urdf()
        arm = ArmView(server, urdf, "/arm")
        assert arm._joints is not None  # every ER20C joint is revolute: the direct path is used
        joints = {j.name: j for j in urdf.robot.joints}
        for q in np.random.default_rng(11).uniform(-3.0, 3.0, size=(5, len(arm.joint_names))):
            arm.set_joints(q)
            urdf.update_cfg(q)
            for frame, _, _, k in arm._joints:
                joint = joints[arm.joint_names[k]]
                truth = tf.SO3.from_matrix(urdf.get_transform(joint.child, joint.parent)[:3, :3]).wxyz
                # q and -q are the same rotation; 1e-12: float64 round-off of a product of unit quaternions
                assert min(np.abs(frame.wxyz - truth).max(), np.abs(frame.wxyz + truth).max()) < 1e-12
    finally:
        server.stop()


def _glb_json(glb: bytes) -> dict:
    """The JSON chunk of a binary glTF (12-byte header, then chunk length, type, data)."""
    import json
    import struct

    (length,) = struct.unpack("<I", glb[12:16])
    return json.loads(glb[20 : 20 + length])
