"""MimicGen-format input: no next_obs / rewards / dones / mask, per-demo datagen_info.

The file is made from a recorded robomimic file the way MimicGen writes its generated
datasets: `datagen_info/eef_pose` and `target_pose` (4x4 grip-site poses), `object_poses/<name>`
(4x4), `subtask_term_signals/<name>`, `gripper_action`. The twin's datagen_info must be the
mirror of the scene it describes: the same poses recomputed from the twin's own states.
"""
from __future__ import annotations

import json
import shutil

import h5py
import mujoco
import numpy as np
import pytest

from mirrorgen.geometry.controller_targets import osc_targets
from mirrorgen.scene.mjcf import kinematic_model
from mirrorgen.commands.twin import mirror_file

pytestmark = pytest.mark.sim


def _poses_from_states(xml, states):
    """Grip-site and free-object world poses (T, 4, 4) for each state, by forward kinematics."""
    model = kinematic_model(xml)
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "gripper0_grip_site")
    bodies = {model.body(model.jnt_bodyid[j]).name: model.jnt_bodyid[j]
              for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE}
    eef, objs = [], {b: [] for b in bodies}
    for s in states:
        data.qpos[:] = s[1:1 + model.nq]
        mujoco.mj_kinematics(model, data)
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = data.site_xmat[site].reshape(3, 3), data.site_xpos[site]
        eef.append(X)
        for b, i in bodies.items():
            Y = np.eye(4)
            Y[:3, :3], Y[:3, 3] = data.xmat[i].reshape(3, 3), data.xpos[i]
            objs[b].append(Y)
    return np.array(eef), {b: np.array(v) for b, v in objs.items()}


def _to_mimicgen(src, dst):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        cfg = json.loads(f["data"].attrs["env_args"])["env_kwargs"]["controller_configs"]
        del f["mask"]
        f["data"].attrs["env_args"] = f["data"].attrs["env_args"]
        for d in f["data"]:
            g = f["data"][d]
            for k in ("next_obs", "rewards", "dones"):
                del g[k]
            eef, objs = _poses_from_states(g.attrs["model_file"], g["states"][()])
            info = g.create_group("datagen_info")
            info["eef_pose"] = eef
            info["target_pose"] = osc_targets(eef[:, :3, 3], eef[:, :3, :3], g["actions"][()], cfg)
            op = info.create_group("object_poses")
            for b, poses in objs.items():
                if poses[0, 2, 3] < 5:  # robosuite parks unused objects far away
                    op[b.replace("_main", "").lower()] = poses
            T = len(g["actions"])
            sig = info.create_group("subtask_term_signals")
            sig["grasp"] = (np.arange(T) > T // 2).astype(np.int64)
            info["gripper_action"] = g["actions"][:, 6:7]
            g.attrs["src_demo_inds"] = [0]


@pytest.mark.parametrize("name", ["stack_lowdim", "square_lowdim"])
def test_mimicgen_file_mirrors_with_its_datagen_info(request, tmp_path, name):
    src = tmp_path / "mimicgen.hdf5"
    _to_mimicgen(request.getfixturevalue(name), src)
    twin = tmp_path / "twin.hdf5"
    mirror_file(src, twin, progress=False)
    worst = 0.0
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        assert "mask" not in ft
        for d in list(fs["data"])[:8]:
            gs, gt = fs["data"][d], ft["data"][d]
            assert "next_obs" not in gt and "rewards" not in gt and "dones" not in gt
            np.testing.assert_array_equal(gt.attrs["src_demo_inds"], gs.attrs["src_demo_inds"])
            eef, objs = _poses_from_states(gt.attrs["model_file"], gt["states"][()])
            worst = max(worst, np.abs(gt["datagen_info/eef_pose"][()] - eef).max())
            for k in gt["datagen_info/object_poses"]:
                body = {b.replace("_main", "").lower(): b for b in objs}[k]
                got, want = gt["datagen_info/object_poses"][k][()], objs[body]
                np.testing.assert_allclose(got[:, :3, 3], want[:, :3, 3], atol=1e-6)
                # the object's orientation up to its own proper symmetries: same geometry, so the
                # rotation difference maps the object's symmetry axes onto themselves
                diff = np.einsum("tji,tjk->tik", got[:, :3, :3], want[:, :3, :3])
                assert np.allclose(np.abs(diff), np.round(np.abs(diff)), atol=1e-6)
            np.testing.assert_array_equal(gt["datagen_info/subtask_term_signals/grasp"][()],
                                          gs["datagen_info/subtask_term_signals/grasp"][()])
            np.testing.assert_array_equal(gt["datagen_info/gripper_action"][()], gs["datagen_info/gripper_action"][()])
            # the mirrored target pose is the target the mirrored actions command
            cfg = json.loads(ft["data"].attrs["env_args"])["env_kwargs"]["controller_configs"]
            tgt = osc_targets(eef[:, :3, 3], eef[:, :3, :3], gt["actions"][()], cfg)
            np.testing.assert_allclose(gt["datagen_info/target_pose"][()], tgt, atol=1e-6)
    print(f"\n{name}: twin datagen_info eef_pose vs FK of twin states: {worst:.2e}")
    assert worst < 1e-6
