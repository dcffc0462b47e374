"""Streaming writer of diffusion policy's ReplayBuffer layout as a zarr format 2 store.

Originals and mirrored twins go into one store that diffusion policy, EquiDiff and MirrorDuo
(all pinned to zarr-python 2.12) open with ``zarr.open(path, "r")`` or, for the zip form,
``zarr.ZipStore(path, mode="r")``. It is written with the installed zarr-python 3 through
``zarr_format=2``; no simulator, no robosuite.

Layout::

    /                       attrs: {"mirrorgen": <provenance JSON given by the caller>}
      data/<key>            episodes concatenated along axis 0
        low-dim, action     float32 (N, ...)       chunks (2**k rows, ...) of <= 1 MiB
        images              uint8   (N, H, W, C)   chunks (1, H, W, C): one frame per chunk
      meta/
        episode_ends        int64 (E,)   cumulative end index of each episode (ReplayBuffer)
        episode_mirrored    bool  (E,)   True for a mirrored twin
        episode_source      <U{n} (E,)   source demo name, e.g. "demo_3"

* Images are ``uint8`` arrays with 4 dimensions ``(T, H, W, C)``; every other array is cast to
  ``float32`` as diffusion policy's robomimic converter does (float64 inputs included).
* Compressors: images ``Blosc(cname="lz4", clevel=5, shuffle=NOSHUFFLE)`` (ReplayBuffer's
  default: fast to decode in the training loop); low-dim ``Blosc(cname="zstd", clevel=5,
  shuffle=SHUFFLE)``; ``meta/*`` uncompressed. Blosc is read by every numcodecs release.
* ``episode_source`` is fixed-width unicode (``<U{longest name}``): zarr 2.12 returns a numpy
  ``<U`` array whose items are ``numpy.str_`` (a ``str`` subclass), no bytes to decode.
* Every chunk is written exactly once (low-dim rows are buffered until a chunk is full), and
  nothing time-dependent goes into the store, so the same input gives the same bytes.
  Memory stays bounded by one episode plus one partial low-dim chunk per key.
* The store appears only when the writer closes cleanly: it is built in a hidden temporary
  beside the target (:func:`mirrorgen.atomic.atomic_output`) and renamed into place; on an
  exception the temporary is removed and the target is untouched.
* A target whose name ends in ``.zip`` (conventionally ``.zarr.zip``, the form diffusion policy
  caches next to an HDF5 file) is a zip store: the directory store is built in a hidden staging
  directory and packed with :mod:`zipfile` (``ZIP_STORED`` like zarr's own ZipStore, entries
  sorted, fixed timestamps, no duplicates). zarr 3's ZipStore is not used for writing: it appends
  a duplicate zip entry each time an array's metadata or a chunk is rewritten, and stamps the
  current time into every entry.

JPEG 2000 images (``image_codec="jpeg2k"``)
-------------------------------------------
Lossy JPEG 2000 at ``level=50`` (a PSNR target: pixels typically move by a few levels, up to
~5), the codec and level diffusion policy's converter uses for robomimic images, through
the optional ``imagecodecs`` package (``pip install imagecodecs``). The ``.zarray`` records only
``{"id": "imagecodecs_jpeg2k", "level": 50}`` so that older Jpeg2k classes (such as the copy of
imagecodecs' numcodecs module that diffusion policy ships) can rebuild the codec from it.
numcodecs does not find this codec by itself, so a reader must register it **before** opening
the store, or zarr raises ``ValueError: codec not available: 'imagecodecs_jpeg2k'``::

    pip install imagecodecs
    from imagecodecs.numcodecs import register_codecs
    register_codecs()                      # or register_codecs(codecs=["imagecodecs_jpeg2k"])
    root = zarr.open("demos.zarr", mode="r")

In diffusion policy, ``from diffusion_policy.codecs.imagecodecs_numcodecs import
register_codecs; register_codecs()`` (which its dataset modules already call) does the same.
:func:`read_episode` and :func:`store_summary` register it themselves when imagecodecs is
installed.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterator, Mapping

import numcodecs
import numpy as np
import zarr

from mirrorgen.io.atomic import TMP_MARK, AtomicWriter, atomic_output, current_umask
from mirrorgen.errors import MirrorgenError

__all__ = ["ZarrEpisodeWriter", "read_episode", "store_summary", "IMAGE_CODECS", "JPEG2K_LEVEL"]

IMAGE_CODECS = ("blosc", "jpeg2k")
JPEG2K_LEVEL = 50
#: Target uncompressed size of one low-dim chunk; rows per chunk = this // bytes per row.
LOWDIM_CHUNK_BYTES = 1 << 20
#: Fixed timestamp of every zip entry (the zip epoch), for reproducible zip stores.
ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)


def _image_blosc() -> numcodecs.Blosc:
    return numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)


def _lowdim_blosc() -> numcodecs.Blosc:
    return numcodecs.Blosc(cname="zstd", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE)


def _jpeg2k_codec() -> Any:
    """imagecodecs' Jpeg2k, recording a config that every Jpeg2k version can rebuild."""
    try:
        import imagecodecs
        from imagecodecs.numcodecs import Jpeg2k
    except ImportError as exc:
        raise MirrorgenError("image_codec='jpeg2k' needs the optional imagecodecs package",
                             hint="pip install imagecodecs, or use image_codec='blosc'") from exc
    available = getattr(imagecodecs, "JPEG2K", True)
    if not getattr(available, "available", available):
        raise MirrorgenError("this imagecodecs build has no JPEG 2000 support",
                             hint="pip install --force-reinstall imagecodecs, or use image_codec='blosc'")

    class PortableJpeg2k(Jpeg2k):
        # Newer imagecodecs adds keys (mct, planar, squeeze) that older Jpeg2k.__init__
        # versions reject; encoding parameters are in the codestream, so "level" suffices.
        def get_config(self) -> dict:
            return {"id": self.codec_id, "level": self.level}

    return PortableJpeg2k(level=JPEG2K_LEVEL)


