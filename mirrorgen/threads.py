"""How many threads the numerical libraries under mirrorgen start.

numpy and scipy each bring an OpenBLAS that starts one thread per core when it loads, and
keeps them spinning between calls. mirrorgen's matrices are 3x3 to 7x7 (poses, Jacobians of
one arm), far below where BLAS threads pay, so its processes run them with one: the command
line, whose start-up then skips starting them, and every worker, where spinning threads slow
the other workers' cores (both measured in docs/performance.md). A value the user set in the
environment always wins.
"""
from __future__ import annotations

import os

#: read by OpenBLAS (numpy's and scipy's), OpenMP and MKL builds when they load
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_blas_thread_defaults() -> list[str]:
    """Set each of :data:`BLAS_THREAD_VARIABLES` the environment does not set to 1 (before
    numpy loads, or for the processes started from here); the names it set."""
    set_here = [k for k in BLAS_THREAD_VARIABLES if k not in os.environ]
    for k in set_here:
        os.environ[k] = "1"
    return set_here
