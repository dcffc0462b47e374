"""The `mirrorgen` command line (importable as ``mirrorgen.cli``)."""
