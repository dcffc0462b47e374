"""Files: reading robomimic datasets, writing HDF5 and zarr, atomic outputs, checkpoints.

Layer 3 (imports :mod:`mirrorgen.geometry`, :mod:`mirrorgen.scene` and itself; in practice
only the base modules):

* :mod:`~mirrorgen.io.dataset`: the input's schema, read lazily, and its shared checks;
* :mod:`~mirrorgen.io.hdf5`: copying and writing HDF5 groups, datasets and attributes;
* :mod:`~mirrorgen.io.zarr_store`: diffusion policy's ReplayBuffer layout in zarr;
* :mod:`mirrorgen.io.lerobot`: LeRobot datasets (parquet and MP4);
* :mod:`~mirrorgen.io.episode_stores`: the zarr store and the LeRobot dataset beside an HDF5 output;
* :mod:`~mirrorgen.io.robomimic_writer`: robomimic-format files written demo by demo;
* :mod:`~mirrorgen.io.atomic`: outputs that appear whole or not at all;
* :mod:`~mirrorgen.io.checkpoint`: ``validate --replay --resume`` checkpoints.
"""
