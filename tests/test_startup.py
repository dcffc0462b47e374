"""A fast start: each command imports only what its input needs (docs/performance.md; the
time itself is benchmarked in bench/, not asserted here). Read from ``python -X importtime``
of the real command in a fresh process."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from h5rewrite import SAMPLE

HEAVY = ("cv2", "scipy", "tqdm", "importlib.metadata", "robosuite", "zarr", "torch", "pyarrow", "av")
#: loaded only for what they serve: two-arm files, and the command that runs
SINGLE_ARM_SKIPS = ("mirrorgen.mirror.two_arm", "mirrorgen.scene.two_arm")
OTHER_COMMANDS = ("mirrorgen.cli.merge_cmd", "mirrorgen.cli.preview_cmd", "mirrorgen.cli.record_cmd",
                  "mirrorgen.cli.validate_cmd")


def _imported(*argv: str) -> set[str]:
    env = {**os.environ, "MUJOCO_GL": "disable"}
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "mirrorgen", "--no-config", *argv],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return {line.rsplit("|", 1)[1].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}


def _lowdim(tmp_path):
    import h5py

    path = tmp_path / "lowdim.hdf5"
    with h5py.File(SAMPLE, "r") as src, h5py.File(path, "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        src.copy(src["data"], dst, name="data")
        if "mask" in src:
            src.copy(src["mask"], dst, name="mask")
        for demo in dst["data"].values():
            for group in ("obs", "next_obs"):
                for key in [k for k in demo[group] if k.endswith("_image")]:
                    del demo[group][key]
    return path


def test_inspect_imports_no_image_progress_or_simulator_library():
    mods = _imported("inspect", str(SAMPLE))
    assert "h5py" in mods and "mujoco" in mods  # what it needs: the file and the scene
    assert not [m for m in HEAVY if m in mods], sorted(m for m in HEAVY if m in mods)
    assert not [m for m in (*SINGLE_ARM_SKIPS, *OTHER_COMMANDS) if m in mods]


@pytest.mark.parametrize("images", [False, True])
def test_mirror_imports_opencv_only_for_images(tmp_path, images):
    src = SAMPLE if images else _lowdim(tmp_path)
    mods = _imported("mirror", str(src), str(tmp_path / "twin.hdf5"), "-q")
    assert ("cv2" in mods) is images  # the flip of whole demos' frames is OpenCV's
    rest = [m for m in (*HEAVY, *SINGLE_ARM_SKIPS, *OTHER_COMMANDS) if m in mods and m != "cv2"]
    assert not rest, rest
