"""HDF5 building blocks every command shares: walking, copying and writing groups.

An output keeps its input's schema, so datasets are created with the source's own creation
properties (:func:`creation_kwargs`) and attributes are copied as stored (:func:`copy_attrs`).
Workers write a demo into an HDF5 file that lives only in memory (:func:`demo_image`); the
parent copies it into the output with HDF5's object copy (:func:`copy_image_groups`), which
moves compressed chunks as stored.
"""
from __future__ import annotations

import hashlib
import json
import os
import uuid
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from mirrorgen.errors import MirrorgenError


def decode(x: Any) -> Any:
    """An attribute as text: ``bytes`` decoded as UTF-8 (undecodable bytes replaced), anything
    else unchanged (h5py returns strings as ``str`` or ``bytes`` depending on how they were
    written)."""
    return x.decode("utf-8", "replace") if isinstance(x, bytes) else x


def json_attr(raw: Any) -> Any:
    """A JSON attribute's value, or None when it is absent or not JSON."""
    if raw is None:
        return None
    try:
        return json.loads(decode(raw))
    except (TypeError, ValueError):
        return None


def read_provenance(f: h5py.File) -> dict[str, Any] | None:
    """``data.attrs["mirrorgen"]`` (what mirrorgen recorded about a file it wrote), or None."""
    prov = json_attr(f["data"].attrs.get("mirrorgen"))
    return prov if isinstance(prov, dict) else None


def file_digest(path: str | Path, block: int = 1 << 24) -> str:
    """BLAKE2b of the file's bytes: identifies the exact source of a twin."""
    h = hashlib.blake2b(digest_size=20)
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return "blake2b:" + h.hexdigest()


def datasets(group: h5py.Group, prefix: str = "") -> Iterator[tuple[str, h5py.Dataset]]:
    """Every dataset below ``group``, depth-first in the group's order, with its path."""
    for name, obj in group.items():
        path = f"{prefix}{name}"
        if isinstance(obj, h5py.Dataset):
            yield path, obj
        elif isinstance(obj, h5py.Group):
            yield from datasets(obj, path + "/")


def creation_kwargs(src: h5py.Dataset) -> dict[str, Any]:
    """``create_dataset`` keywords that give a new dataset ``src``'s dtype, chunks and filters."""
    kw: dict[str, Any] = {"dtype": src.dtype}
    if src.chunks is not None:
        kw.update(chunks=src.chunks, maxshape=src.maxshape)
    if src.compression is not None:
        kw.update(compression=src.compression, compression_opts=src.compression_opts)
    if src.shuffle:
        kw["shuffle"] = True
    if src.fletcher32:
        kw["fletcher32"] = True
    if src.scaleoffset is not None:
        kw["scaleoffset"] = src.scaleoffset
    return kw


def copy_attrs(src, dst, skip: tuple[str, ...] = ()) -> None:
    """Copy every attribute of ``src`` to ``dst`` as stored, except those in ``skip``."""
    for k, v in src.attrs.items():
        if k not in skip:
            dst.attrs[k] = v


def check_links(grp: h5py.Group, file: str, demo: str, prefix: str = "") -> None:
    """Refuse external links (they read other files) and dangling soft links inside a demo."""
    for key in grp.keys():
        path = prefix + key
        link = grp.get(key, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            raise MirrorgenError(f"is an external link to {link.filename}:{link.path}; mirrorgen does not follow "
                                 "links out of the input file", file=file, demo=demo, key=path)
        if isinstance(link, h5py.SoftLink) and grp.get(key) is None:
            raise MirrorgenError(f"is a broken soft link to {link.path}", file=file, demo=demo, key=path)
        obj = grp.get(key)
        if isinstance(obj, h5py.Group):
            check_links(obj, file, demo, path + "/")


def _memory_bytes() -> int:
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return 1 << 36


def check_loadable(ds: h5py.Dataset, file: str, demo: str, key: str) -> None:
    """A key is loaded whole: refuse declared sizes no machine can hold (hostile or corrupt files)."""
    nbytes = int(ds.size) * ds.dtype.itemsize
    if nbytes > _memory_bytes() // 2:
        raise MirrorgenError(f"declares {ds.shape} {ds.dtype} = {nbytes / 2**30:.1f} GiB, more than half this "
                             "machine's memory", file=file, demo=demo, key=key,
                             hint="the file is corrupt or hostile")


# -- writing a demo with its source's schema ----------------------------------------------------

def write_demo(data: h5py.Group, src_grp: h5py.Group, name: str, arrays: dict[str, np.ndarray],
               attrs: dict[str, Any]) -> None:
    """``data/<name>``: ``src_grp``'s groups and datasets (order, chunks, filters, attributes)
    with ``arrays`` as the values, then any array the source does not have (``--recentre``)."""
    grp = data.create_group(name, track_order=True)
    for k, v in attrs.items():
        grp.attrs[k] = v
    _write_groups(src_grp, grp, "", arrays)
    for path, arr in arrays.items():
        if path not in grp:
            grp.create_dataset(path, data=arr)


def _write_groups(src: h5py.Group, dst: h5py.Group, prefix: str, arrays: dict[str, np.ndarray]) -> None:
    """The source's groups, in its order, with ``arrays`` in place of its datasets. A module
    function, not a recursive closure: that closure is a reference cycle holding the demo's
    arrays until the garbage collector runs (memory then grows with the number of demos)."""
    for key, obj in src.items():
        path = prefix + key
        if isinstance(obj, h5py.Group):
            sub = dst.create_group(key, track_order=True)
            copy_attrs(obj, sub)
            _write_groups(obj, sub, path + "/", arrays)
        elif path in arrays:
            ds = dst.create_dataset(key, data=arrays[path], **creation_kwargs(obj))
            copy_attrs(obj, ds)


def _image_name() -> str:
    return f"mirrorgen-demo-{uuid.uuid4().hex}.hdf5"


def demo_image(src_grp: h5py.Group, groups: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]]) -> bytes:
    """The bytes of an HDF5 file that lives only in memory (core driver, nothing on disk)
    holding one group per entry of ``groups`` (name -> (arrays, attrs)), each written exactly
    as :func:`write_demo` writes it into an output."""
    with h5py.File(_image_name(), "w", driver="core", backing_store=False, track_order=True) as f:
        for name, (arrays, attrs) in groups.items():
            write_demo(f, src_grp, name, arrays, attrs)
        f.flush()
        return f.id.get_file_image()


def open_image(image: bytes) -> h5py.File:
    """A read-only h5py file over an in-memory file image (HDF5's core driver; no disk)."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_fapl_core(backing_store=False)
    fapl.set_file_image(image)
    fid = h5py.h5f.open(_image_name().encode(), h5py.h5f.ACC_RDONLY, fapl=fapl)
    return h5py.File(fid)


def copy_image_groups(image: bytes, targets: dict[str, h5py.Group | None], name: str) -> None:
    """Copy each group of a :func:`demo_image` into its target group (``targets``: group in the
    image -> output group, None to skip) as ``name``, with HDF5's object copy (H5Ocopy): chunks
    are copied as stored, never decompressed or recompressed, and dtypes, chunking, filters,
    attributes and the groups' creation order come along unchanged."""
    with open_image(image) as f:
        for group, target in targets.items():
            if target is not None:
                target.copy(f[group], name)
