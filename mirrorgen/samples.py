"""The sample dataset shipped in the package (regenerate with `make sample`).

Three one-sided (left) scripted Stack demos with 84x84 agentview and eye-in-hand images,
recorded by `mirrorgen record` with a fixed seed: the default input of `make demo` and of
the installed-wheel check.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

SAMPLE_NAME = "sample_stack.hdf5"


def sample_path() -> Path:
    return Path(str(resources.files("mirrorgen.data") / SAMPLE_NAME))
