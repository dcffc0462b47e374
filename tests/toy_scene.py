"""A small made-up MuJoCo scene for the scene-mirror tests, and the mirror-image property
check on it, with no pytest import: ``python toy_scene.py`` runs the check and prints JSON, so
``tests/test_mirror_image.py`` runs it under mujoco 2.3.7 too (``mujoco23_env``).

The scene: a planar-symmetric 3-joint arm with a 2-finger gripper; a table; a fixed post; a
symmetric box; a chiral primitive object (``ell_main``); a mesh object (an inline mesh, no
files: ``wedge_main``) and an articulated cabinet (hinge + slide below a fixed body).
"""
from __future__ import annotations

import json
import sys

import mujoco
import numpy as np

from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.states import mirror_model_xml, mirror_states

# ---------------------------------------------------------------------------------------
# A small made-up scene: a planar-symmetric 3-joint arm with a 2-finger gripper, objects.
# ---------------------------------------------------------------------------------------

ARM = """
    <body name="robot0_base" pos="-0.5 0 0.8">
      <geom type="cylinder" size="0.05 0.05"/>
      <body name="robot0_link1" pos="0 0 0.1">
        <joint name="robot0_joint1" type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
        <body name="robot0_link2" pos="0 0 0.3">
          <joint name="robot0_joint2" type="hinge" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
          <body name="robot0_link3" pos="0.3 0 0" quat="0.7071068 0 0.7071068 0">
            <joint name="robot0_joint3" type="hinge" axis="0 0 1"/>
            <geom type="box" size="0.02 0.04 0.02"/>
            <body name="gripper0_leftfinger" pos="0 0 0.05">
              <joint name="gripper0_finger_joint1" type="slide" axis="0 1 0" range="0 0.04"/>
              <geom type="box" size="0.01 0.005 0.03" pos="0 0.01 0.03"/>
            </body>
            <body name="gripper0_rightfinger" pos="0 0 0.05">
              <joint name="gripper0_finger_joint2" type="slide" axis="0 1 0" range="-0.04 0"/>
              <geom type="box" size="0.01 0.005 0.03" pos="0 -0.01 0.03"/>
            </body>
            <site name="gripper0_grip_site" pos="0 0 0.1"/>
          </body>
        </body>
      </body>
    </body>"""

OBJECTS = """
    <body name="table" pos="0 0 0.4"><geom type="box" size="0.4 0.4 0.4"/></body>
    <body name="post" pos="0.1 0.2 0.9" quat="0.9238795 0 0 0.3826834">
      <geom type="box" size="0.02 0.03 0.1"/>
    </body>
    <body name="box_main" pos="0 0.1 0.85">
      <freejoint name="box_joint"/>
      <geom type="box" size="0.02 0.03 0.04"/>
      <geom type="box" size="0.02 0.03 0.04" contype="0" conaffinity="0" group="1"/>
    </body>
    <body name="ell_main" pos="0.1 -0.1 0.85" quat="0.8 0.2 0.1 0.556776436">
      <freejoint name="ell_joint"/>
      <geom type="box" size="0.05 0.01 0.01"/>
      <geom type="box" size="0.01 0.02 0.01" pos="-0.04 0.03 0"/>
      <geom type="box" size="0.01 0.01 0.01" pos="0 0 0.02"/>
    </body>"""


def scene_xml(objects: str = OBJECTS, extra_assets: str = "") -> str:
    return f"""<mujoco model="toy">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>
  <asset>{extra_assets}</asset>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1"/>
{ARM}
{objects}
  </worldbody>
</mujoco>"""


TOY_QREF = [0.0, 0.3, 0.0]


