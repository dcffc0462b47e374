"""The recycled memory of large arrays (mirrorgen.io.buffers): a block is reused only once
every array viewing it is gone, on whichever thread the last one drops."""
from __future__ import annotations

import threading

import numpy as np

from mirrorgen.io.buffers import GRAIN, BufferPool


def test_a_block_is_reused_only_after_every_view_is_gone():
    pool = BufferPool()
    a = pool.empty((3, GRAIN), np.uint8)
    address = a.ctypes.data
    views = [a[1:], a.reshape(-1)[::2], a.astype(np.uint8, copy=False), np.asarray(a).view(np.int8)]
    del a
    while views:
        assert pool.free_bytes() == 0, "a block still viewed went back to the pool"
        views.pop(0)
    assert pool.free_bytes() == 3 * GRAIN
    assert pool.empty((3, GRAIN), np.uint8).ctypes.data == address


def test_arrays_are_writable_contiguous_and_of_the_asked_shape():
    pool = BufferPool()
    for shape, dtype in [((5, 84, 84, 3), np.uint8), ((40, 4096), np.float64), ((2, 700_000), np.float32)]:
        x = pool.empty(shape, dtype)
        assert x.shape == shape and x.dtype == dtype and x.flags.c_contiguous and x.flags.writeable
        x[...] = 3
        assert np.all(x == 3)


def test_small_arrays_are_not_pooled_and_free_blocks_are_bounded():
    pool = BufferPool(keep_bytes=4 * GRAIN)
    small = pool.empty((10, 10), np.float64)
    assert small.base is None  # plain numpy memory
    blocks = [pool.empty((GRAIN,), np.uint8) for _ in range(8)]
    del blocks
    assert pool.free_bytes() == 4 * GRAIN


def test_blocks_are_not_handed_out_far_larger_than_asked():
    pool = BufferPool()
    big = pool.empty((8 * GRAIN,), np.uint8)
    address = big.ctypes.data
    del big
    assert pool.empty((GRAIN,), np.uint8).ctypes.data != address  # 8x the need: a new block
    assert pool.empty((5 * GRAIN,), np.uint8).ctypes.data == address


def test_threads_never_see_each_others_data():
    pool = BufferPool(keep_bytes=8 * GRAIN)
    errors: list[str] = []
    handoff: list[np.ndarray] = []
    lock = threading.Lock()

    def work(k: int) -> None:
        for i in range(200):
            x = pool.empty((GRAIN + 8 * i,), np.uint8)
            x[:] = k
            if i % 3 == 0:  # hand some to another thread, which drops them later
                with lock:
                    handoff.append(x)
            with lock:
                if len(handoff) > 6:
                    old = handoff.pop(0)
                    if not np.all(old == old[0]):
                        errors.append("a handed-off array changed under its holder")
            if not np.all(x == k):
                errors.append(f"thread {k}: its array was overwritten")

    threads = [threading.Thread(target=work, args=(k,)) for k in range(1, 5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[:3]
