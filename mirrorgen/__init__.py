"""mirrorgen: offline mirroring of robot demonstration datasets.

The package is in layers, each importing only the ones below it (docs/architecture.md,
checked by tests/test_architecture.py): :mod:`mirrorgen.geometry` (pure numpy),
:mod:`mirrorgen.scene` (the MuJoCo scene of ``model_file``), :mod:`mirrorgen.io` (files),
:mod:`mirrorgen.mirror` (the mirror of one demo) and :mod:`mirrorgen.commands` (one module per
command), over the base modules here (errors, progress bars, config, executor). Simulator code
lives in :mod:`mirrorgen.validators`, the command line in :mod:`mirrorgen.cli`.
"""
from mirrorgen._version import __version__

__all__ = ["__version__"]
