"""Scene mirroring on robosuite 1.4.1 scenes (marked ``sim``): parse them, check the mirrored
state physically in MuJoCo (built from the mirrored XML), and replay one-sided demonstrations
mirrored in robosuite (``pytest -s`` prints the numbers). The toy-scene unit tests are in
test_scene_mirror.py.
"""
from __future__ import annotations

import json
import os
import time

import mujoco
import numpy as np
import pytest

from mirrorgen.geometry.actions import mirror_osc_pose_delta
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.states import mirror_limit_slack, mirror_model_xml, mirror_states

PANDA_S = [-1, 1, -1, 1, -1, 1, -1]


# ---------------------------------------------------------------------------------------
# robosuite scenes
# ---------------------------------------------------------------------------------------

TASKS = ("Lift", "Stack", "NutAssemblySquare")
OWN_DEMOS = int(os.environ.get("MIRRORGEN_TEST_OWN_DEMOS", "5"))


def _suite():
    os.environ.setdefault("MUJOCO_GL", "egl")
    pytest.importorskip("robosuite")
    from mirrorgen.validators.envs import import_robosuite
    return import_robosuite()


def _make_env(task: str, env_kwargs: dict | None = None):
    suite = _suite()
    from robosuite.controllers import load_controller_config
    kw = dict(robots="Panda", controller_configs=load_controller_config(default_controller="OSC_POSE"),
              has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False, ignore_done=True,
              control_freq=20, use_object_obs=True, reward_shaping=False)
    if env_kwargs:
        kw.update({k: v for k, v in env_kwargs.items() if k not in ("camera_names",)})
        kw.update(has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False)
    return suite.make(task, **kw)


@pytest.fixture(scope="module")
def envs():
    made = {}

    def get(task, env_kwargs=None):
        key = (task, json.dumps(env_kwargs, sort_keys=True, default=str))
        if key not in made:
            made[key] = _make_env(task, env_kwargs)
        return made[key]

    yield get
    for env in made.values():
        env.close()


@pytest.fixture(scope="module")
def xmls(envs):
    out = {}
    for task in TASKS:
        env = envs(task)
        env.reset()
        out[task] = env.sim.model.get_xml()
    return out


@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_parse_robosuite_scene(xmls, task):
    import re

    # the recording machine's asset paths need not exist here
    xml = re.sub(r'file="[^"]*/robosuite/', 'file="/nonexistent/other-machine/robosuite/', xmls[task])
    assert xml != xmls[task]
    sc = SceneModel.from_xml(xml)
    assert sc.robot_name == "Panda"
    np.testing.assert_allclose(sc.q_ref, [0, np.pi / 16, 0, -np.pi / 2 - np.pi / 3, 0, np.pi - 0.2, np.pi / 4])
    np.testing.assert_array_equal(sc.joint_signs, PANDA_S)
    assert sc.arm_joint_names == tuple(f"robot0_joint{i}" for i in range(1, 8))
    assert sc.gripper.names == ("gripper0_finger_joint1", "gripper0_finger_joint2") and sc.gripper.k == -1
    np.testing.assert_allclose(sc.plane.normal, [0, 1, 0], atol=1e-12)
    assert abs(sc.plane.point[1]) < 1e-12
    assert not sc.uncovered and not sc.chiral_objects
    # Panda joint 7: range +-2.8973 about q_ref = pi/4 is not mirror-symmetric
    assert sc.asymmetric_limits == ("robot0_joint7",)
    assert len(sc.warnings) == 1 and "robot0_joint7" in sc.warnings[0]
    np.testing.assert_allclose(sc.arm_joints[6].safe_range, (np.pi / 2 - 2.8973, 2.8973))
    assert "table" in sc.symmetric_bodies
    objs = {o.body: o for o in sc.free_objects}
    expect = {"Lift": {"cube_main"}, "Stack": {"cubeA_main", "cubeB_main"},
              "NutAssemblySquare": {"SquareNut_main", "RoundNut_main"}}[task]
    assert set(objs) == expect
    axes = {b: {"xyz"[int(np.argmax(np.abs(a)))] for a in o.symmetry_axes} for b, o in objs.items()}
    if task == "NutAssemblySquare":
        # handle along the nut's local x: mirror symmetric across local y and z only
        assert axes == {"SquareNut_main": {"y", "z"}, "RoundNut_main": {"y", "z"}}
        assert len(objs["SquareNut_main"].geoms) == 10        # 5 collision + 5 visual boxes
        assert {b.body for b in sc.fixed_bodies} == {"peg1", "peg2"}
        assert not sc.chiral_fixed_bodies
    else:
        assert all(v == {"x", "y", "z"} for v in axes.values())
        assert not sc.fixed_bodies
    chk = sc.check_robot_symmetry(n_samples=16)
    tilt_deg = np.degrees(np.arctan2(np.linalg.norm(sc.tool_normal[1:]), abs(sc.tool_normal[0])))
    print(f"\n{task}: {sc.summary()}\n  robot mirror check: bodies {chk.max_body_pos_err * 1e3:.4f} mm, "
          f"grip site {chk.max_site_pos_err * 1e3:.2e} mm / {chk.max_site_rot_err_deg:.1e} deg; "
          f"grip-site x axis vs mirror normal at q_ref {tilt_deg:.4f} deg")
    assert chk.max_site_pos_err < 1e-9 and chk.max_site_rot_err_deg < 1e-4
    assert chk.max_body_pos_err < 1e-4   # fingers slide 0.028 deg off the normal at init_qpos
    assert tilt_deg < 0.05


