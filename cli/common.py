"""Shared pieces of the click commands: error reporting, exit codes, logging, JSON output.

Exit codes (documented in docs/commands.md): 0 success, 1 error in the data or the run,
2 usage error, 3 validation below the requested success rate.
"""
from __future__ import annotations

import ctypes
import errno
import functools
import json
import logging
import os
import sys
from typing import Any, Callable

import click

from mirrorgen.errors import MirrorgenError

log = logging.getLogger("mirrorgen")


class _StderrHandler(logging.StreamHandler):
    """Always the current ``sys.stderr`` (click's test runner swaps it per invocation)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):
        pass


def setup_logging(verbose: int, quiet: bool) -> None:
    """mirrorgen's messages go to stderr only: ``-q`` warnings and errors, default info,
    ``-v`` detail (the settings used and where each came from), ``-vv`` debug and tracebacks.
    Only the ``mirrorgen`` logger is configured, so ``-v`` does not turn on other libraries' logs
    (it still propagates: pytest's caplog sees it; nothing else puts a handler on the root)."""
    level = logging.WARNING if quiet else (logging.DEBUG if verbose >= 1 else logging.INFO)
    logger = logging.getLogger("mirrorgen")
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger.handlers = [handler]
    logger.setLevel(level)
    if verbose >= 1 and not quiet:
        for line in settings_lines():
            log.debug(line)


def free_large_arrays_to_the_os() -> None:
    """Have glibc return every freed block of 1 MiB or more to the system at once.

    A run allocates and frees a demo's arrays (megabytes each) over and over. glibc serves
    blocks that large with mmap only until the first ones are freed; then it raises its
    threshold and serves them from the heap, where a long run's freed demos stay resident as
    fragments (peak RSS grew from 235 to 446 MB between two runs of the same 500-demo mirror).
    A fixed threshold keeps memory flat at about one demo's arrays. Elsewhere (musl, macOS)
    nothing is changed."""
    try:
        if not os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc"):
            return
        ctypes.CDLL(None).mallopt(-3, 1 << 20)  # M_MMAP_THRESHOLD (malloc.h)
    except (OSError, ValueError, AttributeError):
        pass


def import_mujoco_without_rendering() -> None:
    """Import MuJoCo with its OpenGL context module disabled, for a command that never renders
    (``inspect``, ``mirror``, ``merge``: kinematics only). Choosing and loading an OpenGL
    backend (GLFW, EGL) is more than half of ``import mujoco`` and would dominate the start-up
    of a small run. ``MUJOCO_GL`` is read once, at import, and restored right after, so child
    processes and anything the user set are unaffected; this process keeps a MuJoCo without
    ``mujoco.Renderer``, which these commands never use."""
    if "mujoco" in sys.modules:
        return
    before = os.environ.get("MUJOCO_GL")
    os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: F401
    finally:
        if before is None:
            del os.environ["MUJOCO_GL"]
        else:
            os.environ["MUJOCO_GL"] = before


def verbosity_options(func: Callable) -> Callable:
    func = click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors (no progress bars).")(func)
    func = click.option("-v", "--verbose", count=True, help="More detail (-vv: debug, tracebacks).")(func)
    return func


def report_options(json_help: str) -> Callable[[Callable], Callable]:
    """``--json`` (with ``json_help``), ``-q``/``-v`` and one-line errors, in that order."""
    def decorate(func: Callable) -> Callable:
        func = handle_errors(func)
        func = verbosity_options(func)
        return click.option("--json", "as_json", is_flag=True, help=json_help)(func)
    return decorate


def zarr_options(func: Callable) -> Callable:
    """``--zarr`` and ``--image-codec``: the merged store that `mirror` and `merge` can write."""
    func = click.option("--image-codec", type=click.Choice(["blosc", "jpeg2k"]), default="blosc",
                        show_default=True,
                        help="Image compression in the zarr store (jpeg2k needs imagecodecs, lossy).")(func)
    func = click.option("--zarr", "zarr_path", type=click.Path(), metavar="MERGED.zarr",
                        help="Also write originals + twins as one zarr store (diffusion policy layout); "
                             ".zarr.zip for a zip.")(func)
    return func


LEROBOT_OPTIONS = ("lerobot_format", "lerobot_task", "lerobot_task_mirrored", "lerobot_state", "lerobot_images",
                   "lerobot_vcodec", "lerobot_crf", "lerobot_pix_fmt")


def lerobot_options(func: Callable) -> Callable:
    """``--lerobot DIR`` and its ``--lerobot-*`` settings: the LeRobot dataset `mirror` and `merge` can
    write. The command gets ``lerobot_path`` and ``lerobot_settings`` (a ``LeRobotSettings``)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        values = {name: kwargs.pop(name) for name in LEROBOT_OPTIONS}
        if kwargs.get("lerobot_path") is None:
            ctx = click.get_current_context()
            given = [n for n in LEROBOT_OPTIONS if ctx.get_parameter_source(n) == click.core.ParameterSource.COMMANDLINE]
            if given:
                raise click.UsageError(f"--{given[0].replace('_', '-')} needs --lerobot DIR")
            kwargs["lerobot_settings"] = None
            return func(*args, **kwargs)
        from mirrorgen.io.lerobot.features import DEFAULT_STATE, LeRobotSettings
        from mirrorgen.io.lerobot.video import VideoSettings

        state = tuple(k.strip() for k in values["lerobot_state"].split(",")) if values["lerobot_state"] else DEFAULT_STATE
        kwargs["lerobot_settings"] = LeRobotSettings(
            format=values["lerobot_format"], task=values["lerobot_task"], task_mirrored=values["lerobot_task_mirrored"],
            state=state, images=values["lerobot_images"],
            video=VideoSettings(codec=values["lerobot_vcodec"], crf=values["lerobot_crf"], pix_fmt=values["lerobot_pix_fmt"]))
        return func(*args, **kwargs)

    options = [
        click.option("--lerobot", "lerobot_path", type=click.Path(file_okay=False), metavar="DIR",
                     help="Also write originals + twins as one LeRobot dataset (each original, then its twin); "
                          "needs pip install 'mirrorgen[lerobot]'."),
        click.option("--lerobot-format", type=click.Choice(["v3.0", "v2.1"]), default="v3.0", show_default=True,
                     help="LeRobot layout: v3.0 (lerobot >= 0.4) or the per-episode v2.1 (lerobot 0.3, GR00T)."),
        click.option("--lerobot-task", metavar="TEXT", help="Task description of the originals (default: the env name)."),
        click.option("--lerobot-task-mirrored", metavar="TEXT",
                     help="Task description of the twins (default: the originals' task)."),
        click.option("--lerobot-state", metavar="KEY,...",
                     help="obs keys concatenated into observation.state "
                          "(default: robot0_eef_pos,robot0_eef_quat,robot0_gripper_qpos)."),
        click.option("--lerobot-images", type=click.Choice(["video", "image"]), default="video", show_default=True,
                     help="Cameras as MP4 video features, or as PNG image features in the parquet files."),
        click.option("--lerobot-vcodec", default="h264", show_default=True, metavar="CODEC",
                     help="Video codec: h264, hevc, av1 (libsvtav1), mpeg4; must be in PyAV's FFmpeg."),
        click.option("--lerobot-crf", type=int, default=18, show_default=True,
                     help="Video quality (constant rate factor; lower is better and larger)."),
        click.option("--lerobot-pix-fmt", type=click.Choice(["yuv444p", "yuv420p"]), default="yuv444p",
                     show_default=True, help="Video pixel format (hevc and av1 need yuv420p)."),
    ]
    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def mirror_settings_options(func: Callable) -> Callable:
    """What decides how a file is mirrored: the plane, the camera check, key rules and drops.
    ``mirror`` uses them; ``inspect`` takes the same so it shows exactly what mirror would do."""
    options = [
        click.option("--normal", help="Mirror plane normal x,y,z (default: the robot base's lateral axis)."),
        click.option("--point", help="A point x,y,z on the mirror plane (default: the robot base)."),
        click.option("--camera", default="agentview", show_default=True,
                     help="Third-person camera whose image flip must agree with the plane."),
        click.option("--rule", "rules", multiple=True, metavar="KEY=ROLE", help="Mirror KEY by ROLE (repeatable)."),
        click.option("--drop", "drop", multiple=True, metavar="KEY", help="Leave KEY out of the twin (repeatable)."),
        click.option("--object-layout", type=click.Path(exists=True, dir_okay=False),
                     help="JSON layout of obs/object, used instead of the one derived from model_file + states."),
        click.option("--arm", type=click.Choice(["auto", "mirror-image"]), default="auto", show_default=True,
                     callback=lambda ctx, param, v: v.replace("-", "_"),
                     help="auto: the arm's joint map, or IK where it has none (the twin is the real arm). "
                          "mirror-image: the twin's model_file holds the mirror image of the whole robot, "
                          "joint values kept (exact replay and images for every arm; a mirror-image robot)."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def executor_options(func: Callable) -> Callable:
    """``--executor`` and ``--ray-address``: where `mirror` and `validate --replay` run their demos."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if kwargs.get("executor") != "ray" and kwargs.get("ray_address"):
            source = click.get_current_context().get_parameter_source("ray_address")
            if source == click.core.ParameterSource.COMMANDLINE:
                raise click.UsageError("--ray-address needs --executor ray")
            kwargs["ray_address"] = None  # RAY_ADDRESS set on a cluster node does not make a local run use Ray
        return func(*args, **kwargs)

    wrapper = click.option("--ray-address", metavar="ADDR", envvar="RAY_ADDRESS", show_envvar=True,
                           help="With --executor ray: the cluster to use (auto, HEAD:6379 or ray://HEAD:10001); "
                                "default: a local Ray instance with --workers CPUs.")(wrapper)
    wrapper = click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
                           help="Run demos in this machine's processes, or as Ray tasks (pip install "
                                "'mirrorgen[ray]'; --workers N: N CPUs of a local instance, or N tasks at "
                                "once on a cluster). Same output either way.")(wrapper)
    return wrapper


