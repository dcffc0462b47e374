"""Mirror-image objects on hand-written MJCF (MuJoCo only, no simulator): chiral free objects,
mesh objects (an inline mesh: no files) and an articulated fixed body are replaced by their
mirror image in the twin's ``model_file`` (:mod:`mirrorgen.scene.mirror_image`).

Properties checked at random states: every point of a reflected subtree (mesh vertices through
``mesh_vert``/``geom_xpos``/``geom_xmat``, box corners, sites, joint anchors and axes) in the
twin's model at the twin's state is the world reflection of the original's; hinge/slide values
are unchanged; mirroring twice gives back the original's geometry, mass and inertia.
The robosuite scenes (PickPlaceCan's meshes, Door) are checked in ``test_mimicgen_tasks.py``.
"""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mirrorgen.errors import MirrorgenError
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.states import mirror_model_xml, mirror_states
from test_scene_mirror import TOY_QREF, _OBJECTS, _random_states, _scene_xml

_IMAGES = """
    <body name="wedge_main" pos="0.1 0.2 0.9">
      <freejoint name="wedge_joint"/>
      <geom name="wedge_g0" type="mesh" mesh="wedge" pos="0.01 -0.02 0.005" quat="0.9 0.3 -0.2 0.1" density="500"/>
      <geom name="wedge_g1" type="mesh" mesh="wedge" contype="0" conaffinity="0" group="1" mass="0"
            pos="0.01 -0.02 0.005" quat="0.9 0.3 -0.2 0.1"/>
      <site name="wedge_site" pos="0.02 0.03 -0.01" size="0.002"/>
    </body>
    <body name="cabinet" pos="0.2 -0.25 0.8" quat="0.96 0 0 0.28">
      <geom name="cab_wall" type="box" size="0.1 0.01 0.1" pos="0 0.1 0"/>
      <body name="cab_door" pos="0.05 0.02 0" quat="0.98 0.1 0.05 0.1">
        <inertial pos="0.01 0.02 0.03" mass="0.5" fullinertia="0.003 0.0025 0.002 0.0003 -0.0002 0.0001"/>
        <joint name="cab_hinge" type="hinge" pos="0.04 0.01 0" axis="0.2 0.1 1" range="0 1.2"/>
        <geom name="cab_panel" type="box" size="0.04 0.005 0.08" pos="0 0.01 0" quat="0.95 0 0.2 0.24"/>
        <geom name="cab_knob" type="capsule" fromto="0 0 0 0.02 0.03 0.01" size="0.005"/>
        <site name="cab_handle" pos="-0.03 0.02 0.01" size="0.003"/>
        <body name="cab_drawer" pos="0 0.03 -0.02">
          <inertial pos="0.005 0 0" quat="0.9 0.1 0.3 0.2" mass="0.2" diaginertia="0.001 0.0008 0.0005"/>
          <joint name="cab_slide" type="slide" pos="0 0 0" axis="1 0.3 0" range="-0.05 0.05"/>
          <geom name="cab_box" type="box" size="0.02 0.02 0.01" pos="0.01 0.005 0"/>
        </body>
      </body>
    </body>"""
_MESH = '<mesh name="wedge" vertex="0 0 0  0.05 0 0  0 0.03 0  0 0 0.02  0.012 0.021 0.033"/>'
_SCENE = _OBJECTS + _IMAGES  # box (symmetric), ell (chiral primitives), post (fixed), wedge, cabinet
ATOL = 1e-9


def _scene_and_xml():
    xml = _scene_xml(_SCENE, _MESH)
    return xml, SceneModel.from_xml(xml, q_ref=TOY_QREF)


