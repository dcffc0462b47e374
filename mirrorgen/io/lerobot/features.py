"""What a LeRobot export holds, decided once from the input file before any episode is written.

The HDF5 file says everything lerobot's ``info.json`` needs: ``fps`` is the environment's
``control_freq`` (robosuite steps the controller once per recorded frame; 20 when env_kwargs
omits it, robosuite's default), ``robot_type`` is the robot's name, the task defaults to the
environment's name, ``action`` is ``actions`` with names from the controller, and
``observation.state`` concatenates low-dim keys (default end-effector position, quaternion and
gripper joints, the proprioception robomimic's BC configs use). Cameras are the ``obs/*_image``
keys (uint8 ``(T, H, W, 3)``), stored as ``observation.images.<camera>`` without ``_image``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import h5py

from mirrorgen.io import dataset
from mirrorgen.errors import MirrorgenError, UsageError
from mirrorgen.io.lerobot.video import VideoSettings

__all__ = ["LeRobotSettings", "LeRobotPlan", "plan_export", "DEFAULT_STATE", "FORMATS", "IMAGE_MODES"]

DEFAULT_STATE = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
FORMATS = ("v3.0", "v2.1")
IMAGE_MODES = ("video", "image")
_COMPONENTS = {"_pos": ("x", "y", "z"), "_quat": ("qx", "qy", "qz", "qw")}


@dataclass(frozen=True)
class LeRobotSettings:
    """The ``--lerobot-*`` options."""

    format: str = "v3.0"
    task: str | None = None
    task_mirrored: str | None = None
    state: tuple[str, ...] = DEFAULT_STATE
    images: str = "video"
    video: VideoSettings = field(default_factory=VideoSettings)
    workers: int = 1

    def check(self) -> None:
        """Usage errors (exit 2) for settings that cannot work, before anything is read."""
        if self.format not in FORMATS:
            raise UsageError(f"--lerobot-format {self.format!r}: choose one of {', '.join(FORMATS)}")
        if self.images not in IMAGE_MODES:
            raise UsageError(f"--lerobot-images {self.images!r}: choose one of {', '.join(IMAGE_MODES)}")
        if not self.state or any(not k or "/" in k.strip("/").replace("obs/", "", 1) for k in self.state):
            raise UsageError(f"--lerobot-state {','.join(self.state)!r}: give obs key names separated by commas, "
                             "e.g. robot0_eef_pos,robot0_eef_quat")
        for name, text in (("--lerobot-task", self.task), ("--lerobot-task-mirrored", self.task_mirrored)):
            if text is not None and not text.strip():
                raise UsageError(f"{name} is empty: give the task in words")
        if self.task_mirrored is not None and self.task is None:
            raise UsageError("--lerobot-task-mirrored needs --lerobot-task (the originals' task)")
        from mirrorgen.io.lerobot.video import import_av
        import_av()
        _import_pyarrow()
        if self.images == "video":
            self.video.check()


def _import_pyarrow():
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        raise MirrorgenError("--lerobot needs PyAV and pyarrow, which are not installed",
                             hint="pip install 'mirrorgen[lerobot]'") from None
    return pyarrow


@dataclass
class LeRobotPlan:
    """Features, fps, robot and tasks of the export; the same for every episode."""

    fps: int
    robot_type: str
    tasks: tuple[str, str]                 # (originals' task, twins' task)
    action_dim: int
    action_names: list[str]
    state_keys: list[str]                  # HDF5 paths, "obs/<key>"
    state_names: list[str]
    cameras: dict[str, tuple[int, int, int]] = field(default_factory=dict)   # feature -> (H, W, C)
    camera_paths: dict[str, str] = field(default_factory=dict)               # feature -> HDF5 path
    has_states: bool = False
    settings: LeRobotSettings = field(default_factory=LeRobotSettings)

    def features(self) -> dict[str, dict[str, Any]]:
        """``info.json`` features (video ``info`` added when the first video exists)."""
        out: dict[str, dict[str, Any]] = {
            "action": {"dtype": "float32", "shape": [self.action_dim], "names": self.action_names},
            "observation.state": {"dtype": "float32", "shape": [len(self.state_names)], "names": self.state_names},
        }
        for key, shape in self.cameras.items():
            out[key] = {"dtype": self.settings.images, "shape": list(shape), "names": ["height", "width", "channels"]}
        for key, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                           ("index", "int64"), ("task_index", "int64")):
            out[key] = {"dtype": dtype, "shape": [1], "names": None}
        return out


def _fps(kwargs: dict, file: str) -> int:
    raw = kwargs.get("control_freq", 20)
    try:
        value = float(raw)
    except (TypeError, ValueError):
        value = float("nan")
    if not value >= 1 or value != int(value):
        raise MirrorgenError(f"env_args control_freq is {raw!r}; a LeRobot dataset needs a whole number of "
                             "frames per second", file=file, key="env_args")
    return int(value)


def _action_names(dim: int, space: dataset.ActionSpace | None) -> list[str]:
    if space is not None and dim == space.arm_dims + 1:
        d = "d" if space.delta else ""
        arm = [f"{d}{c}" for c in ("x", "y", "z")] + [f"{d}a{c}" for c in ("x", "y", "z")][: space.arm_dims - 3]
        return arm + ["gripper"]
    return [f"action_{i}" for i in range(dim)]


def _state_names(key: str, width: int) -> list[str]:
    for suffix, parts in _COMPONENTS.items():
        if key.endswith(suffix) and len(parts) == width:
            return [f"{key}.{p}" for p in parts]
    return [f"{key}.{i}" for i in range(width)]


def _state_keys(grp: h5py.Group, settings: LeRobotSettings, file: str, demo: str) -> tuple[list[str], list[str]]:
    paths, names = [], []
    obs = grp.get("obs")
    for key in settings.state:
        key = key.strip()
        key = key[len("obs/"):] if key.startswith("obs/") else key
        ds = obs.get(key) if isinstance(obs, h5py.Group) else None
        if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "fiub" or ds.ndim not in (1, 2):
            have = sorted(k for k, v in (obs.items() if isinstance(obs, h5py.Group) else [])
                          if isinstance(v, h5py.Dataset) and v.ndim in (1, 2) and v.dtype.kind in "fiub")
            raise UsageError(f"--lerobot-state: no low-dim obs/{key} in the file (low-dim keys: {', '.join(have)})",
                             file=file)
        width = 1 if ds.ndim == 1 else int(ds.shape[1])
        paths.append(f"obs/{key}")
        names += _state_names(key, width)
    return paths, names


def _cameras(grp: h5py.Group) -> tuple[dict, dict]:
    shapes, paths = {}, {}
    obs = grp.get("obs")
    for key, ds in (obs.items() if isinstance(obs, h5py.Group) else []):
        if isinstance(ds, h5py.Dataset) and ds.dtype == "uint8" and ds.ndim == 4 and ds.shape[-1] == 3:
            name = f"observation.images.{key[: -len('_image')] if key.endswith('_image') else key}"
            shapes[name] = tuple(int(n) for n in ds.shape[1:])
            paths[name] = f"obs/{key}"
    return shapes, paths


def plan_export(f: h5py.File, settings: LeRobotSettings, file: str) -> LeRobotPlan:
    """The export's plan from the file's env_args and its first demo."""
    args = dataset.env_args(f, file=file)
    kwargs = args.get("env_kwargs") if isinstance(args.get("env_kwargs"), dict) else {}
    robots = kwargs.get("robots", ["Panda"])
    robots = [robots] if isinstance(robots, str) else list(robots or ["Panda"])
    try:
        space = dataset.action_space(args, file=file)
    except MirrorgenError:
        space = None
    names = dataset.demo_names(f)
    if not names:
        raise MirrorgenError("the file has no demos to export", file=file)
    grp = f["data"][names[0]]
    actions = grp.get("actions")
    if not isinstance(actions, h5py.Dataset) or actions.ndim != 2:
        raise MirrorgenError("actions missing or not (T, D)", file=file, demo=names[0], key="actions")
    state_paths, state_names = _state_keys(grp, settings, file, names[0])
    shapes, paths = _cameras(grp)
    task = settings.task or str(args["env_name"])
    return LeRobotPlan(fps=_fps(kwargs, file), robot_type="_".join(str(r) for r in robots),
                       tasks=(task, settings.task_mirrored or task), action_dim=int(actions.shape[1]),
                       action_names=_action_names(int(actions.shape[1]), space), state_keys=state_paths,
                       state_names=state_names, cameras=shapes, camera_paths=paths,
                       has_states="states" in grp, settings=settings)
