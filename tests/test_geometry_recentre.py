"""Alignment Q / flip C, the reference frame, and the RHO sign flip of re-centred poses."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mirrorgen.geometry.alignment import E, canonical_axis_rotation, compute_alignment, tool_flip_from_axis
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import invert_pose_matrices, mirror_pose_matrices, pose_matrices
from mirrorgen.geometry.recentre import (
    E_H,
    RHO,
    delta_poses,
    mirror_vec9,
    pose_to_vec9,
    reference_frame,
    relative_poses,
    vec9_to_pose,
)
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import is_rotation, quat_xyzw_to_matrix, rotation_angle_deg, rotvec_to_matrix

SETTINGS = settings(max_examples=100, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)
counts = st.integers(min_value=1, max_value=10)
axes = st.tuples(st.integers(0, 2), st.sampled_from([-1, 1]))


def random_unit(rng, n=None):
    v = rng.normal(size=(3,) if n is None else (n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_rotations(rng, n=None):
    return quat_xyzw_to_matrix(rng.normal(size=(4,) if n is None else (n, 4)))


def random_plane(rng):
    return Plane.from_normal_point(random_unit(rng), rng.uniform(-1, 1, 3))


def cluster(rng, n, spread=0.3):
    """N initial rotations around a random centre, as in a demo set's start states."""
    centre = random_rotations(rng)
    return centre @ rotvec_to_matrix(random_unit(rng, n) * rng.uniform(0, spread, (n, 1)))


def homogeneous(r):
    h = np.eye(4)
    h[:3, :3] = r
    return h


# ---------------------------------------------------------------------------- alignment

