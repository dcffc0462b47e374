"""Memory for a run's large arrays (a demo's images, read and flipped), recycled demo to demo.

A run reads and writes every demo's images once: megabytes per key, allocated and freed over
and over. Fresh memory from the system costs a page fault per 4 KiB on first touch, and for an
uncompressed input those faults cost more than copying the bytes does (about 10 ms per demo of
kernel time for 14 MB of images). Serving the same blocks from the heap instead lets glibc's
freed demos fragment it (peak RSS doubled on a 500-demo run). :class:`BufferPool` keeps a few
blocks that have been touched already and hands them out again, so both costs go away.

A block goes back to the pool only when *every* array that views it is gone (a finalizer on a
per-lease buffer object that all those arrays keep alive), so an array handed to a consumer
(the content digest's thread, the zarr or LeRobot store) can never see its memory reused.
"""
from __future__ import annotations

import ctypes
import math
import threading
import weakref

import numpy as np

__all__ = ["BufferPool", "large_arrays"]

MIN_BYTES = 1 << 20  #: smaller arrays come from malloc as usual
GRAIN = 1 << 20      #: blocks are whole MiB, so demos of similar length share them


class BufferPool:
    """Blocks of memory, reused once every array viewing one is gone.

    ``keep_bytes`` bounds the free blocks kept; blocks in use are bounded by what the caller
    holds (a few demos). Thread-safe: an array's last reference may drop on any thread.

    >>> pool = BufferPool()
    >>> a = pool.empty((2, 1024, 1024), np.uint8)
    >>> a[:] = 7
    >>> address = a.ctypes.data
    >>> del a
    >>> b = pool.empty((1, 1024, 1024), np.uint16)  # the same MiB-sized block, reused
    >>> b.ctypes.data == address, b.shape, b.dtype.name
    (True, (1, 1024, 1024), 'uint16')
    """

    def __init__(self, keep_bytes: int = 64 << 20, min_bytes: int = MIN_BYTES):
        self.keep_bytes, self.min_bytes = keep_bytes, min_bytes
        self._free: list[np.ndarray] = []
        self._lock = threading.Lock()

    def empty(self, shape, dtype) -> np.ndarray:
        """An uninitialised C-contiguous writable array, like :func:`numpy.empty`."""
        dtype = np.dtype(dtype)
        shape = tuple(int(n) for n in shape)
        nbytes = math.prod(shape) * dtype.itemsize
        if nbytes < self.min_bytes:
            return np.empty(shape, dtype)
        block = self._take(nbytes)
        lease = (ctypes.c_char * nbytes).from_buffer(block)  # one object per lease: its arrays keep it alive
        weakref.finalize(lease, self._give, block).atexit = False
        return np.frombuffer(lease, dtype=dtype).reshape(shape)

    def free_bytes(self) -> int:
        """Bytes held in free blocks."""
        with self._lock:
            return sum(b.nbytes for b in self._free)

    def _take(self, nbytes: int) -> np.ndarray:
        """The smallest free block that holds ``nbytes`` (at most twice that), or a new one."""
        with self._lock:
            fits = [i for i, b in enumerate(self._free) if nbytes <= b.nbytes <= 2 * nbytes]
            if fits:
                return self._free.pop(min(fits, key=lambda i: self._free[i].nbytes))
        return np.empty(-(-nbytes // GRAIN) * GRAIN, np.uint8)

    def _give(self, block: np.ndarray) -> None:
        with self._lock:
            held = sum(b.nbytes for b in self._free)
            if held + block.nbytes <= self.keep_bytes:
                self._free.append(block)


#: the process's pool for demo-sized arrays (each worker process has its own)
_POOL = BufferPool()


def large_arrays() -> BufferPool:
    """The process's :class:`BufferPool` for demo-sized arrays."""
    return _POOL
