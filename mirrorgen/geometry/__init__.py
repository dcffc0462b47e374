"""The mirror as pure geometry: numpy in, numpy out, no files and no simulator.

Layer 1 (imports only :mod:`mirrorgen.errors` and itself):

* :mod:`~mirrorgen.geometry.rotations`: quaternion order (xyzw), rotation conversions, signs;
* :mod:`~mirrorgen.geometry.reflection`: the mirror plane ``P`` (``Plane``);
* :mod:`~mirrorgen.geometry.alignment`: the tool flip ``C`` and the alignment ``Q``;
* :mod:`~mirrorgen.geometry.poses`: mirrored poses ``X* = P X C``;
* :mod:`~mirrorgen.geometry.actions`: mirrored OSC actions (pose, position; delta, absolute);
* :mod:`~mirrorgen.geometry.joints`: joint mirror signs and the joint map;
* :mod:`~mirrorgen.geometry.recentre`: MirrorDuo's re-centred frame and ``RHO``;
* :mod:`~mirrorgen.geometry.controller_targets`: the target poses robosuite's OSC computes.
"""
