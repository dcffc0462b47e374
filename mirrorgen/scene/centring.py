"""Off-centre cameras: roll images so the robot's initial TCP sits on the centre column.

A horizontal flip of an image reflects the scene about the *camera's plane*: the plane through
the camera centre spanned by the optical axis and the image's vertical axis, whose normal is
the camera's image x-axis. For robosuite's ``agentview`` that plane is world ``y = 0``, the
robot's own plane, so a flipped image is the mirror of the scene. For an off-centre camera it
is not. Following the MirrorDuo appendix, every image of a demo is **rolled horizontally** by
one integer number of columns so that the initial tool-centre point (``obs/robot0_eef_pos[0]``)
projects onto the image's vertical centre line; the flip of the rolled image then reflects
about the plane of a *re-centred* (virtually rotated) camera, which passes through the TCP.

No robosuite import: cameras are read from a dataset's ``model_file`` XML through
:func:`mirrorgen.scene.model.kinematic_model`.

Conventions
-----------
* Camera frame (MuJoCo): ``rotation`` is world-from-camera; its columns are the image x-axis
  (right), the image y-axis (up) and the camera z-axis; the camera looks along **-z**.
* Pixels ``(u, v)`` are in *index* coordinates of the **upright** image as robomimic stores it
  (MuJoCo renders bottom-up; robomimic flips rows, so row 0 is the top): ``u`` runs along the
  columns left to right, ``v`` along the rows top to bottom, and the centre of pixel
  ``[row, col]`` is ``(u, v) = (col, row)``. The principal point is the image centre
  ``((W-1)/2, (H-1)/2)`` and ``f = (H/2) / tan(fovy/2)`` pixels (square pixels: MuJoCo's
  horizontal field of view follows from the aspect ratio). So ``u = (W-1)/2 + f x/d``,
  ``v = (H-1)/2 - f y/d`` for a camera-frame point ``(x, y, -d)``. robosuite's
  ``camera_utils.get_camera_transform_matrix`` uses ``cx = W/2, cy = H/2`` (pixel-corner
  coordinates of the upright image): its ``(u, v)`` are ours plus 0.5.
* A roll by ``shift`` columns is ``np.roll(images, shift, axis=W)``: the content of column
  ``j`` moves to column ``j + shift`` (positive = to the right). The ``|shift|`` columns that
  wrap around (``filled_columns``: ``[0, shift)`` for a positive shift, ``[W + shift, W)`` for
  a negative one) are overwritten with ``fill`` (default 0, black) so that they are marked,
  not wrapped content.
* :func:`centring_shift` rounds ``(W-1)/2 - u_tcp`` to the nearest integer, **halves toward
  zero** (the smaller roll; values within 1e-6 px of a half count as halves). Rounding is an
  odd function, so a mirrored demo (TCP at the mirrored column) gets exactly the negated shift.
  After the roll the TCP is within 0.5 px of the centre line ``(W-1)/2`` (for even ``W`` that
  line lies between two columns).

The re-centred plane (derivation)
---------------------------------
Let ``c = (W-1)/2``. Flipping the rolled image maps rolled column ``j`` to ``W-1-j = 2c - j``;
rolled column ``j`` shows original column ``j - shift``. For the flipped twin to be what the
same pipeline produces in the mirrored scene (``flip(roll(I)) = roll(I*)``, with ``I*`` the
original camera's image of the mirrored scene), ``I*`` at original column ``u`` must show
``I`` at column ``2 u0 - u`` with ``u0 = c - shift``: the flip is about original column
``u0``, the column that lands on the centre line after the roll. The mirror plane whose image
is that column is exact: in a pinhole camera a plane through the camera centre containing the
image y-axis projects onto a single vertical line, so the plane is spanned by the image
y-axis ``Y`` and the ray ``a X + F`` through column ``u0`` (``F = -Z`` the optical axis,
``a = (u0 - c)/f = -shift/f``). Its normal is ``X - a F`` (normalised), its point the camera
centre. Equivalently it is :func:`camera_mirror_plane` of the camera rotated about its image
y-axis by ``psi = atan(shift / f)`` (right-hand rule, positive = turning left), whose optical
axis goes through column ``u0`` (:func:`centred_camera`).

The approximation is in the *images*, not in the plane. A roll is exactly a rotation about
the image y-axis only for a cylindrical projection (``u = c + f * azimuth``); a pinhole has
``u = c + f tan(azimuth)``, so a roll deviates from the rotated camera's image even on the
centre row, and more so toward the image corners (``v`` also depends on the azimuth). For the
mirror: a ray at normalised ``(x, y)`` (azimuth ``alpha = atan x``) reflected about the
centred plane (azimuth ``phi = atan a``) lands at ``x' = tan(2 phi - alpha)``,
``y' = y cos(alpha) / cos(2 phi - alpha)``, whereas roll-then-flip puts it at ``x' = 2a - x``,
``y' = y``. The two agree exactly on the fold column (``alpha = phi``) and for ``shift = 0``
(a plain flip about the optical axis is exact, ``tan`` being odd); the error is of order
``f |phi| (alpha - phi)^2`` horizontally plus a vertical part growing with ``|y|``.
:func:`roll_approximation_error` evaluates both (rotation and mirror) over the valid part of
the rolled image. For 84x84 at robosuite's default ``fovy = 45 deg`` (``f = 101.4 px``):

=====  ========  =========================  ==========================  =====================
shift  rotation  rotation error max / rms   mirror error max / rms      mirror error max
       (deg)     / centre row (px)          / centre row (px)           within +-10 px of
                                                                        the centre line (px)
=====  ========  =========================  ==========================  =====================
1      0.57      0.23 / 0.09 / 0.16         0.48 / 0.19 / 0.34          0.08
2      1.13      0.46 / 0.18 / 0.32         0.96 / 0.37 / 0.68          0.16
5      2.82      1.10 / 0.43 / 0.75         2.46 / 0.89 / 1.74          0.40
10     5.63      2.01 / 0.76 / 1.31         5.10 / 1.71 / 3.61          0.79
20     11.16     3.21 / 1.14 / 1.81         10.8 / 3.51 / 7.64          1.57
=====  ========  =========================  ==========================  =====================

So near the TCP (the centre line after rolling) the rolled twin is sub-pixel accurate for
shifts up to about 10 px, while at the image edges the mirror is off by about half the shift
(in pixels): centring suits cameras that are moderately off-centre, not strongly yawed ones.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.reflection import Plane, angle_between_planes_deg, plane_distance_at
from mirrorgen.geometry.rotations import as_array
from mirrorgen.scene.mjcf import kinematic_model, mj_name

__all__ = [
    "PinholeCamera",
    "camera_from_model",
    "project_points",
    "pixel_rays",
    "centring_shift",
    "filled_columns",
    "roll_images",
    "centre_live_image",
    "camera_mirror_plane",
    "centred_camera",
    "centred_camera_plane",
    "roll_approximation_error",
    "plane_agreement",
]


# ---------------------------------------------------------------------------------------
# The camera
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A MuJoCo camera as a pinhole model for ``height x width`` images.

    ``rotation`` (3, 3) is world-from-camera in MuJoCo's convention (columns: image right,
    image up, backwards; the camera looks along -z). ``world_fixed`` is False for cameras
    that move with the robot or track a body (e.g. ``robot0_eye_in_hand``); their pose is
    the one at the configuration they were read at, and centring refuses them.
    """

    name: str
    position: np.ndarray
    rotation: np.ndarray
    fovy_deg: float
    height: int
    width: int
    body: str = "world"
    world_fixed: bool = True

    def __post_init__(self):
        p = as_array(self.position, (3,), "position")
        r = as_array(self.rotation, (3, 3), "rotation")
        if p.ndim != 1 or r.ndim != 2:
            raise MirrorgenError("camera position must be (3,) and rotation (3, 3)", key="camera")
        if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise MirrorgenError(f"camera {self.name!r}: rotation is not a proper rotation matrix", key="camera")
        h, w = int(self.height), int(self.width)
        if h != self.height or w != self.width or h < 1 or w < 1:
            raise MirrorgenError(f"image size must be positive integers, got {self.height}x{self.width}",
                                 key="camera")
        if not 0.0 < float(self.fovy_deg) < 180.0:
            raise MirrorgenError(f"camera {self.name!r}: fovy must be in (0, 180) degrees, got {self.fovy_deg}",
                                 key="camera")
        p.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "height", h)
        object.__setattr__(self, "width", w)
        object.__setattr__(self, "fovy_deg", float(self.fovy_deg))

    @property
    def focal_px(self) -> float:
        """``f = (H/2) / tan(fovy/2)`` in pixels (same horizontally and vertically)."""
        return 0.5 * self.height / np.tan(np.radians(self.fovy_deg) / 2.0)

    @property
    def principal_point(self) -> tuple[float, float]:
        """``(cx, cy) = ((W-1)/2, (H-1)/2)``: the image centre in pixel-index coordinates."""
        return (self.width - 1) / 2.0, (self.height - 1) / 2.0

    @property
    def centre_column(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def x_axis(self) -> np.ndarray:
        """Image right, in the world."""
        return self.rotation[:, 0].copy()

    @property
    def y_axis(self) -> np.ndarray:
        """Image up, in the world."""
        return self.rotation[:, 1].copy()

    @property
    def forward(self) -> np.ndarray:
        """The optical axis (viewing direction, MuJoCo's -z), in the world."""
        return -self.rotation[:, 2]

    @property
    def intrinsic_matrix(self) -> np.ndarray:
        """3x3 ``K`` mapping ``(x_right, y_down, depth)`` to homogeneous upright pixels ``(u, v, 1)``."""
        cx, cy = self.principal_point
        f = self.focal_px
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


_CAM_FIXED = int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)


