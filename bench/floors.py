"""Floors: the least work any tool must do to produce the same bytes on disk.

Run as ``python -m bench.floors copy|zarr SRC DST [ZARR]`` in a fresh process (the benchmark
measures its time and peak memory like the tool's).

* ``copy``: a plain h5py copy of every dataset of every demo, read whole and written with the
  same dtype, chunks and compression as the source (what ``mirror`` writes), in the same
  order, plus attributes and masks. What ``mirror`` costs without any mirroring.
* ``zarr``: the ``copy`` floor plus the zarr store ``mirror --zarr`` writes: every demo's
  ``obs/*`` and ``actions`` twice (original and twin slot), images uint8 one frame per chunk
  with Blosc lz4, low-dim float32 in the same row chunks with Blosc zstd, written with
  zarr-python into arrays sized once (no resizing), low-dim buffered and written whole.
"""
from __future__ import annotations

import json
import sys

import h5py
import numpy as np

# the same creation properties as mirror's output (a light import: h5py and mirrorgen.errors)
from mirrorgen.io.hdf5 import creation_kwargs


def _copy_group(src: h5py.Group, dst: h5py.Group, sink, prefix: str = "") -> None:
    for k, v in src.attrs.items():
        dst.attrs[k] = v
    for key, obj in src.items():
        if isinstance(obj, h5py.Group):
            _copy_group(obj, dst.create_group(key, track_order=True), sink, prefix + key + "/")
        else:
            x = obj[()]
            ds = dst.create_dataset(key, data=x, **creation_kwargs(obj))
            for k, v in obj.attrs.items():
                ds.attrs[k] = v
            if sink is not None:
                sink(prefix + key, x)


def copy(src: str, dst: str, zarr_path: str | None = None) -> None:
    store = _ZarrFloor(zarr_path, src) if zarr_path else None
    with h5py.File(src, "r") as f, h5py.File(dst, "w", track_order=True) as out:
        for k, v in f.attrs.items():
            out.attrs[k] = v
        data = out.create_group("data", track_order=True)
        for k, v in f["data"].attrs.items():
            data.attrs[k] = v
        for name in f["data"]:
            episode: dict[str, np.ndarray] = {}
            sink = (lambda p, x: episode.__setitem__(p, x)) if store else None
            _copy_group(f["data"][name], data.create_group(name, track_order=True), sink)
            if store:
                store.add(episode)
                store.add(episode)  # the twin's slot: same arrays, same cost
        if "mask" in f:
            f.copy(f["mask"], out, name="mask")
    if store:
        store.close()


class _ZarrFloor:
    """The same arrays, chunks and codecs as :class:`mirrorgen.zarr_store.ZarrEpisodeWriter`."""

    def __init__(self, path: str, src: str):
        import zarr

        from mirrorgen.io import zarr_store as zs

        with h5py.File(src, "r") as f:
            first = f["data"][next(iter(f["data"]))]
            total = 2 * int(f["data"].attrs["total"])
            keys = {"action": (first["actions"].dtype, first["actions"].shape)}
            keys.update({k: (first["obs"][k].dtype, first["obs"][k].shape) for k in first["obs"]})
        self.root = zarr.open_group(path, mode="w", zarr_format=2)
        g = self.root.require_group("data")
        self.arrays, self.low, self.n = {}, {}, {}
        for key, (dtype, shape) in sorted(keys.items()):
            tail = tuple(shape[1:])
            image = dtype == np.uint8 and len(shape) == 4
            rows = 1 if image else zs._lowdim_chunk_rows(tail)
            self.arrays[key] = g.create_array(
                key, shape=(total, *tail), chunks=(rows, *tail), dtype=np.uint8 if image else np.float32,
                compressors=zs._image_blosc() if image else zs._lowdim_blosc(), filters=None, fill_value=0,
                order="C", config={"write_empty_chunks": True})
            if not image:
                self.low[key] = []
        self.start = 0
        self.ends = []

    def add(self, episode: dict[str, np.ndarray]) -> None:
        arrays = {"action": episode["actions"]}
        arrays.update({k[4:]: v for k, v in episode.items() if k.startswith("obs/")})
        T = len(arrays["action"])
        for key, x in sorted(arrays.items()):
            if key in self.low:
                self.low[key].append(x.astype(np.float32))
            else:
                self.arrays[key][self.start:self.start + T] = x
        self.start += T
        self.ends.append(self.start)

    def close(self) -> None:
        for key, parts in self.low.items():
            self.arrays[key][:] = np.concatenate(parts)
        meta = self.root.require_group("meta")
        ends = np.asarray(self.ends, dtype=np.int64)
        meta.create_array("episode_ends", shape=ends.shape, chunks=ends.shape, dtype=np.int64, compressors=None,
                          filters=None)[:] = ends


def main(argv: list[str]) -> int:
    kind, src, dst = argv[:3]
    if kind == "copy":
        copy(src, dst)
    elif kind == "zarr":
        copy(src, dst, argv[3])
    else:
        raise SystemExit(f"unknown floor {kind!r}")
    print(json.dumps({"floor": kind}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
