"""Symmetric objects mirror to their mirrored placement: ``R* = S R S`` (the conjugate rule).

An object symmetric under the reflection taken in its own model frame (cubes, nuts) gets the
twin orientation ``S R S``, quaternion ``(w, -S v)``: an object standing turned by yaw theta
becomes the same object turned by -theta, which is what the env's sampler draws on the
mirrored side. Checked on the scenes the tests record (their own ``model_file``), as a rule for
random orientations and for its consequence on a yaw distribution.
"""
from __future__ import annotations

import h5py
import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

from mirrorgen.geometry.reflection import Plane
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.states import conjugate_axis, mirror_states, object_symmetry_normals

pytestmark = pytest.mark.sim

#: fixture -> the free objects its task has (all symmetric under the robot plane's reflection)
TASKS = {"lift_lowdim": {"cube_main"}, "stack_lowdim": {"cubeA_main", "cubeB_main"},
         "square_lowdim": {"SquareNut_main", "RoundNut_main"}}  # the round nut is parked off the table


def _scene_and_state(path):
    with h5py.File(path, "r") as f:
        grp = f["data"]["demo_0"]
        xml = grp.attrs["model_file"]
        scene = SceneModel.from_xml(xml.decode() if isinstance(xml, bytes) else xml)
        return scene, grp["states"][0]


def _with_quats(state, obj, quats_wxyz):
    x = np.repeat(state[None], len(quats_wxyz), axis=0)
    x[:, 1 + obj.qpos_adr + 3:1 + obj.qpos_adr + 7] = quats_wxyz
    return x


@pytest.mark.parametrize("name", list(TASKS))
def test_random_orientations_mirror_to_the_conjugate(request, name):
    scene, state = _scene_and_state(request.getfixturevalue(name))
    n = scene.plane.normal
    S = scene.plane.linear
    assert {o.body for o in scene.free_objects} == TASKS[name]
    for obj in scene.free_objects:
        assert conjugate_axis(obj, n) is not None, f"{obj.body} should be symmetric in its own frame"
        q = np.roll(Rotation.random(200, random_state=1).as_quat(), 1, axis=1)  # wxyz, either sign
        twin = mirror_states(_with_quats(state, obj, q), scene)
        got = twin[:, 1 + obj.qpos_adr + 3:1 + obj.qpos_adr + 7]
        want = np.concatenate([q[:, :1], -(q[:, 1:] @ S.T)], axis=1)
        np.testing.assert_allclose(got, want, atol=1e-15, err_msg=obj.body)
        np.testing.assert_array_equal(object_symmetry_normals(twin, scene)[obj.body], n)
        np.testing.assert_allclose(mirror_states(twin, scene), _with_quats(state, obj, q), atol=1e-12)


@pytest.mark.parametrize("name", list(TASKS))
def test_source_yaws_in_0_90_give_twin_yaws_in_minus_90_0(request, name):
    """The consequence: yaws uniform in [0, 90] deg become yaws uniform in [-90, 0], each
    exactly -theta (the old nearest-representation rule gave 180 - theta above 45 deg)."""
    scene, state = _scene_and_state(request.getfixturevalue(name))
    rng = np.random.default_rng(0)
    theta = rng.uniform(0.0, 90.0, size=2000)
    for obj in scene.free_objects:
        base = Rotation.from_quat(np.roll(state[1 + obj.qpos_adr + 3:1 + obj.qpos_adr + 7], -1))
        # the object as it stands in the recording, turned about world z by theta
        turned = Rotation.from_euler("z", theta[:, None], degrees=True) * base
        twin = mirror_states(_with_quats(state, obj, np.roll(turned.as_quat(), 1, axis=1)), scene)
        R_twin = Rotation.from_quat(np.roll(twin[:, 1 + obj.qpos_adr + 3:1 + obj.qpos_adr + 7], -1, axis=1))
        S = Plane.world_y().linear
        base_twin = Rotation.from_matrix(S @ base.as_matrix() @ S)
        yaw = (R_twin * base_twin.inv()).as_rotvec(degrees=True)
        np.testing.assert_allclose(yaw[:, :2], 0.0, atol=1e-9)
        np.testing.assert_allclose(yaw[:, 2], -theta, atol=1e-9)
        assert stats.kstest(-yaw[:, 2], stats.uniform(0, 90).cdf).pvalue > 0.01
