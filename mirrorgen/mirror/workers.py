"""Demos mirrored in worker processes or Ray tasks (:func:`mirrorgen.executor.ordered_map`).

Each worker opens the input itself and mirrors whole demos. With ``workers >= 2`` (or Ray)
it also writes each demo, compressed, into an HDF5 file of its own that the parent copies into
the output as stored (:mod:`mirrorgen.io.hdf5`), so the gzip of the images (most of the work)
runs in the workers, not in the parent. Local workers write that file into a scratch directory
and send back its path; Ray tasks, which may run on other machines, send back its bytes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from mirrorgen.io import dataset
from mirrorgen.io.content_digest import DigestThread, demo_digest
from mirrorgen.io.hdf5 import DemoTree, demo_image
from mirrorgen.io.prefetch import Prefetcher
from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder


@dataclass(frozen=True)
class Packing:
    """What a worker sends back for one demo when it also writes it (``workers >= 2``, Ray):
    the demo as an in-memory HDF5 file image, with the twin at ``/twin`` (and, for
    ``--centred-source``, the centred source demo at ``/centred``), already compressed by the
    same h5py calls the parent would make; plus the uncompressed arrays only when the parent
    needs them (``--zarr``)."""

    centred: bool = False
    arrays: bool = False
    #: a directory on this machine: local workers write each demo's image there as a file and
    #: send back its path (:func:`~mirrorgen.io.hdf5.demo_image`); None (Ray): the bytes travel
    parts: str | None = None


def worker_init(src: str, options: MirrorOptions, reference, want_original: bool,
                packing: Packing | None = None, planned: dict[str, Any] | None = None) -> dict[str, Any]:
    """A worker's state: its own builder (the parent's plan adopted) and its own open input."""
    builder = TwinBuilder(src, options)
    f = dataset.open_dataset(src)
    try:
        if planned is not None:
            builder.adopt(f, planned)
        else:
            builder.plan(f, reference=reference)
    except BaseException:
        f.close()
        raise
    return {"builder": builder, "file": f, "want_original": want_original, "packing": packing}


def worker_close(state: dict[str, Any]) -> None:
    state["file"].close()


def mirror_with_digest(state: dict[str, Any], name: str, ahead: tuple | None = None):
    """One demo mirrored (:class:`~mirrorgen.mirror.builder.MirroredDemo`) and its source's
    :func:`~mirrorgen.io.content_digest.demo_digest`, hashed from the arrays the mirror read:
    here, or (in the parent's own loop, ``state["digests"]``) a future of its hashing thread.
    ``ahead``: the demo's (tree, arrays read ahead), from :func:`read_ahead`."""
    builder, grp = state["builder"], state["file"]["data"][name]
    tree, preread = ahead or (None, None)
    demo = builder.mirror(grp, name, with_original=state["want_original"], tree=tree, preread=preread)
    digests = state.get("digests")
    digest = (digests.submit(demo.tree, demo.source) if digests is not None
              else demo_digest(grp, demo.source, demo.tree))
    return demo, digest


def worker_mirror(state: dict[str, Any], name: str):
    """(name, arrays, attrs, original or None, source digest) for one demo: plain data, as a
    worker process or a Ray task sends it back."""
    demo, digest = mirror_with_digest(state, name)
    return name, demo.arrays, demo.attrs, demo.original, digest


def centred_attrs(src_grp: h5py.Group, attrs: dict[str, Any]) -> dict[str, Any]:
    """``--centred-source``: the source demo's attrs plus the shift its images were rolled by."""
    out = dict(src_grp.attrs)
    out["mirrorgen_centre_shift"] = attrs["mirrorgen_centre_shift"]
    return out


def worker_pack(state: dict[str, Any], name: str):
    """(name, file image, arrays or None, original or None) for one demo: the mirror and the
    gzip of its images both happen here, so the parent only copies compressed chunks.
    Pickling the compressed bytes back instead of the arrays is also cheaper."""
    packing: Packing = state["packing"]
    demo, digest = mirror_with_digest(state, name)
    grp = state["file"]["data"][name]
    groups: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]] = {"twin": (demo.arrays, demo.attrs)}
    if packing.centred:
        groups["centred"] = (demo.original, centred_attrs(grp, demo.attrs))
    part = Path(packing.parts) / f"{name}.hdf5" if packing.parts is not None else None
    image = demo_image(grp, groups, demo.tree, part)
    if packing.arrays:
        return name, image, demo.arrays, demo.original, digest, None
    return name, image, None, None, digest, None


