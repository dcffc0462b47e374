"""The twin's arm joints by inverse kinematics, for arms that have no joint-space mirror.

An arm with lateral offsets between its joints (Sawyer, UR5e, Kinova3: the axis lines drift
off the mirror plane link by link, :mod:`mirrorgen.scene.reference`) has no configuration
``q*`` whose whole body is the reflection of the body at ``q``. What the task needs is the
mirrored *tool*: the grip site at ``P(p)`` with orientation ``S R C`` (``C`` the gripper's own
mirror symmetry, :mod:`mirrorgen.scene.gripper`), and the gripper's joints mirrored by their
partner map. The arm joints that put the site there are solved per state:

* damped least squares on MuJoCo's site Jacobian (``mj_jacSite``: position rows, rotation rows,
  world frame), iterated to 1e-12 m / 1e-12 rad, steps inside the joint limits (clipped);
* each state seeded from the solution of the state before, and the redundancy (7-joint arms)
  pulled towards that solution in the Jacobian's null space, so the joint path is continuous;
  the first state is seeded from (and pulled towards) ``q_ref``, robosuite's ``init_qpos``,
  which is also the posture its OSC controller holds in its null space;
* velocities: ``qd* = J(q*)^+ [S v; -S w]``, the reflected site twist (``w`` is a pseudovector).

What is reached is reported, per demo, as the largest position (m) and rotation (rad) error;
a target outside the workspace (or beyond a limit) shows up there rather than as a silent
wrong state. The twin's *images* (flipped camera frames) show a mirror-image arm which these
joints do not hold: only the tool, gripper and objects are exact.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mirrorgen.geometry.rotations import matrix_to_rotvec

__all__ = ["IKSolution", "solve_mirrored_arm"]

_TOL = 1e-12
_MAX_ITER = 200
_MAX_STEP = 0.25  # rad (or m) per iteration and joint


@dataclass(frozen=True, eq=False)
class IKSolution:
    """Arm joints ``q`` and velocities ``qd`` (T, J) of the twin; the worst residuals."""

    q: np.ndarray
    qd: np.ndarray
    max_pos_err: float   # m
    max_rot_err: float   # rad


def _rotvec(r: np.ndarray) -> np.ndarray:
    """The rotation vector of rotation matrix ``r`` (world frame), accurate near 0 and pi."""
    return matrix_to_rotvec(r)


class _Arm:
    """The scene's arm in a private ``MjData``: forward kinematics and the site Jacobian."""

    def __init__(self, scene):
        self.m = scene.model
        self.d = mujoco.MjData(self.m)
        self.qadr = np.array([j.qpos_adr for j in scene.arm_joints])
        self.dadr = np.array([j.qvel_adr for j in scene.arm_joints])
        self.lo = np.array([j.range[0] if j.range else -np.inf for j in scene.arm_joints])
        self.hi = np.array([j.range[1] if j.range else np.inf for j in scene.arm_joints])
        self.sid = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, scene.grip_site)
        self.jp, self.jr = np.zeros((3, self.m.nv)), np.zeros((3, self.m.nv))

    def at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.d.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)
        return self.d.site_xpos[self.sid].copy(), self.d.site_xmat[self.sid].reshape(3, 3).copy()

    def jacobian(self) -> np.ndarray:
        """(6, J): linear rows, then angular rows, at the configuration of the last :meth:`at`."""
        mujoco.mj_jacSite(self.m, self.d, self.jp, self.jr, self.sid)
        return np.vstack([self.jp[:, self.dadr], self.jr[:, self.dadr]])


def _solve_one(arm: _Arm, p_t: np.ndarray, r_t: np.ndarray, seed: np.ndarray, rest: np.ndarray):
    """One state: (q, position error, rotation error), from ``seed``, null space towards ``rest``."""
    q = np.clip(seed, arm.lo, arm.hi)
    for _ in range(_MAX_ITER):
        p, r = arm.at(q)
        e = np.concatenate([p_t - p, _rotvec(r_t @ r.T)])
        if np.linalg.norm(e[:3]) < _TOL and np.linalg.norm(e[3:]) < _TOL:
            break
        jac = arm.jacobian()
        lam = 1e-3 if np.linalg.norm(e) > 1e-4 else 0.0
        jjt = jac @ jac.T + lam ** 2 * np.eye(6)
        dq = jac.T @ np.linalg.solve(jjt, e)
        null = np.eye(len(q)) - np.linalg.pinv(jac) @ jac
        dq += null @ (0.2 * (rest - q))
        step = float(np.max(np.abs(dq)))
        if step > _MAX_STEP:
            dq *= _MAX_STEP / step
        q = np.clip(q + dq, arm.lo, arm.hi)
    p, r = arm.at(q)
    return q, float(np.linalg.norm(p_t - p)), float(np.linalg.norm(_rotvec(r_t @ r.T)))


def solve_mirrored_arm(scene, qpos: np.ndarray, qvel: np.ndarray, flip: np.ndarray, *,
                       seed: np.ndarray | None = None) -> IKSolution:
    """The twin's arm joints and velocities for original states ``qpos`` (T, nq), ``qvel``
    (T, nv): the grip site at ``P(p)``, ``S R flip`` for each original site pose ``(p, R)``.
    ``flip`` is the tool flip ``C_site`` (3, 3); ``seed`` the twin joints before the first
    state (default ``q_ref``)."""
    arm = _Arm(scene)
    S = scene.plane.linear
    T = qpos.shape[0]
    q_out, qd_out = np.zeros((T, len(arm.qadr))), np.zeros((T, len(arm.qadr)))
    worst_p = worst_r = 0.0
    prev = np.asarray(scene.q_ref if seed is None else seed, dtype=np.float64)
    for t in range(T):
        p, r = arm.at(qpos[t, arm.qadr])
        twist = arm.jacobian() @ qvel[t, arm.dadr]
        q, ep, er = _solve_one(arm, scene.plane.reflect_points(p[None])[0], S @ r @ flip, prev, prev)
        arm.at(q)
        qd_out[t] = np.linalg.pinv(arm.jacobian()) @ np.concatenate([S @ twist[:3], -S @ twist[3:]])
        q_out[t], prev = q, q
        worst_p, worst_r = max(worst_p, ep), max(worst_r, er)
    return IKSolution(q_out, qd_out, worst_p, worst_r)
