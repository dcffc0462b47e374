"""What in a MuJoCo scene has to be mirrored, and how, read from the dataset's ``model_file``.

Everything is read from the kinematic model of ``model_file`` (:mod:`mirrorgen.scene.mjcf`: no
asset files, no robosuite import; the core runs without the simulator extra).

:class:`SceneModel` sorts the scene into

* the robot subtree (body ``<robot_prefix>base`` and everything below it, mount included):
  arm joints (hinge/slide named ``robot_prefix*``) mirrored by the joint map about the robot's
  symmetric reference configuration ``q_ref``, ``q* = q_ref + s (q - q_ref)``, and gripper
  finger joints (``gripper_prefix*``, a parallel pair sliding along the mirror normal);
* free-joint objects (top-level bodies with a ``free`` joint), mirrored as rigid bodies:
  position ``P(p)``, orientation ``R* = S R C_obj`` where ``C_obj = I - 2 m m^T`` is a mirror
  symmetry of the object's own geometry (local normal ``m``);
* fixed scene bodies (top-level bodies without joints, outside the robot) that are *not*
  symmetric in place (e.g. NutAssembly's pegs): their XML pose is reflected the same way by
  :func:`mirrorgen.scene.states.mirror_model_xml`; fixed bodies that already map onto themselves
  (the table) are left alone;
* chiral bodies (no symmetry axis: mesh geoms, chiral primitives) among both, and top-level
  bodies with hinge/slide joints in their subtree (Door's frame; Coffee's machine, a free object
  with a hinged lid: an *articulated free object*), are *mirror images*
  (:attr:`MovedBody.mirror_normal`): the twin's ``model_file`` holds their reflection
  (:mod:`mirrorgen.scene.mirror_image`), their joints keep their values;
* with ``arm="mirror_image"`` the whole robot is a mirror image (:class:`RobotImage`), its
  joints keep their values: exact in images and physics for every arm, at the price of a twin
  robot that is the mirror image of the real one;
* a gripper with no joint mirror map (the Jaco's three-finger hand) is a mirror image too
  (:class:`GripperImage`): its subtree is reflected in ``model_file`` about the normal the tool
  flip uses, its joints keep their values (:func:`mirrorgen.scene.gripper.gripper_mirror_image`);
* anything else with degrees of freedom (ball joints, free joints below the top level) is
  *uncovered*: :func:`mirrorgen.scene.states.mirror_states` refuses such scenes instead of guessing.

Symmetry of a body's geoms is decided by :mod:`mirrorgen.scene.symmetry`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.joints import joint_mirror_signs, mirror_joint_positions
from mirrorgen.geometry.reflection import Plane, angle_between_planes_deg
from mirrorgen.geometry.rotations import quat_xyzw_to_matrix
from mirrorgen.scene.gripper import GripperJoints, gripper_mirror_image, gripper_symmetry, gripper_symmetry_normals
from mirrorgen.scene.mirror_image import MeshReflections, has_image_mark, reflect_meshes, reflect_subtree
from mirrorgen.scene.reference import search_reference
from mirrorgen.scene.mjcf import (GEOM_TYPE_NAMES, PLACEHOLDER, kinematic_model, mesh_names_by_geom, mj_name,
                                  robot_name_from_meshes)
from mirrorgen.scene.symmetry import (AXES, Geom, axes_str, choose_axis, chiral_reason, geom_set_symmetry_axes, geom_sets_match,
                                      points_map, same_geom)

__all__ = [
    "KNOWN_INIT_QPOS",
    "ArmJoint",
    "GripperJoints",
    "FreeObject",
    "FixedBody",
    "MovedBody",
    "GripperImage",
    "RobotImage",
    "ARM_MODES",
    "SceneModel",
    "quat_wxyz_to_rotation",
]

#: ``init_qpos`` of robosuite 1.4.1's single-arm robot models (the reset configuration, and
#: the nullspace target of its OSC controller). Keyed by robosuite's model class name.
#: Only configurations that are mirror-symmetric can serve as ``q_ref``;
#: :meth:`SceneModel.check_robot_symmetry` tells.
KNOWN_INIT_QPOS: dict[str, tuple[float, ...]] = {
    "Panda": (0.0, np.pi / 16.0, 0.0, -np.pi / 2.0 - np.pi / 3.0, 0.0, np.pi - 0.2, np.pi / 4.0),
    "Sawyer": (0.0, -1.18, 0.0, 2.18, 0.0, 0.57, -1.57),
    "IIWA": (0.0, 0.650, 0.0, -1.890, 0.0, 0.600, 0.0),
    "Jaco": (3.192, 3.680, -0.000, 1.170, 0.050, 3.760, 3.142),
    "Kinova3": (0.0, 0.650, 0.0, 1.890, 0.0, 0.600, -np.pi / 2.0),
    "UR5e": (-0.470, -1.735, 2.480, -2.275, -1.590, -1.991),
}


#: How the twin's arm is made (``SceneModel.from_xml(arm=...)``): ``"auto"``, the arm's own
#: joint map where it has one, else IK of the mirrored grip-site pose (the twin is the real arm);
#: ``"mirror_image"``, the twin's ``model_file`` holds the mirror image of the whole robot, its
#: joint values kept (exact for every arm, in images and physics; the twin's arm is then a
#: mirror-image robot, which no real robot is)
ARM_MODES = ("auto", "mirror_image")


# ---------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class ArmJoint:
    """An arm joint and its world axis / anchor at ``q_ref``; ``sign`` is its mirror sign."""

    name: str
    kind: str            # "hinge" or "slide"
    joint_id: int
    qpos_adr: int
    qvel_adr: int
    axis_world: np.ndarray
    anchor_world: np.ndarray
    sign: int
    range: tuple[float, float] | None = None            # joint limits, None if unlimited
    mirrored_range: tuple[float, float] | None = None   # image of the range under the joint map

    @property
    def safe_range(self) -> tuple[float, float] | None:
        """The part of the range whose mirror image is inside the range too: a state outside it
        (or at its ends) has the original or its twin against a limit the other is not against."""
        if self.range is None:
            return None
        lo, hi = self.range
        mlo, mhi = self.mirrored_range
        return (max(lo, mlo), min(hi, mhi))

    @property
    def limits_symmetric(self) -> bool:
        if self.range is None:
            return True
        return bool(np.allclose(self.range, self.mirrored_range, rtol=0, atol=1e-6))


@dataclass(frozen=True, eq=False, kw_only=True)
class MovedBody:
    """A body the mirror moves: its geoms and the reflections that map them onto themselves.

    ``geoms`` are in the body frame (welded child bodies included). ``symmetry_axes`` are the
    local unit normals ``m`` (among the body's x, y, z axes) whose reflection
    ``C = I - 2 m m^T`` maps the geom set onto itself; ``preferred_axes`` is the subset that
    also fixes the origins of the body's sites and child bodies (what task code reads), or all
    of them when no axis does. Empty means chiral.
    """

    body: str
    body_id: int
    geoms: tuple[Geom, ...]
    symmetry_axes: tuple[np.ndarray, ...]
    preferred_axes: tuple[np.ndarray, ...]
    chiral_reason: str | None = None
    #: the body-frame normal ``m`` of the mirror-image rule (:mod:`mirrorgen.scene.mirror_image`):
    #: set for chiral bodies and articulated ones, whose twin is their mirror image written into
    #: ``model_file``; None for symmetric bodies (mirrored by their own symmetry)
    mirror_normal: np.ndarray | None = None
    #: with ``mirror_normal``: every body of the subtree -> its own normal ``m_B`` (body frame)
    body_normals: dict = field(default_factory=dict)
    #: hinge/slide joints inside the subtree (an articulated body: Door's hinge and latch, the
    #: coffee machine's lid): reflected in ``model_file`` so that their values and velocities
    #: are unchanged; such a body is always a mirror image
    joints: tuple[str, ...] = ()
    joint_qpos_adr: tuple[int, ...] = ()
    joint_qvel_adr: tuple[int, ...] = ()

    @property
    def chiral(self) -> bool:
        return not self.symmetry_axes

    @property
    def mirror_image(self) -> bool:
        """Whether the twin's scene holds this body's mirror image (rather than the body itself)."""
        return self.mirror_normal is not None


@dataclass(frozen=True, eq=False, kw_only=True)
class FreeObject(MovedBody):
    """A free-joint body (an object the robot moves)."""

    joint: str
    qpos_adr: int        # 7 values: position (3), quaternion wxyz (4)
    qvel_adr: int        # 6 values: linear velocity (world frame), angular velocity (body frame)


@dataclass(frozen=True, eq=False, kw_only=True)
class FixedBody(MovedBody):
    """A top-level body without joints that the mirror moves (not symmetric in place);
    ``pos`` and ``quat_wxyz`` are its pose in the world (its parent)."""

    pos: np.ndarray
    quat_wxyz: np.ndarray


@dataclass(frozen=True, eq=False, kw_only=True)
class GripperImage(MovedBody):
    """A gripper with no joint mirror map, replaced by its mirror image in the twin's
    ``model_file``: ``body`` is its root body (its start tag, the attachment to the arm, is kept),
    ``mirror_normal`` the reflection's normal in that frame (``GripperJoints.normal``), ``joints``
    the gripper joints (values and velocities unchanged)."""


@dataclass(frozen=True, eq=False, kw_only=True)
class RobotImage(MovedBody):
    """The whole robot (arm, hand, mount) replaced by its mirror image in the twin's
    ``model_file`` (``SceneModel.from_xml(arm="mirror_image")``): ``body`` is its base, whose
    start tag is kept (it lies on the mirror plane, its frame is its own reflection),
    ``mirror_normal`` the base frame's normal, ``hand`` the hand body whose normal is chosen
    (``body_normals[hand]``: the tool flip its ``eef_quat`` uses; "" for a robot without one),
    ``joints`` the arm and gripper joints (values and velocities unchanged)."""

    hand: str = ""

    @property
    def chosen_normals(self) -> dict[str, np.ndarray]:
        """The normals :func:`mirrorgen.scene.mirror_image.reflect_subtree` is given (``chosen``)."""
        return {self.hand: self.body_normals[self.hand]} if self.hand else {}


@dataclass(frozen=True, eq=False)
class RobotSymmetryCheck:
    """Result of :meth:`SceneModel.check_robot_symmetry` (metres / degrees)."""

    samples: int
    max_body_pos_err: float
    max_site_pos_err: float
    max_site_rot_err_deg: float


# ---------------------------------------------------------------------------------------
# Reading the scene: one step per method of _SceneReader
# ---------------------------------------------------------------------------------------

_JOINT_KIND = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide",
               int(mujoco.mjtJoint.mjJNT_BALL): "ball", int(mujoco.mjtJoint.mjJNT_FREE): "free"}
_J = mujoco.mjtObj.mjOBJ_JOINT
_B = mujoco.mjtObj.mjOBJ_BODY


class _SceneReader:
    """The steps of :meth:`SceneModel.from_xml`, sharing the compiled model and, once
    :meth:`at_reference` ran, its kinematics at ``q_ref``."""

    def __init__(self, xml_string: str, robot_prefix: str, gripper_prefix: str, mount_prefix: str,
                 axis_atol: float, sym_atol: float, symmetry_geoms: str):
        if symmetry_geoms not in ("all", "collision"):
            raise MirrorgenError(f"symmetry_geoms must be 'all' or 'collision', got {symmetry_geoms!r}")
        self.model = kinematic_model(xml_string)
        self.xml = xml_string
        self.mesh_of = mesh_names_by_geom(xml_string)
        self.robot_prefix, self.gripper_prefix, self.mount_prefix = robot_prefix, gripper_prefix, mount_prefix
        self.axis_atol, self.sym_atol, self.symmetry_geoms = axis_atol, sym_atol, symmetry_geoms
        self.anchor_atol = 1e-4  # m: an in-plane joint axis this far off the plane is not its own mirror
        self.warnings: list[str] = []
        self.uncovered: list[tuple[str, str]] = []
        self.articulated: dict[int, list[int]] = {}  # top-level body -> hinge/slide joints in its subtree
        self.root_name = f"{robot_prefix}base"
        self.root_id = mujoco.mj_name2id(self.model, _B, self.root_name)
        if self.root_id < 0:
            raise MirrorgenError(f"no robot base body {self.root_name!r} in the model XML", key="model_file",
                                 hint="pass robot_prefix= matching the robot's body names")
        self.parent = self.model.body_parentid
        self.robot_ids = self._robot_bodies()

    # -- the body tree -------------------------------------------------------------------------
    def top_of(self, b: int) -> int:
        """The top-level body (a child of the worldbody) above body ``b``."""
        while self.parent[b] != 0:
            b = int(self.parent[b])
        return b

    def _in_subtree(self, b: int, r: int) -> bool:
        while b != 0:
            if b == r:
                return True
            b = int(self.parent[b])
        return False

    def _robot_bodies(self) -> set[int]:
        """The robot's bodies: below its base, or in a top-level robot/gripper/mount subtree."""
        out = set()
        prefixes = (self.robot_prefix, self.gripper_prefix) + ((self.mount_prefix,) if self.mount_prefix else ())
        for b in range(1, self.model.nbody):
            nm = mj_name(self.model, _B, self.top_of(b)) or ""
            if self._in_subtree(b, self.root_id) or nm.startswith(prefixes):
                out.add(b)
        return out

    # -- joints --------------------------------------------------------------------------------
    def classify_joints(self) -> tuple[list[int], list[int], list[int]]:
        """Arm, gripper and free-object joint ids; every other joint is recorded as uncovered."""
        m, arm, grip, free = self.model, [], [], []
        for j in range(m.njnt):
            name = mj_name(m, _J, j) or f"<unnamed joint {j}>"
            b = int(m.jnt_bodyid[j])
            kind = _JOINT_KIND[int(m.jnt_type[j])]
            if b in self.robot_ids:
                if name.startswith(self.gripper_prefix):
                    grip.append(j)
                elif name.startswith(self.robot_prefix) and kind in ("hinge", "slide"):
                    arm.append(j)
                else:
                    self.uncovered.append((name, f"{kind} joint in the robot subtree that is neither an arm "
                                                 f"joint ({self.robot_prefix}*, hinge/slide) nor a gripper joint "
                                                 f"({self.gripper_prefix}*)"))
            elif kind == "free" and self.parent[b] == 0:
                free.append(j)
            elif kind in ("hinge", "slide"):  # inside a fixed body (Door) or a free object (Coffee's lid)
                self.articulated.setdefault(self.top_of(b), []).append(j)
            else:
                body = mj_name(m, _B, b) or f"<body {b}>"
                self.uncovered.append((name, f"{kind} joint of scene body {body!r}: only free joints of top-level "
                                             "bodies, and hinge and slide joints (mirrored with their body's "
                                             "mirror image), are covered"))
        return arm, grip, free

    def resolve_q_ref(self, q_ref, robot_name: str | None, arm_ids: list[int]) -> np.ndarray:
        """``q_ref`` as given, else the known ``init_qpos`` of the robot model; one per arm joint."""
        if q_ref is None:
            if robot_name not in KNOWN_INIT_QPOS:
                raise MirrorgenError(
                    f"unknown robot model {robot_name!r}: cannot pick the reference configuration q_ref",
                    key="model_file", hint="pass q_ref= (the robot's symmetric init_qpos); known: "
                    + ", ".join(KNOWN_INIT_QPOS))
            q_ref = KNOWN_INIT_QPOS[robot_name]
        q_ref = np.array(q_ref, dtype=np.float64).reshape(-1)
        if q_ref.shape[0] != len(arm_ids):
            names = [mj_name(self.model, _J, j) for j in arm_ids]
            raise MirrorgenError(f"q_ref has {q_ref.shape[0]} values but the robot has {len(arm_ids)} "
                                 f"arm joints ({', '.join(map(str, names))})", key="q_ref")
        q_ref.setflags(write=False)
        return q_ref

    def at_reference(self, q_ref: np.ndarray, arm_ids: list[int]) -> Plane:
        """Kinematics with the arm at ``q_ref``; the robot's sagittal plane (through its base,
        normal along the base's y axis)."""
        m = self.model
        self.data = data = mujoco.MjData(m)
        data.qpos[:] = m.qpos0
        for j, v in zip(arm_ids, q_ref):
            data.qpos[m.jnt_qposadr[j]] = v
        mujoco.mj_kinematics(m, data)
        base_rot = data.xmat[self.root_id].reshape(3, 3).copy()
        self.plane = Plane.from_normal_point(base_rot[:, 1], data.xpos[self.root_id].copy())
        return self.plane

    def symmetric_reference(self, q_ref: np.ndarray, arm_ids: list[int], robot_name: str | None,
                            grip_ids: list[int] = ()) -> tuple[np.ndarray, str | None]:
        """``q_ref`` if the arm is mirror-symmetric there, else a configuration where it is, with
        the hand's own symmetry plane on the mirror plane
        (:func:`mirrorgen.scene.reference.search_reference`); with no such configuration,
        ``q_ref`` unchanged and why (the twin's arm joints then come from IK)."""
        if not arm_ids:
            return q_ref, None
        def tool():
            """The hand and the one normal (its frame) the reference must turn onto the mirror
            normal: of its symmetry normals (for a hand with none, that becomes its mirror
            image: of its frame's axes) the one nearest the mirror normal at init_qpos
            (``self.data``), so that a start pose on the plane is its own twin (another would
            turn the twin's hand half a turn about its approach axis)."""
            if not grip_ids:
                return None
            root, normals = gripper_symmetry_normals(self.model, list(grip_ids), self.gripper_prefix)
            seen = self.data.xmat[root].reshape(3, 3).T @ self.plane.normal
            return root, max(normals or list(np.eye(3)), key=lambda m: abs(float(m @ seen)))

        fit = search_reference(self.model, arm_ids, q_ref, self.plane.normal, self.plane.point,
                               axis_atol=self.axis_atol, pos_atol=self.anchor_atol, tool=tool)
        if fit.ok(self.axis_atol, self.anchor_atol):
            if np.max(np.abs(fit.q - q_ref)) > 0:
                self.warnings.append(f"q_ref: {robot_name or 'the robot'} is not mirror-symmetric at its init_qpos; "
                                     f"using the symmetric configuration {np.round(fit.q, 6).tolist()}")
                fit.q.setflags(write=False)
                self.at_reference(fit.q, arm_ids)
                return fit.q, None
            return q_ref, None
        self.at_reference(q_ref, arm_ids)
        why = (f"robot {robot_name or '?'} has no joint-space mirror: where its joint axes come nearest to the "
               f"mirror plane or its normal, joint {fit.worst}'s axis is {fit.anchor_err * 1000:.1f} mm off the plane "
               "(lateral offsets between its joints)")
        self.warnings.append(f"{why}; the twin's arm joints come from IK of the mirrored grip-site pose, so its "
                             "flipped camera images show a mirror-image arm that its states do not hold (the tool, "
                             "gripper and objects are exact; validate --replay --render gives the true images)")
        return q_ref, why

    def arm_joints(self, arm_ids: list[int], q_ref: np.ndarray, ik: bool = False,
                   image: bool = False) -> tuple[ArmJoint, ...]:
        """The arm joints with their mirror signs (hinges by the axis rule; slides the opposite);
        sign 0 and the range as its own image for arms mirrored by IK; sign +1 (values kept) for
        a robot that becomes its mirror image."""
        if not arm_ids:
            return ()
        m, data = self.model, self.data
        if ik or image:
            return tuple(ArmJoint(mj_name(m, _J, j), _JOINT_KIND[int(m.jnt_type[j])], int(j), int(m.jnt_qposadr[j]),
                                  int(m.jnt_dofadr[j]), _ro(data.xaxis[j]), _ro(data.xanchor[j]), int(image),
                                  *([(float(m.jnt_range[j][0]), float(m.jnt_range[j][1]))] * 2 if m.jnt_limited[j]
                                    else [None, None]))
                         for j in arm_ids)
        signs = joint_mirror_signs(np.array([data.xaxis[j] for j in arm_ids]), self.plane.normal,
                                   atol=self.axis_atol)
        # a slide joint is the opposite: a displacement along the normal flips, in-plane keeps
        signs = [s if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE else -s for j, s in zip(arm_ids, signs)]
        joints = []
        for j, s, qr in zip(arm_ids, signs, q_ref):
            rng = (float(m.jnt_range[j][0]), float(m.jnt_range[j][1])) if m.jnt_limited[j] else None
            mr = None
            if rng is not None:
                mr = rng if s > 0 else (2 * float(qr) - rng[1], 2 * float(qr) - rng[0])
            joints.append(ArmJoint(mj_name(m, _J, j), _JOINT_KIND[int(m.jnt_type[j])], int(j),
                                   int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j]),
                                   _ro(data.xaxis[j]), _ro(data.xanchor[j]), int(s), rng, mr))
        for aj in joints:
            if not aj.limits_symmetric:
                lo, hi = aj.safe_range
                self.warnings.append(
                    f"{aj.name}: range [{aj.range[0]:.4f}, {aj.range[1]:.4f}] is not symmetric about "
                    f"q_ref {q_ref[arm_ids.index(aj.joint_id)]:.4f}; demos that stay inside "
                    f"({lo:.4f}, {hi:.4f}) mirror exactly, others touch a limit their twin does not "
                    "(see mirrorgen.scene.states.mirror_limit_slack)")
        return tuple(joints)

    def gripper(self, grip_ids: list[int], ik: bool) -> GripperJoints | None:
        """The gripper's joint mirror map, read from its kinematic tree
        (:func:`mirrorgen.scene.gripper.gripper_symmetry`); without one, the map of its mirror
        image (:func:`mirrorgen.scene.gripper.gripper_mirror_image`) when its subtree can be
        written reflected, else None (then its joints are uncovered, with the reasons)."""
        if not grip_ids:
            return None
        g, why = gripper_symmetry(self.model, self.data, grip_ids, self.gripper_prefix, self.plane.normal)
        if g is not None:
            return g
        g = gripper_mirror_image(self.model, self.data, grip_ids, self.gripper_prefix, self.plane.normal, why,
                                 exact=not ik)
        try:  # a dry run of what mirror_model_xml will write: refused here, in one line, naming the hand
            meshes = MeshReflections()
            reflect_meshes(reflect_subtree(self.xml, g.root, g.normal, meshes, free_top=False)[0], meshes)
        except MirrorgenError as exc:
            self.uncovered.extend((mj_name(self.model, _J, j), f"gripper {g.root!r} has no joint mirror map ({why}), "
                                   f"and its mirror image cannot be written either: {exc.message}") for j in grip_ids)
            return None
        return g

    def robot_image(self, arm_ids: list[int], grip_ids: list[int]
                    ) -> tuple[GripperJoints | None, np.ndarray, RobotImage]:
        """The robot as its own mirror image: the hand's identity map, the tool flip's world
        normal (the hand's own symmetry normal, as for an arm mirrored by IK, so that the twin's
        ``eef_quat`` is ``P X C`` for the same ``C``) and the record; refused in one line when
        the robot's subtree cannot be written reflected."""
        g = self.gripper(grip_ids, ik=True)
        flip = self.flip_normal(g, True)
        if g is not None:
            g = gripper_mirror_image(self.model, self.data, list(grip_ids), self.gripper_prefix, flip,
                                     "part of the robot's mirror image", exact=True)
        base = self.data.xmat[self.root_id].reshape(3, 3).T @ self.plane.normal
        hand = f"{self.robot_prefix}right_hand"
        hid = mujoco.mj_name2id(self.model, _B, hand)
        chosen = {hand: self.data.xmat[hid].reshape(3, 3).T @ flip} if hid >= 0 else {}
        try:  # a dry run of what mirror_model_xml will write, which also gives every body's normal
            meshes = MeshReflections()
            xml, normals, _ = reflect_subtree(self.xml, self.root_name, base, meshes, free_top=False, chosen=chosen)
            reflect_meshes(xml, meshes)
        except MirrorgenError as exc:
            raise MirrorgenError(f"the robot's mirror image cannot be written: {exc.message}", key="model_file",
                                 hint="mirror this robot with --arm auto") from None
        joints = tuple(mj_name(self.model, _J, j) for j in list(arm_ids) + list(grip_ids))
        return g, _ro(flip), RobotImage(
            body=self.root_name, body_id=self.root_id, geoms=(), symmetry_axes=(), preferred_axes=(),
            chiral_reason="the whole robot, by --arm mirror-image", mirror_normal=_ro(base),
            body_normals={name: _ro(m) for name, m in normals.items()}, joints=joints, hand=hand if chosen else "")

    def gripper_image(self, g: GripperJoints | None) -> GripperImage | None:
        """The record of a gripper that is its own mirror image (None for a mapped gripper)."""
        if g is None or not g.mirror_image:
            return None
        b = mujoco.mj_name2id(self.model, _B, g.root)
        m = _ro(g.normal)
        return GripperImage(body=g.root, body_id=int(b), geoms=(), symmetry_axes=(), preferred_axes=(),
                            chiral_reason=f"the hand has no joint mirror map: {g.reason}", mirror_normal=m,
                            body_normals=self.subtree_normals(b, m), joints=g.names)

    def flip_normal(self, gripper: GripperJoints | None, ik: bool) -> np.ndarray:
        """The world normal of the tool flip ``C`` at ``q_ref``: the mirror normal itself for arms
        with a joint map (the robot is its own mirror there); for IK arms the gripper's own
        symmetry normal (the twin's hand is then the reflection of a real hand), or for a hand
        that is a mirror image the normal it is reflected about (``gripper.normal``), so that the
        IK puts the twin's hand frame at ``P X C`` and the reflected hand at the reflection."""
        if not ik or gripper is None:
            return self.plane.normal
        root = mujoco.mj_name2id(self.model, _B, gripper.root)
        return _ro(self.data.xmat[root].reshape(3, 3) @ np.asarray(gripper.normal))

    def tool(self, flip_world: np.ndarray) -> tuple[str | None, np.ndarray | None]:
        """The grip site and the tool flip's normal in its frame at ``q_ref`` (None, None without one)."""
        grip_site = f"{self.gripper_prefix}grip_site"
        sid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, grip_site)
        if sid < 0:
            return None, None
        return grip_site, _ro(self.data.site_xmat[sid].reshape(3, 3).T @ flip_world)

    # -- geoms and symmetry --------------------------------------------------------------------
    def _geom(self, g: int, r_top: np.ndarray, p_top: np.ndarray) -> Geom:
        m, data = self.model, self.data
        gname = mj_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        gtype = GEOM_TYPE_NAMES.get(int(m.geom_type[g]), "unknown")
        mesh = None
        if gtype == "box" and np.allclose(m.geom_size[g], PLACEHOLDER, rtol=0, atol=1e-12):
            gtype = "mesh"
            if gname and gname.startswith("__mirrorgen_mesh"):
                mesh = gname.split("__", 3)[-1]
                gname = None
            else:
                mesh = self.mesh_of.get(gname or "", None)
        rot = r_top.T @ data.geom_xmat[g].reshape(3, 3)
        pos = r_top.T @ (data.geom_xpos[g] - p_top)
        collision = bool(m.geom_contype[g] or m.geom_conaffinity[g])
        return Geom(gname, gtype, m.geom_size[g].copy(), pos, rot, collision, int(m.geom_group[g]), mesh)

    def geoms_of(self, top: int) -> list[Geom]:
        """Geoms of the subtree under top-level body ``top`` (0: the worldbody's own), in its frame."""
        m, data = self.model, self.data
        r_top, p_top = data.xmat[top].reshape(3, 3), data.xpos[top]
        out = []
        for g in range(m.ngeom):
            b = int(m.geom_bodyid[g])
            if (top == 0 and b != 0) or (top != 0 and (b == 0 or self.top_of(b) != top)):
                continue
            if self.symmetry_geoms == "collision" and not (m.geom_contype[g] or m.geom_conaffinity[g]):
                continue
            out.append(self._geom(g, r_top, p_top))
        return out

    def frame_points(self, top: int) -> np.ndarray:
        """Origins of sites and child bodies of the subtree, in the top body's frame."""
        m, data = self.model, self.data
        r_top, p_top = data.xmat[top].reshape(3, 3), data.xpos[top]
        pts = [data.xpos[b] for b in range(1, m.nbody) if b != top and self.top_of(b) == top]
        pts += [data.site_xpos[s] for s in range(m.nsite) if self.top_of(int(m.site_bodyid[s])) == top
                and m.site_bodyid[s] != 0]
        if not pts:
            return np.zeros((0, 3))
        return (np.asarray(pts) - p_top) @ r_top

    def axes_for(self, top: int, geoms: list[Geom]):
        """Symmetry axes of a body's geoms, the preferred ones (fixing its frame points too),
        and why it is chiral if it has none."""
        axes = geom_set_symmetry_axes(geoms, self.sym_atol)
        pts = self.frame_points(top)
        pref = tuple(m for m in axes if np.all(np.abs(pts @ m) <= self.sym_atol)) if len(pts) else axes
        return axes, (pref or axes), chiral_reason(geoms, axes)

    def free_objects(self, free_ids: list[int]) -> tuple[FreeObject, ...]:
        m, out = self.model, []
        for j in free_ids:
            b = int(m.jnt_bodyid[j])
            geoms = self.geoms_of(b)
            axes, pref, why = self.axes_for(b, geoms)
            joints = self.articulated.get(b, [])
            mirror = None
            if joints or not axes:  # the body-frame axis nearest the mirror normal at its XML pose
                local_normal = self.data.xmat[b].reshape(3, 3).T @ self.plane.normal
                mirror = _ro(choose_axis(pref if joints and pref else AXES, local_normal))
            out.append(FreeObject(body=mj_name(m, _B, b) or f"<body {b}>", joint=mj_name(m, _J, j) or "",
                                  body_id=b, qpos_adr=int(m.jnt_qposadr[j]), qvel_adr=int(m.jnt_dofadr[j]),
                                  geoms=tuple(geoms), symmetry_axes=axes, preferred_axes=pref, chiral_reason=why,
                                  mirror_normal=mirror, body_normals=self.subtree_normals(b, mirror),
                                  **self.joint_fields(joints)))
        return tuple(out)

    def subtree_normals(self, top: int, m_top: np.ndarray | None) -> dict[str, np.ndarray]:
        """Each body below ``top`` with its mirror-image normal ``m_B = R_B^T m_parent`` (its
        orientation in its parent kept, :mod:`mirrorgen.scene.mirror_image`); {} without one."""
        if m_top is None:
            return {}
        m = self.model
        normals = {top: np.asarray(m_top, dtype=np.float64)}
        for b in range(top + 1, m.nbody):  # MuJoCo numbers a parent before its children
            p = int(self.parent[b])
            if p in normals:
                normals[b] = quat_wxyz_to_rotation(m.body_quat[b]).T @ normals[p]
        return {mj_name(m, _B, b) or f"<body {b}>": _ro(v) for b, v in normals.items()}

    def _in_place(self, b: int, local: list[Geom]) -> bool:
        """Whether fixed body ``b`` already maps onto itself under the mirror."""
        data, S, d, atol = self.data, self.plane.linear, self.plane.offset, self.sym_atol
        r_b, p_b = data.xmat[b].reshape(3, 3), data.xpos[b]
        world_geoms = [g.transformed(r_b, p_b) for g in local]
        pts = self.frame_points(b) @ r_b.T + p_b
        return (geom_sets_match([g.transformed(S, d) for g in world_geoms], world_geoms, atol)
                and abs(self.plane.signed_distance(p_b)) <= atol and points_map(pts @ S.T + d, pts, atol))

    def fixed_bodies(self) -> tuple[tuple[FixedBody, ...], tuple[str, ...]]:
        """Top-level jointless bodies outside the robot: those the mirror moves, and the names
        of those symmetric in place (left alone)."""
        m = self.model
        # bodies with a free joint, or a joint that is neither free nor articulated (ball), are not fixed
        jointed_tops = {top for j in range(m.njnt) if (top := self.top_of(int(m.jnt_bodyid[j]))) not in self.articulated
                        or m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE}
        fixed, symmetric = [], []
        for b in range(1, m.nbody):
            if self.parent[b] != 0 or b in self.robot_ids or b in jointed_tops:
                continue
            name = mj_name(m, _B, b)
            local = self.geoms_of(b)
            joints = self.articulated.get(b, [])
            if not joints and self._in_place(b, local):
                symmetric.append(name or f"<body {b}>")
                continue
            if name is None:
                self.warnings.append(f"unnamed top-level body {b} is not mirror-symmetric in place and cannot "
                                     "be located in the XML to be reflected")
            axes, pref, why = self.axes_for(b, local)
            mirror = None
            if joints or not axes:  # the exact normal R^T n: the twin keeps the body's orientation
                mirror = _ro(quat_wxyz_to_rotation(m.body_quat[b]).T @ self.plane.normal)
            fixed.append(FixedBody(body=name or f"<body {b}>", body_id=b, pos=_ro(m.body_pos[b]),
                                   quat_wxyz=_ro(m.body_quat[b]), geoms=tuple(local), symmetry_axes=axes,
                                   preferred_axes=pref, chiral_reason=why, mirror_normal=mirror,
                                   body_normals=self.subtree_normals(b, mirror), **self.joint_fields(joints)))
        return tuple(fixed), tuple(symmetric)

    def joint_fields(self, joints: list[int]) -> dict:
        """The ``joints``, ``joint_qpos_adr`` and ``joint_qvel_adr`` of a moved body."""
        m = self.model
        return {"joints": tuple(mj_name(m, _J, j) or f"<joint {j}>" for j in joints),
                "joint_qpos_adr": tuple(int(m.jnt_qposadr[j]) for j in joints),
                "joint_qvel_adr": tuple(int(m.jnt_dofadr[j]) for j in joints)}

    def world_warnings(self) -> None:
        """Worldbody geoms that are not symmetric about the plane, and mocap bodies."""
        S, d, atol = self.plane.linear, self.plane.offset, self.sym_atol
        world = self.geoms_of(0)
        if not geom_sets_match([g.transformed(S, d) for g in world], world, atol):
            bad = [g.name or g.type for g in world
                   if not any(same_geom(g.transformed(S, d), h, atol) for h in world)]
            self.warnings.append("worldbody geoms not symmetric about the mirror plane: " + ", ".join(bad[:8]))
        if self.model.nmocap:
            self.warnings.append(f"{self.model.nmocap} mocap bodies: their poses are not part of the state and "
                                 "are not mirrored")


