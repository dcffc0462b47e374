"""Simulator side of mirrorgen (importable as ``mirrorgen.validators``).

Everything that imports robosuite lives here: recording scripted demonstrations, replaying
mirrored ones. Install with ``pip install mirrorgen[sim]``.
"""
