"""HDF5 building blocks every command shares: walking, copying and writing groups.

An output keeps its input's schema, so datasets are created with the source's own creation
properties (:func:`creation_kwargs`) and attributes are copied as stored (:func:`copy_attrs`).
Workers write a demo into an HDF5 file of its own, in memory or in a scratch directory
(:func:`demo_image`); the parent copies it into the output with HDF5's object copy
(:func:`copy_image_groups`), which moves compressed chunks as stored.
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.io.buffers import large_arrays
from mirrorgen.io.raw_storage import contiguous_plist
from mirrorgen.io.write_behind import WriteBehind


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


class DemoTree:
    """Every group and dataset of one demo, each opened once, depth first in the demo's own
    order: ``members`` is ``[(path, object)]`` (groups before their members), ``datasets`` maps
    a dataset's path to it.

    The reader, the writer and the content digest all walk a demo; opening an object through
    h5py's ``Group.__getitem__`` costs ~4x HDF5's own open (it builds a ``File`` to ask the
    mode), and a demo used to be walked five times. Soft links are followed, as ``Group.items``
    follows them."""

    def __init__(self, grp: h5py.Group):
        self.grp = grp
        self.members: list[tuple[str, h5py.Group | h5py.Dataset]] = []
        self._walk(grp, "")
        self.datasets = {p: o for p, o in self.members if isinstance(o, h5py.Dataset)}

    def _walk(self, grp: h5py.Group, prefix: str) -> None:
        for name in grp.id:  # names in the group's order (creation order when tracked)
            obj = _open(grp, name)
            path = prefix + name.decode("utf-8", "surrogateescape")
            self.members.append((path, obj))
            if isinstance(obj, h5py.Group):
                self._walk(obj, path + "/")

    def get(self, path: str) -> h5py.Group | h5py.Dataset | None:
        """The member at ``path`` (a dataset from the walk, anything else looked up)."""
        return self.datasets.get(path) or self.grp.get(path)

    @functools.cached_property
    def attrs(self) -> dict[str, Any]:
        """The demo group's attributes, read once (``model_file`` is the largest value of a
        demo after its arrays, and the mirror, the writer and the digest all need them); a
        tree stands in for its group wherever only ``.attrs`` is read."""
        return dict(self.grp.attrs)


def _open(grp: h5py.Group, name: bytes) -> h5py.Group | h5py.Dataset:
    oid = h5py.h5o.open(grp.id, name)
    if isinstance(oid, h5py.h5g.GroupID):
        return h5py.Group(oid)
    if isinstance(oid, h5py.h5d.DatasetID):
        return h5py.Dataset(oid, readonly=True)
    return grp[name]  # a named datatype: h5py's own wrapping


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
    """Copy every attribute of ``src`` to ``dst`` as stored, except those in ``skip``
    (:func:`set_attrs`)."""
    set_attrs(dst, {k: v for k, v in src.attrs.items() if k not in skip})


_VLEN_STR = h5py.string_dtype()


def set_attrs(obj: h5py.Group | h5py.Dataset, attrs: dict[str, Any]) -> None:
    """``obj.attrs[k] = v`` for every item, in order, written exactly as h5py writes them
    (a ``str`` as a scalar variable-length UTF-8 string; an integer or float, or an array of
    them, with its numpy dtype and shape) with one HDF5 create and write each: h5py's
    ``AttributeManager`` spends about ten times that in Python per attribute, which a demo's
    few attributes (``model_file`` among them) made a fifth of writing an uncompressed demo.
    Anything else (bools, bytes, objects, a NUL in a name or string, an existing name) goes
    through h5py itself, errors included."""
    oid = obj.id
    for k, v in attrs.items():
        text = isinstance(v, str) and "\0" not in v
        data = np.array(v, dtype=_VLEN_STR) if text else np.asarray(v)
        name = k.encode("utf-8")
        if "\0" in k or not (text or data.dtype.kind in "iuf") or h5py.h5a.exists(oid, name):
            obj.attrs[k] = v
            continue
        tid = h5py.h5t.py_create(data.dtype, logical=True)
        space = h5py.h5s.create(h5py.h5s.SCALAR) if data.ndim == 0 else h5py.h5s.create_simple(data.shape)
        h5py.h5a.create(oid, name, tid, space).write(np.ascontiguousarray(data))


def check_links(grp: h5py.Group, file: str, demo: str, prefix: str = "") -> bool:
    """Refuse external links (they read other files) and dangling soft links inside a demo;
    whether it has soft links at all.

    One HDF5 link visit lists every link with its type; only soft links are then resolved
    (and followed into the groups they name)."""
    odd: list[tuple[str, int]] = []

    def visit(name: bytes, info) -> None:
        if info.type != h5py.h5l.TYPE_HARD:
            odd.append((name.decode("utf-8", "surrogateescape"), info.type))

    grp.id.links.visit(visit, info=True)
    for name, kind in odd:
        path = prefix + name
        if kind == h5py.h5l.TYPE_EXTERNAL:
            link = grp.get(name, getlink=True)
            raise MirrorgenError(f"is an external link to {link.filename}:{link.path}; mirrorgen does not follow "
                                 "links out of the input file", file=file, demo=demo, key=path)
        if kind != h5py.h5l.TYPE_SOFT:
            raise MirrorgenError(f"is a user-defined link (type {kind}); mirrorgen reads hard and soft links only",
                                 file=file, demo=demo, key=path)
        target = grp.get(name)
        if target is None:
            raise MirrorgenError(f"is a broken soft link to {grp.get(name, getlink=True).path}", file=file,
                                 demo=demo, key=path)
        if isinstance(target, h5py.Group):
            check_links(target, file, demo, path + "/")
    return bool(odd)


def dataset_paths(grp: h5py.Group, soft_links: bool = True) -> list[str]:
    """The paths of every dataset below ``grp``. Without soft links (``check_links`` says),
    one HDF5 object visit lists them without opening any object; with them, a
    :class:`DemoTree` (which follows soft links as ``Group.items`` does)."""
    if soft_links:
        return list(DemoTree(grp).datasets)
    paths: list[str] = []

    def visit(name: bytes, info) -> None:
        if info.type == h5py.h5o.TYPE_DATASET:
            paths.append(name.decode("utf-8", "surrogateescape"))

    h5py.h5o.visit(grp.id, visit, info=True)
    return paths


@functools.lru_cache(maxsize=1)
def _memory_bytes() -> int:
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return 1 << 36


def check_loadable(shape: tuple[int, ...], dtype: np.dtype, file: str, demo: str, key: str) -> None:
    """A key of this ``shape`` and ``dtype`` is loaded whole: refuse declared sizes no machine
    can hold (hostile or corrupt files)."""
    nbytes = math.prod(shape) * dtype.itemsize if shape else dtype.itemsize
    if nbytes > _memory_bytes() // 2:
        raise MirrorgenError(f"declares {shape} {dtype} = {nbytes / 2**30:.1f} GiB, more than half this "
                             "machine's memory", file=file, demo=demo, key=key,
                             hint="the file is corrupt or hostile")


def read_whole(ds: h5py.Dataset) -> np.ndarray:
    """The whole of a numeric ``ds`` as an array, read with one HDF5 call into memory of its
    own dtype and shape: a demo-sized array in recycled memory (:mod:`mirrorgen.io.buffers`).
    A demo's datasets are each opened once and read once, so h5py's per-object caches (its
    fast reader, shape and dtype properties) cost more than they save; scalars, empty and
    non-simple dataspaces go through h5py's own reading."""
    dsid = ds.id
    space = dsid.get_space()
    if space.get_simple_extent_type() != h5py.h5s.SIMPLE or not space.get_simple_extent_npoints():
        return ds[()]
    out = large_arrays().empty(space.shape, dsid.dtype)
    dsid.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
    return out


