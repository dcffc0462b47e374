"""Layouts derived from the data: each low-dim slice identified from ``model_file`` + ``states``.

The recordings' ``obs/object`` is identified without the shipped table and must agree with it;
a key robomimic has no rule for (MimicGen's object-centric ``robot0_eef_pos_rel_*``) is
identified and its twin equals the same quantity recomputed from the twin's own states; a slice
that is nothing of the scene, a table that disagrees with the data, and a slice that matches two
things that mirror differently are each one error line naming the key and the slice.
"""
from __future__ import annotations

import json
import shutil

import h5py
import mujoco
import numpy as np
import pytest
from click.testing import CliRunner

from mirrorgen.cli.main import main as main_cli
from mirrorgen.commands.twin import mirror_file
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import matrix_to_quat_xyzw
from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder
from mirrorgen.scene.derived_layout import Candidate, match_columns
from mirrorgen.scene.mjcf import kinematic_model
from mirrorgen.scene.object_state import load_object_layout


def _plan(path, **options):
    b = TwinBuilder(path, MirrorOptions(**options))
    with h5py.File(path, "r") as f:
        b.plan(f)
    return b


def _mirror_cli(*args):
    r = CliRunner().invoke(main_cli, ["--no-config", "mirror", *map(str, args)], catch_exceptions=False)
    return r.exit_code, r.stderr


def _poses(xml: str, states: np.ndarray, body: str):
    """Grip site position/rotation, hand rotation and ``body``'s pose per state (FK, (T, ...))."""
    m = kinematic_model(xml)
    d = mujoco.MjData(m)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "gripper0_grip_site")
    hid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0_right_hand")
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
    out = {k: [] for k in ("p_site", "r_site", "r_hand", "p_b", "r_b")}
    for s in states:
        d.qpos[:] = s[1:1 + m.nq]
        mujoco.mj_kinematics(m, d)
        out["p_site"].append(d.site_xpos[sid].copy())
        out["r_site"].append(d.site_xmat[sid].reshape(3, 3).copy())
        out["r_hand"].append(d.xmat[hid].reshape(3, 3).copy())
        out["p_b"].append(d.xpos[bid].copy())
        out["r_b"].append(d.xmat[bid].reshape(3, 3).copy())
    return {k: np.array(v) for k, v in out.items()}


def _rel_to_cube(xml, states):
    """MimicGen's object-centric observables for Lift's cube: the grip site in the cube frame."""
    p = _poses(xml, states, "cube_main")
    pos = np.einsum("tji,tj->ti", p["r_b"], p["p_site"] - p["p_b"])
    quat = matrix_to_quat_xyzw(np.einsum("tji,tjk->tik", p["r_b"], p["r_site"]), canonical=True)
    return pos, quat


def _edit(src, dst, fn):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for name in f["data"]:
            fn(f["data"][name])
    return dst


@pytest.mark.parametrize("name", ["lift_lowdim", "stack_lowdim", "square_lowdim"])
def test_derived_object_layout_agrees_with_the_table(request, name):
    src = request.getfixturevalue(name)
    b = _plan(src)
    derived = b.layouts["obs/object"]
    shipped = load_object_layout(b.env_args["env_name"])
    assert [(c.start, c.stop, c.kind, c.precision) for c in derived.components] == \
        [(c.start, c.stop, c.kind, c.precision) for c in shipped.components]
    assert "agrees with" in derived.source and all(c.derived_from for c in derived.components)


