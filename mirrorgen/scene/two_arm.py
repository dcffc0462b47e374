"""Two-arm scenes (robosuite's TwoArm tasks, robots ``robot0_`` and ``robot1_``): the mirror
plane, each joint's partner across both robots, and the mirror of their MuJoCo states.

Each arm is first read on its own (:meth:`mirrorgen.scene.model.SceneModel.from_xml` with its
prefixes: its symmetric reference configuration ``q_ref``, its gripper), then the scene is
mirrored across one plane, either

* ``"exchange"``: the perpendicular bisector of the two robot bases (robosuite's
  ``single-arm-opposed`` TwoArmLift: bases at y = -0.56 and +0.56, so the plane y = 0, the one
  agentview's image flip reflects across). It maps robot0 onto robot1: the twin's robot0 is the
  reflection of the source's robot1 and vice versa;
* ``"sagittal"``: the arms' shared sagittal plane (both bases' own mirror planes must be one
  plane: opposed bases on one line, x = x_base). Each arm maps onto itself.

**Joint partners.** With every arm at its ``q_ref`` and every other joint at ``qpos0`` (the
grippers open as the model defines them), joint ``k`` is the *partner* of joint ``j`` when the
reflection of ``k``'s anchor is ``j``'s anchor and the reflection of its axis is ``±`` ``j``'s
axis (both hinge, or both slide), searched among the hinge and slide joints of *both* robots and
grippers. The sign follows the axes as for one arm (a turn reflects to the opposite turn about
the reflected axis, a slide to the same slide): hinge ``S u_k = u_j`` -> ``-1``, ``= -u_j`` ->
``+1``; slides the opposite. Then ``q*[j] = q_ref[j] + sign (q[k] - q_ref[k])`` and
``qd*[j] = sign qd[k]``. Where two joints qualify (the Panda's finger slides share their anchor at
``qpos0``) the one whose range is the image of ``j``'s wins, as in
:mod:`mirrorgen.scene.gripper`. Every robot joint must have exactly one partner and the map must
be an involution; otherwise the scene is refused in one line.

Free objects are mirrored as in single-arm scenes (:mod:`mirrorgen.scene.states`: ``P(p)``,
``S R C_m`` with the object's preferred symmetry, which for TwoArmLift's pot is the one that
keeps its two differently coloured handles where the reflection puts them). Top-level fixed
bodies must be symmetric in place about the plane (no reflected fixed bodies or mirror images are
written into ``model_file``). Task bodies fixed in a hand (TwoArmPegInHole's peg and hole:
:class:`HeldBody`) are re-attached in the twin's ``model_file`` where their mirror images are
(:meth:`TwoArmScene.twin_xml`); otherwise the twin's ``model_file`` is the source's.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import invert_pose_matrices, pose_matrices
from mirrorgen.geometry.reflection import Plane, angle_between_planes_deg, reflection_normal
from mirrorgen.scene.mjcf import GEOM_TYPE_NAMES, kinematic_model, mj_name
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.states import as_states, mirror_free_objects
from mirrorgen.scene.symmetry import (Geom, chiral_reason, choose_axis, geom_set_symmetry_axes, geom_sets_match,
                                      same_geom)
from mirrorgen.scene.xml_edit import move_body, set_body_pose

__all__ = ["ARM_PREFIXES", "PLANE_KINDS", "HeldBody", "JointPartner", "TwoArmScene"]

#: (robot, gripper, mount) name prefixes of robosuite's two robots
ARM_PREFIXES = (("robot0_", "gripper0_", "mount0_"), ("robot1_", "gripper1_", "mount1_"))
#: how the plane is chosen: "exchange" (the bases' bisector) or "sagittal" (the arms' shared plane)
PLANE_KINDS = ("exchange", "sagittal")

_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_J = mujoco.mjtObj.mjOBJ_JOINT
_B = mujoco.mjtObj.mjOBJ_BODY


@dataclass(frozen=True, eq=False)
class JointPartner:
    """The twin's joint ``name`` is the reflection of the source's joint ``source``:
    ``q*[name] = q_ref + sign (q[source] - source_q_ref)``, ``qd*[name] = sign qd[source]``."""

    name: str
    qpos_adr: int
    qvel_adr: int
    q_ref: float
    source: str
    source_qpos_adr: int
    source_qvel_adr: int
    source_q_ref: float
    sign: int


@dataclass(frozen=True, eq=False)
class HeldBody:
    """A task body inside robot ``robot``'s kinematic tree that is not part of the robot (named without
    its prefixes: TwoArmPegInHole's ``peg_main`` in robot0's hand, ``hole_main`` in robot1's), fixed
    in its ``parent`` body.

    The twin's joints move the parent to ``S R_p C_p`` (``C_p``: the parent's flip, read at the
    reference configuration), which would carry the body to ``S R_p C_p r``: off the reflection
    ``P(p)`` wherever ``C_p r != r``. robosuite rounds the Panda hand's quaternion (0.923785, 0,
    0, -0.382911: 4.9e-4 rad from 45 deg), which tilts ``C_p`` off the hand's y axis and would put the
    hole, 11 cm out along the hand's x axis, 0.1 mm from its reflection. So the twin's
    ``model_file`` fixes the body at ``twin_pos_in_parent = C_p r`` with the rotation
    ``C_p R_rel C_b`` (``C_b = I - 2 m m^T``, ``m`` = ``normal``: the symmetry of its geoms nearest
    the flip it gets from the hand): the twin holds it at exactly ``P(p)``, ``S R C_b``, its mirror image.
    Under the plane exchanging the arms the twin's other robot holds it (``twin_robot``), in its own
    ``twin_parent`` (the same body of that robot): the twin's ``model_file`` moves it there."""

    body: str
    body_id: int
    robot: int
    parent: str
    normal: np.ndarray
    twin_pos_in_parent: np.ndarray
    twin_quat_in_parent_wxyz: np.ndarray
    #: the twin's robot holding it (``robot``'s partner: the other one under the exchange) and its parent there
    twin_robot: int = 0
    twin_parent: str = ""


