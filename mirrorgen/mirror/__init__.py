"""The mirror of one demo: roles and their rules, the scene frames, the twin builder, workers.

Layer 4 (imports the base modules, :mod:`mirrorgen.geometry`, :mod:`mirrorgen.scene`,
:mod:`mirrorgen.io` and itself):

* :mod:`~mirrorgen.mirror.roles`: the role registry (each role, what it does, its rule);
* :mod:`~mirrorgen.mirror.rules`: the rule functions, one per role;
* :mod:`~mirrorgen.mirror.frames`: per-scene frames and the per-demo context rules read;
* :mod:`~mirrorgen.mirror.builder`: :class:`TwinBuilder`, which plans a file and mirrors demos;
* :mod:`~mirrorgen.mirror.workers`: demos mirrored (and written) in worker processes or Ray.
"""
