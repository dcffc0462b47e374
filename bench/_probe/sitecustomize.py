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
    def find_spec(self, name, path, target=None):
        if name != "robosuite":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        exec_module = spec.loader.exec_module

        def exec_and_wrap(module):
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
