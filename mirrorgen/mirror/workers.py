"""Demos mirrored in worker processes or Ray tasks (:func:`mirrorgen.executor.ordered_map`).

Each worker opens the input itself and mirrors whole demos. With ``workers >= 2`` (or Ray)
it also writes each demo, compressed, into an in-memory HDF5 file image that the parent copies
into the output as stored (:mod:`mirrorgen.io.hdf5`), so the gzip of the images (most of the
work) runs in the workers, not in the parent.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator

import h5py
import numpy as np

from mirrorgen.executor import ordered_map
from mirrorgen.io import dataset
from mirrorgen.io.hdf5 import demo_image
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


def worker_mirror(state: dict[str, Any], name: str):
    """(name, arrays, attrs, original or None) for one demo."""
    builder, grp = state["builder"], state["file"]["data"][name]
    if state["want_original"]:
        return (name, *builder.mirror_demo_with_original(grp, name))
    return (name, *builder.mirror_demo(grp, name), None)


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
    name, arrays, attrs, original = worker_mirror(state, name)
    grp = state["file"]["data"][name]
    groups: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]] = {"twin": (arrays, attrs)}
    if packing.centred:
        groups["centred"] = (original, centred_attrs(grp, attrs))
    image = demo_image(grp, groups)
    if packing.arrays:
        return name, image, arrays, original
    return name, image, None, None


def mirrored_demos(builder: TwinBuilder, f: h5py.File, workers: int, want_original: bool,
                   executor: str = "local", ray_address: str | None = None,
                   packing: Packing | None = None) -> Iterator:
    """(name, arrays, attrs, original) in input order; at most 2 x workers demos in flight.
    With ``packing`` and workers (or Ray): (name, file image, arrays or None, original or None)."""
    if workers <= 1 and executor == "local":  # reuse the parent's open file and plan
        state = {"builder": builder, "file": f, "want_original": want_original}
        for name in builder.names:
            yield worker_mirror(state, name)
        return
    args = (str(builder.src), builder.options, builder.reference, want_original, packing,
            builder.planned() if packing is not None else None)
    yield from ordered_map(worker_init, args, worker_pack if packing is not None else worker_mirror,
                           builder.names, workers=workers, close=worker_close, executor=executor,
                           ray_address=ray_address)
