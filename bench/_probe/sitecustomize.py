"""Benchmark probe (on PYTHONPATH only while measuring): log each ``robosuite.make`` call.

Each call appends this process's pid to ``$MIRRORGEN_BENCH_MAKE_LOG``, so the benchmark can
count environments built per process (``validate --replay`` must build one per worker, not
one per demo). Spawned workers inherit PYTHONPATH and load this too.
"""
import importlib.abc
import importlib.util
import os
import sys

_LOG = os.environ.get("MIRRORGEN_BENCH_MAKE_LOG")


class _CountMake(importlib.abc.MetaPathFinder):
    """Wraps ``robosuite.make`` when robosuite is executed. Stays in place until then: a bare
    ``importlib.util.find_spec("robosuite")`` (the CLI checks robosuite is installed that way)
    asks for a spec without loading it."""

    def find_spec(self, name, path, target=None):
        if name != "robosuite":
            return None
        sys.meta_path.remove(self)
        try:
            spec = importlib.util.find_spec(name)
        finally:
            sys.meta_path.insert(0, self)
        exec_module = spec.loader.exec_module
        finder = self

        def exec_and_wrap(module):
            if finder in sys.meta_path:
                sys.meta_path.remove(finder)
            exec_module(module)
            make = module.make

            def counted_make(*args, **kwargs):
                with open(_LOG, "a") as f:
                    f.write(f"{os.getpid()}\n")
                return make(*args, **kwargs)

            module.make = counted_make

        spec.loader.exec_module = exec_and_wrap
        return spec


if _LOG:
    sys.meta_path.insert(0, _CountMake())
