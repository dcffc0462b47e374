"""The venv fixtures: each reader the tests load outputs with, in a cached venv of its own
(built by :mod:`venvs`). Registered for every test module by conftest.py.

* ``robomimic_env``: robomimic 0.3.0 (``--no-deps``) with the CPU torch: ``SequenceDataset`` and
  the dataset scripts (tests/test_readers.py);
* ``playback_env``: MimicGen's robomimic wheel layered over the main venv's robosuite and
  MuJoCo, for ``playback_dataset.py`` (tests/test_robomimic_playback.py);
* ``lerobot04``, ``lerobot03``: lerobot's own dataset readers for the v3.0 and v2.1 exports
  (tests/test_lerobot.py; the venvs are built by tests/lerobot_venv.py);
* ``zarr2_env``: zarr 2.x, diffusion policy's reader (tests/test_zarr_store.py);
* ``jpeg2k_writer``: mirrorgen with zarr 3 and imagecodecs (tests/test_zarr_store.py);
* ``mujoco23_env``: mirrorgen (editable, this checkout) with robosuite 1.4.1 on mujoco 2.3.7,
  the stack robomimic's and MimicGen's data were recorded with and the only one robosuite's
  Sawyer loads under (tests/test_robots.py).
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import json
import os
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

from lerobot_venv import lerobot_env
from venvs import Unavailable, cached_env, env_python, pip, run

# -- robomimic 0.3.0 (reader) -------------------------------------------------------------------
#: torch pinned exactly: the CPU wheel on this machine's disk (a range would fetch a CUDA build).
#: The rest is what robomimic.utils.dataset / obs_utils / env_utils import, at the versions tested.
ROBOMIMIC_REQS = ["torch==2.13.0", "numpy==2.4.6", "h5py==3.16.0", "tqdm==4.70.1", "termcolor==3.4.0"]
ROBOMIMIC = "robomimic==0.3.0"
_ROBOMIMIC_VERSIONS = ("import json, importlib.metadata as m\n"
             "print(json.dumps({p: m.version(p) for p in ('robomimic', 'torch', 'numpy', 'h5py')}))")


@pytest.fixture(scope="session")
def robomimic_env(tmp_path_factory):
    def build(env_dir):
        for args in (ROBOMIMIC_REQS, ["--no-deps", ROBOMIMIC]):
            proc = pip(env_dir, *args, check=False)
            if proc.returncode:
                raise Unavailable(f"pip install {' '.join(args)}: {proc.stderr.strip()[-800:]}")
        return json.loads(run([env_python(env_dir), "-c", _ROBOMIMIC_VERSIONS]).stdout)
    try:
        info = cached_env("robomimic", [ROBOMIMIC_REQS, ROBOMIMIC], build, tmp_path_factory)
    except Unavailable as exc:
        pytest.skip(f"pip cannot install robomimic 0.3.0 for the reader tests (no network?): {exc}")
    print(f"\nrobomimic reader venv: {'cached' if info['cached'] else 'built'}, "
          f"built in {info['install_seconds']} s: {info}")
    assert info["robomimic"] == "0.3.0" and info["torch"].startswith("2.13.0"), info
    return info


# -- robomimic playback (MimicGen's pin) --------------------------------------------------------
REPO = Path(__file__).resolve().parent.parent
WHEEL = REPO.parent / "shared" / "vendor" / "robomimic-0.3.0-py3-none-any.whl"
#: torch pinned exactly: the CPU wheel on this machine's disk (a range would fetch a CUDA build).
#: robomimic's obs_utils imports torch; the playback script imports imageio, and matplotlib
#: through robomimic.utils.vis_utils; MimicGen's prepare_src_dataset imports gdown and
#: huggingface_hub (through
#: mimicgen.utils.file_utils). Everything else comes from the main venv.
PLAYBACK_REQS = ["torch==2.13.0", "imageio==2.38.2", "matplotlib==3.11.2", "gdown==7.0.0",
                 "huggingface_hub==2.8.0"]
#: what must come from the main venv (the builds mirrorgen recorded and replayed with)
LAYERED = ("robosuite", "mujoco", "numpy", "h5py")
_PROBE = """
import importlib, importlib.metadata as m, json, sys, sysconfig
mods = {n: importlib.import_module(n) for n in ("robomimic", "torch", "robosuite", "mujoco", "numpy", "h5py",
                                                "imageio", "matplotlib")}
own = sysconfig.get_paths()["purelib"]
print(json.dumps({"versions": {n: m.version(n) for n in mods},
                  "files": {n: mod.__file__ for n, mod in mods.items()},
                  "own_site": own,
                  "own_dists": sorted(d.metadata["Name"].lower() for d in m.distributions(path=[own]))}))
