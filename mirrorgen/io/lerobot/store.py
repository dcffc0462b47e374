"""Streaming writer of a LeRobot dataset (v3.0, or the per-episode v2.1 layout) from robomimic demos.

Originals and mirrored twins become one dataset that ``lerobot.datasets.lerobot_dataset.
LeRobotDataset(repo_id, root=DIR)`` loads, written with pyarrow and PyAV only (lerobot is never
imported: lerobot 0.6 needs Python >= 3.12, beside MimicGen's stack it cannot be installed).
The features are planned once from the file (:mod:`mirrorgen.io.lerobot.features`); statistics
follow lerobot's recipe (:mod:`mirrorgen.io.lerobot.stats`); videos are encoded per episode and
joined by packet copy (:mod:`mirrorgen.io.lerobot.video`).

v3.0 layout (lerobot 0.4's defaults: 1000 files per chunk, data files up to 100 MB, video files
up to 200 MB)::

    meta/info.json  meta/stats.json  meta/tasks.parquet
    meta/episodes/chunk-000/file-000.parquet   one row per episode (+ mirrored, source_demo)
    data/chunk-000/file-000.parquet            one row per frame
    videos/observation.images.<cam>/chunk-000/file-000.mp4
    sim/chunk-000/episode_000000.npz           MuJoCo states and model_file of each episode
    meta/mirrorgen.json                        provenance

v2.1 layout: one parquet and one MP4 per episode (``data/chunk-000/episode_000000.parquet``,
``videos/chunk-000/<key>/episode_000000.mp4``) and JSON-lines metadata (``meta/episodes.jsonl``,
``meta/episodes_stats.jsonl``, ``meta/tasks.jsonl``).

Guarantees, as for the zarr store: episodes stream in (memory holds at most ``2 x workers``
episodes' frames waiting for their videos), nothing time-dependent is written, and the
directory appears only complete: it is built in a hidden temporary beside the target and
renamed into place on a clean close (:func:`mirrorgen.io.atomic.atomic_output`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from mirrorgen.io.atomic import AtomicWriter, atomic_output, current_umask, refuse_input_as_output
from mirrorgen.errors import MirrorgenError
from mirrorgen.io.lerobot.features import LeRobotPlan
from mirrorgen.io.lerobot.stats import combine_stats, episode_stats, stats_json
from mirrorgen.io.lerobot.video import EncoderPool, VideoFile, video_info

__all__ = ["LeRobotWriter", "CHUNKS_SIZE", "DATA_FILE_MB", "VIDEO_FILE_MB"]

CHUNKS_SIZE = 1000
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
V30_DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V30_VIDEO = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
V30_EPISODES = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V21_DATA = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V21_VIDEO = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
SIM = "sim/chunk-{chunk:03d}/episode_{episode_index:06d}.npz"
#: episodes' metadata rows buffered before a parquet write (lerobot's metadata_buffer_size)
EPISODE_ROWS_PER_WRITE = 10


def _next_file(chunk: int, file: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


class _Rolling:
    """A sequence of chunk/file outputs: a new file when the next episode would pass the size cap."""

    def __init__(self, cap_mb: int):
        self.cap = cap_mb * 1024 * 1024
        self.chunk, self.file = 0, 0
        self.started = False

    def place(self, size_now: int, per_frame: float, frames: int) -> bool:
        """Move to the next file if needed; True when the episode opens a new file."""
        if not self.started:
            self.started = True
            return True
        if size_now + per_frame * frames >= self.cap:
            self.chunk, self.file = _next_file(self.chunk, self.file)
            return True
        return False


def _png(frame: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(frame[..., ::-1]))
    if not ok:
        raise MirrorgenError("PNG encoding failed")
    return buf.tobytes()


class LeRobotWriter(AtomicWriter):
    """Append episodes to a new LeRobot dataset directory; see the module docstring.

    Use it as a context manager: finalised (metadata written, renamed into place) when the
    block exits cleanly, discarded if it raises.
    """

    def __init__(self, target: str | os.PathLike, plan: LeRobotPlan, *, overwrite: bool = False,
                 provenance: Mapping[str, Any] | None = None):
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.pa, self.pq = pa, pq
        self.path = Path(target)
        self.plan = plan
        self.settings = plan.settings
        self.v21 = self.settings.format == "v2.1"
        self.video = dataclasses.replace(self.settings.video, fps=plan.fps)
        self.videos = self.settings.images == "video" and bool(plan.cameras)
        self.provenance = json.loads(json.dumps(dict(provenance or {}), default=str))
        self.n_episodes = 0
        self.n_frames = 0
        self.stats: dict | None = None
        self.task_index = {t: i for i, t in enumerate(dict.fromkeys(plan.tasks))}
        self._data_writer = None
        self._data = _Rolling(DATA_FILE_MB)
        self._data_frames_in_file = 0
        self._video_files: dict[str, VideoFile] = {}
        self._video_place = {key: [0, 0] for key in plan.cameras}   # [chunk, file] of each camera
        self._episode_rows: list[dict] = []
        self._episodes_writer = None
        self._episodes_schema = None
        self._v21_lines: dict[str, list[str]] = {"episodes": [], "episodes_stats": []}
        self._closed = False
        self._stack = contextlib.ExitStack()
        self._pool = EncoderPool(self.settings.workers if self.videos else 1)
        self._stack.callback(self._pool.close)
        try:
            self.root = self._stack.enter_context(atomic_output(self.path, overwrite=overwrite, directory=True))
        except BaseException as exc:
            self._unwind(exc)
            raise

    def set_provenance(self, provenance: Mapping[str, Any]) -> None:
        """Replace what ``meta/mirrorgen.json`` will hold (e.g. once the source digest is known)."""
        self.provenance = json.loads(json.dumps(dict(provenance), default=str))

    # -- episodes ----------------------------------------------------------------------------
    def add_demo(self, grp, *, mirrored: bool, source: str) -> None:
        """One episode straight from an HDF5 demo group (merge: from the merged file)."""
        paths = ["actions", *self.plan.state_keys, *self.plan.camera_paths.values()]
        if self.plan.has_states:
            paths.append("states")
        arrays = {}
        for p in paths:
            if p not in grp:
                raise MirrorgenError("missing, but the LeRobot export needs it", file=str(grp.file.filename),
                                     demo=grp.name.rsplit("/", 1)[-1], key=p)
            arrays[p] = grp[p][()]
        self.add_episode(arrays, model_file=grp.attrs.get("model_file"), mirrored=mirrored, source=source)

    def add_episode(self, arrays: Mapping[str, np.ndarray], *, model_file: Any, mirrored: bool,
                    source: str) -> None:
        """One episode from a demo's arrays by HDF5 path (``actions``, ``obs/<key>``, ``states``)."""
        if self._closed:
            raise MirrorgenError("the LeRobot writer is already closed", file=str(self.path))
        if self.n_episodes == 0:   # cameras the mirror dropped (--drop) are not exported
            kept = {k: p for k, p in self.plan.camera_paths.items() if p in arrays}
            self.plan.cameras = {k: v for k, v in self.plan.cameras.items() if k in kept}
            self.plan.camera_paths = kept
            self.videos = self.settings.images == "video" and bool(kept)
        for path in ["actions", *self.plan.state_keys, *self.plan.camera_paths.values()]:
            if path not in arrays:
                raise MirrorgenError("the LeRobot export needs this key, but the episode has none (dropped?)",
                                     file=str(self.path), demo=source, key=path,
                                     hint="keep it, or leave it out of --lerobot-state")
        index = self.n_episodes
        columns = self._columns(arrays, index, mirrored, source)
        length = len(columns["frame_index"])
        images = {key: np.asarray(arrays[path]) for key, path in self.plan.camera_paths.items()}
        stats = episode_stats(columns, images)
        row = {"episode_index": index, "tasks": [self.plan.tasks[int(bool(mirrored))]], "length": length}
        row.update(self._write_frames(columns, images, index))
        self._write_sim(arrays, model_file, index)
        self.n_episodes += 1
        self.n_frames += length
        self.stats = combine_stats(self.stats, stats)
        tag = (row, stats, bool(mirrored), source)
        if self.videos:
            self._pool.submit(tag, {key: (frames, self.video) for key, frames in images.items()})
            while self._pool.full():
                self._finish_episode(*self._pool.pop())
        else:
            self._finish_episode(tag, {})

    def _columns(self, arrays: Mapping[str, np.ndarray], index: int, mirrored: bool, source: str) -> dict:
        action = np.asarray(arrays["actions"], dtype=np.float32)
        T = action.shape[0]
        parts = []
        for path in self.plan.state_keys:
            x = np.asarray(arrays[path], dtype=np.float32)
            parts.append(x.reshape(T, -1) if x.shape[0] == T else None)
            if parts[-1] is None:
                raise MirrorgenError(f"has {x.shape[0]} rows but actions has {T}", file=str(self.path),
                                     demo=source, key=path)
        state = np.concatenate(parts, axis=1)
        if action.ndim != 2 or action.shape[1] != self.plan.action_dim or state.shape[1] != len(self.plan.state_names):
            raise MirrorgenError(f"action/state widths differ from the first demo's ({self.plan.action_dim}, "
                                 f"{len(self.plan.state_names)})", file=str(self.path), demo=source)
        frame_index = np.arange(T, dtype=np.int64)
        return {"action": action, "observation.state": state,
                "timestamp": (frame_index / self.plan.fps).astype(np.float32), "frame_index": frame_index,
                "episode_index": np.full(T, index, dtype=np.int64),
                "index": np.arange(self.n_frames, self.n_frames + T, dtype=np.int64),
                "task_index": np.full(T, self.task_index[self.plan.tasks[int(bool(mirrored))]], dtype=np.int64)}

    def _table(self, columns: dict, images: dict):
        pa = self.pa
        fields = {}
        for key in ("action", "observation.state"):
            x = columns[key]
            fields[key] = pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1), pa.float32()), x.shape[1])
        if not self.videos:
            for key, frames in images.items():
                pngs = [_png(fr) for fr in frames]
                fields[key] = pa.StructArray.from_arrays(
                    [pa.array(pngs, pa.binary()), pa.array([None] * len(pngs), pa.string())], names=["bytes", "path"])
        for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            fields[key] = pa.array(columns[key])
        return pa.table(fields)

    def _write_frames(self, columns: dict, images: dict, index: int) -> dict:
        table = self._table(columns, images)
        T = table.num_rows
        if self.v21:
            path = self.root / V21_DATA.format(episode_chunk=index // CHUNKS_SIZE, episode_index=index)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.pq.write_table(table, path, compression="snappy")
            return {}
        size = self._data_path().stat().st_size if self._data_writer is not None else 0
        per_frame = size / self._data_frames_in_file if self._data_frames_in_file else 0.0
        if self._data.place(size, per_frame, T):
            self._close_data()
            path = self._data_path()
            path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = self.pq.ParquetWriter(path, table.schema, compression="snappy", use_dictionary=True)
            self._data_frames_in_file = 0
        self._data_writer.write_table(table)
        self._data_frames_in_file += T
        return {"data/chunk_index": self._data.chunk, "data/file_index": self._data.file,
                "dataset_from_index": self.n_frames, "dataset_to_index": self.n_frames + T}

    def _data_path(self) -> Path:
        return self.root / V30_DATA.format(chunk_index=self._data.chunk, file_index=self._data.file)

    def _close_data(self) -> None:
        if self._data_writer is not None:
            self._data_writer.close()
            self._data_writer = None

    def _write_sim(self, arrays: Mapping[str, np.ndarray], model_file: Any, index: int) -> None:
        """States and scene XML beside the data, so the episode's scene can be re-created."""
        if "states" not in arrays and model_file is None:
            return
        if isinstance(model_file, bytes):
            model_file = model_file.decode("utf-8", "replace")
        path = self.root / SIM.format(chunk=index // CHUNKS_SIZE, episode_index=index)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {"model_file": np.asarray("" if model_file is None else str(model_file))}
        if "states" in arrays:
            payload["states"] = np.asarray(arrays["states"])
        _write_npz(path, payload)

    # -- videos and episode rows ---------------------------------------------------------------
    def _finish_episode(self, tag, videos: dict) -> None:
        row, stats, mirrored, source = tag
        for key, video in videos.items():
            row.update(self._append_video(key, video, row["episode_index"]))
        flat = {f"stats/{key}/{k}": np.asarray(v).tolist() for key, s in stats.items() for k, v in s.items()}
        if self.v21:
            self._v21_lines["episodes"].append(json.dumps({**row, "mirrored": mirrored, "source_demo": source}))
            self._v21_lines["episodes_stats"].append(json.dumps(
                {"episode_index": row["episode_index"], "stats": stats_json(stats)}))
            return
        row.update(flat)
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        row.update(mirrored=mirrored, source_demo=source)
        self._episode_rows.append(row)
        if len(self._episode_rows) >= EPISODE_ROWS_PER_WRITE:
            self._flush_episode_rows()

    def _append_video(self, key: str, video, index: int) -> dict:
        if self.v21:
            path = self.root / V21_VIDEO.format(episode_chunk=index // CHUNKS_SIZE, video_key=key, episode_index=index)
            one = VideoFile(path, self.video)
            one.append(video)
            one.close()
            return {}
        place = self._video_place[key]
        current = self._video_files.get(key)
        if current is not None and current.size + video.size >= VIDEO_FILE_MB * 1024 * 1024:
            current.close()
            place[:] = _next_file(*place)
            current = None
        if current is None:
            current = VideoFile(self.root / V30_VIDEO.format(video_key=key, chunk_index=place[0], file_index=place[1]),
                                self.video)
            self._video_files[key] = current
        start, end = current.append(video)
        return {f"videos/{key}/chunk_index": place[0], f"videos/{key}/file_index": place[1],
                f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": end}

    def _flush_episode_rows(self) -> None:
        if not self._episode_rows:
            return
        if self._episodes_writer is None:
            table = self.pa.Table.from_pylist(self._episode_rows)
            self._episodes_schema = table.schema
            path = self.root / V30_EPISODES.format(chunk_index=0, file_index=0)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._episodes_writer = self.pq.ParquetWriter(path, table.schema, compression="snappy",
                                                          use_dictionary=True)
        else:
            table = self.pa.Table.from_pylist(self._episode_rows, schema=self._episodes_schema)
        self._episodes_writer.write_table(table)
        self._episode_rows = []

    # -- finishing ------------------------------------------------------------------------------
    def _finish(self) -> None:
        """Encode what is still in flight and write the metadata (:meth:`close` moves the dataset
        into place)."""
        if self.n_episodes == 0:
            raise MirrorgenError("no episodes to write", file=str(self.path))
        while self._pool.pending:
            self._finish_episode(*self._pool.pop())
        for vf in self._video_files.values():
            vf.close()
        self._close_data()
        if self.v21:
            self._write_v21_meta()
        else:
            self._flush_episode_rows()
            self._episodes_writer.close()
            self._write_tasks_parquet()
        self._write_json("meta/info.json", self._info())
        self._write_json("meta/stats.json", stats_json(self.stats))
        self._write_json("meta/mirrorgen.json", self.provenance)
        os.chmod(self.root, 0o777 & ~current_umask())

    def _discard(self) -> None:
        for vf in self._video_files.values():
            with contextlib.suppress(Exception):
                vf.close()
        for writer in (self._data_writer, self._episodes_writer):
            if writer is not None:
                with contextlib.suppress(Exception):
                    writer.close()

    def _abort_error(self) -> MirrorgenError:
        return MirrorgenError("LeRobot export aborted", file=str(self.path))

    def _write_json(self, rel: str, doc: Any) -> None:
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=4, ensure_ascii=False))

    def _write_tasks_parquet(self) -> None:
        """``meta/tasks.parquet`` as pandas writes lerobot's DataFrame: tasks are the index."""
        pa = self.pa
        tasks = list(self.task_index)
        pandas_meta = {"index_columns": ["__index_level_0__"],
                       "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                           "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                       "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                    "numpy_type": "int64", "metadata": None},
                                   {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                                    "numpy_type": "object", "metadata": None}],
                       "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.3"}
        table = pa.table({"task_index": pa.array(list(self.task_index.values()), pa.int64()),
                          "__index_level_0__": pa.array(tasks, pa.string())})
        table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
        self.pq.write_table(table, self.root / "meta/tasks.parquet")

    def _info(self) -> dict:
        features = self.plan.features()
        if self.videos:
            for key, (height, width, _) in self.plan.cameras.items():
                features[key]["info"] = video_info(self.video, height, width)
        info = {"codebase_version": self.settings.format, "robot_type": self.plan.robot_type,
                "total_episodes": self.n_episodes, "total_frames": self.n_frames, "total_tasks": len(self.task_index)}
        if self.v21:
            info.update(total_videos=self.n_episodes * len(self.plan.cameras) if self.videos else 0,
                        total_chunks=(self.n_episodes - 1) // CHUNKS_SIZE + 1, chunks_size=CHUNKS_SIZE,
                        fps=self.plan.fps, splits={"train": f"0:{self.n_episodes}"}, data_path=V21_DATA,
                        video_path=V21_VIDEO if self.videos else None, features=features)
            return info
        info.update(chunks_size=CHUNKS_SIZE, data_files_size_in_mb=DATA_FILE_MB, video_files_size_in_mb=VIDEO_FILE_MB,
                    fps=self.plan.fps, splits={"train": f"0:{self.n_episodes}"}, data_path=V30_DATA,
                    video_path=V30_VIDEO if self.videos else None, features=features)
        return info

    def _write_v21_meta(self) -> None:
        meta = self.root / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        for name, lines in self._v21_lines.items():
            (meta / f"{name}.jsonl").write_text("".join(line + "\n" for line in lines))
        (meta / "tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": t}) + "\n"
                                                  for t, i in self.task_index.items()))


def _write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """``np.savez_compressed`` with a fixed entry date (numpy stamps the current time), so the
    same episode gives the same bytes; ``np.load`` reads it."""
    import io
    import zipfile

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
            zf.writestr(info, buf.getvalue(), compresslevel=1)


def open_lerobot(target: str | os.PathLike, f, settings, *, overwrite: bool, provenance: Mapping[str, Any],
                 inputs: tuple = ()) -> LeRobotWriter:
    """The writer for ``--lerobot TARGET``, planned from the open input file ``f``."""
    from mirrorgen.io.lerobot.features import plan_export

    target = Path(target)
    refuse_input_as_output([target], inputs)
    settings.check()
    plan = plan_export(f, settings, file=str(f.filename))
    return LeRobotWriter(target, plan, overwrite=overwrite, provenance=provenance)