@dataclass(frozen=True, eq=False)
class TwoArmScene:
    """A scene with two robots and its mirror across :attr:`plane` (build with :meth:`from_xml`).

    ``arms`` are the single-arm analyses of robot0 and robot1; ``robot_partner[i]`` is the source
    robot whose reflection the twin's robot ``i`` is ((1, 0) when the plane exchanges them)."""

    model: mujoco.MjModel
    arms: tuple[SceneModel, SceneModel]
    plane_kind: str
    plane: Plane
    partners: tuple[JointPartner, ...]
    robot_partner: tuple[int, int]
    warnings: tuple[str, ...]
    #: (camera, its partner or None): the twin's image of a camera is its partner's image, flipped
    camera_partners: tuple[tuple[str, str | None], ...] = ()
    #: task bodies fixed in a robot's hand (TwoArmPegInHole's peg and hole: :class:`HeldBody`)
    held: tuple[HeldBody, ...] = ()
    #: the compiled model of :meth:`twin_xml` (the source's ``model`` when nothing is held)
    twin_model: mujoco.MjModel | None = None

    def twin_xml(self, xml: str) -> str:
        """The twin's ``model_file``: the source's, each held body fixed where its mirror image is
        (:class:`HeldBody`); the source's own text when nothing is held."""
        for h in self.held:
            if h.twin_parent != h.parent:
                xml = move_body(xml, h.body, h.twin_parent)
            xml = set_body_pose(xml, h.body, h.twin_pos_in_parent, h.twin_quat_in_parent_wxyz)
        return xml

    @property
    def exchange(self) -> bool:
        """Whether the plane maps each robot onto the other."""
        return self.robot_partner == (1, 0)

    @property
    def free_objects(self):
        return self.arms[0].free_objects

    @property
    def state_size(self) -> int:
        """Length of robosuite 1.4's flattened state (one model: the arms' analyses share it)."""
        return self.arms[0].state_size

    def plane_info(self) -> dict:
        """The plane, what it does with the arms and each joint's partner (provenance, ``inspect``)."""
        return {"kind": self.plane_kind, "normal": np.round(self.plane.normal, 9).tolist(),
                "point": np.round(self.plane.point, 9).tolist(), "exchanges_arms": self.exchange,
                "robot_partner": list(self.robot_partner),
                "joint_partners": {p.name: [p.source, p.sign] for p in self.partners},
                "camera_partners": dict(self.camera_partners),
                "held_bodies": {h.body: {"held_by": f"robot{h.robot}", "twin_held_by": f"robot{h.twin_robot}"}
                                for h in self.held}}

    def summary(self) -> str:
        what = "exchanges robot0 and robot1" if self.exchange else "maps each arm onto itself"
        return (f"two arms ({self.arms[0].robot_name}, {self.arms[1].robot_name}); plane {self.plane_kind} "
                f"(normal {np.round(self.plane.normal, 6).tolist()} through {np.round(self.plane.point, 6).tolist()}) "
                f"{what}; {len(self.partners)} joint partners; free objects: "
                f"{', '.join(o.body for o in self.free_objects) or '-'}")

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_xml(cls, xml_string: str, *, plane: str = "exchange", axis_atol: float = 1e-3,
                 pos_atol: float = 1e-6) -> "TwoArmScene":
        """Read both robots of an MJCF string and pair every robot joint with its partner across
        the plane of kind ``plane`` (:data:`PLANE_KINDS`)."""
        if plane not in PLANE_KINDS:
            raise MirrorgenError(f"two-arm plane must be one of {', '.join(PLANE_KINDS)}, got {plane!r}", key="plane")
        arms = tuple(SceneModel.from_xml(xml_string, robot_prefix=r, gripper_prefix=g, mount_prefix=mt)
                     for r, g, mt in ARM_PREFIXES)
        _check_arms(arms)
        model = arms[0].model
        data = _reference_data(model, arms)
        the_plane = _exchange_plane(model, data) if plane == "exchange" else _sagittal_plane(arms)
        joints = _robot_joints(model, arms)
        partners = _joint_partners(model, data, joints, the_plane, axis_atol, pos_atol)
        robot_partner = _robot_partner(partners)
        warnings = _fixed_geoms_check(model, data, arms, the_plane)
        held = _held_bodies(model, data, arms, the_plane, robot_partner)
        scene = cls(model=model, arms=arms, plane_kind=plane, plane=the_plane, partners=partners,
                    robot_partner=robot_partner, warnings=tuple(warnings),
                    camera_partners=_camera_partners(model, data, the_plane), held=held, twin_model=model)
        if held:
            object.__setattr__(scene, "twin_model", kinematic_model(scene.twin_xml(xml_string)))
        return scene

    # -- states ---------------------------------------------------------------------------
    def mirror_states(self, states, *, axis_choice: str = "first", normals: dict | None = None) -> np.ndarray:
        """Mirror flattened states ``(T, 1+nq+nv)`` (or one row) across :attr:`plane`: robot joints
        from their partners, free objects as in :func:`mirrorgen.scene.states.mirror_states`."""
        if axis_choice not in ("first", "each"):
            raise MirrorgenError(f"axis_choice must be 'first' or 'each', got {axis_choice!r}")
        single = np.ndim(states) == 1
        x = as_states(states, self.arms[0])
        if x.shape[0] == 0:
            return x[0] if single else x
        nq = int(self.model.nq)
        qpos, qvel = x[:, 1:1 + nq], x[:, 1 + nq:]
        out = x.copy()
        oq, ov = out[:, 1:1 + nq], out[:, 1 + nq:]
        done_q, done_v = np.zeros(nq, bool), np.zeros(int(self.model.nv), bool)
        for p in self.partners:
            oq[:, p.qpos_adr] = p.q_ref + p.sign * (qpos[:, p.source_qpos_adr] - p.source_q_ref)
            ov[:, p.qvel_adr] = p.sign * qvel[:, p.source_qvel_adr]
            done_q[p.qpos_adr] = done_v[p.qvel_adr] = True
        mirror_free_objects(self.free_objects, self.plane, qpos, qvel, oq, ov, done_q, done_v, axis_choice, normals)
        if not (done_q.all() and done_v.all()):  # _check_arms refuses such scenes
            raise MirrorgenError(f"qpos entries {np.flatnonzero(~done_q).tolist()} are not covered by the mirror",
                                 key="states")
        return out[0] if single else out