def _states(sc, seed):
    rng = np.random.default_rng(seed)
    x = _random_states(sc, 3, rng)
    for b in sc.fixed_bodies:
        for a, name in zip(b.joint_qpos_adr, b.joints):
            j = mujoco.mj_name2id(sc.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            x[:, 1 + a] = rng.uniform(*sc.model.jnt_range[j], 3)
    return x


def _points(model, data, bodies: set[int]) -> list[tuple[bool, np.ndarray]]:
    """World points of the given bodies, one group per element, in a fixed order: mesh vertices
    (ordered: the same vertex must land on the reflection of itself), box corners and capsule
    ends (as sets: a reflected box lists its corners in another order), site positions, joint
    anchors. Each group is ``(ordered, points)``."""
    out = []
    corners = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], float)
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) not in bodies:
            continue
        r, p = data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            k = int(model.geom_dataid[g])
            v = model.mesh_vert[model.mesh_vertadr[k]:model.mesh_vertadr[k] + model.mesh_vertnum[k]]
            out.append((True, p + v @ r.T))
        elif model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            out.append((False, p + (corners * model.geom_size[g]) @ r.T))
        else:  # capsules: the two ends of the axis
            out.append((False, p + np.array([[0, 0, -1], [0, 0, 1]]) * model.geom_size[g][1] @ r.T))
    out += [(True, data.site_xpos[s][None]) for s in range(model.nsite) if int(model.site_bodyid[s]) in bodies]
    out += [(True, data.xanchor[j][None]) for j in range(model.njnt) if int(model.jnt_bodyid[j]) in bodies]
    return out


def _worst(got, want, plane=None) -> float:
    """The largest distance between corresponding groups of :func:`_points` (``want`` reflected
    by ``plane`` first when given); unordered groups compared as sets."""
    worst = 0.0
    assert len(got) == len(want)
    for (ordered, a), (_, b) in zip(got, want):
        b = plane.reflect_points(b) if plane is not None else b
        d = np.linalg.norm(a[:, None] - b[None], axis=-1)
        e = np.diagonal(d).max() if ordered else max(d.min(axis=0).max(), d.min(axis=1).max())
        worst = max(worst, float(e))
    return worst


def _image_bodies(model, sc) -> set[int]:
    return {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in sc.mirror_image_normals}


def _kin(model, x):
    d = mujoco.MjData(model)
    d.qpos[:] = x[1:1 + model.nq]
    mujoco.mj_kinematics(model, d)
    return d


def test_scene_sorts_mirror_images():
    _, sc = _scene_and_xml()
    assert [b.body for b in sc.mirror_images] == ["ell_main", "wedge_main", "cabinet"]
    assert not sc.free_object("box_main").mirror_image           # symmetric: its own symmetry
    assert sc.fixed_body("cabinet").joints == ("cab_hinge", "cab_slide")
    assert not sc.uncovered
    info = {i["body"]: i for i in sc.mirror_image_info()}
    assert info["cabinet"]["reason"] == "articulated (cab_hinge, cab_slide)"
    assert "wedge" in info["wedge_main"]["reason"] and info["wedge_main"]["kind"] == "free object"


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_reflected_subtree_is_the_world_reflection(seed):
    xml, sc = _scene_and_xml()
    twin_xml = mirror_model_xml(xml, sc)
    m0, m1 = mujoco.MjModel.from_xml_string(xml), mujoco.MjModel.from_xml_string(twin_xml)
    bodies = _image_bodies(m0, sc)
    x = _states(sc, seed)
    y = mirror_states(x, sc)
    for b in sc.fixed_bodies:                                   # joint values unchanged
        np.testing.assert_array_equal(y[:, 1 + np.array(b.joint_qpos_adr, int)], x[:, 1 + np.array(b.joint_qpos_adr, int)])
    for t in range(len(x)):
        d0, d1 = _kin(m0, x[t]), _kin(m1, y[t])
        assert _worst(_points(m1, d1, bodies), _points(m0, d0, bodies), sc.plane) < ATOL
        for j in range(m0.njnt):                                # hinge axes -S a, slide axes S a
            if int(m0.jnt_bodyid[j]) in bodies and m0.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
                s = -1.0 if m0.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE else 1.0
                np.testing.assert_allclose(d1.xaxis[j], s * sc.plane.reflect_vectors(d0.xaxis[j]), atol=ATOL)
    np.testing.assert_allclose(m1.body_mass, m0.body_mass, rtol=1e-9, atol=0)
    # the inertia ellipsoid of each body is reflected: world inertia tensors agree under S
    d0, d1 = _kin(m0, x[0]), _kin(m1, y[0])
    S = sc.plane.linear
    for b in bodies:
        i0 = d0.ximat[b].reshape(3, 3) @ np.diag(m0.body_inertia[b]) @ d0.ximat[b].reshape(3, 3).T
        i1 = d1.ximat[b].reshape(3, 3) @ np.diag(m1.body_inertia[b]) @ d1.ximat[b].reshape(3, 3).T
        # (mesh inertia comes from float32 vertices: 1e-6 of the tensor)
        np.testing.assert_allclose(i1, S @ i0 @ S, rtol=0, atol=1e-6 * np.abs(i0).max())
        np.testing.assert_allclose(d1.xipos[b], sc.plane.reflect_points(d0.xipos[b]), atol=ATOL)