def handle_errors(func: Callable) -> Callable:
    """Turn every failure into one line on stderr and a documented exit code."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        verbose = kwargs.get("verbose", 0)
        try:
            return func(*args, **kwargs)
        except MirrorgenError as exc:
            if verbose > 1:
                raise
            click.echo(f"error: {exc.one_line()}", err=True)
            sys.exit(exc.exit_code)
        except BrokenPipeError:  # `mirrorgen inspect x | head`: the reader left, not an error
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            sys.exit(0)
        except KeyboardInterrupt:
            click.echo("interrupted: no output was written", err=True)
            sys.exit(130)
        except (click.exceptions.Exit, click.ClickException, SystemExit):
            raise
        except OSError as exc:
            if verbose > 1 or os.environ.get("MIRRORGEN_TRACEBACK"):
                raise
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                where = f"{exc.filename}: " if exc.filename else ""
                click.echo(f"error: {where}no space left on device (free some space or write somewhere else)",
                           err=True)
                sys.exit(1)
            if exc.errno in _WRITE_ERRNOS:
                _write_failed(exc.filename or kwargs.get("output"), exc.strerror or str(exc))
            _unexpected(exc, kwargs)
        except Exception as exc:  # a bug or an unforeseen input: still one line
            if verbose > 1 or os.environ.get("MIRRORGEN_TRACEBACK"):
                raise
            _unexpected(exc, kwargs)

    return wrapper


def _raised_in_h5py(exc: BaseException) -> bool:
    tb = exc.__traceback__
    last = None
    while tb is not None:
        last = tb.tb_frame.f_code.co_filename
        tb = tb.tb_next
    return last is not None and ("/h5py/" in last or last.startswith("h5py/"))


#: errors of writing a file (beside a full disk, reported as such): the output's, not the input's
_WRITE_ERRNOS = (errno.EFBIG, errno.EIO, errno.EROFS)


def _write_error_behind(exc: BaseException) -> OSError | None:
    """The system's write error that ``exc`` (HDF5's, closing the file) was raised while
    handling, if any: it names the reason (``File too large``) where HDF5's message does not."""
    seen = exc.__context__
    while seen is not None:
        if isinstance(seen, OSError) and seen.errno in _WRITE_ERRNOS + (errno.ENOSPC, errno.EDQUOT):
            return seen
        seen = seen.__context__
    return None


