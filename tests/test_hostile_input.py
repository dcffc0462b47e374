"""Hostile input: every malformed file gets one designed error line, nothing is written,
the input is untouched, and time and memory stay bounded. Plus a property-based fuzz test.

The corpus is :mod:`tests.hostile` (``build_corpus``), made from the ``lift_lowdim`` fixture.
"""
from __future__ import annotations

import hashlib
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import hostile  # noqa: E402

pytestmark = pytest.mark.sim

MEM_LIMIT = 2 << 30        # address space of each child (RLIMIT_AS)
MAX_RSS = 1 << 30          # peak resident memory of each child
TIME_LIMIT = 20.0          # seconds per command


@dataclass
class Run:
    returncode: int
    stdout: str
    stderr: str
    seconds: float
    maxrss: int  # bytes

    @property
    def lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip()]


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEM_LIMIT, MEM_LIMIT))


def run_cli(*args, timeout: float = TIME_LIMIT * 3) -> Run:
    """``python -m mirrorgen ARGS`` under an address-space limit; peak RSS from wait4."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        env = {k: v for k, v in os.environ.items() if k != "MIRRORGEN_TRACEBACK"}
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "mirrorgen", *map(str, args)], stdout=out, stderr=err,
                                stdin=subprocess.DEVNULL, preexec_fn=_limit_memory, env=env)
        timer = threading.Timer(timeout, proc.kill)
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
        proc.returncode = os.waitstatus_to_exitcode(status)
        seconds = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        return Run(proc.returncode, out.read(), err.read(), seconds, usage.ru_maxrss * 1024)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def assert_designed_failure(r: Run, file: Path, words=()) -> None:
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert len(r.lines) == 1, r.stderr[-2000:]
    line = r.lines[0]
    assert line.startswith("error: "), line
    assert not line.startswith("error: unexpected"), line
    assert "Traceback" not in r.stderr
    assert str(file) in line, line
    for w in words:
        assert w in line, (w, line)


def assert_bounded(r: Run) -> None:
    assert r.seconds < TIME_LIMIT, f"took {r.seconds:.1f} s"
    assert r.maxrss < MAX_RSS, f"peak RSS {r.maxrss / 2**20:.0f} MiB"


def assert_complete_twin(out: Path, src: Path, zarr: Path | None = None) -> None:
    from mirrorgen.io import dataset

    with h5py.File(src, "r") as s:
        n = len(dataset.demo_names(s))
    with h5py.File(out, "r") as f:
        names = dataset.demo_names(f)
        assert len(names) == n
        assert "mirrorgen" in f["data"].attrs
        for d in names:
            f[f"data/{d}/actions"][()]
    if zarr is not None:
        from mirrorgen.io.zarr_store import store_summary

        summary = store_summary(zarr)
        assert summary["n_episodes"] == 2 * n and summary["n_mirrored"] == n


# -------------------------------------------------------------------------------------------------
# the corpus
# -------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def corpus(lift_lowdim, tmp_path_factory) -> dict[str, hostile.Case]:
    cases = hostile.build_corpus(lift_lowdim, tmp_path_factory.mktemp("hostile"))
    return {c.name: c for c in cases}


def test_corpus_is_big_enough(corpus):
    assert len(corpus) >= 30
    assert sorted(corpus) == sorted(hostile.case_names())


@pytest.mark.parametrize("name", hostile.case_names())
def test_mirror_refuses_hostile_input(corpus, tmp_path, name):
    case = corpus[name]
    before = sha256(case.path)
    outdir = tmp_path / "out"
    outdir.mkdir()
    out, zarr = outdir / "twin.hdf5", outdir / "merged.zarr"
    r = run_cli("mirror", case.path, out, "--zarr", zarr, "-q")
    assert_bounded(r)
    assert "Traceback" not in r.stderr
    if case.may_succeed and r.returncode == 0:
        assert_complete_twin(out, case.path, zarr)
    else:
        assert_designed_failure(r, case.path, case.expect_words)
        assert list(outdir.iterdir()) == []  # no output, no temporaries
    assert sha256(case.path) == before  # the input is never modified


@pytest.mark.parametrize("name", hostile.case_names())
def test_inspect_survives_hostile_input(corpus, name):
    case = corpus[name]
    before = sha256(case.path)
    r = run_cli("inspect", case.path)
    assert_bounded(r)
    assert "Traceback" not in r.stderr
    if case.inspect_fails or r.returncode != 0:
        assert_designed_failure(r, case.path)
    else:
        assert r.stderr.strip() == "" and "keys (first demo)" in r.stdout
    assert sha256(case.path) == before


# -------------------------------------------------------------------------------------------------
# property-based fuzzing
# -------------------------------------------------------------------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

DTYPES = ["f4", "f2", "i8", "u1", "bool", "S4", "c16"]
FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 6, 10 ** 6).map(float))


def _dataset_paths(path: Path) -> list[str]:
    out = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.append(n) if isinstance(o, h5py.Dataset) else None)
    return sorted(out)


def _flip_bytes(path: Path, data) -> str:
    raw = bytearray(path.read_bytes())
    n = data.draw(st.integers(1, 16), label="n_bytes")
    for _ in range(n):
        i = data.draw(st.integers(0, len(raw) - 1), label="offset")
        raw[i] = data.draw(st.integers(0, 255), label="byte")
    path.write_bytes(bytes(raw))
    return f"flip {n} bytes"


def _mutate_h5(path: Path, data) -> str:
    paths = _dataset_paths(path)
    key = data.draw(st.sampled_from(paths), label="dataset")
    op = data.draw(st.sampled_from(["value", "rows", "dtype", "width", "attr", "delete"]), label="op")
    with h5py.File(path, "r+") as f:
        ds = f[key]
        x = ds[()]
        if op == "value" and x.ndim >= 1 and x.size:
            idx = tuple(data.draw(st.integers(0, s - 1)) for s in x.shape)
            if x.dtype.kind == "S":  # numbers stored as text become numbers; names (masks) stay text
                try:
                    x = np.array(x, dtype=float)
                except ValueError:
                    pass
            try:
                x[idx] = data.draw(FLOATS, label="value")
            except (OverflowError, ValueError):
                pass
        elif op == "rows" and x.ndim >= 1:
            x = x[: data.draw(st.integers(0, max(len(x) - 1, 0)), label="rows")]
        elif op == "dtype":
            with np.errstate(all="ignore"):
                x = x.astype(data.draw(st.sampled_from(DTYPES), label="dtype"))
        elif op == "width" and x.ndim >= 2:
            x = x[:, :-1] if data.draw(st.booleans(), label="narrow") else np.concatenate([x, x[:, :1]], axis=1)
        elif op == "attr":
            grp = ds.parent
            while grp.name.count("/") > 2:
                grp = grp.parent
            attr = data.draw(st.sampled_from(["num_samples", "model_file", "env_args"]), label="attr")
            target = f["data"] if attr == "env_args" else grp
            value = data.draw(st.one_of(st.integers(-2 ** 62, 2 ** 62), st.text(max_size=40)), label="attr_value")
            target.attrs[attr] = value
            return f"{key}: attr {attr}={value!r}"
        elif op == "delete":
            del f[key]
            return f"delete {key}"
        del f[key]
        f.create_dataset(key, data=x)
    return f"{key}: {op}"


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
@given(data=st.data())
def test_fuzz_mirror(lift_lowdim, data):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = tmp / "fuzzed.hdf5"
        shutil.copy(lift_lowdim, src)
        how = (_flip_bytes if data.draw(st.booleans(), label="raw") else _mutate_h5)(src, data)
        before = sha256(src)
        outdir = tmp / "out"
        outdir.mkdir()
        out, zarr = outdir / "twin.hdf5", outdir / "merged.zarr"
        r = run_cli("mirror", src, out, "--zarr", zarr, "-q")
        note = f"{how}: rc={r.returncode} {r.stderr[-1500:]}"
        assert r.returncode in (0, 1), note
        assert "Traceback" not in r.stderr, note
        assert r.seconds < TIME_LIMIT, note
        if r.returncode == 1:
            assert len(r.lines) == 1 and r.lines[0].startswith("error: "), note
            assert not r.lines[0].startswith("error: unexpected"), note
            assert list(outdir.iterdir()) == [], note
        else:
            assert_complete_twin(out, src, zarr)
            assert sorted(p.name for p in outdir.iterdir()) == ["merged.zarr", "twin.hdf5"], note
        assert sha256(src) == before, note
        r = run_cli("inspect", src)
        assert r.returncode in (0, 1) and "Traceback" not in r.stderr, f"inspect: {how}: {r.stderr[-1500:]}"
        if r.returncode == 1:
            assert not r.stderr.startswith("error: unexpected"), f"inspect: {how}: {r.stderr[-1500:]}"
