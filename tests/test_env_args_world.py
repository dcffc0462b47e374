"""The twin's ``env_args`` build the twin's world (issue #31).

robosuite's PickPlace (PickPlaceCan, MimicGen's PickPlace_D0) puts its bins at its constructor's
``bin1_pos``/``bin2_pos`` on every reset, ``reset_from_xml_string`` included, so a twin's
``env_args`` carry them at the bins' places in the twin's ``model_file``
(:mod:`mirrorgen.scene.reset_placements`). Checked here as the standard tools use a file, with
no mirrorgen replay helper: the environment built robomimic's way (``robosuite.make(env_name,
**env_kwargs)``), reset from a demo's ``model_file``, its first state set, its actions stepped.
"""
from __future__ import annotations

import json
import shutil

import h5py
import mujoco
import numpy as np
import pytest

from mirrorgen.errors import MirrorgenError
from mirrorgen.scene.model import SceneModel

pytestmark = pytest.mark.sim

PICKPLACE = ["pickplacecan", "pickplace_d0"]
#: the can's distance from the reflection of the source's can before the first grasp contact (m)
PRE_CONTACT_TOL = 3e-3
#: the can stays on the table (z above the floor of the bins, within a metre of the robot)
TABLE_Z, REACH = 0.75, 1.0


def _require(name: str) -> None:
    if name == "pickplace_d0":
        from conftest import require_mimicgen

        require_mimicgen()


def _env_args(path) -> dict:
    with h5py.File(path, "r") as f:
        return json.loads(f["data"].attrs["env_args"])


def _robomimic_env(env_args: dict):
    """The env as robomimic's ``EnvRobosuite`` builds it from a file's ``env_args`` (no cameras)."""
    import robosuite

    from mirrorgen.validators.envs import ensure_env_registered

    ensure_env_registered(env_args["env_name"])
    kwargs = dict(env_args["env_kwargs"])
    kwargs.update(has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False, ignore_done=True,
                  use_object_obs=True, camera_depths=False)
    return robosuite.make(env_args["env_name"], **kwargs)


def _reset_to(env, xml: str, state: np.ndarray | None = None) -> None:
    """robomimic's ``reset_to({"model": xml, "states": state})``."""
    env.reset()
    env.reset_from_xml_string(env.edit_model_xml(xml))
    env.sim.reset()
    if state is not None:
        env.sim.set_state_from_flattened(state)
        env.sim.forward()


def _xml(grp) -> str:
    xml = grp.attrs["model_file"]
    return xml.decode() if isinstance(xml, bytes) else xml


@pytest.fixture(scope="module")
def envs():
    """One env per (file's env_args), built robomimic's way."""
    made = {}

    def get(path):
        args = _env_args(path)
        key = json.dumps(args, sort_keys=True)
        if key not in made:
            made[key] = _robomimic_env(args)
        return made[key]
    yield get
    for env in made.values():
        env.close()


@pytest.mark.parametrize("name", PICKPLACE)
def test_env_args_reset_every_body_where_the_model_file_has_it(twins, envs, name):
    """(a) built from its own ``env_args`` and reset from its own ``model_file``, each file's env
    has every top-level body where that ``model_file`` has it: source and twin."""
    _require(name)
    from mirrorgen.validators.record import restore_model_bodies

    src, twin = twins.twin(name)
    s_args, t_args = _env_args(src), _env_args(twin)
    for path in (src, twin):
        env = envs(path)
        with h5py.File(path, "r") as f:
            for demo in f["data"]:
                _reset_to(env, _xml(f["data"][demo]))
                assert restore_model_bodies(env, _xml(f["data"][demo])) == [], (path.name, demo)
    assert {k for k in t_args["env_kwargs"] if t_args["env_kwargs"][k] != s_args["env_kwargs"].get(k)} == \
        {"bin1_pos", "bin2_pos"}
    with h5py.File(twin, "r") as f:  # what the source's env_args did to the twin: the bins back at the source's
        _reset_to(envs(src), _xml(f["data/demo_0"]))
        assert restore_model_bodies(envs(src), _xml(f["data/demo_0"])) == ["bin1", "bin2"]
    with h5py.File(twin, "r") as f:
        record = json.loads(f["data"].attrs["mirrorgen"])["env_args"]
    with h5py.File(src, "r") as f:
        plane = SceneModel.from_xml(_xml(f["data/demo_0"])).plane
    for kwarg, body in (("bin1_pos", "bin1"), ("bin2_pos", "bin2")):
        r = record["env_kwargs_mirrored"][kwarg]
        assert r["body"] == body and r["to"] == t_args["env_kwargs"][kwarg]
        np.testing.assert_allclose(r["to"], plane.reflect_points(np.array([r["from"]]))[0], atol=1e-9)
    print(f"\n{name}: twin env_kwargs " + ", ".join(f"{k} {r['from']} -> {r['to']}"
                                                  for k, r in record["env_kwargs_mirrored"].items()))


