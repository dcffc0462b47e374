"""The benchmark's input: real recorded Stack demos, tiled into a large robomimic file.

A few demos are recorded once with ``mirrorgen record`` (two 84x84 cameras, as robomimic's
image datasets) and cached in ``bench/.cache/``. A dataset of N demos is then built by
copying whole recorded demos under new names (``demo_i`` is recorded demo ``i % k``), with
HDF5's object copy: chunks, compression and attributes stay exactly what the recorder wrote,
and every demo stays a valid robomimic demo (its states, observations and ``model_file``
agree, so ``mirror``'s checks and ``validate --replay`` work on it). Only names, ``total`` and
the train/valid masks are new. Built files are cached too, keyed by their recipe.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

CACHE = Path(__file__).resolve().parent / ".cache"
RECORD = {"task": "Stack", "demos": 4, "seed": 0, "cameras": "agentview,robot0_eye_in_hand", "image_size": 84}


def recorded(log=print) -> Path:
    """The recorded demos (recorded on first use, ~1-2 min)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    tag = "stack{demos}-s{seed}-{image_size}".format(**RECORD)
    path = CACHE / f"recorded-{tag}.hdf5"
    if not path.exists():
        log(f"recording {RECORD['demos']} {RECORD['task']} demos with cameras into {path} (once)")
        cmd = [sys.executable, "-m", "mirrorgen", "record", str(path), "--task", RECORD["task"],
               "--demos", str(RECORD["demos"]), "--seed", str(RECORD["seed"]), "--cameras", RECORD["cameras"],
               "--image-size", str(RECORD["image_size"]), "-q"]
        subprocess.run(cmd, check=True, env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    return path


def tiled(n_demos: int, log=print) -> Path:
    """A robomimic file of ``n_demos`` demos tiled from the recorded ones (cached)."""
    src = recorded(log)
    path = CACHE / f"{src.stem}-x{n_demos}.hdf5"
    if path.exists():
        return path
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with h5py.File(src, "r") as f, h5py.File(tmp, "w", track_order=True) as out:
        names = sorted(f["data"].keys(), key=lambda n: int(n.split("_")[1]))
        data = out.create_group("data", track_order=True)
        total = 0
        for i in range(n_demos):
            name = f"demo_{i}"
            f.copy(f["data"][names[i % len(names)]], data, name=name)
            total += int(data[name].attrs["num_samples"])
        for k, v in f["data"].attrs.items():
            data.attrs[k] = v
        data.attrs["total"] = total
        all_names = [f"demo_{i}" for i in range(n_demos)]
        n_valid = max(1, n_demos // 10) if n_demos > 1 else 0
        order = np.random.default_rng(0).permutation(n_demos)
        valid = sorted((all_names[i] for i in order[:n_valid]), key=lambda n: int(n.split("_")[1]))
        train = sorted((all_names[i] for i in order[n_valid:]), key=lambda n: int(n.split("_")[1]))
        mask = out.create_group("mask")
        for key, members in (("train", train), ("valid", valid)):
            mask.create_dataset(key, data=np.array([m.encode() for m in members], dtype=f"S{len(all_names[-1])}"))
    tmp.rename(path)
    return path


def describe(path: Path) -> dict:
    """Sizes of a built input: demos, steps, bytes on disk and uncompressed."""
    raw = 0
    images = 0
    with h5py.File(path, "r") as f:
        data = f["data"]
        demos = len(data)
        steps = int(data.attrs["total"])
        largest = 0

        def visit(_, obj):
            nonlocal raw, images
            if isinstance(obj, h5py.Dataset):
                raw += obj.size * obj.dtype.itemsize
                if obj.ndim == 4:
                    images += obj.size * obj.dtype.itemsize

        for name in data:
            before = raw
            data[name].visititems(visit)
            largest = max(largest, raw - before)
        env = json.loads(data.attrs["env_args"])
    return {"path": str(path), "demos": demos, "steps": steps, "file_bytes": path.stat().st_size,
            "uncompressed_bytes": raw, "image_bytes": images, "largest_demo_bytes": largest,
            "env_name": env["env_name"], "cameras": env["env_kwargs"].get("camera_names")}


if __name__ == "__main__":
    print(json.dumps(describe(tiled(int(sys.argv[1]) if len(sys.argv) > 1 else 50)), indent=2))
