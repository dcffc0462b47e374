"""Run one of MimicGen's own scripts in the robomimic playback venv:
``python mimicgen_script.py SCRIPT ARGS...`` runs ``mimicgen.scripts.SCRIPT`` (``prepare_src_dataset``,
``generate_dataset``) with the script's arguments.

The scripts import ``robomimic.utils.file_utils``, which imports robomimic's policy networks
and through them torchvision, at import time. Preparing a source and generating from it use
none of it (the environment, MimicGen's environment interface and h5py), and PyPI's torchvision does not import
beside the CPU torch this machine has (``operator torchvision::nms does not exist``). So
``torchvision`` is an empty package here: any module under it imports, any attribute is an inert
placeholder, and calling one raises. Everything that runs is MimicGen's and robosuite's code.
"""
from __future__ import annotations

import importlib.abc
import importlib.machinery
import runpy
import sys
import types


class _Unavailable:
    """A torchvision attribute: usable in class bodies and signatures, never called."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr: str) -> "_Unavailable":
        return _Unavailable(f"{self._name}.{attr}")

    def __call__(self, *args, **kwargs):
        raise RuntimeError(f"{self._name} was called, but torchvision is not installed in this venv")

    def __mro_entries__(self, bases):
        return (object,)


class _EmptyPackages(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """``torchvision`` and every ``torchvision.*`` as empty packages."""

    def find_spec(self, name, path=None, target=None):
        if name == "torchvision" or name.startswith("torchvision."):
            return importlib.machinery.ModuleSpec(name, self, is_package=True)
        return None

    def create_module(self, spec):
        mod = types.ModuleType(spec.name)
        mod.__path__ = []
        mod.__getattr__ = lambda attr, _n=spec.name: _Unavailable(f"{_n}.{attr}")
        return mod

    def exec_module(self, module):
        pass


if __name__ == "__main__":
    sys.meta_path.insert(0, _EmptyPackages())
    script = sys.argv[1]
    sys.argv = [script, *sys.argv[2:]]
    runpy.run_module(f"mimicgen.scripts.{script}", run_name="__main__")
