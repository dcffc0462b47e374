"""Scripted recorder + robomimic writer: schema, observation semantics, replay, sides."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from mirrorgen.errors import MirrorgenError
from mirrorgen.io.robomimic_writer import RobomimicWriter

from conftest import FIXTURE_SPECS, HAVE_ROBOSUITE

needs_robosuite = pytest.mark.skipif(not HAVE_ROBOSUITE, reason="robosuite is not installed")


def sim(test):
    """Mark a test as needing the simulator; skip it cleanly without robosuite."""
    return pytest.mark.sim(needs_robosuite(test))


LOW_DIM_SHAPES = {
    "robot0_eef_pos": 3,
    "robot0_eef_quat": 4,
    "robot0_gripper_qpos": 2,
    "robot0_gripper_qvel": 2,
    "robot0_joint_pos": 7,
    "robot0_joint_pos_cos": 7,
    "robot0_joint_pos_sin": 7,
    "robot0_joint_vel": 7,
}
# robosuite 1.4.1 object-state sizes (pos 3 + quat 4 per object, plus relative vectors)
OBJECT_DIM = {"Lift": 10, "Stack": 23, "NutAssemblySquare": 14}
# (nq, nv) of the Panda tasks: 7 arm + 2 finger joints + one free joint per object
NQ_NV = {"Lift": (16, 15), "Stack": (23, 21), "NutAssemblySquare": (23, 21)}
ENV_KWARGS_KEYS = {
    "has_renderer", "has_offscreen_renderer", "ignore_done", "use_object_obs", "use_camera_obs",
    "control_freq", "controller_configs", "robots", "camera_names", "camera_depths",
    "camera_heights", "camera_widths", "reward_shaping",
}
LOWDIM_FIXTURES = ["stack_lowdim", "square_lowdim", "lift_lowdim"]
ALL_FIXTURES = LOWDIM_FIXTURES + ["stack_images"]

_ENVS: dict = {}


@pytest.fixture(scope="module", autouse=True)
def _close_envs():
    yield
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


def _env(env_args: dict, render: bool = False):
    """One cached robosuite env per (env_args, render) for the whole module."""
    from mirrorgen.validators.envs import make_env

    key = (json.dumps(env_args, sort_keys=True), render)
    if key not in _ENVS:
        _ENVS[key] = make_env(env_args, render_cameras=render)
    return _ENVS[key]


def _demos(f: h5py.File) -> list[str]:
    return list(f["data"].keys())


def _env_args(f: h5py.File) -> dict:
    return json.loads(f["data"].attrs["env_args"])


# ---------------------------------------------------------------------------------------
# schema
# ---------------------------------------------------------------------------------------
@sim
@pytest.mark.parametrize("fixture", ALL_FIXTURES)
def test_robomimic_schema(fixture, request):
    path = request.getfixturevalue(fixture)
    spec = FIXTURE_SPECS[fixture]
    task, n = spec["task"], spec["n_demos"]
    cams = list(spec.get("cameras", ()))
    nq, nv = NQ_NV[task]
    with h5py.File(path, "r") as f:
        data = f["data"]
        names = _demos(f)
        assert names == [f"demo_{i}" for i in range(n)]  # creation order == index order
        # env_args: robomimic's env meta
        env_args = _env_args(f)
        assert env_args["env_name"] == task
        assert env_args["type"] == 1
        assert env_args["env_version"] == "1.4.1"
        kw = env_args["env_kwargs"]
        assert ENV_KWARGS_KEYS <= set(kw)
        assert kw["robots"] == ["Panda"]
        assert kw["controller_configs"]["type"] == "OSC_POSE"
        assert kw["controller_configs"]["output_max"] == [0.05, 0.05, 0.05, 0.5, 0.5, 0.5]
        assert kw["control_freq"] == 20 and kw["ignore_done"] is True and kw["reward_shaping"] is False
        assert kw["use_camera_obs"] is bool(cams) and kw["has_offscreen_renderer"] is bool(cams)
        assert kw["camera_names"] == cams and kw["camera_depths"] is False
        record = json.loads(data.attrs["mirrorgen_record"])
        assert record["task"] == task and record["side"] == spec["side"] and record["seed"] == spec["seed"]
        assert record["policy_version"]
        # total counts samples, not demos
        nums = [int(data[d].attrs["num_samples"]) for d in names]
        assert int(data.attrs["total"]) == sum(nums) > n
        # masks: bytes names, a partition of the demos
        train = [x.decode() for x in f["mask/train"][()]]
        valid = [x.decode() for x in f["mask/valid"][()]]
        assert f["mask/train"].dtype.kind == "S" and f["mask/valid"].dtype.kind == "S"
        assert sorted(train + valid) == sorted(names) and not set(train) & set(valid)
        assert len(valid) >= 1
        for d, T in zip(names, nums):
            g = data[d]
            assert "<mujoco" in g.attrs["model_file"]
            assert g["actions"].shape == (T, 7) and g["actions"].dtype == np.float64
            assert np.all(np.abs(g["actions"][()]) <= 1.0)
            assert g["states"].shape == (T, 1 + nq + nv) and g["states"].dtype == np.float64
            assert g["rewards"].shape == (T,) and g["dones"].shape == (T,)
            assert g["dones"].dtype.kind == "i"
            rewards, dones = g["rewards"][()], g["dones"][()]
            assert set(np.unique(rewards)) <= {0.0, 1.0} and rewards[-1] == 1.0  # sparse, ends solved
            assert dones[-1] == 1 and np.array_equal(dones, (rewards > 0).astype(int) | (np.arange(T) == T - 1))
            for grp in ("obs", "next_obs"):
                o = g[grp]
                expected = set(LOW_DIM_SHAPES) | {"object"} | {f"{c}_image" for c in cams}
                assert set(o) == expected
                for k, dim in LOW_DIM_SHAPES.items():
                    assert o[k].shape == (T, dim) and o[k].dtype == np.float64, k
                    assert o[k].compression is None
                assert o["object"].shape == (T, OBJECT_DIM[task])
                for c in cams:
                    img = o[f"{c}_image"]
                    assert img.shape == (T, 84, 84, 3) and img.dtype == np.uint8
                    assert img.chunks == (1, 84, 84, 3) and img.compression == "gzip"
                    assert img.compression_opts == 4
            # eef quaternion is xyzw and unit
            q = g["obs/robot0_eef_quat"][()]
            assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)


@sim
@pytest.mark.parametrize("fixture", ALL_FIXTURES)
def test_obs_shift(fixture, request):
    """obs[t+1] == next_obs[t] for every key (including images)."""
    with h5py.File(request.getfixturevalue(fixture), "r") as f:
        for d in _demos(f):
            g = f["data"][d]
            for k in g["obs"]:
                o, no = g["obs"][k][()], g["next_obs"][k][()]
                assert np.array_equal(o[1:], no[:-1]), (d, k)


# ---------------------------------------------------------------------------------------
# states <-> observations, open-loop playback
# ---------------------------------------------------------------------------------------
@sim
@pytest.mark.parametrize("fixture", LOWDIM_FIXTURES)
def test_states_reproduce_obs(fixture, request):
    from mirrorgen.validators.record import load_model_xml, observation_at

    with h5py.File(request.getfixturevalue(fixture), "r") as f:
        env = _env(_env_args(f))
        for d in _demos(f)[:3]:
            g = f["data"][d]
            load_model_xml(env, g.attrs["model_file"])
            states = g["states"][()]
            T = len(states)
            for t in sorted({0, 1, T // 3, T // 2, T - 1}):
                o = observation_at(env, states[t])
                assert np.allclose(o["robot0_eef_pos"], g["obs/robot0_eef_pos"][t], atol=1e-6), (d, t)
                for k in ("object", "robot0_joint_pos", "robot0_eef_quat", "robot0_gripper_qpos"):
                    assert np.allclose(o[k], g["obs"][k][t], atol=1e-6), (d, t, k)
                # robosuite's state layout: [time, qpos, qvel]
                assert np.allclose(env.sim.data.qpos[:7], g["obs/robot0_joint_pos"][t], atol=1e-12)


def _playback_rate(path) -> tuple[float, list]:
    from mirrorgen.validators.record import playback

    results = []
    with h5py.File(path, "r") as f:
        env = _env(_env_args(f))
        for d in _demos(f):
            g = f["data"][d]
            results.append(playback(env, g.attrs["model_file"], g["states"][()], g["actions"][()]))
    return float(np.mean([r["success"] for r in results])), results


@sim
@pytest.mark.parametrize("fixture", ["stack_lowdim", "square_lowdim"])
def test_open_loop_playback(fixture, request):
    rate, results = _playback_rate(request.getfixturevalue(fixture))
    assert len(results) == 30
    assert rate >= 0.9, f"open-loop playback success {rate:.0%}"


@sim
def test_open_loop_playback_is_exact(lift_lowdim):
    """The recorder primes the controller like an XML reset, so playback retraces states."""
    from mirrorgen.validators.record import playback

    with h5py.File(lift_lowdim, "r") as f:
        env = _env(_env_args(f))
        for d in _demos(f)[:2]:
            g = f["data"][d]
            r = playback(env, g.attrs["model_file"], g["states"][()], g["actions"][()], check_states=True)
            assert r["success"] and r["final_success"]
            assert r["max_state_error"] < 1e-6


# ---------------------------------------------------------------------------------------
# placement sides
# ---------------------------------------------------------------------------------------
def _object_positions(task: str, obj: np.ndarray) -> list[np.ndarray]:
    """Object centres at one timestep from the ``object`` vector (robosuite 1.4 layout)."""
    if task == "Stack":  # cubeA_pos, cubeA_quat, cubeB_pos, ...
        return [obj[0:3], obj[7:10]]
    return [obj[0:3]]  # Lift cube_pos / SquareNut_pos


@sim
@pytest.mark.parametrize("fixture", ALL_FIXTURES)
def test_left_side_objects_start_at_positive_y(fixture, request):
    task = FIXTURE_SPECS[fixture]["task"]
    with h5py.File(request.getfixturevalue(fixture), "r") as f:
        for d in _demos(f):
            for pos in _object_positions(task, f["data"][d]["obs/object"][0]):
                assert pos[1] > 0.0, (d, pos)


@sim
def test_right_side_and_determinism(tmp_path):
    from mirrorgen.validators.record import record_dataset

    a, b = tmp_path / "a.hdf5", tmp_path / "b.hdf5"
    s1 = record_dataset(a, "Lift", 2, side="right", seed=3, progress=False)
    s2 = record_dataset(b, "Lift", 2, side="right", seed=3, progress=False)
    assert s1["demos"] == s2["demos"] == 2
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert json.loads(fa["data"].attrs["mirrorgen_record"])["side"] == "right"
        for d in _demos(fa):
            for k in ("actions", "states", "obs/object"):
                assert np.array_equal(fa["data"][d][k][()], fb["data"][d][k][()]), (d, k)
            assert fa["data"][d]["obs/object"][0][1] < 0.0
    with pytest.raises(MirrorgenError):
        record_dataset(a, "Lift", 1, progress=False)  # exists, no overwrite


@sim
def test_square_default_side_is_left():
    """robosuite's NutAssemblySquare already samples the square nut at y in [0.11, 0.225]."""
    from mirrorgen.validators.envs import env_args_for, make_env
    from mirrorgen.validators.record import apply_side

    env = make_env(env_args_for("NutAssemblySquare"), render_cameras=False)
    ranges = apply_side(env, "NutAssemblySquare", "any")
    assert ranges["SquareNutSampler"]["y_range"][0] > 0
    ranges = apply_side(env, "NutAssemblySquare", "right")
    assert ranges["SquareNutSampler"]["y_range"][1] < 0
    env.reset()
    nut = env.sim.data.body_xpos[env.obj_body_id["SquareNut"]]
    assert nut[1] < 0
    env.close()


