"""Run robomimic's own ``scripts/playback_dataset.py`` (run in the playback venv).

Not a test module: ``tests/test_robomimic_playback.py`` runs it with the Python of a separate
venv that holds the vendored robomimic (MimicGen's pin, installed ``--no-deps``) and the CPU
torch, layered over the main venv's robosuite and MuJoCo. Arguments are the script's own
(``--dataset F --use-actions --n N``); the module runs as ``python -m
robomimic.scripts.playback_dataset`` would run it (``runpy``, ``__main__``), printing what it
prints.

One import is detoured when torchvision is not installed (it is not here: PyPI's torchvision
links ``libtorch_cuda.so`` and cannot load beside the CPU torch): the script imports
``robomimic.utils.file_utils``, whose ``from robomimic.algo import ...`` pulls in the training
stack and torchvision. The module is compiled from the installed file itself with exactly
those import statements left out, so every function the script calls is robomimic's own;
only the policy-loading functions, which playback never calls, lose the names they need.
"""
from __future__ import annotations

import ast
import importlib.util
import os
import runpy
import sys
import types

TRAINING_IMPORTS = {"robomimic.algo"}


def file_utils_without_training_stack() -> types.ModuleType:
    import robomimic.utils

    spec = importlib.util.find_spec("robomimic.utils.file_utils")
    with open(spec.origin) as f:
        tree = ast.parse(f.read(), spec.origin)
    kept = [n for n in tree.body
            if not (isinstance(n, ast.ImportFrom) and n.module in TRAINING_IMPORTS)]
    dropped = len(tree.body) - len(kept)
    if dropped != 2:   # algo_factory and RolloutPolicy: anything else means another robomimic
        raise SystemExit(f"error: expected 2 'from robomimic.algo import' lines in {spec.origin}, found {dropped}")
    module = types.ModuleType(spec.name)
    module.__file__ = spec.origin
    module.__package__ = "robomimic.utils"
    sys.modules[spec.name] = module
    exec(compile(ast.Module(body=kept, type_ignores=[]), spec.origin, "exec"), module.__dict__)
    robomimic.utils.file_utils = module
    return module


def main(argv: list[str]) -> None:
    if importlib.util.find_spec("torchvision") is None:
        file_utils_without_training_stack()
        print("robomimic playback: file_utils without 'from robomimic.algo import' (no torchvision)",
              file=sys.stderr, flush=True)
    sys.argv = [os.path.join("robomimic", "scripts", "playback_dataset.py"), *argv]
    runpy.run_module("robomimic.scripts.playback_dataset", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
