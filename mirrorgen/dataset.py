"""Reading robomimic / MimicGen HDF5 files: the schema, without loading the data.

Layout (robomimic v0.1+, MimicGen)::

    data/                      attrs: total (samples, not demos), env_args (JSON)
        demo_<i>/              attrs: num_samples, model_file (MJCF XML)
            actions (T, A)  states (T, 1+nq+nv)  rewards (T,)  dones (T,)
            obs/<key> (T, ...)   next_obs/<key> (T, ...)   datagen_info/ (MimicGen)
    mask/<filter_key>          demo names as bytes

Everything here opens lazily (h5py datasets), so memory stays bounded by what a caller
slices. Errors are one-line :class:`MirrorgenError` naming file, demo and key.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py

from mirrorgen.errors import MirrorgenError

DEMO_RE = re.compile(r"^demo_(\d+)$")


def open_dataset(path: str | Path) -> h5py.File:
    """Open read-only, turning every low-level failure into a clear one-line error."""
    path = Path(path)
    if not path.exists():
        raise MirrorgenError("no such file", file=str(path))
    if path.is_dir():
        raise MirrorgenError("is a directory, expected an HDF5 file", file=str(path))
    try:
        is_hdf5 = h5py.is_hdf5(path)
    except OSError as exc:  # unreadable
        raise MirrorgenError(f"cannot read file ({exc.strerror or exc})", file=str(path)) from None
    if not is_hdf5:
        raise MirrorgenError("not an HDF5 file", file=str(path),
                             hint="expected a robomimic/MimicGen .hdf5 dataset")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise MirrorgenError(f"cannot open HDF5 file, it may be truncated or corrupt ({_short(exc)})",
                             file=str(path)) from None
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        f.close()
        raise MirrorgenError("no 'data' group: not a robomimic/MimicGen dataset", file=str(path))
    return f


def _short(exc: BaseException) -> str:
    return str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__


def demo_names(f: h5py.File) -> list[str]:
    """Demo names sorted by their integer index (demo_2 before demo_10), as robomimic does."""
    names = []
    for name in f["data"].keys():
        m = DEMO_RE.match(name)
        if m:
            names.append((int(m.group(1)), name))
    return [n for _, n in sorted(names)]


def env_args(f: h5py.File, file: str | None = None) -> dict[str, Any]:
    raw = f["data"].attrs.get("env_args")
    if raw is None:
        raise MirrorgenError("missing attribute data.attrs['env_args']", file=file, key="env_args",
                             hint="the file was not written by robomimic/MimicGen tools")
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    try:
        args = json.loads(raw)
    except (TypeError, ValueError) as exc:
        raise MirrorgenError(f"data.attrs['env_args'] is not valid JSON ({exc})", file=file, key="env_args") from None
    if not isinstance(args, dict) or "env_name" not in args:
        raise MirrorgenError("data.attrs['env_args'] has no env_name", file=file, key="env_args")
    return args


@dataclass(frozen=True)
class ActionSpace:
    """What a demo's `actions` mean, read from env_args' controller config."""

    controller: str          # "OSC_POSE", "OSC_POSITION", ...
    delta: bool              # control_delta
    arm_dims: int            # 6 for OSC_POSE, 3 for OSC_POSITION
    output_max: tuple[float, ...] = field(default_factory=tuple)

    @property
    def name(self) -> str:
        return f"{self.controller} ({'delta' if self.delta else 'absolute'})"


SUPPORTED_CONTROLLERS = {"OSC_POSE": 6, "OSC_POSITION": 3}


def action_space(args: dict[str, Any], file: str | None = None) -> ActionSpace:
    kwargs = args.get("env_kwargs", {})
    robots = kwargs.get("robots", ["Panda"])
    if isinstance(robots, str):
        robots = [robots]
    if len(robots) != 1 or kwargs.get("env_configuration") in ("bimanual", "single-arm-parallel", "single-arm-opposed"):
        raise MirrorgenError(f"multi-arm datasets are not supported (robots={robots})", file=file, key="env_args",
                             hint="mirrorgen handles single-arm robosuite tasks")
    cfg = kwargs.get("controller_configs") or {}
    ctype = cfg.get("type", "OSC_POSE") if isinstance(cfg, dict) else None
    if ctype not in SUPPORTED_CONTROLLERS:
        raise MirrorgenError(f"controller {ctype!r} is not supported", file=file, key="env_args",
                             hint=f"supported: {', '.join(SUPPORTED_CONTROLLERS)}")
    out_max = cfg.get("output_max", ())
    out_max = tuple(float(x) for x in (out_max if isinstance(out_max, (list, tuple)) else [out_max]))
    return ActionSpace(ctype, bool(cfg.get("control_delta", True)), SUPPORTED_CONTROLLERS[ctype], out_max)


@dataclass
class KeyInfo:
    path: str            # e.g. "obs/robot0_eef_pos"
    shape: tuple[int, ...]
    dtype: str


def describe_demo(f: h5py.File, name: str) -> list[KeyInfo]:
    """Every dataset inside one demo group, depth-first, without reading values."""
    out: list[KeyInfo] = []
    grp = f["data"][name]

    def visit(rel: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset):
            out.append(KeyInfo(rel, tuple(obj.shape), str(obj.dtype)))

    grp.visititems(visit)
    return out


def num_samples(f: h5py.File, name: str, file: str | None = None) -> int:
    grp = f["data"][name]
    if "num_samples" in grp.attrs:
        return int(grp.attrs["num_samples"])
    if "actions" in grp:
        return int(grp["actions"].shape[0])
    raise MirrorgenError("demo has no actions", file=file, demo=name, key="actions")
