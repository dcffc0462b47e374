"""Outputs appear whole or not at all."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from mirrorgen.io.atomic import SCRATCH_MARK, TMP_MARK, atomic_output, scratch_directory
from mirrorgen.errors import MirrorgenError


def test_success_renames_into_place(tmp_path):
    target = tmp_path / "out.hdf5"
    with atomic_output(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".out.hdf5" + TMP_MARK)
        tmp.write_bytes(b"done")
    assert target.read_bytes() == b"done"
    assert [p.name for p in tmp_path.iterdir()] == ["out.hdf5"]


def test_the_writer_creates_the_temporary_fresh(tmp_path):
    """The temporary's name is reserved, not created: opening an existing file with truncation
    (h5py's "w") makes ext4 write the whole file back at close."""
    import h5py

    target = tmp_path / "out.hdf5"
    with atomic_output(target) as tmp:
        assert not tmp.exists()
        with h5py.File(tmp, "w") as f:
            f["x"] = [1, 2, 3]
    with h5py.File(target, "r") as f:
        assert f["x"][()].tolist() == [1, 2, 3]
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def test_a_writer_that_writes_nothing_publishes_nothing(tmp_path):
    target = tmp_path / "out.hdf5"
    with pytest.raises(MirrorgenError, match="not written"):
        with atomic_output(target):
            pass
    assert list(tmp_path.iterdir()) == []


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_failure_leaves_nothing(tmp_path):
    target = tmp_path / "out.hdf5"
    with pytest.raises(RuntimeError):
        with atomic_output(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_existing_output_is_refused_unless_overwrite(tmp_path):
    target = tmp_path / "out.hdf5"
    target.write_bytes(b"old")
    with pytest.raises(MirrorgenError, match="--overwrite"):
        with atomic_output(target):
            pass
    assert target.read_bytes() == b"old"
    with atomic_output(target, overwrite=True) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new"


def test_directory_outputs(tmp_path):
    target = tmp_path / "store.zarr"
    with atomic_output(target, directory=True) as tmp:
        (tmp / "a").write_text("1")
    assert (target / "a").read_text() == "1"


def test_sigkill_leaves_no_output_and_next_run_cleans_up(tmp_path):
    target = tmp_path / "out.hdf5"
    code = textwrap.dedent(f"""
        import os, time
        from mirrorgen.io.atomic import atomic_output
        with atomic_output({str(target)!r}) as tmp:
            tmp.write_bytes(b"partial")
            print("writing", flush=True)
            time.sleep(60)
    """)
    _kill(_writing(code))
    assert not target.exists()
    leftovers = list(tmp_path.iterdir())
    assert len(leftovers) == 1 and TMP_MARK in leftovers[0].name  # hidden, recognisable
    with atomic_output(target) as tmp:
        tmp.write_bytes(b"complete")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.hdf5"]


def test_a_scratch_directory_goes_when_its_run_ends_however_it_ends(tmp_path):
    with scratch_directory(tmp_path) as scratch:
        assert scratch.parent == tmp_path and scratch.name.startswith(f"{SCRATCH_MARK}{os.getpid()}-")
        (scratch / "part.hdf5").write_bytes(b"x")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RuntimeError), scratch_directory(tmp_path) as scratch:
        (scratch / "part.hdf5").write_bytes(b"x")
        raise RuntimeError("the run failed")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(MirrorgenError, match=f"cannot create a scratch directory in {tmp_path / 'none'}"):
        with scratch_directory(tmp_path / "none"):
            pass


def test_a_killed_runs_scratch_directory_goes_with_the_next_run_and_a_live_ones_stays(tmp_path):
    """A SIGKILLed run leaves its scratch directory; the next run's removes it (its process is
    gone), but never one whose process still runs."""
    code = textwrap.dedent(f"""
        import time
        from mirrorgen.io.atomic import scratch_directory
        with scratch_directory({str(tmp_path)!r}) as scratch:
            (scratch / "part.hdf5").write_bytes(b"partial")
            print("writing", flush=True)
            time.sleep(60)
    """)
    killed = _kill(_writing(code))
    assert [p.name.split("-")[2] for p in tmp_path.iterdir()] == [str(killed.pid)]
    live = _writing(code)
    try:
        assert [p.name.split("-")[2] for p in tmp_path.iterdir()] == [str(live.pid)]  # the killed run's: gone
        with scratch_directory(tmp_path) as mine:
            assert sorted(p.name.split("-")[2] for p in tmp_path.iterdir()) == sorted([str(live.pid), str(os.getpid())])
            assert mine.exists()
    finally:
        _kill(live)


def _writing(code: str) -> subprocess.Popen:
    """A Python process running ``code``, once it has printed ``writing``."""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    return proc


def _kill(proc: subprocess.Popen) -> subprocess.Popen:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return proc
