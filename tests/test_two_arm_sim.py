"""Two-arm twins in robosuite 1.4.1 (TwoArmLift, two Pandas, ``single-arm-opposed``): a scripted
motion of both arms towards the pot's handles, its states mirrored by
:class:`mirrorgen.scene.two_arm.TwoArmScene` and its actions by
:func:`mirrorgen.geometry.actions.exchange_robot_actions`, replayed in the simulator.

The replay answers what the OSC controller does with a rotated base (the bases are turned by
+-90 deg about z): its deltas are world-frame (``set_goal`` adds them to ``site_xpos``), so the
single-arm rule ``(S dp, -S dw)`` applies to each robot's half."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mirrorgen.geometry.actions import exchange_robot_actions, mirror_osc_pose_delta
from mirrorgen.scene.two_arm import TwoArmScene
from mirrorgen.validators.envs import env_args_for, make_env
from mirrorgen.validators.record import load_model_xml, reset_to_state

pytestmark = pytest.mark.sim

STEPS = 50
SITES = ("gripper0_grip_site", "gripper1_grip_site")


@pytest.fixture(scope="module")
def env():
    args = env_args_for("TwoArmLift", robots=("Panda", "Panda"), env_configuration="single-arm-opposed")
    e = make_env(args, render_cameras=False, hard_reset=False)
    np.random.seed(0)  # robosuite places the pot with numpy's global generator
    e.reset()
    e.model_xml = e.sim.model.get_xml()  # before anything else compiles (mj_saveLastXML saves the last model)
    e.state0 = e.sim.get_state().flatten()  # the pot where the reset placed it
    load_model_xml(e, e.model_xml)  # the env runs on model_file as a file stores it (6-digit numbers), as replays do
    yield e
    e.close()


@pytest.fixture(scope="module", params=["exchange", "sagittal"])
def scene(request, env) -> TwoArmScene:
    return TwoArmScene.from_xml(env.model_xml, plane=request.param)


def _tracked(env) -> np.ndarray:
    """World positions of both grip sites and the pot (3, 3)."""
    d, m = env.sim.data, env.sim.model
    pot = m.body_name2id("pot_root")
    return np.array([d.site_xpos[m.site_name2id(s)] for s in SITES] + [d.body_xpos[pot]])


def _observation(env, state) -> dict[str, np.ndarray]:
    """Every observable robosuite computes at ``state`` (the TwoArmLift keys: robot0_*, robot1_*,
    the pot's and the handles')."""
    reset_to_state(env, state)
    return {k: np.array(v, dtype=np.float64) for k, v in env._get_observations(force_update=True).items()}


def _start(env, state0) -> None:
    """The env at ``state0`` with each robot's controller started there, as a fresh replay's: the
    OSC goal at the current pose (a zero rotation delta keeps the goal orientation, which would
    otherwise be the previous run's), the Panda gripper's command open."""
    reset_to_state(env, state0)
    for r in env.robots:
        r.controller.update(force=True)
        r.controller.reset_goal()
        r.gripper.current_action = np.zeros_like(r.gripper.current_action)


def _play(env, state0, actions):
    """Step ``actions`` from ``state0``: states before each action, and the tracked points after it."""
    _start(env, state0)
    states, tracked = [], []
    for a in actions:
        states.append(env.sim.get_state().flatten())
        env.step(a)
        tracked.append(_tracked(env))
    return np.array(states), np.array(tracked)


@pytest.fixture(scope="module")
def source(env):
    """A scripted reach: each gripper i moves to 6 cm above handle i and turns a little about z,
    both open, without touching anything (an asymmetric motion: the arms start differently)."""
    rng = np.random.default_rng(0)
    state0 = env.state0
    _start(env, state0)
    actions = []
    m, d = env.sim.model, env.sim.data
    for t in range(STEPS):
        a = []
        for i in (0, 1):
            target = d.site_xpos[m.site_name2id(f"pot_handle{i}")] + [0.0, 0.0, 0.06]
            dp = np.clip(4.0 * (target - d.site_xpos[m.site_name2id(SITES[i])]), -0.5, 0.5)
            a += [*dp, 0.0, 0.0, 0.3 if i == 0 else -0.2, -1.0]
        a = np.array(a) + np.r_[rng.normal(0, 0.05, 6), 0, rng.normal(0, 0.05, 6), 0]
        actions.append(a)
        env.step(a)
    actions = np.array(actions)
    states, tracked = _play(env, state0, actions)
    return states, actions, tracked


def test_twin_replay_follows_the_reflection(env, source, scene):
    states, actions, tracked = source
    kind = scene.plane_kind
    S = scene.plane.linear
    twin_states = scene.mirror_states(states)
    twin_actions = exchange_robot_actions(actions, scene.robot_partner, lambda h: mirror_osc_pose_delta(h, S))
    _, twin_tracked = _play(env, twin_states[0], twin_actions)
    # twin gripper i follows the reflection of source gripper robot_partner[i]; the pot stays put
    order = list(scene.robot_partner) + [2]
    want = scene.plane.reflect_points(tracked[:, order])
    err = np.linalg.norm(twin_tracked - want, axis=-1)
    moved = np.linalg.norm(tracked[-1, :2] - tracked[0, :2], axis=-1)
    print(f"\n{kind}: grippers moved {np.round(moved * 1000, 1).tolist()} mm; twin off the reflection: grip sites "
          f"{err[:, :2].max() * 1000:.4f} mm, pot {err[:, 2].max() * 1000:.4f} mm over {STEPS} steps")
    assert moved.min() > 0.05
    # no contact in this motion: the brief's limit is 1 mm; the replay is exact to float rounding
    assert err.max() < 1e-5, err.max()


def _quat_rel_sign(a_xyzw, b_xyzw) -> np.ndarray:
    return np.sign(np.sum(a_xyzw * b_xyzw, axis=-1))


def test_robot_observations_of_the_twin_are_the_partners_mirrored(env, source, scene):
    """What robosuite computes from the twin's own states: robot i's keys are the mirror of
    robot ``robot_partner[i]``'s (joint map with the partners' signs, grip site reflected, hand
    orientation ``S R C`` with one constant ``C`` and one sign), the pot's keys reflected."""
    states, _, _ = source
    P = scene.plane
    src = [_observation(env, s) for s in states[::5]]
    twin = [_observation(env, s) for s in scene.mirror_states(states[::5])]
    by_name = {p.name: p for p in scene.partners}
    for i in (0, 1):
        j = scene.robot_partner[i]
        arm = scene.arms[i]
        signs = np.array([by_name[a.name].sign for a in arm.arm_joints])
        q_ref = np.asarray(arm.q_ref)
        g = arm.gripper
        for o, t in zip(src, twin):
            assert np.max(np.abs(t[f"robot{i}_eef_pos"] - P.reflect_points(o[f"robot{j}_eef_pos"]))) < 1e-12
            jp = q_ref + signs * (o[f"robot{j}_joint_pos"] - q_ref)
            assert np.max(np.abs(t[f"robot{i}_joint_pos"] - jp)) < 1e-12
            assert np.max(np.abs(t[f"robot{i}_joint_pos_cos"] - np.cos(jp))) < 1e-12
            assert np.max(np.abs(t[f"robot{i}_joint_pos_sin"] - np.sin(jp))) < 1e-12
            assert np.max(np.abs(t[f"robot{i}_joint_vel"] - signs * o[f"robot{j}_joint_vel"])) < 1e-12
            # the gripper joint partners across the robots: robot i's fingers from robot j's, swapped
            gq = np.array(g.signs) * o[f"robot{j}_gripper_qpos"][list(g.partner)]
            assert np.max(np.abs(t[f"robot{i}_gripper_qpos"] - gq)) < 1e-12
            gv = np.array(g.signs) * o[f"robot{j}_gripper_qvel"][list(g.partner)]
            assert np.max(np.abs(t[f"robot{i}_gripper_qvel"] - gv)) < 1e-12
        # hand orientation: R_twin = S R_src C with one constant C, quaternion sign constant
        from mirrorgen.geometry.rotations import quat_xyzw_to_matrix
        rs = quat_xyzw_to_matrix(np.array([o[f"robot{j}_eef_quat"] for o in src]))
        rt = quat_xyzw_to_matrix(np.array([t[f"robot{i}_eef_quat"] for t in twin]))
        c = np.einsum("tji,jk,tkl->til", rs, P.linear, rt)
        assert np.max(np.abs(c - c[0])) < 1e-6 and abs(np.linalg.det(c[0]) + 1) < 1e-6
    for o, t in zip(src, twin):
        assert np.max(np.abs(t["pot_pos"] - P.reflect_points(o["pot_pos"]))) < 1e-12
        for k in (0, 1):  # the handles keep their colours: handle k at the reflection of handle k
            assert np.max(np.abs(t[f"handle{k}_xpos"] - P.reflect_points(o[f"handle{k}_xpos"]))) < 1e-12
        for i in (0, 1):  # gripper i to handle i of the twin: reflection of handle i minus partner's grip site
            j = scene.robot_partner[i]
            want = P.reflect_vectors(o[f"handle{i}_xpos"] - o[f"robot{j}_eef_pos"])
            assert np.max(np.abs(t[f"gripper{i}_to_handle{i}"] - want)) < 1e-12


