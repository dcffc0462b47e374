"""The LeRobot export against its floor, each run in a fresh process by :mod:`bench.run`.

``python -m bench.lerobot export SRC DIR``: every demo of SRC through mirrorgen's LeRobot
writer (``open_lerobot`` + ``add_demo``, the loop ``merge --lerobot`` runs), default settings.

``python -m bench.lerobot floor SRC DIR``: the least work any exporter must do for the same
dataset: read the same arrays with h5py, encode every camera's frames with the same PyAV
encoder and options (one stream per camera for the whole file, so no per-episode encoder
set-up and no joining), and write the same frame columns to one parquet file with the same
compression. No statistics, no episode metadata, no sim states.

The ratio export / floor is what the export's own bookkeeping costs (statistics, packet copy,
metadata, sim states); ``make bench`` reports it as ``lerobot``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np


def export(src: str, out: str) -> None:
    from mirrorgen.io import dataset
    from mirrorgen.io.lerobot.features import LeRobotSettings
    from mirrorgen.io.lerobot.store import open_lerobot

    with dataset.open_dataset(src) as f, open_lerobot(out, f, LeRobotSettings(), overwrite=False,
                                                      provenance={}) as writer:
        for name in dataset.demo_names(f):
            writer.add_demo(f["data"][name], mirrored=False, source=name)


def floor(src: str, out: str) -> None:
    import av
    import pyarrow as pa
    import pyarrow.parquet as pq

    from mirrorgen.io.lerobot.video import VideoSettings

    settings = VideoSettings()
    root = Path(out)
    root.mkdir()
    state_keys = ("obs/robot0_eef_pos", "obs/robot0_eef_quat", "obs/robot0_gripper_qpos")
    containers, writer, index = {}, None, 0
    with h5py.File(src, "r") as f:
        names = sorted(f["data"], key=lambda n: int(n.split("_")[1]))
        for ep, name in enumerate(names):
            g = f["data"][name]
            action = g["actions"][()].astype(np.float32)
            T = len(action)
            state = np.concatenate([g[k][()].reshape(T, -1) for k in state_keys], axis=1).astype(np.float32)
            for key in [k for k in g["obs"] if k.endswith("_image")]:
                frames = g["obs"][key][()]
                if key not in containers:
                    c = av.open(str(root / f"{key}.mp4"), "w", format="mp4")
                    s = c.add_stream(settings.encoder, rate=settings.fps, options=settings.options())
                    s.width, s.height, s.pix_fmt = frames.shape[2], frames.shape[1], settings.pix_fmt
                    containers[key] = (c, s)
                c, s = containers[key]
                for fr in frames:
                    for p in s.encode(av.VideoFrame.from_ndarray(fr, format="rgb24")):
                        c.mux(p)
            fi = np.arange(T, dtype=np.int64)
            table = pa.table({
                "action": pa.FixedSizeListArray.from_arrays(pa.array(action.reshape(-1)), action.shape[1]),
                "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.reshape(-1)), state.shape[1]),
                "timestamp": pa.array((fi / settings.fps).astype(np.float32)), "frame_index": pa.array(fi),
                "episode_index": pa.array(np.full(T, ep, np.int64)), "index": pa.array(index + fi),
                "task_index": pa.array(np.zeros(T, np.int64))})
            if writer is None:
                writer = pq.ParquetWriter(root / "data.parquet", table.schema, compression="snappy",
                                          use_dictionary=True)
            writer.write_table(table)
            index += T
    for c, s in containers.values():
        for p in s.encode():
            c.mux(p)
        c.close()
    writer.close()


if __name__ == "__main__":
    {"export": export, "floor": floor}[sys.argv[1]](*sys.argv[2:4])