def _body_id(env, name: str) -> int:
    return mujoco.mj_name2id(env.sim.model._model, mujoco.mjtObj.mjOBJ_BODY, name)


def _touches(env, body: int) -> bool:
    """Whether a gripper geom touches ``body``."""
    m, d = env.sim.model._model, env.sim.data._data
    for c in d.contact[:d.ncon]:
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        for g, o in ((b1, b2), (b2, b1)):
            if o == body and m.body(g).name.startswith("gripper0_"):
                return True
    return False


def _plain_replay(env, grp) -> tuple[np.ndarray, int | None, bool]:
    """The can's path in an open-loop replay of ``grp`` (state before each action, and after the
    last), the first step with a gripper contact on it, and robosuite's success at any step."""
    _reset_to(env, _xml(grp), grp["states"][0])
    can = _body_id(env, "Can_main")
    path, contact, success = [env.sim.data.body_xpos[can].copy()], None, False
    for t, a in enumerate(grp["actions"][()]):
        env.step(a)
        path.append(env.sim.data.body_xpos[can].copy())
        if contact is None and _touches(env, can):
            contact = t + 1
        success = success or bool(env._check_success())
    return np.array(path), contact, success


def _recorded_can(env, grp) -> np.ndarray:
    """The can's recorded path: the demo's states read out (no stepping)."""
    _reset_to(env, _xml(grp))
    can = _body_id(env, "Can_main")
    out = []
    for s in grp["states"][()]:
        env.sim.set_state_from_flattened(s)
        env.sim.forward()
        out.append(env.sim.data.body_xpos[can].copy())
    return np.array(out)


def test_plain_replay_of_the_twin_keeps_the_can_on_the_table(twins, envs):
    """(b) robomimic's ``playback_dataset --use-actions`` of a PickPlaceCan twin, in the env its own
    ``env_args`` build: the can follows the reflection of the source's can within a few mm until
    the gripper first touches it, and stays on the table throughout (with the source's
    ``env_args`` the reset put the bins back where the source has them, the twin's can inside
    bin1's wall: 0.7-0.8 m off the reflection on these demos, 7.4 m on the exploratory demos of
    issue #31). robosuite's own success check: the sources succeed; the
    twins' do not (``not_in_bin`` gives the can the quadrant of bin2 its id says, the mirror puts it
    in another), which ``inspect`` and docs/tasks.md say."""
    src, twin = twins.twin("pickplacecan")
    rows = []
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        plane = SceneModel.from_xml(_xml(fs["data/demo_0"])).plane
        for demo in fs["data"]:
            want = plane.reflect_points(_recorded_can(envs(src), fs["data"][demo]))
            _, _, s_success = _plain_replay(envs(src), fs["data"][demo])
            path, contact, t_success = _plain_replay(envs(twin), ft["data"][demo])
            c = contact if contact is not None else len(want)
            pre = float(np.linalg.norm(path[:c] - want[:c], axis=-1).max())
            whole = float(np.linalg.norm(path[:len(want)] - want, axis=-1).max())
            rows.append((demo, pre, c, whole, s_success, t_success))
            assert contact is not None and c > 10, (demo, contact)
            assert pre < PRE_CONTACT_TOL, (demo, pre)
            assert (path[:, 2] > TABLE_Z).all() and (np.linalg.norm(path[:, :2], axis=-1) < REACH).all(), demo
            assert s_success and not t_success, (demo, s_success, t_success)
    print("\npickplacecan plain replay of the twin in the env of its env_args: " + "; ".join(
        f"{d}: can {p * 1e3:.3f} mm off the reflection before the first contact (step {c}), {w * 1e3:.1f} mm over "
        f"the demo, robosuite's success source {s} / twin {t}" for d, p, c, w, s, t in rows))


