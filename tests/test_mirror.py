"""`mirrorgen mirror` on real recorded demos: every rule, involution, FK and simulator replay."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest

from mirrorgen.geometry.joints import mirror_joint_positions
from mirrorgen.io.content_digest import file_content_digest
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import quat_xyzw_to_matrix, rotation_angle_deg
from mirrorgen.scene.mjcf import kinematic_model
from mirrorgen.scene.model import SceneModel
from mirrorgen.commands.twin import MirrorOptions, mirror_file

pytestmark = pytest.mark.sim
PLANE = Plane.world_y()
S = PLANE.linear
PANDA_S = np.array([-1, 1, -1, 1, -1, 1, -1])
Q_REF = np.array([0, np.pi / 16, 0, -np.pi / 2 - np.pi / 3, 0, np.pi - 0.2, np.pi / 4])
FIXTURES = ["stack_lowdim", "square_lowdim", "lift_lowdim", "stack_images"]


def _arrays(path):
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
        f.visititems(visit)
    return out


def _structure(path):
    rows = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                rows[name] = (obj.shape, str(obj.dtype), obj.chunks, obj.compression, tuple(sorted(obj.attrs)))
            else:
                rows[name] = tuple(sorted(obj.attrs))
        f.visititems(visit)
        rows["/"] = tuple(sorted(f.attrs))
    return rows


@pytest.mark.parametrize("name", FIXTURES)
def test_twin_has_the_source_schema(twins, name):
    src, twin, _ = twins(name)
    a, b = _structure(src), _structure(twin)
    data_attrs_a = set(a.pop("data")) | {"mirrorgen"}
    assert set(b.pop("data")) == data_attrs_a
    assert a == b
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        assert ft["data"].attrs["env_args"] == fs["data"].attrs["env_args"]
        assert int(ft["data"].attrs["total"]) == int(fs["data"].attrs["total"])
        assert list(ft["data"].keys()) == list(fs["data"].keys())
        for k in fs["mask"]:
            np.testing.assert_array_equal(ft["mask"][k][()], fs["mask"][k][()])
        prov = json.loads(ft["data"].attrs["mirrorgen"])
        assert prov["source_file"] == Path(src).name and prov["source_digest"] == file_content_digest(src)
        assert prov["joint_signs"] == PANDA_S.tolist()
        assert prov["camera_check"]["status"] == "agrees"


@pytest.mark.parametrize("name", FIXTURES)
def test_every_rule_holds(twins, name):
    src, twin, _ = twins(name)
    a, b = _arrays(src), _arrays(twin)
    with h5py.File(twin, "r") as f:
        m_hand = np.array(json.loads(f["data"].attrs["mirrorgen"])["tool_normals"]["hand"])
    assert abs(abs(m_hand[1]) - 1) < 1e-5  # Panda hand: its y axis lies along the normal at q_ref
    C_hand = np.eye(3) - 2 * np.outer(m_hand, m_hand)
    demos = sorted({k.split("/")[1] for k in a if k.startswith("data/")})
    for d in demos:
        p = f"data/{d}/"
        for g in ("obs/", "next_obs/"):
            o, m = (lambda k: a[p + g + k]), (lambda k: b[p + g + k])
            np.testing.assert_allclose(m("robot0_eef_pos"), PLANE.reflect_points(o("robot0_eef_pos")), atol=1e-6)
            R, Rm = quat_xyzw_to_matrix(o("robot0_eef_quat")), quat_xyzw_to_matrix(m("robot0_eef_quat"))
            np.testing.assert_allclose(Rm, S @ R @ C_hand, atol=1e-6)
            q = o("robot0_joint_pos")
            qm = mirror_joint_positions(q, Q_REF, PANDA_S)
            np.testing.assert_allclose(m("robot0_joint_pos"), qm, atol=1e-6)
            np.testing.assert_allclose(m("robot0_joint_pos_cos"), np.cos(qm), atol=1e-6)
            np.testing.assert_allclose(m("robot0_joint_pos_sin"), np.sin(qm), atol=1e-6)
            np.testing.assert_allclose(m("robot0_joint_vel"), PANDA_S * o("robot0_joint_vel"), atol=1e-6)
            gq = o("robot0_gripper_qpos")
            np.testing.assert_allclose(m("robot0_gripper_qpos"), -gq[:, ::-1], atol=1e-6)
            for k in a:
                if k.startswith(p + g) and k.endswith("_image"):
                    np.testing.assert_array_equal(b[k], a[k][:, :, ::-1])
        act, actm = a[p + "actions"], b[p + "actions"]
        np.testing.assert_allclose(actm[:, :3], act[:, :3] @ S, atol=1e-9)
        np.testing.assert_allclose(actm[:, 3:6], -(act[:, 3:6] @ S), atol=1e-9)
        np.testing.assert_array_equal(actm[:, 6:], act[:, 6:])
        np.testing.assert_array_equal(b[p + "rewards"], a[p + "rewards"])
        np.testing.assert_array_equal(b[p + "dones"], a[p + "dones"])
        # the arm joints inside states obey the same map
        np.testing.assert_allclose(b[p + "states"][:, 1:8], mirror_joint_positions(a[p + "states"][:, 1:8], Q_REF,
                                                                                  PANDA_S), atol=1e-9)


@pytest.mark.parametrize("name", FIXTURES)
def test_mirroring_twice_gives_back_the_source(twins, name):
    src, _, back = twins(name)
    a, c = _arrays(src), _arrays(back)
    assert a.keys() == c.keys()
    for k in a:
        if a[k].dtype == np.uint8:
            np.testing.assert_array_equal(c[k], a[k], err_msg=k)
        elif a[k].dtype.kind in "fi":
            np.testing.assert_allclose(c[k], a[k], atol=1e-6, err_msg=k)
        else:
            np.testing.assert_array_equal(c[k], a[k], err_msg=k)
    with h5py.File(src, "r") as fs, h5py.File(back, "r") as fb:
        for d in fs["data"]:
            xs, xb = fs["data"][d].attrs["model_file"], fb["data"][d].attrs["model_file"]
            ms, mb = kinematic_model(xs), kinematic_model(xb)
            np.testing.assert_allclose(mb.body_pos, ms.body_pos, atol=1e-6)


def _fk(model_xml, states):
    """Grip-site positions and hand rotations of each state, from the model XML alone."""
    model = kinematic_model(model_xml)
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "gripper0_grip_site")
    hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0_right_hand")
    pos, rot = [], []
    for s in states:
        data.qpos[:] = s[1:1 + model.nq]
        mujoco.mj_kinematics(model, data)
        pos.append(data.site_xpos[site].copy())
        rot.append(data.xmat[hand].reshape(3, 3).copy())
    return np.array(pos), np.array(rot)


@pytest.mark.parametrize("name", ["stack_lowdim", "square_lowdim"])
def test_mirrored_states_reproduce_mirrored_eef_observations(twins, name):
    _, twin, _ = twins(name)
    worst_mm = worst_deg = 0.0
    with h5py.File(twin, "r") as f:
        for d in list(f["data"])[:10]:
            g = f["data"][d]
            pos, rot = _fk(g.attrs["model_file"], g["states"][()])
            worst_mm = max(worst_mm, np.linalg.norm(pos - g["obs/robot0_eef_pos"][()], axis=1).max() * 1000)
            worst_deg = max(worst_deg, rotation_angle_deg(rot, quat_xyzw_to_matrix(g["obs/robot0_eef_quat"][()])).max())
    print(f"\n{name}: FK of mirrored states vs mirrored eef obs: {worst_mm:.4f} mm, {worst_deg:.4f} deg")
    assert worst_mm < 1.0 and worst_deg < 1.0


@pytest.mark.parametrize("name", ["stack_lowdim", "square_lowdim"])
def test_twin_replays_in_its_mirrored_scene(twins, replay_env, name):
    """Plain robosuite loop: twin model_file, twin states[0], twin actions -> mirrored task.

    Until the first grasp the twin's path is exact (< 2 mm) for every demo. Under contact it
    can drift: robosuite 1.4.1's Panda finger collision meshes are not mirror images of each
    other (the right finger is the left one turned, not reflected) and the hand sits at
    -45.03 deg, so a held nut meets the peg slightly differently. Measured here: Stack 30/30
    within 1.1 mm; NutAssemblySquare 26/30 within 2 mm, a few drifting late in the insertion,
    all still succeeding.
    """
    from mirrorgen.validators.record import load_model_xml, reset_to_state

    _, twin, _ = twins(name)
    env = replay_env(twin)
    successes, before_grasp, whole = 0, [], []
    with h5py.File(twin, "r") as f:
        names = list(f["data"])
        for d in names:
            g = f["data"][d]
            load_model_xml(env, g.attrs["model_file"])
            reset_to_state(env, g["states"][0])
            site = env.sim.model.site_name2id("gripper0_grip_site")
            target = g["next_obs/robot0_eef_pos"][()]
            actions = g["actions"][()]
            grasp = int(np.argmax(actions[:, 6] > 0)) if np.any(actions[:, 6] > 0) else len(actions)
            ok, err = False, []
            for t, a in enumerate(actions):
                env.step(a)
                err.append(float(np.linalg.norm(env.sim.data.site_xpos[site] - target[t])))
                ok = ok or bool(env._check_success())
            successes += ok
            before_grasp.append(max(err[:grasp + 1]))
            whole.append(max(err))
    whole_mm, before_mm = np.array(whole) * 1000, np.array(before_grasp) * 1000
    within = int(np.sum(whole_mm < 2.0))
    print(f"\n{name}: mirrored replay success {successes}/{len(names)}; eef deviation before the first grasp "
          f"max {before_mm.max():.3f} mm; whole demo median {np.median(whole_mm):.3f} mm, max {whole_mm.max():.3f} mm, "
          f"{within}/{len(names)} within 2 mm")
    assert successes == len(names)
    assert before_mm.max() < 2.0
    assert within >= 0.8 * len(names)


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mirrorgen", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_cli_mirror_summary_and_refusals(lift_lowdim, tmp_path):
    out = tmp_path / "twin.hdf5"
    r = _run_cli("mirror", lift_lowdim, out, "--json", "-q")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["demos"] == 5 and summary["camera_check"]["status"] == "agrees"
    r = _run_cli("mirror", lift_lowdim, out)
    assert r.returncode == 1 and "--overwrite" in r.stderr and "Traceback" not in r.stderr
    r = _run_cli("mirror", lift_lowdim, lift_lowdim)
    assert r.returncode == 1 and "input" in r.stderr
    r = _run_cli("mirror", lift_lowdim, tmp_path / "x.hdf5", "--normal", "0,1")
    assert r.returncode == 2 and "--normal" in r.stderr


@pytest.fixture(scope="session")
def recentred(stack_images, tmp_path_factory):
    d = tmp_path_factory.mktemp("recentred")
    twin, store = d / "twin.hdf5", d / "merged.zarr"
    mirror_file(stack_images, twin, MirrorOptions(recentre=True), zarr_path=store, progress=False)
    return stack_images, twin, store


def test_zarr_store_equals_the_hdf5_files_episode_by_episode(recentred):
    from mirrorgen.io.zarr_store import read_episode, store_summary

    src, twin, store = recentred
    summary = store_summary(store)
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        names = list(fs["data"])
        assert summary["n_episodes"] == 2 * len(names)
        for i, name in enumerate(names):
            for j, f in enumerate((fs, ft)):
                ep = read_episode(store, 2 * i + j)
                g = f["data"][name]
                np.testing.assert_array_equal(ep["action"], g["actions"][()].astype(np.float32))
                for k in g["obs"]:
                    want = g["obs"][k][()]
                    np.testing.assert_array_equal(ep[k], want if want.dtype == np.uint8 else want.astype(np.float32))
                if j == 1:
                    np.testing.assert_array_equal(ep["robot0_eef_pose_recentred"],
                                                  g["obs/robot0_eef_pose_recentred"][()].astype(np.float32))
    import zarr

    root = zarr.open_group(str(store), mode="r")
    assert root.metadata.zarr_format == 2
    np.testing.assert_array_equal(root["meta/episode_mirrored"][:], [False, True] * len(names))
    assert list(root["meta/episode_source"][:]) == [n for n in names for _ in (0, 1)]


def test_recentred_twin_vectors_are_rho_times_the_originals(recentred):
    from mirrorgen.geometry.recentre import RHO
    from mirrorgen.io.zarr_store import read_episode

    src, _, store = recentred
    with h5py.File(src, "r") as fs:
        n = len(fs["data"])
    worst = 0.0
    for i in range(n):
        a, b = read_episode(store, 2 * i), read_episode(store, 2 * i + 1)
        for k, w in (("robot0_eef_pose_recentred", 9), ("action_recentred_delta", 10),
                     ("action_recentred_relative", 10)):
            rho = np.r_[RHO, np.ones(w - 9)]
            assert a[k].shape[1] == w
            worst = max(worst, float(np.abs(b[k] - rho * a[k]).max()))
        # the first re-centred pose sits near the reference (the mean start), the relative action is small
        assert np.abs(a["robot0_eef_pose_recentred"][0, :3]).max() < 0.05
    print(f"\nre-centred twin vs RHO * original: max {worst:.2e}")
    assert worst < 1e-6


def test_recentred_targets_match_the_simulator_controller_goals(stack_lowdim, replay_env):
    """The goal each native action commands, as robosuite's OSC computes it.

    Step 0 is left out: after ``reset_from_xml_string`` robosuite 1.4's controller computes
    its first goal from a kinematic snapshot of the noise-free reset posture, not from
    ``states[0]`` (a robosuite quirk, see ``validators/record.py``); every later goal is
    computed from the current pose, as ``osc_targets`` does for every step."""
    from mirrorgen.geometry.controller_targets import osc_targets
    from mirrorgen.validators.record import load_model_xml, reset_to_state

    env = replay_env(stack_lowdim)
    worst_mm = worst_deg = 0.0
    with h5py.File(stack_lowdim, "r") as f:
        cfg = json.loads(f["data"].attrs["env_args"])["env_kwargs"]["controller_configs"]
        for d in list(f["data"])[:3]:
            g = f["data"][d]
            load_model_xml(env, g.attrs["model_file"])
            reset_to_state(env, g["states"][0])
            ctrl = env.robots[0].controller
            site = env.sim.model.site_name2id("gripper0_grip_site")
            pos, rot, goals_p, goals_r = [], [], [], []
            held = env.sim.data.site_xmat[site].reshape(3, 3).copy()
            ctrl.goal_ori = held.copy()
            for a in g["actions"][()]:
                env.sim.forward()  # positions of the current state, as the controller reads them
                pos.append(env.sim.data.site_xpos[site].copy())
                rot.append(env.sim.data.site_xmat[site].reshape(3, 3).copy())
                env.step(a)
                goals_p.append(np.array(ctrl.goal_pos))
                goals_r.append(np.array(ctrl.goal_ori))
            X = osc_targets(np.array(pos), np.array(rot), g["actions"][()], cfg)
            worst_mm = max(worst_mm, np.linalg.norm(X[1:, :3, 3] - np.array(goals_p)[1:], axis=1).max() * 1000)
            worst_deg = max(worst_deg, rotation_angle_deg(X[1:, :3, :3], np.array(goals_r)[1:]).max())
    print(f"\ncontroller goals vs osc_targets: {worst_mm:.2e} mm, {worst_deg:.2e} deg")
    assert worst_mm < 1e-3 and worst_deg < 1e-3


def test_workers_give_identical_bytes_in_every_array(square_lowdim, tmp_path):
    one, two = tmp_path / "one.hdf5", tmp_path / "two.hdf5"
    mirror_file(square_lowdim, one, progress=False)
    mirror_file(square_lowdim, two, progress=False, workers=2)
    a, b = _arrays(one), _arrays(two)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), k


def _layout(path) -> list[tuple]:
    """Every object in file order: names, attrs, dtype, shape, chunks, filters, fill value, allocation and fill times, bytes."""
    rows: list[tuple] = []

    def attrs(obj):
        return [(k, v.tobytes() if isinstance(v, np.ndarray) else v) for k, v in obj.attrs.items() if k != "mirrorgen"]

    def walk(g, prefix):
        rows.append((prefix or "/", list(g.keys()), attrs(g)))
        for k, obj in g.items():
            if isinstance(obj, h5py.Group):
                walk(obj, f"{prefix}/{k}")
            else:
                dcpl = obj.id.get_create_plist()
                fill = np.zeros((1,), obj.dtype)
                dcpl.get_fill_value(fill)
                rows.append((f"{prefix}/{k}", obj.dtype.str, obj.shape, obj.chunks, obj.maxshape,
                             [dcpl.get_filter(i) for i in range(dcpl.get_nfilters())], fill.tobytes(),
                             dcpl.get_layout(), dcpl.get_alloc_time(), dcpl.get_fill_time(), attrs(obj),
                             obj[()].tobytes()))

    with h5py.File(path, "r") as f:
        walk(f, "")
    return rows


def test_workers_write_the_same_file_structure_and_compression(stack_images, tmp_path):
    """Workers compress demos themselves and the parent copies the chunks as stored: the result
    has the same objects in the same order, the same chunks, filters (gzip, shuffle), fill
    values, attrs and bytes as the in-process mirror, images included."""
    one, two = tmp_path / "one.hdf5", tmp_path / "two.hdf5"
    mirror_file(stack_images, one, progress=False, zarr_path=tmp_path / "one.zarr")
    mirror_file(stack_images, two, progress=False, workers=2, zarr_path=tmp_path / "two.zarr")
    a, b = _layout(one), _layout(two)
    assert any(r[0].endswith("agentview_image") and r[5] for r in a)  # compressed images are compared
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x == y, x[0]


def test_centre_rolls_then_flips_and_writes_the_centred_source(stack_images, tmp_path):
    from mirrorgen.scene.centring import camera_from_model, project_points, roll_images
    from mirrorgen.io.zarr_store import read_episode

    twin, centred_src, store = tmp_path / "twin.hdf5", tmp_path / "centred.hdf5", tmp_path / "m.zarr"
    mirror_file(stack_images, twin, MirrorOptions(centre="agentview"), centred_source=centred_src,
                zarr_path=store, progress=False)
    with h5py.File(stack_images, "r") as fs, h5py.File(twin, "r") as ft, h5py.File(centred_src, "r") as fc:
        for i, d in enumerate(fs["data"]):
            gs, gt, gc = fs["data"][d], ft["data"][d], fc["data"][d]
            shift = int(gt.attrs["mirrorgen_centre_shift"])
            assert shift == int(gc.attrs["mirrorgen_centre_shift"])
            img = gs["obs/agentview_image"][()]
            cam = camera_from_model(gs.attrs["model_file"], "agentview", *img.shape[1:3])
            u = project_points(cam, gs["obs/robot0_eef_pos"][0])[0]
            assert abs(u + shift - (img.shape[2] - 1) / 2) <= 0.5  # initial TCP on the centre line
            np.testing.assert_array_equal(gc["obs/agentview_image"][()], roll_images(img, shift))
            np.testing.assert_array_equal(gt["obs/agentview_image"][()], roll_images(img, shift)[:, :, ::-1])
            # other cameras are only flipped; everything else in the centred source is the source
            np.testing.assert_array_equal(gt["obs/robot0_eye_in_hand_image"][()],
                                          gs["obs/robot0_eye_in_hand_image"][()][:, :, ::-1])
            np.testing.assert_array_equal(gc["actions"][()], gs["actions"][()])
            np.testing.assert_array_equal(read_episode(store, 2 * i)["agentview_image"], roll_images(img, shift))


def _with_controller(src, dst, ctype, delta, make_actions):
    import shutil

    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        args = json.loads(f["data"].attrs["env_args"])
        cfg = args["env_kwargs"]["controller_configs"]
        cfg["type"], cfg["control_delta"] = ctype, delta
        f["data"].attrs["env_args"] = json.dumps(args)
        for d in f["data"]:
            g = f["data"][d]
            new = make_actions(g)
            del g["actions"]
            g["actions"] = new


@pytest.mark.parametrize("ctype,delta", [("OSC_POSE", False), ("OSC_POSITION", True), ("OSC_POSITION", False)])
def test_other_action_spaces_mirror_by_their_definition(lift_lowdim, tmp_path, ctype, delta):
    from mirrorgen.geometry.rotations import matrix_to_rotvec, rotvec_to_matrix

    def make(g):
        a, pos = g["actions"][()], g["obs/robot0_eef_pos"][()]
        if ctype == "OSC_POSE":  # absolute: target position and world-from-site axis-angle
            rot = quat_xyzw_to_matrix(g["obs/robot0_eef_quat"][()])
            return np.concatenate([pos + 0.01 * a[:, :3], matrix_to_rotvec(rot), a[:, 6:]], axis=1)
        arm = a[:, :3] if delta else pos + 0.01 * a[:, :3]
        return np.concatenate([arm, a[:, 6:]], axis=1)

    src, twin = tmp_path / "src.hdf5", tmp_path / "twin.hdf5"
    _with_controller(lift_lowdim, src, ctype, delta, make)
    mirror_file(src, twin, progress=False)
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        m = np.array(json.loads(ft["data"].attrs["mirrorgen"])["tool_normals"]["grip_site"])
        C = np.eye(3) - 2 * np.outer(m, m)
        for d in fs["data"]:
            a, b = fs["data"][d]["actions"][()], ft["data"][d]["actions"][()]
            np.testing.assert_array_equal(b[:, -1], a[:, -1])  # gripper unchanged
            if delta:
                np.testing.assert_allclose(b[:, :3], a[:, :3] @ S, atol=1e-12)
            else:
                np.testing.assert_allclose(b[:, :3], PLANE.reflect_points(a[:, :3]), atol=1e-12)
            if ctype == "OSC_POSE":
                np.testing.assert_allclose(rotvec_to_matrix(b[:, 3:6]), S @ rotvec_to_matrix(a[:, 3:6]) @ C,
                                           atol=1e-9)
            assert json.loads(ft["data"].attrs["mirrorgen"])["action_space"].startswith(ctype)
