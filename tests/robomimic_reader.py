"""Read HDF5 files the way robomimic 0.3.0 does, and report what it saw (run in the reader venv).

Not a test module: ``tests/test_readers.py`` runs it with the Python of a separate venv that
holds robomimic 0.3.0 (``--no-deps``), the CPU build of torch and the few packages robomimic's
dataset code imports, then checks the JSON it prints. Everything robomimic offers is called as
robomimic ships it; the only detour is ``robomimic.utils.file_utils``, whose module imports
pull in the training stack (``robomimic.algo`` -> ``torchvision``, which cannot load beside
the CPU torch here): its two dataset functions are compiled from the installed file itself
and run with the names they use, so the code that runs is robomimic's own.

Values are compared with an independent numpy reading of the same file: for each index of the
dataset, the demo and time step it stands for, the frames ``t - (frame_stack - 1) ..
t + seq_length - 1`` clipped to the demo (robomimic pads by repeating the edge frame).
Anything robomimic warns about (``warnings`` or its own ``ROBOMIMIC WARNING`` prints) is
collected and reported; the test treats any as a failure.
"""
from __future__ import annotations

import ast
import contextlib
import io
import json
import os
import runpy
import sys
import types
import warnings
from collections import OrderedDict

import h5py
import numpy as np

with warnings.catch_warnings(record=True) as _import_warnings:
    warnings.simplefilter("always")
    import torch
    import torch.utils.data

    import robomimic
    import robomimic.envs.env_base as EB
    import robomimic.utils.dataset as DatasetUtils
    import robomimic.utils.env_utils as EnvUtils
    import robomimic.utils.log_utils as LogUtils
    import robomimic.utils.obs_utils as ObsUtils

ROBOMIMIC_DIR = os.path.dirname(robomimic.__file__)
torch.set_num_threads(1)   # small batches on a shared CI machine: threads only contend


def file_utils_functions(*names):
    """robomimic.utils.file_utils' own functions, without executing the module's imports."""
    path = os.path.join(ROBOMIMIC_DIR, "utils", "file_utils.py")
    with open(path) as f:
        tree = ast.parse(f.read(), path)
    picked = [node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name in names]
    assert sorted(n.name for n in picked) == sorted(names), f"{names} not all in {path}"
    namespace = {"os": os, "h5py": h5py, "json": json, "np": np, "OrderedDict": OrderedDict,
                 "ObsUtils": ObsUtils}
    exec(compile(ast.Module(body=picked, type_ignores=[]), path, "exec"), namespace)
    return [namespace[n] for n in names]


get_env_metadata_from_dataset, get_shape_metadata_from_dataset = file_utils_functions(
    "get_env_metadata_from_dataset", "get_shape_metadata_from_dataset")


class Captured:
    """Python warnings, robomimic's warning buffer and everything printed, during a block."""

    def __init__(self):
        self.warnings: list[str] = []
        self.stdout = io.StringIO()
        self.stderr = io.StringIO()

    @contextlib.contextmanager
    def __call__(self):
        LogUtils.WARNINGS_BUFFER.clear()
        with warnings.catch_warnings(record=True) as caught, \
                contextlib.redirect_stdout(self.stdout), contextlib.redirect_stderr(self.stderr):
            warnings.simplefilter("always")
            try:
                yield self
            finally:
                self.warnings += [f"{w.category.__name__}: {w.message}" for w in caught]
                self.warnings += [str(m) for m in LogUtils.WARNINGS_BUFFER]
                LogUtils.WARNINGS_BUFFER.clear()

    def report(self) -> dict:
        out, err = self.stdout.getvalue(), self.stderr.getvalue()
        # printed lines that mention a warning, beyond the buffered ones already listed
        printed = [line for line in (out + "\n" + err).splitlines()
                   if "warn" in line.lower() and not any(line.strip() in w for w in self.warnings)]
        return {"warnings": self.warnings + printed, "stdout": out[-4000:]}


# -- get_dataset_info.py ----------------------------------------------------------------------
def dataset_info(path: str, filter_key: str | None = None) -> dict:
    """Run robomimic's scripts/get_dataset_info.py (as ``__main__``) and parse what it prints."""
    script = os.path.join(ROBOMIMIC_DIR, "scripts", "get_dataset_info.py")
    argv = [script, "--dataset", path, "--verbose"] + (["--filter_key", filter_key] if filter_key else [])
    cap, old_argv = Captured(), sys.argv
    error = None
    try:
        sys.argv = argv
        with cap():
            runpy.run_path(script, run_name="__main__")
    except BaseException as exc:   # the script raises a bare Exception for out-of-range actions
        error = f"{type(exc).__name__}: {exc}"
    finally:
        sys.argv = old_argv
    text = cap.stdout.getvalue()
    out = {"error": error, **cap.report(), "filter_keys": {}, "episodes": {}}
    lines = text.splitlines()
    for line in lines:
        for label, key in (("total transitions: ", "total_transitions"),
                           ("total trajectories: ", "total_trajectories"),
                           ("action min: ", "action_min"), ("action max: ", "action_max")):
            if line.startswith(label):
                out[key] = float(line[len(label):])
        if line.startswith("filter key ") and " with " in line:
            name, rest = line[len("filter key "):].split(" with ", 1)
            out["filter_keys"][name] = int(rest.split()[0])
        if line.startswith("episode ") and " with " in line:
            name, rest = line[len("episode "):].split(" with ", 1)
            out["episodes"][name] = int(rest.split()[0])
    if "==== Env Meta ====" in lines:
        start = lines.index("==== Env Meta ====") + 1
        end = lines.index("==== Dataset Structure ====")
        out["env_meta"] = json.loads("\n".join(lines[start:end]))
    return out


