"""Physical facts the geometry core rests on, measured in robosuite 1.4.1 (Lift, Panda, OSC_POSE).

The mirrored run starts from the joint-mirrored start state (the arm mapped about the Panda's
nominal symmetric configuration, its ``init_qpos``), and steps the mirrored delta actions. The
original run starts from robosuite's noisy reset. Physics then predicts, about world y = 0:

* end-effector (grip site) path reflected:            p*_t = P p_t
* hand orientation (``robot0_eef_quat``):             R*_t = S R_t diag(1, -1, 1)
* joints by the joint map with signs from the axes:  q*_t = q_ref + s (q_t - q_ref)

Errors are printed in millimetres / degrees / radians (pytest -s shows them).
"""
from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.sim
suite = pytest.importorskip("robosuite")

from mirrorgen.geometry.actions import mirror_osc_pose_delta  # noqa: E402
from mirrorgen.geometry.joints import joint_mirror_signs, mirror_joint_positions, mirror_parallel_gripper  # noqa: E402
from mirrorgen.geometry.reflection import Plane  # noqa: E402
from mirrorgen.geometry.rotations import quat_xyzw_to_matrix, rotation_angle_deg  # noqa: E402

PANDA_S = np.array([-1, 1, -1, 1, -1, 1, -1])
STEPS = 60


@pytest.fixture(scope="module")
def lift_env():
    from robosuite.controllers import load_controller_config

    env = suite.make(
        "Lift", robots="Panda", controller_configs=load_controller_config(default_controller="OSC_POSE"),
        has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False, ignore_done=True,
        control_freq=20,
    )
    yield env
    env.close()


def _arm(env):
    robot = env.robots[0]
    return np.asarray(robot._ref_joint_pos_indexes), np.asarray(robot._ref_joint_vel_indexes), robot


def _play(env, state, actions):
    env.sim.set_state_from_flattened(state)
    env.sim.forward()
    qpos_idx, _, robot = _arm(env)
    # OSC's nullspace term pulls the arm toward the joints it saw at reset; a replay must
    # start it from the demo's own start joints, or the two runs are pulled differently.
    robot.controller.update_initial_joints(state[1 + qpos_idx])
    site = env.sim.model.site_name2id("gripper0_grip_site")
    pos, quat, q = [], [], []
    for a in actions:
        obs, _, _, _ = env.step(a)
        pos.append(env.sim.data.site_xpos[site].copy())
        quat.append(obs["robot0_eef_quat"])
        q.append(env.sim.data.qpos[qpos_idx].copy())
    return np.array(pos), np.array(quat), np.array(q)


def _joint_axes(env):
    qpos_idx, _, robot = _arm(env)
    jids = [env.sim.model.joint_name2id(n) for n in robot.robot_joints]
    return np.array([env.sim.data.xaxis[j] for j in jids])


def test_panda_joint_signs_from_axes(lift_env):
    env = lift_env
    qpos_idx, _, robot = _arm(env)
    env.reset()
    env.sim.data.qpos[qpos_idx] = robot.init_qpos
    env.sim.forward()
    signs = joint_mirror_signs(_joint_axes(env), Plane.world_y().normal)
    np.testing.assert_array_equal(signs, PANDA_S)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mirrored_actions_from_mirrored_start_follow_reflected_path(lift_env, seed):
    env = lift_env
    plane = Plane.world_y()
    S = plane.linear
    np.random.seed(seed)
    env.reset()
    qpos_idx, qvel_idx, robot = _arm(env)
    start = env.sim.get_state().flatten()
    q_ref = np.asarray(robot.init_qpos)

    # Mirror the start state: arm by the joint map, fingers swapped, everything at rest.
    nq = env.sim.model.nq
    mirrored = start.copy()
    mirrored[1 + qpos_idx] = mirror_joint_positions(start[1 + qpos_idx], q_ref, PANDA_S)
    fingers = np.asarray(robot._ref_gripper_joint_pos_indexes)
    mirrored[1 + fingers] = mirror_parallel_gripper(start[1 + fingers])
    mirrored[1 + nq:] = 0.0
    start[1 + nq:] = 0.0

    rng = np.random.default_rng(seed)
    actions = rng.uniform(-0.5, 0.5, (STEPS, 7))
    actions[:, 6] = -1.0
    p, quat, q = _play(env, start, actions)
    pm, quatm, qm = _play(env, mirrored, mirror_osc_pose_delta(actions, S))

    pos_err_mm = np.linalg.norm(pm - plane.reflect_points(p), axis=1).max() * 1000
    predicted = S @ quat_xyzw_to_matrix(quat) @ np.diag([1.0, -1.0, 1.0])
    rot_err_deg = rotation_angle_deg(quat_xyzw_to_matrix(quatm), predicted).max()
    joint_err = np.abs(qm - mirror_joint_positions(q, q_ref, PANDA_S)).max()
    print(f"\nseed {seed}: eef path {pos_err_mm:.3f} mm, hand orientation {rot_err_deg:.3f} deg, "
          f"joints {joint_err:.4f} rad over {STEPS} steps")
    assert pos_err_mm < 0.8
    assert rot_err_deg < 0.5
    assert joint_err < 0.01


