"""The next demo's uncompressed datasets read on a thread while this one is mirrored and written.

h5py holds the GIL through every HDF5 call, so a thread calling h5py never overlaps with the
mirror's own Python work. A contiguous, unfiltered dataset, though, is stored as its array's
bytes at one offset in the file (HDF5 reports it: ``H5Dget_offset``), and ``os.preadv``
releases the GIL while the kernel copies them. :class:`Prefetcher` looks the offsets up on the
calling thread (metadata only) and reads the bytes on its own thread, straight into the
arrays the mirror will use (recycled memory: :mod:`mirrorgen.io.buffers`).

Only what can be read this way exactly is: contiguous layout, no external storage, numbers in
the machine's byte order, the storage size equal to the array's, a file opened with HDF5's
default (sec2) driver and no user block. Everything else, and any read that fails or comes up
short, is read through h5py as before (which then reports a real error in its own words).
"""
from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor

import h5py
import numpy as np

from mirrorgen.io.buffers import large_arrays
from mirrorgen.io.hdf5 import DemoTree
from mirrorgen.io.raw_storage import addresses_are_offsets, raw_span

__all__ = ["Prefetcher"]


class Prefetcher:
    """Reads demos' raw contiguous datasets on one background thread, in file order:
    ``submit(DemoTree(f["data/demo_1"]), wanted)`` gives ``path -> future`` of each array (its
    ``result()``), to be collected while the demo before it is mirrored. ``enabled`` is False (and ``submit``
    returns nothing) for files whose addresses are not plain byte offsets."""

    def __init__(self, f: h5py.File, path: str | os.PathLike):
        self.enabled = addresses_are_offsets(f)
        self._fd = os.open(path, os.O_RDONLY) if self.enabled else -1
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mirrorgen-prefetch") if self.enabled else None

    def submit(self, tree: DemoTree, wanted) -> dict[str, Future]:
        """``path -> Future`` of the array for every dataset of ``tree`` in ``wanted`` that
        can be read here."""
        if not self.enabled:
            return {}
        spans = [(offset, path, shape, dtype) for path, ds in tree.datasets.items() if path in wanted
                 if (found := raw_span(ds)) is not None for offset, shape, dtype in [found]]
        if not spans:
            return {}
        spans.sort(key=lambda s: s[0])  # one forward pass over the file
        demo = self._pool.submit(self._read_all, spans)  # one task a demo: a future costs a lock and a condition
        return {path: _Part(demo, path) for _, path, _, _ in spans}

    def _read_all(self, spans) -> dict[str, np.ndarray | OSError]:
        out: dict[str, np.ndarray | OSError] = {}
        for offset, path, shape, dtype in spans:
            try:
                out[path] = self._read(offset, shape, dtype)
            except OSError as exc:  # this dataset only: the reader reads it through h5py
                out[path] = exc
        return out

    def _read(self, offset: int, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
        out = large_arrays().empty(shape, dtype)
        view = memoryview(out.reshape(-1).view(np.uint8))
        done = 0
        while done < len(view):
            n = os.preadv(self._fd, [view[done:]], offset + done)
            if n <= 0:
                raise OSError(f"short read at byte {offset + done}")
            done += n
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> "Prefetcher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Part:
    """One dataset's share of a demo's read-ahead task, with a future's ``result()``: its array,
    or the error of its own read."""

    __slots__ = ("_demo", "_path")

    def __init__(self, demo: Future, path: str):
        self._demo, self._path = demo, path

    def result(self) -> np.ndarray:
        value = self._demo.result()[self._path]
        if isinstance(value, BaseException):
            raise value
        return value