# -- writing a demo with its source's schema ----------------------------------------------------

def write_demo(data: h5py.Group, src_grp: h5py.Group, name: str, arrays: dict[str, np.ndarray],
               attrs: dict[str, Any], tree: DemoTree | None = None, behind: WriteBehind | None = None) -> None:
    """``data/<name>``: ``src_grp``'s groups and datasets (order, chunks, filters, attributes)
    with ``arrays`` as the values, then any array the source does not have (``--recentre``).
    ``tree`` is the source demo's :class:`DemoTree` when the caller has walked it already;
    ``behind`` the output's :class:`~mirrorgen.io.write_behind.WriteBehind`, which writes the
    contiguous datasets' bytes on its thread."""
    grp = data.create_group(name, track_order=True)
    set_attrs(grp, attrs)
    groups, written = {"": grp}, set()
    for path, obj in (tree or DemoTree(src_grp)).members:
        parent, _, key = path.rpartition("/")
        if isinstance(obj, h5py.Group):
            groups[path] = sub = groups[parent].create_group(key, track_order=True)
            copy_attrs(obj, sub)
        elif path in arrays:
            dsid = create_like(groups[parent], key, obj, arrays[path], behind)
            written.add(path)
            if h5py.h5a.get_num_attrs(obj.id):
                copy_attrs(obj, h5py.Dataset(dsid))
    for path, arr in arrays.items():
        if path not in written:
            grp.create_dataset(path, data=arr)
    if behind is not None:
        behind.commit()


#: dataset layouts whose creation property list is safe to reuse as stored: a virtual layout
#: or external storage would make the output read other files
_PLAIN_LAYOUTS = (h5py.h5d.CONTIGUOUS, h5py.h5d.CHUNKED, h5py.h5d.COMPACT)


