"""Test inputs made by rewriting the shipped sample dataset by dataset (values read and written
again, as h5repack does): other compression, no filters, edited values."""
from __future__ import annotations

from pathlib import Path

import h5py

from mirrorgen.io.hdf5 import creation_kwargs

SAMPLE = Path(__file__).resolve().parents[1] / "mirrorgen" / "data" / "sample_stack.hdf5"


def rewrite(src: Path, dst: Path, compression=None, edit=None, contiguous: bool = False) -> Path:
    """``src`` copied dataset by dataset (values read and written again, as h5repack does),
    with other compression, and ``edit(path, array)`` applied to the values. ``contiguous``:
    no chunks and no filters anywhere, as robomimic's image extraction writes by default."""
    def copy(s: h5py.Group, d: h5py.Group, prefix: str) -> None:
        for k, v in s.attrs.items():
            d.attrs[k] = v
        for key, obj in s.items():
            if isinstance(obj, h5py.Group):
                copy(obj, d.create_group(key, track_order=True), prefix + key + "/")
                continue
            x = obj[()]
            if edit is not None:
                x = edit(prefix + key, x)
            kw = {"compression": compression} if compression and x.ndim else {}
            if "compression" not in kw and obj.chunks and x.ndim and not contiguous:
                kw = {k: v for k, v in creation_kwargs(obj).items() if k in ("chunks",)}
            ds = d.create_dataset(key, data=x, **kw)
            for k, v in obj.attrs.items():
                ds.attrs[k] = v

    with h5py.File(src, "r") as fs, h5py.File(dst, "w", track_order=True) as fd:
        copy(fs, fd, "")
    return dst
