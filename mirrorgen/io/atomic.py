"""Atomic output files: write beside the target, rename into place.

A crash, Ctrl-C or SIGKILL leaves either no output or a complete one. Temporary names start
with ``.<name>.mirrorgen-tmp-`` so they are hidden, recognisable and cleaned on the next run.
"""
from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Iterator

from mirrorgen.errors import MirrorgenError

TMP_MARK = ".mirrorgen-tmp-"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def clean_stale_temporaries(target: Path) -> None:
    """Remove temporaries of earlier, killed runs that targeted ``target``."""
    parent = target.parent if str(target.parent) else Path(".")
    prefix = f".{target.name}{TMP_MARK}"
    if not parent.is_dir():
        return
    _remove_dead_runs(parent, prefix)


def _remove_dead_runs(parent: Path, prefix: str, spare_own: bool = False) -> None:
    """Remove the entries of ``parent`` named ``prefix`` + a process ID + ..., unless that process
    still runs (with ``spare_own``, this one included: another of its runs may be using it)."""
    for entry in parent.iterdir():
        if entry.name.startswith(prefix):
            pid = entry.name[len(prefix):].split("-")[0]
            if pid.isdigit() and (_pid_alive(int(pid)) or (spare_own and int(pid) == os.getpid())):
                continue  # a live run is writing it
            _remove(entry)


#: the name of a :func:`scratch_directory` starts with this, then the owning process's ID
SCRATCH_MARK = "mirrorgen-scratch-"


