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

import json
import os
import subprocess
from pathlib import Path

import mujoco
import numpy as np

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mirrorgen.errors import MirrorgenError
from mirrorgen.scene.mjcf import kinematic_model
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.states import mirror_model_xml, mirror_states
from toy_scene import (IMAGES, MESH, OBJECTS, TOY_QREF, image_states, involution_errors, reflection_errors,
                       scene_and_xml, scene_xml)

ATOL = 1e-9
#: MuJoCo computes mesh inertia from float32 vertices
INERTIA_RTOL = 1e-6


def _assert_exact(r: dict) -> None:
    assert r["points"] < ATOL and r["axes"] < ATOL and r["com"] < ATOL, r
    assert r["inertia"] < INERTIA_RTOL and r["mass"] < 1e-9 and r["joint_values"] == 0.0, r


def test_scene_sorts_mirror_images():
    _, sc = scene_and_xml()
    assert [b.body for b in sc.mirror_images] == ["ell_main", "wedge_main", "kettle_main", "cabinet"]
    assert not sc.free_object("box_main").mirror_image           # symmetric: its own symmetry
    assert sc.fixed_body("cabinet").joints == ("cab_hinge", "cab_slide")
    assert sc.free_object("kettle_main").joints == ("kettle_lid_hinge", "kettle_knob_slide")  # articulated free object
    assert not sc.uncovered
    info = {i["body"]: i for i in sc.mirror_image_info()}
    assert info["cabinet"]["reason"] == "articulated (cab_hinge, cab_slide)"
    assert info["kettle_main"]["reason"] == "articulated (kettle_lid_hinge, kettle_knob_slide)"
    assert info["kettle_main"]["kind"] == "free object"
    assert "wedge" in info["wedge_main"]["reason"] and info["wedge_main"]["kind"] == "free object"


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_reflected_subtree_is_the_world_reflection(seed):
    """Mesh vertices, box corners, capsule ends, sites and joint anchors of every mirror image,
    in the twin's model at the twin's state, are the reflection of the original's; hinge axes
    ``-S a``, slide axes ``S a``; world inertia ``S I S``; joint values unchanged."""
    _assert_exact(reflection_errors(seed))


def test_mirroring_twice_gives_back_the_original_geometry():
    r = involution_errors(7)
    assert r["same_images"] and r["points"] < ATOL and r["states"] < 1e-12 and r["inertia"] < INERTIA_RTOL, r
    xml, sc = scene_and_xml()
    twin_xml = mirror_model_xml(xml, sc)
    back_xml = mirror_model_xml(twin_xml, SceneModel.from_xml(twin_xml, q_ref=TOY_QREF))
    scales = [np.array(x.split('name="wedge"')[1].split('scale="')[1].split('"')[0].split(), float)
              for x in (twin_xml, back_xml)]
    assert sorted(scales[0]) == [-1.0, 1.0, 1.0] and scales[1].tolist() == [1.0, 1.0, 1.0], scales


def test_mirror_images_under_mujoco_2_3(mujoco23_env):
    """The same checks under mujoco 2.3.7 (the stack robomimic's data were recorded with): it
    accepts a negative mesh scale and reflects the meshes, inertias and joints alike."""
    tests = Path(__file__).resolve().parent
    proc = subprocess.run([mujoco23_env["python"], str(tests / "toy_scene.py"), "4"], capture_output=True, text=True,
                          timeout=300, cwd=tests, env={**os.environ, "PYTHONPATH": str(tests)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout)
    print(f"\nmujoco {out['mujoco']}: {out}")
    assert out["mujoco"] == "2.3.7"
    for r in out["reflection"]:
        _assert_exact(r)
    inv = out["involution"]
    assert inv["same_images"] and inv["points"] < ATOL and inv["states"] < 1e-12, inv


def test_a_fixed_camera_inside_a_mirror_image_sees_the_flipped_image():
    """A fixed camera inside a mirror image is placed at ``P X C_x`` (``C_x``: its image x-axis
    reflected): from there the reflected world is the horizontally flipped image it saw."""
    cam = IMAGES.replace('<site name="cab_handle"', '<camera name="cab_cam" pos="0.01 0.02 0.03" '
                                                    'quat="0.9 0.1 0.3 0.2"/><site name="cab_handle"')
    xml = scene_xml(OBJECTS + cam, MESH)
    sc = SceneModel.from_xml(xml, q_ref=TOY_QREF)
    m0, m1 = kinematic_model(xml), kinematic_model(mirror_model_xml(xml, sc))
    d0, d1 = mujoco.MjData(m0), mujoco.MjData(m1)
    for m, d in ((m0, d0), (m1, d1)):
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
    c = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_CAMERA, "cab_cam")
    S, off = sc.plane.linear, sc.plane.offset
    assert np.abs(S @ d0.cam_xpos[c] + off - d1.cam_xpos[c]).max() < 1e-12
    flipped = S @ d0.cam_xmat[c].reshape(3, 3) @ np.diag([-1.0, 1.0, 1.0])
    assert np.abs(flipped - d1.cam_xmat[c].reshape(3, 3)).max() < 1e-12


def test_what_the_rule_cannot_cover_is_refused_in_one_line():
    ball = IMAGES.replace('name="cab_slide" type="slide" pos="0 0 0" axis="1 0.3 0" range="-0.05 0.05"',
                           'name="cab_ball" type="ball"')
    xml = scene_xml(OBJECTS + ball, MESH)
    sc = SceneModel.from_xml(xml, q_ref=TOY_QREF)
    assert [n for n, _ in sc.uncovered] == ["cab_ball"]
    with pytest.raises(MirrorgenError, match="cab_ball") as exc:
        mirror_states(image_states(sc, 0), sc)
    assert "\n" not in exc.value.one_line()
    cam = IMAGES.replace('<site name="cab_handle"', '<camera name="cab_cam" pos="0 0 0" mode="track"/>'
                                                    '<site name="cab_handle"')
    xml = scene_xml(OBJECTS + cam, MESH)
    with pytest.raises(MirrorgenError, match="body 'cabinet': camera cab_cam in mode 'track'") as exc:
        mirror_model_xml(xml, SceneModel.from_xml(xml, q_ref=TOY_QREF))
    shared = IMAGES + '<geom name="stand" type="mesh" mesh="wedge" pos="0.3 0.3 0.8"/>'  # a worldbody geom
    xml = scene_xml(OBJECTS + shared, MESH)
    with pytest.raises(MirrorgenError, match="mesh 'wedge' is used by 1 geom"):
        mirror_model_xml(xml, SceneModel.from_xml(xml, q_ref=TOY_QREF))
    weld = scene_xml(OBJECTS + IMAGES, MESH).replace("</worldbody>", "</worldbody><equality>"
                                                     '<weld body1="cab_drawer" body2="post"/></equality>')
    with pytest.raises(MirrorgenError, match="<weld> equality constraint on 'cab_drawer'"):
        mirror_model_xml(weld, SceneModel.from_xml(weld, q_ref=TOY_QREF))
    coupled = scene_xml(OBJECTS + IMAGES, MESH).replace("</worldbody>", "</worldbody><equality>"
                                                        '<joint joint1="cab_hinge" joint2="cab_slide"/></equality>')
    mirror_model_xml(coupled, SceneModel.from_xml(coupled, q_ref=TOY_QREF))  # joint values kept: fine
