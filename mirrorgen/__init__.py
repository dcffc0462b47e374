"""mirrorgen: offline mirroring of robot demonstration datasets.

The core (this package's top-level modules) is pure numpy/scipy geometry plus thin I/O
edges (HDF5, XML). Simulator code lives in :mod:`mirrorgen.validators`, the command line
in :mod:`mirrorgen.cli`.
"""
from mirrorgen._version import __version__

__all__ = ["__version__"]
