"""Time and peak memory of one command, run in a fresh process.

Peak memory is measured two ways: ``maxrss_mb``, the largest resident set of any single
process of the run (the rusage of its reaped children, taken by a small launcher process,
``python -m bench.measure``: it covers the command and every descendant it reaped, e.g.
``--workers`` children; Linux carries a process's pre-exec peak over exec, so the command must
not be forked straight from the large benchmark process), and ``tree_rss_mb``, the largest sum of the resident sets of the
command and its live descendants, sampled every 20 ms from /proc (what the machine must hold).
"""
from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def _children(pid: int) -> list[int]:
    out = []
    try:
        tasks = list(Path(f"/proc/{pid}/task").glob("*"))
    except OSError:  # the process ended while it was being sampled
        return out
    for task in tasks:
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def tree_rss_kb(pid: int) -> int:
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        total += _rss_kb(p)
        todo += _children(p)
    return total


def run(cmd: list[str], *, env: dict | None = None, cwd: str | None = None) -> dict:
    """``{"seconds", "seconds_with_launcher", "cpu_seconds", "maxrss_mb", "tree_rss_mb", "returncode", "stdout",
    "stderr"}``; raises on failure. ``seconds`` is the command's wall time as the launcher saw it
    (``seconds_with_launcher`` adds the launcher's start-up, about 50 ms here); ``cpu_seconds`` is
    user + system time of the process and the children it waited for."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err, \
            tempfile.NamedTemporaryFile("r", suffix=".rusage") as ru:
        t0 = time.perf_counter()
        p = subprocess.Popen([sys.executable, "-m", "bench.measure", ru.name, *cmd], stdout=out, stderr=err,
                             env=env, cwd=cwd)
        peak = [0]
        done = threading.Event()

        def sample():
            while not done.wait(0.02):
                peak[0] = max(peak[0], tree_rss_kb(p.pid))

        th = threading.Thread(target=sample, daemon=True)
        th.start()
        _, status, usage = os.wait4(p.pid, 0)
        outer = time.perf_counter() - t0
        maxrss, seconds = (ru.read().split() + ["0", repr(outer)])[:2]
        maxrss_kb, seconds = int(maxrss), float(seconds)
        done.set()
        th.join()
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read().decode(errors="replace"), err.read().decode(errors="replace")
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode}:\n{stderr[-2000:]}")
    return {"seconds": seconds, "seconds_with_launcher": outer, "cpu_seconds": usage.ru_utime + usage.ru_stime,
            "maxrss_mb": maxrss_kb / 1024, "tree_rss_mb": peak[0] / 1024, "returncode": p.returncode, "stdout": stdout, "stderr": stderr}


def _launch(argv: list[str]) -> int:
    """``python -m bench.measure RUSAGE_FILE CMD...``: run CMD, write its peak RSS (KiB) and its
    wall time (seconds, from just before the fork to its exit: the launcher's own start-up is
    not the command's)."""
    t0 = time.perf_counter()
    rc = subprocess.call(argv[1:])
    seconds = time.perf_counter() - t0
    Path(argv[0]).write_text(f"{resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss} {seconds!r}")
    return rc


if __name__ == "__main__":
    raise SystemExit(_launch(sys.argv[1:]))