# -- file_utils / env_utils -------------------------------------------------------------------
def metadata(path: str, obs_spec: dict, env_version: str) -> dict:
    """What train.py reads before building a model: env meta, then shapes (after the obs specs)."""
    obs_keys = obs_spec["low_dim"] + obs_spec["rgb"]
    cap = Captured()
    with cap():
        ObsUtils.initialize_obs_utils_with_obs_specs(obs_modality_specs={"obs": obs_spec})
        env_meta = get_env_metadata_from_dataset(dataset_path=path)
        shape_meta = get_shape_metadata_from_dataset(dataset_path=path, all_obs_keys=obs_keys, verbose=True)
        is_robosuite = EnvUtils.is_robosuite_env(env_meta=env_meta)
        # check_env_version reads only env.version: the installed robosuite's, given by the caller.
        EnvUtils.check_env_version(types.SimpleNamespace(version=env_version), env_meta)
    return {
        **cap.report(),
        "env_meta": env_meta, "is_robosuite": bool(is_robosuite),
        "env_type": EnvUtils.get_env_type(env_meta=env_meta), "robosuite_type": EB.EnvType.ROBOSUITE_TYPE,
        "ac_dim": int(shape_meta["ac_dim"]), "use_images": bool(shape_meta["use_images"]),
        "all_shapes": {k: list(v) for k, v in shape_meta["all_shapes"].items()},
        "all_obs_keys": list(shape_meta["all_obs_keys"]),
    }


# -- SequenceDataset --------------------------------------------------------------------------
def read_demos(f: h5py.File, demos, obs_keys, dataset_keys) -> dict:
    """The reference: each demo's arrays, read whole with plain h5py."""
    out = {}
    for demo in demos:
        g = f["data"][demo]
        arrays = {k: g[k][()] for k in dataset_keys}
        for group in ("obs", "next_obs"):
            arrays.update({f"{group}/{k}": g[group][k][()] for k in obs_keys if group in g})
        out[demo] = (len(arrays["actions"]), arrays)   # the true length, not the attribute
    return out


def expected_item(ref: dict, demo: str, t: int, cfg: dict, obs_keys, dataset_keys) -> dict:
    T, arrays = ref[demo]
    idx = np.clip(np.arange(t - (cfg["frame_stack"] - 1), t + cfg["seq_length"]), 0, T - 1)
    item = {k: arrays[k][idx] for k in dataset_keys}
    for group in ("obs", "next_obs"):
        item[group] = {k: arrays[f"{group}/{k}"][idx] for k in obs_keys}
    if cfg.get("goal_mode") == "last":
        item["goal_obs"] = {k: arrays[f"next_obs/{k}"][T - 1] for k in obs_keys}
    return item


def index_map(ref: dict, demos: list[str], cfg: dict) -> list[tuple[str, int]]:
    """(demo, t) of each dataset index, from the padding rules in SequenceDataset's docstring."""
    out = []
    for demo in demos:
        T = ref[demo][0]
        first = 0 if cfg["pad_frame_stack"] else cfg["frame_stack"] - 1
        last = T if cfg["pad_seq_length"] else T - (cfg["seq_length"] - 1)
        out += [(demo, t) for t in range(first, max(last, first + 1))]
    return out


def compare(got, want, where, stats, mismatches):
    got = got.numpy() if isinstance(got, torch.Tensor) else np.asarray(got)
    want = np.asarray(want)
    stats.setdefault(where.split("[")[0], set()).add(got.dtype.str)
    if got.shape != want.shape or not np.array_equal(got, want.astype(got.dtype)):
        mismatches.append(f"{where}: got {got.dtype}{got.shape}, want {want.dtype}{want.shape}")