def create_like(dst: h5py.Group, key: str, src: h5py.Dataset, arr: np.ndarray,
                behind: WriteBehind | None = None) -> h5py.h5d.DatasetID:
    """Dataset ``key`` in ``dst`` holding ``arr`` (of ``src``'s dtype and shape), created with
    ``src``'s own type, dataspace and creation property list: layout, chunks, filters, fill
    value and attribute order exactly as stored, from one property-list lookup (h5py's
    ``create_dataset`` rebuilds a property list from keywords, a dozen HDF5 calls, per dataset).
    Contiguous datasets get their space at creation and no fill
    (:func:`~mirrorgen.io.raw_storage.contiguous_plist`), however their bytes are written, so
    that ``behind`` can write them on its thread and the file is the same either way.
    Anything else (another shape, a virtual or external layout) goes through
    :func:`creation_kwargs`."""
    dcpl = src.id.get_create_plist()  # a copy of the source's: ours to change
    layout = dcpl.get_layout()
    if (src.shape != arr.shape or arr.dtype != src.id.dtype or layout not in _PLAIN_LAYOUTS
            or dcpl.get_external_count()):
        return dst.create_dataset(key, data=arr, **creation_kwargs(src)).id
    contiguous = layout == h5py.h5d.CONTIGUOUS
    if contiguous:
        dcpl = contiguous_plist(dcpl)
    dsid = h5py.h5d.create(dst.id, key.encode(), src.id.get_type(), src.id.get_space(), dcpl=dcpl)
    if arr.size and not (contiguous and behind is not None and behind.write(dsid, arr)):
        dsid.write(h5py.h5s.ALL, h5py.h5s.ALL, np.ascontiguousarray(arr))
    return dsid


def _image_name() -> str:
    return f"mirrorgen-demo-{os.urandom(16).hex()}.hdf5"  # not uuid: it imports platform (start-up)


def demo_image(src_grp: h5py.Group, groups: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]],
               tree: DemoTree | None = None, path: Path | None = None) -> bytes | Path:
    """The bytes of an HDF5 file that lives only in memory (core driver, nothing on disk)
    holding one group per entry of ``groups`` (name -> (arrays, attrs)), each written exactly
    as :func:`write_demo` writes it into an output. With ``path``, the same file is written
    there instead, in one write as it closes, and ``path`` is returned: a local worker hands
    the parent a file, so no megabytes travel through the process pool's pipe.

    The image grows in blocks of :func:`image_block_size` bytes: the core driver reallocates
    (and copies) its whole buffer at every block, so h5py's default 64 KiB blocks made a
    2.5 MB demo's image cost a fifth of its gzip again."""
    tree = tree or DemoTree(src_grp)
    block = image_block_size(tree, len(groups))
    name, backing = (str(path), True) if path is not None else (_image_name(), False)
    with h5py.File(name, "w", driver="core", backing_store=backing, track_order=True, block_size=block) as f:
        for group, (arrays, attrs) in groups.items():
            write_demo(f, src_grp, group, arrays, attrs, tree)
        if path is not None:
            return Path(path)
        f.flush()
        return f.id.get_file_image()


def image_block_size(tree: DemoTree, copies: int = 1, slack: int = 1 << 20, cap: int = 1 << 28) -> int:
    """The core driver's growth block for a :func:`demo_image` of ``copies`` groups like ``tree``:
    the demo's stored bytes (as compressed in the source, about what the twin compresses to)
    times ``copies``, plus ``slack`` for metadata, at most ``cap``. One block then usually holds
    the whole image, and memory the image does not use is never touched."""
    stored = sum(ds.id.get_storage_size() for ds in tree.datasets.values())
    return min(cap, stored * copies + slack)


def open_image(image: bytes | Path) -> h5py.File:
    """A read-only h5py file over a :func:`demo_image`: bytes in memory (HDF5's core driver; no
    disk), or the file at a path."""
    if isinstance(image, Path):
        return h5py.File(image, "r")
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_fapl_core(backing_store=False)
    fapl.set_file_image(image)
    fid = h5py.h5f.open(_image_name().encode(), h5py.h5f.ACC_RDONLY, fapl=fapl)
    return h5py.File(fid)


def copy_image_groups(image: bytes | Path, targets: dict[str, h5py.Group | None], name: str) -> None:
    """Copy each group of a :func:`demo_image` into its target group (``targets``: group in the
    image -> output group, None to skip) as ``name``, with HDF5's object copy (H5Ocopy): chunks
    are copied as stored, never decompressed or recompressed, and dtypes, chunking, filters,
    attributes and the groups' creation order come along unchanged. An image at a path is
    removed once copied."""
    with open_image(image) as f:
        for group, target in targets.items():
            if target is not None:
                target.copy(f[group], name)
    if isinstance(image, Path):
        image.unlink()