def test_merge_keeps_the_source_env_args_and_the_twins_beside_them(twins, tmp_path):
    """(c) merging a PickPlaceCan source and its twin, whose env_args differ in exactly the mirrored
    reset placements: the merged file keeps SOURCE's env_args, the twins' beside them, and says so
    (provenance, ``inspect``); env_args that differ in anything else are still refused, in one line."""
    from mirrorgen.commands.inspect import inspect_dataset
    from mirrorgen.commands.merge import MergeOptions, merge_files

    src, twin = twins.twin("pickplacecan")
    out = tmp_path / "merged.hdf5"
    merge_files(src, twin, out, progress=False)
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft, h5py.File(out, "r") as fm:
        assert fm["data"].attrs["env_args"] == fs["data"].attrs["env_args"]
        assert json.loads(fm["data"].attrs["mirrorgen_twin_env_args"]) == json.loads(ft["data"].attrs["env_args"])
        record = json.loads(fm["data"].attrs["mirrorgen"])["env_args"]
    assert record["kept"] == "source" and set(record["differ_in"]) == {"bin1_pos", "bin2_pos"}, record
    notes = inspect_dataset(out)["environment_notes"]
    assert any("reset the twins' demos among the original's bin1, bin2" in n for n in notes), notes

    def refused(mutate) -> str:
        bad = tmp_path / "bad_twin.hdf5"
        shutil.copyfile(twin, bad)
        with h5py.File(bad, "r+") as f:
            args = json.loads(f["data"].attrs["env_args"])
            mutate(args["env_kwargs"])
            f["data"].attrs["env_args"] = json.dumps(args)
        with pytest.raises(MirrorgenError) as exc:
            merge_files(src, bad, tmp_path / "m2.hdf5", MergeOptions(overwrite=True), progress=False)
        assert not (tmp_path / "m2.hdf5").exists()
        line = exc.value.one_line()
        assert "\n" not in line and "env_args" in line
        return line

    assert "env_kwargs.control_freq" in refused(lambda kw: kw.update(control_freq=10))
    assert "env_kwargs.bin1_pos" in refused(lambda kw: kw.update(bin1_pos=[0.1, 0.3, 0.8]))


def test_twin_env_args_of_other_tasks_are_the_sources(twins):
    """(d) a task whose reset places nothing from its arguments (Lift): the twin's env_args are
    the source's, byte for byte, and the provenance says nothing was mirrored."""
    src, twin = twins.twin("lift_lowdim")
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        assert ft["data"].attrs["env_args"] == fs["data"].attrs["env_args"]
        record = json.loads(ft["data"].attrs["mirrorgen"])["env_args"]
    assert record == {"env_kwargs_mirrored": {}, "success_check": None}


def test_demos_with_bins_elsewhere_are_one_error_line(pickplacecan, tmp_path):
    """A file whose demos have their bins at different places has no one twin env_args: one
    ``error:`` line naming the file, the demo and env_args, and no output."""
    from mirrorgen.commands.twin import mirror_file
    from mirrorgen.scene.xml_edit import set_body_pose

    bad = tmp_path / "moved_bin.hdf5"
    shutil.copyfile(pickplacecan, bad)
    with h5py.File(bad, "r+") as f:
        grp = f["data/demo_1"]
        grp.attrs["model_file"] = set_body_pose(_xml(grp), "bin1", np.array([0.1, -0.2, 0.8]),
                                                np.array([1.0, 0.0, 0.0, 0.0]))
    out = tmp_path / "twin.hdf5"
    with pytest.raises(MirrorgenError) as exc:
        mirror_file(bad, out, progress=False)
    line = exc.value.one_line()
    assert "\n" not in line and str(bad) in line and "demo demo_1" in line and "env_args" in line, line
    assert "bin1_pos" in line and not out.exists()


def test_inspect_says_what_env_args_cannot_mirror(twins):
    """``inspect`` of a PickPlaceCan source and of its twin: one line on the env_args the twin gets
    (or got), one on robosuite's success check, which no argument mirrors."""
    from mirrorgen.commands.inspect import inspect_dataset

    src, twin = twins.twin("pickplacecan")
    for path, what in ((src, "the twin's env_args get bin1_pos, bin2_pos"), (twin, "env_args mirrored: bin1_pos")):
        info = inspect_dataset(path)
        notes = info["environment_notes"]
        assert len(notes) == 2 and what in notes[0] and "not_in_bin" in notes[1], notes
        assert all(n in info["scene"]["warnings"] for n in notes)  # shown with the scene's notes