def _site_pose(m, d, name):
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
    return d.site_xpos[i].copy(), d.site_xmat[i].reshape(3, 3).copy()


def _body_geoms_world(m, d, body_names):
    out = []
    for g in range(m.ngeom):
        b = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
        if b in body_names:
            out.append((g, d.geom_xpos[g].copy(), d.geom_xmat[g].reshape(3, 3).copy()))
    return out


def _geom_points(m, geoms):
    """World points standing for each geom: box corners, else the centre +- the geom z axis."""
    pts = []
    for g, p, r in geoms:
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            c = np.array([[a, b, e] for a in (-1, 1) for b in (-1, 1) for e in (-1, 1)]) * m.geom_size[g]
            pts.append(p + c @ r.T)
        else:
            pts.append(np.array([p, p + 0.01 * r[:, 2], p - 0.01 * r[:, 2]]))
    return np.concatenate(pts)


def _set_err(a, b):
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return max(d.min(axis=1).max(), d.min(axis=0).max())


def _reset_states(env, n, seed):
    """n start states after env.reset(), with random arm/finger offsets and object velocities."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        env.reset()
        sim = env.sim          # a hard reset rebuilds the sim
        x = sim.get_state().flatten()
        robot = env.robots[0]
        qa = 1 + np.asarray(robot._ref_joint_pos_indexes)
        x[qa] += rng.normal(0, 0.3, len(qa))
        ga = 1 + np.asarray(robot._ref_gripper_joint_pos_indexes)
        x[ga] = [rng.uniform(0, 0.04), rng.uniform(-0.04, 0)]
        x[1 + sim.model.nq:] = rng.normal(0, 0.5, sim.model.nv)
        out.append(x)
    return np.array(out)


@pytest.mark.sim
@pytest.mark.parametrize("task", TASKS)
def test_mirrored_state_is_physical_mirror(envs, xmls, task):
    """Set the mirrored state in the mirrored model: the grip site, fingers and every object's
    geoms are the reflection of the original; body velocities mirror too."""
    env = envs(task)
    xml = xmls[task]
    sc = SceneModel.from_xml(xml)
    plane, S = sc.plane, sc.plane.linear
    mxml = mirror_model_xml(xml, sc)
    states = _reset_states(env, 6, seed=11)
    mstates = mirror_states(states, sc)
    assert np.abs(mirror_states(mstates, sc) - states).max() < 1e-9

    m0, m1 = mujoco.MjModel.from_xml_string(xml), mujoco.MjModel.from_xml_string(mxml)  # real meshes
    d0, d1 = mujoco.MjData(m0), mujoco.MjData(m1)
    C_tool = np.eye(3) - 2 * np.outer(sc.tool_normal, sc.tool_normal)
    C_nominal = np.diag([-1.0, 1.0, 1.0])
    objects = [o.body for o in sc.free_objects] + [b.body for b in sc.fixed_bodies]
    fingers = ["gripper0_leftfinger", "gripper0_rightfinger", "gripper0_finger_joint1_tip",
               "gripper0_finger_joint2_tip"]
    worst = dict(site=0.0, rot=0.0, rot_nominal=0.0, geoms=0.0, fingers=0.0, vel=0.0)
    for x, y in zip(states, mstates):
        for m, d, s in ((m0, d0, x), (m1, d1, y)):
            d.qpos[:], d.qvel[:] = s[1:1 + m.nq], s[1 + m.nq:]
            mujoco.mj_forward(m, d)
        p0, r0 = _site_pose(m0, d0, "gripper0_grip_site")
        p1, r1 = _site_pose(m1, d1, "gripper0_grip_site")
        worst["site"] = max(worst["site"], np.linalg.norm(p1 - plane.reflect_points(p0)))
        for key, C in (("rot", C_tool), ("rot_nominal", C_nominal)):
            rel = r1.T @ (S @ r0 @ C)
            worst[key] = max(worst[key], np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1))))
        for names, key in ((objects, "geoms"), (fingers, "fingers")):
            g0 = _geom_points(m0, _body_geoms_world(m0, d0, names))
            g1 = _geom_points(m1, _body_geoms_world(m1, d1, names))
            if key == "fingers":   # finger bodies' origins too (fingers swap sides)
                ids = [mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_BODY, n) for n in names]
                g0, g1 = np.r_[g0, d0.xpos[ids]], np.r_[g1, d1.xpos[ids]]
            worst[key] = max(worst[key], _set_err(plane.reflect_points(g0), g1))
        for o in sc.free_objects:   # world-frame body velocity: v* = S v, w* = -S w
            v0, v1 = np.zeros(6), np.zeros(6)
            mujoco.mj_objectVelocity(m0, d0, mujoco.mjtObj.mjOBJ_BODY, o.body_id, v0, 0)
            mujoco.mj_objectVelocity(m1, d1, mujoco.mjtObj.mjOBJ_BODY, o.body_id, v1, 0)
            worst["vel"] = max(worst["vel"], np.abs(v1[3:] - S @ v0[3:]).max(), np.abs(v1[:3] + S @ v0[:3]).max())
    print(f"\n{task}: grip site {worst['site'] * 1e3:.2e} mm, {worst['rot']:.2e} deg "
          f"(nominal C=diag(-1,1,1): {worst['rot_nominal']:.4f} deg); object geoms "
          f"{worst['geoms'] * 1e3:.2e} mm; fingers {worst['fingers'] * 1e3:.4f} mm; velocities {worst['vel']:.1e}")
    assert worst["site"] < 1e-6 and worst["rot"] < 1e-4 and worst["rot_nominal"] < 0.1
    assert worst["geoms"] < 1e-6
    assert worst["fingers"] < 1e-4        # the finger axis is 0.028 deg off the normal at init_qpos
    assert worst["vel"] < 1e-9
    # fixed bodies in the mirrored XML sit at the reflected place; nothing else moved
    for b in sc.fixed_bodies:
        np.testing.assert_allclose(m1.body_pos[b.body_id], plane.reflect_points(b.pos), atol=1e-12)


# ---------------------------------------------------------------------------------------
# Physical playback of one-sided demonstrations
# ---------------------------------------------------------------------------------------
#
# A dataset is replayed the robomimic way: reset_from_xml_string(model_file) (a deterministic
# reset), set the flattened start state, step the stored actions. The mirrored twin is replayed
# the same way from the mirrored model_file, start state and OSC_POSE delta actions.

def _load_hdf5(path):
    import h5py

    demos = []
    with h5py.File(path, "r") as f:
        args = json.loads(f["data"].attrs["env_args"])
        names = sorted(f["data"].keys(), key=lambda s: int(s.split("_")[-1]))
        for n in names:
            g = f["data"][n]
            eef = g["obs/robot0_eef_pos"][()] if "obs" in g and "robot0_eef_pos" in g["obs"] else None
            demos.append(dict(model=g.attrs["model_file"], states=g["states"][()], actions=g["actions"][()],
                              eef=eef))
    return args, demos


def _replay(env, xml, x0, actions):
    env.reset_from_xml_string(xml)
    env.sim.reset()
    env.sim.set_state_from_flattened(x0)
    env.sim.forward()
    site = env.robots[0].eef_site_id
    eef = []
    for a in actions:
        eef.append(env.sim.data.site_xpos[site].copy())
        env.step(a)
    return bool(env._check_success()), np.array(eef)


_WORKER_ENVS: dict = {}


def _replay_job(job):
    task, env_kwargs, xml, x0, actions = job
    key = (task, json.dumps(env_kwargs, sort_keys=True, default=str))
    if key not in _WORKER_ENVS:
        _WORKER_ENVS[key] = _make_env(task, env_kwargs)
    return _replay(_WORKER_ENVS[key], xml, x0, actions)


def _replay_all(envs, task, env_kwargs, jobs):
    """Replay ``(xml, x0, actions)`` jobs; on a multi-core machine in forked worker processes
    (each builds its env once). MIRRORGEN_TEST_WORKERS=1 forces serial replay."""
    import multiprocessing

    workers = int(os.environ.get("MIRRORGEN_TEST_WORKERS", min(4, os.cpu_count() or 1)))
    if workers <= 1 or len(jobs) < 6 or "fork" not in multiprocessing.get_all_start_methods():
        env = envs(task, env_kwargs)
        return [_replay(env, *j) for j in jobs]
    with multiprocessing.get_context("fork").Pool(workers) as pool:
        return pool.map(_replay_job, [(task, env_kwargs) + tuple(j) for j in jobs], chunksize=1)


def _record_own(envs, task, n, seed):
    """Fallback when the recorder's fixtures are absent: a few left-side demos by the scripted
    policies (Stack's cubes moved to y > 0; NutAssemblySquare's nut starts at y > 0 already),
    kept only if the original replays successfully (as a recorder should validate)."""
    policies = pytest.importorskip("mirrorgen.validators.policies")
    env = envs(task)
    demos = []
    np.random.seed(seed)
    for _ in range(n):
        env.reset()
        if task == "Stack":
            for obj in env.model.mujoco_objects:
                adr = env.sim.model.get_joint_qpos_addr(obj.joints[0])[0]
                env.sim.data.qpos[adr + 1] += 0.14
            env.sim.forward()
        pol = policies.make_policy(task, env)
        pol.reset()
        actions, eef, states = [], [], []
        site = env.robots[0].eef_site_id
        for _ in range(400):
            eef.append(env.sim.data.site_xpos[site].copy())
            states.append(env.sim.get_state().flatten())
            a = pol.act()
            actions.append(a)
            env.step(a)
            env.sim.forward()
            if pol.done and env._check_success():
                break
        if env._check_success():
            demos.append(dict(model=env.sim.model.get_xml(), states=np.array(states),
                              actions=np.array(actions), eef=np.array(eef)))
    replays = _replay_all(envs, task, None, [(d["model"], d["states"][0], d["actions"]) for d in demos])
    return [d for d, (ok, _) in zip(demos, replays) if ok]


def _demos(request, envs, task, fixture):
    try:
        path = request.getfixturevalue(fixture)
    except pytest.FixtureLookupError:
        path = None
    if path is not None:
        args, demos = _load_hdf5(path)
        return args.get("env_kwargs"), demos, f"{fixture} ({len(demos)} demos)"
    demos = _record_own(envs, task, OWN_DEMOS, seed=5)
    return None, demos, f"own recording ({len(demos)} replayable demos)"


DIAG_DEMOS = 3  # demos whose original is replayed too, to compare like with like
LIMIT_MARGIN = 0.01  # rad: closer than this to the end of a joint's mirror-safe range counts as at the limit


@pytest.mark.sim
@pytest.mark.parametrize("task, fixture", [("Stack", "stack_lowdim"), ("NutAssemblySquare", "square_lowdim")])
def test_mirrored_demos_succeed(request, envs, task, fixture):
    env_kwargs, demos, source = _demos(request, envs, task, fixture)
    assert demos
    t0 = time.time()
    scenes: dict[str, tuple] = {}
    jobs, planes, y_sides, slack = [], [], [], []
    for demo in demos:
        xml = demo["model"]
        if xml not in scenes:
            sc = SceneModel.from_xml(xml)
            scenes[xml] = (sc, mirror_model_xml(xml, sc))
        sc, mxml = scenes[xml]
        states = demo["states"]
        mirrored = mirror_states(states, sc)
        assert np.abs(mirror_states(mirrored, sc) - states).max() < 1e-9
        jobs.append((mxml, mirrored[0], mirror_osc_pose_delta(demo["actions"], sc.plane.linear)))
        planes.append(sc.plane)
        y_sides.append(states[0][1 + sc.free_objects[0].qpos_adr + 1])
        slack.append(mirror_limit_slack(states, sc).min())
    n_diag = min(DIAG_DEMOS, len(demos))
    originals = [(d["model"], d["states"][0], d["actions"]) for d in demos[:n_diag]]
    results = _replay_all(envs, task, env_kwargs, jobs + originals)
    mirrored_res, original_res = results[:len(jobs)], results[len(jobs):]

    ok = [r[0] for r in mirrored_res]
    # demos whose arm touches a joint limit its twin does not (Panda joint 7) cannot mirror exactly
    at_limit = [i for i, sl in enumerate(slack) if sl < LIMIT_MARGIN]
    rec_err = {i: np.linalg.norm(eef - planes[i].reflect_points(demos[i]["eef"])[:len(eef)], axis=1).max()
               for i, (_, eef) in enumerate(mirrored_res) if demos[i]["eef"] is not None}
    rep_err = [np.linalg.norm(mirrored_res[i][1] - planes[i].reflect_points(original_res[i][1]), axis=1).max()
               for i in range(n_diag)]
    orig_vs_rec = [np.linalg.norm(original_res[i][1] - demos[i]["eef"], axis=1).max()
                   for i in range(n_diag) if demos[i]["eef"] is not None]
    msg = (f"\n{task} from {source}: mirrored replay success {sum(ok)}/{len(ok)} "
           f"({len(at_limit)} demos touch the asymmetric joint-7 limit: {[i for i in at_limit if ok[i]]} of "
           f"{at_limit} still succeed); start object y "
           f"{min(y_sides):+.3f}..{max(y_sides):+.3f} m; mirrored eef path vs reflected ")
    if rec_err:
        clean = [e for i, e in rec_err.items() if i not in at_limit] or [np.nan]
        msg += (f"recorded path: max {max(rec_err.values()) * 1e3:.2f} mm, {max(clean) * 1e3:.2f} mm without "
                f"the joint-limit demos (median {np.median(list(rec_err.values())) * 1e3:.2f}); ")
    msg += f"vs reflected original replay ({n_diag} demos): max {max(rep_err) * 1e3:.3f} mm"
    if orig_vs_rec:
        msg += f" (original replay vs its recording: max {max(orig_vs_rec) * 1e3:.2f} mm)"
    print(msg + f"; {time.time() - t0:.1f} s")

    assert min(y_sides) > 0, "demos are expected one-sided (left, y > 0)"
    assert max(rep_err) < 5e-3
    # Every failure must be explained by a known asymmetry of robosuite's Panda, not the mirror:
    # a joint-7 limit contact (above), or the gripper model: with the hand's 45.028 deg mounting
    # made 45 deg and the chiral finger collision hull reflected in the twin, the twin succeeds.
    failed = [i for i, good in enumerate(ok) if not good and i not in at_limit]
    gripper_explained, unexplained = [], []
    if failed:
        jobs2 = []
        for i in failed:
            xml = _exact_panda_hand(demos[i]["model"])
            sc = SceneModel.from_xml(xml)
            mxml = _reflect_finger_hulls(mirror_model_xml(xml, sc))
            jobs2 += [(xml, demos[i]["states"][0], demos[i]["actions"]),
                      (mxml, mirror_states(demos[i]["states"][0], sc),
                       mirror_osc_pose_delta(demos[i]["actions"], sc.plane.linear))]
        res2 = _replay_all(envs, task, env_kwargs, jobs2)
        for k, i in enumerate(failed):
            (gripper_explained if res2[2 * k][0] and res2[2 * k + 1][0] else unexplained).append(i)
    print(f"  failed twins: {sorted(set(range(len(ok))) - set(i for i, g in enumerate(ok) if g))}; at the joint-7 "
          f"limit: {[i for i in at_limit if not ok[i]]}; succeed with a symmetrized gripper: {gripper_explained}; "
          f"unexplained: {unexplained}")
    assert not unexplained, f"{task}: mirrored demos {unexplained} fail for no known reason"
    assert sum(ok) >= 0.9 * len(ok)


_PANDA_HAND_QUAT = 'quat="0.923785 0 0 -0.382911"'   # robosuite 1.4.1: -45.028 deg about z


def _exact_panda_hand(xml: str) -> str:
    """Panda hand mounted at exactly -45 deg, so the gripper is symmetric at init_qpos."""
    assert xml.count(_PANDA_HAND_QUAT) == 1
    return xml.replace(_PANDA_HAND_QUAT, 'quat="0.9238795325 0 0 -0.3826834324"')


def _reflect_finger_hulls(xml: str) -> str:
    """Twin-side fix of the Panda's chiral finger collision mesh: robosuite's right finger is the
    left one turned 180 deg, not reflected; the twin's fingers get the reflected mesh
    (scale -1 1 1), so each is the mirror image of the other side's original finger."""
    import re

    mesh = re.search(r'<mesh name="gripper0_finger" [^>]*?file="([^"]+)"[^>]*/>', xml)
    assert mesh is not None
    xml = xml.replace(mesh.group(0), mesh.group(0) + f'<mesh name="gripper0_finger_reflected" '
                      f'file="{mesh.group(1)}" scale="-1 1 1"/>')
    for finger in ("gripper0_finger1_collision", "gripper0_finger2_collision"):
        tag = re.search(r'<geom name="' + finger + r'"[^>]*/>', xml).group(0)
        assert 'mesh="gripper0_finger"' in tag
        xml = xml.replace(tag, tag.replace('mesh="gripper0_finger"', 'mesh="gripper0_finger_reflected"'))
    return xml
