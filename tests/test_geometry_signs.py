"""Quaternion signs: the conjugate rule for symmetric objects and the sensor sign helpers."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import is_rotation, quat_xyzw_signs_like, quat_xyzw_w_nonnegative
from mirrorgen.scene.states import mirror_quat_conjugate_wxyz, quat_wxyz_to_matrix

SETTINGS = settings(max_examples=100, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def _wxyz(rot: Rotation) -> np.ndarray:
    return np.roll(rot.as_quat(), 1, axis=-1)


def _normal(rng) -> np.ndarray:
    n = rng.normal(size=3)
    return n / np.linalg.norm(n)


@SETTINGS
@given(seeds)
def test_conjugate_is_S_R_S_an_involution_and_keeps_w(seed):
    rng = np.random.default_rng(seed)
    n = _normal(rng)
    S = Plane.from_normal_point(n, rng.normal(size=3)).linear
    q = _wxyz(Rotation.random(16, random_state=seed))
    qm = mirror_quat_conjugate_wxyz(q, n)
    Rm = quat_wxyz_to_matrix(qm)
    np.testing.assert_allclose(Rm, S @ quat_wxyz_to_matrix(q) @ S, atol=1e-12)
    assert np.all(is_rotation(Rm, atol=1e-9))
    np.testing.assert_array_equal(qm[:, 0], q[:, 0])                      # the sign a sampler of -theta gives
    np.testing.assert_allclose(mirror_quat_conjugate_wxyz(qm, n), q, atol=1e-15)
    assert not np.any(np.signbit(qm) & (qm == 0))                          # no negative zeros


@pytest.mark.parametrize("theta_deg", [0.0, 10.0, 44.9, 45.1, 89.0, 135.0, 179.0, 181.0, 270.0, 359.0])
def test_conjugate_turns_yaw_theta_into_minus_theta(theta_deg):
    """A yaw about world z, mirrored across the y = 0 plane, is the same object turned by -theta,
    with the quaternion robosuite's sampler writes for -theta: (cos(-t/2), 0, 0, sin(-t/2))."""
    t = np.radians(theta_deg)
    q = np.array([np.cos(t / 2), 0.0, 0.0, np.sin(t / 2)])
    np.testing.assert_allclose(mirror_quat_conjugate_wxyz(q, [0.0, 1.0, 0.0]),
                               [np.cos(-t / 2), 0.0, 0.0, np.sin(-t / 2)], atol=1e-15)


@SETTINGS
@given(seeds)
def test_signs_like_takes_every_known_sign_and_continues_unknown_ones(seed):
    rng = np.random.default_rng(seed)
    q = Rotation.random(12, random_state=seed).as_quat()
    signs = rng.choice([-1.0, 1.0], size=(12, 1))
    ref = signs * q + rng.normal(scale=1e-3, size=q.shape)   # near, same hemisphere
    out = quat_xyzw_signs_like(q, ref)
    np.testing.assert_array_equal(out, signs * q)
    ref[5] = np.nan
    smooth = np.cumsum(rng.normal(scale=0.01, size=(12, 4)), axis=0) + [0, 0, 0, 1]
    smooth /= np.linalg.norm(smooth, axis=1, keepdims=True)
    ref_s = smooth.copy()
    ref_s[5] = np.nan
    got = quat_xyzw_signs_like(-smooth, ref_s)
    np.testing.assert_array_equal(got, smooth)                  # row 5 follows row 4


def test_signs_like_refuses_mismatched_shapes():
    with pytest.raises(MirrorgenError, match="must both be"):
        quat_xyzw_signs_like(np.zeros((3, 4)), np.zeros((2, 4)))


@SETTINGS
@given(seeds)
def test_w_nonnegative_is_robosuites_mat2quat_sign(seed):
    q = Rotation.random(20, random_state=seed).as_quat()
    out = quat_xyzw_w_nonnegative(q)
    assert np.all(out[:, 3] >= 0)
    np.testing.assert_array_equal(np.abs(out), np.abs(q))
    np.testing.assert_array_equal(quat_xyzw_w_nonnegative(out), out)