def _write_failed(output, reason: str) -> None:
    where = f"{output}: " if output else ""
    click.echo(f"error: {where}cannot write the output ({reason}); no output was written (check the disk, "
               "the file size limit (ulimit -f) and the permissions, or write somewhere else)", err=True)
    sys.exit(1)


def _unexpected(exc: BaseException, kwargs: dict | None = None) -> None:
    first = str(exc).splitlines()[0][:200] if str(exc) else ""
    kwargs = kwargs or {}
    if _raised_in_h5py(exc) and "write failed" in str(exc):  # HDF5 could not write: the output's failure
        cause = _write_error_behind(exc)
        _write_failed(kwargs.get("output"), cause.strerror if cause is not None else "HDF5's file write failed")
    source = None if "twin" in kwargs else kwargs.get("source") or kwargs.get("path")  # merge: two inputs
    if source and _raised_in_h5py(exc) and isinstance(exc, (OSError, RuntimeError, KeyError, ValueError)):
        # the HDF5 library failed inside a file that opened: corrupt metadata or data
        click.echo(f"error: {source}: cannot read the HDF5 file, it is corrupt ({type(exc).__name__}: {first})",
                   err=True)
        sys.exit(1)
    click.echo(f"error: unexpected {type(exc).__name__}: {first} "
               "(re-run with -vv for a traceback and report it)", err=True)
    sys.exit(1)