#: what a robomimic low-dim file of TwoArmLift stores under obs/ (robot keys, and object-state as "object")
ROBOT_KEYS = ("eef_pos", "eef_quat", "joint_pos", "joint_pos_cos", "joint_pos_sin", "joint_vel", "gripper_qpos",
              "gripper_qvel")


def _stored(raw: dict) -> dict[str, np.ndarray]:
    out = {f"robot{i}_{k}": raw[f"robot{i}_{k}"] for i in (0, 1) for k in ROBOT_KEYS}
    out["object"] = raw["object-state"]
    return out


def test_every_low_dim_key_of_the_twin_is_what_robosuite_computes_from_its_states(env, source, scene):
    """mirror_two_arm_lowdim against robosuite's own observation of the twin's states: every key,
    every row, 1e-12, quaternions with robosuite's sign (no sign freedom)."""
    from mirrorgen.mirror.two_arm import TWO_ARM_LIFT_OBJECT, mirror_two_arm_lowdim

    states, _, _ = source
    raw0 = _observation(env, states[0])
    at = 0
    for name, w in TWO_ARM_LIFT_OBJECT:  # the object-state layout is robosuite's
        assert np.array_equal(raw0["object-state"][at:at + w], raw0[name])
        at += w
    assert at == len(raw0["object-state"])
    rows = [_stored(_observation(env, s)) for s in states]
    obs = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    twin_states = scene.mirror_states(states)
    got = mirror_two_arm_lowdim(obs, twin_states, scene)
    want_rows = [_stored(_observation(env, s)) for s in twin_states]
    want = {k: np.array([r[k] for r in want_rows]) for k in want_rows[0]}
    assert set(got) == set(want)
    worst = {k: float(np.max(np.abs(got[k] - want[k]))) for k in want}
    print(f"\n{scene.plane_kind}: {len(want)} keys x {len(states)} rows, worst {max(worst.values()):.1e} "
          f"({max(worst, key=worst.get)})")
    assert max(worst.values()) < 1e-12, worst
    # the twin differs from the source where it should: robot0's keys come from robot1's under the exchange
    assert np.max(np.abs(got["robot0_eef_pos"] - obs["robot0_eef_pos"])) > 0.01