def _label(model, obj, i) -> str:
    """A MuJoCo object's name, or ``#i`` for an unnamed one (for messages)."""
    return mj_name(model, obj, i) or f"#{int(i)}"


def _camera_names(model) -> list[str]:
    return [_label(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]


def _moves_with(model, cid: int) -> str | None:
    """Why camera ``cid`` is not fixed in the world, or None if it is."""
    mode = int(model.cam_mode[cid])
    body = int(model.cam_bodyid[cid])
    if mode != _CAM_FIXED:
        mode_name = mujoco.mjtCamLight(mode).name.replace("mjCAMLIGHT_", "").lower()
        return f"it uses mode {mode_name!r} (follows body {_label(model, mujoco.mjtObj.mjOBJ_BODY, body)!r})"
    b = body
    while b > 0:
        if int(model.body_jntnum[b]) > 0 or int(model.body_mocapid[b]) >= 0:
            return (f"it is mounted on body {_label(model, mujoco.mjtObj.mjOBJ_BODY, body)!r}, which moves "
                    f"(joint or mocap on {_label(model, mujoco.mjtObj.mjOBJ_BODY, b)!r})")
        b = int(model.body_parentid[b])
    return None


def camera_from_model(xml_string: str, camera_name: str, height: int, width: int, *,
                      qpos=None) -> PinholeCamera:
    """The pinhole model of camera ``camera_name`` in a robomimic ``model_file`` XML.

    The XML is compiled without its asset files (:func:`mirrorgen.scene.model.kinematic_model`).
    World-fixed cameras do not depend on the configuration; a camera on a moving body (an
    eye-in-hand camera) is returned at ``qpos`` (default: the model's ``qpos0``) with
    ``world_fixed=False``. Raises :class:`MirrorgenError` (key ``model_file``) if the camera
    does not exist (the message lists the cameras that do) or is orthographic / specified by
    sensor intrinsics instead of ``fovy``.
    """
    model = kinematic_model(xml_string)
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, str(camera_name))
    if cid < 0:
        names = _camera_names(model)
        raise MirrorgenError(f"camera {camera_name!r} is not in the model",
                             key="model_file",
                             hint="cameras in the model: " + (", ".join(names) if names else "none"))
    if hasattr(model, "cam_orthographic") and int(model.cam_orthographic[cid]):
        raise MirrorgenError(f"camera {camera_name!r} is orthographic; only perspective cameras are supported",
                             key="model_file")
    if hasattr(model, "cam_sensorsize") and np.any(np.asarray(model.cam_sensorsize[cid]) > 0):
        raise MirrorgenError(f"camera {camera_name!r} is specified by sensorsize/focal intrinsics; only "
                             "fovy cameras are supported", key="model_file",
                             hint="robosuite cameras use fovy")
    data = mujoco.MjData(model)
    if qpos is not None:
        q = np.asarray(qpos, dtype=float).reshape(-1)
        if q.shape != (model.nq,):
            raise MirrorgenError(f"qpos must have {model.nq} entries, got {q.shape[0]}", key="qpos")
        data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_camlight(model, data)
    body = _label(model, mujoco.mjtObj.mjOBJ_BODY, model.cam_bodyid[cid])
    return PinholeCamera(
        name=str(camera_name),
        position=data.cam_xpos[cid].copy(),
        rotation=data.cam_xmat[cid].reshape(3, 3).copy(),
        fovy_deg=float(model.cam_fovy[cid]),
        height=height,
        width=width,
        body=body,
        world_fixed=_moves_with(model, cid) is None,
    )


