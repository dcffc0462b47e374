"""Build robosuite environments from robomimic-style ``env_args``.

robomimic (and MimicGen) store the environment a dataset was recorded in as
``data.attrs["env_args"]``, a JSON object::

    {"env_name": "Stack", "type": 1, "env_version": "1.4.1", "env_kwargs": {...}}

``type`` 1 is robomimic's ``EnvType.ROBOSUITE_TYPE``. :func:`env_args_for` produces exactly
the keys robomimic records for a robosuite 1.4 task, and :func:`make_env` turns such a dict
back into a live environment (with the observables robomimic switches on).
"""
from __future__ import annotations

import copy
import logging
import os
import warnings
from typing import Any, Iterable

from mirrorgen.errors import MirrorgenError, UsageError

ROBOSUITE_ENV_TYPE = 1  # robomimic EnvType.ROBOSUITE_TYPE

#: Single-arm tasks mirrorgen knows how to record (scripted policies exist for these).
KNOWN_TASKS = ("Lift", "Stack", "NutAssemblySquare")

_LOGGER_NAME = "robosuite_logs"  # robosuite.utils.log_utils.DefaultLogger's name


class _DropMacroWarnings(logging.Filter):
    """robosuite 1.4 warns three times about a missing ``macros_private.py`` on import."""

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        return not ("macro" in msg.lower() or "setup_macros.py" in msg)


_FILTER = _DropMacroWarnings()


def import_robosuite():
    """Import robosuite quietly (no macro-file warnings); raise a clear error if missing."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    logger = logging.getLogger(_LOGGER_NAME)
    if _FILTER not in logger.filters:
        logger.addFilter(_FILTER)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import robosuite  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise MirrorgenError(f"robosuite is not importable ({exc})",
                             hint="install the simulator extra: pip install 'mirrorgen[sim]'") from exc
    return robosuite


#: how to get the mimicgen package, which is not on PyPI
MIMICGEN_HINT = ("MimicGen datasets need its environments; mimicgen is not on PyPI, install it from its "
                 "repository: git clone https://github.com/NVlabs/mimicgen && pip install --no-deps -e mimicgen "
                 "(it needs robosuite 1.4.1)")


def is_mimicgen_task(task: str) -> bool:
    """Whether ``task`` is one of MimicGen's environments (registered by ``import mimicgen``)."""
    from robosuite.environments.base import REGISTERED_ENVS

    ensure_env_registered(task)
    return REGISTERED_ENVS[task].__module__.startswith("mimicgen")


def ensure_env_registered(task: str) -> None:
    """Make ``task`` known to robosuite: MimicGen's tasks need ``import mimicgen`` first."""
    robosuite = import_robosuite()
    if task in robosuite.ALL_ENVIRONMENTS:
        return
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            logging.getLogger("robosuite_logs").disabled = True
            import mimicgen  # noqa: F401  (registers MimicGen's environments with robosuite)
    except ImportError:
        raise MirrorgenError(f"environment {task!r} is not a robosuite environment and the mimicgen package is "
                             "not importable", key="env_args", hint=MIMICGEN_HINT) from None
    finally:
        logging.getLogger("robosuite_logs").disabled = False
    if task not in robosuite.ALL_ENVIRONMENTS:
        raise MirrorgenError(f"environment {task!r} is known to neither robosuite nor mimicgen", key="env_args")


def default_controller_config(name: str = "OSC_POSE") -> dict:
    robosuite = import_robosuite()
    return robosuite.load_controller_config(default_controller=name)


