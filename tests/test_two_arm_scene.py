"""Two-arm scenes (mirrorgen.scene.two_arm) on robosuite 1.4.1's own TwoArmLift model
(two Pandas, ``single-arm-opposed``): the plane, the joint partners across both robots, and
mirrored states checked by forward kinematics of the compiled model."""
from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest

from mirrorgen.errors import MirrorgenError
from mirrorgen.scene.two_arm import TwoArmScene
from mirrorgen.validators.envs import env_args_for, make_env

pytestmark = pytest.mark.sim  # compiles robosuite's own TwoArmLift model


@pytest.fixture(scope="module")
def twoarm_xml() -> str:
    args = env_args_for("TwoArmLift", robots=("Panda", "Panda"), env_configuration="single-arm-opposed")
    env = make_env(args, render_cameras=False)
    env.reset()
    xml = env.sim.model.get_xml()
    env.close()
    return xml


@pytest.fixture(scope="module", params=["exchange", "sagittal"])
def scene(request, twoarm_xml) -> TwoArmScene:
    return TwoArmScene.from_xml(twoarm_xml, plane=request.param)


def _random_states(scene: TwoArmScene, n: int, seed: int = 0) -> np.ndarray:
    """Robot joints uniform in their ranges, the pot anywhere above the table in any orientation,
    random velocities."""
    m, rng = scene.model, np.random.default_rng(seed)
    x = np.zeros((n, scene.state_size))
    x[:, 0] = rng.uniform(0, 10, n)
    qpos, qvel = x[:, 1:1 + m.nq], x[:, 1 + m.nq:]
    qpos[:] = m.qpos0
    for p in scene.partners:
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, p.name)
        qpos[:, p.qpos_adr] = rng.uniform(*m.jnt_range[j], n)
    pot = scene.free_objects[0]
    qpos[:, pot.qpos_adr:pot.qpos_adr + 3] = rng.uniform([-0.2, -0.2, 0.85], [0.2, 0.2, 1.2], (n, 3))
    q = rng.normal(size=(n, 4))
    qpos[:, pot.qpos_adr + 3:pot.qpos_adr + 7] = q / np.linalg.norm(q, axis=1, keepdims=True)
    qvel[:] = rng.normal(size=qvel.shape)
    return x


def _partner_body(name: str, exchange: bool) -> str:
    """The source body whose reflection the twin's body ``name`` is: the other robot's same body
    under the exchange; the fingers swap sides."""
    if exchange:
        name = re.sub(r"^(robot|gripper|mount)([01])_", lambda mt: f"{mt[1]}{1 - int(mt[2])}_", name)
    swaps = {"leftfinger": "rightfinger", "rightfinger": "leftfinger",
             "finger_joint1_tip": "finger_joint2_tip", "finger_joint2_tip": "finger_joint1_tip"}
    for a, b in swaps.items():
        if name.endswith(a):
            return name[: -len(a)] + b
    return name


def _fk(model, state):
    d = mujoco.MjData(model)
    d.qpos[:] = state[1:1 + model.nq]
    mujoco.mj_kinematics(model, d)
    return d


def test_exchange_plane_is_y0_and_pairs_each_joint_with_the_other_robots(twoarm_xml):
    s = TwoArmScene.from_xml(twoarm_xml, plane="exchange")
    assert np.allclose(s.plane.normal, [0, 1, 0], atol=1e-12) and abs(s.plane.point[1]) < 1e-12
    assert s.exchange and s.robot_partner == (1, 0)
    by_name = {p.name: p for p in s.partners}
    assert len(by_name) == 18
    for i in (0, 1):
        arm = s.arms[i]
        for j, sign in zip(arm.arm_joints, arm.joint_signs):
            p = by_name[j.name]
            assert p.source == j.name.replace(f"robot{i}_", f"robot{1 - i}_") and p.sign == sign
        g = arm.gripper
        for name, partner, sign in zip(g.names, g.partner, g.signs):
            p = by_name[name]
            assert p.source == g.names[partner].replace(f"gripper{i}_", f"gripper{1 - i}_") and p.sign == sign
    assert s.warnings == ()  # the arena is symmetric about y = 0


def test_sagittal_plane_maps_each_arm_onto_itself(twoarm_xml):
    s = TwoArmScene.from_xml(twoarm_xml, plane="sagittal")
    assert np.allclose(np.abs(s.plane.normal), [1, 0, 0], atol=1e-12) and not s.exchange
    assert all(p.source.split("_")[0] == p.name.split("_")[0] for p in s.partners)
    assert any("walls" in w or "wall_" in w for w in s.warnings)  # the arena's walls are not symmetric about x = 0


def test_mirror_of_mirror_is_the_identity(scene):
    x = _random_states(scene, 64)
    y = scene.mirror_states(x)
    assert np.max(np.abs(y - x)) > 0.1  # the mirror changes the states
    assert np.max(np.abs(scene.mirror_states(y) - x)) < 1e-12


