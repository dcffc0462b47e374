"""`mirrorgen mirror`: write the mirrored twin of a robomimic / MimicGen HDF5 file.

The twin has the input's schema exactly: the same groups, datasets (dtype, shape, chunks,
compression), attributes and demo names; only values change, each by its key's role
(:mod:`mirrorgen.mirror.roles`). Demos stream one at a time (memory bounded by the largest demo);
the output is written beside the target and renamed into place (:mod:`mirrorgen.io.atomic`).

Frames (robosuite 1.4): ``robot0_eef_pos`` is the world position of the gripper's
``grip_site`` (the OSC controller frame); ``robot0_eef_quat`` (xyzw) the world orientation of
the hand body, a constant rotation away from the site. Their tool-frame flips ``C`` come from
the robot's own mirror symmetry at its reference configuration: ``m = R(q_ref)^T n`` for each
frame, which is exactly what the mirrored simulator shows (the joint map is a symmetry of the
kinematics).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator

import h5py
import mujoco
import numpy as np

from mirrorgen import __version__
from mirrorgen.io import dataset
from mirrorgen.geometry.actions import (mirror_osc_pose_absolute, mirror_osc_pose_delta, mirror_osc_position,
                               mirror_osc_position_absolute)
from mirrorgen.io.atomic import atomic_output
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.joints import (mirror_joint_cos_sin, mirror_joint_positions, mirror_joint_velocities,
                              mirror_parallel_gripper)
from mirrorgen.geometry.poses import mirror_pos_quat_xyzw, mirror_pose_matrices
from mirrorgen.progress import progress_bar
from mirrorgen.geometry.reflection import Plane, angle_between_planes_deg, plane_distance_at
from mirrorgen.mirror.roles import RoleRegistry
from mirrorgen.scene.model import SceneModel
from mirrorgen.geometry.rotations import quat_xyzw_signs_like
from mirrorgen.scene.states import body_quats_xyzw, mirror_model_xml, mirror_states, object_symmetry_normals

log = logging.getLogger("mirrorgen")

HAND_BODY = "robot0_right_hand"
QUAT_TOL = 1e-3


@dataclass
class MirrorOptions:
    """What the user chose (CLI flags / config file)."""

    normal: tuple[float, float, float] | None = None
    point: tuple[float, float, float] | None = None
    camera: str = "agentview"
    rules: tuple[str, ...] = ()
    drop: tuple[str, ...] = ()
    overwrite: bool = False
    object_layout: str | None = None
    recentre: bool = False
    centre: str | None = None  # camera whose images are rolled so the initial TCP is centred


#: keys --recentre adds (HDF5 path in a demo group -> zarr key)
RECENTRED_KEYS = {
    "obs/robot0_eef_pose_recentred": "robot0_eef_pose_recentred",
    "actions_recentred_delta": "action_recentred_delta",
    "actions_recentred_relative": "action_recentred_relative",
}


@dataclass
class SceneFrames:
    """Per-model_file facts: the scene, the plane, and each frame's tool-frame normal."""

    scene: SceneModel
    plane: Plane
    site_normal: np.ndarray   # grip site frame, m = R_site(q_ref)^T n
    hand_normal: np.ndarray   # hand body frame, m = R_hand(q_ref)^T n
    hand_to_site: np.ndarray  # (3, 3) rotation of the grip site in the hand frame (constant)
    camera_check: dict[str, Any] = field(default_factory=dict)
    hand_sign: float = 1.0    # xquat_hand(q*) = hand_sign * (n ⊗ xquat_hand(q) ⊗ m_hand), for every q


def _frames_at_reference(scene: SceneModel, plane: Plane, camera: str) -> SceneFrames:
    m = scene.model
    d = mujoco.MjData(m)
    for j in scene.arm_joints:
        d.qpos[j.qpos_adr] = scene.q_ref[scene.arm_joints.index(j)]
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_camlight(m, d)
    n = plane.normal
    hid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY)
    hand = d.xmat[hid].reshape(3, 3).T @ n if hid >= 0 else None
    site = scene.tool_normal
    if site is None or hand is None:
        raise MirrorgenError(f"the model has no {'gripper0_grip_site' if site is None else HAND_BODY}",
                             key="model_file", hint="mirrorgen needs robosuite's single-arm naming")
    sid_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, scene.grip_site)
    hand_to_site = d.xmat[hid].reshape(3, 3).T @ d.site_xmat[sid_site].reshape(3, 3)
    check: dict[str, Any] = {"camera": camera}
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cid < 0:
        check["status"] = f"camera {camera!r} not in model_file"
    else:
        xmat = d.cam_xmat[cid].reshape(3, 3)
        cam_plane = Plane.from_normal_point(xmat[:, 0], d.cam_xpos[cid])  # image x-axis is the normal
        sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, scene.grip_site)
        at = d.site_xpos[sid].copy()
        angle = float(angle_between_planes_deg(cam_plane, plane))
        dist = float(np.max(plane_distance_at(cam_plane, plane, at)))
        check.update(angle_deg=round(angle, 4), distance_mm=round(dist * 1000, 3),
                     status="agrees" if angle <= 1.0 and dist <= 0.01 else "disagrees")
    q_hand = np.roll(d.xquat[hid], -1)  # xyzw; q_ref is its own mirror image
    formula = mirror_pos_quat_xyzw(np.zeros((1, 3)), q_hand[None], plane, hand)[1][0]
    sign = 1.0 if float(formula @ q_hand) >= 0.0 else -1.0
    return SceneFrames(scene, plane, np.asarray(site, float), np.asarray(hand, float), hand_to_site, check, sign)


def resolve_plane(scene: SceneModel, options: MirrorOptions) -> Plane:
    if options.normal is None and options.point is None:
        return scene.plane
    normal = options.normal if options.normal is not None else scene.plane.normal
    point = options.point if options.point is not None else scene.plane.point
    return Plane.from_normal_point(normal, point)