def _register_jpeg2k_for_reading() -> bool:
    """Register imagecodecs' Jpeg2k with numcodecs if imagecodecs is installed."""
    try:
        numcodecs.get_codec({"id": "imagecodecs_jpeg2k"})
        return True
    except ValueError:
        pass
    except Exception:  # registered, but this config is incomplete for it: fine
        return True
    try:
        from imagecodecs.numcodecs import register_codecs
    except ImportError:
        return False
    register_codecs(codecs=["imagecodecs_jpeg2k"], verbose=False)
    return True


def _lowdim_chunk_rows(tail: tuple[int, ...]) -> int:
    """Rows per low-dim chunk: the largest power of two within LOWDIM_CHUNK_BYTES (>= 1)."""
    fit = LOWDIM_CHUNK_BYTES // (max(1, math.prod(tail)) * 4)
    return 1 << max(0, fit.bit_length() - 1)


def _is_zip_target(path: Path) -> bool:
    return path.name.lower().endswith(".zip")


def _check_key(key: Any, file: str) -> str:
    if not isinstance(key, str) or not key or "/" in key or "\\" in key or key.startswith(".") \
            or key.startswith("__"):
        raise MirrorgenError(f"invalid array name {key!r}: a data key must be a non-empty name "
                             "without '/' that does not start with '.' or '__'", file=file,
                             hint="rename it with key_map")
    return key


class _Spec:
    """What the first episode fixed for one key."""

    __slots__ = ("key", "image", "tail_shape", "chunk_rows", "array", "pending", "pending_rows",
                 "flushed_rows")

    def __init__(self, key: str, image: bool, tail_shape: tuple[int, ...], chunk_rows: int, array):
        self.key = key
        self.image = image
        self.tail_shape = tail_shape
        self.chunk_rows = chunk_rows
        self.array = array
        self.pending: list[np.ndarray] = []
        self.pending_rows = 0
        self.flushed_rows = 0

    def describe(self) -> str:
        shape = ", ".join(["T", *map(str, self.tail_shape)])
        return f"{'uint8 image' if self.image else 'float32'} ({shape})"


