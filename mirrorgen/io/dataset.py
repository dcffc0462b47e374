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
import numpy as np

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
    seen: dict[int, str] = {}
    for name in f["data"].keys():
        m = DEMO_RE.match(name)
        if m:
            index = int(m.group(1))
            if index in seen:  # demo_1 and demo_01: robomimic's order and masks are ambiguous
                first, second = sorted((seen[index], name))
                raise MirrorgenError(f"demos {first} and {second} have the same index {index}",
                                     file=f.filename, demo=second, hint="rename one of them")
            seen[index] = name
            names.append((index, name))
    return [n for _, n in sorted(names)]


def require_demos(f: h5py.File, file: str | None = None) -> list[str]:
    """:func:`demo_names`, refusing a file that has none (every command needs at least one)."""
    names = demo_names(f)
    if not names:
        raise MirrorgenError("no demo_<i> groups under data/", file=file or f.filename)
    return names


def model_xml(grp: h5py.Group, *, file: str | None = None, demo: str | None = None,
              required: bool = True) -> str | None:
    """The demo's ``model_file`` attribute (its MJCF) as text. Missing or empty: a one-line
    error naming the demo, or None with ``required=False``. ``grp``: the demo's group, or its
    :class:`~mirrorgen.io.hdf5.DemoTree` (attributes read once)."""
    xml = grp.attrs.get("model_file")
    if isinstance(xml, bytes):
        xml = xml.decode("utf-8", "replace")
    if isinstance(xml, str) and xml.strip():
        return xml
    if required:
        raise MirrorgenError("model_file attribute missing or empty", file=file, demo=demo, key="model_file")
    return None


#: keys ``mirror --recentre`` adds (HDF5 path in a demo group -> zarr key)
RECENTRED_KEYS = {
    "obs/robot0_eef_pose_recentred": "robot0_eef_pose_recentred",
    "actions_recentred_delta": "action_recentred_delta",
    "actions_recentred_relative": "action_recentred_relative",
}


def is_recentred_key(path: str) -> bool:
    """A key ``mirror --recentre`` adds (``obs/`` and ``next_obs/`` poses, both action forms)."""
    return path.rsplit("/", 1)[-1] in {k.rsplit("/", 1)[-1] for k in RECENTRED_KEYS}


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
    #: robots whose actions are concatenated (2: a two-arm task, :mod:`mirrorgen.mirror.two_arm`)
    robots: int = 1

    @property
    def name(self) -> str:
        return f"{self.controller} ({'delta' if self.delta else 'absolute'})"


SUPPORTED_CONTROLLERS = {"OSC_POSE": 6, "OSC_POSITION": 3}


def action_space(args: dict[str, Any], file: str | None = None) -> ActionSpace:
    kwargs = args.get("env_kwargs", {})
    if not isinstance(kwargs, dict):
        raise MirrorgenError(f"env_args['env_kwargs'] is a {type(kwargs).__name__}, expected an object",
                             file=file, key="env_args")
    robots = kwargs.get("robots", ["Panda"])
    if isinstance(robots, str):
        robots = [robots]
    if not isinstance(robots, (list, tuple)) or not all(isinstance(r, str) for r in robots):
        raise MirrorgenError(f"env_args['env_kwargs']['robots'] is {robots!r}, expected a list of robot names",
                             file=file, key="env_args")
    n_robots = _robots_mirrored(args, kwargs, robots, file)
    cfg = kwargs.get("controller_configs") or {}
    ctype = cfg.get("type", "OSC_POSE") if isinstance(cfg, dict) else None
    if ctype not in SUPPORTED_CONTROLLERS:
        raise MirrorgenError(f"controller {ctype!r} is not supported", file=file, key="env_args",
                             hint=f"supported: {', '.join(SUPPORTED_CONTROLLERS)}")
    out_max = cfg.get("output_max", ())
    try:
        out_max = tuple(float(x) for x in (out_max if isinstance(out_max, (list, tuple)) else [out_max]))
    except (TypeError, ValueError):
        raise MirrorgenError(f"controller output_max is {out_max!r}, expected numbers", file=file,
                             key="env_args") from None
    space = ActionSpace(ctype, bool(cfg.get("control_delta", True)), SUPPORTED_CONTROLLERS[ctype], out_max,
                        robots=n_robots)
    if n_robots == 2 and (ctype != "OSC_POSE" or not space.delta):
        raise MirrorgenError(f"multi-arm datasets with {space.name} actions are not supported: two-arm files are "
                             "mirrored with OSC_POSE delta actions only", file=file, key="env_args")
    return space


