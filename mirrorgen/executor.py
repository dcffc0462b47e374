"""Where per-demo work runs: in this process, in local worker processes, or (later) on Ray.

Both `mirror` and `validate --replay` have the same shape: a per-worker setup that is costly
(open the input, plan the mirror, build a robosuite env) and then many independent per-demo
tasks whose results must come back *in input order* so the output file is byte-identical
whatever runs them. :func:`ordered_map` is that shape, once.

``init(*init_args)`` runs once per worker and returns a state object; ``task(state, item)``
runs per item; ``close(state)`` (optional) runs when the worker is done. All three must be
module-level functions (they are pickled by reference for spawned workers). At most
``2 x workers`` items are in flight, so memory stays bounded by a few demos.
"""
from __future__ import annotations

import multiprocessing as mp
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterable, Iterator, Sequence

EXECUTORS = ("local",)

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


def ordered_map(init: Callable, init_args: tuple, task: Callable, items: Iterable, *, workers: int = 1,
                close: Callable | None = None, executor: str = "local") -> Iterator[Any]:
    """Yield ``task(state, item)`` for every item, in the order of ``items``."""
    if executor not in EXECUTORS:
        from mirrorgen.errors import UsageError

        raise UsageError(f"--executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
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
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_local_init,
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


def chunks(items: Sequence, size: int) -> list[list]:
    return [list(items[i:i + size]) for i in range(0, len(items), max(1, size))]
