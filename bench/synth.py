"""The benchmark's input: real recorded Stack demos, tiled into a large robomimic file.

A few demos are recorded once with ``mirrorgen record`` (two 84x84 cameras, as robomimic's
image datasets) and cached in ``bench/.cache/``. A dataset of N demos is then built by
copying whole recorded demos under new names (``demo_i`` is recorded demo ``i % k``), with
HDF5's object copy: chunks, compression and attributes stay exactly what the recorder wrote,
and every demo stays a valid robomimic demo (its states, observations and ``model_file``
agree, so ``mirror``'s checks and ``validate --replay`` work on it). Only names, ``total`` and
the train/valid masks are new. Built files are cached too, keyed by their recipe.

Two kinds of input, as users have them: ``gzip`` (the recorder's own layout: images one frame
per chunk, gzip 4), and ``plain``: no compression and no chunks (contiguous datasets), which is
what robomimic's image extraction writes unless asked to compress, and what many released and
generated files are.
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


KINDS = ("gzip", "plain")


def _rewritten(src: Path, path: Path, *, images: bool) -> Path:
    """``src`` rewritten dataset by dataset without compression or chunks (contiguous), and
    without its ``*_image`` datasets unless ``images`` (cached at ``path``)."""
    if path.exists():
        return path
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")

    def copy(s: h5py.Group, d: h5py.Group) -> None:
        for k, v in s.attrs.items():
            d.attrs[k] = v
        for key, obj in s.items():
            if isinstance(obj, h5py.Group):
                copy(obj, d.create_group(key, track_order=True))
            elif images or not key.endswith("_image"):
                d.create_dataset(key, data=obj[()])
                for k, v in obj.attrs.items():
                    d[key].attrs[k] = v

    with h5py.File(src, "r") as fs, h5py.File(tmp, "w", track_order=True) as fd:
        copy(fs, fd)
    tmp.rename(path)
    return path


def plain(src: Path) -> Path:
    """``src`` without compression or chunks (contiguous datasets; cached)."""
    return _rewritten(src, src.with_name(f"{src.stem}-plain.hdf5"), images=True)


def lowdim(src: Path) -> Path:
    """``src`` without its images (cached): a small low-dim file, for start-up costs."""
    return _rewritten(src, CACHE / f"{src.stem}-lowdim.hdf5", images=False)


def tiled(n_demos: int, log=print, kind: str = "gzip") -> Path:
    """A robomimic file of ``n_demos`` demos tiled from the recorded ones (cached); ``kind``
    one of :data:`KINDS`."""
    src = recorded(log)
    if kind == "plain":
        src = plain(src)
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
    n, kind = (int(sys.argv[1]) if len(sys.argv) > 1 else 50), (sys.argv[2] if len(sys.argv) > 2 else "gzip")
    print(json.dumps(describe(tiled(n, kind=kind)), indent=2))