# ---------------------------------------------------------------------------------------
# Steps of TwoArmScene.from_xml
# ---------------------------------------------------------------------------------------

def _check_arms(arms: tuple[SceneModel, SceneModel]) -> None:
    """Refuse what phase 1 does not mirror: an arm without a joint map, a gripper without one,
    mirror-image objects, uncovered joints (fixed bodies: :func:`_fixed_geoms_check`, about the
    plane actually used; each arm's own analysis judged them about its own sagittal plane)."""
    for i, a in enumerate(arms):
        if a.arm_mirror != "joint_map":
            raise MirrorgenError(f"two-arm scenes need arms with a joint mirror map; robot{i}: {a.ik_reason}",
                                 key="model_file")
        if a.gripper is not None and a.gripper.mirror_image:  # an arm without a gripper (TwoArmPegInHole's) is fine
            raise MirrorgenError(f"two-arm scenes need grippers with a joint mirror map; gripper{i} has none",
                                 key="model_file")
        images = [o.body for o in a.free_objects if o.mirror_image]
        uncovered = [n for n, _ in a.uncovered]
        if images or uncovered:
            raise MirrorgenError("two-arm scenes with mirror-image objects or uncovered joints are not supported yet "
                                 f"({', '.join(images + uncovered)})", key="model_file")


def _reference_data(model: mujoco.MjModel, arms) -> mujoco.MjData:
    """Kinematics with every arm at its ``q_ref`` and every other joint at ``qpos0``."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    for a in arms:
        data.qpos[[j.qpos_adr for j in a.arm_joints]] = a.q_ref
    mujoco.mj_kinematics(model, data)
    return data


def _exchange_plane(model, data) -> Plane:
    """The perpendicular bisector of the two robot bases' origins."""
    b0, b1 = (data.xpos[mujoco.mj_name2id(model, _B, f"{r}base")].copy() for r, _, _ in ARM_PREFIXES)
    if np.linalg.norm(b1 - b0) < 1e-6:
        raise MirrorgenError("the two robot bases coincide: no plane exchanges them", key="model_file")
    return Plane.from_normal_point(b1 - b0, (b0 + b1) / 2.0)


def _sagittal_plane(arms) -> Plane:
    """The arms' shared sagittal plane (refused when their own planes differ)."""
    p0, p1 = arms[0].plane, arms[1].plane
    if angle_between_planes_deg(p0, p1) > 1e-6 or abs(float(p0.signed_distance(p1.point))) > 1e-6:
        raise MirrorgenError("the arms' sagittal planes differ (normal "
                             f"{np.round(p0.normal, 4).tolist()} through {np.round(p0.point, 4).tolist()}, normal "
                             f"{np.round(p1.normal, 4).tolist()} through {np.round(p1.point, 4).tolist()}): no plane "
                             "maps each arm onto itself", key="plane", hint="use the exchange plane")
    return p0


def _robot_joints(model, arms) -> list[int]:
    """Arm and gripper joints of both robots, in model order."""
    ids = []
    for a in arms:
        ids += [j.joint_id for j in a.arm_joints]
        ids += [mujoco.mj_name2id(model, _J, n) for n in (a.gripper.names if a.gripper is not None else ())]
    return sorted(ids)


def _range_mismatch(model, j: int, k: int, sign: int, qr_j: float, qr_k: float) -> float:
    """How far the image of ``k``'s range under the partner map is from ``j``'s range."""
    if not (model.jnt_limited[j] and model.jnt_limited[k]):
        return 0.0
    image = sorted(qr_j + sign * (np.asarray(model.jnt_range[k]) - qr_k))
    return float(np.max(np.abs(np.asarray(image) - model.jnt_range[j])))


def _joint_partners(model, data, joints: list[int], plane: Plane, axis_atol: float,
                    pos_atol: float) -> tuple[JointPartner, ...]:
    """Each joint's partner across ``plane`` (see the module docstring), checked to be an involution."""
    anchors = plane.reflect_points(np.array([data.xanchor[k] for k in joints]))
    axes = plane.reflect_vectors(np.array([data.xaxis[k] for k in joints]))
    qref = {j: float(data.qpos[model.jnt_qposadr[j]]) for j in joints}
    found: dict[int, tuple[int, int]] = {}
    for j in joints:
        best = None
        for i, k in enumerate(joints):
            dot = float(axes[i] @ data.xaxis[j])
            if model.jnt_type[k] != model.jnt_type[j] or abs(abs(dot) - 1.0) > axis_atol:
                continue
            if np.linalg.norm(anchors[i] - data.xanchor[j]) > pos_atol:
                continue
            sign = (-1 if dot > 0 else 1) * (1 if model.jnt_type[j] == _HINGE else -1)
            cost = _range_mismatch(model, j, k, sign, qref[j], qref[k])
            if best is None or cost < best[0] - 1e-9:
                best = (cost, k, sign)
        if best is None:
            raise MirrorgenError(f"joint {mj_name(model, _J, j)!r} has no partner across the plane (normal "
                                 f"{np.round(plane.normal, 4).tolist()} through {np.round(plane.point, 4).tolist()}): "
                                 "no joint of either robot is its reflection at the reference configuration",
                                 key="model_file")
        found[j] = best[1:]
    for j, (k, _) in found.items():
        if found[k][0] != j:
            raise MirrorgenError(f"joint partners are not an involution: {mj_name(model, _J, j)!r} -> "
                                 f"{mj_name(model, _J, k)!r} -> {mj_name(model, _J, found[k][0])!r}",
                                 key="model_file")
    return tuple(JointPartner(mj_name(model, _J, j), int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]), qref[j],
                              mj_name(model, _J, k), int(model.jnt_qposadr[k]), int(model.jnt_dofadr[k]), qref[k],
                              int(s))
                 for j, (k, s) in sorted(found.items()))