def test_every_robot_body_of_the_twin_lies_at_the_reflection_of_its_partner(scene):
    m = scene.model
    P = scene.plane
    robot = sorted(set(scene.arms[0].robot_body_ids) | set(scene.arms[1].robot_body_ids))
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in robot]
    partners = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, _partner_body(n, scene.exchange)) for n in names]
    flips = None
    worst_pos, worst_rot = np.zeros(len(robot)), 0.0
    for x in _random_states(scene, 24, seed=1):
        src, twin = _fk(m, x), _fk(m, scene.mirror_states(x))
        worst_pos = np.maximum(worst_pos, np.linalg.norm(twin.xpos[robot] - P.reflect_points(src.xpos[partners]),
                                                         axis=1))
        # R_twin = S R_src C_b with a constant reflection C_b per body
        c = np.einsum("bji,jk,bkl->bil", src.xmat[partners].reshape(-1, 3, 3), P.linear,
                      twin.xmat[robot].reshape(-1, 3, 3))
        flips = c if flips is None else flips
        worst_rot = max(worst_rot, float(np.max(np.abs(c - flips))))
    fingers = np.array(["finger" in n for n in names])
    assert worst_pos[~fingers].max() < 1e-9, worst_pos
    # robosuite's Panda hand is turned by a rounded quaternion (0.923785 0 0 -0.382911): at q_ref
    # its finger slides are 0.028 deg off the mirror normal, as in the single-arm map
    # (tests/test_scene_mirror_sim.py); the exchange adds nothing to it
    assert worst_pos[fingers].max() < 1e-4, worst_pos
    assert worst_rot < 1e-9, worst_rot
    assert np.allclose(np.linalg.det(flips), -1.0)
    # grip sites: twin gripper i at the reflection of its partner
    for x in _random_states(scene, 4, seed=2):
        src, twin = _fk(m, x), _fk(m, scene.mirror_states(x))
        for i in (0, 1):
            j = scene.robot_partner[i]
            a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"gripper{i}_grip_site")
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"gripper{j}_grip_site")
            assert np.linalg.norm(twin.site_xpos[a] - P.reflect_points(src.site_xpos[b])) < 1e-9


def test_the_twin_pot_keeps_its_handles_colours_where_the_reflection_puts_them(scene):
    """handle0 (green) of the twin at the reflection of the source's handle0: the pot's appearance
    is the mirror image's, and its pose is continuous over a demo."""
    m = scene.model
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"pot_handle{k}") for k in (0, 1)]
    x = _random_states(scene, 16, seed=3)
    x[:, 1 + scene.free_objects[0].qpos_adr + 3:][:, :4] = [np.cos(0.3), 0, 0, np.sin(0.3)]  # upright, yawed
    y = scene.mirror_states(x)
    for a, b in zip(x, y):
        src, twin = _fk(m, a), _fk(m, b)
        assert np.max(np.linalg.norm(twin.site_xpos[sites] - scene.plane.reflect_points(src.site_xpos[sites]),
                                     axis=1)) < 1e-9
    assert np.all(np.abs(y[:, 0] - x[:, 0]) == 0)


def test_bases_not_mirror_placed_are_refused_in_one_line(twoarm_xml):
    moved = re.sub(r'(<body name="robot1_base" pos=")([^"]*)"', r'\g<1>0.05 0.56 0.912"', twoarm_xml, count=1)
    assert moved != twoarm_xml
    with pytest.raises(MirrorgenError, match="has no partner across the plane") as e:
        TwoArmScene.from_xml(moved, plane="exchange")
    assert "\n" not in str(e.value)
    with pytest.raises(MirrorgenError, match="sagittal planes differ"):
        TwoArmScene.from_xml(moved, plane="sagittal")


def test_a_fixed_body_off_the_plane_is_refused(twoarm_xml):
    moved = re.sub(r'(<body name="table" pos=")([^"]*)"', r'\g<1>0 0.03 0.8"', twoarm_xml, count=1)
    assert moved != twoarm_xml
    with pytest.raises(MirrorgenError, match="fixed bodies not symmetric about the mirror plane: table"):
        TwoArmScene.from_xml(moved, plane="exchange")


def test_two_robot_actions_exchange_their_halves():
    from mirrorgen.geometry.actions import exchange_robot_actions, mirror_osc_pose_delta

    S = np.diag([1.0, -1.0, 1.0])
    a = np.arange(28, dtype=float).reshape(2, 14)
    out = exchange_robot_actions(a, (1, 0), lambda h: mirror_osc_pose_delta(h, S))
    assert np.array_equal(out[:, :7], mirror_osc_pose_delta(a[:, 7:], S))
    assert np.array_equal(out[:, 7:], mirror_osc_pose_delta(a[:, :7], S))
    same = exchange_robot_actions(a, (0, 1), lambda h: mirror_osc_pose_delta(h, S))
    assert np.array_equal(same[:, :7], mirror_osc_pose_delta(a[:, :7], S))
    back = exchange_robot_actions(out, (1, 0), lambda h: mirror_osc_pose_delta(h, S))
    assert np.array_equal(back, a)
    with pytest.raises(MirrorgenError, match="one D per robot"):
        exchange_robot_actions(a[:, :13], (1, 0), lambda h: h)
    with pytest.raises(MirrorgenError, match="robot_partner"):
        exchange_robot_actions(a, (0, 0), lambda h: h)
