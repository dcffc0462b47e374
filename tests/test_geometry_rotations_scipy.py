"""mirrorgen's rotation conversions (numpy, so that no command imports scipy) against scipy's
``Rotation``, the reference: values and quaternion signs, at every angle including 0 and pi,
for float32-stored (slightly non-orthonormal) matrices, and the chordal mean."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import (matrix_to_quat_xyzw, matrix_to_rotvec, mean_rotation, quat_xyzw_to_matrix,
                                          rotvec_to_matrix)

RNG = np.random.default_rng(20261217)


def _rotations(n: int = 20000) -> Rotation:
    """Random rotations, plus the hard ones: identity, tiny angles, exactly and nearly pi about
    axes and diagonals, and the four Shepperd branches' boundaries."""
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 1], [0, 1, -1]], float)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.array([0.0, 1e-12, 1e-8, 1e-4, 9.99e-4, 1.001e-3, 0.5, np.pi / 2, np.pi - 1e-9, np.pi - 1e-6, np.pi])
    special = (axes[:, None, :] * angles[None, :, None]).reshape(-1, 3)
    return Rotation.concatenate([Rotation.from_rotvec(special), Rotation.random(n, random_state=RNG)])


def test_quat_to_matrix_is_scipys():
    q = RNG.normal(size=(20000, 4))
    np.testing.assert_allclose(quat_xyzw_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-15, rtol=0)
    np.testing.assert_allclose(quat_xyzw_to_matrix(q.astype(np.float32)),
                               Rotation.from_quat(q.astype(np.float32)).as_matrix(), atol=1e-15, rtol=0)


@pytest.mark.parametrize("canonical", [False, True])
def test_matrix_to_quat_is_scipys_sign_included(canonical):
    m = _rotations().as_matrix()
    ours, ref = matrix_to_quat_xyzw(m, canonical=canonical), Rotation.from_matrix(m).as_quat(canonical=canonical)
    np.testing.assert_allclose(ours, ref, atol=2e-15, rtol=0)  # no sign freedom: a learner sees -q as another input
    m32 = m.astype(np.float32).astype(np.float64)  # stored as float32: off orthonormal by ~1e-7
    np.testing.assert_allclose(matrix_to_quat_xyzw(m32, canonical=canonical),
                               Rotation.from_matrix(m32).as_quat(canonical=canonical), atol=1e-14, rtol=0)


def test_rotvec_round_trips_are_scipys():
    r = _rotations()
    np.testing.assert_allclose(matrix_to_rotvec(r.as_matrix()), r.as_rotvec(), atol=5e-14, rtol=0)
    v = np.concatenate([r.as_rotvec(), RNG.normal(size=(1000, 3)) * 1e-5])
    np.testing.assert_allclose(rotvec_to_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=2e-15, rtol=0)


def test_mean_is_scipys():
    worst = 0.0
    for _ in range(300):
        n, spread = int(RNG.integers(1, 30)), RNG.uniform(0.01, 1.5)
        r = Rotation.random(random_state=RNG) * Rotation.from_rotvec(RNG.normal(size=(n, 3)) * spread)
        worst = max(worst, np.abs(mean_rotation(r.as_matrix()) - r.mean().as_matrix()).max())
    assert worst < 1e-12


def test_reflections_are_refused():
    with pytest.raises(MirrorgenError, match="non-positive determinant"):
        matrix_to_quat_xyzw(np.diag([1.0, 1.0, -1.0]))