def emit_json(data: Any) -> None:
    click.echo(json.dumps(data, indent=2, sort_keys=False, default=str))


# ---------------------------------------------------------------------------------------------
# mirrorgen.toml (see mirrorgen.config)
# ---------------------------------------------------------------------------------------------
CONFIG_META = "mirrorgen.config"


def apply_config(ctx: click.Context, config_file: str | None, no_config: bool) -> None:
    """Group callback: read the config file into ``ctx.default_map`` (bad config: one line, exit 2)."""
    from mirrorgen.config import load_config

    try:
        config = load_config(ctx.command, config_file, no_config=no_config)
    except MirrorgenError as exc:
        click.echo(f"error: {exc.one_line()}", err=True)
        ctx.exit(exc.exit_code)
    ctx.meta[CONFIG_META] = config
    if config.default_map:
        ctx.default_map = {**(ctx.default_map or {}), **config.default_map}


def settings_lines() -> list[str]:
    """For ``-v``: the config file, then every option's value and where it came from."""
    from click.core import ParameterSource

    ctx = click.get_current_context(silent=True)
    if ctx is None:
        return []
    config = ctx.find_root().meta.get(CONFIG_META)
    lines = [config.describe()] if config is not None else []
    origin = {ParameterSource.COMMANDLINE: "command line", ParameterSource.ENVIRONMENT: "environment",
              ParameterSource.DEFAULT_MAP: "config", ParameterSource.DEFAULT: "default"}
    parts = []
    for p in ctx.command.params:
        if not isinstance(p, click.Option) or p.name in ("verbose", "quiet", "help"):
            continue
        src = ctx.get_parameter_source(p.name)
        value = ctx.params.get(p.name)
        if src == ParameterSource.DEFAULT and value in (None, False, ()):
            continue
        parts.append(f"{p.name}={value!r} ({origin.get(src, 'default')})")
    if parts:
        lines.append(f"{ctx.info_name} settings: " + ", ".join(parts))
    return lines

