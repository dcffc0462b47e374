"""Goal-consistent replay of a twin: each OSC goal the mirror of the original's goal.

robosuite's OSC_POSE delta controller turns action ``a_t`` into the goal ``e_t + dp_t``,
``exp(dw_t) R_t`` relative to the grip-site pose ``(e_t, R_t)`` *reached* at step ``t``. The
mirrored actions reproduce the mirrored goals only while the twin reaches exactly the mirrored
poses; a twin whose arm is not a mirror image of the original's down to its dynamics (an arm
mirrored by IK: another posture, other inertias under the same controller; or a model whose
link inertias are not mirror-symmetric) tracks a little differently each step, and open loop
the differences add up (millimetres to centimetres over a Lift approach).

Here the twin is stepped with each action re-expressed against the pose actually reached,
``dp'_t = dp*_t + (e*_t - e_reached)`` and ``exp(dw'_t) = exp(dw*_t) R*_t R_reached^T``, where
``(e*_t, R*_t)`` is the twin's own grip-site pose at ``states[t]`` (the reflection of the
original's): every goal is then exactly the mirrored goal, and what remains is one step's
tracking difference. The first step is left as the file has it (its goal comes from the
controller's snapshot at ``init_qpos``, which the mirror already accounts for). Actions are
clipped to [-1, 1] as robosuite clips them. The result is an ordinary action sequence: replayed
open loop from ``states[0]`` it reproduces this run exactly (the simulator is deterministic),
so the KEPT file of ``validate --replay`` with ``servo`` is an exact, executable twin (for an IK
arm: under the same controller set-up, below; robomimic's playback holds ``init_qpos`` instead).

**The twin's own world** (:func:`start_in_twin_world`). robosuite's controller starts a replay
from a snapshot of the arm at ``init_qpos``: its first goal, and the torques of the first
simulation substep (Jacobian, mass matrix, pose), come from that snapshot, not from
``states[0]``. The mirror of that is a snapshot at the twin of ``init_qpos``. Where that is
another posture (an arm mirrored by IK; an arm whose joint map is about a ``q_ref`` other than
``init_qpos``, the UR5e's base half a turn away), a replay that keeps robosuite's snapshot runs
its first substep on the Jacobian and inertia of a posture the twin is not in (the UR5e: 0.11
rad/s of joint speed off after that one step, 4.4 mm off the reflected path at the grasp).
``mirror`` writes ``actions[0]`` for robosuite's snapshot (robomimic's playback) and the first
action for the twin's own snapshot as the demo attribute ``mirrorgen_first_action``; a replay
of the twin in its own world takes the snapshot at the twin of ``init_qpos``, holds that posture
in the controller's null space, and steps that action first.

For an arm mirrored by IK the controller's own posture target is mirrored too
(:func:`twin_nullspace_posture`): robosuite's OSC holds ``init_qpos`` in its null space, the
posture the original starts near; the twin starts near the IK twin of ``init_qpos`` instead, far
from ``init_qpos`` in joint space (the Sawyer's base joint 0.6 rad away). Holding ``init_qpos``
there pulls the arm off the twin's posture, and where a joint cannot follow (the Sawyer's base
joint is held by the contact of its first link with the base) the pull leaks into the grip site's
motion (the Sawyer: 0% of its twins replayed, 50 mm off the reflected path). The twin's
controller holds the twin of the original's target: the IK solution of the mirrored grip-site
pose at ``init_qpos``, seeded from the twin's first state.
"""
from __future__ import annotations

import functools

import mujoco
import numpy as np

from mirrorgen.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix

__all__ = ["site_poses", "servo_action", "twin_nullspace_posture", "hold_nullspace_posture", "scene_of",
           "start_in_twin_world"]

GRIP_SITE = "gripper0_grip_site"


