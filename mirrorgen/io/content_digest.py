"""The identity of a source file: a SHA-256 digest of its content as mirrorgen reads it.

A twin records ``source_digest`` so that ``merge``, ``validate --source`` and ``preview`` can
tell whether a file is exactly the twin's source. The digest covers *content*, not file bytes:
every group, dataset (path, dtype, shape, values) and attribute under ``data/`` and ``mask/``
plus the root attributes, in a fixed order. Any changed value, key, shape, dtype or attribute
changes it; rewriting the same content with other chunks or compression (``h5repack``) does not.

Why content and not the file's bytes: ``mirror`` reads every value anyway (it must, to mirror
it), so the digest is computed from the arrays already in memory, demo by demo, in the process
that read them (a worker's demos in that worker; in one process, on a hashing thread beside
the writes). A file-bytes digest needed a pass of its own over the whole input. Checking a
file computes the same digest from the file with :func:`file_content_digest`.

Layout: ``sha256:`` + hex of SHA-256 over ``SCHEME``, the digest of the root and ``data``
attributes and of ``mask/``, then every demo's name and :func:`demo_digest`, in robomimic's
demo order. Twins made before this scheme record ``blake2b:`` file-bytes digests;
:func:`source_matches` checks each by its own scheme.

SHA-256 because CPUs hash it in hardware (x86 SHA-NI, ARMv8), about twice as fast as BLAKE2b
in Python's hashlib, and hashlib releases the GIL while it hashes.
"""
from __future__ import annotations

import hashlib
import struct
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from mirrorgen.io.dataset import demo_names
from mirrorgen.io.hdf5 import DemoTree, file_digest

__all__ = ["SCHEME", "PREFIX", "freeze", "hash_frozen", "demo_digest", "header_digest", "combine",
           "file_content_digest", "source_matches", "DigestThread", "resolved"]

SCHEME = b"mirrorgen-content-v1"
PREFIX = "sha256:"


def _text(h, s: str) -> None:
    b = s.encode("utf-8", "surrogatepass")
    h.update(struct.pack("<Q", len(b)))
    h.update(b)


def _array(h, x: np.ndarray) -> None:
    """dtype, shape and the values' bytes (object arrays: each element as text)."""
    _text(h, x.dtype.str)
    h.update(struct.pack(f"<{x.ndim + 1}Q", x.ndim, *x.shape))
    if x.dtype.kind == "O":
        for item in x.reshape(-1):
            _value(h, item)
    else:
        h.update(np.ascontiguousarray(x).view(np.uint8).reshape(-1))


def _value(h, v: Any) -> None:
    """One attribute value, tagged by kind so that ``"1"``, ``b"1"`` and ``1`` differ."""
    if isinstance(v, str):
        h.update(b"s")
        _text(h, v)
    elif isinstance(v, bytes):
        h.update(b"b" + struct.pack("<Q", len(v)))
        h.update(v)
    else:
        h.update(b"a")
        _array(h, np.asarray(v))


def _attrs(h, attrs: Mapping[str, Any]) -> None:
    """Attributes sorted by name (their order on disk depends on how they were written)."""
    h.update(struct.pack("<Q", len(attrs)))
    for k in sorted(attrs):
        _text(h, k)
        _value(h, attrs[k])


def _read_attrs(obj) -> dict[str, Any]:
    if not h5py.h5a.get_num_attrs(obj.id):  # most datasets have none: skip h5py's attribute manager
        return {}
    return {k: obj.attrs[k] for k in obj.attrs.keys()}


def freeze(tree: DemoTree, arrays: Mapping[str, np.ndarray] | None = None) -> tuple:
    """A demo's content as plain Python, ``(attrs, [(path, attrs, None or array), ...])`` in
    its :class:`~mirrorgen.io.hdf5.DemoTree` order (None marks a group), so it can be hashed
    away from h5py (on a thread). ``arrays`` (path -> values already read) are used as given;
    other datasets are read here."""
    arrays = arrays or {}
    members = []
    for path, obj in tree.members:
        if isinstance(obj, h5py.Group):
            members.append((path, _read_attrs(obj), None))
        else:
            x = arrays.get(path)
            members.append((path, _read_attrs(obj), x if x is not None else obj[()]))
    return dict(tree.attrs), members