def test_mirroring_twice_gives_back_the_original_geometry():
    xml, sc = _scene_and_xml()
    twin_xml = mirror_model_xml(xml, sc)
    twin_sc = SceneModel.from_xml(twin_xml, q_ref=TOY_QREF)
    assert [b.body for b in twin_sc.mirror_images] == [b.body for b in sc.mirror_images]
    back_xml = mirror_model_xml(twin_xml, twin_sc)
    m0, m2 = mujoco.MjModel.from_xml_string(xml), mujoco.MjModel.from_xml_string(back_xml)
    x = _states(sc, 7)
    back = mirror_states(mirror_states(x, sc), twin_sc)
    assert np.abs(back - x).max() < 1e-12
    bodies = _image_bodies(m0, sc)
    for t in range(len(x)):
        assert _worst(_points(m2, _kin(m2, back[t]), bodies), _points(m0, _kin(m0, x[t]), bodies)) < ATOL
    np.testing.assert_allclose(m2.body_inertia, m0.body_inertia, rtol=1e-6, atol=1e-15)
    assert 'scale="1 1 1"' in back_xml or "scale" not in back_xml.split('name="wedge"')[1].split(">")[0]


def test_what_the_rule_cannot_cover_is_refused_in_one_line():
    ball = _IMAGES.replace('name="cab_slide" type="slide" pos="0 0 0" axis="1 0.3 0" range="-0.05 0.05"',
                           'name="cab_ball" type="ball"')
    xml = _scene_xml(_OBJECTS + ball, _MESH)
    sc = SceneModel.from_xml(xml, q_ref=TOY_QREF)
    assert [n for n, _ in sc.uncovered] == ["cab_ball"]
    with pytest.raises(MirrorgenError, match="cab_ball") as exc:
        mirror_states(_states(sc, 0), sc)
    assert "\n" not in exc.value.one_line()
    cam = _IMAGES.replace('<site name="cab_handle"', '<camera name="cab_cam" pos="0 0 0"/><site name="cab_handle"')
    xml = _scene_xml(_OBJECTS + cam, _MESH)
    with pytest.raises(MirrorgenError, match="body 'cabinet': <camera> inside it") as exc:
        mirror_model_xml(xml, SceneModel.from_xml(xml, q_ref=TOY_QREF))
    shared = _IMAGES + '<geom name="stand" type="mesh" mesh="wedge" pos="0.3 0.3 0.8"/>'  # a worldbody geom
    xml = _scene_xml(_OBJECTS + shared, _MESH)
    with pytest.raises(MirrorgenError, match="mesh 'wedge' is used by 1 geom"):
        mirror_model_xml(xml, SceneModel.from_xml(xml, q_ref=TOY_QREF))
