"""The commands, one module each (the click wrappers in :mod:`mirrorgen.cli` are thin).

Layer 5 (imports every layer below, never :mod:`mirrorgen.cli` or
:mod:`mirrorgen.validators`):

* :mod:`~mirrorgen.commands.twin`: ``mirrorgen mirror``, the twin of a file;
* :mod:`~mirrorgen.commands.merge`: ``mirrorgen merge``, originals and twins in one file;
* :mod:`~mirrorgen.commands.inspect`: ``mirrorgen inspect``;
* :mod:`~mirrorgen.commands.validate`: ``mirrorgen validate`` without a simulator;
* :mod:`~mirrorgen.commands.preview`: ``mirrorgen preview``.
"""
