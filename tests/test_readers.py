"""robomimic 0.3.0 itself reads what mirrorgen writes: the twin, the KEPT file and the merged file.

robomimic's declared dependencies (egl_probe, torchvision) do not install beside the CPU torch
of this machine, so the reader venv (``tests/venvs.py``, cached) holds ``torch==2.13.0``, the
packages robomimic's dataset code imports, and ``robomimic==0.3.0`` installed ``--no-deps``.
``tests/robomimic_reader.py`` runs there once per session on every file and prints JSON:

- robomimic's ``scripts/get_dataset_info.py`` (totals, filter keys, env meta, per-demo
  ``num_samples``, the [-1, 1] action check), once per filter key too;
- ``file_utils.get_env_metadata_from_dataset`` / ``get_shape_metadata_from_dataset`` and
  ``env_utils.check_env_version`` against the installed robosuite's version;
- ``SequenceDataset`` (low-dim and rgb obs keys, actions/rewards/dones, seq_length 10, frame
  stacking, padding, goal, filter keys, cache modes low_dim / all / none) through a torch
  DataLoader, every item compared with the file's own arrays, and ``process_obs_dict``.

Any warning robomimic gives (Python's or its own ``ROBOMIMIC WARNING`` prints) fails the test.
A corrupted copy (one ``num_samples`` off by one, a wrong ``env_version``) shows the checks bite.
"""
from __future__ import annotations

import importlib.metadata
import json
import shutil
import sys
from pathlib import Path

import h5py
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from venvs import run  # noqa: E402

READER = Path(__file__).with_name("robomimic_reader.py")

OBS_SPEC = {
    "low_dim": ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"],
    "rgb": ["agentview_image", "robot0_eye_in_hand_image"],
}
KEYS = ["actions", "rewards", "dones"]
#: SequenceDataset settings as robomimic's BC-RNN / diffusion-policy configs use them.
CONFIGS = {
    "low_dim_cache": dict(dataset_keys=KEYS, frame_stack=1, seq_length=10, pad_frame_stack=True,
                          pad_seq_length=True, hdf5_cache_mode="low_dim", get_pad_mask=True,
                          use_filter_key=True),
    "all_cache": dict(dataset_keys=KEYS, frame_stack=2, seq_length=10, pad_frame_stack=True,
                      pad_seq_length=True, hdf5_cache_mode="all", goal_mode="last"),
    "no_cache": dict(dataset_keys=KEYS, frame_stack=3, seq_length=10, pad_frame_stack=False,
                     pad_seq_length=False, hdf5_cache_mode=None),
}




def _cli(*args):
    return run([sys.executable, "-m", "mirrorgen", *args], timeout=900)


@pytest.fixture(scope="module")
def outputs(stack_images, tmp_path_factory):
    """Real outputs of the command line: twin, KEPT file of a replay, merged file; plus a broken copy."""
    d = tmp_path_factory.mktemp("readers")
    files = {name: d / f"{name}.hdf5" for name in ("twin", "kept", "merged", "broken")}
    _cli("mirror", stack_images, files["twin"], "-q")
    _cli("validate", "--replay", files["twin"], "-o", files["kept"], "--report", d / "replay.json", "-q")
    _cli("merge", stack_images, files["twin"], files["merged"], "-q")
    shutil.copyfile(files["twin"], files["broken"])
    with h5py.File(files["broken"], "r+") as f:
        g = f["data/demo_0"]
        g.attrs["num_samples"] = len(g["actions"]) - 1
        env_args = json.loads(f["data"].attrs["env_args"])
        f["data"].attrs["env_args"] = json.dumps({**env_args, "env_version": "0.0.1"})
    assert json.loads((d / "replay.json").read_text())["kept"] == 2
    return files


@pytest.fixture(scope="module")
def report(robomimic_env, outputs, tmp_path_factory):
    args = {
        "env_version": importlib.metadata.version("robosuite"),
        "obs_spec": OBS_SPEC, "configs": CONFIGS,
        "files": [
            {"path": str(outputs["twin"]), "filter_key": "valid", "configs": list(CONFIGS)},
            {"path": str(outputs["kept"]), "filter_key": "train", "configs": list(CONFIGS)},
            {"path": str(outputs["merged"]), "filter_key": "mirrored", "configs": ["low_dim_cache"]},
            {"path": str(outputs["broken"]), "filter_key": None, "configs": ["no_cache"]},
        ],
    }
    proc = run([robomimic_env["python"], READER, json.dumps(args)], timeout=600,
               cwd=tmp_path_factory.mktemp("reader_cwd"))
    out = json.loads(proc.stdout)
    assert out["versions"]["robomimic"] == "0.3.0" and out["versions"]["numpy"].startswith("2.")
    return {name: out["files"][str(path)] for name, path in outputs.items()} | {"_": out}


GOOD = ("twin", "kept", "merged")


def _demos(f, filter_key=None) -> list[str]:
    names = [n.decode() for n in f["mask"][filter_key][()]] if filter_key else list(f["data"])
    return sorted(names, key=lambda n: int(n[5:]))


