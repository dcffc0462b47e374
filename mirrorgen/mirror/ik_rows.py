"""The twin's arm joints, for arms mirrored by IK (the Kinova3, the Sawyer), at the instants the
observations were taken.

An arm without a joint-space mirror has the twin's joints solved by IK of the mirrored grip-site
pose (:mod:`mirrorgen.scene.ik`), once per state for the twin's ``states``. Observations re-extracted
from the states (robomimic's ``dataset_states_to_obs``) are taken at those states, so the twin's
joint observations are the twin's states' joints. Observations written as robosuite's ``env.step``
returns them were sampled at another physics step of the control step (each observable on a timer
of its own): there the twin's joints are solved from the observed joints themselves (whichever
joint keys the file has: ``joint_pos``, else ``atan2(sin, cos)``), seeded with the twin's state.
"""
from __future__ import annotations

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.mirror.frames import DemoContext
from mirrorgen.scene.ik import solve_mirrored_arm

__all__ = ["OBSERVED_JOINT_TOL", "ik_arm_rows"]

#: |observed joint - its state's joint| (rad) beyond which a row was observed at another instant than
#: its state: joint sensors read MuJoCo's qpos exactly, so anything more is time, not rounding
OBSERVED_JOINT_TOL = 1e-9


def _optional_sibling(ctx: DemoContext, path: str) -> np.ndarray | None:
    try:
        return ctx.sibling(path)
    except (KeyError, MirrorgenError):
        return None


def _observed_joints(ctx: DemoContext, prefix: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The original's observed arm joints and velocities under ``prefix`` (``obs/``, ``next_obs/``),
    from whichever joint keys the file has (an angle's FK does not depend on its turn)."""
    q = _optional_sibling(ctx, f"{prefix}robot0_joint_pos")
    if q is None:
        cos, sin = (_optional_sibling(ctx, f"{prefix}robot0_joint_pos_{f}") for f in ("cos", "sin"))
        q = None if cos is None or sin is None else np.arctan2(sin, cos)
    return q, _optional_sibling(ctx, f"{prefix}robot0_joint_vel")


def _solve(ctx: DemoContext, states: np.ndarray, q: np.ndarray, qd: np.ndarray | None, seed: np.ndarray):
    """IK of the original's ``states`` with the arm at joints ``q`` (velocities ``qd``)."""
    scene = ctx.frames.scene
    nq = scene.nq
    qpos, qvel = np.array(states[:, 1:1 + nq]), np.array(states[:, 1 + nq:])
    qpos[:, [j.qpos_adr for j in scene.arm_joints]] = q
    if qd is not None:
        qvel[:, [j.qvel_adr for j in scene.arm_joints]] = qd
    m = np.asarray(scene.tool_normal, dtype=np.float64)
    return solve_mirrored_arm(scene, qpos, qvel, np.eye(3) - 2.0 * np.outer(m, m), seed=seed)


def _at_states(ctx: DemoContext, prefix: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each row of ``prefix``: the original's state (``next_obs/``: the one after; the last row has
    none, its state is the last one, to be solved from the observations), the twin's arm joints
    and velocities there."""
    scene = ctx.frames.scene
    twin = ctx.mirrored_states()
    q = twin[:, [1 + j.qpos_adr for j in scene.arm_joints]]
    qd = twin[:, [1 + scene.nq + j.qvel_adr for j in scene.arm_joints]]
    if prefix == "obs/":
        return ctx.states, q, qd
    nxt = np.concatenate([ctx.states[1:], ctx.states[-1:]])
    return nxt, np.concatenate([q[1:], q[-1:]]), np.concatenate([qd[1:], qd[-1:]])


def _lagged_rows(ctx, prefix: str, states: np.ndarray, q_obs: np.ndarray | None) -> np.ndarray:
    """Rows whose observed joints are not their state's (``next_obs/``'s last row always is)."""
    scene = ctx.frames.scene
    n = len(states)
    lag = np.zeros(n, dtype=bool)
    if prefix == "next_obs/":
        lag[-1] = True
    if q_obs is not None:
        src = states[:, [1 + j.qpos_adr for j in scene.arm_joints]]
        diff = np.abs((q_obs - src + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
        lag |= diff > OBSERVED_JOINT_TOL
    return np.flatnonzero(lag)


def _twin_arm(ctx: DemoContext, key: str, prefix: str, velocity: bool) -> tuple[np.ndarray, np.ndarray]:
    """The twin's arm joints and velocities for every row of ``prefix`` (cached per demo)."""
    if prefix in ctx.ik_rows:
        return ctx.ik_rows[prefix]
    states, q, qd = _at_states(ctx, prefix)
    q_obs, qd_obs = _observed_joints(ctx, prefix)
    rows = _lagged_rows(ctx, prefix, states, q_obs)
    if rows.size:
        if q_obs is None:
            raise ctx.error(key, f"IK of the {prefix} rows without a state needs {prefix}robot0_joint_pos, or "
                                 f"{prefix}robot0_joint_pos_cos and _sin")
        if velocity and qd_obs is None:
            raise ctx.error(key, f"IK of the {prefix} rows' velocities needs {prefix}robot0_joint_vel")
        sol = _solve(ctx, states[rows], q_obs[rows], None if qd_obs is None else qd_obs[rows], q[rows[0]])
        q, qd = q.copy(), qd.copy()
        q[rows] = sol.q
        qd[rows] = sol.qd if qd_obs is not None else qd[rows]
    ctx.ik_rows[prefix] = (q, qd)
    return q, qd


def ik_arm_rows(ctx: DemoContext, key: str, x: np.ndarray, velocity: bool) -> np.ndarray | None:
    """For an arm mirrored by IK: the twin's arm joint positions (or velocities) for the rows of
    ``key`` (see the module docstring). None for arms with a joint map."""
    scene = ctx.frames.scene
    if scene.arm_mirror != "ik":
        return None
    ctx.check_width(key, x, len(scene.arm_joints))
    if ctx.states is None:
        raise ctx.error(key, f"{scene.ik_reason}: the twin's arm joints come from IK of the demo's states, "
                             "and this demo has none")
    prefix = "next_obs/" if key.startswith("next_obs/") else "obs/"
    q, qd = _twin_arm(ctx, key, prefix, velocity)
    return qd if velocity else q