def sequence_dataset(path: str, cfg: dict, obs_spec: dict, batch_size: int = 16) -> dict:
    obs_keys = obs_spec["low_dim"] + obs_spec["rgb"]
    dataset_keys = cfg["dataset_keys"]
    kwargs = dict(hdf5_path=path, obs_keys=obs_keys, dataset_keys=dataset_keys,
                  frame_stack=cfg["frame_stack"], seq_length=cfg["seq_length"],
                  pad_frame_stack=cfg["pad_frame_stack"], pad_seq_length=cfg["pad_seq_length"],
                  get_pad_mask=cfg.get("get_pad_mask", False), goal_mode=cfg.get("goal_mode"),
                  hdf5_cache_mode=cfg["hdf5_cache_mode"], hdf5_use_swmr=True, hdf5_normalize_obs=False,
                  filter_by_attribute=cfg.get("filter_key"), load_next_obs=True)
    cap = Captured()
    mismatches: list[str] = []
    dtypes: dict[str, set] = {}
    n_items = 0
    processed_max_err = 0.0
    # the reference reading opens the file as SequenceDataset does (h5py refuses mixed SWMR flags)
    with cap(), h5py.File(path, "r", swmr=True, libver="latest") as f:
        ObsUtils.initialize_obs_utils_with_obs_specs(obs_modality_specs={"obs": obs_spec})
        ds = DatasetUtils.SequenceDataset(**kwargs)
        if cfg.get("filter_key"):
            want_demos = sorted((d.decode() for d in f["mask"][cfg["filter_key"]][()]), key=lambda d: int(d[5:]))
        else:
            want_demos = sorted(f["data"], key=lambda d: int(d[5:]))
        ref = read_demos(f, want_demos, obs_keys, ("actions", *dataset_keys))
        index = index_map(ref, want_demos, cfg)
        loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=0,
                                             drop_last=False)
        seq = cfg["frame_stack"] - 1 + cfg["seq_length"]
        for b, batch in enumerate(loader):
            B = len(batch["actions"])
            for j in range(B):
                i = b * batch_size + j
                demo, t = index[i]
                want = expected_item(ref, demo, t, cfg, obs_keys, dataset_keys)
                for k in dataset_keys:
                    compare(batch[k][j], want[k], f"{k}[{i}]", dtypes, mismatches)
                for group in ("obs", "next_obs", "goal_obs"):
                    if group in want:
                        for k in obs_keys:
                            compare(batch[group][k][j], want[group][k], f"{group}/{k}[{i}]", dtypes, mismatches)
                if cfg.get("get_pad_mask"):
                    T = ref[demo][0]
                    frames = np.arange(t - (cfg["frame_stack"] - 1), t + cfg["seq_length"])
                    mask = ((frames >= 0) & (frames < T))[:, None]
                    compare(batch["pad_mask"][j], mask, f"pad_mask[{i}]", dtypes, mismatches)
                n_items += 1
            # What an algorithm does with the batch: ObsUtils.process_obs_dict (rgb -> CHW float / 255).
            processed = ObsUtils.process_obs_dict({k: batch["obs"][k] for k in obs_keys})
            for k in obs_spec["rgb"]:
                raw = batch["obs"][k].numpy()
                want = np.moveaxis(raw.astype(np.float32) / 255.0, -1, -3)
                got = processed[k].numpy()
                assert got.shape == (B, seq, 3, *raw.shape[2:4]), (k, got.shape)
                processed_max_err = max(processed_max_err, float(np.abs(got - want).max()))
            for k in obs_spec["low_dim"]:
                compare(processed[k], batch["obs"][k], f"processed/{k}[{b}]", dtypes, mismatches)
    return {
        **cap.report(),
        "len": len(ds), "expected_len": len(index), "items_checked": n_items,
        "demos": list(ds.demos), "expected_demos": want_demos,
        "mismatches": mismatches[:20], "n_mismatches": len(mismatches),
        "dtypes": {k: sorted(v) for k, v in dtypes.items()},
        "processed_rgb_max_err": processed_max_err,
        "repr": repr(ds),
    }


def guarded(func, *args) -> dict:
    """A reader that raises is a finding to report, not the end of the run."""
    try:
        return func(*args)
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {exc}", "warnings": []}


def main():
    """argv[1]: JSON ``{"env_version", "obs_spec": {"low_dim": [...], "rgb": [...]},
    "configs": {name: SequenceDataset settings}, "files": [{"path", "filter_key", "configs"}]}``."""
    args = json.loads(sys.argv[1])
    out = {
        "versions": {"robomimic": robomimic.__version__, "torch": torch.__version__,
                     "numpy": np.__version__, "h5py": h5py.__version__},
        "import_warnings": [f"{w.category.__name__}: {w.message}" for w in _import_warnings]
                           + [str(m) for m in LogUtils.WARNINGS_BUFFER],
        "files": {},
    }
    LogUtils.WARNINGS_BUFFER.clear()
    for spec in args["files"]:
        path = spec["path"]
        with h5py.File(path, "r") as f:
            masks = sorted(f["mask"]) if "mask" in f else []
        rep = {"masks": masks, "dataset_info": {"all": dataset_info(path)}}
        for key in masks:
            rep["dataset_info"][key] = dataset_info(path, key)
        rep["metadata"] = guarded(metadata, path, args["obs_spec"], args["env_version"])
        rep["sequence"] = {}
        for name in spec["configs"]:
            cfg = dict(args["configs"][name])
            if cfg.pop("use_filter_key", False):   # the filter key the caller chose for this file
                cfg["filter_key"] = spec["filter_key"]
            rep["sequence"][name] = guarded(sequence_dataset, path, cfg, args["obs_spec"])
            rep["sequence"][name]["filter_key"] = cfg.get("filter_key")
        out["files"][path] = rep
    print(json.dumps(out))


if __name__ == "__main__":
    main()