# ---------------------------------------------------------------------------------------------
# one demo
# ---------------------------------------------------------------------------------------------

@dataclass
class DemoContext:
    """Everything a role rule needs for one demo."""

    file: str
    demo: str
    frames: SceneFrames
    space: dataset.ActionSpace
    states: np.ndarray | None
    object_normals: dict[str, np.ndarray]
    sibling: Callable[[str], np.ndarray]
    object_layout: Any = None
    centre_key: str | None = None   # image key name (e.g. "frontview_image") rolled before the flip
    centre_shift: int = 0
    _mirrored: np.ndarray | None = field(default=None, repr=False)
    _xquat: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def plane(self) -> Plane:
        return self.frames.plane

    def error(self, key: str, message: str, hint: str | None = None) -> MirrorgenError:
        return MirrorgenError(message, file=self.file, demo=self.demo, key=key, hint=hint)

    def mirrored_states(self) -> np.ndarray:
        """The twin's MuJoCo states (computed once per demo; ``states`` and the sensor signs
        of the quaternion keys both come from them)."""
        if self._mirrored is None:
            try:
                self._mirrored = mirror_states(self.states, self.frames.scene, self.plane)
            except MirrorgenError as exc:
                raise self.error("states", exc.message, exc.hint) from None
        return self._mirrored

    def simulated_quats_xyzw(self, key: str, body: str) -> np.ndarray | None:
        """``(T, 4)`` xyzw: MuJoCo's ``xquat`` of ``body`` in the twin's own states for the rows
        of ``key`` (``obs/``: ``states[t]``; ``next_obs/``: ``states[t + 1]``, the last row
        unknown, NaN). None when the demo has no states."""
        if self.states is None:
            return None
        if body not in self._xquat:
            scene = self.frames.scene
            bodies = {HAND_BODY, body, *(o.body for o in scene.free_objects)}
            try:
                self._xquat.update(body_quats_xyzw(self.mirrored_states(), scene, sorted(bodies)))
            except MirrorgenError as exc:
                raise self.error(key, exc.message, exc.hint) from None
        q = self._xquat[body]
        if key.startswith("next_obs/"):
            return np.concatenate([q[1:], np.full((1, 4), np.nan)])
        return q


def _check_width(ctx: DemoContext, key: str, x: np.ndarray, width: int) -> None:
    if x.ndim != 2 or x.shape[1] != width:
        raise ctx.error(key, f"expected shape (T, {width}), got {x.shape}")


def _unit_quats(ctx: DemoContext, key: str, q: np.ndarray) -> None:
    norms = np.linalg.norm(q.reshape(-1, 4), axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_TOL)
    if bad.size:
        raise ctx.error(key, f"quaternion at step {int(bad[0])} has norm {norms[bad[0]]:.4f}, expected 1",
                        hint="the file is corrupt or the key is not a quaternion (use --rule/--drop)")


def _sibling_pair(ctx: DemoContext, key: str, suffix: str, other: str) -> np.ndarray:
    return ctx.sibling(key[: -len(suffix)] + other)


def _arm(ctx: DemoContext):
    s = ctx.frames.scene
    return s.q_ref, s.joint_signs


def rule_image(x, ctx, key):
    if x.ndim < 3:
        raise ctx.error(key, f"image role needs (T, H, W[, C]) arrays, got shape {x.shape}")
    return flip_width(centred(x, ctx, key))


def flip_width(x: np.ndarray) -> np.ndarray:
    """``x[:, :, ::-1]`` as a new contiguous array. uint8 (T, H, W, C<=4) images go through
    OpenCV's vectorised flip of the (T*H, W, C) rows, faster than numpy's strided copy of
    3-byte pixels (same bytes; 0.14 s instead of 0.54 s for 50 Stack demos, bench/)."""
    if x.dtype == np.uint8 and x.ndim == 4 and 1 <= x.shape[3] <= 4 and x.size and x.flags.c_contiguous:
        import cv2

        T, H, W, C = x.shape
        return cv2.flip(x.reshape(T * H, W, C), 1).reshape(T, H, W, C)
    return np.ascontiguousarray(x[:, :, ::-1])


def centred(x, ctx, key):
    """``--centre``: the camera's images rolled so the demo's initial TCP is on the centre line."""
    if ctx.centre_key is None or key.rsplit("/", 1)[-1] != ctx.centre_key:
        return x
    from mirrorgen.scene.centring import roll_images

    return roll_images(x, ctx.centre_shift)


def rule_eef_pos(x, ctx, key):
    _check_width(ctx, key, x, 3)
    return ctx.plane.reflect_points(x)


def _quat_rule(x, ctx, key, normal):
    _check_width(ctx, key, x, 4)
    _unit_quats(ctx, key, x)
    return mirror_pos_quat_xyzw(np.zeros((len(x), 3)), x, ctx.plane, normal)[1]


def rule_eef_quat(x, ctx, key):
    """The hand body's ``xquat`` (xyzw) in the twin: the mirrored rotation with the sign MuJoCo's
    forward kinematics of the twin's state gives (without states: the sign that holds for
    every configuration, found at the reference one)."""
    q = _quat_rule(x, ctx, key, ctx.frames.hand_normal)
    ref = ctx.simulated_quats_xyzw(key, HAND_BODY)
    if ref is None:
        return q * ctx.frames.hand_sign
    return quat_xyzw_signs_like(q, ref)


def rule_site_pose(x, ctx, key):
    if x.shape[1:] != (4, 4):
        raise ctx.error(key, f"expected (T, 4, 4) poses, got {x.shape}")
    m = ctx.frames.site_normal
    return mirror_pose_matrices(x, ctx.plane, np.eye(3) - 2 * np.outer(m, m))


