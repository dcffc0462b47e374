"""`mirrorgen preview`: a demo and its mirrored twin side by side, to see that the twin is right.

One picture (``.png`` / ``.jpg``) or one video (``.mp4`` / ``.avi``) per demo:

* for every camera (``obs/<camera>_image``), the original frame next to the twin's frame, at a
  few time steps (picture: one row per step) or at every step (video);
* on every camera fixed in the world (robosuite's ``agentview``), the end-effector path
  ``obs/robot0_eef_pos`` projected into the image: the original's path on the original's
  frame, the twin's path on the twin's frame (solid up to the current step, faint after it,
  the current point as a dot). A twin is right when its path lands on its gripper just as the
  original's lands on the original's, and the two pictures are mirror images;
* underneath, ``x``, ``y`` and ``z`` of the end effector over time for both: a reflection
  across the robot's plane ``y = 0`` shows as ``y`` changing sign while ``x`` and ``z`` stay.

Conventions
-----------
* Images are robomimic's ``(T, H, W, C)`` uint8 RGB, **stored upright** (row 0 at the top):
  robomimic, MimicGen and ``mirrorgen record`` flip robosuite 1.4's bottom-up (OpenGL) renders
  before storing them, and nothing in a dataset records the convention. ``flip_vertical=True``
  shows frames upside down relative to storage, for files written from raw renders.
* Projection: :func:`mirrorgen.centring.project_points` with the camera's pose and ``fovy``
  compiled from the demo's own ``model_file`` (the twin's from the twin's); pixel-index
  coordinates of the upright image, ``(u, v) = (col, row)``. A panel scaled by ``s`` has the
  centre of source pixel ``(u, v)`` at ``((u + 0.5) s - 0.5, (v + 0.5) s - 0.5)``.
* Frames are scaled by an integer factor with nearest-neighbour sampling, so a panel shows the
  stored pixels exactly and the twin's panel is exactly the flip of the original's (without
  overlays). Colours: original blue, twin orange, everywhere.

Only numpy, h5py and OpenCV (``cv2``): no simulator.
"""
from __future__ import annotations

import contextlib
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import cv2
import h5py
import numpy as np

from mirrorgen.io import dataset
from mirrorgen.io.atomic import atomic_output, refuse_input_as_output
from mirrorgen.io.content_digest import source_matches
from mirrorgen.io.hdf5 import json_attr
from mirrorgen.scene.centring import PinholeCamera, camera_from_model, project_points
from mirrorgen.errors import MirrorgenError, UsageError

log = logging.getLogger("mirrorgen")

__all__ = ["PreviewOptions", "OUTPUT_KINDS", "output_kind", "time_steps", "write_preview",
           "scaled_pixels", "draw_eef_plot"]

#: output suffix -> what is written
OUTPUT_KINDS = {".png": "image", ".jpg": "image", ".jpeg": "image", ".mp4": "video", ".avi": "video"}
EEF_KEY = "obs/robot0_eef_pos"

# BGR (OpenCV's channel order); the panels are converted from the datasets' RGB.
ORIGINAL = (200, 110, 30)     # blue
MIRRORED = (20, 125, 240)     # orange
INK = (40, 40, 40)
GRID = (225, 225, 225)
PLANE = (150, 150, 150)
WHITE = (255, 255, 255)
FONT = cv2.FONT_HERSHEY_SIMPLEX
SUBPIXEL = 4                  # cv2 drawing shift: coordinates in 1/16 px

MARGIN, PAIR_GAP, CAMERA_GAP, ROW_GAP = 14, 4, 18, 6
LABEL_W, TITLE_H, HEADER_H = 64, 50, 44


@dataclass
class PreviewOptions:
    """What the user chose (CLI flags)."""

    demo: str = "demo_0"
    steps: int | None = None              # evenly spaced time steps (picture), default 4
    at: tuple[int, ...] | None = None     # explicit time steps (picture)
    fps: float = 20.0                     # video frame rate
    panel_size: int = 252                 # target panel height in pixels (integer upscale)
    flip_vertical: bool = False           # frames are stored upside down (raw OpenGL renders)
    overlay: bool = True                  # draw the end-effector path on world-fixed cameras
    check_digest: bool = True             # compare TWIN's recorded source digest with SOURCE
    overwrite: bool = False


def output_kind(path: str | os.PathLike) -> str:
    """``"image"`` or ``"video"`` from the output's suffix; anything else is a usage error."""
    suffix = Path(path).suffix.lower()
    if suffix not in OUTPUT_KINDS:
        raise UsageError(f"unsupported output type {suffix or '(no suffix)'!r}", file=str(path),
                         hint="use .png or .jpg for a picture, .mp4 or .avi for a video")
    return OUTPUT_KINDS[suffix]