def _robot_partner(partners: tuple[JointPartner, ...]) -> tuple[int, int]:
    """Which source robot each twin robot is the reflection of, from its joints' partners (all of
    a robot's joints must agree)."""
    def robot(name: str) -> int:
        return next(i for i, pre in enumerate(ARM_PREFIXES) if name.startswith(pre))
    pairs = {(robot(p.name), robot(p.source)) for p in partners}
    out = tuple(dict(pairs)[i] for i in (0, 1))
    if len(pairs) != 2 or sorted(out) != [0, 1]:
        raise MirrorgenError(f"the plane maps joints of one robot onto both robots ({sorted(pairs)})",
                             key="model_file")
    return out


def _held_bodies(model, data, arms, plane: Plane, robot_partner, atol: float = 1e-5) -> tuple[HeldBody, ...]:
    """The task bodies in the robots' trees (:class:`HeldBody`), each held in the twin by the robot
    the plane maps its own onto, in that robot's body of its parent's name."""
    out = []
    for i, a in enumerate(arms):
        k = robot_partner.index(i)  # the twin's robot k is the reflection of the source's robot i
        for b in a.robot_body_ids:
            name = mj_name(model, _B, b)
            if name.startswith(ARM_PREFIXES[i]) or model.body_parentid[b] == 0:
                continue
            out.append(_held_body(model, data, int(b), name, i, k, plane, atol))
    return tuple(out)


def _frame(data, b: int) -> np.ndarray:
    """Body ``b``'s world frame (4, 4)."""
    return pose_matrices(data.xpos[b], data.xmat[b].reshape(3, 3))


def _held_body(model, data, b: int, name: str, robot: int, twin_robot: int, plane: Plane, atol: float) -> HeldBody:
    """One :class:`HeldBody`. At the reference configuration the twin's parent ``p'`` (the twin robot's
    body of the parent's name) is ``P X_p G``; the body, ``X_b = X_p T``, must be at ``P X_b F`` (``F``
    the reflection of its geoms' symmetry ``m`` through its origin, which makes the pose proper), so
    it is fixed in ``p'`` at ``T' = G^-1 T F``. ``m`` is the symmetry nearest the flip ``T^-1 G^-1 T``
    would give it."""
    p = int(model.body_parentid[b])
    parent = mj_name(model, _B, p)
    if not parent.startswith(ARM_PREFIXES[robot]):
        raise MirrorgenError(f"body {name!r} is a child of {parent!r}, itself held in robot{robot}'s hand: nested held "
                             "bodies are not supported", key="model_file")
    j = next(j for j, pre in enumerate(ARM_PREFIXES[robot]) if parent.startswith(pre))  # robot, gripper or mount
    twin_parent = ARM_PREFIXES[twin_robot][j] + parent[len(ARM_PREFIXES[robot][j]):]
    q = mujoco.mj_name2id(model, _B, twin_parent)
    if q < 0:
        raise MirrorgenError(f"body {name!r} is held by robot{robot}'s {parent!r}, and the twin's robot{twin_robot} "
                             f"has no {twin_parent!r} to hold its mirror image", key="model_file")
    g = invert_pose_matrices(plane.matrix @ _frame(data, p)) @ _frame(data, q)
    n = reflection_normal(g[:3, :3])
    if n is None:
        raise MirrorgenError(f"body {name!r} held by robot{robot}: its parent {parent!r} and the twin's "
                             f"{twin_parent!r} are no mirror images at the reference configuration", key="model_file")
    t = invert_pose_matrices(_frame(data, p)) @ _frame(data, b)
    r_b, p_b = data.xmat[b].reshape(3, 3), data.xpos[b]
    geoms = [gm.transformed(r_b.T, -r_b.T @ p_b) for gm in _world_geoms(model, data, lambda k: k == b)]
    axes = geom_set_symmetry_axes(geoms, atol)
    if not axes:
        raise MirrorgenError(f"body {name!r} held by robot{robot} has no mirror symmetry through its origin "
                             f"({chiral_reason(geoms, axes)}): its mirror image would have to be written into "
                             "the hand, which mirrorgen does not do", key="model_file")
    m = choose_axis(axes, t[:3, :3].T @ n)
    flip = np.eye(4)
    flip[:3, :3] = np.eye(3) - 2 * np.outer(m, m)
    twin = invert_pose_matrices(g) @ t @ flip
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, twin[:3, :3].reshape(-1))
    return HeldBody(name, b, robot, parent, np.asarray(m, dtype=np.float64), twin[:3, 3].copy(), quat,
                    twin_robot, twin_parent)


