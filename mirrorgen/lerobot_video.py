"""Video for a LeRobot export: one episode's frames to an MP4, and MP4s joined into a file.

LeRobot v3.0 keeps many episodes in one ``file-NNN.mp4`` per camera and finds an episode by
its ``from_timestamp`` in that file; lerobot itself encodes each episode on its own and then
joins the files by copying packets (no re-encoding). mirrorgen does the same, with PyAV:

* :func:`encode_episode` encodes one episode's frames into an in-memory MP4. It depends only
  on the frames and the :class:`VideoSettings` (one encoder thread), so an episode encoded in a
  worker process is byte for byte the one the parent would have encoded: ``--workers`` changes
  the speed, never the output.
* :class:`VideoFile` appends such MP4s to one output file, shifting each packet's timestamps
  by the duration already written. Every episode starts on a key frame and B-frames are off
  (``bf=0``: decode order is presentation order), so the joined stream has increasing
  timestamps and frame ``j`` of an episode is at ``from_timestamp + j / fps`` exactly.
* :class:`EncoderPool` runs :func:`encode_episode` in ``workers`` spawned processes, at most
  ``2 x workers`` episodes in flight, results in submission order.

Defaults: H.264 (libx264) ``crf=18``, ``yuv444p``, key frame every 2 frames (lerobot's own
``g=2``, so any frame decodes after at most one other). On 84x84 robosuite frames this gives
about 40 dB PSNR at under a twentieth of the raw size; lerobot's default AV1 ``crf=30`` gives
about 36-37 dB there.
"""
from __future__ import annotations

import io
import multiprocessing as mp
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from mirrorgen.errors import MirrorgenError, UsageError

__all__ = ["VideoSettings", "encode_episode", "VideoFile", "EncoderPool", "CODEC_ALIASES", "video_info",
           "import_av"]

#: user-facing codec names -> FFmpeg encoder
CODEC_ALIASES = {"h264": "libx264", "libx264": "libx264", "hevc": "libx265", "h265": "libx265",
                 "libx265": "libx265", "av1": "libsvtav1", "libsvtav1": "libsvtav1",
                 "libaom-av1": "libaom-av1", "mpeg4": "mpeg4"}
PIX_FMTS = ("yuv420p", "yuv444p")
EXTRA_HINT = "pip install 'mirrorgen[lerobot]'"


def import_av():
    """PyAV, or a one-line error naming the extra that installs it."""
    try:
        import av
    except ImportError:
        raise MirrorgenError("--lerobot needs PyAV and pyarrow, which are not installed",
                             hint=EXTRA_HINT) from None
    return av