@pytest.mark.sim
def test_robomimic_imports_without_warnings(report):
    assert report["_"]["import_warnings"] == []
    assert report["_"]["versions"]["torch"].startswith("2.13.0")


@pytest.mark.sim
@pytest.mark.parametrize("name", GOOD)
def test_get_dataset_info_accepts_the_file(report, outputs, name):
    rep = report[name]
    with h5py.File(outputs[name], "r") as f:
        lengths = {n: len(f["data"][n]["actions"]) for n in f["data"]}
        masks = {k: _demos(f, k) for k in f["mask"]}
        env_args = json.loads(f["data"].attrs["env_args"])
        assert int(f["data"].attrs["total"]) == sum(lengths.values())
    if name == "merged":
        assert {"original", "mirrored"} <= set(masks)
    assert rep["masks"] == sorted(masks) and masks
    info = rep["dataset_info"]["all"]
    assert info["error"] is None and info["warnings"] == [], info
    assert info["total_transitions"] == sum(lengths.values())
    assert info["total_trajectories"] == len(lengths)
    assert info["episodes"] == lengths                      # num_samples == len(actions)
    assert info["filter_keys"] == {k: len(v) for k, v in masks.items()}
    assert info["env_meta"] == env_args
    assert -1 <= info["action_min"] <= info["action_max"] <= 1
    for key, demos in masks.items():
        sub = rep["dataset_info"][key]
        assert sub["error"] is None and sub["warnings"] == [], (key, sub)
        assert sub["episodes"] == {n: lengths[n] for n in demos}
        assert sub["total_transitions"] == sum(lengths[n] for n in demos)


@pytest.mark.sim
@pytest.mark.parametrize("name", GOOD)
def test_file_utils_metadata(report, outputs, name):
    meta = report[name]["metadata"]
    assert "error" not in meta, meta
    assert meta["warnings"] == [], meta["warnings"]          # includes check_env_version
    with h5py.File(outputs[name], "r") as f:
        demo = f["data"][next(iter(f["data"]))]
        shapes = {k: list(demo["obs"][k].shape[1:]) for k in OBS_SPEC["low_dim"] + OBS_SPEC["rgb"]}
        assert meta["env_meta"] == json.loads(f["data"].attrs["env_args"])
        ac_dim = demo["actions"].shape[1]
    assert {"env_name", "type", "env_kwargs", "env_version"} <= set(meta["env_meta"])
    assert meta["env_meta"]["env_name"] == "Stack" and meta["is_robosuite"]
    assert meta["env_type"] == meta["robosuite_type"]
    assert meta["ac_dim"] == ac_dim == 7 and meta["use_images"]
    for k in OBS_SPEC["low_dim"]:
        assert meta["all_shapes"][k] == shapes[k], k
    for k in OBS_SPEC["rgb"]:
        assert shapes[k] == [84, 84, 3] and meta["all_shapes"][k] == [3, 84, 84], k


@pytest.mark.sim
@pytest.mark.parametrize("name, config", [(n, c) for n in GOOD for c in CONFIGS
                                          if n != "merged" or c == "low_dim_cache"])
def test_sequence_dataset_yields_the_files_values(report, outputs, name, config):
    rep = report[name]["sequence"][config]
    assert "error" not in rep, rep
    assert rep["warnings"] == [], rep["warnings"]
    with h5py.File(outputs[name], "r") as f:
        want_demos = _demos(f, rep["filter_key"])
    if CONFIGS[config].get("use_filter_key"):
        assert rep["filter_key"] is not None and len(want_demos) < len(report[name]["dataset_info"]["all"]["episodes"])
    assert rep["demos"] == rep["expected_demos"] == want_demos
    assert rep["len"] == rep["expected_len"] == rep["items_checked"] > 0
    assert rep["n_mismatches"] == 0, rep["mismatches"]
    assert rep["processed_rgb_max_err"] == 0.0
    dtypes = rep["dtypes"]
    for k in OBS_SPEC["rgb"]:
        assert dtypes[f"obs/{k}"] == dtypes[f"next_obs/{k}"] == ["|u1"]
    cached = CONFIGS[config]["hdf5_cache_mode"] is not None
    assert dtypes["actions"] == (["<f4"] if cached else ["<f8"])
    if CONFIGS[config].get("goal_mode"):
        assert set(OBS_SPEC["rgb"]) <= {k.split("/")[1] for k in dtypes if k.startswith("goal_obs/")}


@pytest.mark.sim
def test_checks_catch_a_broken_file(report, outputs):
    """The same reading on a twin with a wrong num_samples and env_version: it must not pass."""
    rep = report["broken"]
    with h5py.File(outputs["broken"], "r") as f:
        true_len = len(f["data/demo_0/actions"])
    assert rep["dataset_info"]["all"]["episodes"]["demo_0"] == true_len - 1
    assert any("version mismatch" in w for w in rep["metadata"]["warnings"]), rep["metadata"]
    seq = rep["sequence"]["no_cache"]
    assert "error" in seq or seq["len"] != seq["expected_len"] or seq["n_mismatches"] > 0, seq