def time_steps(length: int, *, steps: int | None = None, at: Sequence[int] | None = None,
               demo: str | None = None) -> list[int]:
    """The time steps a picture shows: ``at`` as given (sorted, unique), or ``steps`` evenly
    spaced from the first to the last step (default 4)."""
    if steps is not None and at is not None:
        raise UsageError("give either --steps or --at, not both")
    if at is not None:
        ts = sorted({int(t) for t in at})
        if not ts:
            raise UsageError("--at needs at least one time step")
        bad = [t for t in ts if not 0 <= t < length]
        if bad:
            raise UsageError(f"time step {bad[0]} is outside the demo (0..{length - 1})", demo=demo, key="--at")
        return ts
    n = 4 if steps is None else int(steps)
    if n < 1:
        raise UsageError(f"--steps must be at least 1, got {n}")
    n = min(n, length)
    return sorted({int(round(t)) for t in np.linspace(0, length - 1, n)})


# ---------------------------------------------------------------------------------------------
# reading the two demos
# ---------------------------------------------------------------------------------------------

@dataclass
class _Camera:
    name: str
    key: str                       # obs/<name>_image
    height: int
    width: int
    scale: int
    projectors: tuple[PinholeCamera, PinholeCamera] | None = None  # (source, twin) when world-fixed

    @property
    def panel(self) -> tuple[int, int]:
        return self.height * self.scale, self.width * self.scale


@dataclass
class _Pair:
    """The demo in SOURCE and in TWIN, opened lazily."""

    source: Path
    twin: Path
    demo: str
    src: h5py.Group
    tw: h5py.Group
    length: int
    cameras: list[_Camera]
    eef: tuple[np.ndarray, np.ndarray] | None
    plane: tuple[np.ndarray, np.ndarray] | None    # (normal, point) from the twin's provenance
    flip_vertical: bool
    notes: list[str] = field(default_factory=list)

    def frames(self, cam: _Camera, index) -> tuple[np.ndarray, np.ndarray]:
        """Original and twin frames ``index`` (increasing ints or a slice), upright, BGR."""
        out = []
        for grp in (self.src, self.tw):
            x = np.asarray(grp[cam.key][index])
            if x.shape[-1] == 1:
                x = np.repeat(x, 3, axis=-1)
            x = x[..., ::-1]                       # RGB -> BGR
            if self.flip_vertical:
                x = x[:, ::-1]
            out.append(np.ascontiguousarray(x))
        return out[0], out[1]


def _warn(pair_notes: list[str], message: str) -> None:
    pair_notes.append(message)
    log.warning("warning: %s", message)


