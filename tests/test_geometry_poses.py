"""Rotation conventions and pose mirroring X* = P X C (matrices and xyzw quaternions)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mirrorgen.geometry.alignment import tool_flip_from_axis
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import (
    invert_pose_matrices,
    mirror_pos_quat_xyzw,
    mirror_pose_matrices,
    mirror_positions_rotations,
    pose_matrices,
    split_pose_matrices,
)
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import (
    is_rotation,
    matrix_to_quat_xyzw,
    matrix_to_rotvec,
    mean_rotation,
    project_to_so3,
    quat_xyzw_multiply,
    quat_xyzw_to_matrix,
    rotation_angle_deg,
    rotvec_to_matrix,
)

SETTINGS = settings(max_examples=100, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)
lengths = st.integers(min_value=1, max_value=12)
# Quaternions straight from hypothesis (not normalised, any sign).
quats_xyzw = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).map(np.array).filter(
    lambda q: np.linalg.norm(q) > 0.1)


def random_unit(rng, n=None):
    v = rng.normal(size=(3,) if n is None else (n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_rotations(rng, n=None):
    q = rng.normal(size=(4,) if n is None else (n, 4))
    return quat_xyzw_to_matrix(q)


def random_plane(rng):
    return Plane.from_normal_point(random_unit(rng), rng.uniform(-1, 1, 3))


def random_setup(rng, t):
    plane = random_plane(rng)
    m = random_unit(rng)
    pos = rng.uniform(-1, 1, (t, 3))
    rot = random_rotations(rng, t)
    return plane, m, tool_flip_from_axis(m), pos, rot


# ---------------------------------------------------------------------------- rotations

@SETTINGS
@given(seeds, lengths)
def test_conversions_round_trip(seed, n):
    rng = np.random.default_rng(seed)
    r = random_rotations(rng, n)
    assert np.all(is_rotation(r))
    np.testing.assert_allclose(quat_xyzw_to_matrix(matrix_to_quat_xyzw(r)), r, atol=1e-12)
    np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(r)), r, atol=1e-12)
    q = matrix_to_quat_xyzw(r, canonical=True)
    assert np.all(q[:, 3] >= 0)
    # xyzw really is scalar-last: identity is (0, 0, 0, 1).
    np.testing.assert_allclose(matrix_to_quat_xyzw(np.eye(3)), [0, 0, 0, 1], atol=1e-15)


@SETTINGS
@given(quats_xyzw, quats_xyzw)
def test_quat_multiply_is_matrix_product(a, b):
    ab = quat_xyzw_multiply(a, b)
    np.testing.assert_allclose(np.linalg.norm(ab), np.linalg.norm(a) * np.linalg.norm(b), rtol=1e-12)
    np.testing.assert_allclose(quat_xyzw_to_matrix(ab), quat_xyzw_to_matrix(a) @ quat_xyzw_to_matrix(b),
                               atol=1e-12)
    ref = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_matrix()
    np.testing.assert_allclose(quat_xyzw_to_matrix(ab), ref, atol=1e-12)


@SETTINGS
@given(seeds, st.floats(np.pi - 1e-6, np.pi))
def test_rotvec_near_pi_and_zero(seed, angle):
    rng = np.random.default_rng(seed)
    w = random_unit(rng) * angle
    r = rotvec_to_matrix(w)
    back = matrix_to_rotvec(r)
    assert np.isclose(np.linalg.norm(back), angle, atol=1e-9)
    np.testing.assert_allclose(rotvec_to_matrix(back), r, atol=1e-12)
    np.testing.assert_allclose(matrix_to_rotvec(np.eye(3)), 0.0, atol=0)
    np.testing.assert_allclose(rotvec_to_matrix(np.zeros((2, 3))), np.broadcast_to(np.eye(3), (2, 3, 3)))
    assert np.isclose(rotation_angle_deg(np.eye(3), r), np.degrees(angle), atol=1e-6)


@SETTINGS
@given(seeds, st.floats(0.0, 180.0))
def test_rotation_angle_deg(seed, deg):
    rng = np.random.default_rng(seed)
    ra = random_rotations(rng, 3)
    rel = rotvec_to_matrix(random_unit(rng, 3) * np.radians(deg))
    np.testing.assert_allclose(rotation_angle_deg(ra, ra @ rel), deg, atol=1e-6)
    assert np.shape(rotation_angle_deg(ra[0], ra[0])) == ()


@SETTINGS
@given(seeds, st.integers(min_value=1, max_value=8))
def test_mean_rotation_is_proper_and_equivariant(seed, n):
    rng = np.random.default_rng(seed)
    base = random_rotations(rng)
    rots = base @ rotvec_to_matrix(random_unit(rng, n) * rng.uniform(0, 0.5, (n, 1)))
    mean = mean_rotation(rots)
    assert is_rotation(mean)
    a, b = random_rotations(rng), random_rotations(rng)
    np.testing.assert_allclose(mean_rotation(a @ rots @ b), a @ mean @ b, atol=1e-9)
    np.testing.assert_allclose(mean_rotation(np.broadcast_to(base, (n, 3, 3))), base, atol=1e-12)


@SETTINGS
@given(seeds)
def test_project_to_so3(seed):
    rng = np.random.default_rng(seed)
    r = random_rotations(rng, 4)
    noisy = r + rng.normal(scale=1e-4, size=r.shape)
    p = project_to_so3(noisy)
    assert np.all(is_rotation(p, atol=1e-12))
    np.testing.assert_allclose(p, r, atol=1e-3)
    np.testing.assert_allclose(project_to_so3(r), r, atol=1e-12)
    # A reflection is pushed to a proper rotation, not kept improper.
    assert np.linalg.det(project_to_so3(np.diag([1.0, 1.0, -1.0]))) > 0


def test_is_rotation_rejects_reflections_and_scaling():
    assert not is_rotation(np.diag([1.0, -1.0, 1.0]))
    assert not is_rotation(2.0 * np.eye(3))
    assert is_rotation(np.eye(3))
    assert is_rotation(np.stack([np.eye(3), np.diag([1.0, -1.0, 1.0])])).tolist() == [True, False]


def test_conversion_errors():
    with pytest.raises(MirrorgenError, match="zero quaternion"):
        quat_xyzw_to_matrix(np.zeros(4))
    with pytest.raises(MirrorgenError, match="shape"):
        quat_xyzw_to_matrix(np.zeros(3))
    with pytest.raises(MirrorgenError, match="non-finite"):
        rotvec_to_matrix([np.nan, 0, 0])
    with pytest.raises(MirrorgenError):
        mean_rotation(np.zeros((0, 3, 3)))


# ---------------------------------------------------------------------------- poses

@SETTINGS
@given(seeds, lengths)
def test_pose_helpers(seed, t):
    rng = np.random.default_rng(seed)
    pos, rot = rng.uniform(-1, 1, (t, 3)), random_rotations(rng, t)
    x = pose_matrices(pos, rot)
    p2, r2 = split_pose_matrices(x)
    np.testing.assert_array_equal(p2, pos)
    np.testing.assert_array_equal(r2, rot)
    np.testing.assert_allclose(invert_pose_matrices(x) @ x, np.broadcast_to(np.eye(4), x.shape), atol=1e-12)
    np.testing.assert_allclose(invert_pose_matrices(x), np.linalg.inv(x), atol=1e-12)
    assert pose_matrices(pos[0], rot[0]).shape == (4, 4)


@SETTINGS
@given(seeds, lengths)
def test_mirror_pose_matrices_involution_proper(seed, t):
    rng = np.random.default_rng(seed)
    plane, m, c, pos, rot = random_setup(rng, t)
    x = pose_matrices(pos, rot)
    xs = mirror_pose_matrices(x, plane, c)
    assert np.all(is_rotation(xs[:, :3, :3], atol=1e-9))
    np.testing.assert_allclose(xs[:, 3], np.broadcast_to([0, 0, 0, 1.0], (t, 4)), atol=0)
    np.testing.assert_allclose(mirror_pose_matrices(xs, plane, c), x, atol=1e-12)
    # Literally P X C with homogeneous matrices.
    ch = np.eye(4)
    ch[:3, :3] = c
    np.testing.assert_allclose(xs, plane.matrix @ x @ ch, atol=1e-12)
    # Split form agrees.
    ps, rs = mirror_positions_rotations(pos, rot, plane, c)
    np.testing.assert_allclose(ps, xs[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(rs, xs[:, :3, :3], atol=1e-12)
    assert mirror_pose_matrices(x[0], plane, c).shape == (4, 4)


@SETTINGS
@given(seeds, lengths)
def test_mirror_pos_quat_is_exact_involution_and_matches_matrix_form(seed, t):
    rng = np.random.default_rng(seed)
    plane, m, c, pos, rot = random_setup(rng, t)
    q = rng.normal(size=(t, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    ps, qs = mirror_pos_quat_xyzw(pos, q, plane, m)
    # Exactly q back, not -q.
    pb, qb = mirror_pos_quat_xyzw(ps, qs, plane, m)
    np.testing.assert_allclose(qb, q, atol=1e-12)
    np.testing.assert_allclose(pb, pos, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(qs, axis=-1), 1.0, atol=1e-12)
    # Same rotation as S R C, and the matrix form's positions.
    r = quat_xyzw_to_matrix(q)
    pm, rm = mirror_positions_rotations(pos, r, plane, c)
    np.testing.assert_allclose(quat_xyzw_to_matrix(qs), rm, atol=1e-12)
    np.testing.assert_allclose(ps, pm, atol=1e-12)
    # -q maps to exactly -q*: both signs handled, same rotation.
    _, qneg = mirror_pos_quat_xyzw(pos, -q, plane, m)
    np.testing.assert_allclose(qneg, -qs, atol=1e-12)
    np.testing.assert_allclose(quat_xyzw_to_matrix(qneg), rm, atol=1e-12)


@SETTINGS
@given(quats_xyzw, seeds)
def test_mirror_quat_from_hypothesis_quaternions(q, seed):
    rng = np.random.default_rng(seed)
    plane, m, c, _, _ = random_setup(rng, 1)
    p0 = rng.uniform(-1, 1, 3)
    ps, qs = mirror_pos_quat_xyzw(p0, q, plane, m)
    assert ps.shape == (3,) and qs.shape == (4,)
    np.testing.assert_allclose(mirror_pos_quat_xyzw(ps, qs, plane, m)[1], q, atol=1e-12)
    expect = plane.linear @ quat_xyzw_to_matrix(q) @ c
    np.testing.assert_allclose(quat_xyzw_to_matrix(qs), expect, atol=1e-12)


@SETTINGS
@given(seeds)
def test_mirror_quat_keeps_sign_continuity(seed):
    rng = np.random.default_rng(seed)
    plane, m, _, _, _ = random_setup(rng, 1)
    # A smooth sign-continuous quaternion trajectory (small steps).
    r0 = Rotation.from_matrix(random_rotations(rng))
    steps = Rotation.from_rotvec(random_unit(rng, 50) * 0.05)
    qs = [r0.as_quat()]
    for k in range(50):
        nxt = (steps[k] * Rotation.from_quat(qs[-1])).as_quat()
        qs.append(nxt if nxt @ qs[-1] >= 0 else -nxt)
    q = np.array(qs)
    _, qm = mirror_pos_quat_xyzw(np.zeros((51, 3)), q, plane, m)
    dots = np.sum(qm[1:] * qm[:-1], axis=-1)
    assert np.all(dots > 0.9)


def test_pose_errors():
    plane = Plane.world_y()
    x = np.eye(4)
    with pytest.raises(MirrorgenError, match="tool-frame reflection"):
        mirror_pose_matrices(x, plane, np.eye(3))  # a rotation (e.g. Q) instead of C
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(MirrorgenError, match="homogeneous"):
        mirror_pose_matrices(bad, plane, np.diag([-1.0, 1, 1]))
    with pytest.raises(MirrorgenError, match="Plane"):
        mirror_pose_matrices(x, np.array([0, 1, 0]), np.diag([-1.0, 1, 1]))
    with pytest.raises(MirrorgenError, match="nonzero"):
        mirror_pos_quat_xyzw(np.zeros(3), [0, 0, 0, 1], plane, np.zeros(3))
    with pytest.raises(MirrorgenError, match="batch shapes"):
        pose_matrices(np.zeros((2, 3)), np.broadcast_to(np.eye(3), (3, 3, 3)))