def hash_frozen(frozen: tuple) -> bytes:
    """SHA-256 of a :func:`freeze`'d demo: its attributes, then each member's path, kind
    (group or dataset), attributes and values."""
    h = hashlib.sha256()
    attrs, members = frozen
    _attrs(h, attrs)
    for path, member_attrs, content in members:
        _text(h, path)
        h.update(b"G" if content is None else b"D")
        _attrs(h, member_attrs)
        if content is not None:
            _array(h, content)
    return h.digest()


def demo_digest(grp: h5py.Group, arrays: Mapping[str, np.ndarray] | None = None,
                tree: DemoTree | None = None) -> bytes:
    """SHA-256 of one demo group's content. ``arrays`` (path in the demo -> the values already
    read from it, exactly as ``ds[()]`` returns them: ``mirror`` passes its reader's cache) are
    hashed as given; any other dataset is read here."""
    return hash_frozen(freeze(tree or DemoTree(grp), arrays))


def header_digest(f: h5py.File) -> bytes:
    """SHA-256 of what lies outside the demos: root and ``data`` attributes, and ``mask/``."""
    h = hashlib.sha256()
    _attrs(h, _read_attrs(f))
    _attrs(h, _read_attrs(f["data"]))
    if isinstance(f.get("mask"), h5py.Group):
        h.update(b"M" + hash_frozen(freeze(DemoTree(f["mask"]))))
    return h.digest()


def combine(header: bytes, demos: list[tuple[str, bytes]]) -> str:
    """The file's digest from its header digest and its demos' digests in demo order."""
    h = hashlib.sha256(SCHEME)
    h.update(header)
    for name, d in demos:
        _text(h, name)
        h.update(d)
    return PREFIX + h.hexdigest()


def file_content_digest(path: str | Path) -> str:
    """The content digest of a file, read demo by demo (memory: one demo's arrays)."""
    with h5py.File(path, "r") as f:
        return combine(header_digest(f), [(n, demo_digest(f["data"][n])) for n in demo_names(f)])


def source_matches(path: str | Path, recorded: str) -> tuple[bool, str]:
    """(whether ``path`` is the file a twin recorded as ``recorded``, ``path``'s digest by the
    same scheme): content digests for current twins, file-bytes BLAKE2b for older ones."""
    now = file_digest(path) if recorded.startswith("blake2b:") else file_content_digest(path)
    return now == recorded, now


class DigestThread:
    """Demo digests hashed on one thread beside the caller (hashlib releases the GIL while it
    hashes), at most ``depth`` demos behind: a demo's arrays stay referenced until hashed.

    The caller freezes each demo (h5py is used from its own thread only); the thread hashes."""

    def __init__(self, depth: int = 2):
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mirrorgen-digest")
        self.depth = depth
        self.pending: list[Future] = []

    def submit(self, tree: DemoTree, arrays: Mapping[str, np.ndarray]) -> Future:
        """The future :func:`demo_digest` of ``tree``'s demo; first waits for the demo ``depth`` back."""
        fut = self.pool.submit(hash_frozen, freeze(tree, arrays))
        self.pending.append(fut)
        if len(self.pending) > self.depth:
            self.pending.pop(0).result()
        return fut

    def close(self, cancel: bool = False) -> None:
        """Stop the thread once its queue is hashed (or, with ``cancel``, at once: a failed run)."""
        self.pool.shutdown(wait=True, cancel_futures=cancel)


def resolved(digest: bytes | Future) -> bytes:
    """A demo digest as returned by the workers: bytes, or a :class:`DigestThread` future."""
    return digest.result() if isinstance(digest, Future) else digest