def _check_provenance(fs: h5py.File, ft: h5py.File, source: Path, twin: Path, check_digest: bool,
                      notes: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """Warn (not fail) when TWIN does not say it was mirrored from SOURCE; return its plane."""
    prov = json_attr(ft["data"].attrs.get("mirrorgen"))
    if not isinstance(prov, dict) or not isinstance(prov.get("source_digest"), str):
        swapped = isinstance(json_attr(fs["data"].attrs.get("mirrorgen")), dict)
        _warn(notes, f"{twin}: no mirrorgen provenance (data.attrs['mirrorgen']), so it is not known to be a twin "
                     f"of {source.name}" + ("; SOURCE has one: are SOURCE and TWIN swapped?" if swapped else ""))
        return None
    if prov.get("kind") == "merge":
        _warn(notes, f"{twin}: is a merged file (mirrorgen merge output), not a twin")
    made_from = prov.get("source_file")
    if check_digest:
        if not source_matches(source, prov["source_digest"])[0]:
            _warn(notes, f"{twin}: was mirrored from {made_from or 'another file'!r}, whose digest is not "
                         f"{source.name}'s: the pictures may not match")
    elif made_from and made_from != source.name:
        _warn(notes, f"{twin}: was mirrored from {made_from!r}, not {source.name} (digest not checked)")
    plane = prov.get("plane")
    try:
        return np.asarray(plane["normal"], float).reshape(3), np.asarray(plane["point"], float).reshape(3)
    except (TypeError, KeyError, ValueError):
        return None


def _image_keys(grp: h5py.Group, file: Path, demo: str) -> dict[str, h5py.Dataset]:
    obs = grp.get("obs")
    if not isinstance(obs, h5py.Group):
        return {}
    out = {}
    for k in obs:
        if not k.endswith("_image"):
            continue
        ds = obs[k]
        if not isinstance(ds, h5py.Dataset) or ds.ndim != 4 or ds.shape[-1] not in (1, 3):
            raise MirrorgenError(f"images must have shape (T, H, W, 3), got {getattr(ds, 'shape', 'a group')}",
                                 file=str(file), demo=demo, key=f"obs/{k}")
        if ds.dtype != np.uint8:
            raise MirrorgenError(f"images must be uint8, got {ds.dtype}", file=str(file), demo=demo, key=f"obs/{k}")
        out[f"obs/{k}"] = ds
    return out


def _eef(grp: h5py.Group, file: Path, demo: str) -> np.ndarray | None:
    if EEF_KEY not in grp:
        return None
    ds = grp[EEF_KEY]
    if not isinstance(ds, h5py.Dataset) or ds.ndim != 2 or ds.shape[1] != 3:
        raise MirrorgenError(f"must have shape (T, 3), got {getattr(ds, 'shape', 'a group')}", file=str(file),
                             demo=demo, key=EEF_KEY)
    x = np.asarray(ds[()], dtype=float)
    if not np.all(np.isfinite(x)):
        raise MirrorgenError("has non-finite values", file=str(file), demo=demo, key=EEF_KEY)
    return x


@contextlib.contextmanager
def _open_pair(source: Path, twin: Path, options: PreviewOptions) -> Iterator[_Pair]:
    demo = options.demo
    with dataset.open_dataset(source) as fs, dataset.open_dataset(twin) as ft:
        notes: list[str] = []
        for f, path in ((fs, source), (ft, twin)):
            grp = f["data"].get(demo)
            if not isinstance(grp, h5py.Group):
                names = sorted((n for n in f["data"] if dataset.DEMO_RE.match(n)),
                               key=lambda n: int(dataset.DEMO_RE.match(n).group(1)))
                raise MirrorgenError("no such demo", file=str(path), demo=demo,
                                     hint=f"demos: {', '.join(names[:3])}{', ...' if len(names) > 3 else ''}"
                                     if names else "the file has no demos")
        src, tw = fs["data"][demo], ft["data"][demo]
        plane = _check_provenance(fs, ft, source, twin, options.check_digest, notes)
        s_imgs, t_imgs = _image_keys(src, source, demo), _image_keys(tw, twin, demo)
        for key in sorted(set(s_imgs) ^ set(t_imgs)):
            where, other = (source, twin) if key in s_imgs else (twin, source)
            raise MirrorgenError(f"missing, but {where.name} has it", file=str(other), demo=demo, key=key)
        s_eef, t_eef = _eef(src, source, demo), _eef(tw, twin, demo)
        lengths = {}
        for key in s_imgs:
            lengths[(source, key)], lengths[(twin, key)] = s_imgs[key].shape[0], t_imgs[key].shape[0]
            if s_imgs[key].shape != t_imgs[key].shape:
                raise MirrorgenError(f"has shape {t_imgs[key].shape} but {source.name} has {s_imgs[key].shape}",
                                     file=str(twin), demo=demo, key=key)
        if s_eef is not None:
            lengths[(source, EEF_KEY)] = len(s_eef)
        if t_eef is not None:
            lengths[(twin, EEF_KEY)] = len(t_eef)
        if len(set(lengths.values())) > 1:
            (f0, k0), n0 = next(iter(lengths.items()))
            (f1, k1), n1 = next((fk, n) for fk, n in lengths.items() if n != n0)
            raise MirrorgenError(f"has {n1} steps but {f0.name}'s {k0} has {n0}: lengths differ", file=str(f1),
                                 demo=demo, key=k1)
        if not lengths:
            raise MirrorgenError(f"nothing to preview: no {EEF_KEY} and no obs/*_image keys", file=str(source),
                                 demo=demo)
        length = next(iter(lengths.values()))
        if length < 1:
            raise MirrorgenError("the demo is empty", file=str(source), demo=demo)
        eef = None
        if s_eef is None or t_eef is None:
            _warn(notes, f"{(source if s_eef is None else twin).name}: demo {demo} has no {EEF_KEY}: no path, "
                         "no plot")
        else:
            eef = (s_eef, t_eef)
        if not s_imgs:
            _warn(notes, f"{source.name}: demo {demo} has no camera images (obs/*_image): the preview is the "
                         "end-effector plot only")
        cameras = []
        xml_s, xml_t = dataset.model_xml(src, required=False), dataset.model_xml(tw, required=False)
        for key in s_imgs:
            _, h, w, _ = s_imgs[key].shape
            cam = _Camera(key[len("obs/"):-len("_image")], key, h, w, max(1, round(options.panel_size / h)))
            if options.overlay and eef is not None:
                cam.projectors = _projectors(cam, xml_s, xml_t, source, twin, demo, notes)
            cameras.append(cam)
        yield _Pair(source, twin, demo, src, tw, length, cameras, eef, plane, options.flip_vertical, notes)


def _projectors(cam: _Camera, xml_s: str | None, xml_t: str | None, source: Path, twin: Path, demo: str,
                notes: list[str]) -> tuple[PinholeCamera, PinholeCamera] | None:
    """The camera in SOURCE's and TWIN's ``model_file``, if it is fixed in the world (a path
    drawn on a moving camera's image would need its pose at every step)."""
    out = []
    for xml, path in ((xml_s, source), (xml_t, twin)):
        if xml is None:
            _warn(notes, f"{path.name}: demo {demo} has no model_file: no path drawn on {cam.name}")
            return None
        try:
            out.append(camera_from_model(xml, cam.name, cam.height, cam.width))
        except MirrorgenError as exc:
            if "is not in the model" in exc.message:
                _warn(notes, f"{path.name}: demo {demo}: camera {cam.name!r} is not in model_file: no path drawn")
                return None
            raise exc.at(file=str(path), demo=demo, key="model_file") from None
    if not out[0].world_fixed:
        return None
    return out[0], out[1]


# ---------------------------------------------------------------------------------------------
# drawing
# ---------------------------------------------------------------------------------------------

def scaled_pixels(uv: np.ndarray, scale: int) -> np.ndarray:
    """Pixel-index coordinates of a ``scale``-times upscaled image: the centre of source pixel
    ``(u, v)`` is at ``((u + 0.5) scale - 0.5, ...)``."""
    return (np.asarray(uv, float) + 0.5) * scale - 0.5


def _fixed(points: np.ndarray) -> np.ndarray:
    return np.round(points * (1 << SUBPIXEL)).astype(np.int32)


def _segments(points: np.ndarray) -> list[np.ndarray]:
    """Runs of finite points (points behind the camera are nan and break the line)."""
    ok = np.all(np.isfinite(points), axis=1)
    runs, start = [], None
    for i, good in enumerate(list(ok) + [False]):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start >= 2:
                runs.append(points[start:i])
            start = None
    return runs


def _draw_path(panel: np.ndarray, points: np.ndarray, t: int, colour, *, future: bool = True) -> None:
    """The path on a panel: faint over the whole demo (``future``), solid up to step ``t``, a dot at ``t``."""
    thick = max(1, round(panel.shape[0] / 126))
    if future:
        faint = panel.copy()
        for run in _segments(points):
            cv2.polylines(faint, [_fixed(run)], False, colour, thick, cv2.LINE_AA, SUBPIXEL)
        cv2.addWeighted(faint, 0.35, panel, 0.65, 0, dst=panel)
    for run in _segments(points[: t + 1]):
        cv2.polylines(panel, [_fixed(run)], False, colour, thick + 1, cv2.LINE_AA, SUBPIXEL)
    if np.all(np.isfinite(points[t])):  # a ring, so the gripper under it stays visible
        r = (3 * thick + 1) << SUBPIXEL
        centre = tuple(int(c) for c in _fixed(points[t]))
        cv2.circle(panel, centre, r, WHITE, thick + 3, cv2.LINE_AA, SUBPIXEL)
        cv2.circle(panel, centre, r, colour, thick + 1, cv2.LINE_AA, SUBPIXEL)


def _text(img, text, org, scale=0.5, colour=INK, thick=1, anchor="left"):
    (w, h), _ = cv2.getTextSize(text, FONT, scale, thick)
    x, y = org
    if anchor == "centre":
        x -= w // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, text, (int(x), int(y)), FONT, scale, colour, thick, cv2.LINE_AA)
    return w, h


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    span = hi - lo
    if span <= 0:
        return np.array([lo])
    mag = 10 ** math.floor(math.log10(span / max(1, n - 1)))

    def ticks(step):
        return np.arange(math.ceil(lo / step - 1e-9) * step, hi + step * 1e-6, step)

    # the 1-2-2.5-5 step whose tick count is nearest n (the larger step on ties)
    step = min((m * mag for m in (10, 5, 2.5, 2, 1, 0.5)), key=lambda st: abs(len(ticks(st)) - n))
    return ticks(step)


def _decimals(ticks: np.ndarray) -> int:
    if len(ticks) < 2:
        return 2
    step = float(np.min(np.diff(ticks)))
    return next((d for d in range(5) if abs(step * 10 ** d - round(step * 10 ** d)) < 1e-6), 4)


def _dashed(img, pts: np.ndarray, colour, thick: int, dash: float = 7.0, gap: float = 5.0) -> None:
    """A dashed polyline (cv2 has none): dashes laid along the arc length."""
    seg = np.diff(pts, axis=0)
    lens = np.hypot(seg[:, 0], seg[:, 1])
    s = np.concatenate([[0.0], np.cumsum(lens)])
    if s[-1] <= 0:
        return
    period = dash + gap
    for a in np.arange(0.0, s[-1], period):
        b = min(a + dash, s[-1])
        ts = np.concatenate([[a], s[(s > a) & (s < b)], [b]])
        xy = np.stack([np.interp(ts, s, pts[:, 0]), np.interp(ts, s, pts[:, 1])], axis=1)
        cv2.polylines(img, [_fixed(xy)], False, colour, thick, cv2.LINE_AA, SUBPIXEL)


@dataclass
class _Plot:
    """The end-effector plot and where time ``t`` is on it (for markers and the video cursor)."""

    image: np.ndarray
    boxes: list[tuple[int, int, int, int]]  # (x0, y0, x1, y1) of each subplot's axes
    length: int

    def x_of(self, box, t: float) -> float:
        x0, _, x1, _ = box
        return x0 + (x1 - x0) * (t / max(1, self.length - 1))

    def with_marks(self, steps: Sequence[int], colour=INK, label: bool = True) -> np.ndarray:
        img = self.image.copy()
        for box in self.boxes:
            _, y0, _, y1 = box
            for t in steps:
                x = self.x_of(box, t)
                for ya in range(y0, y1, 8):
                    p0 = _fixed(np.array([x, ya], float))
                    p1 = _fixed(np.array([x, min(ya + 4, y1)], float))
                    cv2.line(img, tuple(map(int, p0)), tuple(map(int, p1)), colour, 1, cv2.LINE_AA, SUBPIXEL)
                if label:
                    _text(img, f"{t}", (x, y0 - 4), 0.38, colour, anchor="centre")
        return img


def draw_eef_plot(original: np.ndarray, mirrored: np.ndarray, width: int, height: int, *,
                  plane: tuple[np.ndarray, np.ndarray] | None = None) -> _Plot:
    """x, y and z of the end effector over time, original (solid blue) and twin (dashed orange),
    drawn with OpenCV. When the mirror plane is normal to a world axis, that subplot also shows
    the plane's coordinate (grey): the twin's curve is the original's reflected about it."""
    img = np.full((height, width, 3), 255, np.uint8)
    T = len(original)
    legend_h, title_h, bottom, left, right = 26, 40, 34, 58, 12
    _legend(img, width, plane is not None)
    n = 3
    sub_w = (width - 2 * MARGIN) // n
    boxes = []
    axis_of_plane = None
    if plane is not None:
        normal = np.abs(plane[0]) / max(1e-12, np.linalg.norm(plane[0]))
        if normal.max() > 1 - 1e-6:
            axis_of_plane = int(np.argmax(normal))
    for k, name in enumerate("xyz"):
        x0 = MARGIN + k * sub_w + left
        x1 = MARGIN + (k + 1) * sub_w - right
        y0, y1 = legend_h + title_h, height - bottom
        boxes.append((x0, y0, x1, y1))
        vals = np.concatenate([original[:, k], mirrored[:, k]])
        extra = [float(plane[1][k])] if axis_of_plane == k else []
        lo, hi = float(min(vals.min(), *extra)) if extra else float(vals.min()), \
            float(max(vals.max(), *extra)) if extra else float(vals.max())
        pad = max(0.08 * (hi - lo), 0.005)
        lo, hi = lo - pad, hi + pad
        ticks = _nice_ticks(lo, hi, 5)
        dec = _decimals(ticks)

        def ymap(v, lo=lo, hi=hi, y0=y0, y1=y1):
            return y1 - (np.asarray(v, float) - lo) / (hi - lo) * (y1 - y0)

        def xmap(t, x0=x0, x1=x1):
            return x0 + (x1 - x0) * (np.asarray(t, float) / max(1, T - 1))

        for tv in ticks:
            y = float(ymap(tv))
            cv2.line(img, (x0, int(round(y))), (x1, int(round(y))), GRID, 1)
            _text(img, f"{round(float(tv), dec) + 0.0:.{dec}f}", (x0 - 5, y + 4), 0.38, anchor="right")
        tticks = _nice_ticks(0, T - 1, 6)
        for tv in tticks:
            x = float(xmap(tv))
            cv2.line(img, (int(round(x)), y1), (int(round(x)), y1 + 4), INK, 1)
            _text(img, f"{int(round(tv))}", (x, y1 + 17), 0.38, anchor="centre")
        _text(img, "step", ((x0 + x1) / 2, height - 4), 0.4, anchor="centre")
        _text(img, f"eef {name} (m)", ((x0 + x1) / 2, legend_h + 14), 0.5, anchor="centre")
        if axis_of_plane == k:
            y = float(ymap(plane[1][k]))
            _dashed(img, np.array([[x0, y], [x1, y]]), PLANE, 1, 4, 4)
        cv2.rectangle(img, (x0, y0), (x1, y1), INK, 1)
        ts = np.arange(T)
        pts_o = np.stack([xmap(ts), ymap(original[:, k])], axis=1)
        pts_m = np.stack([xmap(ts), ymap(mirrored[:, k])], axis=1)
        cv2.polylines(img, [_fixed(pts_o)], False, ORIGINAL, 3, cv2.LINE_AA, SUBPIXEL)
        _dashed(img, pts_m, MIRRORED, 2)
    return _Plot(img, boxes, T)


def _legend(img, width, with_plane: bool) -> None:
    items = [("original", ORIGINAL, False), ("mirrored", MIRRORED, True)]
    if with_plane:
        items.append(("mirror plane", PLANE, True))
    x, y = MARGIN + 58, 17
    for label, colour, dashed in items:
        seg = np.array([[x, y - 4], [x + 28, y - 4]], float)
        if dashed:
            _dashed(img, seg, colour, 2 if colour != PLANE else 1, 7 if colour != PLANE else 4,
                    5 if colour != PLANE else 4)
        else:
            cv2.polylines(img, [_fixed(seg)], False, colour, 3, cv2.LINE_AA, SUBPIXEL)
        w, _ = _text(img, label, (x + 34, y), 0.45)
        x += 34 + w + 24


def _upscale(frame: np.ndarray, cam: _Camera) -> np.ndarray:
    return cv2.resize(frame, (cam.width * cam.scale, cam.height * cam.scale), interpolation=cv2.INTER_NEAREST)


@dataclass
class _Layout:
    """Where the panels go: one column pair (original | mirrored) per camera."""

    columns: list[tuple[int, int]]  # x of (original, mirrored) per camera
    width: int
    panel_h: int


def _layout(cameras: list[_Camera], left: int) -> _Layout:
    x = left
    columns = []
    for i, cam in enumerate(cameras):
        if i:
            x += CAMERA_GAP
        pw = cam.panel[1]
        columns.append((x, x + pw + PAIR_GAP))
        x += 2 * pw + PAIR_GAP
    panel_h = max((c.panel[0] for c in cameras), default=0)
    return _Layout(columns, x + MARGIN, panel_h)


def _header(img, cameras, layout: _Layout, y: int) -> None:
    for cam, (xo, xm) in zip(cameras, layout.columns):
        pw = cam.panel[1]
        _text(img, cam.name, ((xo + xm + pw) / 2, y + 16), 0.55, INK, 1, anchor="centre")
        _text(img, "original", (xo + pw / 2, y + 36), 0.5, ORIGINAL, 1, anchor="centre")
        _text(img, "mirrored", (xm + pw / 2, y + 36), 0.5, MIRRORED, 1, anchor="centre")


def _panels(pair: _Pair, cam: _Camera, orig: np.ndarray, twin: np.ndarray, t: int, paths, *,
            future: bool) -> tuple[np.ndarray, np.ndarray]:
    po, pm = _upscale(orig, cam), _upscale(twin, cam)
    if paths is not None:
        _draw_path(po, paths[0], t, ORIGINAL, future=future)
        _draw_path(pm, paths[1], t, MIRRORED, future=future)
    return po, pm


def _paths(pair: _Pair, cam: _Camera) -> tuple[np.ndarray, np.ndarray] | None:
    if cam.projectors is None or pair.eef is None:
        return None
    return tuple(scaled_pixels(project_points(p, e), cam.scale) for p, e in zip(cam.projectors, pair.eef))


def _title(img, pair: _Pair, extra: str) -> None:
    _text(img, f"{pair.source.name}  {pair.demo}   vs   {pair.twin.name}  (its mirrored twin)",
          (MARGIN, 22), 0.6, INK, 1)
    notes = [f"{pair.length} steps", extra]
    if pair.cameras and any(c.projectors for c in pair.cameras):
        notes.append("line: robot0_eef_pos projected with the model_file camera")
    notes.append("frames flipped vertically" if pair.flip_vertical else "frames as stored (upright)")
    _text(img, ";  ".join(n for n in notes if n), (MARGIN, 42), 0.42, (90, 90, 90), 1)


def _picture(pair: _Pair, steps: list[int]) -> np.ndarray:
    layout = _layout(pair.cameras, MARGIN + LABEL_W)
    width = max(layout.width, 900)
    grid_top = TITLE_H + (HEADER_H if pair.cameras else 0)
    grid_h = len(steps) * (layout.panel_h + ROW_GAP) if pair.cameras else 0
    plot_h = 300 if pair.eef is not None else 0
    height = grid_top + grid_h + plot_h + MARGIN
    img = np.full((height, width, 3), 255, np.uint8)
    _title(img, pair, f"shown at steps {', '.join(map(str, steps))}")
    if pair.cameras:
        _header(img, pair.cameras, layout, TITLE_H)
        for cam, (xo, xm) in zip(pair.cameras, layout.columns):
            orig, twin = pair.frames(cam, steps)
            paths = _paths(pair, cam)
            for r, t in enumerate(steps):
                y = grid_top + r * (layout.panel_h + ROW_GAP)
                po, pm = _panels(pair, cam, orig[r], twin[r], t, paths, future=True)
                img[y:y + po.shape[0], xo:xo + po.shape[1]] = po
                img[y:y + pm.shape[0], xm:xm + pm.shape[1]] = pm
        for r, t in enumerate(steps):
            y = grid_top + r * (layout.panel_h + ROW_GAP)
            _text(img, f"t={t}", (MARGIN + LABEL_W - 10, y + layout.panel_h / 2 + 5), 0.55, INK, 1, anchor="right")
    if pair.eef is not None:
        plot = draw_eef_plot(pair.eef[0], pair.eef[1], width, plot_h, plane=pair.plane)
        img[grid_top + grid_h:grid_top + grid_h + plot_h] = plot.with_marks(steps)
    return img


def panel_boxes(pair_cameras: Sequence[tuple[int, int]], steps: int, *, panel_size: int = 252,
                has_plot: bool = True) -> list[list[tuple[tuple[int, int, int, int], tuple[int, int, int, int]]]]:
    """Where :func:`write_preview` puts the panels of a picture: for each time step (row) and
    camera, the ``(x, y, w, h)`` of the original's and the twin's panel. ``pair_cameras`` are
    the cameras' ``(height, width)`` in the order they are stored. For tests and scripts."""
    cams = [_Camera(str(i), "", h, w, max(1, round(panel_size / h))) for i, (h, w) in enumerate(pair_cameras)]
    layout = _layout(cams, MARGIN + LABEL_W)
    out = []
    for r in range(steps):
        y = TITLE_H + HEADER_H + r * (layout.panel_h + ROW_GAP)
        out.append([((xo, y, c.panel[1], c.panel[0]), (xm, y, c.panel[1], c.panel[0]))
                    for c, (xo, xm) in zip(cams, layout.columns)])
    return out


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------

def _write_image(img: np.ndarray, tmp: Path, suffix: str) -> None:
    params = [cv2.IMWRITE_PNG_COMPRESSION, 9] if suffix == ".png" else [cv2.IMWRITE_JPEG_QUALITY, 92]
    ok, buf = cv2.imencode(".png" if suffix == ".png" else ".jpg", img, params)
    if not ok:
        raise MirrorgenError(f"OpenCV could not encode the {suffix} image", file=str(tmp))
    tmp.write_bytes(buf.tobytes())


_CHUNK = 64


def _video_frames(pair: _Pair) -> Iterator[np.ndarray]:
    """Every step: the cameras' panels (path drawn up to the step) over the plot with a cursor."""
    layout = _layout(pair.cameras, MARGIN)
    width = max(layout.width, 720)
    top = TITLE_H + (HEADER_H if pair.cameras else 0)
    plot_h = 240 if pair.eef is not None else 0
    height = top + (layout.panel_h + ROW_GAP if pair.cameras else 0) + plot_h + MARGIN
    width, height = width + width % 2, height + height % 2  # even sizes: what MPEG-4 encoders need
    base = np.full((height, width, 3), 255, np.uint8)
    _title(base, pair, "video: one frame per step")
    if pair.cameras:
        _header(base, pair.cameras, layout, TITLE_H)
    plot = draw_eef_plot(pair.eef[0], pair.eef[1], width, plot_h, plane=pair.plane) if pair.eef is not None else None
    plot_y = top + (layout.panel_h + ROW_GAP if pair.cameras else 0)
    paths = {cam.name: _paths(pair, cam) for cam in pair.cameras}
    for start in range(0, pair.length, _CHUNK):
        stop = min(pair.length, start + _CHUNK)
        chunks = {cam.name: pair.frames(cam, slice(start, stop)) for cam in pair.cameras}
        for t in range(start, stop):
            frame = base.copy()
            for cam, (xo, xm) in zip(pair.cameras, layout.columns):
                orig, twin = chunks[cam.name]
                po, pm = _panels(pair, cam, orig[t - start], twin[t - start], t, paths[cam.name], future=False)
                frame[top:top + po.shape[0], xo:xo + po.shape[1]] = po
                frame[top:top + pm.shape[0], xm:xm + pm.shape[1]] = pm
            _text(frame, f"t={t}", (width - MARGIN, 22), 0.6, INK, 1, anchor="right")
            if plot is not None:
                frame[plot_y:plot_y + plot_h] = plot.with_marks([t], label=False)
            yield frame


def _write_video(pair: _Pair, tmp: Path, suffix: str, fps: float, target: Path) -> tuple[int, list[int]]:
    """Write with ``cv2.VideoWriter`` to a sibling of ``tmp`` that has the real suffix (OpenCV
    picks the container from it), then move it onto ``tmp``. Returns frame count and size."""
    fourcc = "mp4v" if suffix == ".mp4" else "MJPG"
    path = tmp.with_name(tmp.name + suffix)  # still starts with the temporary's prefix: cleaned if killed
    writer = None
    n, size = 0, [0, 0]
    try:
        for frame in _video_frames(pair):
            if writer is None:
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), float(fps),
                                         (frame.shape[1], frame.shape[0]))
                if not writer.isOpened():
                    raise MirrorgenError(f"this OpenCV build cannot write {suffix} video ({fourcc})",
                                         file=str(target), hint="write .avi (MJPG) instead" if suffix == ".mp4"
                                         else "install opencv-python-headless with FFmpeg")
            writer.write(frame)
            n, size = n + 1, [frame.shape[1], frame.shape[0]]
        writer.release()
        writer = None
        if not path.exists() or path.stat().st_size == 0:
            raise MirrorgenError("OpenCV wrote no video", file=str(target))
        os.replace(path, tmp)
    finally:
        if writer is not None:
            writer.release()
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
    return n, size