def compressed_share(grp: h5py.Group) -> float:
    """The share of a demo's bytes (uncompressed) stored with an HDF5 filter (gzip, lzf, ...):
    the part of the work that compression is, and that workers can share out."""
    total = filtered = 0
    for _, ds in DemoTree(grp).datasets.items():
        n = math.prod(ds.shape) * ds.dtype.itemsize
        total += n
        if ds.id.get_create_plist().get_nfilters():
            filtered += n
    return filtered / total if total else 0.0


def choose_workers(builder: TwinBuilder, f: h5py.File, requested: int, executor: str) -> tuple[int, str | None]:
    """How many local worker processes to use, and why when it is not ``requested``.

    Workers share out the mirror and the compression of each demo, but the parent still copies
    every demo into the one output file. When the input is not compressed the run is bound by
    reading and writing, which the parent does in any case: workers then only add their
    start-up and the copy, and one process is faster (measured: 0.8x with 2 workers on a 0.5 GB
    uncompressed file). The first demo decides, as every demo of a file shares its layout."""
    if requested <= 1 or executor != "local":
        return requested, None
    share = compressed_share(f["data"][builder.names[0]])
    if share >= 0.5:
        return requested, None
    return 1, (f"--workers {requested}: the input is not compressed ({share:.0%} of its bytes filtered), so the run "
               "is bound by reading and writing, which the parent does anyway; using one process")


def read_ahead(prefetch: Prefetcher, f: h5py.File, name: str, wanted) -> tuple | None:
    """Demo ``name``'s walk and its uncompressed arrays, being read on the prefetch thread;
    None if it cannot be walked now (the demo's own turn then reports why, in order)."""
    try:
        tree = DemoTree(f["data"][name])
    except Exception:  # noqa: BLE001 - reported when the demo itself is mirrored
        return None
    return tree, prefetch.submit(tree, wanted)


def _mirrored_here(builder: TwinBuilder, f: h5py.File, want_original: bool) -> Iterator:
    """The parent's own loop: each demo's uncompressed datasets are read ahead on one thread
    while the one before is mirrored and written, and hashed on another."""
    digests = DigestThread()
    state = {"builder": builder, "file": f, "want_original": want_original, "digests": digests}
    wanted = {p for p, role in builder.roles.items() if role != "drop"}
    names = builder.names
    with Prefetcher(f, builder.src) as prefetch:
        try:
            ahead = read_ahead(prefetch, f, names[0], wanted) if names else None
            for i, name in enumerate(names):
                current, ahead = ahead, (read_ahead(prefetch, f, names[i + 1], wanted) if i + 1 < len(names)
                                         else None)
                demo, digest = mirror_with_digest(state, name, current)
                yield name, demo.arrays, demo.attrs, demo.original, digest, demo.tree
        except BaseException:
            digests.close(cancel=True)
            raise
    digests.close()


def mirrored_demos(builder: TwinBuilder, f: h5py.File, workers: int, want_original: bool,
                   executor: str = "local", ray_address: str | None = None,
                   packing: Packing | None = None) -> Iterator:
    """(name, arrays, attrs, original, digest, tree) in input order; at most 2 x workers demos
    in flight. With ``packing`` and workers (or Ray): (name, file image, arrays or None,
    original or None, digest, None). ``digest`` is the demo's content digest (bytes, or a
    future of it); ``tree`` the source demo's :class:`~mirrorgen.io.hdf5.DemoTree`."""
    if workers <= 1 and executor == "local":  # reuse the parent's open file and plan
        yield from _mirrored_here(builder, f, want_original)
        return
    args = (str(builder.src), builder.options, builder.reference, want_original, packing,
            builder.planned() if packing is not None else None)
    from mirrorgen.executor import ordered_map  # multiprocessing's import: only when there are workers

    # mirror workers never render: MuJoCo imports without its OpenGL backend (half its import)
    yield from ordered_map(worker_init, args, worker_pack if packing is not None else worker_mirror,
                           builder.names, workers=workers, close=worker_close, executor=executor,
                           ray_address=ray_address, worker_env={"MUJOCO_GL": "disable"})
