"""``mirror --workers N`` uses workers only where they share out real work (compression), and
says so when it does not: on uncompressed input one process is faster (docs/performance.md)."""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
from click.testing import CliRunner

from mirrorgen.cli.main import main
from mirrorgen.commands.twin import mirror_file

from h5rewrite import SAMPLE, rewrite


def test_uncompressed_input_runs_in_one_process_and_says_so(tmp_path):
    src = rewrite(SAMPLE, tmp_path / "plain.hdf5")  # no filters: nothing for workers to share out
    r = CliRunner().invoke(main, ["--no-config", "mirror", str(src), str(tmp_path / "t.hdf5"), "--workers", "2",
                                  "--json"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["workers"] == 1
    assert "not compressed" in summary["workers_note"] and "using one process" in summary["workers_note"]
    assert "using one process" in r.stderr


def test_compressed_input_keeps_its_workers_and_the_same_twin(tmp_path):
    one = mirror_file(SAMPLE, tmp_path / "one.hdf5", progress=False)
    two = mirror_file(SAMPLE, tmp_path / "two.hdf5", progress=False, workers=2)
    assert (one["workers"], one["workers_note"]) == (1, None)
    assert (two["workers"], two["workers_note"]) == (2, None)
    with h5py.File(tmp_path / "one.hdf5", "r") as a, h5py.File(tmp_path / "two.hdf5", "r") as b:
        paths = []
        a.visit(lambda p: paths.append(p) if isinstance(a[p], h5py.Dataset) else None)
        assert paths
        for p in paths:
            assert a[p].compression == b[p].compression and a[p].chunks == b[p].chunks, p
            np.testing.assert_array_equal(a[p][()], b[p][()], err_msg=p)


def test_workers_hand_over_demos_in_a_scratch_directory_that_goes_with_the_run(tmp_path, monkeypatch):
    """Local workers write each demo's file into a scratch directory in TMPDIR, and the parent
    removes each once copied; the directory goes when the run ends, however it ends."""
    import tempfile

    from mirrorgen.errors import MirrorgenError
    from mirrorgen.io import hdf5

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    seen: list[tuple[Path, list[str]]] = []
    copy = hdf5.copy_image_groups

    def watched(image, targets, name):
        seen.append((image, sorted(p.name for p in image.parent.iterdir())))
        copy(image, targets, name)
        assert not image.exists()  # removed once copied
    monkeypatch.setattr("mirrorgen.commands.twin.copy_image_groups", watched)
    mirror_file(SAMPLE, tmp_path / "two.hdf5", progress=False, workers=2)
    with h5py.File(SAMPLE, "r") as f:
        names = list(f["data"])
    assert [image.name for image, _ in seen] == [f"{n}.hdf5" for n in names]
    assert all(image.parent.parent == scratch and image.name in there for image, there in seen)
    assert list(scratch.iterdir()) == []

    def fails(image, targets, name):
        raise MirrorgenError("the output's disk failed", file=str(tmp_path / "three.hdf5"))
    monkeypatch.setattr("mirrorgen.commands.twin.copy_image_groups", fails)
    import pytest

    with pytest.raises(MirrorgenError, match="disk failed"):
        mirror_file(SAMPLE, tmp_path / "three.hdf5", progress=False, workers=2)
    assert list(scratch.iterdir()) == [] and not (tmp_path / "three.hdf5").exists()