@contextlib.contextmanager
def scratch_directory(parent: str | os.PathLike | None = None) -> Iterator[Path]:
    """A new private directory for a run's intermediate files (in ``parent``, by default the
    system's temporary directory, ``TMPDIR``), removed with everything in it when the run ends,
    however it ends. Those of killed runs are removed by the next run's call."""
    parent = Path(parent) if parent is not None else Path(tempfile.gettempdir())
    with contextlib.suppress(OSError):
        _remove_dead_runs(parent, SCRATCH_MARK, spare_own=True)
    try:
        path = Path(tempfile.mkdtemp(prefix=f"{SCRATCH_MARK}{os.getpid()}-", dir=parent))
    except OSError as exc:
        raise MirrorgenError(f"cannot create a scratch directory in {parent}: {exc.strerror or exc}",
                             hint="set TMPDIR to a writable directory") from None
    try:
        yield path
    finally:
        _remove(path)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def atomic_output(target: str | os.PathLike, *, overwrite: bool = False, directory: bool = False,
                  need_bytes: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it to ``target``.
    The writer creates the file at that path (it does not exist yet; see :func:`_fresh_name`).

    On any exception (including KeyboardInterrupt) the temporary is removed and the target
    is untouched. ``directory=True`` makes the temporary a directory (zarr stores).
    ``need_bytes`` (an estimate of the output's size) is checked against the free space first:
    HDF5 does not survive a full disk gracefully (the process can crash in h5py's cleanup).
    """
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise MirrorgenError(f"output directory {parent} does not exist", file=str(target))
    if target.exists() and not overwrite:
        raise MirrorgenError("output already exists", file=str(target), hint="pass --overwrite to replace it")
    clean_stale_temporaries(target)
    if need_bytes:
        free = _free_bytes(parent)
        if free is not None and free < need_bytes:
            raise MirrorgenError(f"no space left on device: {free / 1e6:.1f} MB free in {parent}, the output needs "
                                 f"about {need_bytes / 1e6:.1f} MB", file=str(target),
                                 hint="free some space or write somewhere else")
    prefix = f".{target.name}{TMP_MARK}{os.getpid()}-"
    if directory:
        tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    else:
        tmp = _fresh_name(prefix, parent)
    try:
        try:
            yield tmp
        except OSError as exc:
            if _no_space(exc) and (_about(exc, tmp) or _full(parent)):  # not another output's full disk
                raise MirrorgenError("no space left on device while writing the output", file=str(target),
                                     hint="free some space or write somewhere else") from None
            raise
        if not directory:
            if not tmp.exists():
                raise MirrorgenError("the output was not written (the writer created no file)", file=str(target))
            os.chmod(tmp, 0o666 & ~current_umask())
        _pause_before_publish(tmp)
        _publish(tmp, target, overwrite=overwrite, directory=directory)
    except BaseException:
        if directory:
            _remove_settled(tmp)
        else:
            _remove(tmp)
        raise


#: fault injection for tests: a path in this variable makes a run that has written its temporary
#: create that file and wait there to be killed (tests/test_faults.py kills it at a known point)
PAUSE_VARIABLE = "MIRRORGEN_PAUSE_BEFORE_PUBLISH"


def _pause_before_publish(tmp: Path) -> None:
    mark = os.environ.get(PAUSE_VARIABLE)
    if not mark:
        return
    Path(mark).write_text(str(tmp))
    while True:
        time.sleep(3600)


def _fresh_name(prefix: str, parent: Path) -> Path:
    """A unique temporary's name beside the target, left for the writer to create.

    ``mkstemp`` picks the name (and proves it free); the empty file is removed again because
    opening an existing file with truncation, as ``h5py.File(..., "w")`` does, makes ext4
    write the whole file back when it is closed (its ``auto_da_alloc`` safeguard for
    truncate-and-rewrite): 80-130 ms of a 0.34 GB output's ``close``, measured, where a file
    created fresh closes at once. The name carries this process's ID, and stale temporaries
    are only cleaned for dead processes, so nothing else takes it meanwhile."""
    fd, name = tempfile.mkstemp(prefix=prefix, dir=parent)
    os.close(fd)
    os.unlink(name)
    return Path(name)


def _remove_settled(path: Path, tries: int = 20, pause: float = 0.05) -> None:
    """Remove a temporary directory that late writes may re-create (zarr's I/O threads can still
    be finishing chunk writes when an error unwinds): remove until it stays gone."""
    for _ in range(tries):
        _remove(path)
        time.sleep(pause)
        if not path.exists():
            return


def _free_bytes(parent: Path) -> int | None:
    try:
        return shutil.disk_usage(parent).free
    except OSError:
        return None


def _no_space(exc: OSError) -> bool:
    return exc.errno in (errno.ENOSPC, errno.EDQUOT) or "No space left on device" in str(exc)


def _full(parent: Path) -> bool:
    free = _free_bytes(parent)
    return free is not None and free < (1 << 20)


def _about(exc: OSError, tmp: Path) -> bool:
    return str(tmp) in str(exc) or str(exc.filename or "").startswith(str(tmp))


def _appeared(target: Path) -> MirrorgenError:
    return MirrorgenError("output appeared while this run was writing it (another run?)",
                          file=str(target), hint="pass --overwrite to replace it")


def _publish(tmp: Path, target: Path, *, overwrite: bool, directory: bool) -> None:
    """Move the finished temporary to ``target``. Without ``overwrite`` this never replaces an
    output another run published meanwhile: exactly one of two concurrent runs succeeds."""
    if overwrite:
        if directory and (target.exists() or target.is_symlink()):
            # rename the old output aside first: a kill while it is being deleted must not leave
            # a half-deleted directory at the target (the aside is a temporary the next run cleans)
            aside = target.parent / f".{target.name}{TMP_MARK}{os.getpid()}-old"
            _remove(aside)
            os.rename(target, aside)
            os.replace(tmp, target)
            _remove(aside)
            return
        os.replace(tmp, target)
        return
    if target.exists() or target.is_symlink():
        raise _appeared(target)
    if directory:
        try:  # rename(2) refuses a non-empty directory; a race with an empty one is harmless
            os.rename(tmp, target)
        except OSError as exc:
            if exc.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
                raise _appeared(target) from None
            raise
        return
    try:
        os.link(tmp, target)  # atomic and exclusive: fails if target exists
    except FileExistsError:
        raise _appeared(target) from None
    except OSError as exc:  # no hard links on this filesystem
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK, errno.ENOSYS):
            raise
        if target.exists():
            raise _appeared(target) from None
        os.replace(tmp, target)
        return
    _remove(tmp)


class AtomicWriter:
    """A writer whose output appears whole or not at all: ``with`` publishes it (:meth:`close`)
    on success and discards it (:meth:`abort`) on an error. Subclasses keep their temporaries on
    ``self._stack`` (an ExitStack whose :func:`atomic_output` renames into place when it closes
    cleanly), set ``self._closed = False``, call :meth:`_unwind` when ``__init__`` fails, and
    define ``_finish()`` (write what is left) and ``_abort_error()``."""

    def _discard(self) -> None:
        """Close what :meth:`abort` must close before the temporaries go (nothing by default)."""

    def close(self) -> None:
        """Finish and publish the output (once); on a failure, discard it and raise."""
        if self._closed:
            return
        try:
            self._finish()
        except BaseException as exc:
            self.abort(exc)
            raise
        self._closed = True
        self._stack.close()

    def abort(self, exc: BaseException | None = None) -> None:
        """Discard everything written; the target is left as it was."""
        if self._closed:
            return
        self._closed = True
        self._discard()
        exc = exc if exc is not None else self._abort_error()
        # atomic_output removes its temporary when the exception is thrown into it.
        self._stack.__exit__(type(exc), exc, exc.__traceback__)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort(exc)

    def _unwind(self, exc: BaseException) -> None:
        """Undo a half-built writer: its temporaries go, nothing is published."""
        self._closed = True
        self._stack.__exit__(type(exc), exc, exc.__traceback__)


def same_path(a: Path, b: Path) -> bool:
    """Whether two paths name one file (the same path, or a hard or symbolic link to it)."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    with contextlib.suppress(OSError):
        return a.exists() and b.exists() and os.path.samefile(a, b)
    return False


def refuse_input_as_output(outputs, inputs) -> None:
    """A one-line error when an output (None entries skipped) is one of the inputs, or two
    outputs are one path: mirrorgen never writes to its inputs."""
    outs = [Path(o) for o in outputs if o is not None]
    ins = [Path(i) for i in inputs if i is not None]
    for k, target in enumerate(outs):
        if any(same_path(target, inp) for inp in ins):
            raise MirrorgenError("output is an input: mirrorgen never writes to its inputs", file=str(target))
        if any(same_path(target, other) for other in outs[:k]):
            raise MirrorgenError("two outputs are the same path", file=str(target))


def current_umask() -> int:
    """The process's umask (read without changing it for longer than the call)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask
