"""Finding an arm's symmetric reference configuration ``q_ref``, and telling when none exists.

The joint map ``q* = q_ref + s (q - q_ref)`` is the arm's exact mirror only if, at ``q_ref``,
every hinge axis is either along the mirror normal (``s = +1``, anywhere) or lies *in* the
mirror plane (``s = -1``: direction in the plane and its anchor on it, so the axis line is its
own reflection). robosuite's ``init_qpos`` satisfies this for the Panda and the IIWA, which
:func:`find_reference` confirms (or polishes, by least squares from ``init_qpos`` inside the
joint limits).

Other arms are symmetric far from ``init_qpos``: the UR5e and the Jaco with their base joint
turned a quarter turn and the arm stretched up (the Kinova3 too, but only to its model's
decimals: :data:`EXACT`), so that every lateral offset between
joints lies along an axis *in* the plane. A local search from ``init_qpos`` cannot get there,
so :func:`search_reference` walks the chain instead (:func:`grid_references`): joint ``k``'s
axis and anchor depend only on joints ``0..k-1``, so each joint in turn is set to a quarter
turn (``0`` or ``pi/2``; a half turn more keeps every child's symmetry) and a branch is kept
only while every axis so far is along the normal or in the plane with its anchor on it. The
last joint's reference is then turned so that the hand's own symmetry plane is the mirror
plane (``tool``: of the hand's symmetry planes, the one nearest the mirror plane at
``init_qpos``, so that a start pose on the plane is its own twin; a hand with two, the
Robotiq's, would otherwise have its twin turned half a turn about the approach axis), each
joint's reference moved by half turns to put the twin of ``init_qpos`` farthest inside the
limits, the candidate whose links' masses are symmetric too preferred, and the result
polished by :func:`find_reference`. The
twin of ``init_qpos`` is then another posture of the same arm (the UR5e's base half a turn
away), the exact mirror image of the original's, link by link. An arm with no symmetric
configuration on that grid (the Sawyer: its offsets lie along axes that point along the
normal) keeps :func:`find_reference`'s residual (mm), and the error says so.
"""
from __future__ import annotations

from typing import Callable

import mujoco
import numpy as np

from mirrorgen.geometry.joints import mirror_joint_positions

__all__ = ["find_reference", "reference_residuals", "ReferenceFit", "grid_references", "search_reference"]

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
        axis[i], anchor[i] = _joint_residual(model, data, j, s, normal, point)
    return axis, anchor


def _joint_residual(model, data, j: int, s: int, normal, point) -> tuple[float, float]:
    """Joint ``j``'s axis misalignment and anchor distance (:func:`reference_residuals`) for
    sign ``s``, at the kinematics in ``data``."""
    u = data.xaxis[j]
    hinge = int(model.jnt_type[j]) == _HINGE
    in_plane = (s < 0) == hinge
    axis = abs(float(u @ normal)) if in_plane else float(np.linalg.norm(np.cross(u, normal)))
    anchor = abs(float((data.xanchor[j] - point) @ normal)) if in_plane and hinge else 0.0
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


def find_reference(model: mujoco.MjModel, arm_ids: list[int], q0, normal, point, *,
                   bounded: bool = True) -> ReferenceFit:
    """The configuration nearest ``q0`` (least squares, within the joint limits unless not
    ``bounded``) where the arm is mirror-symmetric about the plane ``(normal, point)``, with its
    residuals. (A reference need not be reachable: only the twins it maps to must be.)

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

    lo = np.array([model.jnt_range[j][0] if model.jnt_limited[j] and bounded else -np.inf for j in arm_ids])
    hi = np.array([model.jnt_range[j][1] if model.jnt_limited[j] and bounded else np.inf for j in arm_ids])
    start = np.clip(q0, lo + 1e-9, hi - 1e-9)
    q = start
    if np.max(np.abs(fun(start)[:-len(q0)])) > 1e-12:
        from scipy.optimize import least_squares  # only when searching: its import costs 0.3-0.6 s

        q = least_squares(fun, start, bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=_MAX_NFEV).x
    ax, an = reference_residuals(model, data, arm_ids, q, signs, n, p)
    worst = int(np.argmax(np.maximum(ax, an * 10.0)))
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, arm_ids[worst]) if arm_ids else ""
    return ReferenceFit(q, signs, float(ax.max(initial=0.0)), float(an.max(initial=0.0)), name or "")


#: how exactly (sine, m) a configuration found on the grid must be symmetric. Such a reference
#: is far from init_qpos, so a small asymmetry there grows with the twin's distance from it: the
#: Kinova3's model has joint axes 7e-6 rad off its symmetric configuration, which would put its
#: twin's grip site 0.03 mm off the reflection and its eef_quat 9e-6 off robosuite's; it keeps
#: IK, exact to 1e-9 mm
EXACT = 1e-9


def _aligned(model, data, j: int, normal, point, axis_atol: float, pos_atol: float) -> int:
    """Joint ``j``'s case at the kinematics in ``data``: its sign (hinge +1 along the normal, -1
    in the plane with its anchor on it; slides the opposite), or 0 when it is neither."""
    for s in (1, -1) if int(model.jnt_type[j]) == _HINGE else (-1, 1):   # along the normal first
        axis, anchor = _joint_residual(model, data, j, s, normal, point)
        if axis <= axis_atol and anchor <= pos_atol:
            return s
    return 0


def grid_references(model: mujoco.MjModel, arm_ids: list[int], normal, point, *, axis_atol: float = 1e-6,
                    pos_atol: float = 1e-6, max_leaves: int = 256) -> list[tuple[np.ndarray, np.ndarray]]:
    """Symmetric configurations with every joint but the last at ``0`` or ``pi/2``, found
    joint by joint along the chain (see the module doc): ``(q, signs)`` pairs, the last joint
    at 0. Depth first, at most ``max_leaves``."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    n, p = np.asarray(normal, float), np.asarray(point, float)
    out: list[tuple[np.ndarray, np.ndarray]] = []

    def walk(q: np.ndarray, signs: list[int]) -> None:
        k = len(signs)
        if len(out) >= max_leaves:
            return
        _kinematics(model, data, arm_ids, q)
        s = _aligned(model, data, arm_ids[k], n, p, axis_atol, pos_atol)
        if s == 0:
            return
        if k == len(arm_ids) - 1:
            out.append((q.copy(), np.array(signs + [s], dtype=int)))
            return
        for v in (0.0, np.pi / 2):
            q2 = q.copy()
            q2[k] = v
            walk(q2, signs + [s])

    if arm_ids:
        walk(np.zeros(len(arm_ids)), [])
    return out


def _turn_last_to_tool(model, data, arm_ids, q, normal, tool, atol: float) -> float | None:
    """The last joint's value at which the hand's normal ``tool[1]`` (in the frame of body
    ``tool[0]``) is the mirror normal, or None when no turn of it gets there."""
    body, m = tool
    _kinematics(model, data, arm_ids, q)
    r = data.xmat[body].reshape(3, 3)
    a = r.T @ data.xaxis[arm_ids[-1]]          # the last joint's axis in the hand frame
    v = r.T @ np.asarray(normal, float)       # the mirror normal in the hand frame
    if abs(float(a @ v) - float(a @ m)) > atol and abs(float(a @ v) + float(a @ m)) > atol:
        return None
    vp, mp = v - (a @ v) * a, m - (a @ m) * a
    if np.linalg.norm(vp) < 1e-9 or np.linalg.norm(mp) < 1e-9:
        return float(q[-1])   # the normal is along the last axis: any turn
    # turning the joint by d turns the hand by d about a, so the normal seen from it by -d
    return float(q[-1]) + float(np.arctan2(np.cross(mp, vp) @ a, vp @ mp))


def _tool_aligned(model, data, arm_ids, q, normal, tool, atol: float) -> bool:
    """Whether, at ``q``, the mirror normal seen from the hand is its normal ``tool[1]``: only
    then is the twin's hand (its joints mapped) the reflection of the original's, grip site
    included (a hand pointing along the normal would point the other way in its twin)."""
    body, m = tool
    _kinematics(model, data, arm_ids, q)
    v = data.xmat[body].reshape(3, 3).T @ np.asarray(normal, float)
    return float(np.linalg.norm(np.cross(v, m))) <= atol


