"""Streaming writer for robomimic-format HDF5 datasets (h5py only).

Layout written (robomimic v0.1-v0.3 / MimicGen convention)::

    data/                       attrs: total (sum of num_samples), env_args (JSON string)
      demo_0/                   attrs: num_samples, model_file (MJCF XML string)
        actions   (T, A)  float64
        states    (T, S)  float64   (robosuite: [time, qpos, qvel])
        rewards   (T,)    float64
        dones     (T,)    int64
        obs/<key>       low-dim float64 (T, D) (float32 arrays stay float32), images uint8 (T, H, W, 3)
        next_obs/<key>
      demo_1/ ...
    mask/
      train  (N,) |S    demo names as bytes (robomimic's split_train_val)
      valid  (N,) |S

Images are chunked one frame per chunk with gzip level 4; low-dim arrays are stored
uncompressed. Demo groups are created with creation-order tracking, so iterating ``data``
yields demos in the order they were written.

The file is written to a hidden temporary beside the target and renamed into place only when
the ``with`` block exits cleanly (:func:`mirrorgen.atomic.atomic_output`); a crash leaves no
partial output.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping

import h5py
import numpy as np

from mirrorgen.io.atomic import atomic_output
from mirrorgen.errors import MirrorgenError

IMAGE_GZIP_LEVEL = 4
_DEMO_RE = re.compile(r"^demo_(\d+)$")


def demo_sort_key(name: str):
    """Sort ``demo_10`` after ``demo_9`` (robomimic sorts by the integer suffix)."""
    m = _DEMO_RE.match(name)
    return (0, int(m.group(1)), name) if m else (1, 0, name)


def is_image_array(arr: np.ndarray) -> bool:
    """(T, H, W, C) uint8 arrays are images; everything else is low-dim."""
    return arr.ndim == 4 and arr.dtype == np.uint8


def _attr_value(value: Any):
    """Convert a Python value to something h5py stores as an attribute."""
    if isinstance(value, (dict, list, tuple)) and not (
            isinstance(value, (list, tuple)) and value and all(isinstance(v, (int, float)) for v in value)):
        return json.dumps(value, sort_keys=False)
    if isinstance(value, Path):
        return str(value)
    return value


class RobomimicWriter:
    """Write demos one at a time into a robomimic HDF5 file.

    Use as a context manager::

        with RobomimicWriter(path, env_args) as w:
            w.write_demo("demo_0", actions=..., states=..., obs=..., next_obs=...,
                         model_file=xml)
            w.write_mask("train", ["demo_0"])

    ``data_attrs`` are extra attributes of the ``data`` group (dicts/lists are stored as JSON
    strings), e.g. ``{"mirrorgen_record": {...}}``.
    """

    def __init__(self, path: str | os.PathLike, env_args: Mapping, overwrite: bool = False,
                 data_attrs: Mapping[str, Any] | None = None):
        self.path = Path(path)
        self.env_args = dict(env_args)
        try:
            self._env_args_json = json.dumps(self.env_args)
        except TypeError as exc:
            raise MirrorgenError(f"env_args is not JSON-serialisable ({exc})", file=str(self.path),
                                 key="env_args") from exc
        self.overwrite = overwrite
        self.data_attrs = dict(data_attrs or {})
        self.demo_names: list[str] = []
        self.num_samples: dict[str, int] = {}
        self._stack: contextlib.ExitStack | None = None
        self._file: h5py.File | None = None
        self._data: h5py.Group | None = None
        self.tmp_path: Path | None = None

    # -- context management --------------------------------------------------------------
    def __enter__(self) -> "RobomimicWriter":
        stack = contextlib.ExitStack()
        try:
            self.tmp_path = stack.enter_context(atomic_output(self.path, overwrite=self.overwrite))
            self._file = stack.enter_context(h5py.File(self.tmp_path, "w", track_order=True))
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        self._data = self._file.create_group("data", track_order=True)
        return self

    def __exit__(self, exc_type, exc, tb):
        stack, self._stack = self._stack, None
        if stack is None:
            return False
        if exc_type is None:
            try:
                self._finalise()
            except BaseException:
                self._file = self._data = None
                stack.__exit__(*sys.exc_info())  # closes and removes the temporary
                raise
        # closes the h5py file, then renames (success) or removes (exception) the temporary
        try:
            return stack.__exit__(exc_type, exc, tb)
        finally:
            self._file = self._data = None

    def _finalise(self) -> None:
        data = self._data
        data.attrs["total"] = int(sum(self.num_samples.values()))
        data.attrs["env_args"] = self._env_args_json
        for key, value in self.data_attrs.items():
            data.attrs[key] = _attr_value(value)
        self._file.flush()

    def _require_open(self) -> h5py.Group:
        if self._data is None or self._stack is None:
            raise MirrorgenError("RobomimicWriter used outside its `with` block", file=str(self.path))
        return self._data

    # -- writing ---------------------------------------------------------------------------
    @property
    def total(self) -> int:
        return int(sum(self.num_samples.values()))

    def next_demo_name(self) -> str:
        return f"demo_{len(self.demo_names)}"

    def set_data_attr(self, key: str, value: Any) -> None:
        """Set an attribute of the ``data`` group (written on exit, JSON for dicts/lists)."""
        self.data_attrs[key] = value

    def write_demo(self, name: str | None, *, actions, states, obs: Mapping[str, Any],
                   next_obs: Mapping[str, Any] | None = None, rewards=None, dones=None,
                   model_file: str, attrs: Mapping[str, Any] | None = None,
                   extra_groups: Mapping[str, Any] | None = None) -> str:
        """Write one demo group; returns its name (``None`` picks ``demo_<index>``).

        ``rewards`` default to zeros, ``dones`` to zeros with a 1 at the last step.
        ``extra_groups`` maps group names to (nested) dicts of arrays written below the demo
        (e.g. MimicGen's ``datagen_info``).
        """
        data = self._require_open()
        name = self.next_demo_name() if name is None else str(name)
        if name in data:
            raise MirrorgenError("demo written twice", file=str(self.path), demo=name)
        actions = np.asarray(actions, dtype=np.float64)
        states = np.asarray(states, dtype=np.float64)
        if actions.ndim != 2 or actions.shape[0] == 0:
            raise MirrorgenError(f"actions must be a non-empty (T, A) array, got shape {actions.shape}",
                                 file=str(self.path), demo=name, key="actions")
        T = actions.shape[0]
        if states.ndim != 2 or states.shape[0] != T:
            raise MirrorgenError(f"states must be ({T}, S), got shape {states.shape}",
                                 file=str(self.path), demo=name, key="states")
        rewards = np.zeros(T, dtype=np.float64) if rewards is None else np.asarray(rewards, dtype=np.float64)
        if dones is None:
            dones = np.zeros(T, dtype=np.int64)
            dones[-1] = 1
        dones = np.asarray(dones).astype(np.int64)
        for key, arr in (("rewards", rewards), ("dones", dones)):
            if arr.shape != (T,):
                raise MirrorgenError(f"{key} must have shape ({T},), got {arr.shape}",
                                     file=str(self.path), demo=name, key=key)
        if not isinstance(model_file, str) or not model_file:
            raise MirrorgenError("model_file must be the MJCF XML string", file=str(self.path), demo=name,
                                 key="model_file")
        obs_arrays = self._check_obs(obs, T, name, "obs")
        next_arrays = self._check_obs(next_obs, T, name, "next_obs") if next_obs is not None else None

        grp = data.create_group(name, track_order=True)
        try:
            grp.attrs["num_samples"] = int(T)
            grp.attrs["model_file"] = model_file
            for key, value in (attrs or {}).items():
                grp.attrs[key] = _attr_value(value)
            grp.create_dataset("actions", data=actions)
            grp.create_dataset("states", data=states)
            grp.create_dataset("rewards", data=rewards)
            grp.create_dataset("dones", data=dones)
            self._write_obs_group(grp, "obs", obs_arrays)
            if next_arrays is not None:
                self._write_obs_group(grp, "next_obs", next_arrays)
            for gname, content in (extra_groups or {}).items():
                self._write_tree(grp.create_group(gname, track_order=True), content, name, gname)
        except BaseException:
            del data[name]
            raise
        self.demo_names.append(name)
        self.num_samples[name] = int(T)
        return name

    def write_mask(self, filter_key: str, demo_names: Iterable[str]) -> None:
        """Write ``mask/<filter_key>``: the demo names as a bytes array (dtype ``S``)."""
        self._require_open()
        names = sorted({str(n) for n in demo_names}, key=demo_sort_key)
        unknown = [n for n in names if n not in self.num_samples]
        if unknown:
            raise MirrorgenError(f"mask {filter_key!r} names demos that were not written: {unknown[:5]}",
                                 file=str(self.path), key=f"mask/{filter_key}")
        mask = self._file.require_group("mask")
        if filter_key in mask:
            del mask[filter_key]
        arr = np.array([n.encode("ascii") for n in names], dtype="S" + str(max([len(n) for n in names] + [1])))
        mask.create_dataset(filter_key, data=arr)

    def write_train_valid_masks(self, val_ratio: float = 0.1, seed: int = 0) -> tuple[list[str], list[str]]:
        """robomimic-style ``train``/``valid`` split of the demos written so far.

        Deterministic in ``seed``. At least one validation demo when there are two or more
        demos (robomimic's ``int(ratio * n)`` would give none for small files).
        """
        names = sorted(self.demo_names, key=demo_sort_key)
        n = len(names)
        n_valid = 0 if n < 2 else min(n - 1, max(1, int(round(val_ratio * n))))
        order = np.random.default_rng(seed).permutation(n)
        valid = sorted((names[i] for i in order[:n_valid]), key=demo_sort_key)
        train = sorted((names[i] for i in order[n_valid:]), key=demo_sort_key)
        self.write_mask("train", train)
        self.write_mask("valid", valid)
        return train, valid

    # -- helpers ---------------------------------------------------------------------------
    def _check_obs(self, obs: Mapping[str, Any], T: int, demo: str, group: str) -> dict[str, np.ndarray]:
        if not isinstance(obs, Mapping) or not obs:
            raise MirrorgenError(f"{group} must be a non-empty dict of arrays", file=str(self.path), demo=demo,
                                 key=group)
        out = {}
        for key, value in obs.items():
            arr = np.asarray(value)
            if arr.ndim == 0 or arr.shape[0] != T:
                raise MirrorgenError(f"expected {T} rows, got shape {arr.shape}", file=str(self.path), demo=demo,
                                     key=f"{group}/{key}")
            if arr.ndim == 4:
                if arr.dtype != np.uint8:
                    raise MirrorgenError(f"images must be uint8, got {arr.dtype}", file=str(self.path),
                                         demo=demo, key=f"{group}/{key}")
            elif arr.dtype.kind in "fiub":
                arr = arr.astype(np.float64) if arr.dtype.kind == "f" and arr.dtype != np.float32 else arr
                if arr.ndim == 1:
                    arr = arr[:, None]
            else:
                raise MirrorgenError(f"unsupported dtype {arr.dtype}", file=str(self.path), demo=demo,
                                     key=f"{group}/{key}")
            out[str(key)] = arr
        return out

    @staticmethod
    def _write_obs_group(grp: h5py.Group, gname: str, arrays: Mapping[str, np.ndarray]) -> None:
        g = grp.create_group(gname, track_order=True)
        for key, arr in arrays.items():
            if is_image_array(arr):
                g.create_dataset(key, data=arr, chunks=(1,) + arr.shape[1:], compression="gzip",
                                 compression_opts=IMAGE_GZIP_LEVEL)
            else:
                g.create_dataset(key, data=arr)

    def _write_tree(self, grp: h5py.Group, content: Any, demo: str, where: str) -> None:
        if not isinstance(content, Mapping):
            raise MirrorgenError("extra group content must be a dict of arrays", file=str(self.path), demo=demo,
                                 key=where)
        for key, value in content.items():
            if isinstance(value, Mapping):
                self._write_tree(grp.create_group(str(key), track_order=True), value, demo, f"{where}/{key}")
            else:
                arr = np.asarray(value)
                if is_image_array(arr):
                    grp.create_dataset(str(key), data=arr, chunks=(1,) + arr.shape[1:], compression="gzip",
                                       compression_opts=IMAGE_GZIP_LEVEL)
                else:
                    grp.create_dataset(str(key), data=arr)
