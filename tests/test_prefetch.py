"""Reading a demo's uncompressed datasets ahead, from their bytes in the file
(mirrorgen.io.prefetch): exactly what h5py reads, or not at all."""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from mirrorgen.io.hdf5 import DemoTree
from mirrorgen.io.prefetch import Prefetcher
from mirrorgen.io.raw_storage import raw_span


def _write(path, userblock: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    values = {
        "f32": rng.normal(size=(50, 7)).astype(np.float32),
        "f64": rng.normal(size=(50, 3)),
        "u8": rng.integers(0, 255, size=(50, 8, 8, 3), dtype=np.uint8),
        "i64": rng.integers(-5, 5, size=(50,)),
    }
    kw = {"userblock_size": userblock} if userblock else {}
    with h5py.File(path, "w", **kw) as f:
        g = f.create_group("data/demo_0")
        for k, v in values.items():
            g[k] = v
        g.create_dataset("gzip", data=values["f64"], compression="gzip")
        g.create_dataset("chunked", data=values["f32"], chunks=(10, 7))
        g.create_dataset("big_endian", data=values["f64"].astype(">f8"))
        g["flags"] = np.arange(50) % 2 == 0
        g.create_dataset("empty", shape=(0, 3), dtype=np.float64)
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_layout(h5py.h5d.COMPACT)
        small = np.arange(12, dtype=np.float64)
        h5py.h5d.create(g.id, b"compact", h5py.h5t.NATIVE_DOUBLE, h5py.h5s.create_simple(small.shape),
                        dcpl=dcpl).write(h5py.h5s.ALL, h5py.h5s.ALL, small)
    return values


def test_raw_reads_equal_h5py_and_only_plain_datasets_are_read(tmp_path):
    path = tmp_path / "plain.hdf5"
    values = _write(path)
    with h5py.File(path, "r") as f, Prefetcher(f, path) as pre:
        tree = DemoTree(f["data/demo_0"])
        assert pre.enabled
        got = {k: fut.result() for k, fut in pre.submit(tree, set(tree.datasets)).items()}
        assert sorted(got) == sorted(values)  # not gzip, chunked, big-endian, bool, empty or compact
        for k, v in values.items():
            assert got[k].dtype == v.dtype and got[k].shape == v.shape
            np.testing.assert_array_equal(got[k], v)
        assert pre.submit(tree, {"f32"}).keys() == {"f32"}  # only what is wanted


def test_files_whose_addresses_are_not_byte_offsets_are_not_read_ahead(tmp_path):
    path = tmp_path / "userblock.hdf5"
    _write(path, userblock=512)
    with h5py.File(path, "r") as f, Prefetcher(f, path) as pre:
        assert not pre.enabled and pre.submit(DemoTree(f["data/demo_0"]), {"f32"}) == {}
    with h5py.File(path, "r", driver="core") as f:
        assert raw_span(f["data/demo_0/f32"]) is not None  # the dataset qualifies, the file does not
        assert not Prefetcher(f, path).enabled


def test_a_short_read_raises_so_the_caller_falls_back(tmp_path):
    path = tmp_path / "plain.hdf5"
    _write(path)
    with h5py.File(path, "r") as f:
        offset, shape, dtype = raw_span(f["data/demo_0/u8"])
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(path.read_bytes()[: offset + 100])
    with h5py.File(path, "r") as f, Prefetcher(f, cut) as pre:
        future = pre.submit(DemoTree(f["data/demo_0"]), {"u8"})["u8"]
        with pytest.raises(OSError, match="short read"):
            future.result()