def search_reference(model: mujoco.MjModel, arm_ids: list[int], q0, normal, point, *, axis_atol: float,
                     pos_atol: float, tool: Callable[[], tuple[int, np.ndarray] | None] | None = None) -> ReferenceFit:
    """The symmetric reference of the arm: :func:`find_reference` from ``q0`` where that
    succeeds, else the best of :func:`grid_references`, symmetric to :data:`EXACT` (its links'
    masses symmetric too where a candidate has them so; the twin of ``q0`` farthest inside the
    joint limits, then nearest ``q0``; the hand's normal turned onto the mirror normal where
    ``tool()``, called only when the grid is searched, gives the hand body and that normal in
    its frame), polished; with none, the local fit (its residual says how far the arm is from
    one)."""
    local = find_reference(model, arm_ids, q0, normal, point)
    if local.ok(axis_atol, pos_atol) or not arm_ids:
        return local
    tool = tool() if tool is not None else None
    q0 = np.asarray(q0, dtype=np.float64)
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    limited = np.array([bool(model.jnt_limited[j]) for j in arm_ids])
    lo = np.where(limited, [model.jnt_range[j][0] for j in arm_ids], -np.inf)
    hi = np.where(limited, [model.jnt_range[j][1] for j in arm_ids], np.inf)
    best = None
    for q, signs in grid_references(model, arm_ids, normal, point, axis_atol=axis_atol, pos_atol=pos_atol):
        if tool is not None:
            if signs[-1] < 0:   # turning an in-plane last joint turns the hand's plane about it
                last = _turn_last_to_tool(model, data, arm_ids, q, normal, tool, axis_atol)
                if last is None:
                    continue
                q[-1] = last
            if not _tool_aligned(model, data, arm_ids, q, normal, tool, axis_atol):
                continue
        # half turns of an in-plane joint keep the symmetry and move its twin by whole turns:
        # pick, joint by joint, the twin of q0 farthest inside the limits (a continuous joint's
        # +-2 pi range included), then nearest q0
        for i, s in enumerate(signs):
            if s > 0:
                continue
            options = [q[i] + k * np.pi for k in range(-4, 5)]
            inside = [v for v in options if lo[i] + 1e-3 <= 2 * v - q0[i] <= hi[i] - 1e-3]
            if not inside:
                break
            q[i] = max(inside, key=lambda v: (round(min(2 * v - q0[i] - lo[i], hi[i] - 2 * v + q0[i]), 6),
                                              -abs(2 * v - 2 * q0[i])))
        else:
            fit = find_reference(model, arm_ids, q, normal, point, bounded=False)
            if not fit.ok(EXACT, EXACT) or np.any(fit.signs != signs):
                continue
            gap = float(np.linalg.norm(mirror_joint_positions(q0, fit.q, fit.signs) - q0))
            asym = _inertial_asymmetry(model, data, arm_ids, fit.q, normal, point)
            key = (asym > EXACT, asym if asym > EXACT else 0.0, gap)
            if best is None or key < best[0]:
                best = (key, fit)
    return local if best is None else best[1]


def _inertial_asymmetry(model, data, arm_ids, q, normal, point) -> float:
    """How far the arm's links are from being their own mirror images at ``q`` (m, and kg m^2):
    each link's centre of mass off the plane, its inertia tensor from its reflection. A
    symmetric configuration where the links' masses are not (the Jaco with its wrist turned a
    quarter turn: 5.8 mm) mirrors the arm's kinematics but not its dynamics."""
    _kinematics(model, data, arm_ids, q)
    n, p = np.asarray(normal, float), np.asarray(point, float)
    s = np.eye(3) - 2.0 * np.outer(n, n)
    worst = 0.0
    for j in arm_ids:
        b = int(model.jnt_bodyid[j])
        r = data.ximat[b].reshape(3, 3)
        inertia = r @ np.diag(model.body_inertia[b]) @ r.T
        worst = max(worst, abs(float((data.xipos[b] - p) @ n)), float(np.abs(s @ inertia @ s - inertia).max()))
    return worst