def env_args_for(task: str, cameras: Iterable[str] = (), image_size: int = 84, *,
                 robots: Iterable[str] = ("Panda",), controller: str = "OSC_POSE",
                 control_freq: int = 20, **extra_kwargs: Any) -> dict:
    """The ``env_args`` robomimic records for ``task`` (JSON-serialisable).

    ``cameras`` empty means a low-dim dataset (no offscreen renderer, no camera obs), like
    robomimic's ``low_dim`` files. ``extra_kwargs`` are merged into ``env_kwargs``.
    """
    robosuite = import_robosuite()
    try:
        ensure_env_registered(task)
    except MirrorgenError:
        pass
    if task not in robosuite.ALL_ENVIRONMENTS:
        raise UsageError(f"unknown robosuite task {task!r}",
                         hint=f"known scripted tasks: {', '.join(KNOWN_TASKS)}")
    cameras = list(cameras)
    size = int(image_size)
    if cameras and size <= 0:
        raise UsageError(f"image size must be positive, got {image_size}")
    use_cams = bool(cameras)
    env_kwargs = {
        "has_renderer": False,
        "has_offscreen_renderer": use_cams,
        "ignore_done": True,
        "use_object_obs": True,
        "use_camera_obs": use_cams,
        "control_freq": int(control_freq),
        "controller_configs": default_controller_config(controller),
        "robots": list(robots),
        "camera_depths": False,
        "camera_heights": size,
        "camera_widths": size,
        "reward_shaping": False,
        "camera_names": cameras,
    }
    env_kwargs.update(extra_kwargs)
    return {
        "env_name": task,
        "type": ROBOSUITE_ENV_TYPE,
        "env_version": robosuite.__version__,
        "env_kwargs": env_kwargs,
    }


def activate_observables(env) -> None:
    """Switch on the observables robomimic switches on for robosuite >= 1.2.

    robomimic's ``EnvRobosuite`` activates every observable whose name contains
    ``joint_pos`` or ``eef_vel`` (``robot0_joint_pos`` is inactive by default in robosuite
    1.4). Activating *all* observables is wrong: NutAssembly's inactive
    ``world_pose_in_gripper`` (a 4x4 matrix, modality ``object``) would then be concatenated
    into ``object-state`` and break it.
    """
    for name in env.observation_names:
        if "joint_pos" in name or "eef_vel" in name:
            env.modify_observable(observable_name=name, attribute="active", modifier=True)


def make_env(env_args: dict, *, render_cameras: bool, **overrides: Any):
    """A robosuite environment for robomimic-style ``env_args``.

    ``render_cameras=False`` builds it without an offscreen renderer or camera observations
    (fast, for stepping and low-dim work) whatever ``env_args`` says; ``True`` requires at
    least one camera in ``env_kwargs["camera_names"]``. ``overrides`` replace env kwargs
    (e.g. ``hard_reset=False``) without changing the recorded ``env_args``.
    """
    robosuite = import_robosuite()
    try:
        name = env_args["env_name"]
        kwargs = copy.deepcopy(dict(env_args.get("env_kwargs", {})))
    except (KeyError, TypeError) as exc:
        raise MirrorgenError(f"env_args is not a robomimic env description ({exc!r})", key="env_args") from exc
    if env_args.get("type", ROBOSUITE_ENV_TYPE) != ROBOSUITE_ENV_TYPE:
        raise MirrorgenError(f"env_args type {env_args.get('type')} is not robosuite (1)", key="env_args")
    ensure_env_registered(name)
    if name not in robosuite.ALL_ENVIRONMENTS:
        raise MirrorgenError(f"unknown robosuite environment {name!r}", key="env_args")
    kwargs.pop("env_name", None)
    if render_cameras:
        cams = kwargs.get("camera_names") or []
        if isinstance(cams, str):
            cams = [cams]
        if not cams:
            raise MirrorgenError("render_cameras=True but env_args has no camera_names", key="env_args")
        kwargs["has_offscreen_renderer"] = True
        kwargs["use_camera_obs"] = True
    else:
        kwargs["has_offscreen_renderer"] = False
        kwargs["use_camera_obs"] = False
    kwargs["has_renderer"] = False
    kwargs.update(overrides)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = robosuite.make(name, **kwargs)
    activate_observables(env)
    return env