"""


def _fail_or_skip(msg: str):
    if os.environ.get("CI") == "true":
        pytest.fail(msg, pytrace=False)
    pytest.skip(msg)


def _sim_pin(name: str) -> str:
    sim = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]["sim"]
    return next(r.split("==")[1] for r in sim if r.startswith(f"{name}=="))


@pytest.fixture(scope="session")
def playback_env(tmp_path_factory):
    if not WHEEL.exists():
        _fail_or_skip(f"vendored robomimic wheel not found: {WHEEL} (shared/ beside the repo)")
    layer = Path(sysconfig.get_paths()["purelib"])
    layer_dists = sorted({(d.metadata["Name"].lower(), d.version)
                          for d in importlib.metadata.distributions(path=[str(layer)])})
    for name in ("robosuite", "mujoco"):
        want = _sim_pin(name)
        assert dict(layer_dists).get(name) == want, f"main venv has {name} {dict(layer_dists).get(name)}, sim extra pins {want}"

    def build(env_dir):
        py = env_python(env_dir)
        own = Path(run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
        # appended to sys.path after the venv's own site-packages; its .pth hooks (the editable
        # mirrorgen) are not run, so the playback venv sees installed distributions only
        (own / "mirrorgen-main-venv.pth").write_text(f"{layer}\n")
        constraints = env_dir / "main-venv-constraints.txt"
        constraints.write_text("".join(f"{n}=={v}\n" for n, v in layer_dists))
        for args in (["-c", constraints, *PLAYBACK_REQS], ["--no-deps", WHEEL]):
            proc = pip(env_dir, *args, check=False)
            if proc.returncode:
                raise Unavailable(f"pip install {' '.join(map(str, args))}: {proc.stderr.strip()[-800:]}")
        return json.loads(run([py, "-c", _PROBE], cwd=env_dir).stdout)

    key = [hashlib.sha256(WHEEL.read_bytes()).hexdigest(), PLAYBACK_REQS, str(layer), layer_dists]
    try:
        info = cached_env("robomimic-playback", key, build, tmp_path_factory)
    except Unavailable as exc:
        _fail_or_skip(f"pip cannot build the robomimic playback venv: {exc}")
    print(f"\nrobomimic playback venv: {'cached' if info['cached'] else 'built'}, "
          f"built in {info['install_seconds']} s: {info['versions']}")
    v, files = info["versions"], info["files"]
    assert v["robomimic"] == "0.3.0" and v["torch"] == "2.13.0+cpu", v
    assert v["robosuite"] == "1.4.1" and v["mujoco"] == _sim_pin("mujoco"), v
    for name in LAYERED:       # from the main venv, not shadowed by a copy of the playback venv's
        assert files[name].startswith(str(layer) + os.sep), (name, files[name])
        assert name not in info["own_dists"], (name, info["own_dists"])
    # torch from this venv, unless the main venv has the CPU build itself (the bench extra): then
    # pip keeps the main venv's (the layer is on sys.path), which is the same build
    own = ("robomimic",) if dict(layer_dists).get("torch", "").startswith("2.13.0") else ("robomimic", "torch")
    for name in own:
        assert files[name].startswith(info["own_site"] + os.sep), (name, files[name])
    return info


# -- separate venvs: zarr 2.x reader, zarr 3 + imagecodecs writer ----------------------------
# zarr 2.12.0 is what diffusion policy / EquiDiff / MirrorDuo pin. numcodecs 0.10.2 (their pin)
# has no wheel for Python 3.11 and its sdist fails to build, so 0.11.0 (the first release with
# 3.11 wheels) is the closest; both need numpy < 2.
ZARR2_CANDIDATES = [
    ["zarr==2.12.0", "numcodecs==0.11.0", "numpy<2"],
    ["zarr==2.18.*", "numcodecs==0.12.*", "numpy<2"],
]
ZARR2_IMAGECODECS = ["imagecodecs", "numpy<2"]
_VERSIONS = ("import json, importlib; out = {}\n"
             "for m in ('zarr', 'numcodecs', 'numpy', 'imagecodecs'):\n"
             "    try: out[m] = importlib.import_module(m).__version__\n"
             "    except Exception: out[m] = None\n"
             "print(json.dumps(out))")


@pytest.fixture(scope="session")
def zarr2_env(tmp_path_factory):
    """A venv with zarr 2.x (+ imagecodecs when it installs): diffusion policy's reader."""
    def build(env_dir):
        errors = []
        for reqs in ZARR2_CANDIDATES:
            proc = pip(env_dir, "--only-binary=numcodecs,numpy", *reqs, check=False)
            if proc.returncode == 0:
                break
            errors.append(f"{' '.join(reqs)}: {proc.stderr.strip()[-800:]}")
        else:
            raise Unavailable("\n".join(errors))
        pip(env_dir, "--only-binary=:all:", *ZARR2_IMAGECODECS, check=False)   # optional
        return json.loads(run([env_python(env_dir), "-c", _VERSIONS]).stdout)
    try:
        info = cached_env("zarr2", [ZARR2_CANDIDATES, ZARR2_IMAGECODECS], build, tmp_path_factory)
    except Unavailable as exc:
        pytest.skip(f"pip cannot install zarr 2 for the reader-compatibility tests (no network?): {exc}")
    assert info["zarr"].startswith("2."), info
    return info


