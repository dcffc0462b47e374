"""Atomic output files: write beside the target, rename into place.

A crash, Ctrl-C or SIGKILL leaves either no output or a complete one. Temporary names start
with ``.<name>.mirrorgen-tmp-`` so they are hidden, recognisable and cleaned on the next run.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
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
    for entry in parent.iterdir():
        if entry.name.startswith(prefix):
            pid = entry.name[len(prefix):].split("-")[0]
            if pid.isdigit() and _pid_alive(int(pid)):
                continue  # another live run is writing it
            _remove(entry)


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
def atomic_output(target: str | os.PathLike, *, overwrite: bool = False, directory: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it to ``target``.

    On any exception (including KeyboardInterrupt) the temporary is removed and the target
    is untouched. ``directory=True`` makes the temporary a directory (zarr stores).
    """
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise MirrorgenError(f"output directory {parent} does not exist", file=str(target))
    if target.exists() and not overwrite:
        raise MirrorgenError("output already exists", file=str(target), hint="pass --overwrite to replace it")
    clean_stale_temporaries(target)
    prefix = f".{target.name}{TMP_MARK}{os.getpid()}-"
    if directory:
        tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    else:
        fd, name = tempfile.mkstemp(prefix=prefix, dir=parent)
        os.close(fd)
        tmp = Path(name)
    try:
        yield tmp
        if target.exists() and not overwrite:
            raise MirrorgenError("output appeared while this run was writing it (another run?)",
                                 file=str(target), hint="pass --overwrite to replace it")
        if directory and target.exists():
            _remove(target)
        os.replace(tmp, target)
        if not directory:
            os.chmod(target, 0o666 & ~_umask())
    except BaseException:
        _remove(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
