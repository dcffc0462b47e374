"""The installed tool: import names, console scripts, cv2, and a wheel in a fresh venv."""
from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import subprocess
import sys
import venv
from pathlib import Path

import numpy as np
import pytest

import mirrorgen

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run(*cmd, **kw):
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=600, **kw)


def test_namespaced_subpackages_come_from_card_folders():
    import mirrorgen.cli
    import mirrorgen.validators

    assert Path(mirrorgen.cli.__file__).parent.name == "cli"
    assert Path(mirrorgen.validators.__file__).parent.name == "validators"
    # nothing of ours claims the generic top-level names
    top = importlib.metadata.distribution("mirrorgen").read_text("top_level.txt")
    if top is not None:
        assert set(top.split()) <= {"mirrorgen"}
    spec = importlib.util.find_spec("validators")
    assert spec is None or "mirrorgen" not in str(spec.origin)


@pytest.mark.parametrize("argv", [["mirrorgen"], [sys.executable, "-m", "mirrorgen"]])
def test_help_and_version(argv):
    if argv == ["mirrorgen"]:
        argv = [str(BIN / "mirrorgen")]
    out = run(*argv, "--help")
    assert out.returncode == 0, out.stderr
    assert "inspect" in out.stdout and "record" in out.stdout
    out = run(*argv, "--version")
    assert out.returncode == 0
    assert mirrorgen.__version__ in out.stdout


def test_cv2_is_the_headless_build_and_works():
    import cv2

    dists = {d.metadata["Name"].lower() for d in importlib.metadata.distributions()}
    assert "opencv-python-headless" in dists
    assert "opencv-python" not in dists, "both opencv builds installed: they overwrite each other's cv2/"
    img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    np.testing.assert_array_equal(cv2.flip(img, 1), img[:, ::-1])
    ok, png = cv2.imencode(".png", img)
    assert ok
    np.testing.assert_array_equal(cv2.imdecode(png, cv2.IMREAD_UNCHANGED), img)
    assert "GTK" not in cv2.getBuildInformation().split("GUI:")[-1].split("\n")[1]


def test_robosuite_imports_with_headless_cv2():
    pytest.importorskip("robosuite")
    out = run(sys.executable, "-c", "import robosuite, cv2; print(robosuite.__version__)")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("1.4.1")


@pytest.mark.slow
@pytest.mark.network
def test_wheel_installs_in_a_fresh_venv_and_runs(tmp_path):
    """Build the wheel, install it (core dependencies only) in a new venv, run real commands."""
    dist = tmp_path / "dist"
    out = run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", dist, REPO)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    wheel = next(dist.glob("mirrorgen-*.whl"))
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    out = run(py, "-m", "pip", "install", "-q", wheel)
    assert out.returncode == 0, out.stderr[-3000:]
    exe = env_dir / "bin" / "mirrorgen"
    out = run(exe, "--help")
    assert out.returncode == 0 and "inspect" in out.stdout, out.stderr
    # the core installs light: no robosuite in the fresh venv
    out = run(py, "-c", "import importlib.util as u; print(u.find_spec('robosuite') is None)")
    assert out.stdout.strip() == "True"
    sample = run(py, "-c", "import mirrorgen.samples as s; print(s.sample_path())", cwd=tmp_path).stdout.strip()
    assert sample.startswith(str(env_dir)), sample
    out = run(exe, "inspect", sample, "--json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert '"env_name": "Stack"' in out.stdout
    # recording without the sim extra is a clear one-line error, not a traceback
    out = run(exe, "record", tmp_path / "x.hdf5", cwd=tmp_path)
    assert out.returncode == 1 and "mirrorgen[sim]" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "x.hdf5").exists()
