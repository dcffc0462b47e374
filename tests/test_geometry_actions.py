"""Mirroring OSC actions: involutions, near-pi robustness, and mirror-then-integrate."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mirrorgen.geometry.actions import (
    mirror_osc_pose_absolute,
    mirror_osc_pose_delta,
    mirror_osc_position,
    mirror_osc_position_absolute,
)
from mirrorgen.geometry.alignment import compute_alignment, tool_flip_from_axis
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import mirror_pose_matrices, pose_matrices
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import is_rotation, quat_xyzw_to_matrix, rotvec_to_matrix

SETTINGS = settings(max_examples=100, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)
lengths = st.integers(min_value=1, max_value=15)
grippers = st.integers(min_value=0, max_value=2)


def random_unit(rng, n=None):
    v = rng.normal(size=(3,) if n is None else (n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_plane(rng):
    return Plane.from_normal_point(random_unit(rng), rng.uniform(-1, 1, 3))


def random_delta_actions(rng, t, g, max_angle=np.pi):
    dpos = rng.uniform(-1, 1, (t, 3))
    drot = random_unit(rng, t) * rng.uniform(0, max_angle, (t, 1))
    return np.concatenate([dpos, drot, rng.uniform(-1, 1, (t, g))], axis=1)


@SETTINGS
@given(seeds, lengths, grippers)
def test_delta_pose_involution_and_gripper_unchanged(seed, t, g):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    a = random_delta_actions(rng, t, g)
    m = mirror_osc_pose_delta(a, plane.linear)
    np.testing.assert_allclose(mirror_osc_pose_delta(m, plane.linear), a, atol=1e-12)
    np.testing.assert_array_equal(m[:, 6:], a[:, 6:])
    np.testing.assert_allclose(m, mirror_osc_pose_delta(a, plane), atol=0)  # Plane accepted too
    # The mirrored delta rotation is the reflected rotation S exp(w) S.
    s = plane.linear
    np.testing.assert_allclose(rotvec_to_matrix(m[:, 3:6]), s @ rotvec_to_matrix(a[:, 3:6]) @ s, atol=1e-9)
    assert mirror_osc_pose_delta(a[0], s).shape == a[0].shape


def test_delta_pose_world_y_sign_pattern():
    a = np.array([[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, -1.0]])
    m = mirror_osc_pose_delta(a, Plane.world_y().linear)
    np.testing.assert_allclose(m, [[0.1, -0.2, 0.3, -0.4, 0.5, -0.6, -1.0]])


@SETTINGS
@given(seeds, lengths, grippers, st.sampled_from(["uniform", "near_pi", "zero"]))
def test_absolute_pose_involution_proper_near_pi(seed, t, g, kind):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    c = tool_flip_from_axis(random_unit(rng))
    pos = rng.uniform(-1, 1, (t, 3))
    if kind == "uniform":
        angle = rng.uniform(0, np.pi, (t, 1))
    elif kind == "near_pi":
        angle = rng.uniform(np.pi - 1e-6, np.pi, (t, 1))
        angle[0] = np.pi
    else:
        angle = np.zeros((t, 1))
    rv = random_unit(rng, t) * angle
    a = np.concatenate([pos, rv, rng.uniform(-1, 1, (t, g))], axis=1)
    m = mirror_osc_pose_absolute(a, plane, c)
    assert np.all(np.isfinite(m))
    assert np.all(np.linalg.norm(m[:, 3:6], axis=-1) <= np.pi + 1e-12)
    r_star = rotvec_to_matrix(m[:, 3:6])
    assert np.all(is_rotation(r_star, atol=1e-9))
    np.testing.assert_allclose(r_star, plane.linear @ rotvec_to_matrix(rv) @ c, atol=1e-9)
    np.testing.assert_allclose(m[:, 0:3], plane.reflect_points(pos), atol=1e-12)
    np.testing.assert_array_equal(m[:, 6:], a[:, 6:])
    back = mirror_osc_pose_absolute(m, plane, c)
    np.testing.assert_allclose(back[:, 0:3], pos, atol=1e-12)
    # Axis-angle is double-valued at pi, so compare the rotations.
    np.testing.assert_allclose(rotvec_to_matrix(back[:, 3:6]), rotvec_to_matrix(rv), atol=1e-9)
    if kind == "uniform":
        np.testing.assert_allclose(back[:, 3:6], rv, atol=1e-9)


@SETTINGS
@given(seeds, lengths, grippers)
def test_position_actions(seed, t, g):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    a = rng.uniform(-1, 1, (t, 3 + g))
    d = mirror_osc_position(a, plane.linear)
    np.testing.assert_allclose(d[:, :3], a[:, :3] @ plane.linear.T, atol=1e-12)
    np.testing.assert_allclose(mirror_osc_position(d, plane.linear), a, atol=1e-12)
    ab = mirror_osc_position_absolute(a, plane)
    np.testing.assert_allclose(ab[:, :3], plane.reflect_points(a[:, :3]), atol=1e-12)
    np.testing.assert_allclose(mirror_osc_position_absolute(ab, plane), a, atol=1e-12)
    np.testing.assert_array_equal(d[:, 3:], a[:, 3:])
    np.testing.assert_array_equal(ab[:, 3:], a[:, 3:])


@SETTINGS
@given(seeds, st.integers(min_value=1, max_value=30), st.floats(0.01, 1.0))
def test_mirror_then_integrate_equals_integrate_then_mirror(seed, t, step):
    rng = np.random.default_rng(seed)
    # Start pose: a plane through the start position and a start rotation that is a fixed
    # point of R -> S R C (C from the alignment of that rotation).
    r0 = quat_xyzw_to_matrix(rng.normal(size=4))
    p0 = rng.uniform(-1, 1, 3)
    plane = Plane.from_normal_point(random_unit(rng), p0)
    c = compute_alignment(r0, plane.normal).C
    x0 = pose_matrices(p0, r0)
    np.testing.assert_allclose(mirror_pose_matrices(x0, plane, c), x0, atol=1e-12)

    actions = random_delta_actions(rng, t, 1, max_angle=step)
    actions[:, :3] *= step
    mirrored = mirror_osc_pose_delta(actions, plane.linear)

    def integrate(acts):
        p, r = p0.copy(), r0.copy()
        out = [pose_matrices(p, r)]
        for a in acts:
            r = rotvec_to_matrix(a[3:6]) @ r  # world-frame delta: composed on the left
            p = p + a[0:3]
            out.append(pose_matrices(p, r))
        return np.array(out)

    x = integrate(actions)
    x_star = integrate(mirrored)
    np.testing.assert_allclose(x_star, mirror_pose_matrices(x, plane, c), atol=1e-9)


def test_action_errors():
    plane = Plane.world_y()
    with pytest.raises(MirrorgenError, match="shape"):
        mirror_osc_pose_delta(np.zeros((4, 5)), plane.linear)
    with pytest.raises(MirrorgenError, match="shape"):
        mirror_osc_pose_delta(np.zeros((2, 4, 7)), plane.linear)
    with pytest.raises(MirrorgenError, match="plane reflection"):
        mirror_osc_pose_delta(np.zeros((4, 7)), np.eye(3))
    with pytest.raises(MirrorgenError, match="non-finite"):
        mirror_osc_position(np.array([[np.nan, 0, 0, 1]]), plane.linear)
    with pytest.raises(MirrorgenError, match="tool-frame reflection"):
        mirror_osc_pose_absolute(np.zeros((1, 7)), plane, np.eye(3))


def test_absolute_half_turn_example():
    # A half turn about world y, mirrored in y = 0 with the grip-site flip diag(-1, 1, 1):
    # diag(1,-1,1) diag(-1,1,-1) diag(-1,1,1) = diag(1,-1,-1), the half turn about x.
    out = mirror_osc_pose_absolute(np.array([0.1, 0.2, 0.3, 0, np.pi, 0, 1.0]), Plane.world_y(),
                                   np.diag([-1.0, 1, 1]))
    np.testing.assert_allclose(out[:3], [0.1, -0.2, 0.3])
    np.testing.assert_allclose(np.abs(out[3:6]), [np.pi, 0, 0], atol=1e-12)
    np.testing.assert_allclose(rotvec_to_matrix(out[3:6]), np.diag([1.0, -1, -1]), atol=1e-12)
    assert out[6] == 1.0