# ---------------------------------------------------------------------------------------
# images
# ---------------------------------------------------------------------------------------
@sim
def test_images_upright(stack_images):
    from mirrorgen.validators.record import load_model_xml, reset_to_state

    with h5py.File(stack_images, "r") as f:
        g = f["data/demo_0"]
        agent = g["obs/agentview_image"][()].astype(float)
        # agentview looks at the robot across the table: the bright table fills the bottom,
        # the robot and the dark background are at the top
        assert agent[:, -20:].mean() > agent[:, :20].mean() + 30
        # the eye-in-hand camera sees its fingers (dark) at the bottom of the frame
        eih = g["obs/robot0_eye_in_hand_image"][()].astype(float)
        assert eih[:, -8:].mean() < eih[:, :20].mean()
        # exact check: stored frame == robosuite's (OpenGL, upside-down) render flipped
        env = _env(_env_args(f), render=True)
        load_model_xml(env, g.attrs["model_file"])
        for t in (0, len(agent) // 2):
            reset_to_state(env, g["states"][t])
            raw = env._get_observations(force_update=True)
            for cam in ("agentview", "robot0_eye_in_hand"):
                stored = g[f"obs/{cam}_image"][t].astype(int)
                rendered = raw[f"{cam}_image"].astype(int)
                assert np.abs(stored - rendered[::-1]).mean() < 1.0, (cam, t)
                assert np.abs(stored - rendered).mean() > 5.0, (cam, t)


# ---------------------------------------------------------------------------------------
# writer (no simulator)
# ---------------------------------------------------------------------------------------
def _fake_demo(T=5, img=False):
    obs = {"robot0_eef_pos": np.zeros((T, 3)), "object": np.ones((T, 4))}
    if img:
        obs["agentview_image"] = np.zeros((T, 8, 8, 3), np.uint8)
    return dict(actions=np.zeros((T, 7)), states=np.zeros((T, 10)), obs=obs, next_obs=obs,
                model_file="<mujoco/>")


def test_writer_layout_and_total(tmp_path):
    path = tmp_path / "w.hdf5"
    env_args = {"env_name": "Lift", "type": 1, "env_version": "1.4.1", "env_kwargs": {}}
    with RobomimicWriter(path, env_args, data_attrs={"note": {"a": 1}}) as w:
        for i in range(12):
            assert w.write_demo(None, **_fake_demo(T=3 + i, img=(i == 0))) == f"demo_{i}"
        train, valid = w.write_train_valid_masks(val_ratio=0.1, seed=0)
        assert not path.exists()  # still a hidden temporary
    assert len(valid) == 1 and len(train) == 11
    with h5py.File(path, "r") as f:
        assert list(f["data"]) == [f"demo_{i}" for i in range(12)]
        assert f["data"].attrs["total"] == sum(3 + i for i in range(12))
        assert json.loads(f["data"].attrs["env_args"]) == env_args
        assert json.loads(f["data"].attrs["note"]) == {"a": 1}
        g = f["data/demo_0"]
        assert g.attrs["num_samples"] == 3 and g["dones"][()].tolist() == [0, 0, 1]
        assert g["obs/agentview_image"].chunks == (1, 8, 8, 3)
        assert g["obs/robot0_eef_pos"].compression is None
        assert f["mask/valid"].dtype.kind == "S"


def test_writer_crash_leaves_nothing(tmp_path):
    path = tmp_path / "w.hdf5"
    with pytest.raises(RuntimeError):
        with RobomimicWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {}}) as w:
            w.write_demo(None, **_fake_demo())
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_input(tmp_path):
    path = tmp_path / "w.hdf5"
    with pytest.raises(MirrorgenError):
        with RobomimicWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {}}) as w:
            bad = _fake_demo()
            bad["states"] = np.zeros((4, 10))
            w.write_demo(None, **bad)
    assert not path.exists()
    path.write_bytes(b"")
    with pytest.raises(MirrorgenError):
        with RobomimicWriter(path, {"env_name": "Lift"}):
            pass
