"""Scene mirroring on small hand-written MJCF (MuJoCo only, no simulator): SceneModel from
MJCF, mirror_states, mirror_model_xml. The robosuite scenes are in test_scene_mirror_sim.py.
"""
from __future__ import annotations


import mujoco
import numpy as np
import pytest

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.reflection import Plane
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.states import (mirror_free_pose_wxyz, mirror_model_xml, mirror_states,
                              object_symmetry_normals, quat_wxyz_to_matrix)
from toy_scene import ARM as _ARM, OBJECTS as _OBJECTS, TOY_QREF  # noqa: F401
from toy_scene import random_states as _random_states, scene_xml as _scene_xml

PANDA_S = [-1, 1, -1, 1, -1, 1, -1]

def _toy_scene(objects: str = _OBJECTS, **kw) -> SceneModel:
    return SceneModel.from_xml(_scene_xml(objects), q_ref=TOY_QREF, **kw)


def test_free_pose_mirror_is_S_R_C_in_wxyz():
    rng = np.random.default_rng(4)
    plane = Plane.from_normal_point([0.3, 1.0, -0.2], [0.1, -0.2, 0.3])
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for qi in q:                                       # wxyz, as mujoco
        ref = np.zeros(9)
        mujoco.mju_quat2Mat(ref, qi)
        np.testing.assert_allclose(quat_wxyz_to_matrix(qi), ref.reshape(3, 3), atol=1e-12)
    p = rng.normal(size=(20, 3))
    for m in np.eye(3):
        p2, q2 = mirror_free_pose_wxyz(p, q, plane, m)
        C = np.eye(3) - 2 * np.outer(m, m)
        np.testing.assert_allclose(quat_wxyz_to_matrix(q2), plane.linear @ quat_wxyz_to_matrix(q) @ C, atol=1e-12)
        np.testing.assert_allclose(p2, plane.reflect_points(p), atol=1e-12)
        p3, q3 = mirror_free_pose_wxyz(p2, q2, plane, m)
        np.testing.assert_allclose(q3, q, atol=1e-15)    # exact involution, sign included
        np.testing.assert_allclose(p3, p, atol=1e-12)


def test_core_does_not_import_robosuite():
    import subprocess
    import sys

    code = ("import sys; sys.modules['robosuite'] = None\n"
            "import mirrorgen.scene.model, mirrorgen.scene.states, mirrorgen.mirror.workers\n"
            "import mirrorgen.commands.twin, mirrorgen.commands.merge, mirrorgen.commands.inspect\n"
            "import mirrorgen.commands.validate, mirrorgen.commands.preview\n"
            "assert 'robosuite' not in [m.split('.')[0] for m in sys.modules if sys.modules[m] is not None]")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_toy_scene_classification():
    sc = _toy_scene(symmetry_geoms="all")
    assert sc.arm_joint_names == ("robot0_joint1", "robot0_joint2", "robot0_joint3")
    np.testing.assert_array_equal(sc.joint_signs, [-1, 1, -1])
    assert sc.gripper is not None and sc.gripper.k == -1
    assert [o.body for o in sc.free_objects] == ["box_main", "ell_main"]
    assert sc.chiral_objects == ("ell_main",)
    assert "no reflection" in sc.free_object("ell_main").chiral_reason
    box = sc.free_object("box_main")
    assert len(box.symmetry_axes) == 3
    assert [b.body for b in sc.fixed_bodies] == ["post"]
    assert sc.symmetric_bodies == ("table",)
    assert not sc.uncovered
    chk = sc.check_robot_symmetry(n_samples=8)
    assert chk.max_body_pos_err < 1e-9 and chk.max_site_pos_err < 1e-9 and chk.max_site_rot_err_deg < 1e-6


