"""Mirroring robosuite controller actions, batch ``(T, D)`` (or a single ``(D,)`` action).

The arm part comes first; any trailing dimensions (gripper) are copied unchanged — a
parallel-jaw command is symmetric under the mirror.

Frames (robosuite 1.4 OSC): delta actions are world-frame displacements and world-frame
axis-angle rotations composed on the left, ``R_{t+1} = exp(drot) R_t``, after the controller
scales the clipped action by ``output_max / input_max``. The mirror acts linearly on both
(``dpos* = S dpos``, ``drot* = -S drot``), so it commutes with that scaling whenever the scale
is the same for the three components of each group (robosuite's default ``output_max``), and
the mirrored raw action can be stored as is. It commutes with the per-component clip to
[-1, 1] only when ``S`` permutes/negates coordinates (e.g. the plane y = 0); for oblique
planes a mirrored action can leave the box.

Why ``drot* = -S drot``: the mirrored rotation is ``S exp([w]) S = exp(S [w] S)`` and
``S [w] S = [det(S) S w] = [-S w]`` for the orthogonal ``S``.

Absolute (``control_delta=False``) OSC actions are world-frame target positions and
axis-angle orientations of the controlled frame (robosuite's grip site); they mirror like
poses, ``P`` on the position and ``R* = S R C`` on the orientation, with ``C`` the flip of that
controlled frame.
"""
from __future__ import annotations

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import check_plane, check_tool_flip
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import as_array, matrix_to_rotvec, rotvec_to_matrix

__all__ = [
    "mirror_osc_pose_delta",
    "mirror_osc_pose_absolute",
    "mirror_osc_position",
    "mirror_osc_position_absolute",
    "exchange_robot_actions",
]


def _as_actions(actions, arm_dims: int, what: str) -> np.ndarray:
    a = as_array(actions, (), "actions")
    if a.ndim not in (1, 2) or a.shape[-1] < arm_dims:
        raise MirrorgenError(f"{what} actions must have shape (T, {arm_dims}+gripper) or "
                             f"({arm_dims}+gripper,), got {a.shape}", key="actions")
    return a


def _as_householder(linear) -> np.ndarray:
    """``S`` from a Plane or a (3, 3) matrix, which must be a symmetric reflection (S S = I, det -1)."""
    if isinstance(linear, Plane):
        return linear.linear
    s = as_array(linear, (3, 3), "S")
    if s.ndim != 2:
        raise MirrorgenError(f"S must be a single (3, 3) matrix, got shape {s.shape}", key="S")
    if (not np.allclose(s, s.T, atol=1e-9) or not np.allclose(s @ s, np.eye(3), atol=1e-6)
            or abs(np.linalg.det(s) + 1.0) > 1e-6):
        raise MirrorgenError("S must be a plane reflection I - 2 n n^T (symmetric, S S = I, "
                             "det -1), e.g. Plane.linear", key="S")
    return s


def mirror_osc_pose_delta(actions, S) -> np.ndarray:
    """OSC_POSE delta actions ``(T, 6+g)`` = [dpos, drot axis-angle, gripper] in the world frame.

    ``dpos* = S dpos``, ``drot* = -S drot``. ``S`` is ``Plane.linear`` (or the Plane itself);
    the plane's offset does not matter for displacements.

    >>> S = np.diag([1.0, -1.0, 1.0])  # mirror across y = 0
    >>> mirror_osc_pose_delta([[0.01, 0.02, 0.03, 0.1, 0.2, 0.3, -1.0]], S).tolist()
    [[0.01, -0.02, 0.03, -0.1, 0.2, -0.3, -1.0]]
    """
    a = _as_actions(actions, 6, "OSC_POSE")
    s = _as_householder(S)
    out = a.copy()
    out[..., 0:3] = a[..., 0:3] @ s.T
    out[..., 3:6] = -(a[..., 3:6] @ s.T)
    return out


def mirror_osc_pose_absolute(actions, plane: Plane, C) -> np.ndarray:
    """OSC_POSE absolute actions ``(T, 6+g)`` = [world target position, world-from-tool
    axis-angle, gripper]: position ``P(p)``, orientation ``R* = S R C``.

    The orientation goes through rotation matrices, so targets with angle near pi (where
    the axis-angle flips between ``w`` and ``-w``) are mirrored robustly; the returned angle is
    in [0, pi].
    """
    a = _as_actions(actions, 6, "OSC_POSE")
    plane = check_plane(plane)
    c = check_tool_flip(C)
    out = a.copy()
    out[..., 0:3] = plane.reflect_points(a[..., 0:3])
    rot = rotvec_to_matrix(a[..., 3:6])
    out[..., 3:6] = matrix_to_rotvec(plane.linear @ rot @ c)
    return out


def mirror_osc_position(actions, S) -> np.ndarray:
    """OSC_POSITION delta actions ``(T, 3+g)`` = [world dpos, gripper]: ``dpos* = S dpos``.

    >>> mirror_osc_position([[0.01, 0.02, 0.03, 1.0]], np.diag([1.0, -1.0, 1.0])).tolist()
    [[0.01, -0.02, 0.03, 1.0]]
    """
    a = _as_actions(actions, 3, "OSC_POSITION")
    s = _as_householder(S)
    out = a.copy()
    out[..., 0:3] = a[..., 0:3] @ s.T
    return out


def mirror_osc_position_absolute(actions, plane: Plane) -> np.ndarray:
    """OSC_POSITION absolute actions ``(T, 3+g)`` = [world target position, gripper]: ``P(p)``."""
    a = _as_actions(actions, 3, "OSC_POSITION")
    plane = check_plane(plane)
    out = a.copy()
    out[..., 0:3] = plane.reflect_points(a[..., 0:3])
    return out


def exchange_robot_actions(actions, robot_partner, mirror_one) -> np.ndarray:
    """Two-robot actions ``(T, 2 D)``: robosuite concatenates each robot's action (robot0's
    ``D`` = arm + gripper dims, then robot1's). The twin's robot ``i`` takes the mirror
    ``mirror_one`` (a single-arm rule on ``(T, D)``) of source robot ``robot_partner[i]``'s half:
    ``(1, 0)`` when the plane exchanges the robots, ``(0, 1)`` when it maps each onto itself.

    >>> S = np.diag([1.0, -1.0, 1.0])
    >>> a = [[0.1, 0.2, 0.3, 0.01, 0.02, 0.4, -1.0, 0.5, 0.6, 0.7, 0.03, 0.04, 0.8, 1.0]]
    >>> exchange_robot_actions(a, (1, 0), lambda h: mirror_osc_pose_delta(h, S)).tolist()
    [[0.5, -0.6, 0.7, -0.03, 0.04, -0.8, 1.0, 0.1, -0.2, 0.3, -0.01, 0.02, -0.4, -1.0]]
    """
    a = as_array(actions, (), "actions")
    partner = tuple(int(i) for i in robot_partner)
    if sorted(partner) != [0, 1]:
        raise MirrorgenError(f"robot_partner must be (0, 1) or (1, 0), got {robot_partner!r}", key="actions")
    if a.ndim not in (1, 2) or a.shape[-1] % 2:
        raise MirrorgenError(f"two-robot actions must have shape (T, 2 D) with one D per robot, got {a.shape}",
                             key="actions")
    d = a.shape[-1] // 2
    halves = [a[..., :d], a[..., d:]]
    return np.concatenate([np.asarray(mirror_one(halves[j]), dtype=a.dtype) for j in partner], axis=-1)