def rule_object_pose(x, ctx, key):
    if x.shape[1:] != (4, 4):
        raise ctx.error(key, f"expected (T, 4, 4) poses, got {x.shape}")
    body = _match_object(ctx, key, x[0, :3, 3])
    m = ctx.object_normals[body]
    return mirror_pose_matrices(x, ctx.plane, np.eye(3) - 2 * np.outer(m, m))


def _match_object(ctx: DemoContext, key: str, pos0: np.ndarray) -> str:
    """The free object whose start position (from states[0]) is this pose's start position."""
    if ctx.states is None:
        raise ctx.error(key, "object poses need the demo's states to identify the object")
    scene = ctx.frames.scene
    best, dist = None, np.inf
    for o in scene.free_objects:
        p = ctx.states[0, 1 + o.qpos_adr: 4 + o.qpos_adr]
        dd = float(np.linalg.norm(p - pos0))
        if dd < dist:
            best, dist = o.body, dd
    if best is None or dist > 0.01:
        raise ctx.error(key, f"no free object starts at {np.round(pos0, 4).tolist()} (closest {dist * 1000:.1f} mm)",
                        hint="pass --rule KEY=ROLE or --drop KEY")
    return best


def rule_gripper(x, ctx, key):
    _check_width(ctx, key, x, 2)
    return mirror_parallel_gripper(x)


def rule_joint_pos(x, ctx, key):
    q_ref, s = _arm(ctx)
    _check_width(ctx, key, x, len(s))
    return mirror_joint_positions(x, q_ref, s)


def rule_joint_vel(x, ctx, key):
    q_ref, s = _arm(ctx)
    _check_width(ctx, key, x, len(s))
    return mirror_joint_velocities(x, s)


def rule_joint_cos(x, ctx, key):
    q_ref, s = _arm(ctx)
    _check_width(ctx, key, x, len(s))
    sin = _sibling_pair(ctx, key, "_cos", "_sin")
    return mirror_joint_cos_sin(x, sin, q_ref, s)[0]


def rule_joint_sin(x, ctx, key):
    q_ref, s = _arm(ctx)
    _check_width(ctx, key, x, len(s))
    cos = _sibling_pair(ctx, key, "_sin", "_cos")
    return mirror_joint_cos_sin(cos, x, q_ref, s)[1]


def rule_world_point(x, ctx, key):
    _check_width(ctx, key, x, 3)
    return ctx.plane.reflect_points(x)


def rule_world_vector(x, ctx, key):
    _check_width(ctx, key, x, 3)
    return ctx.plane.reflect_vectors(x)


def rule_world_pseudovector(x, ctx, key):
    _check_width(ctx, key, x, 3)
    return -ctx.plane.reflect_vectors(x)


def rule_object(x, ctx, key):
    from mirrorgen.scene.object_state import mirror_object_obs, sensor_quat_bodies

    if ctx.object_layout is None:
        raise ctx.error(key, "the object-state layout of this environment is unknown",
                        hint="pass --object-layout FILE.json, or --drop obs/object")
    try:
        refs = {}
        for name, body in sensor_quat_bodies(ctx.object_layout).items():
            ref = ctx.simulated_quats_xyzw(key, body)
            if ref is not None:
                refs[name] = ref
        return mirror_object_obs(x, ctx.object_layout, ctx.plane, object_normals=ctx.object_normals,
                                 eef_tool_normal=ctx.frames.hand_normal, sensor_quats_xyzw=refs)
    except MirrorgenError as exc:
        raise ctx.error(key, exc.message, exc.hint) from None


def rule_actions(x, ctx, key):
    sp = ctx.space
    if x.ndim != 2 or x.shape[1] < sp.arm_dims:
        raise ctx.error(key, f"{sp.name} actions need at least {sp.arm_dims} columns, got shape {x.shape}")
    m = ctx.frames.site_normal
    if sp.controller == "OSC_POSE":
        if sp.delta:
            return mirror_osc_pose_delta(x, ctx.plane.linear)
        return mirror_osc_pose_absolute(x, ctx.plane, np.eye(3) - 2 * np.outer(m, m))
    if sp.delta:
        return mirror_osc_position(x, ctx.plane.linear)
    return mirror_osc_position_absolute(x, ctx.plane)


def rule_states(x, ctx, key):
    return ctx.mirrored_states()


def rule_unchanged(x, ctx, key):
    return x


def rule_recentred_pose(x, ctx, key):
    from mirrorgen.geometry.recentre import RHO

    _check_width(ctx, key, x, 9)
    return x * RHO


def rule_recentred_action(x, ctx, key):
    from mirrorgen.geometry.recentre import RHO

    if x.ndim != 2 or x.shape[1] < 9:
        raise ctx.error(key, f"expected (T, 9 + gripper), got {x.shape}")
    out = x.copy()
    out[:, :9] *= RHO
    return out


RULES: dict[str, Callable[[np.ndarray, DemoContext, str], np.ndarray]] = {
    "image": rule_image, "eef_pos": rule_eef_pos, "eef_quat": rule_eef_quat, "site_pose": rule_site_pose,
    "object_pose": rule_object_pose, "gripper_qpos": rule_gripper, "gripper_qvel": rule_gripper,
    "joint_pos": rule_joint_pos, "joint_pos_cos": rule_joint_cos, "joint_pos_sin": rule_joint_sin,
    "joint_vel": rule_joint_vel, "world_point": rule_world_point, "world_vector": rule_world_vector,
    "world_pseudovector": rule_world_pseudovector, "object": rule_object, "actions": rule_actions,
    "states": rule_states, "unchanged": rule_unchanged, "recentred_pose": rule_recentred_pose,
    "recentred_action": rule_recentred_action,
}