def test_chiral_object_becomes_its_mirror_image_and_symmetric_scene_involution():
    sc = _toy_scene()
    rng = np.random.default_rng(0)
    ell = sc.free_object("ell_main")
    assert ell.mirror_image and not sc.free_object("box_main").mirror_image   # tests/test_mirror_image.py
    x = _random_states(sc, 3, rng)
    assert np.abs(mirror_states(mirror_states(x, sc), sc) - x).max() < 1e-12
    assert object_symmetry_normals(x, sc)["ell_main"].tolist() == ell.mirror_normal.tolist()
    only_box = _OBJECTS.split('<body name="ell_main"')[0]
    sc = _toy_scene(only_box)
    x = _random_states(sc, 50, rng)
    for choice in ("first", "each"):
        y = mirror_states(x, sc, axis_choice=choice)
        assert np.abs(mirror_states(y, sc, axis_choice=choice) - x).max() < 1e-12
    np.testing.assert_array_equal(y[:, 0], x[:, 0])                  # time unchanged
    normals = object_symmetry_normals(x, sc)
    np.testing.assert_array_equal(mirror_states(x, sc, normals=normals), mirror_states(x, sc))
    with pytest.raises(MirrorgenError, match="not one of its mirror symmetries"):
        mirror_states(x, sc, normals={"box_main": [1.0, 1.0, 0.0]})
    np.testing.assert_allclose(mirror_states(x[7], sc), mirror_states(x, sc, axis_choice="each")[7])


def test_mesh_object_is_reported_chiral_without_mesh_files():
    objs = _OBJECTS.split('<body name="ell_main"')[0] + """
    <body name="mug_main" pos="0 0.2 0.9"><freejoint name="mug_joint"/>
      <geom type="mesh" mesh="mug" name="mug_g0"/></body>"""
    xml = _scene_xml(objs, '<mesh name="mug" file="/nonexistent/robosuite/assets/mug.stl"/>')
    sc = SceneModel.from_xml(xml, q_ref=TOY_QREF)      # compiles without the mesh file
    assert sc.chiral_objects == ("mug_main",)
    assert "mug" in sc.free_object("mug_main").chiral_reason


def test_uncovered_joint_and_bad_inputs_raise():
    objs = _OBJECTS.split('<body name="ell_main"')[0] + """
    <body name="drawer" pos="0.2 0.2 0.9"><joint name="drawer_ball" type="ball"/>
      <geom type="box" size="0.05 0.05 0.02"/></body>"""
    sc = _toy_scene(objs)   # hinge/slide joints below a fixed body are covered (tests/test_mirror_image.py)
    assert [n for n, _ in sc.uncovered] == ["drawer_ball"]
    x = _random_states(sc, 2, np.random.default_rng(1))
    with pytest.raises(MirrorgenError, match="drawer_ball"):
        mirror_states(x, sc)
    sc = _toy_scene(_OBJECTS.split('<body name="ell_main"')[0])
    x = _random_states(sc, 2, np.random.default_rng(1))
    with pytest.raises(MirrorgenError, match="columns"):
        mirror_states(x[:, :-1], sc)
    with pytest.raises(MirrorgenError, match="sagittal"):
        mirror_states(x, sc, Plane.from_normal_point([0, 1, 0], [0, 0.05, 0]))
    with pytest.raises(MirrorgenError, match="q_ref"):
        SceneModel.from_xml(_scene_xml())                # unknown robot: q_ref needed
    with pytest.raises(MirrorgenError, match="base"):
        SceneModel.from_xml(_scene_xml(), q_ref=TOY_QREF, robot_prefix="robot1_")


def test_mirror_model_xml_reflects_fixed_bodies_only():
    xml = _scene_xml(_OBJECTS.split('<body name="ell_main"')[0])
    sc = SceneModel.from_xml(xml, q_ref=TOY_QREF)
    out = mirror_model_xml(xml, sc)
    changed = [(a, b) for a, b in zip(xml.splitlines(), out.splitlines()) if a != b]
    assert len(changed) == 1 and 'name="post"' in changed[0][1]
    m0, m1 = mujoco.MjModel.from_xml_string(xml), mujoco.MjModel.from_xml_string(out)
    d0, d1 = mujoco.MjData(m0), mujoco.MjData(m1)
    mujoco.mj_kinematics(m0, d0)
    mujoco.mj_kinematics(m1, d1)
    g = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_BODY, "post")
    gid = [i for i in range(m0.ngeom) if m0.geom_bodyid[i] == g][0]
    _assert_box_reflected(d0.geom_xpos[gid], d0.geom_xmat[gid], d1.geom_xpos[gid], d1.geom_xmat[gid],
                          m0.geom_size[gid], sc.plane)
    # euler-given orientation is replaced by the equivalent quat
    xml_e = xml.replace('quat="0.9238795 0 0 0.3826834"', 'euler="0 0 0.7853982"')
    out_e = mirror_model_xml(xml_e, SceneModel.from_xml(xml_e, q_ref=TOY_QREF))
    assert "euler" not in out_e.split('name="post"')[1].split(">")[0]
    # a chiral fixed body becomes its mirror image: reflected position, orientation kept,
    # contents reflected (its geometry: tests/test_mirror_image.py)
    chiral = xml.replace('<geom type="box" size="0.02 0.03 0.1"/>',
                         '<geom type="box" size="0.05 0.01 0.01"/><geom type="box" size="0.01 0.02 0.01" '
                         'pos="-0.04 0.03 0"/><geom type="box" size="0.01 0.01 0.01" pos="0 0 0.02"/>')
    sc_c = SceneModel.from_xml(chiral, q_ref=TOY_QREF)
    assert sc_c.chiral_fixed_bodies == ("post",) and sc_c.fixed_body("post").mirror_image
    out_c = mujoco.MjModel.from_xml_string(mirror_model_xml(chiral, sc_c))
    g = mujoco.mj_name2id(out_c, mujoco.mjtObj.mjOBJ_BODY, "post")
    np.testing.assert_allclose(out_c.body_quat[g], sc_c.fixed_body("post").quat_wxyz, atol=1e-12)
    np.testing.assert_allclose(out_c.body_pos[g], sc_c.plane.reflect_points(sc_c.fixed_body("post").pos), atol=1e-12)


