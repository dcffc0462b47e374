"""Writing a demo's uncompressed datasets from a thread, at their offsets in the output
(mirrorgen.io.write_behind): the file reads back exactly as if HDF5 had written it, is the
same file whichever way its bytes went, and a write that fails fails the run."""
from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys

import h5py
import numpy as np

from mirrorgen.commands.twin import mirror_file
from mirrorgen.io.hdf5 import DemoTree, write_demo
from mirrorgen.io.write_behind import WriteBehind

from h5rewrite import SAMPLE, rewrite


def _source(path) -> dict[str, np.ndarray]:
    """A demo of every storage the writer meets: contiguous numbers (native and big-endian),
    flags, strings, empty, chunked with gzip, compact."""
    rng = np.random.default_rng(0)
    values = {
        "f32": rng.normal(size=(50, 7)).astype(np.float32),
        "f64": rng.normal(size=(50, 3)),
        "u8": rng.integers(0, 255, size=(50, 8, 8, 3), dtype=np.uint8),
        "i64": rng.integers(-5, 5, size=(50,)),
        "big_endian": rng.normal(size=(50, 2)).astype(">f8"),
        "flags": np.arange(50) % 3 == 0,
        "names": np.array([b"a", b"bc"] * 25),
        "empty": np.zeros((0, 3)),
    }
    with h5py.File(path, "w", track_order=True) as f:
        g = f.create_group("data/demo_0", track_order=True)
        for k, v in values.items():
            g.create_dataset(k, data=v)
        values["gzip"] = values["f64"] * 2
        g.create_dataset("obs/gzip", data=values["gzip"], compression="gzip", chunks=(10, 3))
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_layout(h5py.h5d.COMPACT)
        values["compact"] = np.arange(12, dtype=np.float64)
        h5py.h5d.create(g.id, b"compact", h5py.h5t.NATIVE_DOUBLE, h5py.h5s.create_simple((12,)),
                        dcpl=dcpl).write(h5py.h5s.ALL, h5py.h5s.ALL, values["compact"])
    return {("obs/gzip" if k == "gzip" else k): v for k, v in values.items()}


def _written(src, dst, values, driver=None) -> int:
    """``values`` written as a demo of ``src``'s schema into ``dst``; the bytes written behind."""
    kw = {"driver": "core", "backing_store": True} if driver == "core" else {}
    with h5py.File(src, "r") as fs, h5py.File(dst, "w", track_order=True, **kw) as out:
        with WriteBehind(out) as behind:
            write_demo(out, fs["data/demo_0"], "demo_0", values, {"num_samples": 50},
                       DemoTree(fs["data/demo_0"]), behind)
        return behind.bytes_written


def _read(path) -> dict[str, tuple]:
    rows = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                dcpl = obj.id.get_create_plist()
                rows[name] = (obj.dtype.str, obj.shape, obj.chunks, obj.compression, dcpl.get_layout(),
                              dcpl.get_alloc_time(), dcpl.get_fill_time(), obj[()].tobytes())
        f["demo_0"].visititems(visit)
    return rows


def test_bytes_written_behind_read_back_as_hdf5_writes_them(tmp_path):
    src = tmp_path / "src.hdf5"
    values = _source(src)
    behind = _written(src, tmp_path / "behind.hdf5", values)
    by_hdf5 = _written(src, tmp_path / "core.hdf5", values, driver="core")  # not byte offsets: HDF5 writes
    # native numbers went behind; big-endian, flags, strings, empty, chunked and compact did not
    assert behind == sum(values[k].nbytes for k in ("f32", "f64", "u8", "i64")) and by_hdf5 == 0
    a, b = _read(tmp_path / "behind.hdf5"), _read(tmp_path / "core.hdf5")
    assert a == b  # values, dtypes, layouts and creation properties: the same file either way
    for k, v in values.items():
        assert a[k][-1] == v.tobytes(), k
    for k in ("f32", "names", "big_endian"):  # contiguous: space at creation, never filled
        assert a[k][4:7] == (h5py.h5d.CONTIGUOUS, h5py.h5d.ALLOC_TIME_EARLY, h5py.h5d.FILL_TIME_NEVER), k
    assert a["obs/gzip"][4] == h5py.h5d.CHUNKED and a["obs/gzip"][6] != h5py.h5d.FILL_TIME_NEVER


def test_an_uncompressed_twin_equals_the_twin_of_its_compressed_original(tmp_path):
    plain = rewrite(SAMPLE, tmp_path / "plain.hdf5", contiguous=True)
    mirror_file(SAMPLE, tmp_path / "from_gzip.hdf5", progress=False)
    mirror_file(plain, tmp_path / "from_plain.hdf5", progress=False)
    with h5py.File(tmp_path / "from_gzip.hdf5", "r") as a, h5py.File(tmp_path / "from_plain.hdf5", "r") as b:
        paths = []
        a["data"].visititems(lambda p, o: paths.append(p) if isinstance(o, h5py.Dataset) else None)
        assert any(p.endswith("agentview_image") for p in paths)
        for p in paths:
            assert b["data"][p].chunks is None and b["data"][p].id.get_offset() is not None, p
            assert a["data"][p][()].tobytes() == b["data"][p][()].tobytes(), p


def _limit_file_size(limit: int):
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of a kill
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def test_a_write_that_fails_fails_the_run_in_one_line_and_publishes_nothing(tmp_path):
    plain = rewrite(SAMPLE, tmp_path / "plain.hdf5", contiguous=True)
    out = tmp_path / "out"
    out.mkdir()
    # room for HDF5's first metadata, not for the demos: the writes behind fail (File too large)
    limit = os.path.getsize(plain) // 4
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "--no-config", "mirror", str(plain),
                        str(out / "twin.hdf5"), "--quiet"], capture_output=True, text=True,
                       preexec_fn=_limit_file_size(limit), timeout=300)
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    # HDF5's own metadata writes or the writes behind fail first, depending on timing
    assert lines[0].startswith(f"error: {out / 'twin.hdf5'}: cannot write the output ("), lines
    assert list(out.iterdir()) == []


_FAILING_WRITE = """
import h5py, numpy as np, sys
from mirrorgen.io.write_behind import WriteBehind
with h5py.File(sys.argv[1], "w") as f:
    behind = WriteBehind(f)
    try:
        with behind:
            dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
            dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
            dcpl.set_fill_time(h5py.h5d.FILL_TIME_NEVER)
            arr = np.ones((1 << 20,), np.float64)  # 8 MiB, at an offset past the limit once written
            dsid = h5py.h5d.create(f.id, b"x", h5py.h5t.NATIVE_DOUBLE, h5py.h5s.create_simple(arr.shape), dcpl=dcpl)
            assert behind.write(dsid, arr)
    except OSError as exc:
        print(exc.errno, exc.filename)
"""


def test_a_failed_write_behind_raises_on_the_writers_thread_naming_the_file(tmp_path):
    import errno
    path = tmp_path / "x.hdf5"
    r = subprocess.run([sys.executable, "-c", _FAILING_WRITE, str(path)], capture_output=True, text=True,
                       preexec_fn=_limit_file_size(1 << 20), timeout=120)
    assert r.stdout.split() == [str(errno.EFBIG), str(path)], (r.stdout, r.stderr)
