"""Joint-space mirror map for a robot that is symmetric about the mirror plane.

At a symmetric reference configuration ``q_ref`` every hinge axis ``u`` (world frame) lies
either in the plane or along its normal. Reflecting a rotation by ``theta`` about ``u`` gives
a rotation by ``-theta`` about ``S u``:

* ``u`` in the plane: ``S u = u``, so the mirrored joint turns by ``-theta`` -> sign ``s = -1``;
* ``u`` along ``n``: ``S u = -u``, and a turn by ``-theta`` about ``-u`` is a turn by ``theta``
  about ``u`` -> ``s = +1``.

The mirrored configuration is then ``q* = q_ref + s (q - q_ref)`` joint by joint, and joint
velocities map by ``s`` alone.
"""
from __future__ import annotations

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import as_array, as_unit_vector

__all__ = [
    "joint_mirror_signs",
    "mirror_joint_positions",
    "mirror_joint_velocities",
    "mirror_joint_cos_sin",
    "mirror_parallel_gripper",
    "mirror_parallel_gripper_velocities",
    "mirror_gripper_joints",
]


def joint_mirror_signs(axes_world, normal, atol: float = 0.05) -> np.ndarray:
    """Per-joint signs ``s`` (J,) int from hinge axes ``(J, 3)`` in the world frame at ``q_ref``.

    An axis counts as in the plane when ``|u . n| <= atol`` (s = -1) and along the normal when
    ``|u x n| <= atol`` (s = +1); both are sines of the misalignment angle. Any other axis
    means the robot is not mirror-symmetric there, which no sign can fix.

    >>> joint_mirror_signs([[0, 0, 1], [0, 1, 0], [1, 0, 0]], [0, 1, 0]).tolist()
    [-1, 1, -1]
    """
    axes = as_array(axes_world, (3,), "axes_world")
    if axes.ndim != 2:
        raise MirrorgenError(f"axes_world must have shape (J, 3), got {axes.shape}", key="axes_world")
    n = as_unit_vector(normal, "normal")
    norms = np.linalg.norm(axes, axis=-1)
    if axes.shape[0] and np.min(norms) < 1e-12:
        j = int(np.argmin(norms))
        raise MirrorgenError(f"joint {j} has a zero axis", key="axes_world")
    u = axes / norms[:, None]
    cos = np.abs(u @ n)
    sin = np.linalg.norm(np.cross(u, n), axis=-1)
    signs = np.zeros(axes.shape[0], dtype=int)
    for j in range(axes.shape[0]):
        if cos[j] <= atol:
            signs[j] = -1
        elif sin[j] <= atol:
            signs[j] = 1
        else:
            angle = float(np.degrees(np.arcsin(min(1.0, cos[j]))))
            raise MirrorgenError(
                f"joint {j} axis {u[j].round(4).tolist()} is {angle:.1f} deg out of the mirror "
                "plane and not along its normal: robot is not symmetric about this plane at its "
                "reference configuration", key="axes_world")
    return signs


def _as_signs(s, joints: int | None = None) -> np.ndarray:
    s = np.asarray(s)
    if s.ndim != 1 or not ((s == 1) | (s == -1)).all():
        raise MirrorgenError("joint signs must be a (J,) array of +1/-1 (see joint_mirror_signs)",
                             key="signs")
    if joints is not None and s.shape[0] != joints:
        raise MirrorgenError(f"got {s.shape[0]} joint signs for {joints} joints", key="signs")
    return s.astype(np.float64)


def _as_joint_array(x, name: str) -> np.ndarray:
    a = as_array(x, (), name)
    if a.ndim not in (1, 2):
        raise MirrorgenError(f"{name} must have shape (T, J) or (J,), got {a.shape}", key=name)
    return a


def mirror_joint_positions(q, q_ref, s) -> np.ndarray:
    """Joint positions ``(T, J)`` -> ``q_ref + s (q - q_ref)``; ``q_ref`` is the symmetric (J,) pose.

    Evaluated as ``2 q_ref - q`` where ``s = -1`` and ``q`` itself where ``s = +1``, so joints
    along the normal come back bit-for-bit. Angles are not wrapped.

    >>> mirror_joint_positions([[0.5, 0.2]], q_ref=[0.0, 0.1], s=[-1, 1]).tolist()
    [[-0.5, 0.2]]
    """
    q = _as_joint_array(q, "q")
    ref = as_array(q_ref, (q.shape[-1],), "q_ref")
    flip = _as_signs(s, q.shape[-1]) < 0
    return np.where(flip, 2.0 * ref - q, q)


