"""Load a mirrorgen LeRobot export with lerobot's own LeRobotDataset and report what it saw.

Not a test module: ``tests/test_lerobot.py`` runs it with the Python of a cached venv holding
lerobot (``tests/lerobot_venv.py``) as ``python lerobot_reader.py ROOT EXPECTED.npz OUT.npz``
and checks the results in the main venv. ``EXPECTED.npz`` holds, per episode, the HDF5 frames
of each camera (for lerobot's own statistics, computed here the way ``save_episode`` does);
``OUT.npz`` gets every frame lerobot returned, and a JSON report is printed on stdout.

The dataset is opened offline (``HF_HUB_OFFLINE=1``) from ``root=`` with the PyAV decoder
(``video_backend="pyav"``: torchcodec needs system FFmpeg libraries).
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import warnings
from pathlib import Path

os.environ["HF_HUB_OFFLINE"] = "1"
warnings.filterwarnings("ignore", message=".*video decoding and encoding capabilities of torchvision.*")

import numpy as np  # noqa: E402
import torch  # noqa: E402

import lerobot  # noqa: E402

from lerobot.datasets import compute_stats as CS  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

torch.set_num_threads(1)


def episode_rows(ds) -> list[dict]:
    """Each episode's metadata row with its frame range (v3.0 stores it; v2.1 readers compute it)."""
    if isinstance(ds.meta.episodes, dict):   # lerobot 0.3.x, v2.1: {index: row}, ranges in episode_data_index
        rows = [dict(ds.meta.episodes[i]) for i in sorted(ds.meta.episodes)]
        for row, a, b in zip(rows, ds.episode_data_index["from"].tolist(), ds.episode_data_index["to"].tolist()):
            row.update(dataset_from_index=a, dataset_to_index=b)
        return rows
    return [{k: (v.item() if isinstance(v, np.generic) else v) for k, v in dict(e).items()} for e in ds.meta.episodes]


def every_frame(ds) -> dict:
    """Every item of the dataset, stacked by key (images as uint8 HWC like the HDF5 frames)."""
    out: dict[str, list] = {}
    for i in range(len(ds)):
        item = ds[i]
        for key, value in item.items():
            if key == "task":
                out.setdefault("task", []).append(value)
            elif isinstance(value, torch.Tensor):
                if key in ds.meta.camera_keys:
                    value = (value.permute(1, 2, 0) * 255).round().clamp(0, 255).to(torch.uint8)
                out.setdefault(key, []).append(value.numpy())
    return {k: (np.stack(v) if k != "task" else np.asarray(v)) for k, v in out.items()}


def lerobot_stats(ds, frames: dict, expected) -> dict:
    """What lerobot's save_episode would have computed: compute_episode_stats per episode on the
    frames it would have had (images as PNG files of the HDF5 frames), aggregated episode by
    episode. Image std as lerobot computes it on uint8 (``std_uint8``) and on floats (``std``)."""
    features = ds.meta.features
    total = None
    rows = episode_rows(ds)
    starts = [e["dataset_from_index"] for e in rows]
    ends = [e["dataset_to_index"] for e in rows]
    with tempfile.TemporaryDirectory() as tmp:
        for ep, (a, b) in enumerate(zip(starts, ends)):
            data = {k: frames[k][a:b] for k in features
                    if features[k]["dtype"] not in ("video", "image") and k in frames}
            for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
                data[k] = data[k].reshape(-1)
            for key in ds.meta.camera_keys:
                data[key] = write_pngs(expected[f"{key}/{ep}"], Path(tmp) / f"{ep}-{key}")
            stats = CS.compute_episode_stats(data, features)
            for key in ds.meta.camera_keys:
                picked = expected[f"{key}/{ep}"][CS.sample_indices(b - a)].transpose(0, 3, 1, 2).astype(np.float64)
                true = CS.get_feature_stats(picked, (0, 2, 3), True)
                stats[key]["std_uint8"] = stats[key]["std"]
                stats[key]["std"] = np.squeeze(true["std"] / 255.0, axis=0)
            total = stats if total is None else aggregate(total, stats)
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in total.items()}


def aggregate(total: dict, stats: dict) -> dict:
    extra = {k: (total[k].pop("std_uint8"), stats[k].pop("std_uint8")) for k in total if "std_uint8" in total[k]}
    out = CS.aggregate_stats([total, stats])
    for k, (a, b) in extra.items():
        out[k]["std_uint8"] = CS.aggregate_stats([{k: {**total[k], "std": a}}, {k: {**stats[k], "std": b}}])[k]["std"]
    return out


def write_pngs(frames: np.ndarray, folder: Path) -> list[str]:
    from PIL import Image

    folder.mkdir(parents=True)
    paths = []
    for i, frame in enumerate(frames):
        path = folder / f"frame-{i:06d}.png"
        Image.fromarray(frame).save(path)
        paths.append(str(path))
    return paths


def windows(root: str) -> dict:
    """delta_timestamps: a past/future window on the state, the action chunk and each camera."""
    meta_ds = LeRobotDataset("mirrorgen/export", root=root, video_backend="pyav")
    fps = meta_ds.fps
    deltas = {"observation.state": [-1 / fps, 0.0], "action": [k / fps for k in range(4)]}
    for key in meta_ds.meta.camera_keys:
        deltas[key] = [-1 / fps, 0.0]
    ds = LeRobotDataset("mirrorgen/export", root=root, video_backend="pyav", delta_timestamps=deltas)
    probes = []
    rows = episode_rows(ds)
    first = rows[1]["dataset_from_index"]
    last = rows[0]["dataset_to_index"] - 1
    for idx in (0, last, first, first + 2):
        item = ds[idx]
        probes.append({"index": idx, "episode_index": int(item["episode_index"]),
                       "frame_index": int(item["frame_index"]),
                       **{f"{k}_is_pad": item[f"{k}_is_pad"].tolist() for k in deltas},
                       **{f"{k}_shape": list(item[k].shape) for k in deltas},
                       "action": item["action"].numpy().tolist(),
                       "observation.state": item["observation.state"].numpy().tolist(),
                       **{f"{k}_frames": (item[k] * 255).round().to(torch.uint8).numpy().tolist()
                          for k in ds.meta.camera_keys}})
    return {"deltas": deltas, "probes": probes}


def main(root: str, expected_path: str, out_path: str) -> None:
    ds = LeRobotDataset("mirrorgen/export", root=root, video_backend="pyav")
    expected = np.load(expected_path)
    frames = every_frame(ds)
    np.savez(out_path, **{k: v for k, v in frames.items() if k != "task"})
    episodes = episode_rows(ds)
    report = {
        "lerobot": lerobot.__version__ if hasattr(lerobot, "__version__") else None,
        "len": len(ds), "num_episodes": ds.num_episodes, "fps": ds.fps, "features": ds.meta.features,
        "camera_keys": ds.meta.camera_keys, "video_keys": ds.meta.video_keys, "robot_type": ds.meta.robot_type,
        "tasks": list(frames["task"]), "episodes": episodes,
        "meta_stats": {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in (ds.meta.stats or {}).items()},
        "lerobot_stats": lerobot_stats(ds, frames, expected),
        "windows": windows(root),
    }
    print(json.dumps(report, default=str))


if __name__ == "__main__":
    main(*sys.argv[1:4])
