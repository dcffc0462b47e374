"""``matrix_to_quat_xyzw_mat2quat`` against robosuite's own ``transform_utils.mat2quat``,
bit for bit, on random rotations and on half turns (``w`` = 0 up to float32 rounding, where
the sign is the eigen-solver's), the case the twin's float32 sensors meet."""
from __future__ import annotations

import numpy as np
import pytest

from mirrorgen.geometry.rotations import matrix_to_quat_xyzw_mat2quat, quat_xyzw_to_matrix

T = pytest.importorskip("robosuite.utils.transform_utils", reason="robosuite is not installed")


def _rotations(rng, n):
    q = rng.normal(size=(n, 4))
    return quat_xyzw_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


def _half_turns(rng, n):
    """Rotations by pi about random axes, tilted by up to 1e-5 rad (w ~ 1e-6)."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    q = np.concatenate([axis, np.zeros((n, 1))], axis=1)
    tilt = rng.normal(scale=1e-5, size=(n, 4))
    q = q + tilt
    return quat_xyzw_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


@pytest.mark.parametrize("kind", ["random", "half turns", "axis half turns"])
def test_same_quaternion_as_robosuite_bit_for_bit(kind):
    rng = np.random.default_rng(3)
    if kind == "random":
        rots = _rotations(rng, 200)
    elif kind == "half turns":
        rots = _half_turns(rng, 200)
    else:  # exact half turns about the coordinate axes and their diagonals
        rots = np.array([np.diag(d) for d in ([-1, -1, 1], [-1, 1, -1], [1, -1, -1])]
                        + [quat_xyzw_to_matrix(np.array([1.0, 1.0, 0.0, 0.0]) / np.sqrt(2))])
    ours = matrix_to_quat_xyzw_mat2quat(rots)
    theirs = np.array([T.mat2quat(r) for r in rots], dtype=np.float64)
    np.testing.assert_array_equal(ours, theirs)
    assert np.all(ours[:, 3] >= 0)


def _quats(rng, n):
    """Random unit quaternions, and n more near half turns (w ~ 1e-6)."""
    q = rng.normal(size=(2 * n, 4))
    q[n:, 3] = rng.normal(scale=1e-6, size=n)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quat2mat_is_robosuites_bit_for_bit():
    from mirrorgen.geometry.rotations import quat_xyzw_to_matrix_quat2mat

    for q in _quats(np.random.default_rng(5), 500):
        np.testing.assert_array_equal(quat_xyzw_to_matrix_quat2mat(q), T.quat2mat(q))


def test_relative_quaternion_is_robosuites_object_sensor_bit_for_bit():
    """PickPlace's ``obj_to_eef_quat`` chain, on random poses and on relative half turns (the
    object's rotation the hand's times a half turn, where the sign is float32 rounding's)."""
    from mirrorgen.geometry.rotations import relative_quat_xyzw_mat2pose

    rng = np.random.default_rng(6)
    ref = _quats(rng, 200)
    half = _half_turns(rng, 400)
    obj = np.concatenate([_quats(rng, 200)[:200], matrix_to_quat_xyzw_mat2quat(
        quat_xyzw_to_matrix(ref[200:]) @ half[:200])])
    ours = relative_quat_xyzw_mat2pose(ref, obj)
    pos = np.zeros(3)
    theirs = np.array([T.mat2pose(T.pose_in_A_to_pose_in_B(T.pose2mat((pos, b)), T.pose_inv(T.pose2mat((pos, a)))))[1]
                       for a, b in zip(ref, obj)], dtype=np.float64)
    np.testing.assert_array_equal(ours, theirs)
    assert np.abs(ours[200:, 3]).max() < 1e-4  # the half turns