def test_object_centric_key_is_identified_and_exact_in_the_twin(lift_lowdim, tmp_path):
    def add(g):
        xml = g.attrs["model_file"]
        st = g["states"][()]
        pos, quat = _rel_to_cube(xml, st)
        nxt = np.concatenate([st[1:], st[-1:]])
        npos, nquat = _rel_to_cube(xml, nxt)
        g["obs/robot0_eef_pos_rel_cube"], g["obs/robot0_eef_quat_rel_cube"] = pos, quat
        g["next_obs/robot0_eef_pos_rel_cube"], g["next_obs/robot0_eef_quat_rel_cube"] = npos, nquat

    src = _edit(lift_lowdim, tmp_path / "src.hdf5", add)
    b = _plan(src)
    kinds = {k: [c.kind for c in b.layouts[k].components] for k in b.layouts}
    assert kinds["obs/robot0_eef_pos_rel_cube"] == ["frame_position"]
    assert kinds["obs/robot0_eef_quat_rel_cube"] == ["frame_quat"]
    twin = tmp_path / "twin.hdf5"
    mirror_file(src, twin, progress=False)
    worst = 0.0
    with h5py.File(twin, "r") as f:
        assert json.loads(f["data"].attrs["mirrorgen"])["roles"]["obs/robot0_eef_pos_rel_cube"] == "derived"
        for name in f["data"]:
            g = f["data"][name]
            pos, quat = _rel_to_cube(g.attrs["model_file"], g["states"][()])
            got_p, got_q = g["obs/robot0_eef_pos_rel_cube"][()], g["obs/robot0_eef_quat_rel_cube"][()]
            worst = max(worst, float(np.abs(got_p - pos).max()), float(np.abs(got_q - quat).max()))
            assert np.all(got_q[:, 3] >= 0)  # the sign mat2quat gives, exactly
    print(f"\nobject-centric keys: worst |twin - FK of twin states| {worst:.1e}")
    assert worst < 1e-6


def test_a_slice_that_is_nothing_of_the_scene_is_one_error_line(lift_lowdim, tmp_path):
    rng = np.random.default_rng(0)

    def add(g):
        for grp in ("obs", "next_obs"):
            x = g[f"{grp}/object"][()]
            del g[f"{grp}/object"]
            g[f"{grp}/object"] = np.concatenate([x, rng.normal(size=(len(x), 1))], axis=1)

    src = _edit(lift_lowdim, tmp_path / "src.hdf5", add)
    code, err = _mirror_cli(src, tmp_path / "twin.hdf5")
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "key obs/object" in err and "columns from 10 on" in err and "nearest candidates" in err, err
    assert not (tmp_path / "twin.hdf5").exists()


def test_a_table_that_disagrees_with_the_data_fails_naming_the_slice(lift_lowdim, tmp_path):
    """obs/object[7:10] holds the cube in the eef frame instead of the table's displacement."""
    def swap(g):
        xml, st = g.attrs["model_file"], g["states"][()]
        for grp, rows in (("obs", st), ("next_obs", np.concatenate([st[1:], st[-1:]]))):
            p = _poses(xml, rows, "cube_main")
            x = g[f"{grp}/object"][()]
            x[:, 7:10] = np.einsum("tji,tj->ti", p["r_hand"], p["p_b"] - p["p_site"])
            g[f"{grp}/object"][...] = x

    src = _edit(lift_lowdim, tmp_path / "src.hdf5", swap)
    code, err = _mirror_cli(src, tmp_path / "twin.hdf5")
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "slice [7:10]" in err and "gripper_to_cube_pos" in err and "eef_frame_position" in err, err
    # --object-layout overrides both
    lay = {"components": [dict(name="cube_pos", start=0, stop=3, kind="world_position", body="cube_main"),
                          dict(name="cube_quat", start=3, stop=7, kind="world_quat", body="cube_main"),
                          dict(name="cube_in_eef", start=7, stop=10, kind="eef_frame_position", body="cube_main")]}
    (tmp_path / "lay.json").write_text(json.dumps(lay))
    code, err = _mirror_cli(src, tmp_path / "twin.hdf5", "--object-layout", tmp_path / "lay.json")
    assert code == 0, err


def test_a_slice_matching_two_things_that_mirror_apart_is_ambiguous():
    t = np.linspace(0, 1, 20)[:, None]
    data = np.hstack([t, t, t])
    a = Candidate("world_position of body a", data.copy(), data.copy(), {"kind": "world_position"})
    b = Candidate("eef_frame_position of body b", data.copy(), -data, {"kind": "eef_frame_position"})
    same = Candidate("world_position of site a0", data.copy(), data.copy(), {"kind": "world_position"})
    assert match_columns("obs/x", data, [a, same])[0][2] is a  # agree in the twin: one thing
    with pytest.raises(MirrorgenError) as e:
        match_columns("obs/x", data, [a, b])
    msg = e.value.one_line()
    assert "key obs/x" in msg and "slice [0:3]" in msg and "body a" in msg and "body b" in msg
    assert "mirror differently" in msg
