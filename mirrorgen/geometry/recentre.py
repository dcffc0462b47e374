"""Re-centred pose representations whose mirror image is a fixed sign flip (MirrorDuo).

Notation: ``P`` is the plane's 4x4 reflection, ``C = Q E Q^T`` the tool flip from
:mod:`mirrorgen.geometry.alignment` (``E = diag(-1, 1, 1)``), ``E_h = diag(E, 1)``, ``C_h = diag(C, 1)``,
``Q_h = diag(Q, 1)``; poses mirror as ``X* = P X C_h``.

The reference frame ``F`` (world-from-reference) has rotation ``R_ref Q`` and a translation
on the plane, and satisfies ``P F = F E_h``, i.e. ``P = F E_h F^-1``. With ``C_h Q_h = Q_h E_h``:

* reference-frame poses: ``F^-1 X* Q_h = F^-1 (F E_h F^-1) X C_h Q_h = E_h (F^-1 X Q_h) E_h``;
* relative poses: ``Q_h^-1 X*_a^-1 X*_b Q_h = Q_h^-1 C_h X_a^-1 X_b C_h Q_h
  = E_h (Q_h^-1 X_a^-1 X_b Q_h) E_h``.

Conjugating ``[[R, t], [0, 1]]`` by ``E_h`` gives ``[[E R E, E t], [0, 1]]``: ``E t`` negates
``t_x``; column 1 of ``E R E`` is ``-E r1`` (negates ``r1_y, r1_z``), column 2 is ``E r2``
(negates ``r2_x``). On the 9-vector ``[t, r1, r2]`` that is exactly the sign pattern
``RHO = [-1, 1, 1, 1, -1, -1, -1, 1, 1]``, independent of the plane and the robot.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirrorgen.geometry.alignment import Alignment, compute_alignment
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import as_poses, check_plane, invert_pose_matrices
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import as_array

__all__ = [
    "RHO",
    "E_H",
    "pose_to_vec9",
    "vec9_to_pose",
    "ReferenceFrame",
    "reference_frame",
    "delta_poses",
    "relative_poses",
    "mirror_vec9",
]

RHO = np.array([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 1.0, 1.0])
RHO.setflags(write=False)

E_H = np.diag([-1.0, 1.0, 1.0, 1.0])
E_H.setflags(write=False)
"""``diag(E, 1)``: the mirror of a re-centred pose ``D`` is ``E_H D E_H``."""


def _homogeneous_rotation(r: np.ndarray) -> np.ndarray:
    h = np.eye(4)
    h[:3, :3] = r
    return h


def pose_to_vec9(x) -> np.ndarray:
    """``(..., 4, 4)`` poses -> ``(..., 9)`` vectors ``[t, r1, r2]`` (first two rotation columns)."""
    x = as_poses(x)
    return np.concatenate([x[..., :3, 3], x[..., :3, 0], x[..., :3, 1]], axis=-1)


def vec9_to_pose(v) -> np.ndarray:
    """``(..., 9)`` vectors -> ``(..., 4, 4)`` poses, orthonormalising ``r1, r2`` by Gram-Schmidt.

    Network outputs are not orthonormal; Gram-Schmidt keeps ``r1``'s direction and the
    ``r1, r2`` plane, so ``vec9_to_pose(pose_to_vec9(X)) == X`` for rigid ``X``.
    """
    v = as_array(v, (9,), "v")
    t, a1, a2 = v[..., 0:3], v[..., 3:6], v[..., 6:9]
    n1 = np.linalg.norm(a1, axis=-1, keepdims=True)
    if np.any(n1 < 1e-12):
        raise MirrorgenError("vec9 has a zero first rotation column", key="v")
    b1 = a1 / n1
    u2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    n2 = np.linalg.norm(u2, axis=-1, keepdims=True)
    if np.any(n2 < 1e-12):
        raise MirrorgenError("vec9 rotation columns are parallel (or the second is zero)", key="v")
    b2 = u2 / n2
    b3 = np.cross(b1, b2)
    x = np.zeros(v.shape[:-1] + (4, 4))
    x[..., :3, 0], x[..., :3, 1], x[..., :3, 2] = b1, b2, b3
    x[..., :3, 3] = t
    x[..., 3, 3] = 1.0
    return x


def mirror_vec9(v) -> np.ndarray:
    """Mirror a ``(..., 9)`` re-centred or relative pose vector: ``RHO * v``.

    >>> mirror_vec9([[1, 2, 3, 1, 0, 0, 0, 1, 0]]).tolist()
    [[-1.0, 2.0, 3.0, 1.0, -0.0, -0.0, -0.0, 1.0, 0.0]]
    """
    return RHO * as_array(v, (9,), "v")


@dataclass(frozen=True, eq=False)
class ReferenceFrame:
    """The demonstrations' shared reference frame.

    ``F`` (4, 4) world-from-reference pose (reference = aligned tool frame at the mean
    initial pose, translation on the plane); ``Q``, ``C`` (3, 3) tool-frame alignment and flip;
    ``plane`` the mirror plane; ``alignment`` the full :class:`Alignment`.
    """

    F: np.ndarray
    Q: np.ndarray
    C: np.ndarray
    plane: Plane
    alignment: Alignment


def reference_frame(initial_pos, initial_rot, plane: Plane) -> ReferenceFrame:
    """Reference frame from initial tool positions ``(N, 3)`` and rotations ``(N, 3, 3)`` (world).

    Rotation: ``R_ref Q`` with ``R_ref`` the mean initial rotation (its x axis is exactly the
    plane normal). Translation: the mean initial position projected onto the plane. The
    projection is what makes ``F`` an exact fixed point, ``P F = F E_h``: a translation off the
    plane would be reflected to the other side, and the mirrored demos would then be
    re-centred on a different origin than the originals, breaking ``RHO``.
    """
    plane = check_plane(plane)
    pos = as_array(initial_pos, (3,), "initial_pos").reshape(-1, 3)
    rot = as_array(initial_rot, (3, 3), "initial_rot").reshape(-1, 3, 3)
    if pos.shape[0] == 0 or pos.shape[0] != rot.shape[0]:
        raise MirrorgenError(f"need the same nonzero number of initial positions ({pos.shape[0]}) "
                             f"and rotations ({rot.shape[0]})", key="initial_pos")
    al = compute_alignment(rot, plane.normal)
    f = np.eye(4)
    f[:3, :3] = al.reference_rotation @ al.Q
    f[:3, 3] = plane.project_points(pos.mean(axis=0))
    f.setflags(write=False)
    return ReferenceFrame(F=f, Q=al.Q, C=al.C, plane=plane, alignment=al)


def delta_poses(x, ref: ReferenceFrame) -> np.ndarray:
    """World-from-tool poses ``(..., 4, 4)`` -> ``F^-1 X Q``: the aligned tool frame in the
    reference frame. Mirrors as ``D* = E_h D E_h``.
    """
    x = as_poses(x)
    if not isinstance(ref, ReferenceFrame):
        raise MirrorgenError("ref must be a ReferenceFrame (see reference_frame)", key="ref")
    return invert_pose_matrices(ref.F) @ x @ _homogeneous_rotation(ref.Q)


def relative_poses(x_from, x_to, Q) -> np.ndarray:
    """``Q^-1 X_from^-1 X_to Q``: pose of ``X_to`` in the aligned tool frame of ``X_from``.

    Both are world-from-tool ``(..., 4, 4)`` and broadcast (e.g. one ``X_from`` against a
    trajectory of ``X_to``). Mirrors as ``E_h (.) E_h``.
    """
    a = as_poses(x_from, "X_from")
    b = as_poses(x_to, "X_to")
    q = as_array(Q, (3, 3), "Q")
    if q.ndim != 2:
        raise MirrorgenError(f"Q must be a single (3, 3) rotation, got shape {q.shape}", key="Q")
    qh = _homogeneous_rotation(q)
    return qh.T @ invert_pose_matrices(a) @ b @ qh


def recentred_vectors(site_poses, target_poses, ref: ReferenceFrame) -> dict[str, np.ndarray]:
    """The paper's per-step vectors from world-from-site poses ``(T, 4, 4)`` and the goals
    ``(T, 4, 4)`` their actions command (:mod:`mirrorgen.geometry.controller_targets`):

    * ``pose``: the current pose in the reference frame, ``vec9(F^-1 X_t Q)``;
    * ``delta``: the target in the reference frame, ``vec9(F^-1 X_goal Q)``;
    * ``relative``: the target relative to the current pose, ``vec9(Q^-1 X_t^-1 X_goal Q)``.

    All three mirror as ``RHO * v`` (module docstring).
    """
    return {
        "pose": pose_to_vec9(delta_poses(site_poses, ref)),
        "delta": pose_to_vec9(delta_poses(target_poses, ref)),
        "relative": pose_to_vec9(relative_poses(site_poses, target_poses, ref.Q)),
    }