def site_poses(eef_pos: np.ndarray, eef_quat_xyzw: np.ndarray, frames: SceneFrames) -> np.ndarray:
    """World-from-site poses from robosuite's observations (site position, hand quaternion)."""
    from mirrorgen.geometry.poses import pose_matrices
    from mirrorgen.geometry.rotations import quat_xyzw_to_matrix

    return pose_matrices(eef_pos, quat_xyzw_to_matrix(eef_quat_xyzw) @ frames.hand_to_site)


def recentred_arrays(arrays: dict[str, np.ndarray], frames: SceneFrames, ref, space: dataset.ActionSpace,
                     controller_config) -> dict[str, np.ndarray]:
    """``--recentre`` keys of one demo from its (original or mirrored) arrays."""
    from mirrorgen.geometry.controller_targets import osc_targets
    from mirrorgen.geometry.recentre import recentred_vectors

    out = {}
    for group in ("obs", "next_obs"):
        if f"{group}/robot0_eef_pos" in arrays:
            X = site_poses(arrays[f"{group}/robot0_eef_pos"], arrays[f"{group}/robot0_eef_quat"], frames)
            if group == "obs":
                X_obs = X
            out[f"{group}/robot0_eef_pose_recentred"] = recentred_vectors(X, X, ref)["pose"]
    actions = arrays["actions"]
    targets = osc_targets(X_obs[:, :3, 3], X_obs[:, :3, :3], actions, controller_config)
    v = recentred_vectors(X_obs, targets, ref)
    grip = actions[:, space.arm_dims:]
    out["actions_recentred_delta"] = np.concatenate([v["delta"], grip], axis=1)
    out["actions_recentred_relative"] = np.concatenate([v["relative"], grip], axis=1)
    return out


# ---------------------------------------------------------------------------------------------
# the whole file
# ---------------------------------------------------------------------------------------------

def file_digest(path: str | Path, block: int = 1 << 24) -> str:
    """BLAKE2b of the file's bytes: identifies the exact source of a twin."""
    h = hashlib.blake2b(digest_size=20)
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return "blake2b:" + h.hexdigest()


def _datasets(group: h5py.Group, prefix: str = "") -> Iterator[tuple[str, h5py.Dataset]]:
    for name, obj in group.items():
        path = f"{prefix}{name}"
        if isinstance(obj, h5py.Dataset):
            yield path, obj
        elif isinstance(obj, h5py.Group):
            yield from _datasets(obj, path + "/")


def _creation_kwargs(src: h5py.Dataset) -> dict[str, Any]:
    kw: dict[str, Any] = {"dtype": src.dtype}
    if src.chunks is not None:
        kw.update(chunks=src.chunks, maxshape=src.maxshape)
    if src.compression is not None:
        kw.update(compression=src.compression, compression_opts=src.compression_opts)
    if src.shuffle:
        kw["shuffle"] = True
    if src.fletcher32:
        kw["fletcher32"] = True
    if src.scaleoffset is not None:
        kw["scaleoffset"] = src.scaleoffset
    return kw


def _copy_attrs(src, dst, skip: tuple[str, ...] = ()) -> None:
    for k, v in src.attrs.items():
        if k not in skip:
            dst.attrs[k] = v


