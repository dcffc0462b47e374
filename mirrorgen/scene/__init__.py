"""The MuJoCo scene of a dataset's ``model_file``: what to mirror, and how.

Layer 2 (imports :mod:`mirrorgen.geometry` and itself; MuJoCo, never robosuite):

* :mod:`~mirrorgen.scene.model`: the kinematic model of ``model_file`` and :class:`SceneModel`
  (robot joints, free objects, fixed bodies, their symmetries);
* :mod:`~mirrorgen.scene.symmetry`: mirror symmetry of a set of geoms;
* :mod:`~mirrorgen.scene.states`: mirrored MuJoCo states and the mirrored ``model_file``;
* :mod:`~mirrorgen.scene.object_state`: ``obs/object`` layouts and their mirror;
* :mod:`~mirrorgen.scene.centring`: cameras from ``model_file``, projection, ``--centre``.
"""