def mirror_joint_velocities(qd, s) -> np.ndarray:
    """Joint velocities ``(T, J)`` (or torques, accelerations) -> ``s qd``."""
    qd = _as_joint_array(qd, "qd")
    return _as_signs(s, qd.shape[-1]) * qd


def mirror_joint_cos_sin(cos, sin, q_ref, s):
    """Mirror joint angles stored as ``cos q``, ``sin q`` (T, J) without going through atan2.

    For ``s = -1``, ``q* = 2 q_ref - q``: ``cos q* = cos 2a cos q + sin 2a sin q`` and
    ``sin q* = sin 2a cos q - cos 2a sin q`` with ``a = q_ref``; ``s = +1`` leaves both unchanged.
    Returns ``(cos*, sin*)``.
    """
    c = _as_joint_array(cos, "cos")
    sn = _as_joint_array(sin, "sin")
    if sn.shape != c.shape:
        raise MirrorgenError(f"cos {c.shape} and sin {sn.shape} shapes differ", key="sin")
    ref = as_array(q_ref, (c.shape[-1],), "q_ref")
    flip = _as_signs(s, c.shape[-1]) < 0
    c2, s2 = np.cos(2.0 * ref), np.sin(2.0 * ref)
    cos_star = np.where(flip, c2 * c + s2 * sn, c)
    sin_star = np.where(flip, s2 * c - c2 * sn, sn)
    return cos_star, sin_star


def mirror_parallel_gripper(qpos) -> np.ndarray:
    """Two-finger gripper joints ``(T, 2)`` -> ``(-q2, -q1)``.

    For fingers sliding along the mirror normal (the Panda's, whose finger joint 2 is the
    negative of joint 1 in a symmetric grip) the mirror swaps the fingers and reverses their
    direction; a symmetric grip maps to itself.

    >>> mirror_parallel_gripper([[0.04, -0.03]]).tolist()
    [[0.03, -0.04]]
    """
    g = as_array(qpos, (2,), "qpos")
    if g.ndim not in (1, 2):
        raise MirrorgenError(f"qpos must have shape (T, 2) or (2,), got {g.shape}", key="qpos")
    return -g[..., ::-1].copy()


def mirror_parallel_gripper_velocities(qvel) -> np.ndarray:
    """Finger joint velocities ``(T, 2)`` -> ``(-v2, -v1)``, as for positions."""
    return mirror_parallel_gripper(qvel)


def mirror_gripper_joints(q, partner, signs) -> np.ndarray:
    """Gripper joints ``(T, G)`` (or ``(G,)``) -> ``q*[i] = signs[i] * q[partner[i]]``.

    ``partner`` is the joint each joint's mirror image is (an involution: the two fingers of a
    parallel gripper swap, a joint on the gripper's symmetry plane is its own partner) and
    ``signs`` how the angle or displacement changes sign (from the joint axes, see
    :func:`mirrorgen.scene.gripper.gripper_symmetry`). Velocities map the same way. The Panda's
    fingers are ``partner (1, 0)``, ``signs (-1, -1)``: :func:`mirror_parallel_gripper`.

    >>> mirror_gripper_joints([[0.04, -0.03, 0.5]], partner=[1, 0, 2], signs=[-1, -1, 1]).tolist()
    [[0.03, -0.04, 0.5]]
    """
    p = np.asarray(partner, dtype=int).reshape(-1)
    sg = _as_signs(signs, p.shape[0])
    g = as_array(q, (p.shape[0],), "gripper joints")
    if g.ndim not in (1, 2):
        raise MirrorgenError(f"gripper joints must have shape (T, {p.shape[0]}) or ({p.shape[0]},), got {g.shape}",
                             key="gripper")
    if np.any(p < 0) or np.any(p >= p.shape[0]) or np.any(p[p] != np.arange(p.shape[0])):
        raise MirrorgenError(f"gripper partner map {p.tolist()} is not an involution", key="gripper")
    return sg * g[..., p]