def _check_links(grp: h5py.Group, file: str, demo: str, prefix: str = "") -> None:
    """Refuse external links (they read other files) and dangling soft links inside a demo."""
    for key in grp.keys():
        path = prefix + key
        link = grp.get(key, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            raise MirrorgenError(f"is an external link to {link.filename}:{link.path}; mirrorgen does not follow "
                                 "links out of the input file", file=file, demo=demo, key=path)
        if isinstance(link, h5py.SoftLink) and grp.get(key) is None:
            raise MirrorgenError(f"is a broken soft link to {link.path}", file=file, demo=demo, key=path)
        obj = grp.get(key)
        if isinstance(obj, h5py.Group):
            _check_links(obj, file, demo, path + "/")


def _memory_bytes() -> int:
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return 1 << 36


def _check_loadable(ds: h5py.Dataset, file: str, demo: str, key: str) -> None:
    """A key is loaded whole: refuse declared sizes no machine can hold (hostile or corrupt files)."""
    nbytes = int(ds.size) * ds.dtype.itemsize
    if nbytes > _memory_bytes() // 2:
        raise MirrorgenError(f"declares {ds.shape} {ds.dtype} = {nbytes / 2**30:.1f} GiB, more than half this "
                             "machine's memory", file=file, demo=demo, key=key,
                             hint="the file is corrupt or hostile")


class TwinBuilder:
    """Mirror one file demo by demo. ``plan()`` checks everything it can before any writing."""

    def __init__(self, src: str | Path, options: MirrorOptions):
        self.src = Path(src)
        self.options = options
        self.registry = RoleRegistry.from_options(options.rules, options.drop)
        self._scenes: dict[str, SceneFrames] = {}
        self._layout = None
        self.reference = None

    # -- planning ----------------------------------------------------------------------------
    def plan(self, f: h5py.File, *, reference=None) -> dict[str, Any]:
        """Check the whole file's schema and roles; ``reference`` skips recomputing the
        ``--recentre`` frame (workers get the parent's)."""
        file = str(self.src)
        names = dataset.demo_names(f)
        if not names:
            raise MirrorgenError("no demo_<i> groups under data/", file=file)
        self.env_args = dataset.env_args(f, file)
        self.space = dataset.action_space(self.env_args, file)
        for top in f.keys():
            if top not in ("data", "mask"):
                raise MirrorgenError(f"unexpected top-level entry {top!r}", file=file, key=top,
                                     hint="mirrorgen mirrors robomimic files (data/, mask/)")
        extra = [k for k in f["data"].keys() if k not in names]
        if extra:
            raise MirrorgenError(f"unexpected entries under data/: {extra[:5]}", file=file, key=f"data/{extra[0]}")
        roles: dict[str, str] = {}
        for name in names:
            grp = f["data"][name]
            if not isinstance(grp, h5py.Group):
                raise MirrorgenError("demo is not a group", file=file, demo=name)
            _check_links(grp, file, name)
            dataset.actions_rows(grp, file=file, demo=name)
            if not isinstance(grp.get("obs"), h5py.Group):
                raise MirrorgenError("demo has no obs group", file=file, demo=name, key="obs",
                                     hint="robomimic demos keep their observations in obs/")
            if "model_file" not in grp.attrs and "states" in grp:
                raise MirrorgenError("demo has states but no model_file attribute", file=file, demo=name,
                                     key="model_file", hint="re-record it, or --drop states")
            for path, _ in _datasets(grp):
                roles[path] = self.registry.require(path, file=file, demo=name)
        self.names = names
        self.roles = roles
        if "object" in roles.values():
            self._load_layout()
        if self.options.recentre:
            self.reference = reference if reference is not None else self._reference_frame(f)
        return {"demos": len(names), "roles": roles}

    def planned(self) -> dict[str, Any]:
        """The checked plan, for workers (:meth:`adopt`)."""
        return {"names": self.names, "roles": self.roles, "env_args": self.env_args, "space": self.space,
                "reference": self.reference}

    def adopt(self, f: h5py.File, planned: dict[str, Any]) -> None:
        """Take the parent's plan instead of :meth:`plan`, which reads every demo's metadata
        again (O(demos) in every worker: 0.25 s per worker for 50 demos). The demo names are
        still checked, so a worker that sees a different file (a Ray node) fails cleanly."""
        if dataset.demo_names(f) != planned["names"]:
            raise MirrorgenError("a worker sees other demos in the input than the driver (the file changed, or "
                                 "differs on this node)", file=str(self.src))
        self.names, self.roles = planned["names"], planned["roles"]
        self.env_args, self.space, self.reference = planned["env_args"], planned["space"], planned["reference"]
        if "object" in self.roles.values():
            self._load_layout()

    def _reference_frame(self, f: h5py.File):
        """``--recentre``: one reference frame for the dataset, from the initial site poses of
        all demos *and their twins*. The union is mirror-symmetric, so its mean pose is an
        exact fixed point and the alignment's flip equals the robot's own (``RHO`` is exact)."""
        from mirrorgen.geometry.poses import mirror_pose_matrices
        from mirrorgen.geometry.recentre import reference_frame

        file = str(self.src)
        poses, frames = [], None
        for name in self.names:
            grp = f["data"][name]
            for key in ("obs/robot0_eef_pos", "obs/robot0_eef_quat"):
                if key not in grp:
                    raise MirrorgenError("--recentre needs the end-effector observations", file=file, demo=name,
                                         key=key)
            xml = grp.attrs.get("model_file")
            frames = self.frames_for(xml.decode() if isinstance(xml, bytes) else xml, name)
            poses.append(site_poses(grp["obs/robot0_eef_pos"][0][None], grp["obs/robot0_eef_quat"][0][None],
                                    frames)[0])
        X = np.array(poses)
        m = frames.site_normal
        Xm = mirror_pose_matrices(X, frames.plane, np.eye(3) - 2 * np.outer(m, m))
        both = np.concatenate([X, Xm])
        return reference_frame(both[:, :3, 3], both[:, :3, :3], frames.plane)

    def _load_layout(self) -> None:
        from mirrorgen.scene.object_state import load_object_layout

        try:
            self._layout = load_object_layout(self.env_args["env_name"], path=self.options.object_layout)
        except MirrorgenError as exc:
            raise MirrorgenError(exc.message, file=str(self.src), key="obs/object", hint=exc.hint) from None

    def frames_for(self, xml: str, demo: str) -> SceneFrames:
        key = hashlib.blake2b(xml.encode("utf-8", "replace"), digest_size=16).hexdigest()
        if key not in self._scenes:
            try:
                scene = SceneModel.from_xml(xml)
                plane = resolve_plane(scene, self.options)
                self._scenes[key] = _frames_at_reference(scene, plane, self.options.camera)
            except MirrorgenError as exc:
                raise MirrorgenError(exc.message, file=str(self.src), demo=demo, key="model_file",
                                     hint=exc.hint) from None
        return self._scenes[key]

    def provenance(self, f: h5py.File) -> dict[str, Any]:
        """What the twin records about how it was made (``data.attrs["mirrorgen"]``)."""
        first_name = self.names[0]
        xml = f["data"][first_name].attrs.get("model_file")
        if isinstance(xml, bytes):
            xml = xml.decode("utf-8", "replace")
        if not isinstance(xml, str) or not xml.strip():
            raise MirrorgenError("model_file attribute missing or empty", file=str(self.src), demo=first_name,
                                 key="model_file")
        first = self.frames_for(xml, first_name)
        return {
            "mirrorgen_version": __version__,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "source_file": self.src.name,
            "source_digest": file_digest(self.src),
            "source_mirrorgen": _json_attr(f["data"].attrs.get("mirrorgen")),
            "plane": {"normal": first.plane.normal.tolist(), "point": first.plane.point.tolist()},
            "camera_check": first.camera_check,
            "tool_normals": {"grip_site": first.site_normal.tolist(), "hand": first.hand_normal.tolist()},
            "joint_signs": first.scene.joint_signs.tolist(),
            "q_ref": np.asarray(first.scene.q_ref).tolist(),
            "action_space": self.space.name,
            "rules": list(self.options.rules), "dropped": list(self.options.drop),
            "roles": dict(sorted(self.roles.items())),
            "chiral_objects": list(first.scene.chiral_objects),
            "centre": None if not self.options.centre else {
                "camera": self.options.centre, "shift_attr": "mirrorgen_centre_shift",
                "rule": "images rolled by the per-demo shift (initial TCP on the centre column), strip filled "
                        "with 0, then flipped"},
            "recentre": None if self.reference is None else {
                "F": self.reference.F.tolist(), "Q": self.reference.Q.tolist(), "C": self.reference.C.tolist(),
                "frame": "grip site (OSC control frame); reference from the initial poses of all demos and twins",
                "keys": list(RECENTRED_KEYS)},
        }

    # -- one demo ----------------------------------------------------------------------------
    def mirror_demo(self, grp: h5py.Group, name: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Mirrored arrays by path, and the demo's mirrored attrs."""
        out, attrs, _, _ = self._mirror(grp, name)
        return out, attrs

    def mirror_demo_with_original(self, grp: h5py.Group, name: str):
        """Like :meth:`mirror_demo`, plus the source demo's arrays with the same keys (centred
        and re-centred as the twin's) for the zarr store and ``--centred-source``. The source
        arrays are the ones already read and checked for the mirror, not read again."""
        out, attrs, ctx, read = self._mirror(grp, name)
        original = {p: centred(read(p), ctx, p) for p in out if p in grp and p not in RECENTRED_KEYS}
        if self.reference is not None:
            original.update(self.recentred(original, ctx.frames))
        return out, attrs, original

    def _mirror(self, grp: h5py.Group, name: str):
        file = str(self.src)
        T = dataset.actions_rows(grp, file=file, demo=name)
        if "num_samples" in grp.attrs and (n := dataset.int_attr(grp, "num_samples", file=file, demo=name)) != T:
            raise MirrorgenError(f"num_samples = {n} but actions has {T} rows",
                                 file=file, demo=name, key="num_samples")
        xml = grp.attrs.get("model_file")
        if isinstance(xml, bytes):
            xml = xml.decode("utf-8", "replace")
        if not isinstance(xml, str) or not xml.strip():
            raise MirrorgenError("model_file attribute missing or empty", file=file, demo=name, key="model_file")
        frames = self.frames_for(xml, name)
        cache: dict[str, np.ndarray] = {}

        def read(path: str) -> np.ndarray:
            if path not in cache:
                ds = grp.get(path)  # one lookup (h5py object lookups are a measurable per-key cost)
                if not isinstance(ds, h5py.Dataset):
                    raise MirrorgenError("needed by its sibling key but missing", file=file, demo=name, key=path)
                if ds.dtype.kind not in "fiub":
                    raise MirrorgenError(f"unsupported dtype {ds.dtype} (expected numbers)", file=file, demo=name,
                                         key=path)
                if ds.ndim == 0 or ds.shape[0] != T:
                    raise MirrorgenError(f"has {ds.shape[0] if ds.ndim else 0} rows but actions has {T}",
                                         file=file, demo=name, key=path, hint="lengths of a demo's keys must agree")
                _check_loadable(ds, file, name, path)
                try:
                    x = ds[()]
                except MemoryError:
                    raise MirrorgenError(f"too large to load ({ds.size * ds.dtype.itemsize / 2**30:.1f} GiB)",
                                         file=file, demo=name, key=path) from None
                if x.dtype.kind == "f" and not np.all(np.isfinite(x)):
                    step = int(np.argwhere(~np.isfinite(x))[0][0])
                    raise MirrorgenError(f"non-finite value (NaN/Inf) at step {step}", file=file, demo=name, key=path)
                cache[path] = x
            return cache[path]

        states = read("states") if "states" in grp else None
        try:
            normals = object_symmetry_normals(states, frames.scene, frames.plane) if states is not None else {}
        except MirrorgenError as exc:
            raise MirrorgenError(exc.message, file=file, demo=name, key="states", hint=exc.hint) from None
        ctx = DemoContext(file, name, frames, self.space, states, normals, read, self._layout)
        if self.options.centre:
            ctx.centre_key, ctx.centre_shift = self.centre_shift(grp, name, xml, read)
        out: dict[str, np.ndarray] = {}
        for path, ds in _datasets(grp):
            role = self.roles.get(path) or self.registry.require(path, file=file, demo=name)
            if role == "drop":
                continue
            x = read(path)
            if x.dtype.kind == "b" and role != "unchanged":
                raise MirrorgenError(f"boolean values, but the {role} rule needs numbers", file=file, demo=name,
                                     key=path, hint=f"--rule {path}=unchanged if they really are flags")
            y = RULES[role](x, ctx, path)
            out[path] = np.asarray(y).astype(ds.dtype, copy=False)
        if self.reference is not None:
            out.update(self.recentred(out, frames))
        attrs = dict(grp.attrs)
        attrs["model_file"] = self._mirror_xml(xml, frames, name)
        if self.options.centre:
            attrs["mirrorgen_centre_shift"] = int(ctx.centre_shift)
        return out, attrs, ctx, read

    def centre_shift(self, grp: h5py.Group, name: str, xml: str, read) -> tuple[str, int]:
        """Column roll for ``--centre CAMERA`` in this demo (from its first TCP position)."""
        from mirrorgen.scene.centring import camera_from_model, centring_shift

        cam = self.options.centre
        key = f"{cam}_image"
        if f"obs/{key}" not in grp:
            raise MirrorgenError(f"--centre {cam}: the demo has no obs/{key}", file=str(self.src), demo=name,
                                 key=f"obs/{key}")
        h, w = grp[f"obs/{key}"].shape[1:3]
        try:
            camera = camera_from_model(xml, cam, int(h), int(w))
            return key, centring_shift(camera, read("obs/robot0_eef_pos")[0])
        except MirrorgenError as exc:
            raise MirrorgenError(exc.message, file=str(self.src), demo=name, key="model_file", hint=exc.hint) from None

    def recentred(self, arrays: dict[str, np.ndarray], frames: SceneFrames) -> dict[str, np.ndarray]:
        cfg = self.env_args.get("env_kwargs", {}).get("controller_configs", {})
        return recentred_arrays(arrays, frames, self.reference, self.space, cfg)

    def _mirror_xml(self, xml: str, frames: SceneFrames, demo: str) -> str:
        try:
            return mirror_model_xml(xml, frames.scene, frames.plane)
        except MirrorgenError as exc:
            raise MirrorgenError(exc.message, file=str(self.src), demo=demo, key="model_file", hint=exc.hint) from None


def episode_arrays(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A demo's arrays as one zarr episode: ``obs/<key>`` -> ``<key>``, ``actions`` -> ``action``
    (diffusion policy's names); next_obs, states and the rest stay in the HDF5 files."""
    out = {"action": arrays["actions"]}
    out.update({k[len("obs/"):]: v for k, v in arrays.items() if k.startswith("obs/")})
    out.update({RECENTRED_KEYS[k]: v for k, v in arrays.items() if k.startswith("actions_recentred")})
    return out


# -- workers: each opens the input itself and mirrors whole demos (see mirrorgen.executor) --------
@dataclass(frozen=True)
class Packing:
    """What a worker sends back for one demo when it also writes it (``workers >= 2``, Ray):
    the demo as an in-memory HDF5 file image, with the twin at ``/twin`` (and, for
    ``--centred-source``, the centred source demo at ``/centred``), already compressed by the
    same h5py calls the parent would make; plus the uncompressed arrays only when the parent
    needs them (``--zarr``)."""

    centred: bool = False
    arrays: bool = False


def _worker_init(src: str, options: MirrorOptions, reference, want_original: bool,
                 packing: Packing | None = None, planned: dict[str, Any] | None = None) -> dict[str, Any]:
    builder = TwinBuilder(src, options)
    f = dataset.open_dataset(src)
    try:
        if planned is not None:
            builder.adopt(f, planned)
        else:
            builder.plan(f, reference=reference)
    except BaseException:
        f.close()
        raise
    return {"builder": builder, "file": f, "want_original": want_original, "packing": packing}


def _worker_close(state: dict[str, Any]) -> None:
    state["file"].close()


def _worker_mirror(state: dict[str, Any], name: str):
    """(name, arrays, attrs, original or None) for one demo."""
    builder, grp = state["builder"], state["file"]["data"][name]
    if state["want_original"]:
        return (name, *builder.mirror_demo_with_original(grp, name))
    return (name, *builder.mirror_demo(grp, name), None)


def _worker_pack(state: dict[str, Any], name: str):
    """(name, file image, arrays or None, original or None) for one demo: the mirror and the
    gzip of its images (~70% of the work) both happen here, so the parent only copies
    compressed chunks (:func:`_copy_packed`). Pickling ~2.5 MB of compressed bytes back instead
    of ~7 MB of arrays is also cheaper."""
    packing: Packing = state["packing"]
    name, arrays, attrs, original = _worker_mirror(state, name)
    grp = state["file"]["data"][name]
    image = _demo_image(grp, arrays, attrs, original if packing.centred else None)
    if packing.arrays:
        return name, image, arrays, original
    return name, image, None, None


def _demo_image(src_grp: h5py.Group, arrays: dict[str, np.ndarray], attrs: dict[str, Any],
                centred: dict[str, np.ndarray] | None) -> bytes:
    """The demo written exactly as :func:`mirror_file` writes it in-process (``_write_demo``),
    into an HDF5 file that lives only in memory; its bytes."""
    with h5py.File(f"mirrorgen-demo-{uuid.uuid4().hex}.hdf5", "w", driver="core", backing_store=False,
                   track_order=True) as f:
        _write_demo(f, src_grp, "twin", arrays, attrs)
        if centred is not None:
            _write_demo(f, src_grp, "centred", centred, _centred_attrs(src_grp, attrs))
        f.flush()
        return f.id.get_file_image()


def _centred_attrs(src_grp: h5py.Group, attrs: dict[str, Any]) -> dict[str, Any]:
    """``--centred-source``: the source demo's attrs plus the shift its images were rolled by."""
    out = dict(src_grp.attrs)
    out["mirrorgen_centre_shift"] = attrs["mirrorgen_centre_shift"]
    return out


def _open_image(image: bytes) -> h5py.File:
    """A read-only h5py file over an in-memory file image (HDF5's core driver; no disk)."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_fapl_core(backing_store=False)
    fapl.set_file_image(image)
    fid = h5py.h5f.open(f"mirrorgen-demo-{uuid.uuid4().hex}.hdf5".encode(), h5py.h5f.ACC_RDONLY, fapl=fapl)
    return h5py.File(fid)


def _copy_packed(image: bytes, data: h5py.Group, name: str, centred_data: h5py.Group | None) -> None:
    """Copy a worker's demo into the output with HDF5's object copy (H5Ocopy): chunks are
    copied as stored, never decompressed or recompressed, and dtypes, chunking, filters,
    attributes and the groups' creation order come along unchanged."""
    with _open_image(image) as f:
        data.copy(f["twin"], name)
        if centred_data is not None:
            centred_data.copy(f["centred"], name)


def _mirrored_demos(builder: "TwinBuilder", f: h5py.File, workers: int, want_original: bool,
                    executor: str = "local", ray_address: str | None = None,
                    packing: Packing | None = None) -> Iterator:
    """(name, arrays, attrs, original) in input order; at most 2 x workers demos in flight.
    With ``packing`` and workers (or Ray): (name, file image, arrays or None, original or None)."""
    from mirrorgen.executor import ordered_map

    if workers <= 1 and executor == "local":  # reuse the parent's open file and plan
        state = {"builder": builder, "file": f, "want_original": want_original}
        for name in builder.names:
            yield _worker_mirror(state, name)
        return
    args = (str(builder.src), builder.options, builder.reference, want_original, packing,
            builder.planned() if packing is not None else None)
    yield from ordered_map(_worker_init, args, _worker_pack if packing is not None else _worker_mirror,
                           builder.names, workers=workers, close=_worker_close, executor=executor,
                           ray_address=ray_address)


def mirror_file(src: str | Path, dst: str | Path, options: MirrorOptions | None = None, *,
                zarr_path: str | Path | None = None, image_codec: str = "blosc",
                progress: bool = True, workers: int = 1,
                centred_source: str | Path | None = None,
                executor: str = "local", ray_address: str | None = None) -> dict[str, Any]:
    """Write the mirrored twin of ``src`` to ``dst`` (atomically). Returns a summary.

    With ``zarr_path``, also write the merged store: for every demo its original and then its
    twin, as consecutive episodes (``meta/episode_mirrored``, ``meta/episode_source``).
    """
    options = options or MirrorOptions()
    src, dst = Path(src), Path(dst)
    if centred_source is not None and not options.centre:
        raise MirrorgenError("--centred-source needs --centre CAMERA", file=str(centred_source))
    for target in (dst, Path(zarr_path) if zarr_path else None, Path(centred_source) if centred_source else None):
        if target is not None and target.resolve() == src.resolve():
            raise MirrorgenError("output is the input: mirrorgen never writes to its input", file=str(target))
    t0 = time.perf_counter()
    builder = TwinBuilder(src, options)
    steps = 0
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(dataset.open_dataset(src))
        builder.plan(f)
        provenance = builder.provenance(f)
        store = None
        if zarr_path is not None:
            from mirrorgen.io.zarr_store import ZarrEpisodeWriter

            store = stack.enter_context(ZarrEpisodeWriter(zarr_path, overwrite=options.overwrite,
                                                          image_codec=image_codec, attrs=provenance))
        centred_data = None
        if centred_source is not None:
            ctmp = stack.enter_context(atomic_output(centred_source, overwrite=options.overwrite,
                                                     need_bytes=src.stat().st_size))
            cout = stack.enter_context(h5py.File(ctmp, "w", track_order=True))
            _copy_attrs(f, cout)
            centred_data = cout.create_group("data", track_order=True)
        # the twin has the input's schema and compression: about the input's size
        tmp = stack.enter_context(atomic_output(dst, overwrite=options.overwrite, need_bytes=src.stat().st_size))
        out = stack.enter_context(h5py.File(tmp, "w", track_order=True))
        _copy_attrs(f, out)
        data = out.create_group("data", track_order=True)
        want_original = store is not None or centred_data is not None
        # workers (or Ray) also write and compress each demo; the parent copies compressed chunks
        packed = workers > 1 or executor != "local"
        packing = Packing(centred=centred_data is not None, arrays=store is not None) if packed else None
        demos = _mirrored_demos(builder, f, workers, want_original=want_original, executor=executor,
                                ray_address=ray_address, packing=packing)
        for name, payload, attrs_or_arrays, original in progress_bar(demos, desc="mirror",
                                                                     total=len(builder.names), enabled=progress):
            src_grp = f["data"][name]
            if packed:
                _copy_packed(payload, data, name, centred_data)
                arrays = attrs_or_arrays
            else:
                arrays, attrs = payload, attrs_or_arrays
                _write_demo(data, src_grp, name, arrays, attrs)
                if centred_data is not None:
                    _write_demo(centred_data, src_grp, name, original, _centred_attrs(src_grp, attrs))
            if store is not None:
                store.add_episode(episode_arrays(original), mirrored=False, source=name)
                store.add_episode(episode_arrays(arrays), mirrored=True, source=name)
            steps += int(src_grp["actions"].shape[0])
        if "mask" in f:
            f.copy(f["mask"], out, name="mask")
        _copy_attrs(f["data"], data, skip=("mirrorgen",))
        data.attrs["mirrorgen"] = json.dumps(provenance)
        if centred_data is not None:
            if "mask" in f:
                f.copy(f["mask"], centred_data.file, name="mask")
            _copy_attrs(f["data"], centred_data, skip=("mirrorgen",))
            centred_data.attrs["mirrorgen"] = json.dumps({**provenance, "kind": "centred source"})
    return {"input": str(src), "output": str(dst), "demos": len(builder.names), "steps": steps,
            "keys": len(builder.roles), "seconds": round(time.perf_counter() - t0, 3),
            "camera_check": provenance["camera_check"], "plane": provenance["plane"],
            "zarr": str(zarr_path) if zarr_path else None,
            "centred_source": str(centred_source) if centred_source else None}


def _json_attr(raw):
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except (TypeError, ValueError):
        return None


def _write_demo(data: h5py.Group, src_grp: h5py.Group, name: str, arrays: dict[str, np.ndarray],
                attrs: dict[str, Any]) -> None:
    grp = data.create_group(name, track_order=True)
    for k, v in attrs.items():
        grp.attrs[k] = v
    _write_groups(src_grp, grp, "", arrays)
    for path, arr in arrays.items():  # keys the source does not have (--recentre)
        if path not in grp:
            grp.create_dataset(path, data=arr)


def _write_groups(src: h5py.Group, dst: h5py.Group, prefix: str, arrays: dict[str, np.ndarray]) -> None:
    """The source's groups, in its order, with ``arrays`` in place of its datasets. A module
    function, not a recursive closure: that closure is a reference cycle holding the demo's
    arrays until the garbage collector runs (memory then grows with the number of demos)."""
    for key, obj in src.items():
        path = prefix + key
        if isinstance(obj, h5py.Group):
            sub = dst.create_group(key, track_order=True)
            _copy_attrs(obj, sub)
            _write_groups(obj, sub, path + "/", arrays)
        elif path in arrays:
            ds = dst.create_dataset(key, data=arrays[path], **_creation_kwargs(obj))
            _copy_attrs(obj, ds)