@pytest.fixture(scope="session")
def jpeg2k_writer(tmp_path_factory):
    """A Python that runs mirrorgen with zarr 3 *and* imagecodecs.

    The main venv if it has imagecodecs; else a venv that adds imagecodecs on top of the main
    venv's site-packages (through a .pth file) so the main venv stays untouched.
    """
    with contextlib.suppress(ImportError):
        import imagecodecs  # noqa: F401
        return {"python": sys.executable, "imagecodecs": imagecodecs.__version__, "install_seconds": 0.0}
    main_site = sysconfig.get_paths()["purelib"]

    def build(env_dir):
        site_dir = Path(run([env_python(env_dir), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
        (site_dir / "zz_mirrorgen_main_venv.pth").write_text(f"import site; site.addsitedir({main_site!r})\n")
        pip(env_dir, "--no-deps", "--only-binary=:all:", "imagecodecs", check=False)
        return json.loads(run([env_python(env_dir), "-c", _VERSIONS]).stdout)
    info = cached_env("zarr3-imagecodecs", [main_site, "imagecodecs"], build, tmp_path_factory)
    if not info.get("imagecodecs") or not (info.get("zarr") or "").startswith("3."):
        pytest.skip(f"imagecodecs did not install next to zarr 3 ({info}); JPEG 2000 path untested")
    return info


# -- lerobot readers -----------------------------------------------------------------------------

def _lerobot_reader(name: str, version: str, tmp_path_factory) -> dict:
    try:
        info = lerobot_env(name, tmp_path_factory)
    except Unavailable as exc:
        pytest.skip(f"pip cannot install lerobot {version} for the reader tests (no network?): {exc}")
    print(f"\nlerobot reader venv: {'cached' if info['cached'] else 'built'} "
          f"(build took {info['install_seconds']} s): {info}")
    assert info["lerobot"] == version, info
    return info


@pytest.fixture(scope="session")
def lerobot04(tmp_path_factory):
    return _lerobot_reader("lerobot04", "0.4.4", tmp_path_factory)


@pytest.fixture(scope="session")
def lerobot03(tmp_path_factory):
    return _lerobot_reader("lerobot03", "0.3.3", tmp_path_factory)


# -- mujoco 2.3.7 + robosuite 1.4.1 (MimicGen's stack; the Sawyer) --------------------------------
#: what differs from the main venv; everything else is pinned to the main venv's versions
MUJOCO23_REQS = ["mujoco==2.3.7", "robosuite==1.4.1"]
#: the core's own requirements (pyproject.toml) plus pytest-free extras the tests run
_MUJOCO23_SHARED = ("numpy", "scipy", "h5py", "zarr", "click", "tqdm", "defusedxml", "numba", "pillow")
_MUJOCO23_PROBE = ("import json, importlib.metadata as m, mujoco, robosuite, mirrorgen\n"
                   "print(json.dumps({p: m.version(p) for p in ('mujoco', 'robosuite', 'numpy', 'h5py', "
                   "'opencv-python-headless')}))")


@pytest.fixture(scope="session")
def mujoco23_env(tmp_path_factory):
    """A venv running this checkout's mirrorgen (editable, so always the current code) on
    robosuite 1.4.1 + mujoco 2.3.7. The other packages take the main venv's versions; opencv
    is the headless build alone, as scripts/install.sh leaves it."""
    versions = {d.metadata["Name"].lower(): d.version for d in importlib.metadata.distributions()}
    shared = sorted((n, versions[n]) for n in _MUJOCO23_SHARED if n in versions)
    headless = versions.get("opencv-python-headless")

    def build(env_dir):
        constraints = env_dir / "main-venv-constraints.txt"
        constraints.write_text("".join(f"{n}=={v}\n" for n, v in shared))
        steps = (["-c", constraints, *MUJOCO23_REQS, *(n for n, _ in shared)],
                 ["--no-deps", "-e", REPO])
        for args in steps:
            proc = pip(env_dir, *args, check=False)
            if proc.returncode:
                raise Unavailable(f"pip install {' '.join(map(str, args))}: {proc.stderr.strip()[-800:]}")
        run([env_python(env_dir), "-m", "pip", "uninstall", "-q", "-y", "opencv-python", "opencv-python-headless"],
            check=False)
        pip(env_dir, "--no-deps", f"opencv-python-headless=={headless}")
        return json.loads(run([env_python(env_dir), "-c", _MUJOCO23_PROBE], cwd=env_dir).stdout)

    key = [MUJOCO23_REQS, shared, headless, str(REPO), hashlib.sha256((REPO / "pyproject.toml").read_bytes()).hexdigest()]
    try:
        info = cached_env("mujoco23", key, build, tmp_path_factory)
    except Unavailable as exc:
        _fail_or_skip(f"pip cannot build the mujoco 2.3.7 venv: {exc}")
    print(f"\nmujoco 2.3.7 venv: {'cached' if info['cached'] else 'built'}, built in {info['install_seconds']} s: "
          f"{ {k: v for k, v in info.items() if k not in ('python',)} }")
    assert info["mujoco"] == "2.3.7" and info["robosuite"] == "1.4.1", info
    return info