def random_states(scene: SceneModel, T: int, rng) -> np.ndarray:
    m = scene.model
    x = np.zeros((T, scene.state_size))
    x[:, 0] = np.arange(T) * 0.05
    x[:, 1:1 + m.nq] = m.qpos0
    for j in scene.arm_joints:
        x[:, 1 + j.qpos_adr] = rng.uniform(-1.5, 1.5, T)
    if scene.gripper is not None:
        a, b = scene.gripper.qpos_adr
        x[:, 1 + a] = rng.uniform(0, 0.04, T)
        x[:, 1 + b] = rng.uniform(-0.04, 0, T)
    for o in scene.free_objects:
        a = 1 + o.qpos_adr
        x[:, a:a + 3] = rng.normal([0, 0.1, 0.9], 0.1, (T, 3))
        q = rng.normal(size=(T, 4))
        x[:, a + 3:a + 7] = q / np.linalg.norm(q, axis=1, keepdims=True)
    x[:, 1 + m.nq:] = rng.normal(size=(T, m.nv))
    return x


IMAGES = """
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
    </body>
    <body name="kettle_main" pos="-0.1 -0.2 0.95" quat="0.9 0.1 -0.2 0.3">
      <freejoint name="kettle_joint"/>
      <geom name="kettle_pot" type="box" size="0.04 0.03 0.05" pos="0.005 0 0" density="400"/>
      <body name="kettle_lid" pos="0.01 0.02 0.05" quat="0.97 0.1 0.2 -0.05">
        <joint name="kettle_lid_hinge" type="hinge" pos="0.02 -0.01 0" axis="0.3 1 0.1" range="0 2"/>
        <geom name="kettle_lid_g" type="box" size="0.03 0.03 0.004" pos="0 0.01 0.002" quat="0.9 0 0.1 0.3"/>
        <site name="kettle_lid_tip" pos="0.03 0.02 0.01" size="0.002"/>
        <body name="kettle_knob" pos="0.01 0 0.01">
          <joint name="kettle_knob_slide" type="slide" axis="0.2 0.1 1" range="0 0.01"/>
          <geom name="kettle_knob_g" type="capsule" fromto="0 0 0 0.01 0.004 0.01" size="0.003"/>
        </body>
      </body>
    </body>"""
MESH = '<mesh name="wedge" vertex="0 0 0  0.05 0 0  0 0.03 0  0 0 0.02  0.012 0.021 0.033"/>'
SCENE = OBJECTS + IMAGES  # box (symmetric), ell (chiral primitives), post (fixed), wedge, cabinet, kettle
ATOL = 1e-9


def scene_and_xml():
    xml = scene_xml(SCENE, MESH)
    return xml, SceneModel.from_xml(xml, q_ref=TOY_QREF)


def image_states(sc, seed):
    rng = np.random.default_rng(seed)
    x = random_states(sc, 3, rng)
    for b in sc.free_objects + sc.fixed_bodies:
        for a, name in zip(b.joint_qpos_adr, b.joints):
            j = mujoco.mj_name2id(sc.model, mujoco.mjtObj.mjOBJ_JOINT, name)
            x[:, 1 + a] = rng.uniform(*sc.model.jnt_range[j], 3)
    return x


def points(model, data, bodies: set[int]) -> list[tuple[bool, np.ndarray]]:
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


def worst(got, want, plane=None) -> float:
    """The largest distance between corresponding groups of :func:`points` (``want`` reflected
    by ``plane`` first when given); unordered groups compared as sets."""
    worst = 0.0
    assert len(got) == len(want)
    for (ordered, a), (_, b) in zip(got, want):
        b = plane.reflect_points(b) if plane is not None else b
        assert a.shape == b.shape, (a.shape, b.shape)
        if ordered:
            e = np.linalg.norm(a - b, axis=-1).max()
        else:
            d = np.linalg.norm(a[:, None] - b[None], axis=-1)
            e = max(d.min(axis=0).max(), d.min(axis=1).max())
        worst = max(worst, float(e))
    return worst


def image_bodies(model, sc) -> set[int]:
    return {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in sc.mirror_image_normals}


def kin(model, x):
    d = mujoco.MjData(model)
    d.qpos[:] = x[1:1 + model.nq]
    mujoco.mj_kinematics(model, d)
    return d




