"""Separate, cached virtual environments for the real-reader tests (zarr 2.x, robomimic 0.3.0).

A reader's pins (zarr 2.12 + numpy < 2, robomimic 0.3.0 + torch) conflict with the main venv,
so each reader gets a venv of its own, built once and kept in ``$MIRRORGEN_TEST_ENV_CACHE``
(default ``~/.cache/mirrorgen-test-envs``) under a name that hashes what it holds. Building
takes a file lock (parallel sessions wait for one builder) and the marker
``mirrorgen-env.json`` is renamed into place last, so a run killed mid-build leaves a venv
without a marker, which the next run removes and builds again.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

DEFAULT_CACHE = Path.home() / ".cache" / "mirrorgen-test-envs"
MARKER = "mirrorgen-env.json"


class Unavailable(Exception):
    """pip could not install a reader (no network, no wheel): its tests skip, saying why."""


def clean_env() -> dict:
    """The environment for a child Python: nothing of the main venv leaks in."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PYTHONNOUSERSITE"] = "1"
    return env


def run(cmd, *, timeout=600, check=True, **kwargs) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout,
                          env=clean_env(), **kwargs)
    if check and proc.returncode:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n"
                           f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def env_python(env_dir: Path) -> Path:
    return Path(env_dir) / "bin" / "python"


def pip(env_dir: Path, *args, check=True) -> subprocess.CompletedProcess:
    return run([env_python(env_dir), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                "--no-input", *args], check=check)


def cached_env(name: str, key: object, build, tmp_path_factory=None, venv_args=()) -> dict:
    """The venv ``name`` for ``key``, built by ``build(env_dir) -> dict`` the first time.

    Returns the dict ``build`` returned plus ``python``, ``install_seconds`` (of the build that
    made it) and ``cached`` (False when this call built it). ``key`` is everything the venv's
    contents depend on (requirements, anything layered from the main venv); the running
    Python's version and base installation are added here.
    """
    digest = hashlib.sha256(json.dumps([key, sys.version, sys.base_prefix]).encode()).hexdigest()[:12]
    cache = Path(os.environ.get("MIRRORGEN_TEST_ENV_CACHE", DEFAULT_CACHE))
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError:
        if tmp_path_factory is None:
            raise
        cache = tmp_path_factory.getbasetemp() / "envs"
        cache.mkdir(exist_ok=True)
    env_dir = cache / f"{name}-{digest}"
    marker = env_dir / MARKER
    with open(cache / f"{name}-{digest}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if marker.exists() and env_python(env_dir).exists():
            return {**json.loads(marker.read_text()), "cached": True}
        if env_dir.exists():   # a build that was killed or failed
            run(["rm", "-rf", env_dir])
        start = time.monotonic()
        run([sys.executable, "-m", "venv", *venv_args, env_dir])
        info = build(env_dir)
        info.update(python=str(env_python(env_dir)), install_seconds=round(time.monotonic() - start, 1))
        tmp = marker.with_name(f".{MARKER}.{os.getpid()}")
        tmp.write_text(json.dumps(info))
        os.replace(tmp, marker)
        return {**info, "cached": False}
