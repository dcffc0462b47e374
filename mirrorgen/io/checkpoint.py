"""Checkpoints that let an interrupted `validate --replay` continue (``--resume``).

While a replay runs, every finished demo is recorded in a hidden directory beside the run's
primary output (KEPT, else the report)::

    .<name>.mirrorgen-checkpoint/
        lock             flock(2)ed by the live run: a second run on the same output fails at once
        meta.json        what the results depend on: inputs' digests, settings, the task list
        results.jsonl    one JSON record per finished task, appended and fsync'd in task order
        arrays/<i>.hdf5  a kept demo's replayed arrays, exactly as they go into KEPT

A record is appended only after its sidecar is durable (temporary, fsync, rename, fsync of the
directory), so every record names complete arrays; a last line cut short by a kill (no newline)
is dropped on resume. Kept demos are stored rather than re-replayed on resume because they are
usually most of the demos and their replay (with ``--render`` also the rendering) is the whole
cost of a run, while writing what KEPT receives anyway costs milliseconds per demo (the
checkpoint holds about KEPT's size again until the run completes; images gzip level 1).

Resuming is refused (:class:`~mirrorgen.errors.UsageError`) when anything in ``meta.json``
differs: a changed input (BLAKE2b of its bytes), settings, demo selection or versions. The
directory is not a temporary of :mod:`mirrorgen.io.atomic` (its name has no ``TMP_MARK``): a
kill leaves it on purpose, the next run resumes it (``--resume``) or discards it, and a
successful run removes it. Pure I/O: no simulator here.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from mirrorgen.errors import MirrorgenError, UsageError

log = logging.getLogger("mirrorgen")

CHECKPOINT_MARK = ".mirrorgen-checkpoint"
FORMAT = "mirrorgen-replay-checkpoint/1"
_RESULTS, _META, _ARRAYS, _LOCK = "results.jsonl", "meta.json", "arrays", "lock"

try:  # POSIX; elsewhere runs on one output are not kept apart
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None


def checkpoint_dir(primary: str | os.PathLike) -> Path:
    """The checkpoint directory of a run whose primary output is ``primary``."""
    primary = Path(primary)
    return primary.parent / f".{primary.name}{CHECKPOINT_MARK}"


def normalise(row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` as it reads back from the checkpoint (a JSON round trip), so fresh and resumed
    rows are the same values."""
    return json.loads(json.dumps(row, default=str))


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_tree(grp: h5py.Group, tree: Mapping[str, Any]) -> None:
    for key, value in tree.items():
        if isinstance(value, str):
            grp.attrs[key] = value
        elif isinstance(value, Mapping):
            _write_tree(grp.create_group(key, track_order=True), value)
        else:
            arr = np.asarray(value)
            if arr.ndim == 4 and arr.dtype == np.uint8:  # images (--render): lossless, fast
                grp.create_dataset(key, data=arr, chunks=(1,) + arr.shape[1:], compression="gzip",
                                   compression_opts=1)
            else:
                grp.create_dataset(key, data=arr)


def _read_tree(grp: h5py.Group) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, obj in grp.items():
        out[key] = _read_tree(obj) if isinstance(obj, h5py.Group) else obj[()]
    for key, value in grp.attrs.items():
        out[key] = value.decode() if isinstance(value, bytes) else str(value)
    return out


