"""Mirroring world-from-tool poses: ``X* = P X C``.

``P`` (the plane's 4x4 reflection) acts on the world side, the tool flip ``C`` (from
:mod:`mirrorgen.geometry.alignment`) on the tool side, so ``X*`` is again a proper rigid transform:
position ``P(t)``, rotation ``S R C`` (det (-1)(+1)(-1) = +1). Both factors are involutions,
so mirroring twice returns the input.

Quaternions are xyzw. ``-S`` is the half turn about ``n`` (quaternion ``(n, 0)``) and ``-C`` the
half turn about ``m`` (quaternion ``(m, 0)``), so ``S R C = (-S) R (-C)`` has the quaternion
``q* = (n, 0) ⊗ q ⊗ (m, 0)``. This map is linear in ``q``, so a sign-continuous quaternion
time series stays sign-continuous, and since ``(n, 0) ⊗ (n, 0) = -1`` it is an exact
involution on quaternions: mirroring twice gives ``q``, not ``-q``.
"""
from __future__ import annotations

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import as_array, as_unit_vector, quat_xyzw_multiply

__all__ = [
    "pose_matrices",
    "split_pose_matrices",
    "invert_pose_matrices",
    "mirror_pose_matrices",
    "mirror_positions_rotations",
    "mirror_pos_quat_xyzw",
]


def check_plane(plane) -> Plane:
    """``plane`` itself, refusing anything but a :class:`~mirrorgen.geometry.reflection.Plane`."""
    if not isinstance(plane, Plane):
        raise MirrorgenError(f"plane must be a mirrorgen.geometry.reflection.Plane, got {type(plane).__name__}",
                             key="plane")
    return plane


def check_tool_flip(c) -> np.ndarray:
    """A tool flip must be a reflection (orthogonal, det -1); catches passing Q for C."""
    c = as_array(c, (3, 3), "C")
    if c.ndim != 2:
        raise MirrorgenError(f"C must be a single (3, 3) matrix, got shape {c.shape}", key="C")
    if not np.allclose(c.T @ c, np.eye(3), atol=1e-6) or abs(np.linalg.det(c) + 1.0) > 1e-6:
        raise MirrorgenError("C must be a tool-frame reflection (orthogonal, det -1), "
                             "e.g. Alignment.C", key="C")
    return c


def pose_matrices(pos, rot) -> np.ndarray:
    """Homogeneous ``(..., 4, 4)`` poses from positions ``(..., 3)`` and rotations ``(..., 3, 3)``."""
    p = as_array(pos, (3,), "pos")
    r = as_array(rot, (3, 3), "rot")
    if p.shape[:-1] != r.shape[:-2]:
        raise MirrorgenError(f"pos {p.shape} and rot {r.shape} have different batch shapes", key="pos")
    x = np.zeros(p.shape[:-1] + (4, 4))
    x[..., :3, :3] = r
    x[..., :3, 3] = p
    x[..., 3, 3] = 1.0
    return x


def as_poses(x, name: str = "X") -> np.ndarray:
    """``(..., 4, 4)`` float64 homogeneous poses (last row ``[0, 0, 0, 1]``)."""
    x = as_array(x, (4, 4), name)
    bottom = x[..., 3, :]
    if not np.allclose(bottom, [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise MirrorgenError(f"{name} is not homogeneous: last row must be [0, 0, 0, 1]", key=name)
    return x


def split_pose_matrices(x):
    """``(..., 4, 4)`` poses -> (positions ``(..., 3)``, rotations ``(..., 3, 3)``)."""
    x = as_poses(x)
    return x[..., :3, 3].copy(), x[..., :3, :3].copy()


def invert_pose_matrices(x) -> np.ndarray:
    """Inverse of rigid ``(..., 4, 4)`` poses via ``[R^T, -R^T t]`` (A-from-B -> B-from-A)."""
    x = as_poses(x)
    rt = np.swapaxes(x[..., :3, :3], -1, -2)
    out = np.zeros_like(x)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ x[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def mirror_pose_matrices(x, plane: Plane, C) -> np.ndarray:
    """``P X C`` for world-from-tool poses ``(..., 4, 4)``; ``C`` is the (3, 3) tool flip.

    >>> from mirrorgen.geometry.reflection import Plane
    >>> X = pose_matrices([[0.1, 0.2, 0.3]], np.eye(3)[None])
    >>> C = np.diag([1.0, -1.0, 1.0])  # the tool's own flip: its y axis is the mirror normal
    >>> mirror_pose_matrices(X, Plane.world_y(), C)[0].tolist()
    [[1.0, 0.0, 0.0, 0.1], [0.0, 1.0, 0.0, -0.2], [0.0, 0.0, 1.0, 0.3], [0.0, 0.0, 0.0, 1.0]]
    """
    x = as_poses(x)
    plane = check_plane(plane)
    c = check_tool_flip(C)
    out = x.copy()
    out[..., :3, :3] = plane.linear @ x[..., :3, :3] @ c
    out[..., :3, 3] = plane.reflect_points(x[..., :3, 3])
    return out


def mirror_positions_rotations(pos, rot, plane: Plane, C):
    """World positions ``(..., 3)`` and world-from-tool rotations ``(..., 3, 3)`` mirrored.

    Returns ``(P(pos), S rot C)``.
    """
    p = as_array(pos, (3,), "pos")
    r = as_array(rot, (3, 3), "rot")
    plane = check_plane(plane)
    c = check_tool_flip(C)
    return plane.reflect_points(p), plane.linear @ r @ c


def mirror_pos_quat_xyzw(pos, quat_xyzw, plane: Plane, tool_normal):
    """Mirror world positions ``(..., 3)`` and world-from-tool xyzw quaternions ``(..., 4)``.

    ``tool_normal`` is the tool-frame mirror normal ``m`` (``Alignment.tool_normal``, i.e. the
    flip ``C = I - 2 m m^T``). Returns ``(P(pos), (n, 0) ⊗ q ⊗ (m, 0))`` with xyzw output; the
    quaternion map is linear, sign-continuous over time and an exact involution (``q`` comes
    back as ``q``, not ``-q``). Quaternions are not renormalised.

    >>> from mirrorgen.geometry.reflection import Plane
    >>> pos, quat = mirror_pos_quat_xyzw([[0.1, 0.2, 0.3]], [[0.0, 0.0, 0.0, 1.0]], Plane.world_y(), [0, 1, 0])
    >>> pos.tolist(), quat.tolist()
    ([[0.1, -0.2, 0.3]], [[0.0, 0.0, 0.0, -1.0]])
    """
    p = as_array(pos, (3,), "pos")
    q = as_array(quat_xyzw, (4,), "quat_xyzw")
    plane = check_plane(plane)
    m = as_unit_vector(tool_normal, "tool_normal")
    qn = np.concatenate([plane.normal, [0.0]])
    qm = np.concatenate([m, [0.0]])
    q_star = quat_xyzw_multiply(quat_xyzw_multiply(qn, q), qm)
    return plane.reflect_points(p), q_star
