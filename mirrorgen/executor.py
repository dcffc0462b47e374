"""Where per-demo work runs: in this process, in local worker processes, or on Ray.

Both `mirror` and `validate --replay` have the same shape: a per-worker setup that is costly
(open the input, plan the mirror, build a robosuite env) and then many independent per-demo
tasks whose results must come back *in input order* so the output file is byte-identical
whatever runs them. :func:`ordered_map` is that shape, once.

``init(*init_args)`` runs once per worker and returns a state object; ``task(state, item)``
runs per item; ``close(state)`` (optional) runs when the worker is done. All three must be
module-level functions (they are pickled by reference for spawned workers). At most
``2 x workers`` items are in flight, so memory stays bounded by a few demos.

``executor="ray"`` sends the items in chunks as Ray tasks (a local Ray instance with
``workers`` CPUs, or the cluster at ``ray_address``); each Ray worker process runs ``init``
once per run and keeps the state for every later chunk, and the results still come back in
input order. Items are small (demo names, paths): workers read their demos from the input
path themselves, so on a cluster that path must be on storage every node sees.
"""
from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import socket
import tempfile
import uuid
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterable, Iterator, Sequence

from mirrorgen.threads import single_blas_thread_defaults

EXECUTORS = ("local", "ray")
MAX_CHUNK = 16  #: demos per Ray task at most (results of one chunk travel together)

log = logging.getLogger("mirrorgen")

_STATE: dict[str, Any] = {}


def _local_init(init: Callable, init_args: tuple, close: Callable | None) -> None:
    _STATE.clear()
    _STATE.update(state=init(*init_args), close=close)
    if close is not None:
        import atexit

        atexit.register(_local_close)


def _local_close() -> None:
    close, state = _STATE.pop("close", None), _STATE.pop("state", None)
    if close is not None and state is not None:
        close(state)


def _local_task(task: Callable, item: Any) -> Any:
    return task(_STATE["state"], item)


def check_executor(executor: str, ray_address: str | None = None) -> None:
    from mirrorgen.errors import UsageError

    if executor not in EXECUTORS:
        raise UsageError(f"--executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if ray_address and executor != "ray":
        raise UsageError("--ray-address needs --executor ray")


def ordered_map(init: Callable, init_args: tuple, task: Callable, items: Iterable, *, workers: int = 1,
                close: Callable | None = None, executor: str = "local", ray_address: str | None = None,
                chunk_size: int | None = None, worker_env: dict[str, str] | None = None) -> Iterator[Any]:
    """Yield ``task(state, item)`` for every item, in the order of ``items``. ``worker_env``:
    environment variables local worker processes start with (this process's are restored)."""
    check_executor(executor, ray_address)
    if executor == "ray":
        yield from _ray_map(init, init_args, task, list(items), workers=workers, close=close,
                            address=ray_address, chunk_size=chunk_size)
        return
    if workers <= 1:
        state = init(*init_args)
        try:
            for item in items:
                yield task(state, item)
        finally:
            if close is not None:
                close(state)
        return
    # spawn: children inherit no HDF5 handles, MuJoCo/EGL contexts or locks from this process
    with _one_blas_thread_per_worker(), _environment(worker_env or {}), \
            ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_local_init,
                                initargs=(init, init_args, close)) as pool:
        pending: deque = deque()
        it = iter(items)
        for item in it:
            pending.append(pool.submit(_local_task, task, item))
            if len(pending) >= 2 * workers:
                break
        while pending:
            yield pending.popleft().result()
            nxt = next(it, _END)
            if nxt is not _END:
                pending.append(pool.submit(_local_task, task, nxt))


_END = object()


@contextlib.contextmanager
def _one_blas_thread_per_worker():
    """Workers inherit single-threaded BLAS (unless the user set it: :mod:`mirrorgen.threads`);
    each worker already has a core. Workers are spawned lazily, so the variables stay set while
    the pool lives."""
    set_here = single_blas_thread_defaults()
    try:
        yield
    finally:
        for k in set_here:
            os.environ.pop(k, None)