class Checkpoint:
    """One run's checkpoint; use :meth:`acquire` (a context manager holding the lock)."""

    def __init__(self, directory: Path, primary: Path):
        self.dir = directory
        self.primary = primary
        self.done: dict[int, dict[str, Any]] = {}
        self._lock_fd: int | None = None
        self._results = None
        self._tasks: list | None = None

    # -- lifetime --------------------------------------------------------------------------
    @classmethod
    @contextlib.contextmanager
    def acquire(cls, primary: str | os.PathLike) -> Iterator["Checkpoint"]:
        """Lock the checkpoint of ``primary`` (creating its directory); released on exit, the
        contents stay unless :meth:`remove` was called."""
        primary = Path(primary)
        ck = cls(checkpoint_dir(primary), primary)
        ck._lock()
        try:
            yield ck
        finally:
            ck.close()

    def _lock(self) -> None:
        parent = self.dir.parent
        if not parent.is_dir():
            raise MirrorgenError(f"output directory {parent} does not exist", file=str(self.primary))
        while True:
            try:
                self.dir.mkdir(exist_ok=True)
                fd = os.open(self.dir / _LOCK, os.O_RDWR | os.O_CREAT, 0o644)
            except FileNotFoundError:
                continue  # the run that held it removed the directory just now
            except OSError as exc:
                raise MirrorgenError(f"cannot create the checkpoint {self.dir} ({exc.strerror})",
                                     file=str(self.primary)) from None
            if fcntl is None:
                break
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise MirrorgenError("another run is validating into this output (its checkpoint "
                                     f"{self.dir.name} is locked)", file=str(self.primary)) from None
            try:  # still the lock file at that path, not one a finished run has just removed?
                same = os.stat(self.dir / _LOCK).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self._lock_fd = fd

    def close(self) -> None:
        if self._results is not None:
            self._results.close()
            self._results = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def remove(self) -> None:
        """Delete the checkpoint (the run's outputs are published)."""
        if self._results is not None:
            self._results.close()
            self._results = None
        for name in (_RESULTS, _META):
            with contextlib.suppress(FileNotFoundError):
                (self.dir / name).unlink()
        shutil.rmtree(self.dir / _ARRAYS, ignore_errors=True)
        with contextlib.suppress(FileNotFoundError):
            (self.dir / _LOCK).unlink()
        shutil.rmtree(self.dir, ignore_errors=True)

    # -- starting ----------------------------------------------------------------------------
    def has_results(self) -> bool:
        p = self.dir / _RESULTS
        return p.exists() and p.stat().st_size > 0

    def start(self, meta: Mapping[str, Any]) -> None:
        """Begin afresh: discard whatever an earlier run left, record ``meta``."""
        for name in (_RESULTS, _META):
            with contextlib.suppress(FileNotFoundError):
                (self.dir / name).unlink()
        shutil.rmtree(self.dir / _ARRAYS, ignore_errors=True)
        (self.dir / _ARRAYS).mkdir()
        meta = dict(meta, format=FORMAT)
        tmp = self.dir / f".{_META}.tmp"
        tmp.write_text(json.dumps(meta, indent=1, default=str))
        _fsync_path(tmp)
        os.replace(tmp, self.dir / _META)
        self._tasks = meta.get("tasks")
        self._results = open(self.dir / _RESULTS, "ab")
        _fsync_path(self.dir)
        self.done = {}

    def resume(self, meta: Mapping[str, Any]) -> bool:
        """Load the finished tasks of an earlier run with the same ``meta``.

        Returns False when there is nothing usable to resume (no checkpoint, or one cut short
        before its meta was written): the caller then calls :meth:`start`. Raises
        :class:`UsageError` naming the first difference when the earlier run's meta differs."""
        try:
            old = json.loads((self.dir / _META).read_text())
        except (FileNotFoundError, ValueError):
            return False
        new = normalise(dict(meta, format=FORMAT))
        for key in sorted(set(old) | set(new)):
            if old.get(key) != new.get(key):
                raise UsageError(f"cannot resume: {_difference(key, old.get(key), new.get(key))}; "
                                 "run without --resume to start afresh", file=str(self.primary))
        self._tasks = new.get("tasks")
        path = self.dir / _RESULTS
        raw = path.read_bytes() if path.exists() else b""
        good = raw[: raw.rfind(b"\n") + 1]  # a last record without its newline was cut short
        if len(good) != len(raw):
            with open(path, "r+b") as f:
                f.truncate(len(good))
        self.done = {}
        for line in good.splitlines():
            try:
                rec = json.loads(line)
            except ValueError:  # damaged on disk: that task is simply replayed again
                continue
            if not isinstance(rec, dict):
                continue
            i = rec.get("i")
            if not isinstance(i, int) or self._tasks is None or not 0 <= i < len(self._tasks):
                continue
            if rec.get("task") != self._tasks[i]:
                continue
            if rec.get("arrays") and not self._sidecar(i).exists():
                continue
            self.done[i] = rec
        arrays = self.dir / _ARRAYS
        arrays.mkdir(exist_ok=True)
        for p in arrays.iterdir():  # sidecars of kills between writing them and their record
            if p.name.startswith(".") or not (p.stem.isdigit() and int(p.stem) in self.done
                                              and self.done[int(p.stem)].get("arrays")):
                p.unlink()
        self._results = open(path, "ab")
        return True

    # -- records -----------------------------------------------------------------------------
    def _sidecar(self, i: int) -> Path:
        return self.dir / _ARRAYS / f"{i}.hdf5"

    def add(self, i: int, row: Mapping[str, Any], arrays: Mapping[str, Any] | None) -> dict[str, Any]:
        """Record task ``i`` as done (its sidecar first, then its line); returns the row as a
        resumed run would read it."""
        row = normalise(row)
        if arrays is not None:
            path = self._sidecar(i)
            tmp = path.with_name(f".{path.name}.tmp")
            with h5py.File(tmp, "w", track_order=True) as f:
                _write_tree(f, arrays)
            _fsync_path(tmp)
            os.replace(tmp, path)
            _fsync_path(path.parent)
        rec = {"i": i, "task": self._tasks[i] if self._tasks else None, "arrays": arrays is not None, "row": row}
        self._results.write(json.dumps(rec, default=str).encode() + b"\n")
        self._results.flush()
        os.fsync(self._results.fileno())
        self.done[i] = rec
        return row

    def arrays(self, i: int) -> dict[str, Any]:
        """The kept arrays of task ``i``, as :meth:`add` got them (strings back as ``str``)."""
        with h5py.File(self._sidecar(i), "r") as f:
            return _read_tree(f)

    def mark_published(self, path: str | os.PathLike) -> None:
        """Record that ``path`` was published by this run (a resume need not write it again)."""
        st = os.stat(path)
        rec = {"published": str(Path(path).resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
               "ino": st.st_ino}
        self._results.write(json.dumps(rec).encode() + b"\n")
        self._results.flush()
        os.fsync(self._results.fileno())

    def published(self, path: str | os.PathLike) -> bool:
        """Whether ``path`` is still the file this checkpoint's run published."""
        try:
            st = os.stat(path)
            lines = (self.dir / _RESULTS).read_bytes().splitlines()
        except FileNotFoundError:
            return False
        want = {"published": str(Path(path).resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
                "ino": st.st_ino}
        for line in lines:
            with contextlib.suppress(ValueError):
                if json.loads(line) == want:
                    return True
        return False


def _difference(key: str, old: Any, new: Any) -> str:
    if key.endswith("_digest"):
        what = key[: -len("_digest")]
        return f"the {what} file changed since the interrupted run ({what} digest {old} then, {new} now)"
    if key == "tasks":
        return "the demos to replay differ from the interrupted run's (--limit, --baseline or the input's demos)"
    short = lambda v: json.dumps(v, default=str)[:80]  # noqa: E731
    return f"{key} differs from the interrupted run's ({short(old)} then, {short(new)} now)"
