"""The mirror plane and the world-frame reflection ``P`` it defines.

A plane with unit normal ``n`` through point ``p0`` reflects world points affinely,
``P(p) = S p + d`` with the Householder matrix ``S = I - 2 n n^T`` (``det S = -1``,
``S = S^T = S^-1``) and ``d = 2 (n . p0) n``; free vectors (velocities, displacements)
only see ``S``. Everything here is expressed in the world frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import as_array, as_unit_vector

__all__ = ["Plane", "angle_between_planes_deg", "plane_distance_at", "reflection_normal"]


@dataclass(frozen=True, eq=False)
class Plane:
    """Mirror plane in the world frame: unit ``normal`` (3,) and a ``point`` (3,) on it.

    The normal is unit-normalised on construction; its sign does not change the reflection
    but it does orient :meth:`signed_distance`. Arrays are stored read-only.
    """

    normal: np.ndarray
    point: np.ndarray

    def __post_init__(self):
        n = as_unit_vector(self.normal, "normal")
        p = as_array(self.point, (3,), "point")
        if p.ndim != 1:
            raise MirrorgenError(f"point must be a single 3-vector, got shape {p.shape}", key="point")
        n.setflags(write=False)
        p.setflags(write=False)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "point", p)

    @classmethod
    def from_normal_point(cls, normal, point) -> "Plane":
        return cls(normal=normal, point=point)

    @classmethod
    def world_y(cls) -> "Plane":
        """The plane y = 0: robosuite tabletop scenes are left-right symmetric about it."""
        return cls(normal=np.array([0.0, 1.0, 0.0]), point=np.zeros(3))

    # -- the reflection ------------------------------------------------------------------
    @property
    def linear(self) -> np.ndarray:
        """``S = I - 2 n n^T`` (3, 3): the reflection of free vectors."""
        n = self.normal
        return np.eye(3) - 2.0 * np.outer(n, n)

    @property
    def offset(self) -> np.ndarray:
        """``d = 2 (n . p0) n`` (3,): the translation part of the point reflection."""
        return 2.0 * float(self.normal @ self.point) * self.normal

    @property
    def matrix(self) -> np.ndarray:
        """4x4 homogeneous reflection ``[[S, d], [0, 1]]`` acting on world points."""
        m = np.eye(4)
        m[:3, :3] = self.linear
        m[:3, 3] = self.offset
        return m

    def signed_distance(self, points) -> np.ndarray:
        """``n . (p - p0)`` for ``(..., 3)`` world points -> ``(...)``."""
        p = as_array(points, (3,), "points")
        return (p - self.point) @ self.normal

    def reflect_points(self, points) -> np.ndarray:
        """``S p + d`` for ``(..., 3)`` world points (computed as ``p - 2 dist n``).

        >>> Plane.world_y().reflect_points([[0.1, 0.2, 0.3]]).tolist()
        [[0.1, -0.2, 0.3]]
        >>> Plane.from_normal_point([0, 1, 0], [0, 0.5, 0]).reflect_points([[0.0, 0.0, 0.0]]).tolist()
        [[0.0, 1.0, 0.0]]
        """
        p = as_array(points, (3,), "points")
        dist = (p - self.point) @ self.normal
        return p - 2.0 * dist[..., None] * self.normal

    def reflect_vectors(self, vectors) -> np.ndarray:
        """``S v`` for ``(..., 3)`` free vectors (directions, displacements, velocities).

        >>> Plane.world_y().reflect_vectors([[0.0, 1.0, 0.0]]).tolist()
        [[0.0, -1.0, 0.0]]
        """
        v = as_array(vectors, (3,), "vectors")
        return v - 2.0 * (v @ self.normal)[..., None] * self.normal

    def project_points(self, points) -> np.ndarray:
        """Orthogonal projection of ``(..., 3)`` world points onto the plane (fixed by P)."""
        p = as_array(points, (3,), "points")
        dist = (p - self.point) @ self.normal
        return p - dist[..., None] * self.normal


def angle_between_planes_deg(a: Plane, b: Plane) -> float:
    """Angle between two planes in degrees, in [0, 90]; normal orientation is ignored.

    Used to check that planes estimated independently (e.g. from the camera and from the
    robot) agree.
    """
    cross = float(np.linalg.norm(np.cross(a.normal, b.normal)))
    dot = abs(float(a.normal @ b.normal))
    return float(np.degrees(np.arctan2(cross, dot)))


def plane_distance_at(a: Plane, b: Plane, point) -> np.ndarray:
    """How far apart planes ``a`` and ``b`` are near world ``point`` (..., 3), in metres.

    Tilted planes drift apart away from their intersection, so agreement is only
    meaningful where it matters (the workspace): the point is projected onto each plane
    and the larger distance of that projection to the other plane is returned. For
    parallel planes this is their separation everywhere.
    """
    p = as_array(point, (3,), "point")
    on_a = a.project_points(p)
    on_b = b.project_points(p)
    return np.maximum(np.abs(b.signed_distance(on_a)), np.abs(a.signed_distance(on_b)))


def reflection_normal(c, atol: float = 1e-9) -> np.ndarray | None:
    """The unit normal ``m`` of a (3, 3) reflection ``c = I - 2 m m^T`` (its eigenvector of
    eigenvalue -1; the sign is the eigen-solver's), or None when ``c`` is no such reflection within
    ``atol``: a frame's flip read between a frame and its mirror partner must be one.

    >>> reflection_normal(np.diag([1.0, -1.0, 1.0])).round(6).tolist()
    [0.0, 1.0, 0.0]
    """
    c = np.asarray(c, dtype=np.float64)
    w, v = np.linalg.eigh((c + c.T) / 2.0)
    m = v[:, 0]
    if w[0] > -1 + atol or np.max(np.abs(c - (np.eye(3) - 2 * np.outer(m, m)))) > atol:
        return None
    return m
