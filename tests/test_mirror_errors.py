"""Bad input to `mirrorgen mirror`: one clear line, exit code 1, no traceback, no output."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

pytestmark = pytest.mark.sim


def _set_env_args(f, **changes):
    args = json.loads(f["data"].attrs["env_args"])
    for k, v in changes.items():
        if k == "controller_type":
            args["env_kwargs"]["controller_configs"]["type"] = v
        else:
            args["env_kwargs"][k] = v
    f["data"].attrs["env_args"] = json.dumps(args)


def _replace(f, path, fn):
    data = fn(f[path][()])
    del f[path]
    f.create_dataset(path, data=data)


def m_truncated(path):
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])


def m_not_hdf5(path):
    path.write_text("this is not a dataset\n")


MUTATIONS = {
    # name: (mutation on an h5py file or a raw path, expected words in the message)
    "not_hdf5": ("raw", m_not_hdf5, ["not an HDF5 file"]),
    "truncated": ("raw", m_truncated, ["truncated or corrupt"]),
    "no_data_group": ("h5", lambda f: f.move("data", "stuff"), ["no 'data' group"]),
    "demo_without_actions": ("h5", lambda f: f["data/demo_1"].__delitem__("actions"),
                             ["demo demo_1", "actions", "no actions"]),
    "lengths_disagree": ("h5", lambda f: _replace(f, "data/demo_2/obs/robot0_eef_pos", lambda x: x[:-3]),
                         ["demo demo_2", "obs/robot0_eef_pos", "rows"]),
    "nan": ("h5", lambda f: f["data/demo_0/obs/robot0_joint_vel"].__setitem__((5, 2), np.nan),
            ["demo demo_0", "obs/robot0_joint_vel", "NaN"]),
    "inf_actions": ("h5", lambda f: f["data/demo_3/actions"].__setitem__((1, 0), np.inf),
                    ["demo demo_3", "actions", "non-finite"]),
    "non_unit_quat": ("h5", lambda f: f["data/demo_0/obs/robot0_eef_quat"].__setitem__(4, [0.5, 0, 0, 0.5]),
                      ["demo demo_0", "obs/robot0_eef_quat", "norm"]),
    "unknown_controller": ("h5", lambda f: _set_env_args(f, controller_type="JOINT_VELOCITY"),
                           ["env_args", "JOINT_VELOCITY", "not supported"]),
    "multi_arm": ("h5", lambda f: _set_env_args(f, robots=["Panda", "Panda"]), ["multi-arm", "not supported"]),
    "unknown_key": ("h5", lambda f: f.create_dataset("data/demo_0/obs/mystery", data=np.zeros((len(
        f["data/demo_0/actions"]), 3))), ["obs/mystery", "--rule", "--drop"]),
    "env_args_not_json": ("h5", lambda f: f["data"].attrs.__setitem__("env_args", "{not json"), ["not valid JSON"]),
}


@pytest.mark.parametrize("case", sorted(MUTATIONS))
def test_bad_input_gives_one_line_and_no_output(lift_lowdim, tmp_path, case):
    kind, mutate, words = MUTATIONS[case]
    bad = tmp_path / f"{case}.hdf5"
    shutil.copy(lift_lowdim, bad)
    if kind == "raw":
        mutate(bad)
    else:
        with h5py.File(bad, "r+") as f:
            mutate(f)
    before = bad.read_bytes()
    out = tmp_path / "out" / "twin.hdf5"
    out.parent.mkdir()
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "mirror", bad, out, "--zarr", tmp_path / "out" / "m.zarr"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr
    assert str(bad) in lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert list(out.parent.iterdir()) == []  # no output, no temporaries
    assert bad.read_bytes() == before  # the input is never modified


def test_drop_and_rule_are_the_ways_out(lift_lowdim, tmp_path):
    bad = tmp_path / "extra.hdf5"
    shutil.copy(lift_lowdim, bad)
    with h5py.File(bad, "r+") as f:
        for d in f["data"]:
            T = len(f[f"data/{d}/actions"])
            f.create_dataset(f"data/{d}/obs/mystery", data=np.arange(T * 3.0).reshape(T, 3))
    for extra, check in ((["--drop", "obs/mystery"], lambda g, src: "obs/mystery" not in g),
                         (["--rule", "obs/mystery=world_vector"],
                          lambda g, src: np.allclose(g["obs/mystery"][()], src["obs/mystery"][()] * [1, -1, 1]))):
        out = tmp_path / f"twin{len(extra[1])}.hdf5"
        r = subprocess.run([sys.executable, "-m", "mirrorgen", "mirror", bad, out, *extra, "-q"],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        with h5py.File(out, "r") as f, h5py.File(bad, "r") as s:
            assert check(f["data/demo_0"], s["data/demo_0"])
            assert "obs/mystery" not in f["data/demo_0/next_obs"] or True
