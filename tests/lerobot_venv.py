"""The cached venvs that hold lerobot's own dataset reader (0.4.x reads v3.0, 0.3.x reads v2.1).

lerobot cannot share mirrorgen's venv (its torch pin, and lerobot 0.6 needs Python >= 3.12),
so the reader tests run ``tests/lerobot_reader.py`` with the Python of a venv built here once
and cached by ``venvs.cached_env``. lerobot 0.4.x pins ``torch < 2.11`` and this machine's
local CPU wheel is newer, so torch and torchvision come from PyPI at exact versions
(CUDA builds; they run on CPU), installed once in a venv of their own that both readers use.
Run this file directly to build the venvs ahead of a test run.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from venvs import Unavailable, cached_env, env_python, run  # noqa: E402

TORCH = ["torch==2.7.1", "torchvision==0.22.1"]
#: name -> (lerobot requirement, the dataset format its reader reads)
READERS = {
    "lerobot04": ("lerobot==0.4.4", "v3.0"),
    "lerobot03": ("lerobot==0.3.3", "v2.1"),
}
_VERSIONS = ("import json, importlib.metadata as m\n"
             "print(json.dumps({p: m.version(p) for p in ('lerobot', 'torch', 'av', 'pyarrow', 'datasets')}))")


def _pip(env_dir: Path, *args) -> None:
    """pip with a long timeout: the torch wheels and their CUDA libraries are GBs."""
    proc = run([env_python(env_dir), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                "--no-input", *args], timeout=5400, check=False)
    if proc.returncode:
        raise Unavailable(f"pip install {' '.join(args)}: {proc.stderr.strip()[-800:]}")


def _site_packages(python: Path) -> str:
    return run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['platlib'])"]).stdout.strip()


def torch_env(tmp_path_factory=None) -> dict:
    """The venv holding :data:`TORCH` alone (several GB), which both reader venvs use (a ``.pth``
    file of theirs adds its site-packages): installed once instead of once per reader."""
    def build(env_dir):
        _pip(env_dir, *TORCH)
        return {"site_packages": _site_packages(env_python(env_dir))}

    return cached_env("torch", [TORCH], build, tmp_path_factory)


def lerobot_env(name: str = "lerobot04", tmp_path_factory=None) -> dict:
    """The reader venv ``name`` (built the first time): its python and package versions. torch and
    torchvision are :func:`torch_env`'s; pip sees them there as installed and keeps them."""
    requirement, _ = READERS[name]
    base = torch_env(tmp_path_factory)["site_packages"]

    def build(env_dir):
        site = Path(_site_packages(env_python(env_dir)))
        (site / "mirrorgen-torch.pth").write_text(base + "\n")
        _pip(env_dir, requirement, *TORCH)
        info = json.loads(run([env_python(env_dir), "-c", _VERSIONS]).stdout)
        torch_at = run([env_python(env_dir), "-c", "import torch; print(torch.__file__)"]).stdout.strip()
        if not torch_at.startswith(base):
            raise Unavailable(f"{name}: pip installed its own torch ({torch_at}) instead of using {base}")
        return info

    return cached_env(name, [TORCH, requirement, base], build, tmp_path_factory)


if __name__ == "__main__":
    for arg in sys.argv[1:] or list(READERS):
        print(arg, lerobot_env(arg), flush=True)