@contextlib.contextmanager
def _environment(values: dict[str, str]):
    """``values`` set in this process's environment while the pool lives (workers are spawned
    lazily, and inherit it), then restored."""
    before = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def chunks(items: Sequence, size: int) -> list[list]:
    return [list(items[i:i + size]) for i in range(0, len(items), max(1, size))]


def default_chunk_size(n_items: int, workers: int) -> int:
    """About four chunks per worker (a slow chunk at the end costs little), at most MAX_CHUNK
    items (one chunk's results are held together in Ray's object store)."""
    return max(1, min(MAX_CHUNK, -(-n_items // (4 * max(1, workers)))))


# -- Ray ---------------------------------------------------------------------------------------
RAY_MISSING = "--executor ray needs Ray: pip install 'mirrorgen[ray]'"
#: per Ray worker process: run key -> (state, close). One run at a time is kept; a new run's
#: first chunk closes the previous state (an open file or a robosuite env).
_RAY_STATES: dict[str, tuple[Any, Callable | None]] = {}
_RAY_ATEXIT: list[bool] = []


def _import_ray():
    try:
        import ray
    except ImportError:
        from mirrorgen.errors import UsageError

        raise UsageError(RAY_MISSING) from None
    return ray


def _probe_address(address: str, timeout: float = 5.0) -> None:
    """Fail in seconds, not minutes, when nothing listens at ``address`` (Ray itself retries
    an unreachable head for a long time)."""
    from mirrorgen.errors import MirrorgenError, UsageError

    if address in ("auto", "local"):
        return
    hostport = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = hostport.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--ray-address must be auto, HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise MirrorgenError(f"--ray-address {address}: no Ray head answers there "
                             f"({exc.strerror or type(exc).__name__})",
                             hint="start one with `ray start --head`, or check the host and port") from None


def _ray_connect(ray, address: str | None, workers: int) -> bool:
    """Connect (``address``) or start a local instance with ``workers`` CPUs; True if this call
    started or connected the Ray session (and so must shut it down). A Ray session the caller
    already has (a notebook, a test) is used as it is and left running."""
    from mirrorgen.errors import MirrorgenError

    address = None if address == "local" else address
    if address:
        _probe_address(address)
    if ray.is_initialized():
        return False
    quiet = dict(log_to_driver=log.isEnabledFor(logging.DEBUG), logging_level=logging.WARNING)
    try:
        if address and address.startswith("ray://"):  # Ray Client: the server side has its own settings
            with _connect_window(), _ray_core_stderr_to_debug():
                ray.init(address=address)
        elif address:
            with _connect_window(), _ray_core_stderr_to_debug():
                ray.init(address=address, include_dashboard=False, **quiet)
        else:  # "local": never RAY_ADDRESS from the environment; the CLI reads that into --ray-address
            ray.init(address="local", num_cpus=max(1, workers), include_dashboard=False, **quiet)
    except Exception as exc:  # ConnectionError, ValueError (a bad address, ray[client] missing), ...
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:300]
        raise MirrorgenError(f"cannot start or reach Ray ({'--ray-address ' + address if address else 'local'}): "
                             f"{first}", hint="is a Ray head running there (`ray start --head`), with this Ray version?"
                             if address else None) from None
    return True


@contextlib.contextmanager
def _connect_window(seconds: int = 10) -> Iterator[None]:
    """Something that accepts connections but is not a Ray head: give up after ``seconds``
    (Ray's own window is 20 s or more), unless the user set Ray's variable themselves."""
    name = "RAY_gcs_server_port_wait_time_s"
    if name in os.environ:
        yield
        return
    os.environ[name] = str(seconds)
    try:
        yield
    finally:
        os.environ.pop(name, None)


@contextlib.contextmanager
def _ray_core_stderr_to_debug() -> Iterator[None]:
    """Ray's C++ core prints a warning line per connection retry straight to file descriptor 2;
    while connecting, drop them (kept with -vv), so a failure stays one line."""
    if log.isEnabledFor(logging.DEBUG):
        yield
        return
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        try:
            os.dup2(tmp.fileno(), 2)
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def _ray_chunk(key: str, init: Callable, init_args: tuple, task: Callable, close: Callable | None,
               part: list, driver_version: str) -> list:
    """One Ray task: ``task`` over a chunk of items, with this worker process's state for the run."""
    from mirrorgen import __version__

    if __version__ != driver_version:
        from mirrorgen.errors import MirrorgenError

        raise MirrorgenError(f"mirrorgen {__version__} on Ray node {socket.gethostname()}, but the driver runs "
                             f"mirrorgen {driver_version}",
                             hint="install the same mirrorgen version on every node of the cluster")
    entry = _RAY_STATES.get(key)
    if entry is None:
        _ray_close_states()
        if not _RAY_ATEXIT:
            import atexit

            atexit.register(_ray_close_states)
            _RAY_ATEXIT.append(True)
        entry = _RAY_STATES[key] = (init(*init_args), close)
    return [task(entry[0], item) for item in part]


def _ray_close_states() -> None:
    for key in list(_RAY_STATES):
        state, close = _RAY_STATES.pop(key)
        if close is not None:
            try:
                close(state)
            except Exception:  # closing a file or an env of a finished run: nothing left to save
                pass


def _ray_result(ray, ref) -> list:
    """``ray.get``, with a failure inside a task re-raised as the task's own exception (a
    MirrorgenError stays the same one line) and Ray's own failures as one MirrorgenError line."""
    from mirrorgen.errors import MirrorgenError

    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, BaseException) and not isinstance(cause, ray.exceptions.RayError):
            if isinstance(cause, ModuleNotFoundError) and "mirrorgen" in str(cause):
                raise MirrorgenError(f"a Ray worker cannot import mirrorgen ({cause})",
                                     hint="install mirrorgen (same version) on every node of the cluster") from None
            raise cause from exc
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:300]
        raise MirrorgenError(f"a Ray task failed: {first}") from exc
    except ray.exceptions.RayError as exc:  # a worker or node died, the object was lost, ...
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:300]
        raise MirrorgenError(f"Ray failed ({type(exc).__name__}): {first}",
                             hint="see the Ray logs of the cluster (memory, a crashed worker)") from exc


