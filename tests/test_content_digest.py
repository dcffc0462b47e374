"""The twin's source identity (``source_digest``): a content digest computed from what ``mirror``
reads anyway, one pass over the input (:mod:`mirrorgen.io.content_digest`).

On the shipped sample (3 Stack demos, two 84x84 cameras, gzip) and rewritten copies of it.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from mirrorgen.commands.merge import MergeOptions, merge_files
from mirrorgen.commands.twin import MirrorOptions, mirror_file
from mirrorgen.errors import MirrorgenError
from mirrorgen.io.content_digest import file_content_digest, source_matches
from mirrorgen.io.hdf5 import file_digest

from h5rewrite import SAMPLE, rewrite as _rewrite


def _recorded(twin: Path) -> str:
    with h5py.File(twin, "r") as f:
        return json.loads(f["data"].attrs["mirrorgen"])["source_digest"]


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("extra", [{}, {"centre": "agentview"}, {"recentre": True},
                                   {"drop": ("obs/robot0_eye_in_hand_image",)}])
def test_mirror_records_the_digest_of_what_it_read(tmp_path, workers, extra):
    twin = tmp_path / "twin.hdf5"
    mirror_file(SAMPLE, twin, MirrorOptions(**extra), progress=False, workers=workers)
    assert _recorded(twin) == file_content_digest(SAMPLE)
    assert _recorded(twin).startswith("sha256:")


def test_zarr_store_records_it_too(tmp_path):
    import zarr

    twin, store = tmp_path / "twin.hdf5", tmp_path / "demos.zarr"
    mirror_file(SAMPLE, twin, progress=False, zarr_path=store)
    assert zarr.open_group(str(store), mode="r").attrs["mirrorgen"]["source_digest"] == file_content_digest(SAMPLE)


def test_every_kind_of_change_changes_it(tmp_path):
    base = file_content_digest(SAMPLE)
    edits = {
        "one pixel": lambda p, x: _poke(x, p == "data/demo_1/obs/agentview_image", (7, 40, 40, 1)),
        "one state": lambda p, x: _poke(x, p == "data/demo_2/states", (3, 9)),
        "one action": lambda p, x: _poke(x, p == "data/demo_0/actions", (0, 0)),
        "a mask": lambda p, x: x[::-1].copy() if p.startswith("mask/") and len(x) > 1 else x,
    }
    seen = {base}
    for what, edit in edits.items():
        d = file_content_digest(_rewrite(SAMPLE, tmp_path / f"{len(seen)}.hdf5", edit=edit))
        assert d not in seen, what
        seen.add(d)
    attr = tmp_path / "attr.hdf5"
    shutil.copy(SAMPLE, attr)
    with h5py.File(attr, "a") as f:
        f["data/demo_0"].attrs["num_samples"] = np.int32(f["data/demo_0"].attrs["num_samples"])  # same value, other dtype
    assert file_content_digest(attr) != base
    renamed = tmp_path / "renamed.hdf5"
    shutil.copy(SAMPLE, renamed)
    with h5py.File(renamed, "a") as f:
        f.move("data/demo_0/obs/object", "data/demo_0/obs/object_state")
    assert file_content_digest(renamed) != base


def _poke(x: np.ndarray, hit: bool, index: tuple) -> np.ndarray:
    if not hit:
        return x
    x = x.copy()
    x[index] = x[index] + 1 if x.dtype != np.uint8 else np.uint8(x[index] ^ 1)
    return x


def test_a_repacked_copy_is_the_same_source(tmp_path):
    """Same values, other compression and chunks: same content, same digest; the file bytes differ."""
    repacked = _rewrite(SAMPLE, tmp_path / "repacked.hdf5", compression="lzf")
    assert file_digest(repacked) != file_digest(SAMPLE)
    assert file_content_digest(repacked) == file_content_digest(SAMPLE)


def test_twins_of_older_versions_are_checked_by_their_file_digest(tmp_path):
    old = file_digest(SAMPLE)
    assert source_matches(SAMPLE, old) == (True, old)
    other = _rewrite(SAMPLE, tmp_path / "other.hdf5", compression="lzf")
    assert source_matches(other, old)[0] is False


def test_merge_refuses_a_changed_source(tmp_path):
    twin = tmp_path / "twin.hdf5"
    mirror_file(SAMPLE, twin, progress=False)
    changed = _rewrite(SAMPLE, tmp_path / "changed.hdf5",
                       edit=lambda p, x: _poke(x, p == "data/demo_1/obs/agentview_image", (0, 0, 0, 0)))
    with pytest.raises(MirrorgenError, match="is not a twin of changed.hdf5"):
        merge_files(changed, twin, tmp_path / "merged.hdf5", MergeOptions(), progress=False)
    merge_files(SAMPLE, twin, tmp_path / "merged.hdf5", MergeOptions(), progress=False)


PROBE = """
import sys
from mirrorgen.commands.twin import mirror_file
mirror_file(sys.argv[1], sys.argv[2], progress=False)
io = dict(line.split(": ") for line in open("/proc/self/io").read().splitlines())
print(int(io["rchar"]))
"""


@pytest.mark.skipif(not Path("/proc/self/io").exists(), reason="needs Linux /proc/<pid>/io")
def test_mirror_reads_its_input_once(tmp_path):
    """Every byte ``mirror`` reads through read()/pread(), counted by the kernel: about one
    input's worth (before, the file-bytes digest read the whole input a second time)."""
    src = _rewrite(SAMPLE, tmp_path / "plain.hdf5")  # uncompressed: file bytes = the values
    size = src.stat().st_size
    out = subprocess.run([sys.executable, "-c", PROBE, str(src), str(tmp_path / "t.hdf5")], check=True,
                         capture_output=True, text=True).stdout.split()[-1]
    baseline = subprocess.run([sys.executable, "-c", PROBE.replace("mirror_file(sys.argv[1], sys.argv[2], "
                                                                   "progress=False)", "pass"), "x", "y"],
                              check=True, capture_output=True, text=True).stdout.split()[-1]
    read = int(out) - int(baseline)  # less what Python's start-up and imports read
    assert 0.9 * size < read < 1.3 * size, f"mirror read {read / size:.2f} x the input"