def _camera_partners(model, data, plane: Plane, pos_atol: float = 1e-3,
                     rot_atol: float = 1e-3) -> tuple[tuple[str, str | None], ...]:
    """Each named camera's partner at the reference configuration: the camera ``k`` whose pose is
    the reflection of its own with the image's x axis flipped (``p = P p_k``, ``R = S R_k diag(-1, 1,
    1)``), so its image is ``k``'s flipped (agentview is its own partner, robot0's eye-in-hand camera
    robot1's under the exchange); None where no camera is (robosuite's Transport shoulder cameras)."""
    mujoco.mj_camlight(model, data)
    flip = np.diag([-1.0, 1.0, 1.0])
    pos = plane.reflect_points(np.asarray(data.cam_xpos, dtype=np.float64).reshape(-1, 3))
    rot = [plane.linear @ data.cam_xmat[k].reshape(3, 3) @ flip for k in range(model.ncam)]
    out = []
    for c in range(model.ncam):
        name = mj_name(model, mujoco.mjtObj.mjOBJ_CAMERA, c)
        if not name:
            continue
        hits = [k for k in range(model.ncam) if np.linalg.norm(pos[k] - data.cam_xpos[c]) <= pos_atol
                and np.max(np.abs(rot[k] - data.cam_xmat[c].reshape(3, 3))) <= rot_atol]
        out.append((name, mj_name(model, mujoco.mjtObj.mjOBJ_CAMERA, hits[0]) if hits else None))
    return tuple(out)


def _world_geoms(model, data, keep) -> list[Geom]:
    """World-frame geoms of the bodies ``keep(body_id)`` accepts."""
    out = []
    for g in range(model.ngeom):
        if not keep(int(model.geom_bodyid[g])):
            continue
        out.append(Geom(mj_name(model, mujoco.mjtObj.mjOBJ_GEOM, g), GEOM_TYPE_NAMES.get(int(model.geom_type[g]),
                                                                                         "unknown"),
                        model.geom_size[g].copy(), data.geom_xpos[g].copy(), data.geom_xmat[g].reshape(3, 3).copy(),
                        bool(model.geom_contype[g] or model.geom_conaffinity[g]), int(model.geom_group[g])))
    return out


def _fixed_geoms_check(model, data, arms, plane: Plane, atol: float = 1e-5) -> list[str]:
    """Refuse fixed scene bodies that are not symmetric in place about the plane; warn for the
    worldbody's own geoms (as single-arm scenes do)."""
    robot = set(arms[0].robot_body_ids) | set(arms[1].robot_body_ids)
    free = {o.body_id for o in arms[0].free_objects}
    parent = model.body_parentid

    def top(b: int) -> int:
        while parent[b] != 0:
            b = int(parent[b])
        return b
    S, d = plane.linear, plane.offset
    fixed = _world_geoms(model, data, lambda b: b != 0 and b not in robot and top(b) not in free)
    if not geom_sets_match([g.transformed(S, d) for g in fixed], fixed, atol):
        bad = [g.name or g.type for g in fixed if not any(same_geom(g.transformed(S, d), h, atol) for h in fixed)]
        raise MirrorgenError("two-arm scene: fixed bodies not symmetric about the mirror plane: "
                             + ", ".join(bad[:8]), key="model_file")
    world = _world_geoms(model, data, lambda b: b == 0)
    if not geom_sets_match([g.transformed(S, d) for g in world], world, atol):
        bad = [g.name or g.type for g in world if not any(same_geom(g.transformed(S, d), h, atol) for h in world)]
        return ["worldbody geoms not symmetric about the mirror plane: " + ", ".join(bad[:8])]
    return []
