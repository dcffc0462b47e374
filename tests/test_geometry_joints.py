"""Joint-space mirror map: signs from hinge axes, positions, velocities, cos/sin, gripper."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.joints import (
    joint_mirror_signs,
    mirror_joint_cos_sin,
    mirror_joint_positions,
    mirror_joint_velocities,
    mirror_parallel_gripper,
    mirror_parallel_gripper_velocities,
)
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import rotvec_to_matrix

SETTINGS = settings(max_examples=100, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_unit(rng, n=None):
    v = rng.normal(size=(3,) if n is None else (n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def in_plane_axis(rng, n):
    u = np.cross(n, random_unit(rng))
    return u / np.linalg.norm(u)


def random_signs(rng, j):
    return rng.choice([-1, 1], size=j)


@SETTINGS
@given(seeds, st.integers(min_value=1, max_value=9))
def test_signs_from_axes_in_and_along_plane(seed, j):
    rng = np.random.default_rng(seed)
    n = random_unit(rng)
    expect = random_signs(rng, j)
    axes = np.array([in_plane_axis(rng, n) if s < 0 else n * rng.choice([-1, 1]) for s in expect])
    axes *= rng.uniform(0.5, 2.0, (j, 1))  # length does not matter
    s = joint_mirror_signs(axes, n * 3.0)
    np.testing.assert_array_equal(s, expect)
    assert s.dtype.kind == "i"
    # The derivation, checked numerically: mirroring a hinge rotation by theta about u gives
    # a rotation by s * theta about u.
    plane_s = Plane.from_normal_point(n, np.zeros(3)).linear
    theta = rng.uniform(-np.pi, np.pi, j)
    u = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    r = rotvec_to_matrix(u * theta[:, None])
    np.testing.assert_allclose(plane_s @ r @ plane_s, rotvec_to_matrix(u * (s * theta)[:, None]), atol=1e-12)


@SETTINGS
@given(seeds, st.floats(5.0, 85.0))
def test_oblique_axis_raises_naming_joint(seed, tilt_deg):
    rng = np.random.default_rng(seed)
    n = random_unit(rng)
    u = in_plane_axis(rng, n)
    t = np.radians(tilt_deg)
    oblique = np.cos(t) * u + np.sin(t) * n
    axes = np.stack([n, u, oblique, u])
    with pytest.raises(MirrorgenError, match=r"joint 2 .*not symmetric about this plane"):
        joint_mirror_signs(axes, n)


def test_signs_tolerance_and_panda_like_axes():
    n = np.array([0.0, 1.0, 0.0])
    # Panda at home (y = 0 plane): z, y, z, -y, z, -y, -z in the world frame.
    axes = np.array([[0, 0, 1], [0, 1, 0], [0, 0, 1], [0, -1, 0], [0, 0, 1], [0, -1, 0], [0, 0, -1.0]])
    np.testing.assert_array_equal(joint_mirror_signs(axes, n), [-1, 1, -1, 1, -1, 1, -1])
    slightly_off = np.array([[0.0, 0.03, 1.0], [0.03, 1.0, 0.0]])
    np.testing.assert_array_equal(joint_mirror_signs(slightly_off, n), [-1, 1])
    with pytest.raises(MirrorgenError, match="joint 0"):
        joint_mirror_signs(slightly_off, n, atol=0.01)
    with pytest.raises(MirrorgenError, match="zero axis"):
        joint_mirror_signs(np.array([[0, 0, 1.0], [0, 0, 0]]), n)
    with pytest.raises(MirrorgenError, match="shape"):
        joint_mirror_signs(np.zeros(3), n)


@SETTINGS
@given(seeds, st.integers(min_value=1, max_value=20), st.integers(min_value=1, max_value=9))
def test_joint_maps_are_involutions(seed, t, j):
    rng = np.random.default_rng(seed)
    s = random_signs(rng, j)
    q_ref = rng.uniform(-np.pi, np.pi, j)
    q = rng.uniform(-np.pi, np.pi, (t, j))
    qs = mirror_joint_positions(q, q_ref, s)
    np.testing.assert_allclose(mirror_joint_positions(qs, q_ref, s), q, atol=1e-12)
    np.testing.assert_allclose(mirror_joint_positions(q_ref, q_ref, s), q_ref, atol=0)  # reference fixed
    np.testing.assert_array_equal(qs[:, s > 0], q[:, s > 0])
    np.testing.assert_allclose(qs[:, s < 0], (2 * q_ref - q)[:, s < 0], atol=1e-12)
    qd = rng.normal(size=(t, j))
    np.testing.assert_array_equal(mirror_joint_velocities(qd, s), s * qd)
    np.testing.assert_array_equal(mirror_joint_velocities(mirror_joint_velocities(qd, s), s), qd)
    assert mirror_joint_positions(q[0], q_ref, s).shape == (j,)


@SETTINGS
@given(seeds, st.integers(min_value=1, max_value=20), st.integers(min_value=1, max_value=9))
def test_cos_sin_form_matches_mirrored_angle(seed, t, j):
    rng = np.random.default_rng(seed)
    s = random_signs(rng, j)
    q_ref = rng.uniform(-np.pi, np.pi, j)
    q = rng.uniform(-3 * np.pi, 3 * np.pi, (t, j))
    cs, sn = mirror_joint_cos_sin(np.cos(q), np.sin(q), q_ref, s)
    qs = mirror_joint_positions(q, q_ref, s)
    np.testing.assert_allclose(cs, np.cos(qs), atol=1e-12)
    np.testing.assert_allclose(sn, np.sin(qs), atol=1e-12)
    np.testing.assert_allclose(cs**2 + sn**2, 1.0, atol=1e-12)
    c2, s2 = mirror_joint_cos_sin(cs, sn, q_ref, s)
    np.testing.assert_allclose(c2, np.cos(q), atol=1e-12)
    np.testing.assert_allclose(s2, np.sin(q), atol=1e-12)


@SETTINGS
@given(seeds, st.integers(min_value=1, max_value=20))
def test_parallel_gripper_swap(seed, t):
    rng = np.random.default_rng(seed)
    g = rng.uniform(-0.04, 0.04, (t, 2))
    m = mirror_parallel_gripper(g)
    np.testing.assert_array_equal(m, np.stack([-g[:, 1], -g[:, 0]], axis=1))
    np.testing.assert_array_equal(mirror_parallel_gripper(m), g)
    np.testing.assert_array_equal(mirror_parallel_gripper_velocities(g), m)
    # A symmetric Panda grip (q2 = -q1) maps to itself.
    sym = np.stack([g[:, 0], -g[:, 0]], axis=1)
    np.testing.assert_array_equal(mirror_parallel_gripper(sym), sym)
    assert mirror_parallel_gripper(g[0]).shape == (2,)


def test_joint_errors():
    with pytest.raises(MirrorgenError, match="signs"):
        mirror_joint_positions(np.zeros((3, 2)), np.zeros(2), [1, 0])
    with pytest.raises(MirrorgenError, match="2 joint signs for 3"):
        mirror_joint_velocities(np.zeros((3, 3)), [1, -1])
    with pytest.raises(MirrorgenError, match="q_ref"):
        mirror_joint_positions(np.zeros((3, 2)), np.zeros(3), [1, -1])
    with pytest.raises(MirrorgenError, match="shapes differ"):
        mirror_joint_cos_sin(np.ones((3, 2)), np.zeros((2, 2)), np.zeros(2), [1, -1])
    with pytest.raises(MirrorgenError, match="shape"):
        mirror_parallel_gripper(np.zeros((3, 3)))


def test_gripper_partner_map_is_an_involution_and_generalises_the_panda_rule():
    from mirrorgen.geometry.joints import mirror_gripper_joints

    rng = np.random.default_rng(0)
    g = rng.normal(size=(5, 2))
    np.testing.assert_array_equal(mirror_gripper_joints(g, [1, 0], [-1, -1]), mirror_parallel_gripper(g))
    six = rng.normal(size=(4, 6))   # a Robotiq: the three joints of each side swap, signs per pair
    partner, signs = [3, 4, 5, 0, 1, 2], [-1, 1, 1, -1, 1, 1]
    once = mirror_gripper_joints(six, partner, signs)
    np.testing.assert_array_equal(mirror_gripper_joints(once, partner, signs), six)
    np.testing.assert_array_equal(once[:, 3], -six[:, 0])
    with pytest.raises(MirrorgenError, match="not an involution"):
        mirror_gripper_joints(six, [1, 2, 0, 3, 4, 5], [1] * 6)
    with pytest.raises(MirrorgenError, match="shape"):
        mirror_gripper_joints(six, [1, 0], [-1, -1])
