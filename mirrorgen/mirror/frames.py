"""What the rules read: per-scene frames (one per ``model_file``) and the per-demo context.

Frames (robosuite 1.4): ``robot0_eef_pos`` is the world position of the gripper's
``grip_site`` (the OSC controller frame); ``robot0_eef_quat`` (xyzw) the world orientation of
the hand body, a constant rotation away from the site. Their tool-frame flips ``C`` come from
the robot's own mirror symmetry at its reference configuration: ``m = R(q_ref)^T n`` for each
frame, which is exactly what the mirrored simulator shows (the joint map is a symmetry of the
kinematics).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import mirror_pos_quat_xyzw
from mirrorgen.geometry.reflection import Plane, angle_between_planes_deg, plane_distance_at
from mirrorgen.io.dataset import ActionSpace
from mirrorgen.scene.mjcf import kinematic_model
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.states import body_quats_xyzw, frame_rotations, mirror_model_xml, mirror_states

HAND_BODY = "robot0_right_hand"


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
    #: IK arms: the grip site at ``q_ref`` (robosuite's init_qpos), position (3,) and rotation
    #: (3, 3), which the OSC controller of a replay from ``model_file`` holds as its stale first
    #: snapshot (see :func:`mirrorgen.mirror.rules.first_action_for_stale_snapshot`); None otherwise
    init_site: tuple[np.ndarray, np.ndarray] | None = None
    #: the scene's ``model_file`` (its twin's kinematic model is compiled from it when needed)
    xml: str = field(default="", repr=False)
    _twin_model: Any = field(default=None, repr=False)
    _body_data: Any = field(default=None, repr=False)

    def twin_model(self) -> mujoco.MjModel:
        """The kinematic model of the twin's ``model_file`` (compiled once), in which the twin's
        states place its bodies."""
        if self._twin_model is None:
            self._twin_model = kinematic_model(mirror_model_xml(self.xml, self.scene, self.plane))
        return self._twin_model

    def body_model(self) -> mujoco.MjModel:
        """A model that gives the twin's body frames from the twin's states: the scene's own when
        its twin differs only in what the states place and in geoms (mirror images without
        joints); with reflected fixed bodies, or hinges inside a mirror image (their axes
        reversed), a body's ``xquat`` in the twin is the twin model's alone."""
        scene = self.scene
        if not scene.fixed_bodies and not any(b.joints for b in scene.mirror_images):
            return scene.model
        return self.twin_model()

    def body_data(self) -> mujoco.MjData:
        """Scratch ``MjData`` of :meth:`body_model`, made once and reused by every demo of the
        scene (each overwrites its ``qpos``)."""
        if self._body_data is None:
            self._body_data = mujoco.MjData(self.body_model())
        return self._body_data

    @property
    def site_flip(self) -> np.ndarray:
        """``C_site = I - 2 m m^T``, the grip site's tool flip."""
        m = self.site_normal
        return np.eye(3) - 2 * np.outer(m, m)


def resolve_plane(scene: SceneModel, normal=None, point=None) -> Plane:
    """The robot's own sagittal plane, with ``--normal`` / ``--point`` replacing its parts."""
    if normal is None and point is None:
        return scene.plane
    return Plane.from_normal_point(normal if normal is not None else scene.plane.normal,
                                   point if point is not None else scene.plane.point)


def _kinematics_at_reference(scene: SceneModel, q=None) -> mujoco.MjData:
    """MuJoCo data with the arm at ``q_ref`` (or ``q``: kinematics, camera poses)."""
    m = scene.model
    d = mujoco.MjData(m)
    for i, j in enumerate(scene.arm_joints):
        d.qpos[j.qpos_adr] = (scene.q_ref if q is None else q)[i]
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_camlight(m, d)
    return d


def _site_at_init(scene: SceneModel, sid: int) -> tuple[np.ndarray, np.ndarray]:
    """The grip site's pose with the arm at ``init_qpos``: the OSC controller's first snapshot
    in a replay from ``model_file`` (an IK arm's ``q_ref`` is its ``init_qpos``)."""
    d = _kinematics_at_reference(scene, scene.init_qpos if scene.init_qpos is not None else scene.q_ref)
    return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()


def camera_check(scene: SceneModel, d: mujoco.MjData, plane: Plane, camera: str) -> dict[str, Any]:
    """Whether ``camera``'s image flip (about the plane of its image x-axis) is the mirror across
    ``plane``: angle and distance at the grip site, ``agrees`` within 1 degree and 1 cm."""
    m = scene.model
    check: dict[str, Any] = {"camera": camera}
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cid < 0:
        check["status"] = f"camera {camera!r} not in model_file"
        return check
    xmat = d.cam_xmat[cid].reshape(3, 3)
    cam_plane = Plane.from_normal_point(xmat[:, 0], d.cam_xpos[cid])  # image x-axis is the normal
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, scene.grip_site)
    at = d.site_xpos[sid].copy()
    angle = float(angle_between_planes_deg(cam_plane, plane))
    dist = float(np.max(plane_distance_at(cam_plane, plane, at)))
    check.update(angle_deg=round(angle, 4), distance_mm=round(dist * 1000, 3),
                 status="agrees" if angle <= 1.0 and dist <= 0.01 else "disagrees")
    return check