#: two-arm tasks mirrorgen mirrors (phase 1), with the env_configuration they need
TWO_ARM_TASKS = {"TwoArmLift": "single-arm-opposed", "TwoArmTransport": "single-arm-opposed",
                 "TwoArmHandover": "single-arm-opposed", "TwoArmPegInHole": "single-arm-opposed"}
#: two-arm tasks whose success check the plane exchanging the arms does not preserve (files with
#: images are mirrored across it: the images' flip), and why; their low-dim files are mirrored
#: about the arms' shared sagittal plane, which maps each arm onto itself
EXCHANGE_BREAKS_SUCCESS = {
    "TwoArmHandover": ("robot0 hands the hammer to robot1 and robosuite's success check needs robot1 to hold it, "
                       "but under the exchange the twin's robot0 receives it"),
}


def _robots_mirrored(args: dict[str, Any], kwargs: dict[str, Any], robots: list, file: str | None) -> int:
    """1 for a single-arm file, 2 for a two-arm task mirrorgen mirrors; every other multi-arm
    file refused in one line naming what is missing."""
    config = kwargs.get("env_configuration")
    env = args.get("env_name")
    if len(robots) == 1 and config not in ("bimanual", "single-arm-parallel", "single-arm-opposed"):
        return 1
    why = None
    if config == "bimanual":
        why = ("a bimanual robot (one robot with two arms, Baxter) needs a mirror map between its own left and "
               "right arm, which mirrorgen does not have")
    elif len(robots) != 2:
        why = f"{len(robots)} robots: only two-robot tasks are mirrored"
    elif env not in TWO_ARM_TASKS:
        why = (f"{env}: only {', '.join(TWO_ARM_TASKS)} are mirrored among two-arm tasks (the success checks "
               "of the others, relative to both grippers, are not checked against the mirror)")
    elif config != TWO_ARM_TASKS[env]:
        why = (f"env_configuration {config!r}: {env} is mirrored in {TWO_ARM_TASKS[env]!r} only (side-by-side "
               "bases need the exchange plane's placement check, not implemented)")
    elif len(set(robots)) != 1:
        why = f"robots {robots}: the two robots must be the same model for the joint partners to exist"
    if why is not None:
        raise MirrorgenError(f"multi-arm datasets are not supported here (robots={robots}): {why}", file=file,
                             key="env_args")
    return 2


@dataclass
class KeyInfo:
    path: str            # e.g. "obs/robot0_eef_pos"
    shape: tuple[int, ...]
    dtype: str


def describe_demo(f: h5py.File, name: str) -> list[KeyInfo]:
    """Every dataset inside one demo group, depth-first, without reading values: one HDF5
    object visit (as ``Group.visititems``, which builds a high-level object per member)."""
    out: list[KeyInfo] = []
    gid = f["data"][name].id

    def visit(rel: bytes, info) -> None:
        if info.type == h5py.h5o.TYPE_DATASET:
            ds = h5py.h5d.open(gid, rel)
            out.append(KeyInfo(rel.decode("utf-8", "surrogateescape"), tuple(ds.shape), str(ds.dtype)))

    h5py.h5o.visit(gid, visit, info=True)
    if not out:
        raise MirrorgenError("demo holds no datasets", file=f.filename, demo=name, key="actions")
    return out


def int_attr(grp: h5py.Group, attr: str, *, file: str | None = None, demo: str | None = None) -> int:
    """An integer attribute (e.g. ``num_samples``) of a group (or a
    :class:`~mirrorgen.io.hdf5.DemoTree`), or a one-line error naming it."""
    raw = grp.attrs[attr]
    try:
        arr = np.asarray(raw)
        if arr.size != 1 or arr.dtype.kind not in "iu":
            raise TypeError
        return int(arr.reshape(()))
    except (TypeError, ValueError, OverflowError):
        raise MirrorgenError(f"attribute {attr} is {raw!r:.60}, expected an integer", file=file, demo=demo,
                             key=attr) from None


def actions_rows(grp: h5py.Group, *, file: str | None = None, demo: str | None = None) -> int:
    """Rows of the demo's ``actions`` (its length T), or a one-line error."""
    if "actions" not in grp:
        raise MirrorgenError("demo has no actions", file=file, demo=demo, key="actions")
    ds = grp["actions"]
    if not isinstance(ds, h5py.Dataset) or ds.ndim == 0:
        what = "a group" if isinstance(ds, h5py.Group) else f"shape {getattr(ds, 'shape', ())}"
        raise MirrorgenError(f"actions must be a (T, A) dataset, got {what}", file=file, demo=demo, key="actions")
    return int(ds.shape[0])


def num_samples(f: h5py.File, name: str, file: str | None = None) -> int:
    grp = f["data"][name]
    if "num_samples" in grp.attrs:
        return int_attr(grp, "num_samples", file=file, demo=name)
    return actions_rows(grp, file=file, demo=name)
