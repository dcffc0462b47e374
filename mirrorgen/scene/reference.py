"""Finding an arm's symmetric reference configuration ``q_ref``, and telling when none exists.

The joint map ``q* = q_ref + s (q - q_ref)`` is the arm's exact mirror only if, at ``q_ref``,
every hinge axis is either along the mirror normal (``s = +1``, anywhere) or lies *in* the
mirror plane (``s = -1``: direction in the plane and its anchor on it, so the axis line is its
own reflection). robosuite's ``init_qpos`` satisfies this for the Panda and the IIWA; other
arms may satisfy it at another configuration (their base joint turned), which
:func:`find_reference` looks for by least squares from ``init_qpos``, inside the joint limits.
Arms with lateral offsets between joints along axes that point along the normal (Sawyer,
UR5e, Kinova3, Jaco: the axis lines drift off the plane link by link) have no such
configuration; :func:`reference_residuals` measures how far they are (mm), and the error says
so.
"""
from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["find_reference", "reference_residuals", "ReferenceFit"]

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
#: evaluations of the search: where a symmetric configuration exists the residual goes to 0 in
#: tens of them; for an arm without one (Sawyer, UR5e, Kinova3) the search only measures how far
#: it is, and the full run to 1e-14 took 3-5 s for the same answer (to 0.1 mm): 0.4-1.2 s now, in
#: every mirror, inspect and replay of an IK arm
_MAX_NFEV = 100


class ReferenceFit:
    """The outcome of :func:`find_reference`: the configuration, the branch (``s`` per joint),
    and the worst axis misalignment (sine) and anchor distance (m) from the plane there."""

    def __init__(self, q: np.ndarray, signs: np.ndarray, axis_err: float, anchor_err: float, worst: str):
        self.q, self.signs, self.axis_err, self.anchor_err, self.worst = q, signs, axis_err, anchor_err, worst

    def ok(self, axis_atol: float, pos_atol: float) -> bool:
        return self.axis_err <= axis_atol and self.anchor_err <= pos_atol


def _kinematics(model, data, arm_ids, q):
    for j, v in zip(arm_ids, q):
        data.qpos[model.jnt_qposadr[j]] = v
    mujoco.mj_kinematics(model, data)


def reference_residuals(model, data, arm_ids, q, signs, normal, point) -> tuple[np.ndarray, np.ndarray]:
    """Per joint: axis misalignment (``|u . n|`` for in-plane joints, ``|u x n|`` along the
    normal) and the anchor's distance from the plane (in-plane hinges only, else 0)."""
    _kinematics(model, data, arm_ids, q)
    axis, anchor = np.zeros(len(arm_ids)), np.zeros(len(arm_ids))
    for i, (j, s) in enumerate(zip(arm_ids, signs)):
        u = data.xaxis[j]
        in_plane = (s < 0) == (int(model.jnt_type[j]) == _HINGE)
        axis[i] = abs(float(u @ normal)) if in_plane else float(np.linalg.norm(np.cross(u, normal)))
        if in_plane and int(model.jnt_type[j]) == _HINGE:
            anchor[i] = abs(float((data.xanchor[j] - point) @ normal))
    return axis, anchor


def _branch(model, data, arm_ids, q0, normal) -> np.ndarray:
    """Each joint's nearer case at ``q0``: in the plane (hinge s = -1) or along the normal."""
    _kinematics(model, data, arm_ids, q0)
    signs = []
    for j in arm_ids:
        u = data.xaxis[j]
        along = float(np.linalg.norm(np.cross(u, normal))) < abs(float(u @ normal))
        hinge = int(model.jnt_type[j]) == _HINGE
        signs.append((1 if along else -1) if hinge else (-1 if along else 1))
    return np.array(signs, dtype=int)


def find_reference(model: mujoco.MjModel, arm_ids: list[int], q0, normal, point) -> ReferenceFit:
    """The configuration nearest ``q0`` (least squares, within the joint limits) where the arm
    is mirror-symmetric about the plane ``(normal, point)``, with its residuals.

    The base body does not move with the arm joints, so the plane is fixed while searching.
    Joints already symmetric at ``q0`` stay put (zero residual, zero gradient)."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    q0 = np.asarray(q0, dtype=np.float64)
    n, p = np.asarray(normal, float), np.asarray(point, float)
    signs = _branch(model, data, arm_ids, q0, n)

    def fun(q):
        ax, an = reference_residuals(model, data, arm_ids, q, signs, n, p)
        return np.concatenate([ax, an, 1e-6 * (q - q0)])

    lo = np.array([model.jnt_range[j][0] if model.jnt_limited[j] else -np.inf for j in arm_ids])
    hi = np.array([model.jnt_range[j][1] if model.jnt_limited[j] else np.inf for j in arm_ids])
    start = np.clip(q0, lo + 1e-9, hi - 1e-9)
    q = start
    if np.max(np.abs(fun(start)[:-len(q0)])) > 1e-12:
        from scipy.optimize import least_squares  # only when searching: its import costs 0.3-0.6 s

        q = least_squares(fun, start, bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=_MAX_NFEV).x
    ax, an = reference_residuals(model, data, arm_ids, q, signs, n, p)
    worst = int(np.argmax(np.maximum(ax, an * 10.0)))
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, arm_ids[worst]) if arm_ids else ""
    return ReferenceFit(q, signs, float(ax.max(initial=0.0)), float(an.max(initial=0.0)), name or "")
