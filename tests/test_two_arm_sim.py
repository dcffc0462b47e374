"""Two-arm twins in robosuite 1.4.1 (TwoArmLift, two Pandas, ``single-arm-opposed``): a scripted
motion of both arms towards the pot's handles, its states mirrored by
:class:`mirrorgen.scene.two_arm.TwoArmScene` and its actions by
:func:`mirrorgen.geometry.actions.exchange_robot_actions`, replayed in the simulator.

The replay answers what the OSC controller does with a rotated base (the bases are turned by
+-90 deg about z): its deltas are world-frame (``set_goal`` adds them to ``site_xpos``), so the
single-arm rule ``(S dp, -S dw)`` applies to each robot's half."""
from __future__ import annotations

import json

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
        env.sim.forward()  # positions of the state reached (a step leaves them one substep behind)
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


#: TwoArmLift's ``object-state``: (observable, width) in robosuite 1.4.1's order
TWO_ARM_LIFT_OBJECT = (("pot_pos", 3), ("pot_quat", 4), ("handle0_xpos", 3), ("handle1_xpos", 3),
                       ("gripper0_to_handle0", 3), ("gripper1_to_handle1", 3))


def test_every_low_dim_key_of_the_twin_is_what_robosuite_computes_from_its_states(env, source, scene):
    """mirror_two_arm_lowdim against robosuite's own observation of the twin's states: every key,
    every row, 1e-12, quaternions with robosuite's sign (no sign freedom); ``object``'s layout
    derived from the states (:func:`mirrorgen.scene.derived_layout.two_arm_candidates`)."""
    from mirrorgen.mirror.two_arm import mirror_two_arm_lowdim, object_normals
    from mirrorgen.scene.derived_layout import derive_layout, two_arm_candidates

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
    robots = sorted(set(scene.arms[0].robot_body_ids) | set(scene.arms[1].robot_body_ids))
    cands = two_arm_candidates(scene.model, robots, [a.grip_site for a in scene.arms], states, twin_states)
    layout = derive_layout("obs/object", obs["object"], cands, "TwoArmLift")
    assert [c.kind for c in layout.components] == ["world_position", "world_quat", "world_position",
                                                   "world_position", "world_displacement", "world_displacement"]
    assert [c.of for c in layout.components[4:]] == [("pot_handle0_pos", "robot0_eef_pos"),
                                                    ("pot_handle1_pos", "robot1_eef_pos")]
    got = mirror_two_arm_lowdim(obs, twin_states, scene, layout, object_normals(scene, states))
    want_rows = [_stored(_observation(env, s)) for s in twin_states]
    want = {k: np.array([r[k] for r in want_rows]) for k in want_rows[0]}
    assert set(got) == set(want)
    worst = {k: float(np.max(np.abs(got[k] - want[k]))) for k in want}
    print(f"\n{scene.plane_kind}: {len(want)} keys x {len(states)} rows, worst {max(worst.values()):.1e} "
          f"({max(worst, key=worst.get)})")
    assert max(worst.values()) < 1e-12, worst
    # the twin differs from the source where it should: robot0's keys come from robot1's under the exchange
    assert np.max(np.abs(got["robot0_eef_pos"] - obs["robot0_eef_pos"])) > 0.01


@pytest.fixture(scope="module")
def lowdim_file(env, source, tmp_path_factory):
    """The source motion written as robomimic writes a TwoArmLift low-dim file (2 demos: the motion
    and its first 30 steps)."""
    from mirrorgen.io.robomimic_writer import RobomimicWriter

    states, actions, _ = source
    _start(env, states[0])
    for a in actions:
        env.step(a)
    final = env.sim.get_state().flatten()
    every = np.concatenate([states, final[None]])
    rows = [_stored(_observation(env, s)) for s in every]
    path = tmp_path_factory.mktemp("twoarm") / "twoarmlift_lowdim.hdf5"
    args = env_args_for("TwoArmLift", robots=("Panda", "Panda"), env_configuration="single-arm-opposed")
    with RobomimicWriter(path, args) as w:
        for n in (len(actions), 30):
            obs = {k: np.array([r[k] for r in rows[:n]]) for k in rows[0]}
            next_obs = {k: np.array([r[k] for r in rows[1:n + 1]]) for k in rows[0]}
            w.write_demo(None, actions=actions[:n], states=states[:n], obs=obs, next_obs=next_obs,
                         model_file=env.model_xml)
        w.write_train_valid_masks(val_ratio=0.5)
    return path