# ---------------------------------------------------------------------------------------
# The scene
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SceneModel:
    """Everything :mod:`mirrorgen.scene.states` needs to mirror states and the model XML.

    Build with :meth:`from_xml`. ``plane`` is the robot's sagittal plane (through the base
    body, normal = the base's y axis), the only plane the joint map mirrors across.
    """

    model: mujoco.MjModel = field(repr=False)
    robot_name: str | None
    robot_prefix: str
    gripper_prefix: str
    robot_root: str
    q_ref: np.ndarray
    arm_joints: tuple[ArmJoint, ...]
    gripper: GripperJoints | None
    free_objects: tuple[FreeObject, ...]
    fixed_bodies: tuple[FixedBody, ...]
    symmetric_bodies: tuple[str, ...]
    uncovered: tuple[tuple[str, str], ...]
    plane: Plane
    grip_site: str | None
    tool_normal: np.ndarray | None
    warnings: tuple[str, ...]
    robot_body_ids: tuple[int, ...] = field(repr=False)
    #: "joint_map" (``q* = q_ref + s (q - q_ref)``), "ik" (no joint-space mirror: the twin's
    #: arm joints are solved by :mod:`mirrorgen.scene.ik`; ``ik_reason`` says why) or
    #: "mirror_image" (the twin's robot is its mirror image, joint values kept: ``robot_image``)
    arm_mirror: str = "joint_map"
    ik_reason: str | None = None
    #: world normal of the tool flip ``C`` at ``q_ref`` (the plane's normal for a joint map)
    flip_normal_world: np.ndarray | None = None
    #: a gripper without a joint mirror map, replaced by its mirror image (``gripper.mirror_image``)
    gripper_image: GripperImage | None = None
    #: the whole robot replaced by its mirror image (``arm_mirror == "mirror_image"``)
    robot_image: RobotImage | None = None
    #: the arm's start configuration (robosuite's ``init_qpos``, or the ``q_ref`` given): the
    #: configuration a replay's OSC controller snapshots and holds in its null space. It differs
    #: from ``q_ref`` where the symmetric reference lies elsewhere (the UR5e: base a quarter turn
    #: away, arm stretched up; :mod:`mirrorgen.scene.reference`)
    init_qpos: np.ndarray | None = None

    @property
    def reference_moved(self) -> bool:
        """Whether ``q_ref`` is not the arm's start configuration, so the twin of ``init_qpos``
        is another posture (its controller's first snapshot and null-space target differ)."""
        return self.init_qpos is not None and len(self.q_ref) == len(self.init_qpos) and \
            bool(np.max(np.abs(np.asarray(self.q_ref) - np.asarray(self.init_qpos)), initial=0.0) > 1e-9)

    @property
    def twin_init_qpos(self) -> np.ndarray | None:
        """The twin of ``init_qpos``: the mirror image of the original's start posture (for a
        joint map, ``init_qpos`` itself for a mirror-image robot; None for an arm mirrored by IK)."""
        if self.arm_mirror == "ik" or self.init_qpos is None or not self.arm_joints:
            return None
        return mirror_joint_positions(self.init_qpos, self.q_ref, self.joint_signs)

    # -- convenience ------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    @property
    def na(self) -> int:
        return int(self.model.na)

    @property
    def state_size(self) -> int:
        """Length of robosuite 1.4's flattened state ``[time, qpos, qvel]``."""
        return 1 + self.nq + self.nv

    @property
    def joint_signs(self) -> np.ndarray:
        return np.array([j.sign for j in self.arm_joints], dtype=int)

    @property
    def arm_joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.arm_joints)

    @property
    def asymmetric_limits(self) -> tuple[str, ...]:
        """Arm joints whose limits are not symmetric about ``q_ref`` (Panda: joint 7)."""
        return tuple(j.name for j in self.arm_joints if not j.limits_symmetric)

    @property
    def chiral_objects(self) -> tuple[str, ...]:
        return tuple(o.body for o in self.free_objects if o.chiral)

    @property
    def chiral_fixed_bodies(self) -> tuple[str, ...]:
        return tuple(b.body for b in self.fixed_bodies if b.chiral)

    @property
    def mirror_images(self) -> tuple[MovedBody, ...]:
        """Free objects, fixed bodies and a gripper whose twin is their mirror image, written into
        ``model_file`` (chiral and articulated ones, a gripper without a joint mirror map:
        :mod:`mirrorgen.scene.mirror_image`)."""
        robot = tuple(b for b in (self.gripper_image, self.robot_image) if b is not None)
        return tuple(b for b in self.free_objects + self.fixed_bodies if b.mirror_image) + robot

    @property
    def mirror_image_normals(self) -> dict[str, np.ndarray]:
        """Every body inside a mirror image -> its body-frame normal ``m_B``: each of its points
        ``y`` is written as ``C_B y`` in the twin's scene, so it lies at the reflection of itself."""
        return {name: m for b in self.mirror_images for name, m in b.body_normals.items()}

    def mirror_image_info(self) -> list[dict]:
        """What the twin's scene replaces by its mirror image, and why (provenance, ``inspect``):
        body, ``free object`` / ``fixed body`` / ``gripper``, the reason, the reflection's
        body-frame normal, the joints reflected with it."""
        out = []
        for b in self.mirror_images:
            joints = list(b.joints)
            kind = ("gripper" if isinstance(b, GripperImage) else "robot" if isinstance(b, RobotImage)
                    else "free object" if isinstance(b, FreeObject) else "fixed body")
            why = (b.chiral_reason if kind in ("gripper", "robot") else f"articulated ({', '.join(joints)})" if joints
                   else b.chiral_reason or "no mirror symmetry")
            out.append({"body": b.body, "kind": kind, "reason": why, "normal": np.round(b.mirror_normal, 9).tolist(),
                        "joints": joints})
        return out

    def free_object(self, name: str) -> FreeObject:
        for o in self.free_objects:
            if name in (o.body, o.joint):
                return o
        raise MirrorgenError(f"no free object named {name!r}; known: "
                             + ", ".join(o.body for o in self.free_objects))

    def fixed_body(self, name: str) -> FixedBody:
        for b in self.fixed_bodies:
            if b.body == name:
                return b
        raise MirrorgenError(f"no mirrored fixed body named {name!r}; known: "
                             + ", ".join(b.body for b in self.fixed_bodies))

    def summary(self) -> str:
        def kind(b: MovedBody) -> str:
            return "mirror image" if b.mirror_image else "sym " + axes_str(b.symmetry_axes)
        objs = ", ".join(f"{o.body}({kind(o)})" for o in self.free_objects)
        fixed = ", ".join(f"{b.body}({kind(b)})" for b in self.fixed_bodies)
        return (f"robot {self.robot_name or '?'}: {len(self.arm_joints)} arm joints, signs "
                f"{self.joint_signs.tolist()}, gripper {self.gripper.names if self.gripper else None}; "
                f"free objects: {objs or '-'}; mirrored fixed bodies: {fixed or '-'}; "
                f"symmetric in place: {', '.join(self.symmetric_bodies) or '-'}; "
                f"uncovered: {', '.join(n for n, _ in self.uncovered) or '-'}")

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_xml(cls, xml_string: str, *, robot_prefix: str = "robot0_", gripper_prefix: str = "gripper0_",
                 mount_prefix: str = "mount0_", q_ref=None, robot_name: str | None = None,
                 axis_atol: float = 1e-3, sym_atol: float = 1e-5,
                 symmetry_geoms: str = "all", arm: str = "auto") -> "SceneModel":
        """Analyse an MJCF string (robomimic ``model_file`` / ``env.sim.model.get_xml()``).

        ``q_ref`` defaults to :data:`KNOWN_INIT_QPOS` of the robot model found in the XML
        (from its mesh paths, or ``robot_name``). ``symmetry_geoms`` is ``"all"`` (visual geoms
        must be symmetric too) or ``"collision"`` (only what physics sees). ``arm`` is one of
        :data:`ARM_MODES`; a ``model_file`` whose robot is already a mirror image (a twin made
        with ``"mirror_image"``, marked in the XML) is always mirrored that way, back to the robot.
        """
        if arm not in ARM_MODES:
            raise MirrorgenError(f"arm must be one of {', '.join(ARM_MODES)}, got {arm!r}", key="arm")
        marked = has_image_mark(xml_string, robot_prefix)
        image = arm == "mirror_image" or marked
        r = _SceneReader(xml_string, robot_prefix, gripper_prefix, mount_prefix, axis_atol, sym_atol,
                         symmetry_geoms)
        if robot_name is None:
            robot_name = robot_name_from_meshes(xml_string, robot_prefix)
        arm_ids, grip_ids, free_ids = r.classify_joints()
        init_qpos = q_ref = r.resolve_q_ref(q_ref, robot_name, arm_ids)
        plane = r.at_reference(q_ref, arm_ids)
        robot_image = None
        if image:
            ik_reason = None
            if marked:
                r.warnings.append("the robot in model_file is a mirror image (a twin made with --arm mirror-image): "
                                  "its twin is the robot itself, whatever --arm says")
            arm_joints = r.arm_joints(arm_ids, q_ref, image=True)
            gripper, flip, robot_image = r.robot_image(arm_ids, grip_ids)
        else:
            q_ref, ik_reason = r.symmetric_reference(q_ref, arm_ids, robot_name, grip_ids)
            arm_joints = r.arm_joints(arm_ids, q_ref, ik=ik_reason is not None)
            gripper = r.gripper(grip_ids, ik=ik_reason is not None)
            flip = r.flip_normal(gripper, ik_reason is not None)
        grip_site, tool_normal = r.tool(flip)
        free_objects = r.free_objects(free_ids)
        fixed, symmetric = r.fixed_bodies()
        r.world_warnings()
        return cls(model=r.model, robot_name=robot_name, robot_prefix=robot_prefix,
                   gripper_prefix=gripper_prefix, robot_root=r.root_name, q_ref=q_ref,
                   arm_joints=arm_joints, gripper=gripper, free_objects=free_objects,
                   fixed_bodies=fixed, symmetric_bodies=symmetric, uncovered=tuple(r.uncovered),
                   plane=plane, grip_site=grip_site, tool_normal=tool_normal, warnings=tuple(r.warnings),
                   robot_body_ids=tuple(sorted(r.robot_ids)),
                   arm_mirror="mirror_image" if image else "ik" if ik_reason else "joint_map",
                   ik_reason=ik_reason, flip_normal_world=flip,
                   gripper_image=None if image else r.gripper_image(gripper), robot_image=robot_image,
                   init_qpos=init_qpos)

    # -- checks -------------------------------------------------------------------------------
    def mirror_robot_qpos(self, qpos: np.ndarray) -> np.ndarray:
        """Arm and gripper part of a full ``qpos`` (nq,) mirrored; other entries unchanged."""
        if self.arm_mirror == "ik":
            raise MirrorgenError(f"{self.ik_reason}: the twin's arm joints come from IK (mirrorgen.scene.ik), "
                                 "not from a joint map", key="q_ref")
        q = np.array(qpos, dtype=np.float64)
        adr = [j.qpos_adr for j in self.arm_joints]
        q[adr] = mirror_joint_positions(q[adr], self.q_ref, self.joint_signs)
        if self.gripper is not None:
            adr = list(self.gripper.qpos_adr)
            q[adr] = self.gripper.mirror(np.asarray(qpos, dtype=np.float64)[adr])
        return q

    def check_robot_symmetry(self, n_samples: int = 16, seed: int = 0) -> RobotSymmetryCheck:
        """Sample arm/finger configurations within the joint ranges and compare the robot at
        ``q*`` with the reflection of the robot at ``q``: body origins as a set (fingers swap),
        and the grip site pose ``P(p)``, ``S R C_tool`` (``C_tool`` from :attr:`tool_normal`).

        Small numbers (~1e-7 m) mean the joint map is the robot's true mirror; a robot that
        is not symmetric at ``q_ref`` shows errors of centimetres. A robot that becomes its
        mirror image has no joint map to check (its twin is reflected in ``model_file``).
        """
        if self.robot_image is not None:
            raise MirrorgenError("the robot becomes its mirror image (arm='mirror_image'): there is no joint map to "
                                 "check; compare the twin's model_file instead", key="arm")
        m = self.model
        d = mujoco.MjData(m)
        rng = np.random.default_rng(seed)
        S, off = self.plane.linear, self.plane.offset
        sid = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, self.grip_site) if self.grip_site else -1)
        C = np.eye(3) - 2.0 * np.outer(self.tool_normal, self.tool_normal) if sid >= 0 else None
        hand = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in self.mirror_image_normals}
        bodies = [b for b in self.robot_body_ids if b not in hand]  # a mirror-image hand: only in the twin's model
        joints = [j.joint_id for j in self.arm_joints]
        if self.gripper is not None:
            joints += [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in self.gripper.names]
        eb = es = er = 0.0
        for _ in range(int(n_samples)):
            q = m.qpos0.copy()
            for j in joints:
                lo, hi = (m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi))
                q[m.jnt_qposadr[j]] = rng.uniform(lo, hi)
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            xb = d.xpos[bodies] @ S.T + off
            site = (d.site_xpos[sid] @ S.T + off, S @ d.site_xmat[sid].reshape(3, 3) @ C) if sid >= 0 else None
            d.qpos[:] = self.mirror_robot_qpos(q)
            mujoco.mj_kinematics(m, d)
            yb = d.xpos[bodies]
            dist = np.linalg.norm(xb[:, None] - yb[None], axis=-1)
            eb = max(eb, float(dist.min(axis=1).max()), float(dist.min(axis=0).max()))
            if site is not None:
                es = max(es, float(np.linalg.norm(d.site_xpos[sid] - site[0])))
                rel = d.site_xmat[sid].reshape(3, 3).T @ site[1]
                er = max(er, _rotation_angle_deg(rel))
        return RobotSymmetryCheck(int(n_samples), eb, es, er)

    def check_plane(self, plane: Plane, atol: float = 1e-6) -> Plane:
        """Raise unless ``plane`` is this scene's robot plane (the joint map only mirrors across it)."""
        if plane is None or plane is self.plane:  # the scene's own plane (every demo of a run)
            return self.plane
        if not isinstance(plane, Plane):
            raise MirrorgenError(f"plane must be a mirrorgen.geometry.reflection.Plane, got {type(plane).__name__}",
                                 key="plane")
        ang = np.radians(angle_between_planes_deg(plane, self.plane))
        dist = abs(float(plane.signed_distance(self.plane.point)))
        if ang > atol or dist > atol:
            raise MirrorgenError(
                f"mirror plane (normal {np.round(plane.normal, 4).tolist()}, through "
                f"{np.round(plane.point, 4).tolist()}) is not the robot's sagittal plane (normal "
                f"{np.round(self.plane.normal, 4).tolist()} through {self.robot_root} at "
                f"{np.round(self.plane.point, 4).tolist()}): the joint map only mirrors across the latter",
                key="plane", hint="use scene.plane")
        return plane


# ---------------------------------------------------------------------------------------

def _rotation_angle_deg(r: np.ndarray) -> float:
    """The angle of rotation matrix ``r``, as ``atan2(|skew|, cos)``: accurate near 0, where
    ``arccos((tr - 1) / 2)`` turns a rounding error of 1e-16 into 1e-6 deg."""
    skew = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    return float(np.degrees(np.arctan2(np.linalg.norm(skew), (np.trace(r) - 1.0) / 2.0)))


def quat_wxyz_to_rotation(q_wxyz) -> np.ndarray:
    """A MuJoCo (wxyz) quaternion as a rotation matrix."""
    return quat_xyzw_to_matrix(np.roll(np.asarray(q_wxyz, dtype=np.float64), -1))


def _ro(x) -> np.ndarray:
    a = np.array(x, dtype=np.float64)
    a.setflags(write=False)
    return a
