"""Faults while writing: SIGKILL at random moments, a full disk, two runs on one output.

What :func:`mirrorgen.atomic.atomic_output` guarantees, and these tests check:

* the output path holds nothing or a complete result, never a partial one;
* temporaries are hidden (``.<name>.mirrorgen-tmp-<pid>-...``) and the next run removes those
  of dead runs;
* the input is never modified;
* without ``--overwrite``, of two runs writing the same output exactly one succeeds; the other
  fails with "output already exists" / "output appeared while this run was writing it".
"""
from __future__ import annotations

import hashlib
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from mirrorgen.io.atomic import PAUSE_VARIABLE, TMP_MARK

pytestmark = pytest.mark.sim

KILLS = 20


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "mirrorgen", *map(str, args)]


@pytest.fixture(scope="module")
def big_images(stack_images, tmp_path_factory) -> Path:
    """stack_images with its demos copied (h5py copy) to 8 demos: a run lasts a few seconds."""
    path = tmp_path_factory.mktemp("faults") / "stack8.hdf5"
    shutil.copy(stack_images, path)
    with h5py.File(path, "r+") as f:
        names = sorted(f["data"].keys())
        total = int(f["data"].attrs.get("total", 0))
        for i in range(len(names), 8):
            src = names[i % len(names)]
            f.copy(f[f"data/{src}"], f["data"], name=f"demo_{i}")
            total += int(f[f"data/{src}"].attrs["num_samples"])
        f["data"].attrs["total"] = total
    return path


def demo_count(path: Path) -> int:
    with h5py.File(path, "r") as f:
        return sum(1 for k in f["data"] if k.startswith("demo_"))


def assert_complete(out: Path, zarr: Path | None, n: int) -> None:
    """Whatever is at the output paths is a whole result."""
    if out.exists():
        assert demo_count(out) == n
        with h5py.File(out, "r") as f:
            assert "mirrorgen" in f["data"].attrs
            for d in f["data"]:
                f[f"data/{d}/actions"][()]
    if zarr is not None and zarr.exists():
        from mirrorgen.io.zarr_store import store_summary

        s = store_summary(zarr)
        assert s["n_episodes"] == 2 * n and s["n_mirrored"] == n


def temporaries(directory: Path) -> list[Path]:
    return [p for p in directory.iterdir() if TMP_MARK in p.name]


@pytest.mark.parametrize("with_zarr", [False, True], ids=["hdf5", "hdf5+zarr"])
def test_sigkill_at_random_moments(big_images, tmp_path, with_zarr):
    n = demo_count(big_images)
    digest = sha256(big_images)
    out, zarr = tmp_path / "twin.hdf5", (tmp_path / "merged.zarr" if with_zarr else None)
    args = cli("mirror", big_images, out, "--overwrite", "-q", *(["--zarr", zarr] if zarr else []))
    t0 = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, timeout=120)
    full = time.perf_counter() - t0  # one complete run, startup included
    shutil.rmtree(zarr, ignore_errors=True) if zarr else None
    out.unlink()
    rng = random.Random(1000 + with_zarr)
    outcomes = {"nothing": 0, "complete": 0, "temporaries": 0}
    for i in range(KILLS):
        if i % 5 == 0:  # sometimes start from a clean slate, sometimes over an earlier result
            out.unlink(missing_ok=True)
            if zarr is not None:
                shutil.rmtree(zarr, ignore_errors=True)
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.05, full * 1.05))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert_complete(out, zarr, n)
        left = temporaries(tmp_path)
        for p in left:
            assert p.name.startswith(".") and p.name.split(TMP_MARK)[0] in (f".{out.name}", f".{zarr and zarr.name}")
        outcomes["temporaries"] += bool(left)
        outcomes["complete" if out.exists() else "nothing"] += 1
        assert sha256(big_images) == digest
    # a run to completion cleans everything a killed run left behind
    r = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert temporaries(tmp_path) == [], outcomes
    assert_complete(out, zarr, n)
    assert sha256(big_images) == digest
    assert outcomes["temporaries"] > 0, outcomes  # some kills did land mid-write