def test_mirror_writes_a_two_arm_lowdim_twin_that_robosuite_confirms(env, lowdim_file, tmp_path):
    """``mirror`` on a TwoArmLift low-dim file: the arms' shared sagittal plane (no images); every
    obs/ and next_obs/ key of the twin is robosuite's own observation of the twin's states (1e-12,
    quaternion signs included, next_obs' last row continuous), and the twin's actions replayed
    from its first state reproduce its states."""
    import h5py

    from mirrorgen.commands.twin import mirror_file

    out = tmp_path / "twin.hdf5"
    summary = mirror_file(lowdim_file, out, progress=False)
    assert summary["demos"] == 2
    with h5py.File(out) as f, h5py.File(lowdim_file) as src:
        prov = json.loads(f["data"].attrs["mirrorgen"])
        assert prov["two_arm"]["kind"] == "sagittal" and not prov["two_arm"]["exchanges_arms"]
        for name in ("demo_0", "demo_1"):
            g, s = f[f"data/{name}"], src[f"data/{name}"]
            assert set(g.keys()) == set(s.keys()) and set(g["obs"].keys()) == set(s["obs"].keys())
            states = g["states"][()]
            worst = 0.0
            for t, st in enumerate(states):
                want = _stored(_observation(env, st))
                for k, v in want.items():
                    worst = max(worst, float(np.max(np.abs(g[f"obs/{k}"][t] - v))))
                    if t > 0:
                        worst = max(worst, float(np.max(np.abs(g[f"next_obs/{k}"][t - 1] - v))))
            assert worst < 1e-12, worst
            q = g["next_obs/robot0_eef_quat"][()]
            assert float(q[-1] @ q[-2]) > 0
            _, tracked = _play(env, states[0], g["actions"][()])
            reached = [_tracked_at(env, st) for st in states[1:]]
            assert np.max(np.abs(tracked[:-1] - np.array(reached))) < 1e-5
            assert np.array_equal(g["rewards"][()], s["rewards"][()])


def _tracked_at(env, state) -> np.ndarray:
    reset_to_state(env, state)
    return _tracked(env)


def test_inspect_shows_the_plane_and_that_it_maps_each_arm_onto_itself(lowdim_file):
    from mirrorgen.commands.inspect import inspect_dataset

    info = inspect_dataset(lowdim_file)
    assert info["would_mirror"], info["problems"]
    scene = info["scene"]
    assert scene["two_arm"]["kind"] == "sagittal" and scene["two_arm"]["exchanges_arms"] is False
    assert np.allclose(np.abs(scene["plane"]["normal"]), [1, 0, 0])
    assert scene["two_arm"]["joint_partners"]["robot0_joint1"] == ["robot0_joint1", -1]
    roles = {k["path"]: k["role"] for k in info["keys"]}
    assert roles["obs/robot1_eef_pos"] == "two_arm" and roles["rewards"] == "unchanged"


CAMERAS = ("agentview", "robot0_eye_in_hand", "robot1_eye_in_hand")


def _rendered(env, state) -> dict[str, np.ndarray]:
    """The low-dim keys a file stores and every camera's image (upright, as robomimic stores them)."""
    reset_to_state(env, state)
    raw = env._get_observations(force_update=True)
    out = _stored({k: np.array(v, dtype=np.float64) for k, v in raw.items() if not k.endswith("_image")})
    out.update({f"{c}_image": np.ascontiguousarray(raw[f"{c}_image"][::-1]).astype(np.uint8) for c in CAMERAS})
    return out


