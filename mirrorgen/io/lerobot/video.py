"""Video for a LeRobot export: one episode's frames to an MP4, and MP4s joined into a file.

LeRobot v3.0 keeps many episodes in one ``file-NNN.mp4`` per camera and finds an episode by
its ``from_timestamp`` in that file; lerobot itself encodes each episode on its own and then
joins the files by copying packets (no re-encoding). mirrorgen does the same, with PyAV:

* :func:`encode_episode` encodes one episode's frames into packets. They depend only on the
  frames and the :class:`VideoSettings` (one encoder thread), so an episode encoded in a
  worker process is byte for byte the one the parent would have encoded: ``--workers`` changes
  the speed, never the output.
* :class:`VideoFile` muxes such episodes into one MP4, shifting each packet's timestamps by
  the frames already written (the encoder's global header is the same for every episode of
  the same settings and size, and is checked). Every episode starts on a key frame and
  B-frames are off (``bf=0``: decode order is presentation order), so the joined stream has
  increasing timestamps and frame ``j`` of an episode is at ``from_timestamp + j / fps``.
* :class:`EncoderPool` runs :func:`encode_episode` in ``workers`` spawned processes, at most
  ``2 x workers`` episodes in flight, results in submission order.

Defaults: H.264 (libx264) ``crf=18``, ``yuv444p``, key frame every 2 frames (lerobot's own
``g=2``, so any frame decodes after at most one other). On 84x84 robosuite frames this gives
about 40 dB PSNR at under a twentieth of the raw size; lerobot's default AV1 ``crf=30`` gives
about 36-37 dB there.
"""
from __future__ import annotations

import multiprocessing as mp
import os
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from mirrorgen.errors import MirrorgenError, UsageError

__all__ = ["VideoSettings", "EncodedEpisode", "encode_episode", "VideoFile", "EncoderPool", "CODEC_ALIASES",
           "video_info", "import_av"]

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


@dataclass(frozen=True)
class EncodedEpisode:
    """One episode's compressed video: the encoder's global header and its packets in order.

    Packets, not an MP4, so that joining never needs a decoder (some PyAV builds list an AV1
    decoder they cannot open)."""

    extradata: bytes
    packets: tuple[tuple[bytes, int, int, bool], ...]   # (data, pts, dts, key frame), in 1/fps units
    width: int
    height: int

    @property
    def size(self) -> int:
        return sum(len(p[0]) for p in self.packets)


def _encoder(settings: VideoSettings, width: int, height: int):
    av = import_av()
    ctx = av.CodecContext.create(settings.encoder, "w")
    ctx.width, ctx.height, ctx.pix_fmt = width, height, settings.pix_fmt
    ctx.time_base = Fraction(1, settings.fps)
    ctx.framerate = Fraction(settings.fps)
    ctx.flags |= av.codec.context.Flags.global_header   # SPS/PPS in extradata, as MP4 stores them
    ctx.options = settings.options()
    ctx.open()
    return ctx


def encode_episode(frames: np.ndarray, settings: VideoSettings) -> EncodedEpisode:
    """uint8 (T, H, W, 3) RGB frames -> the episode's packets (one encoder, one thread)."""
    av = import_av()
    os.environ.setdefault("SVT_LOG", "1")   # SVT-AV1 prints its banner to stderr unless told: errors only
    height, width = int(frames.shape[1]), int(frames.shape[2])
    ctx = _encoder(settings, width, height)
    packets = []
    for i, frame in enumerate(frames):
        # converted here on one thread: the encoder's own conversion uses swscale's automatic
        # slice threading, and the bytes must not depend on the machine's load or cores
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24").reformat(
            format=settings.pix_fmt, threads=1)
        vf.pts = i   # in the encoder's time base, 1/fps
        packets += [(bytes(p), int(p.pts), int(p.dts), bool(p.is_keyframe)) for p in ctx.encode(vf)]
    packets += [(bytes(p), int(p.pts), int(p.dts), bool(p.is_keyframe)) for p in ctx.encode(None)]
    return EncodedEpisode(bytes(ctx.extradata or b""), tuple(packets), width, height)


class VideoFile:
    """One MP4 file: episodes' packets appended one after another; see the module docstring."""

    def __init__(self, path: Path, settings: VideoSettings):
        self.av = import_av()
        self.path = path
        self.settings = settings
        self.container = None
        self.stream = None
        self.extradata = None
        self.frames = 0               # frames written so far
        self.size = 0                 # bytes of the packets written (about the file's size)

    def _open(self, episode: EncodedEpisode) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.container = self.av.open(str(self.path), "w", format="mp4")
        self.stream = self.container.add_stream(self.settings.encoder, rate=self.settings.fps,
                                                options=self.settings.options())
        self.stream.width, self.stream.height = episode.width, episode.height
        self.stream.pix_fmt = self.settings.pix_fmt
        self.extradata = episode.extradata

    def append(self, episode: EncodedEpisode) -> tuple[float, float]:
        """Append one episode; returns its (from_timestamp, to_timestamp) in seconds in this file."""
        if self.container is None:
            self._open(episode)
        if episode.extradata != self.extradata:
            raise MirrorgenError("episodes' video headers differ, so they cannot share one video file",
                                 file=str(self.path))
        tb = Fraction(1, self.settings.fps)
        for data, pts, dts, key in episode.packets:
            packet = self.av.Packet(data)
            packet.pts, packet.dts, packet.duration = pts + self.frames, dts + self.frames, 1
            packet.time_base, packet.is_keyframe, packet.stream = tb, key, self.stream
            self.container.mux(packet)
        start = self.frames
        self.frames += len(episode.packets)
        self.size += episode.size
        return float(start * tb), float(self.frames * tb)

    def close(self) -> None:
        if self.container is not None:
            self.container.close()
            self.container = None


def video_info(settings: VideoSettings, height: int, width: int) -> dict:
    """``info.json``'s ``features[key]["info"]``, the fields lerobot records for a video."""
    av = import_av()
    return {"video.height": height, "video.width": width,
            "video.codec": av.codec.Codec(settings.encoder, "w").canonical_name,
            "video.pix_fmt": settings.pix_fmt, "video.is_depth_map": False, "video.fps": settings.fps,
            "video.channels": 3, "has_audio": False}


def _encode_job(frames: np.ndarray, settings: VideoSettings) -> EncodedEpisode:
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
        """The oldest episode: (tag, {key: EncodedEpisode})."""
        tag, results = self.pending.popleft()
        return tag, {k: (v.result() if isinstance(v, Future) else v) for k, v in results.items()}

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