def _require_world_fixed(camera: PinholeCamera) -> None:
    if not camera.world_fixed:
        raise MirrorgenError(
            f"camera {camera.name!r} is not fixed in the world (mounted on {camera.body!r}); centring rolls every "
            "frame of a demo by one offset, which only makes sense for a static third-person camera",
            key="camera", hint="eye-in-hand images are mirrored by a plain flip; do not centre them")


# ---------------------------------------------------------------------------------------
# Projection
# ---------------------------------------------------------------------------------------

def _camera_coords(camera: PinholeCamera, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = as_array(points, (3,), "points")
    local = (p - camera.position) @ camera.rotation  # camera-frame coordinates (x right, y up, z back)
    return local[..., 0], local[..., 1], -local[..., 2]


def project_points(camera: PinholeCamera, points_world) -> np.ndarray:
    """World points ``(..., 3)`` -> upright pixel coordinates ``(..., 2)`` as ``(u, v)``.

    ``u`` along columns (left to right), ``v`` along rows (top to bottom) of the image as
    robomimic stores it, in pixel-index coordinates (see the module docstring). Points on or
    behind the camera plane (depth <= 0) give ``nan``.
    """
    x, y, depth = _camera_coords(camera, points_world)
    cx, cy = camera.principal_point
    f = camera.focal_px
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = depth > 0
        safe = np.where(ok, depth, 1.0)
        u = np.where(ok, cx + f * x / safe, np.nan)
        v = np.where(ok, cy - f * y / safe, np.nan)
    return np.stack([u, v], axis=-1)


def pixel_rays(camera: PinholeCamera, uv) -> np.ndarray:
    """Unit world directions ``(..., 3)`` of the rays through upright pixels ``uv`` ``(..., 2)``."""
    uv = as_array(uv, (2,), "uv")
    cx, cy = camera.principal_point
    f = camera.focal_px
    x = (uv[..., 0] - cx) / f
    y = -(uv[..., 1] - cy) / f
    d = x[..., None] * camera.x_axis + y[..., None] * camera.y_axis + camera.forward
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


# ---------------------------------------------------------------------------------------
# The roll
# ---------------------------------------------------------------------------------------

#: Within this many pixels of a half, a value counts as a tie (projection round-off).
_TIE_PX = 1e-6


def _round_half_toward_zero(x: float) -> int:
    return int(np.sign(x) * np.ceil(abs(x) - 0.5 - _TIE_PX))


def centring_shift(camera: PinholeCamera, tcp_world) -> int:
    """Integer column roll that moves the TCP's projection onto the centre line ``(W-1)/2``.

    ``shift = round((W-1)/2 - u_tcp)``, halves (within 1e-6 px) rounded toward zero; positive
    moves the image content right. Afterwards ``|u_tcp + shift - (W-1)/2| <= 0.5``. Use the TCP of the
    demo's first step (``obs/robot0_eef_pos[0]``) and the same shift for every frame.
    Raises if the camera is not world-fixed or the TCP is behind the camera or outside the
    image.
    """
    _require_world_fixed(camera)
    tcp = as_array(tcp_world, (3,), "tcp_world")
    if tcp.ndim != 1:
        raise MirrorgenError(f"tcp_world must be a single 3-vector, got shape {tcp.shape}", key="tcp_world")
    u, v = project_points(camera, tcp)
    if not np.isfinite(u):
        raise MirrorgenError(f"the TCP {tcp.round(4).tolist()} is behind camera {camera.name!r}", key="camera")
    if not (-0.5 <= u <= camera.width - 0.5 and -0.5 <= v <= camera.height - 0.5):
        raise MirrorgenError(f"the TCP projects outside camera {camera.name!r}'s image "
                             f"(u={u:.1f}, v={v:.1f} for {camera.height}x{camera.width})", key="camera",
                             hint="centring needs the robot's initial TCP in view")
    return _round_half_toward_zero(camera.centre_column - float(u))


def filled_columns(width: int, shift: int) -> slice:
    """The columns a roll by ``shift`` fills (the wrapped-in strip): ``[0, s)`` or ``[W+s, W)``."""
    s = int(shift)
    if s >= 0:
        return slice(0, s)
    return slice(width + s, width)


def _check_shift(shift, width: int) -> int:
    if isinstance(shift, (bool, np.bool_)) or not float(shift).is_integer():
        raise MirrorgenError(f"shift must be an integer number of columns, got {shift!r}", key="shift")
    s = int(shift)
    if abs(s) >= width:
        raise MirrorgenError(f"|shift| = {abs(s)} must be smaller than the image width {width}", key="shift")
    return s


def roll_images(images, shift: int, fill=0) -> np.ndarray:
    """``np.roll(images, shift, axis=2)`` for ``(T, H, W, C)`` images, wrapped-in strip set to ``fill``.

    Exact and pure (a new array of the same dtype; the input is not touched). ``fill`` is a
    scalar or one value per channel and must be representable in the dtype. The filled
    columns are :func:`filled_columns` ``(W, shift)``.
    """
    imgs = np.asarray(images)
    if imgs.ndim != 4:
        raise MirrorgenError(f"images must have shape (T, H, W, C), got {imgs.shape}", key="images")
    W = imgs.shape[2]
    s = _check_shift(shift, W)
    fill_arr = np.asarray(fill)
    if fill_arr.ndim > 1 or (fill_arr.ndim == 1 and fill_arr.shape[0] != imgs.shape[3]):
        raise MirrorgenError(f"fill must be a scalar or have one value per channel ({imgs.shape[3]}), "
                             f"got shape {fill_arr.shape}", key="fill")
    cast = fill_arr.astype(imgs.dtype)
    if not np.array_equal(cast, fill_arr):
        raise MirrorgenError(f"fill {fill!r} is not representable in {imgs.dtype}", key="fill")
    out = np.empty_like(imgs)
    if s > 0:
        out[:, :, s:] = imgs[:, :, :W - s]
    elif s < 0:
        out[:, :, :W + s] = imgs[:, :, -s:]
    else:
        out[...] = imgs
    out[:, :, filled_columns(W, s)] = cast
    return out


def centre_live_image(image, shift: int, fill=0) -> np.ndarray:
    """Centre one live ``(H, W, C)`` camera image at deployment, exactly as the twin's images were.

    A policy trained on centred (and mirrored) images must see live images centred the same
    way. Compute the shift once for the camera, not per frame: either read it from the
    twin's provenance (the shift recorded there for the camera, the value the demos were
    rolled by) or, for a new calibration, from the robot's initial TCP position and the
    camera's pose and field of view with :func:`centring_shift` (``camera_from_model`` reads
    both from a robosuite model XML; a real camera needs its extrinsics in the robot base frame
    and its vertical field of view at the training resolution). Then roll every incoming frame by
    that same shift with this function, before resizing or cropping for the policy, with the
    same ``fill``; the strip of ``|shift|`` columns on one edge carries no image content.
    The image must be upright (row 0 at the top), at the resolution the shift was computed for.
    """
    img = np.asarray(image)
    if img.ndim != 3:
        raise MirrorgenError(f"image must have shape (H, W, C), got {img.shape}", key="image")
    return roll_images(img[None], shift, fill=fill)[0]


# ---------------------------------------------------------------------------------------
# Mirror planes
# ---------------------------------------------------------------------------------------

def camera_mirror_plane(camera: PinholeCamera) -> Plane:
    """The plane a horizontal flip of the camera's image reflects about.

    Normal: the image x-axis in the world; point: the camera centre.
    """
    return Plane.from_normal_point(camera.x_axis, camera.position)


def centred_camera(camera: PinholeCamera, shift: int) -> PinholeCamera:
    """The virtual camera the rolled image approximates: rotated about its image y-axis by
    ``atan(shift / f)`` so that its optical axis is the ray through original column
    ``(W-1)/2 - shift``. Same centre, fov and size."""
    _require_world_fixed(camera)
    s = _check_shift(shift, camera.width)
    a = -s / camera.focal_px
    fwd = a * camera.x_axis + camera.forward
    fwd /= np.linalg.norm(fwd)
    x = camera.x_axis - a * camera.forward
    x /= np.linalg.norm(x)
    y = camera.y_axis
    rot = np.column_stack([x, y, -fwd])
    return PinholeCamera(name=f"{camera.name}_centred", position=camera.position, rotation=rot,
                         fovy_deg=camera.fovy_deg, height=camera.height, width=camera.width,
                         body=camera.body, world_fixed=True)


def centred_camera_plane(camera: PinholeCamera, shift: int) -> Plane:
    """The plane that flipping the image *rolled by* ``shift`` reflects about.

    Exactly the plane through the camera centre containing the image y-axis and the ray
    through original column ``(W-1)/2 - shift`` (the column the roll puts on the centre line):
    normal ``X - a F`` with ``a = -shift/f``. See the module docstring for the derivation and
    for the (image-side) approximation error.
    """
    return camera_mirror_plane(centred_camera(camera, shift))


def roll_approximation_error(camera: PinholeCamera, shift: int, *, within_px: float | None = None
                             ) -> dict[str, float]:
    """How far the roll is from what it stands for, in pixels (see the module docstring).

    * ``rotation_*``: the rolled image against the image :func:`centred_camera` would take
      (for each rolled pixel, where the centred camera's ray through it lands in the original
      image versus column ``u - shift`` of the same row);
    * ``mirror_*``: roll-then-flip against the exact reflection about
      :func:`centred_camera_plane` (for each original pixel surviving the roll, where its
      reflected ray projects versus column ``2 (c - shift) - u`` of the same row).

    Each as ``_max_px``, ``_rms_px`` and ``_centre_row_max_px`` (the largest on the centre
    row(s)), over the valid (not filled) part of the rolled image, or only over its columns
    within ``within_px`` of the centre line when given.
    """
    _require_world_fixed(camera)
    s = _check_shift(shift, camera.width)
    W, H = camera.width, camera.height
    c, cy = camera.centre_column, (H - 1) / 2.0
    rolled = np.arange(W, dtype=float)
    rolled = rolled[(rolled - s >= 0) & (rolled - s <= W - 1)]       # rolled columns with content
    if within_px is not None:
        rolled = rolled[np.abs(rolled - c) <= float(within_px)]
    rows = np.arange(H, dtype=float)
    uu, vv = np.meshgrid(rolled, rows)                                 # rolled-image pixels
    centre_rows = np.abs(rows - cy) <= 0.5
    virtual = centred_camera(camera, s)
    out: dict[str, float] = {}

    def summarise(prefix, err):
        out[f"{prefix}_max_px"] = float(np.nanmax(err))
        out[f"{prefix}_rms_px"] = float(np.sqrt(np.nanmean(err ** 2)))
        out[f"{prefix}_centre_row_max_px"] = float(np.nanmax(err[centre_rows]))

    # rolled pixel (u, v) shows original (u - s, v); the centred camera sees there:
    rays = pixel_rays(virtual, np.stack([uu, vv], axis=-1))
    exact = project_points(camera, camera.position + rays)
    summarise("rotation", np.linalg.norm(exact - np.stack([uu - s, vv], axis=-1), axis=-1))

    # original pixel (u, v) = (rolled - s, v); its mirror about the centred plane
    plane = camera_mirror_plane(virtual)
    uo = uu - s
    rays = pixel_rays(camera, np.stack([uo, vv], axis=-1))
    exact = project_points(camera, camera.position + plane.reflect_vectors(rays))
    summarise("mirror", np.linalg.norm(exact - np.stack([2.0 * (c - s) - uo, vv], axis=-1), axis=-1))
    return out


def plane_agreement(plane_a: Plane, plane_b: Plane, at_point) -> dict[str, float]:
    """``angle_deg`` between the planes and their ``distance_mm`` near ``at_point`` (3,) or (N, 3)
    (the largest over the points; see :func:`mirrorgen.reflection.plane_distance_at`)."""
    angle = float(angle_between_planes_deg(plane_a, plane_b))
    dist = float(np.max(plane_distance_at(plane_a, plane_b, at_point)))
    return {"angle_deg": angle, "distance_mm": dist * 1000.0}