def _mp4_works() -> bool:
    """Whether this OpenCV can encode MPEG-4 ('mp4v') at all (a tiny probe in a temp dir)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "probe.mp4")
        w = cv2.VideoWriter(p, cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (16, 16))
        ok = w.isOpened()
        if ok:
            w.write(np.zeros((16, 16, 3), np.uint8))
        w.release()
        return ok and os.path.getsize(p) > 0


def write_preview(source: str | os.PathLike, twin: str | os.PathLike, output: str | os.PathLike,
                  options: PreviewOptions | None = None) -> dict[str, Any]:
    """Write the preview of ``options.demo`` (picture or video, from ``output``'s suffix),
    atomically. Returns a summary: output, kind, demo, steps shown / frames, cameras."""
    options = options or PreviewOptions()
    source, twin, output = Path(source), Path(twin), Path(output)
    kind = output_kind(output)
    suffix = output.suffix.lower()
    if kind == "video" and (options.steps is not None or options.at is not None):
        raise UsageError("--steps and --at choose the steps of a picture; a video shows every step")
    if kind == "video" and not (0 < options.fps <= 240):
        raise UsageError(f"--fps must be in (0, 240], got {options.fps}")
    if options.panel_size < 16 or options.panel_size > 2048:
        raise UsageError(f"--panel-size must be in 16..2048, got {options.panel_size}")
    refuse_input_as_output([output], [source, twin])
    if kind == "video" and suffix == ".mp4" and not _mp4_works():
        fallback = output.with_suffix(".avi")
        log.warning("warning: this OpenCV build cannot encode MPEG-4 (mp4v); writing %s (MJPG) instead", fallback)
        output, suffix = fallback, ".avi"
    with _open_pair(source, twin, options) as pair:
        summary: dict[str, Any] = {
            "output": str(output), "kind": kind, "demo": pair.demo, "steps": pair.length,
            "cameras": [c.name for c in pair.cameras],
            "path_cameras": [c.name for c in pair.cameras if c.projectors is not None],
            "flip_vertical": pair.flip_vertical, "plot": pair.eef is not None,
        }
        with atomic_output(output, overwrite=options.overwrite) as tmp:
            if kind == "image":
                steps = time_steps(pair.length, steps=options.steps, at=options.at, demo=pair.demo)
                img = _picture(pair, steps)
                _write_image(img, tmp, suffix)
                summary.update(time_steps=steps, size=[img.shape[1], img.shape[0]])
            else:
                frames, size = _write_video(pair, tmp, suffix, options.fps, output)
                summary.update(frames=frames, fps=options.fps, size=size)
        summary["bytes"] = output.stat().st_size
        summary["warnings"] = list(pair.notes)
    return summary