def reflection_errors(seed: int) -> dict:
    """At random states of the toy scene (the mirror images' joints inside their ranges): the
    worst distance of a mirror image's point in the twin (twin model, twin state) from the
    reflection of the original's (m), of a hinge axis from ``-S a`` / a slide axis from ``S a``,
    of a world inertia tensor from ``S I S`` (relative to the tensor) and of a centre of mass;
    the largest change of a body mass (relative) and of a mirror image's joint value."""
    xml, sc = scene_and_xml()
    m0, m1 = mujoco.MjModel.from_xml_string(xml), mujoco.MjModel.from_xml_string(mirror_model_xml(xml, sc))
    bodies, S = image_bodies(m0, sc), sc.plane.linear
    x = image_states(sc, seed)
    y = mirror_states(x, sc)
    adr = 1 + np.array([a for b in sc.free_objects + sc.fixed_bodies for a in b.joint_qpos_adr], int)
    out = {"points": 0.0, "axes": 0.0, "inertia": 0.0, "com": 0.0,
           "mass": float(np.max(np.abs(m1.body_mass - m0.body_mass) / np.maximum(m0.body_mass, 1e-12))),
           "joint_values": float(np.abs(y[:, adr] - x[:, adr]).max())}
    for t in range(len(x)):
        d0, d1 = kin(m0, x[t]), kin(m1, y[t])
        out["points"] = max(out["points"], worst(points(m1, d1, bodies), points(m0, d0, bodies), sc.plane))
        for j in range(m0.njnt):
            if int(m0.jnt_bodyid[j]) in bodies and m0.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
                s = -1.0 if m0.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE else 1.0
                out["axes"] = max(out["axes"], float(np.abs(d1.xaxis[j] - s * S @ d0.xaxis[j]).max()))
        for b in bodies:
            i0 = d0.ximat[b].reshape(3, 3) @ np.diag(m0.body_inertia[b]) @ d0.ximat[b].reshape(3, 3).T
            i1 = d1.ximat[b].reshape(3, 3) @ np.diag(m1.body_inertia[b]) @ d1.ximat[b].reshape(3, 3).T
            out["inertia"] = max(out["inertia"], float(np.abs(i1 - S @ i0 @ S).max() / np.abs(i0).max()))
            out["com"] = max(out["com"], float(np.abs(d1.xipos[b] - sc.plane.reflect_points(d0.xipos[b])).max()))
    return out


def involution_errors(seed: int) -> dict:
    """The twin of the twin against the original: the worst distance of a mirror image's point
    (m), of a state entry, and of a body inertia (relative); and whether the twin's scene finds
    the same mirror images."""
    xml, sc = scene_and_xml()
    twin_xml = mirror_model_xml(xml, sc)
    twin_sc = SceneModel.from_xml(twin_xml, q_ref=TOY_QREF)
    m0, m2 = mujoco.MjModel.from_xml_string(xml), mujoco.MjModel.from_xml_string(mirror_model_xml(twin_xml, twin_sc))
    x = image_states(sc, seed)
    back = mirror_states(mirror_states(x, sc), twin_sc)
    bodies = image_bodies(m0, sc)
    pts = max(worst(points(m2, kin(m2, back[t]), bodies), points(m0, kin(m0, x[t]), bodies)) for t in range(len(x)))
    return {"points": pts, "states": float(np.abs(back - x).max()),
            "inertia": float(np.max(np.abs(m2.body_inertia - m0.body_inertia) / np.maximum(m0.body_inertia, 1e-15))),
            "same_images": [b.body for b in twin_sc.mirror_images] == [b.body for b in sc.mirror_images]}


if __name__ == "__main__":  # the checks under another MuJoCo (tests/test_mirror_image.py)
    print(json.dumps({"mujoco": mujoco.__version__,
                      "reflection": [reflection_errors(s) for s in range(int(sys.argv[1]) if len(sys.argv) > 1 else 4)],
                      "involution": involution_errors(7)}))