def _ray_map(init: Callable, init_args: tuple, task: Callable, items: list, *, workers: int,
             close: Callable | None, address: str | None, chunk_size: int | None) -> Iterator[Any]:
    from mirrorgen import __version__

    ray = _import_ray()
    if not items:
        return
    started = _ray_connect(ray, address, workers)
    pending: deque = deque()
    try:
        size = chunk_size or default_chunk_size(len(items), workers)
        parts = chunks(items, size)
        log.debug("ray: %d items in %d chunks of <= %d, %d chunks in flight", len(items), len(parts), size,
                  2 * max(1, workers))
        remote = ray.remote(num_cpus=1)(_ray_chunk)
        # per run, so a worker never reuses the state (an open file, a plan) of an earlier run
        key = f"{init.__module__}.{init.__qualname__}:{uuid.uuid4().hex}"
        args_ref = ray.put(init_args)
        it = iter(parts)

        def submit(part: list) -> None:
            pending.append(remote.remote(key, init, args_ref, task, close, part, __version__))

        for part in it:
            submit(part)
            if len(pending) >= 2 * max(1, workers):
                break
        while pending:
            results = _ray_result(ray, pending[0])
            pending.popleft()
            nxt = next(it, _END)
            if nxt is not _END:
                submit(nxt)
            yield from results
    finally:
        for ref in pending:  # an error or an early stop: don't leave work running on the cluster
            try:
                ray.cancel(ref)
            except Exception:
                pass
        if started:
            ray.shutdown()
