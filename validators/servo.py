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
so the KEPT file of ``validate --replay`` with ``servo`` is an exact, executable twin.
"""
from __future__ import annotations

import mujoco
import numpy as np

from mirrorgen.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix

__all__ = ["site_poses", "servo_action"]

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