def _assert_box_reflected(p0, r0, p1, r1, size, plane, atol=1e-9):
    corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) * size
    c0 = plane.reflect_points(p0 + corners @ np.asarray(r0).reshape(3, 3).T)
    c1 = p1 + corners @ np.asarray(r1).reshape(3, 3).T
    d = np.linalg.norm(c0[:, None] - c1[None], axis=-1)
    assert d.min(axis=1).max() < atol and d.min(axis=0).max() < atol


def test_free_body_velocity_convention_by_integration():
    """qvel of a free joint is [v world, w body]: the mirrored state, integrated by MuJoCo,
    stays the mirror image of the integrated original (a tumbling asymmetric top whose only
    mirror symmetry is across its local x plane, so C != S numerically). Treating the angular
    part as world-frame (w* = -S w) would not."""
    objs = """<body name="box_main" pos="0.1 0.2 0.9" quat="0.8 0.2 0.1 0.556776436">
      <freejoint name="box_joint"/><geom type="box" size="0.05 0.02 0.01"/>
      <geom type="box" size="0.01 0.01 0.01" pos="0 0.015 0.015"/></body>"""
    xml = _scene_xml(objs)
    sc = SceneModel.from_xml(xml, q_ref=TOY_QREF)
    assert [a.tolist() for a in sc.free_objects[0].symmetry_axes] == [[1.0, 0.0, 0.0]]
    m = mujoco.MjModel.from_xml_string(xml)
    rng = np.random.default_rng(3)
    x0 = _random_states(sc, 1, rng)[0]
    x0[1 + sc.nq + sc.free_objects[0].qvel_adr + 3:][:3] = [3.0, -5.0, 7.0]

    def run(x, steps=300):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = x[1:1 + m.nq], x[1 + m.nq:]
        out = []
        for _ in range(steps):
            mujoco.mj_step(m, d)
            out.append(np.r_[d.time, d.qpos, d.qvel])
        return np.array(out)

    a = run(x0)
    b = run(mirror_states(x0, sc))
    ref = mirror_states(a, sc)
    o = sc.free_objects[0]
    sl = slice(1 + o.qpos_adr, 1 + o.qpos_adr + 7)
    err_q = np.abs(b[:, sl] - ref[:, sl]).max()
    assert err_q < 1e-6, err_q
    # wrong convention: treat the angular part as world-frame (w* = -S w)
    bad = mirror_states(x0, sc)
    w = x0[1 + sc.nq + o.qvel_adr + 3:][:3]
    bad[1 + sc.nq + o.qvel_adr + 3:][:3] = -sc.plane.reflect_vectors(w)
    assert np.abs(run(bad)[:, sl] - ref[:, sl]).max() > 1e-3