class ZarrEpisodeWriter(AtomicWriter):
    """Append episodes to a new ReplayBuffer-layout zarr v2 store; see the module docstring.

    ``target_path``: directory store (``*.zarr``) or, if the name ends in ``.zip``, a zip store.
    ``overwrite``: replace an existing target (only once the new store is complete).
    ``image_codec``: ``"blosc"`` (lossless, default) or ``"jpeg2k"`` (lossy, needs imagecodecs).
    ``key_map``: optional ``{incoming key: stored key}``; a value of ``None`` drops that key;
    keys not in the map are stored under their own name.
    ``attrs``: JSON-serialisable provenance stored as root attribute ``mirrorgen``.

    Use it as a context manager: the store is finalised (``meta/*`` written, renamed into
    place) when the block exits cleanly, and discarded if it raises. Without ``with``, call
    :meth:`close` (or :meth:`abort`).
    """

    def __init__(self, target_path: str | os.PathLike, *, overwrite: bool = False,
                 image_codec: str = "blosc", key_map: Mapping[str, str | None] | None = None,
                 attrs: Mapping[str, Any] | None = None):
        self.path = Path(target_path)
        self._file = str(self.path)
        if image_codec not in IMAGE_CODECS:
            raise MirrorgenError(f"unknown image codec {image_codec!r}", file=self._file,
                                 hint=f"choose one of {', '.join(IMAGE_CODECS)}")
        self.image_codec = image_codec
        self._image_compressor = _jpeg2k_codec() if image_codec == "jpeg2k" else _image_blosc()
        self._key_map = dict(key_map or {})
        for dst in self._key_map.values():
            if dst is not None:
                _check_key(dst, self._file)
        try:
            attrs_json = json.loads(json.dumps(dict(attrs or {}), allow_nan=False))
        except (TypeError, ValueError) as exc:
            raise MirrorgenError(f"attrs are not plain JSON ({exc})", file=self._file,
                                 hint="pass only str, int, float, bool, None, lists and dicts") from exc
        self.zip = _is_zip_target(self.path)
        if self.zip and self.path.is_dir():
            raise MirrorgenError("a zip store was asked for but the target is a directory",
                                 file=self._file, hint="remove it or choose another name")

        self._specs: dict[str, _Spec] = {}
        self._ends: list[int] = []
        self._mirrored: list[bool] = []
        self._sources: list[str] = []
        self._closed = False
        self._stack = contextlib.ExitStack()
        try:
            out = self._stack.enter_context(
                atomic_output(self.path, overwrite=overwrite, directory=not self.zip))
            if self.zip:
                self._zip_tmp = out
                self._dir = Path(tempfile.mkdtemp(
                    prefix=f".{self.path.name}{TMP_MARK}{os.getpid()}-stage-", dir=out.parent))
                self._stack.callback(shutil.rmtree, self._dir, True)
            else:
                self._dir = out
            self._root = zarr.open_group(str(self._dir), mode="w", zarr_format=2)
            self._root.attrs["mirrorgen"] = attrs_json
            self._data = self._root.require_group("data")
            self._meta = self._root.require_group("meta")
        except BaseException as exc:
            self._unwind(exc)
            raise

    @property
    def n_episodes(self) -> int:
        return len(self._ends)

    @property
    def n_steps(self) -> int:
        return self._ends[-1] if self._ends else 0

    def set_provenance(self, attrs: Mapping[str, Any]) -> None:
        """Replace the root attribute ``mirrorgen`` (e.g. once the source digest is known)."""
        try:
            self._root.attrs["mirrorgen"] = json.loads(json.dumps(dict(attrs), allow_nan=False))
        except (TypeError, ValueError) as exc:
            raise MirrorgenError(f"attrs are not plain JSON ({exc})", file=self._file) from exc

    # -- writing ---------------------------------------------------------------------------
    def add_episode(self, arrays: Mapping[str, np.ndarray], *, mirrored: bool, source: str) -> None:
        """Append one episode: ``{key: (T, ...) array}``, all with the same length ``T``.

        The first episode fixes the keys, image/low-dim kind and per-step shapes; a later
        episode that differs is rejected with a :class:`MirrorgenError` naming the key, and
        nothing of it is written (the writer stays usable).
        """
        if self._closed:
            raise MirrorgenError("the zarr writer is already closed", file=self._file)
        if not isinstance(source, str):
            raise MirrorgenError(f"episode source must be a str (got {type(source).__name__})",
                                 file=self._file)
        if not isinstance(mirrored, (bool, np.bool_)):
            raise MirrorgenError(f"mirrored must be a bool (got {type(mirrored).__name__})",
                                 file=self._file, demo=source)
        prepared = self._prepare(arrays, source)
        if not self._specs:
            self._create_arrays(prepared)
        else:
            self._check_against_first(prepared, source)
        length = next(iter(prepared.values()))[1].shape[0]
        for key in sorted(prepared):
            self._append(self._specs[key], prepared[key][1])
        self._ends.append(self.n_steps + length)
        self._mirrored.append(bool(mirrored))
        self._sources.append(source)

    def _prepare(self, arrays: Mapping[str, np.ndarray], source: str) -> dict[str, tuple[bool, np.ndarray]]:
        if not arrays:
            raise MirrorgenError("episode has no arrays", file=self._file, demo=source)
        out: dict[str, tuple[bool, np.ndarray]] = {}
        origin: dict[str, str] = {}
        length = None
        for in_key, value in arrays.items():
            key = self._key_map.get(in_key, in_key)
            if key is None:
                continue
            _check_key(key, self._file)
            if key in out:
                raise MirrorgenError(f"keys {origin[key]!r} and {in_key!r} both map to {key!r}",
                                     file=self._file, demo=source, key=key)
            arr = np.asarray(value)
            if arr.ndim < 1:
                raise MirrorgenError("array is a scalar; expected (T, ...) with time first",
                                     file=self._file, demo=source, key=key)
            image = arr.dtype == np.uint8 and arr.ndim == 4
            if not image:
                if arr.dtype.kind not in "biuf":
                    raise MirrorgenError(f"unsupported dtype {arr.dtype}; expected numbers or "
                                         "uint8 images (T, H, W, C)",
                                         file=self._file, demo=source, key=key)
                arr = arr.astype(np.float32, copy=False)
            if length is None:
                length = arr.shape[0]
            elif arr.shape[0] != length:
                first = next(iter(out))
                raise MirrorgenError(f"has {arr.shape[0]} steps but {first!r} has {length}; all "
                                     "arrays of an episode need the same length",
                                     file=self._file, demo=source, key=key)
            out[key] = (bool(image), np.ascontiguousarray(arr))
            origin[key] = in_key
        if not out:
            raise MirrorgenError("key_map dropped every array of the episode",
                                 file=self._file, demo=source)
        if length == 0:
            raise MirrorgenError("episode has no steps", file=self._file, demo=source)
        return out

    def _check_against_first(self, prepared: dict[str, tuple[bool, np.ndarray]], source: str) -> None:
        missing = sorted(set(self._specs) - set(prepared))
        if missing:
            raise MirrorgenError("array missing from this episode (the first episode had it)",
                                 file=self._file, demo=source, key=missing[0])
        extra = sorted(set(prepared) - set(self._specs))
        if extra:
            raise MirrorgenError("array not in the first episode; every episode needs the same keys",
                                 file=self._file, demo=source, key=extra[0])
        for key, (image, arr) in prepared.items():
            spec = self._specs[key]
            if image != spec.image or arr.shape[1:] != spec.tail_shape:
                got = f"{'uint8 image' if image else 'float32'} {arr.shape}"
                raise MirrorgenError(f"is {got} but earlier episodes store {spec.describe()}",
                                     file=self._file, demo=source, key=key)

    def _create_arrays(self, prepared: dict[str, tuple[bool, np.ndarray]]) -> None:
        for key in sorted(prepared):
            image, arr = prepared[key]
            tail = tuple(int(n) for n in arr.shape[1:])
            if image:
                rows, compressor, dtype = 1, self._image_compressor, np.uint8
            else:
                rows, compressor, dtype = _lowdim_chunk_rows(tail), _lowdim_blosc(), np.float32
            array = self._data.create_array(
                key, shape=(0, *tail), chunks=(rows, *tail), dtype=dtype, compressors=compressor,
                filters=None, fill_value=0, order="C", config={"write_empty_chunks": True})
            self._specs[key] = _Spec(key, image, tail, rows, array)

    def _append(self, spec: _Spec, arr: np.ndarray) -> None:
        if spec.image:
            start = spec.flushed_rows
            spec.array.resize((start + arr.shape[0], *spec.tail_shape))
            spec.array[start:] = arr
            spec.flushed_rows += arr.shape[0]
            return
        spec.pending.append(arr)
        spec.pending_rows += arr.shape[0]
        if spec.pending_rows >= spec.chunk_rows:
            self._flush(spec, final=False)

    def _flush(self, spec: _Spec, *, final: bool) -> None:
        """Write buffered low-dim rows: whole chunks only, or everything when ``final``."""
        if not spec.pending:
            return
        rows = np.concatenate(spec.pending, axis=0) if len(spec.pending) > 1 else spec.pending[0]
        n = rows.shape[0] if final else (rows.shape[0] // spec.chunk_rows) * spec.chunk_rows
        if n == 0:
            return
        start = spec.flushed_rows
        spec.array.resize((start + n, *spec.tail_shape))
        spec.array[start:start + n] = rows[:n]
        spec.flushed_rows += n
        rest = rows[n:]
        spec.pending = [rest] if rest.shape[0] else []
        spec.pending_rows = rest.shape[0]

    # -- finishing -------------------------------------------------------------------------
    def _finish(self) -> None:
        """Write ``meta/*`` and pack the zip if asked for (:meth:`close` moves the store into place)."""
        for spec in self._specs.values():
            self._flush(spec, final=True)
        n = len(self._ends)
        self._meta_array("episode_ends", np.asarray(self._ends, dtype=np.int64))
        self._meta_array("episode_mirrored", np.asarray(self._mirrored, dtype=bool))
        width = max([1, *map(len, self._sources)])
        self._meta_array("episode_source", np.asarray(self._sources, dtype=f"<U{width}").reshape(n))
        if self.zip:
            _zip_directory(self._dir, self._zip_tmp)
        else:
            os.chmod(self._dir, 0o777 & ~current_umask())  # mkdtemp made it private

    def _abort_error(self) -> MirrorgenError:
        return MirrorgenError("zarr store aborted", file=self._file)

    def _meta_array(self, name: str, values: np.ndarray) -> None:
        array = self._meta.create_array(
            name, shape=values.shape, chunks=(max(1, values.shape[0]),), dtype=values.dtype,
            compressors=None, filters=None, order="C", config={"write_empty_chunks": True})
        if values.shape[0]:
            array[:] = values


def _zip_directory(src: Path, dest: Path) -> None:
    """Pack a directory store into a reproducible, uncompressed zip (zarr ZipStore layout)."""
    files = sorted(p.relative_to(src).as_posix() for p in src.rglob("*") if p.is_file())
    with zipfile.ZipFile(dest, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name in files:
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE_TIME)
            info.compress_type = zipfile.ZIP_STORED
            info.external_attr = 0o644 << 16
            info.create_system = 3  # unix, whatever the writing platform
            path = src / name
            info.file_size = path.stat().st_size
            with path.open("rb") as fin, zf.open(info, mode="w") as fout:
                shutil.copyfileobj(fin, fout, 1 << 20)


# -- reading (tests and tools) ---------------------------------------------------------------
class _StoreView:
    """A store opened with zarr 3 for reading, plus its raw ``.zarray`` documents.

    Arrays are listed from the raw metadata and opened one at a time: zarr 3's
    ``Group.array_keys()`` opens all members concurrently, and one undecodable member then
    leaves the others' failures as "Task exception was never retrieved" noise.
    """

    def __init__(self, path: Path):
        self.path = path
        self.zarrays: dict[str, dict] = {}
        if path.is_file():
            with zipfile.ZipFile(path) as zf:
                for name in zf.namelist():
                    if name.endswith("/.zarray") and name.count("/") == 2:
                        self.zarrays[name[: -len("/.zarray")]] = json.loads(zf.read(name))
        else:
            for group in ("data", "meta"):
                with contextlib.suppress(FileNotFoundError, NotADirectoryError):
                    for entry in sorted(os.listdir(path / group)):
                        doc = path / group / entry / ".zarray"
                        if doc.is_file():
                            self.zarrays[f"{group}/{entry}"] = json.loads(doc.read_text())
        self.store = (zarr.storage.ZipStore(path, mode="r") if path.is_file()
                      else zarr.storage.LocalStore(path, read_only=True))
        self.root = zarr.open_group(self.store, mode="r", zarr_format=2, use_consolidated=False)

    def keys(self, group: str) -> list[str]:
        return sorted(k.split("/", 1)[1] for k in self.zarrays if k.startswith(group + "/"))

    def array(self, name: str) -> Any:
        compressor = self.zarrays.get(name, {}).get("compressor") or {}
        codec_id = compressor.get("id")
        if codec_id:
            try:
                numcodecs.get_codec({"id": codec_id})
            except ValueError as exc:  # numcodecs' UnknownCodecError
                hint = ("pip install imagecodecs" if codec_id.startswith("imagecodecs_")
                        else f"install the package that provides numcodecs codec {codec_id!r}")
                raise MirrorgenError(f"array uses codec {codec_id!r}, which is not installed",
                                     file=str(self.path), key=name, hint=hint) from exc
            except Exception:  # known codec that needs more than its id to build: fine
                pass
        return self.root[name]


@contextlib.contextmanager
def _open_store(store_path: str | os.PathLike) -> Iterator[_StoreView]:
    path = Path(store_path)
    if not path.exists():
        raise MirrorgenError("no such zarr store", file=str(path))
    _register_jpeg2k_for_reading()
    try:
        view = _StoreView(path)
        if "meta/episode_ends" not in view.zarrays:
            raise MirrorgenError("not a ReplayBuffer store: meta/episode_ends is missing", file=str(path))
    except MirrorgenError:
        raise
    except Exception as exc:  # zarr / zipfile raise several types for "not a store"
        raise MirrorgenError(f"not a zarr v2 store ({type(exc).__name__}: {exc})", file=str(path)) from exc
    try:
        yield view
    finally:
        view.store.close()


def read_episode(store_path: str | os.PathLike, i: int) -> dict[str, np.ndarray]:
    """Return ``{key: data/<key>[start:end]}`` of episode ``i`` (negative counts from the end)."""
    with _open_store(store_path) as view:
        ends = np.asarray(view.array("meta/episode_ends")[:], dtype=np.int64)
        n = ends.shape[0]
        if not -n <= i < n:
            raise MirrorgenError(f"episode {i} out of range: the store has {n} episodes",
                                 file=str(store_path))
        i %= n
        start = int(ends[i - 1]) if i else 0
        end = int(ends[i])
        return {key: view.array(f"data/{key}")[start:end] for key in view.keys("data")}


def store_summary(path: str | os.PathLike) -> dict:
    """Counts, per-array shape/dtype/chunks/compressor and provenance of a store (JSON-ready)."""
    with _open_store(path) as view:
        ends = np.asarray(view.array("meta/episode_ends")[:], dtype=np.int64)
        lengths = np.diff(ends, prepend=0)
        meta_keys = view.keys("meta")
        mirrored = (np.asarray(view.array("meta/episode_mirrored")[:], dtype=bool)
                    if "episode_mirrored" in meta_keys else np.zeros(len(ends), dtype=bool))
        sources = ([str(s) for s in view.array("meta/episode_source")[:]]
                   if "episode_source" in meta_keys else [])
        arrays = {}
        for key in view.keys("data"):
            raw = view.zarrays[f"data/{key}"]
            view.array(f"data/{key}")  # fails clearly if its codec is missing
            arrays[key] = {
                "shape": list(raw["shape"]),
                "dtype": np.dtype(raw["dtype"]).str,
                "chunks": list(raw["chunks"]),
                "compressor": raw.get("compressor"),  # as recorded, not the codec's defaults
            }
        return {
            "path": str(path),
            "store": "zip" if Path(path).is_file() else "directory",
            "zarr_format": 2,
            "n_episodes": int(len(ends)),
            "n_steps": int(ends[-1]) if len(ends) else 0,
            "n_mirrored": int(mirrored.sum()),
            "n_sources": len(set(sources)),
            "episode_length": ({"min": int(lengths.min()), "max": int(lengths.max()),
                                "mean": float(lengths.mean())} if len(ends) else None),
            "arrays": arrays,
            "meta": meta_keys,
            "attrs": dict(view.root.attrs).get("mirrorgen"),
        }