def frames_at_reference(scene: SceneModel, plane: Plane, camera: str, xml: str) -> SceneFrames:
    """The scene's :class:`SceneFrames`, read at the robot's reference configuration
    (``xml``: the scene's ``model_file``)."""
    m, d = scene.model, _kinematics_at_reference(scene)
    hid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY)
    # IK and a mirror-image robot: the gripper's own symmetry normal
    flip = scene.flip_normal_world if scene.arm_mirror in ("ik", "mirror_image") else plane.normal
    hand = d.xmat[hid].reshape(3, 3).T @ flip if hid >= 0 else None
    site = scene.tool_normal
    if site is None or hand is None:
        raise MirrorgenError(f"the model has no {'gripper0_grip_site' if site is None else HAND_BODY}",
                             key="model_file", hint="mirrorgen needs robosuite's single-arm naming")
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, scene.grip_site)
    hand_to_site = d.xmat[hid].reshape(3, 3).T @ d.site_xmat[sid].reshape(3, 3)
    q_hand = np.roll(d.xquat[hid], -1)  # xyzw; q_ref is its own mirror image
    formula = mirror_pos_quat_xyzw(np.zeros((1, 3)), q_hand[None], plane, hand)[1][0]
    sign = 1.0 if float(formula @ q_hand) >= 0.0 else -1.0
    init_site = _site_at_init(scene, sid) if scene.arm_mirror == "ik" or scene.reference_moved else None
    return SceneFrames(scene, plane, np.asarray(site, float), np.asarray(hand, float), hand_to_site,
                       camera_check(scene, d, plane, camera), sign, init_site, xml)


@dataclass
class DemoContext:
    """Everything a role rule needs for one demo."""

    file: str
    demo: str
    frames: SceneFrames
    space: ActionSpace
    states: np.ndarray | None
    object_normals: dict[str, np.ndarray]
    sibling: Callable[[str], np.ndarray]
    object_layout: Any = None
    centre_key: str | None = None   # image key name (e.g. "frontview_image") rolled before the flip
    centre_shift: int = 0
    layouts: dict[str, Any] = field(default_factory=dict)   # key (obs/...) -> derived ObjectLayout
    _mirrored: np.ndarray | None = field(default=None, repr=False)
    ik_stats: dict = field(default_factory=dict)   # arms mirrored by IK: worst errors (mm, deg)
    ik_rows: dict = field(default_factory=dict)   # arms mirrored by IK: (joints, velocities) per obs/ or next_obs/
    _xquat: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    #: bodies the twin's model_file holds as mirror images (SceneModel.mirror_image_normals)
    mirror_image_bodies: frozenset = frozenset()

    @property
    def plane(self) -> Plane:
        return self.frames.plane

    def error(self, key: str, message: str, hint: str | None = None) -> MirrorgenError:
        return MirrorgenError(message, file=self.file, demo=self.demo, key=key, hint=hint)

    def check_width(self, key: str, x: np.ndarray, width: int) -> None:
        """``x`` must be ``(T, width)``."""
        if x.ndim != 2 or x.shape[1] != width:
            raise self.error(key, f"expected shape (T, {width}), got {x.shape}")

    def place(self, exc: MirrorgenError, key: str) -> MirrorgenError:
        """``exc`` placed at this demo's ``key``."""
        return exc.at(file=self.file, demo=self.demo, key=key)

    def mirrored_states(self) -> np.ndarray:
        """The twin's MuJoCo states (computed once per demo; ``states`` and the sensor signs
        of the quaternion keys both come from them)."""
        if self._mirrored is None:
            try:
                self._mirrored = mirror_states(self.states, self.frames.scene, self.plane, ik_stats=self.ik_stats)
            except MirrorgenError as exc:
                raise self.place(exc, "states") from None
        return self._mirrored

    def twin_rotations(self, key: str, frames: list[tuple[str, str]], rows: np.ndarray, *,
                       substep_before: bool = False) -> np.ndarray | None:
        """World rotations ``(len(frames), len(rows), 3, 3)`` of named frames (``("body" |
        "geom" | "site", name)``) in the twin's model at the twin's states for ``rows`` of
        ``key`` (``next_obs/``: the state after; the last row's is unknown, NaN), each state
        moved back one physics step with ``substep_before``. None without states."""
        if self.states is None:
            return None
        x = self.mirrored_states()
        at = np.asarray(rows) + (1 if key.startswith("next_obs/") else 0)
        picked = np.full((len(at), x.shape[1]), np.nan)
        picked[at < len(x)] = x[at[at < len(x)]]
        try:
            out = frame_rotations(self.frames.twin_model(), picked, frames, substep_before=substep_before)
        except MirrorgenError as exc:
            raise self.error(key, f"the twin's {exc.message}") from None
        return out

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
                self._xquat.update(body_quats_xyzw(self.mirrored_states(), scene, sorted(bodies),
                                                   model=self.frames.body_model(),
                                                   data=self.frames.body_data()))
            except MirrorgenError as exc:
                raise self.place(exc, key) from None
        q = self._xquat[body]
        if key.startswith("next_obs/"):
            return np.concatenate([q[1:], np.full((1, 4), np.nan)])
        return q