def test_noise_free_start_is_a_fixed_point(lift_env):
    """From the nominal start (no joint noise) the same state is its own mirror."""
    env = lift_env
    env.reset()
    qpos_idx, _, robot = _arm(env)
    env.sim.data.qpos[qpos_idx] = robot.init_qpos
    env.sim.data.qvel[:] = 0.0
    env.sim.forward()
    start = env.sim.get_state().flatten()
    plane_start = Plane.from_normal_point([0, 1, 0], env.sim.data.site_xpos[env.sim.model.site_name2id("gripper0_grip_site")])
    rng = np.random.default_rng(7)
    actions = rng.uniform(-0.5, 0.5, (STEPS, 7))
    actions[:, 6] = -1.0
    p, quat, _ = _play(env, start, actions)
    pm, quatm, _ = _play(env, start, mirror_osc_pose_delta(actions, plane_start.linear))
    pos_err_mm = np.linalg.norm(pm - plane_start.reflect_points(p), axis=1).max() * 1000
    predicted = plane_start.linear @ quat_xyzw_to_matrix(quat) @ np.diag([1.0, -1.0, 1.0])
    rot_err_deg = rotation_angle_deg(quat_xyzw_to_matrix(quatm), predicted).max()
    print(f"\nnoise-free start: eef path {pos_err_mm:.3f} mm, hand orientation {rot_err_deg:.3f} deg")
    assert pos_err_mm < 0.8
    assert rot_err_deg < 0.5


def test_same_noisy_start_is_only_approximately_a_fixed_point(lift_env):
    """Why the twin mirrors the start state: replaying mirrored actions from the *same* noisy
    start (plane through the start position) is only approximate, because robosuite's joint
    noise moves the start orientation off its own mirror. Measured: a few mm, ~0.1 in R
    entries, ~0.05 rad, against ~0.1 mm from the mirrored start (test above)."""
    env = lift_env
    np.random.seed(3)
    env.reset()
    start = env.sim.get_state().flatten()
    start[1 + env.sim.model.nq:] = 0.0
    qpos_idx, _, robot = _arm(env)
    env.sim.set_state_from_flattened(start)
    env.sim.forward()
    plane = Plane.from_normal_point([0, 1, 0], env.sim.data.site_xpos[env.sim.model.site_name2id("gripper0_grip_site")])
    rng = np.random.default_rng(3)
    actions = rng.uniform(-0.5, 0.5, (STEPS, 7))
    actions[:, 6] = -1.0
    p, quat, q = _play(env, start, actions)
    pm, quatm, qm = _play(env, start, mirror_osc_pose_delta(actions, plane.linear))
    q0 = start[1 + qpos_idx]
    pos_err_mm = np.linalg.norm(pm - plane.reflect_points(p), axis=1).max() * 1000
    predicted = plane.linear @ quat_xyzw_to_matrix(quat) @ np.diag([1.0, -1.0, 1.0])
    rot_err = np.abs(quat_xyzw_to_matrix(quatm) - predicted).max()
    joint_err = np.abs(qm - mirror_joint_positions(q, q0, PANDA_S)).max()
    print(f"\nsame noisy start: eef path {pos_err_mm:.3f} mm, R entries {rot_err:.4f}, joints {joint_err:.4f} rad")
    assert 0.8 < pos_err_mm < 20.0
    assert rot_err < 0.2
    assert joint_err < 0.1
