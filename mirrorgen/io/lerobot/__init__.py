"""LeRobot datasets written by ``mirror --lerobot`` and ``merge --lerobot`` (pyarrow parquet and
PyAV video; lerobot itself is never imported):

* :mod:`~mirrorgen.io.lerobot.features`: which keys become which LeRobot features (the plan);
* :mod:`~mirrorgen.io.lerobot.stats`: per-episode and dataset statistics;
* :mod:`~mirrorgen.io.lerobot.video`: MP4 encoding, in worker processes;
* :mod:`~mirrorgen.io.lerobot.store`: the dataset on disk (v3.0 or v2.1 layout), written atomically.
"""