def site_poses(env, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grip-site poses ``(T, 3)``, ``(T, 3, 3)`` of ``states`` in ``env``'s model, computed in
    a private ``MjData`` (the env's own simulation is not touched)."""
    model = env.sim.model._model
    d = mujoco.MjData(model)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
    nq = model.nq
    pos, rot = np.zeros((len(states), 3)), np.zeros((len(states), 3, 3))
    for t, s in enumerate(states):
        d.qpos[:] = s[1:1 + nq]
        mujoco.mj_kinematics(model, d)
        pos[t], rot[t] = d.site_xpos[sid], d.site_xmat[sid].reshape(3, 3)
    return pos, rot


def servo_action(env, action: np.ndarray, pose: tuple[np.ndarray, np.ndarray], scale: np.ndarray,
                 arm_dims: int) -> np.ndarray:
    """``action`` re-expressed against the grip-site pose the env is at now (see the module doc);
    ``pose`` is the twin's recorded pose for this step, ``scale`` the controller's output_max."""
    sid = env.sim.model.site_name2id(GRIP_SITE)
    e_now = np.array(env.sim.data.site_xpos[sid])
    r_now = np.array(env.sim.data.site_xmat[sid]).reshape(3, 3)
    a = np.array(action, dtype=np.float64)
    a[:3] += (pose[0] - e_now) / scale[:3]
    if arm_dims == 6:
        w = rotvec_to_matrix(a[3:6] * scale[3:6]) @ pose[1] @ r_now.T
        a[3:6] = matrix_to_rotvec(w) / scale[3:6]
    a[:arm_dims] = np.clip(a[:arm_dims], -1.0, 1.0)
    return a


@functools.lru_cache(maxsize=2)
def scene_of(model_file: str):
    """The scene of ``model_file`` (building it costs seconds; a file's demos share one model)."""
    from mirrorgen.scene.model import SceneModel

    return SceneModel.from_xml(model_file)


def twin_nullspace_posture(model_file: str, first_state: np.ndarray) -> np.ndarray | None:
    """The twin of ``init_qpos`` for an arm mirrored by IK: the arm joints putting the grip site
    at the mirror of its pose at ``init_qpos`` (:func:`mirrorgen.scene.ik.solve_mirrored_arm`),
    seeded from the twin's ``first_state`` (``[time, qpos, qvel]``); for an arm with a joint map,
    its joint map's image of ``init_qpos`` where ``q_ref`` is elsewhere, else None
    (``init_qpos`` is then its own mirror)."""
    from mirrorgen.scene.ik import solve_mirrored_arm

    scene = scene_of(model_file)
    if scene.arm_mirror != "ik" or not scene.arm_joints:
        return scene.twin_init_qpos if scene.reference_moved else None
    qa = [j.qpos_adr for j in scene.arm_joints]
    qpos = np.array(first_state[1:1 + scene.nq], dtype=np.float64)[None]
    qpos[0, qa] = scene.q_ref
    m = np.asarray(scene.tool_normal, dtype=np.float64)
    sol = solve_mirrored_arm(scene, qpos, np.zeros((1, scene.nv)), np.eye(3) - 2.0 * np.outer(m, m),
                             seed=np.asarray(first_state, dtype=np.float64)[1:][qa])
    return sol.q[0]


def hold_nullspace_posture(env, posture: np.ndarray | None) -> None:
    """Make the arm controller hold ``posture`` in its null space (its ``initial_joint``), without
    touching its first-step snapshot; nothing for None or a controller without a null space."""
    if posture is None:
        return
    ctrl = env.robots[0].controller
    if getattr(ctrl, "initial_joint", None) is not None and len(ctrl.initial_joint) == len(posture):
        ctrl.initial_joint = np.array(posture, dtype=np.float64)


def start_in_twin_world(env, model_file: str, first_state: np.ndarray, first_action) -> np.ndarray | None:
    """Start a twin's replay in its own world (see the module doc): the arm controller's
    snapshot taken with the arm at the twin of ``init_qpos`` and that posture held in its null
    space, the env then at ``first_state``. Returns the first action to step
    (``first_action``, the demo's ``mirrorgen_first_action``), or None (no such attribute, or the
    twin of ``init_qpos`` is ``init_qpos`` itself): then the replay is robomimic's."""
    from mirrorgen.validators.record import reset_to_state

    if first_action is None:
        return None
    posture = twin_nullspace_posture(model_file, first_state)
    if posture is None:
        return None
    scene = scene_of(model_file)
    x = np.array(first_state, dtype=np.float64)
    for j, q in zip(scene.arm_joints, posture):
        x[1 + j.qpos_adr], x[1 + scene.nq + j.qvel_adr] = q, 0.0
    reset_to_state(env, x)
    env.robots[0].controller.update(force=True)   # the snapshot; the next goal and substep use it
    reset_to_state(env, first_state)
    hold_nullspace_posture(env, posture)
    return np.asarray(first_action, dtype=np.float64)
