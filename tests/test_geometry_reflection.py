"""Plane reflection P(p) = S p + d and plane-agreement helpers."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.reflection import Plane, angle_between_planes_deg, plane_distance_at

SETTINGS = settings(max_examples=100, deadline=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


def random_unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def random_plane(rng):
    # Deliberately non-unit normals: the constructor must normalise.
    return Plane.from_normal_point(random_unit(rng) * rng.uniform(0.1, 10.0), rng.uniform(-2, 2, 3))


@SETTINGS
@given(seeds)
def test_householder_properties(seed):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    s = plane.linear
    assert np.isclose(np.linalg.norm(plane.normal), 1.0, atol=1e-15)
    np.testing.assert_allclose(s, s.T, atol=0)
    np.testing.assert_allclose(s @ s, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(s), -1.0, atol=1e-12)
    np.testing.assert_allclose(plane.matrix @ plane.matrix, np.eye(4), atol=1e-12)


@SETTINGS
@given(seeds, st.integers(min_value=1, max_value=20))
def test_reflect_points_matches_matrix_and_is_involution(seed, n):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    p = rng.uniform(-3, 3, (n, 3))
    q = plane.reflect_points(p)
    affine = p @ plane.linear.T + plane.offset
    np.testing.assert_allclose(q, affine, atol=1e-12)
    homog = (plane.matrix @ np.c_[p, np.ones(n)].T).T[:, :3]
    np.testing.assert_allclose(q, homog, atol=1e-12)
    np.testing.assert_allclose(plane.reflect_points(q), p, atol=1e-12)
    np.testing.assert_allclose(plane.signed_distance(q), -plane.signed_distance(p), atol=1e-12)
    # The midpoint lies on the plane, and the segment is along the normal.
    np.testing.assert_allclose(plane.signed_distance((p + q) / 2), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(q - p, plane.normal), 0.0, atol=1e-12)


@SETTINGS
@given(seeds)
def test_points_on_plane_fixed_and_vectors_linear(seed):
    rng = np.random.default_rng(seed)
    plane = random_plane(rng)
    on = plane.project_points(rng.uniform(-3, 3, (5, 3)))
    np.testing.assert_allclose(plane.signed_distance(on), 0.0, atol=1e-12)
    np.testing.assert_allclose(plane.reflect_points(on), on, atol=1e-12)
    v = rng.normal(size=(5, 3))
    np.testing.assert_allclose(plane.reflect_vectors(v), v @ plane.linear.T, atol=1e-12)
    np.testing.assert_allclose(plane.reflect_vectors(plane.normal), -plane.normal, atol=1e-15)


def test_single_point_keeps_rank_and_world_y():
    plane = Plane.world_y()
    np.testing.assert_array_equal(plane.normal, [0, 1, 0])
    out = plane.reflect_points([0.1, 0.2, 0.3])
    assert out.shape == (3,)
    np.testing.assert_allclose(out, [0.1, -0.2, 0.3])
    np.testing.assert_allclose(plane.linear, np.diag([1.0, -1.0, 1.0]))
    assert np.ndim(plane.signed_distance([0, 2, 0])) == 0


def test_plane_is_immutable():
    plane = Plane.world_y()
    with pytest.raises(ValueError):
        plane.normal[0] = 1.0
    with pytest.raises(AttributeError):
        plane.normal = np.array([1.0, 0, 0])


@pytest.mark.parametrize("normal, point", [
    ([0, 0, 0], [0, 0, 0]),
    ([np.nan, 1, 0], [0, 0, 0]),
    ([0, 1, 0], [np.inf, 0, 0]),
    ([0, 1], [0, 0, 0]),
    ([[0, 1, 0]], [0, 0, 0]),
    ([0, 1, 0], [0, 0]),
    ("abc", [0, 0, 0]),
])
def test_bad_plane_raises(normal, point):
    with pytest.raises(MirrorgenError):
        Plane.from_normal_point(normal, point)


def test_bad_points_raise():
    with pytest.raises(MirrorgenError, match="shape"):
        Plane.world_y().reflect_points(np.zeros((4, 2)))
    with pytest.raises(MirrorgenError, match="non-finite"):
        Plane.world_y().reflect_vectors([np.nan, 0, 0])


@SETTINGS
@given(seeds, st.floats(0.0, 30.0), st.floats(-0.1, 0.1), st.booleans())
def test_plane_agreement_helpers(seed, tilt_deg, shift, flip):
    rng = np.random.default_rng(seed)
    a = random_plane(rng)
    # Tilt a's normal by tilt_deg about an in-plane axis through a point in the workspace.
    u = np.cross(a.normal, random_unit(rng))
    u /= np.linalg.norm(u)
    t = np.radians(tilt_deg)
    nb = np.cos(t) * a.normal + np.sin(t) * np.cross(u, a.normal)
    centre = a.project_points(rng.uniform(-1, 1, 3))
    b = Plane.from_normal_point(-nb if flip else nb, centre + shift * nb)
    assert np.isclose(angle_between_planes_deg(a, b), tilt_deg, atol=1e-6)
    assert np.isclose(angle_between_planes_deg(b, a), tilt_deg, atol=1e-6)
    if tilt_deg == 0.0:
        assert np.isclose(plane_distance_at(a, b, rng.uniform(-5, 5, 3)), abs(shift), atol=1e-12)
    # At the pivot point the gap is the shift along b's normal (the other way round it is
    # |shift| cos(tilt), which is smaller).
    assert np.isclose(plane_distance_at(a, b, centre), abs(shift), atol=1e-12)
    assert plane_distance_at(a, a, rng.uniform(-5, 5, (4, 3))).shape == (4,)
    np.testing.assert_allclose(plane_distance_at(a, a, rng.uniform(-5, 5, (4, 3))), 0.0, atol=1e-12)