@SETTINGS
@given(seeds, counts)
def test_alignment_invariants(seed, n):
    rng = np.random.default_rng(seed)
    rots = cluster(rng, n)
    normal = random_unit(rng)
    al = compute_alignment(rots, normal)
    r_ref = al.reference_rotation
    s = np.eye(3) - 2 * np.outer(normal, normal)
    assert is_rotation(al.Q, atol=1e-12)
    np.testing.assert_allclose(al.Q[:, 0], r_ref.T @ normal, atol=1e-12)
    np.testing.assert_allclose(al.tool_normal, r_ref.T @ normal, atol=1e-12)
    np.testing.assert_allclose(al.C, al.Q @ E @ al.Q.T, atol=1e-12)
    np.testing.assert_allclose(al.C, tool_flip_from_axis(al.tool_normal), atol=0)
    np.testing.assert_allclose(al.C @ al.C, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(al.C, al.C.T, atol=0)
    assert np.isclose(np.linalg.det(al.C), -1.0, atol=1e-12)
    # R_ref is a fixed point of R -> S R C, and F = R_ref Q has its x axis along n.
    np.testing.assert_allclose(s @ r_ref @ al.C, r_ref, atol=1e-12)
    np.testing.assert_allclose((r_ref @ al.Q)[:, 0], normal, atol=1e-12)
    # Q = G Pi with G the smallest rotation a -> m: at most the 54.7 deg of a cube diagonal.
    pi = canonical_axis_rotation(al.axis_index, al.axis_sign)
    np.testing.assert_array_equal(pi[:, 0], al.axis)
    assert rotation_angle_deg(al.Q, pi) <= np.degrees(np.arccos(1 / np.sqrt(3))) + 1e-6
    # The chosen axis is the one whose mean world direction is closest to n.
    dirs = rots.mean(axis=0)
    cos = (normal @ dirs) / np.linalg.norm(dirs, axis=0)
    assert al.axis_sign * cos[al.axis_index] >= np.max(np.abs(cos)) - 1e-12


@SETTINGS
@given(seeds, counts, st.floats(0.0, 0.5))
def test_q_is_identity_when_tool_x_along_normal(seed, n, spread):
    rng = np.random.default_rng(seed)
    normal = random_unit(rng)
    # Base rotation with x axis = normal, then spins about the tool x axis.
    y = np.cross(normal, random_unit(rng))
    y /= np.linalg.norm(y)
    base = np.stack([normal, y, np.cross(normal, y)], axis=1)
    spins = rotvec_to_matrix(np.outer(rng.uniform(-spread, spread, n), [1.0, 0, 0]))
    al = compute_alignment(base @ spins, normal)
    assert (al.axis_index, al.axis_sign) == (0, 1)
    np.testing.assert_allclose(al.Q, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(al.C, E, atol=1e-12)


@SETTINGS
@given(seeds, counts, axes)
def test_axis_choice_when_another_tool_axis_is_closest(seed, n, axis):
    rng = np.random.default_rng(seed)
    normal = random_unit(rng)
    index, sign = axis
    # Rotations whose tool axis `sign * e_index` points (roughly) along the normal.
    target = np.zeros(3)
    target[index] = sign
    pi = canonical_axis_rotation(index, sign)
    y = np.cross(normal, random_unit(rng))
    y /= np.linalg.norm(y)
    frame_n = np.stack([normal, y, np.cross(normal, y)], axis=1)  # frame_n e1 = normal
    base = frame_n @ pi.T  # base @ target = frame_n @ e1 = normal
    np.testing.assert_allclose(base @ target, normal, atol=1e-12)
    rots = base @ rotvec_to_matrix(random_unit(rng, n) * rng.uniform(0, 0.3, (n, 1)))
    al = compute_alignment(rots, normal)
    assert (al.axis_index, al.axis_sign) == (index, sign)
    np.testing.assert_allclose(al.Q[:, 0], al.reference_rotation.T @ normal, atol=1e-12)
    assert rotation_angle_deg(al.Q, pi) < 20.0


def test_panda_frames_at_home():
    normal = np.array([0.0, 1.0, 0.0])
    # Grip site: x along world y, z down -> Q = I, C = diag(-1, 1, 1).
    grip = np.stack([[0, 1.0, 0], [1.0, 0, 0], [0, 0, -1.0]], axis=1)
    al = compute_alignment(grip, normal)
    np.testing.assert_allclose(al.Q, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(al.C, np.diag([-1.0, 1, 1]), atol=1e-12)
    # Hand body (robot0_eef_quat ~ xyzw (1, 0, 0, 0)): y along -world y -> C = diag(1, -1, 1).
    hand = quat_xyzw_to_matrix([1.0, 0, 0, 0])
    al = compute_alignment(hand, normal)
    assert (al.axis_index, al.axis_sign) == (1, -1)
    np.testing.assert_allclose(al.C, np.diag([1.0, -1, 1]), atol=1e-12)
    np.testing.assert_allclose(al.Q, canonical_axis_rotation(1, -1), atol=1e-12)


def test_alignment_errors():
    with pytest.raises(MirrorgenError, match="nonzero"):
        compute_alignment(np.eye(3), [0, 0, 0])
    with pytest.raises(MirrorgenError, match="proper rotations"):
        compute_alignment(np.diag([1.0, -1, 1]), [0, 1, 0])
    with pytest.raises(MirrorgenError, match="shape"):
        compute_alignment(np.zeros((2, 3)), [0, 1, 0])
    with pytest.raises(MirrorgenError, match="nonzero"):
        tool_flip_from_axis([0, 0, 0])
    with pytest.raises(MirrorgenError):
        canonical_axis_rotation(3, 1)


# ---------------------------------------------------------------------------- vec9

@SETTINGS
@given(seeds, counts)
def test_vec9_round_trip_and_gram_schmidt(seed, t):
    rng = np.random.default_rng(seed)
    x = pose_matrices(rng.uniform(-1, 1, (t, 3)), random_rotations(rng, t))
    v = pose_to_vec9(x)
    np.testing.assert_allclose(vec9_to_pose(v), x, atol=1e-12)
    # Non-orthonormal network-style output still gives a proper rotation with r1's direction.
    noisy = v.copy()
    noisy[:, 3:] = noisy[:, 3:] * rng.uniform(0.5, 2.0, (t, 1)) + rng.normal(scale=0.1, size=(t, 6))
    y = vec9_to_pose(noisy)
    assert np.all(is_rotation(y[:, :3, :3], atol=1e-9))
    np.testing.assert_allclose(np.cross(y[:, :3, 0], noisy[:, 3:6]), 0.0, atol=1e-12)
    np.testing.assert_allclose(y[:, :3, 3], v[:, :3], atol=0)
    np.testing.assert_array_equal(mirror_vec9(mirror_vec9(v)), v)
    # RHO is conjugation by E_h, including after Gram-Schmidt.
    np.testing.assert_allclose(pose_to_vec9(E_H @ x @ E_H), RHO * v, atol=0)
    np.testing.assert_allclose(vec9_to_pose(mirror_vec9(noisy)), E_H @ y @ E_H, atol=1e-12)


def test_vec9_errors():
    with pytest.raises(MirrorgenError, match="zero"):
        vec9_to_pose(np.zeros(9))
    with pytest.raises(MirrorgenError, match="parallel"):
        vec9_to_pose(np.r_[0, 0, 0, 1.0, 0, 0, 2.0, 0, 0])
    with pytest.raises(MirrorgenError, match="shape"):
        mirror_vec9(np.zeros(6))


# ---------------------------------------------------------------------------- reference frame

@SETTINGS
@given(seeds, counts)
def test_reference_frame_is_fixed_point(seed, n):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    pos, rot = rng.uniform(-1, 1, (n, 3)), cluster(rng, n)
    ref = reference_frame(pos, rot, plane)
    f = ref.F
    assert is_rotation(f[:3, :3], atol=1e-12)
    np.testing.assert_allclose(f[:3, 0], plane.normal, atol=1e-12)
    np.testing.assert_allclose(f[:3, 3], plane.project_points(pos.mean(axis=0)), atol=1e-12)
    np.testing.assert_allclose(plane.signed_distance(f[:3, 3]), 0.0, atol=1e-12)
    # P F = F E_h, i.e. the reference tool pose F Q^-1 is a fixed point of X -> P X C.
    np.testing.assert_allclose(plane.matrix @ f, f @ E_H, atol=1e-12)
    x_ref = f @ homogeneous(ref.Q.T)
    np.testing.assert_allclose(mirror_pose_matrices(x_ref, plane, ref.C), x_ref, atol=1e-12)
    if n == 1:
        s = plane.linear
        np.testing.assert_allclose(s @ rot[0] @ ref.C, rot[0], atol=1e-12)
        x0 = pose_matrices(plane.project_points(pos[0]), rot[0])
        np.testing.assert_allclose(mirror_pose_matrices(x0, plane, ref.C), x0, atol=1e-12)
    # The mirrored start states share the reference pose (mean and projection are equivariant).
    pos_m, rot_m = plane.reflect_points(pos), plane.linear @ rot @ ref.C
    ref_m = reference_frame(pos_m, rot_m, plane)
    np.testing.assert_allclose(ref_m.alignment.reference_rotation, ref.alignment.reference_rotation,
                               atol=1e-9)
    np.testing.assert_allclose(ref_m.F[:3, 3], f[:3, 3], atol=1e-12)


@SETTINGS
@given(seeds, counts, st.integers(min_value=1, max_value=20))
def test_delta_poses_vector_form_equals_matrix_form(seed, n, t):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    ref = reference_frame(rng.uniform(-1, 1, (n, 3)), cluster(rng, n), plane)
    x = pose_matrices(rng.uniform(-1, 1, (t, 3)), random_rotations(rng, t))
    xm = mirror_pose_matrices(x, plane, ref.C)
    d, dm = delta_poses(x, ref), delta_poses(xm, ref)
    assert np.all(is_rotation(dm[:, :3, :3], atol=1e-9))
    np.testing.assert_allclose(dm, E_H @ d @ E_H, atol=1e-9)
    np.testing.assert_allclose(pose_to_vec9(dm), RHO * pose_to_vec9(d), atol=1e-9)
    np.testing.assert_allclose(pose_to_vec9(dm), mirror_vec9(pose_to_vec9(d)), atol=1e-9)
    # Reference frame itself: its delta pose is the identity.
    np.testing.assert_allclose(delta_poses(ref.F @ homogeneous(ref.Q.T), ref), np.eye(4), atol=1e-12)


@SETTINGS
@given(seeds, counts, st.integers(min_value=1, max_value=20))
def test_relative_poses_vector_form_equals_matrix_form(seed, n, t):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    ref = reference_frame(rng.uniform(-1, 1, (n, 3)), cluster(rng, n), plane)
    xa = pose_matrices(rng.uniform(-1, 1, (t, 3)), random_rotations(rng, t))
    xb = pose_matrices(rng.uniform(-1, 1, (t, 3)), random_rotations(rng, t))
    rel = relative_poses(xa, xb, ref.Q)
    np.testing.assert_allclose(rel, homogeneous(ref.Q.T) @ invert_pose_matrices(xa) @ xb @ homogeneous(ref.Q),
                               atol=1e-12)
    xa_m, xb_m = mirror_pose_matrices(xa, plane, ref.C), mirror_pose_matrices(xb, plane, ref.C)
    rel_m = relative_poses(xa_m, xb_m, ref.Q)
    assert np.all(is_rotation(rel_m[:, :3, :3], atol=1e-9))
    np.testing.assert_allclose(pose_to_vec9(rel_m), RHO * pose_to_vec9(rel), atol=1e-9)
    # Broadcasting one X_from against a trajectory (e.g. relative to the first step).
    rel0 = relative_poses(xa[0], xb, ref.Q)
    assert rel0.shape == (t, 4, 4)
    np.testing.assert_allclose(rel0[0], rel[0], atol=1e-12)


def test_reference_frame_errors():
    plane = Plane.world_y()
    with pytest.raises(MirrorgenError, match="same nonzero number"):
        reference_frame(np.zeros((2, 3)), np.broadcast_to(np.eye(3), (3, 3, 3)), plane)
    with pytest.raises(MirrorgenError, match="Plane"):
        reference_frame(np.zeros(3), np.eye(3), "y")
    with pytest.raises(MirrorgenError, match="ReferenceFrame"):
        delta_poses(np.eye(4), np.eye(4))