# An arm with a lateral offset between its shoulder and elbow (as the Sawyer, UR5e and Kinova3
# have): no configuration makes it its own mirror, so its twin's joints come from IK.
_OFFSET_ARM = """
    <body name="robot0_base" pos="-0.5 0 0.8">
      <geom type="cylinder" size="0.05 0.05"/>
      <body name="robot0_l1" pos="0 0 0.1">
        <joint name="robot0_j1" axis="0 0 1" range="-3 3"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
        <body name="robot0_l2" pos="0 0 0.3">
          <joint name="robot0_j2" axis="0 1 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
          <body name="robot0_l3" pos="0.3 0.06 0">
            <joint name="robot0_j3" axis="0 1 0" range="-2.5 2.5"/>
            <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
            <body name="robot0_l4" pos="0.3 0 0">
              <joint name="robot0_j4" axis="1 0 0" range="-3 3"/>
              <geom type="sphere" size="0.02"/>
              <body name="robot0_l5" pos="0.05 0 0">
                <joint name="robot0_j5" axis="0 1 0" range="-2 2"/>
                <geom type="sphere" size="0.02"/>
                <body name="robot0_l6" pos="0.05 0 0" quat="0.7071068 0 0.7071068 0">
                  <joint name="robot0_j6" axis="0 0 1" range="-3 3"/>
                  <geom type="box" size="0.02 0.04 0.02"/>
                  <body name="gripper0_right_gripper" pos="0 0 0.02">
                    <body name="gripper0_leftfinger" pos="0 0 0.03">
                      <joint name="gripper0_finger_joint1" type="slide" axis="0 1 0" range="0 0.04"/>
                      <geom type="box" size="0.01 0.005 0.03" pos="0 0.01 0.03"/>
                    </body>
                    <body name="gripper0_rightfinger" pos="0 0 0.03">
                      <joint name="gripper0_finger_joint2" type="slide" axis="0 1 0" range="-0.04 0"/>
                      <geom type="box" size="0.01 0.005 0.03" pos="0 -0.01 0.03"/>
                    </body>
                    <site name="gripper0_grip_site" pos="0 0 0.1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def test_arm_without_joint_space_mirror_is_mirrored_by_ik():
    objects = _OBJECTS[:_OBJECTS.index('    <body name="ell_main"')]   # no chiral object here
    xml = _scene_xml(objects).replace(_ARM, _OFFSET_ARM)
    q_ref = [0.0, 0.4, 1.2, 0.0, 0.4, 0.0]
    sc = SceneModel.from_xml(xml, q_ref=q_ref)
    assert sc.arm_mirror == "ik" and "no joint-space mirror" in sc.ik_reason, sc.ik_reason
    assert any("mirror-image arm" in w for w in sc.warnings)
    assert sc.gripper.partner == (1, 0) and sc.gripper.signs == (-1, -1)
    T = 12
    x = np.zeros((T, sc.state_size))
    x[:, 1:1 + sc.nq] = sc.model.qpos0
    path = np.linspace(0, 1, T)[:, None]
    q = np.array(q_ref) + path * np.array([0.5, 0.2, -0.3, 0.4, 0.3, 0.6])  # a continuous arm path
    for k, j in enumerate(sc.arm_joints):
        x[:, 1 + j.qpos_adr] = q[:, k]
        x[:, 1 + sc.nq + j.qvel_adr] = 0.1 * (k + 1)
    stats = {}
    tw = mirror_states(x, sc, ik_stats=stats)
    assert stats["ik_error_mm"] < 1e-6 and stats["ik_error_deg"] < 1e-6, stats
    m, d = sc.model, mujoco.MjData(sc.model)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "gripper0_grip_site")
    c = np.eye(3) - 2 * np.outer(sc.tool_normal, sc.tool_normal)
    S = sc.plane.linear
    qa = [1 + j.qpos_adr for j in sc.arm_joints]
    for t in range(T):   # the twin's grip site is the mirror of the original's, pose and twist
        d.qpos[:] = x[t, 1:1 + sc.nq]
        mujoco.mj_kinematics(m, d)
        p, r = sc.plane.reflect_points(d.site_xpos[sid][None])[0], S @ d.site_xmat[sid].reshape(3, 3) @ c
        d.qpos[:] = tw[t, 1:1 + sc.nq]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site_xpos[sid], p, atol=1e-9)
        np.testing.assert_allclose(d.site_xmat[sid].reshape(3, 3), r, atol=1e-9)
    assert np.max(np.abs(np.diff(tw[:, qa], axis=0))) < 0.3          # continuous, no branch jumps
    for k, j in enumerate(sc.arm_joints):                             # inside the limits
        assert np.all(tw[:, qa[k]] >= j.range[0]) and np.all(tw[:, qa[k]] <= j.range[1])
    with pytest.raises(MirrorgenError, match="IK"):
        sc.mirror_robot_qpos(x[0, 1:1 + sc.nq])