@pytest.fixture(scope="module")
def image_file(source, tmp_path_factory):
    """The source motion's first 20 steps recorded with agentview and both eye-in-hand cameras (84 x 84),
    in an env of its own that renders, on the same model_file."""
    from mirrorgen.io.robomimic_writer import RobomimicWriter

    states, actions, _ = source
    n = 20
    args = env_args_for("TwoArmLift", cameras=CAMERAS, robots=("Panda", "Panda"),
                        env_configuration="single-arm-opposed")
    env = make_env(args, render_cameras=True, hard_reset=False)
    env.reset()
    xml = env.sim.model.get_xml()
    load_model_xml(env, xml)
    _start(env, states[0])
    every = [states[0]]
    for a in actions[:n]:
        env.step(a)
        env.sim.forward()
        every.append(env.sim.get_state().flatten())
    rows = [_rendered(env, s) for s in every]
    path = tmp_path_factory.mktemp("twoarm_img") / "twoarmlift_images.hdf5"
    with RobomimicWriter(path, args) as w:
        obs = {k: np.array([r[k] for r in rows[:n]]) for k in rows[0]}
        next_obs = {k: np.array([r[k] for r in rows[1:]]) for k in rows[0]}
        w.write_demo(None, actions=actions[:n], states=np.array(every[:n]), obs=obs, next_obs=next_obs, model_file=xml)
    yield path, env
    env.close()


def test_a_file_with_images_mirrors_across_the_image_flip_and_exchanges_the_arms(image_file, tmp_path):
    """agentview's image flip is the plane y = 0, which exchanges the arms: the twin's robot0 is the
    reflection of robot1 (low-dim keys robosuite's own at the twin's states), every camera is
    flipped, the eye-in-hand cameras exchanged; the twin's own renders look like the flipped images
    (the pot's handles keep their colours)."""
    import h5py

    from mirrorgen.commands.twin import mirror_file

    path, env = image_file
    out = tmp_path / "twin.hdf5"
    mirror_file(path, out, progress=False)
    with h5py.File(out) as f, h5py.File(path) as src:
        prov = json.loads(f["data"].attrs["mirrorgen"])
        assert prov["two_arm"]["kind"] == "exchange" and prov["two_arm"]["exchanges_arms"]
        assert prov["camera_check"]["status"] == "agrees", prov["camera_check"]
        assert np.allclose(prov["plane"]["normal"], [0, 1, 0])
        g, s = f["data/demo_0"], src["data/demo_0"]
        assert np.array_equal(g["obs/robot0_eye_in_hand_image"][()], s["obs/robot1_eye_in_hand_image"][()][:, :, ::-1])
        assert np.array_equal(g["obs/agentview_image"][()], s["obs/agentview_image"][()][:, :, ::-1])
        worst, close, far, per_cam = 0.0, [], [], {}
        for t, st in enumerate(g["states"][()]):
            want = _rendered(env, st)
            for k, v in want.items():
                if k.endswith("_image"):
                    twin = g[f"obs/{k}"][t].astype(float)
                    close.append(np.abs(twin - v).mean())                  # the twin's own render
                    per_cam.setdefault(k, []).append(close[-1])
                    far.append(np.abs(s[f"obs/{k}"][t].astype(float) - v).mean())  # the unflipped source
                else:
                    worst = max(worst, float(np.max(np.abs(g[f"obs/{k}"][t] - v))))
        print(f"\nexchange with images: low-dim worst {worst:.1e}; twin images vs the twin's own renders: mean |d| "
              f"{np.mean(close):.2f} (max {np.max(close):.2f}) of 255; unflipped source vs them: {np.mean(far):.2f}; per camera "
              + ", ".join(f"{k} {np.mean(v):.2f}" for k, v in per_cam.items()))
        assert worst < 1e-12
        assert np.max(close) < 0.25 * np.mean(far)


def test_validate_checks_a_two_arm_twin(lowdim_file, tmp_path):
    """``mirror -q`` of the low-dim file says nothing (its plane is not agentview's flip, but it
    flips no image); ``validate --source`` re-mirrors the source with the twin's own plane (the
    scene's, not a ``--normal``) and passes every check (``validate --replay`` of two-arm twins:
    tests/test_mimicgen_tasks.py)."""
    import subprocess
    import sys

    out = tmp_path / "twin.hdf5"
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "mirror", str(lowdim_file), str(out), "-q"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "validate", str(out), "--source", str(lowdim_file),
                        "--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    checks = json.loads(r.stdout)["checks"]
    assert {"provenance", "kinematics", "source_digest", "relations"} <= set(checks)
    assert all(c["failed"] == 0 and c["passed"] > 0 for c in checks.values()), checks
