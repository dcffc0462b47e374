"""A demo's uncompressed datasets written on a thread while the next demo is mirrored.

The write-side twin of :mod:`mirrorgen.io.prefetch`. h5py holds the GIL through every HDF5
call, so writing a demo's arrays with ``H5Dwrite`` stops the mirror's Python work for as long
as the kernel takes to take the bytes (on an uncompressed input, the largest single cost of a
run after the reads). A contiguous dataset whose space is allocated when it is created
(``H5D_ALLOC_TIME_EARLY``) and never filled (``H5D_FILL_TIME_NEVER``) has its bytes at one
offset of the file that HDF5 reports (``H5Dget_offset``) and never touches again: HDF5 only
ever writes metadata elsewhere. :class:`WriteBehind` writes the array there with
``os.pwritev`` on its own thread, which releases the GIL while the kernel copies.

The main thread only creates the dataset and asks its offset (metadata calls). Before the HDF5
file is closed, :meth:`WriteBehind.drain` waits for every write and raises the first error
(a full disk, say), so the output is published only when every byte is in it. Only files whose
addresses are byte offsets (HDF5's default sec2 driver, no user block) are written this way;
in-memory files and anything else are written by HDF5 itself, with the same creation
properties, so the output does not depend on which way its bytes went.
"""
from __future__ import annotations

import errno
import os
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor

import h5py
import numpy as np

from mirrorgen.io.raw_storage import addresses_are_offsets, raw_offset

__all__ = ["WriteBehind"]

#: writes in flight at most (bytes): about two demos of 84x84 images, so memory stays bounded
MAX_PENDING_BYTES = 32 << 20


class WriteBehind:
    """Writes contiguous datasets' bytes into an open HDF5 file from one background thread.

    Use as a context manager around the file's writing (inside the ``h5py.File``'s own
    ``with``, so it ends first): on a clean exit it waits for every write and raises the first
    error; on an exception it drops what has not started. ``enabled`` is False for files whose
    addresses are not plain byte offsets; :meth:`write` then returns False and the caller
    writes through HDF5."""

    def __init__(self, f: h5py.File, max_pending_bytes: int = MAX_PENDING_BYTES):
        self.enabled = addresses_are_offsets(f)
        self._path = f.filename
        self._fd = os.open(self._path, os.O_WRONLY) if self.enabled else -1
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mirrorgen-write") if self.enabled else None
        self._pending: deque[tuple[Future, int]] = deque()
        self._pending_bytes = 0
        self._batch: list[tuple[int, np.ndarray]] = []
        self._max_pending = max_pending_bytes
        self.bytes_written = 0  #: queued so far (every one written once :meth:`drain` returns)

    def write(self, dsid: h5py.h5d.DatasetID, arr: np.ndarray) -> bool:
        """Queue ``arr`` (the dataset's whole value: ``dsid`` was created with its dtype and
        shape) to be written into ``dsid``'s storage at the next :meth:`commit`; False when it
        cannot be (the caller writes it through HDF5)."""
        if not self.enabled:
            return False
        offset = raw_offset(dsid, arr)  # numbers in the machine's order, contiguous, allocated whole
        if offset is None:
            return False
        self._batch.append((offset, np.ascontiguousarray(arr)))
        return True

    def commit(self) -> None:
        """Start writing what :meth:`write` queued since the last commit (a demo's datasets: one
        task, as a future costs a lock and a condition), waiting first for older writes while
        more than ``max_pending_bytes`` would be in flight."""
        batch, self._batch = self._batch, []
        if not batch:
            return
        nbytes = sum(arr.nbytes for _, arr in batch)
        while self._pending and self._pending_bytes + nbytes > self._max_pending:
            self._settle_oldest()
        self._pending.append((self._pool.submit(self._pwrite_all, batch), nbytes))
        self._pending_bytes += nbytes
        self.bytes_written += nbytes

    def _pwrite_all(self, batch: list[tuple[int, np.ndarray]]) -> None:
        for offset, arr in batch:
            self._pwrite(offset, arr)

    def _pwrite(self, offset: int, arr: np.ndarray) -> None:
        view = memoryview(arr.reshape(-1).view(np.uint8))
        done = 0
        while done < len(view):
            try:
                n = os.pwritev(self._fd, [view[done:]], offset + done)
            except OSError as exc:  # named for the file: the user's error line says which
                raise OSError(exc.errno, exc.strerror, self._path) from None
            if n <= 0:
                raise OSError(errno.EIO, f"short write at byte {offset + done}", self._path)
            done += n

    def _settle_oldest(self) -> None:
        future, nbytes = self._pending.popleft()
        self._pending_bytes -= nbytes
        future.result()  # raises the write's error here, on the caller's thread

    def drain(self) -> None:
        """Write what is queued and wait for every write; raise the first error."""
        self.commit()
        while self._pending:
            self._settle_oldest()

    def close(self, cancel: bool = False) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=cancel)
            self._pool = None
        self._pending.clear()
        self._batch = []
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> "WriteBehind":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            try:
                self.drain()
            except BaseException:
                self.close(cancel=True)
                raise
        self.close(cancel=exc_type is not None)
