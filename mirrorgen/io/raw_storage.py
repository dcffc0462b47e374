"""Where a dataset's bytes are in its file, for reading and writing them without HDF5.

h5py holds the GIL through every HDF5 call; ``os.preadv`` and ``os.pwritev`` release it. An
HDF5 dataset with contiguous storage in the file itself is its array's bytes at one offset
(``H5Dget_offset``), and in a file opened with HDF5's default (sec2) driver and no user block
that offset is a byte offset of the file on disk. :mod:`mirrorgen.io.prefetch` reads such
datasets ahead on a thread, :mod:`mirrorgen.io.write_behind` writes them behind on one.
"""
from __future__ import annotations

import math
import os

import h5py
import numpy as np

__all__ = ["addresses_are_offsets", "contiguous_plist", "raw_offset", "raw_span"]


def addresses_are_offsets(f: h5py.File) -> bool:
    """Whether HDF5 addresses in ``f`` are byte offsets in its file on disk (and this system
    has the positioned vector I/O calls)."""
    try:
        return (f.id.get_access_plist().get_driver() == h5py.h5fd.SEC2
                and f.id.get_create_plist().get_userblock() == 0
                and hasattr(os, "preadv") and hasattr(os, "pwritev"))
    except (AttributeError, ValueError, OSError):
        return False


def _native_numbers(dtype: np.dtype) -> bool:
    """Numbers in the machine's byte order: their array's bytes are the bytes as stored."""
    return dtype.kind in "fiu" and dtype.isnative and dtype.fields is None


def raw_span(ds: h5py.Dataset | h5py.h5d.DatasetID) -> tuple[int, tuple[int, ...], np.dtype] | None:
    """(file offset, shape, dtype) of a dataset (or its low-level ID) stored as its array's
    bytes, or None.

    HDF5 has an offset only for contiguous storage in the file itself (none for chunked,
    compact, external or unallocated data), and a storage size equal to the array's only when
    nothing (a filter, a fill) stands between them: three metadata calls per dataset. Only
    numbers in the machine's byte order qualify (their bytes are the array's as stored)."""
    dsid = ds if isinstance(ds, h5py.h5d.DatasetID) else ds.id
    dtype = dsid.dtype
    if not _native_numbers(dtype):
        return None
    offset = dsid.get_offset()
    if offset is None:
        return None
    shape = ds.shape if isinstance(ds, h5py.Dataset) else dsid.shape  # a read-only Dataset caches it
    nbytes = math.prod(shape) * dtype.itemsize
    if not nbytes or dsid.get_storage_size() != nbytes:
        return None
    return int(offset), shape, dtype


def raw_offset(dsid: h5py.h5d.DatasetID, arr: np.ndarray) -> int | None:
    """The file offset of a dataset created for ``arr`` (its type and dataspace are ``arr``'s
    dtype and shape: the caller made it so) whose storage is ``arr``'s bytes, or None.
    :func:`raw_span` without asking HDF5 for the type and shape the caller already knows
    (two thirds of its cost, paid for every dataset a run writes)."""
    if not _native_numbers(arr.dtype) or not arr.nbytes:
        return None
    offset = dsid.get_offset()
    if offset is None or dsid.get_storage_size() != arr.nbytes:
        return None
    return int(offset)


def contiguous_plist(dcpl: h5py.h5p.PropDCID) -> h5py.h5p.PropDCID:
    """A contiguous dataset's creation properties (``dcpl``, the caller's own copy, as
    ``get_create_plist`` returns one: changed in place) with its space allocated when it is
    created and never filled: its offset is known at once, and nothing but its own write ever
    touches those bytes. Values read back are the same as with the source's allocation and
    fill times, because every element is written."""
    dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
    dcpl.set_fill_time(h5py.h5d.FILL_TIME_NEVER)
    return dcpl