def test_next_run_cleans_stale_temporaries(big_images, tmp_path):
    """A killed run's hidden temporaries are removed by the next run, even one that fails. The run
    is killed at a known point (its temporary written, not yet renamed: atomic.PAUSE_VARIABLE), so a
    loaded machine cannot let it finish first."""
    out, mark = tmp_path / "twin.hdf5", tmp_path.parent / f"{tmp_path.name}.paused"
    env = {**os.environ, PAUSE_VARIABLE: str(mark)}
    proc = subprocess.Popen(cli("mirror", big_images, out, "-q"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.time() + 300
        while not mark.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert mark.exists(), f"the run never reached its pause point (exit code {proc.poll()})"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    left = temporaries(tmp_path)
    assert [p.name for p in left] == [Path(mark.read_text()).name] and not out.exists()
    r = subprocess.run(cli("mirror", big_images, out, "-q"), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert temporaries(tmp_path) == [] and demo_count(out) == demo_count(big_images)


# -------------------------------------------------------------------------------------------------
# full disk
# -------------------------------------------------------------------------------------------------

@pytest.fixture
def tiny_disk(tmp_path):
    """A 2 MB tmpfs (root only)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount(8) for a small tmpfs")
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def _one_error_line(r) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 1, (r.returncode, r.stderr[-3000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr[-3000:]
    assert "Traceback" not in r.stderr and not lines[0].startswith("error: unexpected"), lines
    return lines[0]


def test_full_disk_hdf5_output(stack_images, tiny_disk):
    digest = sha256(stack_images)
    out = tiny_disk / "twin.hdf5"
    r = subprocess.run(cli("mirror", stack_images, out), capture_output=True, text=True, timeout=120)
    line = _one_error_line(r)
    assert str(out) in line and "no space" in line, line
    assert list(tiny_disk.iterdir()) == []
    assert sha256(stack_images) == digest


def test_full_disk_zarr_output(stack_images, tiny_disk, tmp_path):
    digest = sha256(stack_images)
    out, zarr = tmp_path / "twin.hdf5", tiny_disk / "merged.zarr"
    r = subprocess.run(cli("mirror", stack_images, out, "--zarr", zarr), capture_output=True, text=True, timeout=120)
    line = _one_error_line(r)
    assert str(zarr) in line and "no space" in line, line
    assert list(tiny_disk.iterdir()) == [] and not out.exists() and temporaries(tmp_path) == []
    assert sha256(stack_images) == digest


# -------------------------------------------------------------------------------------------------
# two runs, one output
# -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("with_zarr", [False, True], ids=["hdf5", "hdf5+zarr"])
def test_concurrent_runs_on_one_output(big_images, tmp_path, with_zarr):
    n = demo_count(big_images)
    for round_ in range(2):
        d = tmp_path / f"round{round_}"
        d.mkdir()
        out, zarr = d / "twin.hdf5", (d / "merged.zarr" if with_zarr else None)
        args = cli("mirror", big_images, out, "-q", *(["--zarr", zarr] if zarr else []))
        procs = [subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
        results = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
        for p in procs:
            p.stdout.close()
            p.stderr.close()
        codes = sorted(rc for rc, _ in results)
        assert codes == [0, 1], results
        err = next(e for rc, e in results if rc == 1)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: "), err
        assert "already exists" in lines[0] or "appeared while this run was writing" in lines[0], lines
        assert_complete(out, zarr, n)
        assert out.exists()
        assert temporaries(d) == []


def test_atomic_output_exactly_one_winner(tmp_path):
    """Many processes publishing the same target at once: exactly one wins, content whole."""
    target = tmp_path / "out.bin"
    code = (
        "import sys, time\n"
        "from mirrorgen.io.atomic import atomic_output\n"
        "from mirrorgen.errors import MirrorgenError\n"
        "start = float(sys.argv[1]); tag = sys.argv[2].encode()\n"
        f"target = {str(target)!r}\n"
        "try:\n"
        "    with atomic_output(target) as tmp:\n"
        "        tmp.write_bytes(tag * 100000)\n"
        "        time.sleep(max(0.0, start - time.time()))\n"
        "except MirrorgenError as exc:\n"
        "    print(exc.one_line()); sys.exit(1)\n"
    )
    for round_ in range(5):
        target.unlink(missing_ok=True)
        start = time.time() + 1.5
        procs = [subprocess.Popen([sys.executable, "-c", code, str(start), chr(65 + i)], stdout=subprocess.PIPE,
                                  text=True) for i in range(6)]
        codes = [p.wait(timeout=60) for p in procs]
        for p in procs:
            p.stdout.close()
        assert sorted(codes) == [0] + [1] * 5, codes
        raw = target.read_bytes()
        assert len(raw) == 100000 and len(set(raw)) == 1
        assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]