@dataclass(frozen=True)
class VideoSettings:
    codec: str = "h264"
    crf: int = 18
    pix_fmt: str = "yuv444p"
    gop: int = 2
    fps: int = 20

    @property
    def encoder(self) -> str:
        return CODEC_ALIASES.get(self.codec, self.codec)

    def options(self) -> dict[str, str]:
        """Encoder options: deterministic (one thread), no B-frames, fixed GOP."""
        enc = self.encoder
        opts = {"g": str(self.gop)}
        if enc == "libsvtav1":
            opts.update(crf=str(self.crf), preset="10", **{"svtav1-params": "lp=1"})
        elif enc in ("libx264", "libx265"):
            opts.update(crf=str(self.crf), bf="0", threads="1")
            if enc == "libx265":
                opts["x265-params"] = "log-level=error:pools=1:frame-threads=1:bframes=0"
        else:
            opts.update(bf="0", threads="1", qscale=str(max(1, min(31, self.crf // 3))))
        return opts

    def check(self) -> None:
        """Usage errors for a codec this FFmpeg lacks or a bad setting, before any work."""
        av = import_av()
        if self.pix_fmt not in PIX_FMTS:
            raise UsageError(f"--lerobot-pix-fmt {self.pix_fmt!r}: choose one of {', '.join(PIX_FMTS)}")
        if not 0 <= self.crf <= 63:
            raise UsageError(f"--lerobot-crf {self.crf}: must be between 0 and 63")
        try:
            av.codec.Codec(self.encoder, "w")
        except Exception:
            have = sorted({k for k, v in CODEC_ALIASES.items() if _available(av, v)})
            raise UsageError(f"--lerobot-vcodec {self.codec}: encoder {self.encoder!r} is not in this FFmpeg build "
                             f"(PyAV {av.__version__}); available here: {', '.join(have)}") from None
        if self.encoder in ("libsvtav1", "libx265") and self.pix_fmt == "yuv444p":
            raise UsageError(f"--lerobot-vcodec {self.codec} needs --lerobot-pix-fmt yuv420p "
                             "(lerobot decodes its AV1/HEVC only in 4:2:0)")


def _available(av, encoder: str) -> bool:
    try:
        av.codec.Codec(encoder, "w")
        return True
    except Exception:
        return False


def encode_episode(frames: np.ndarray, settings: VideoSettings) -> bytes:
    """uint8 (T, H, W, 3) RGB frames -> an MP4 file's bytes (one video stream)."""
    av = import_av()
    buf = io.BytesIO()
    with av.open(buf, "w", format="mp4") as container:
        stream = container.add_stream(settings.encoder, rate=settings.fps, options=settings.options())
        stream.width, stream.height = int(frames.shape[2]), int(frames.shape[1])
        stream.pix_fmt = settings.pix_fmt
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return buf.getvalue()


class VideoFile:
    """One ``file-NNN.mp4``: episodes' MP4s appended by packet copy; see the module docstring."""

    def __init__(self, path: Path):
        self.av = import_av()
        self.path = path
        self.container = None
        self.stream = None
        self.duration = Fraction(0)   # seconds written so far
        self.size = 0                 # bytes of the episode MP4s appended (about the file's size)

    def append(self, mp4: bytes) -> tuple[float, float]:
        """Append one episode; returns its (from_timestamp, to_timestamp) in this file."""
        start = self.duration
        with self.av.open(io.BytesIO(mp4), "r") as src:
            in_stream = src.streams.video[0]
            if self.container is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self.container = self.av.open(str(self.path), "w", format="mp4")
                self.stream = self.container.add_stream_from_template(in_stream)
                self.stream.time_base = in_stream.time_base
            tb = in_stream.time_base
            offset = int(start / tb)
            end = 0
            for packet in src.demux(in_stream):
                if packet.dts is None:
                    continue
                end = max(end, packet.pts + (packet.duration or 0))
                packet.pts += offset
                packet.dts += offset
                packet.stream = self.stream
                self.container.mux(packet)
            episode = Fraction(end) * tb if in_stream.duration is None else Fraction(in_stream.duration) * tb
        self.duration = start + episode
        self.size += len(mp4)
        return float(start), float(self.duration)

    def close(self) -> None:
        if self.container is not None:
            self.container.close()
            self.container = None


def video_info(path: Path) -> dict:
    """``info.json``'s ``features[key]["info"]`` for a written video, as lerobot records it."""
    av = import_av()
    with av.open(str(path), "r") as f:
        s = f.streams.video[0]
        return {"video.height": s.height, "video.width": s.width, "video.codec": s.codec.canonical_name,
                "video.pix_fmt": s.pix_fmt, "video.is_depth_map": False, "video.fps": int(s.base_rate),
                "video.channels": 3, "has_audio": False}


def _encode_job(frames: np.ndarray, settings: VideoSettings) -> bytes:
    return encode_episode(frames, settings)


class EncoderPool:
    """:func:`encode_episode` in ``workers`` processes (or in-process for one), in order."""

    def __init__(self, workers: int):
        self.workers = workers
        self.pool = (ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) if workers > 1 else None)
        self.pending: deque = deque()

    def submit(self, tag, jobs: dict[str, tuple[np.ndarray, VideoSettings]]) -> None:
        """Queue one episode's cameras: ``{key: (frames, settings)}``, results under ``tag``."""
        if self.pool is None:
            self.pending.append((tag, {k: encode_episode(*job) for k, job in jobs.items()}))
        else:
            self.pending.append((tag, {k: self.pool.submit(_encode_job, *job) for k, job in jobs.items()}))

    def full(self) -> bool:
        return len(self.pending) >= max(1, 2 * self.workers)

    def pop(self):
        """The oldest episode: (tag, {key: mp4 bytes})."""
        tag, results = self.pending.popleft()
        return tag, {k: (v.result() if isinstance(v, Future) else v) for k, v in results.items()}

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
