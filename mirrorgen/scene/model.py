"""What in a MuJoCo scene has to be mirrored, and how, read from the dataset's ``model_file``.

robomimic stores the recording machine's MJCF (``data/demo_*`` attribute ``model_file``) with
absolute mesh and texture paths into *that* machine's robosuite install. Only kinematics are
needed here, so :func:`kinematic_model` compiles a copy of the XML with every file reference
removed (mesh/hfield geoms become tiny placeholder boxes, textures go) and everything below is
read from the compiled model. No robosuite import: the core runs without the simulator extra.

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
  :func:`mirrorgen.states.mirror_model_xml`; fixed bodies that already map onto themselves
  (the table) are left alone;
* anything else with degrees of freedom is *uncovered*: :func:`mirrorgen.states.mirror_states`
  refuses such scenes instead of guessing.

Symmetry of a geom set is decided geometrically from the primitives (type, size, pose in the
body frame), comparing the reflected set with the original as multisets within a tolerance;
mesh geoms cannot be checked without the mesh files, so a body with a mesh geom is treated
as chiral (its ``chiral_reason`` says so).
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as _ET
from dataclasses import dataclass, field

import defusedxml.ElementTree as _DET
import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.joints import joint_mirror_signs
from mirrorgen.geometry.reflection import Plane, angle_between_planes_deg

__all__ = [
    "KNOWN_INIT_QPOS",
    "Geom",
    "ArmJoint",
    "GripperJoints",
    "FreeObject",
    "FixedBody",
    "SceneModel",
    "kinematic_model",
    "geom_set_symmetry_axes",
    "geom_sets_match",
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

# robosuite keeps each robot's meshes under models/assets/robots/<dir>/...
_ROBOT_MESH_DIRS = {"panda": "Panda", "sawyer": "Sawyer", "iiwa": "IIWA", "jaco": "Jaco",
                    "kinova3": "Kinova3", "ur5e": "UR5e"}
_ROBOT_DIR_RE = re.compile(r"(?:^|[/\\])robots[/\\]([^/\\]+)[/\\]")

#: Half-size of the boxes that stand in for mesh / height-field geoms in the kinematic model.
_PLACEHOLDER = 0.00123
_FILE_ATTRS = ("file", "fileright", "fileleft", "fileup", "filedown", "filefront", "fileback")
_GEOM_TYPE_NAMES = {int(getattr(mujoco.mjtGeom, f"mjGEOM_{t.upper()}")): t for t in
                    ("plane", "hfield", "sphere", "capsule", "ellipsoid", "cylinder", "box", "mesh", "sdf")}
_AXES = np.eye(3)
_AXES.setflags(write=False)


# ---------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Geom:
    """A geom expressed in some reference frame (an object's body frame, or the world).

    ``rot`` (3, 3) maps geom-frame vectors into the reference frame; after a reflection it is
    improper, which the comparison in :func:`geom_sets_match` allows for.
    """

    name: str | None
    type: str            # "box", "sphere", "capsule", "cylinder", "ellipsoid", "plane", "mesh", ...
    size: np.ndarray     # (3,) MuJoCo geom_size
    pos: np.ndarray      # (3,)
    rot: np.ndarray      # (3, 3)
    collision: bool      # contype or conaffinity nonzero
    group: int
    mesh: str | None = None

    def transformed(self, linear: np.ndarray, offset=None) -> "Geom":
        """The geom after the map ``x -> linear x + offset`` (a rotation or reflection)."""
        pos = linear @ self.pos + (0.0 if offset is None else offset)
        return Geom(self.name, self.type, self.size, pos, linear @ self.rot, self.collision,
                    self.group, self.mesh)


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


@dataclass(frozen=True, eq=False)
class GripperJoints:
    """A parallel two-finger gripper: ``q1* = k q2``, ``q2* = k q1`` (Panda: ``k = -1``).

    ``k = -(a1 . a2)`` for finger slide axes ``a1``, ``a2`` along the mirror normal: the mirror
    exchanges the fingers, and a displacement along the normal changes sign.
    """

    names: tuple[str, str]
    qpos_adr: tuple[int, int]
    qvel_adr: tuple[int, int]
    k: int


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

    @property
    def chiral(self) -> bool:
        return not self.symmetry_axes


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


@dataclass(frozen=True, eq=False)
class RobotSymmetryCheck:
    """Result of :meth:`SceneModel.check_robot_symmetry` (metres / degrees)."""

    samples: int
    max_body_pos_err: float
    max_site_pos_err: float
    max_site_rot_err_deg: float


# ---------------------------------------------------------------------------------------
# XML -> kinematic model
# ---------------------------------------------------------------------------------------

def _parse_xml(xml_string: str):
    if not isinstance(xml_string, str):
        raise MirrorgenError(f"model XML must be a str, got {type(xml_string).__name__}", key="model_file")
    try:
        root = _DET.fromstring(xml_string)
    except Exception as exc:  # defusedxml raises ParseError or its own DefusedXmlException
        raise MirrorgenError(f"model XML does not parse ({exc})", key="model_file",
                             hint="expected the MJCF string robomimic stores as model_file") from None
    if root.tag != "mujoco":
        raise MirrorgenError(f"model XML root is <{root.tag}>, expected <mujoco>", key="model_file")
    return root


def kinematic_xml(xml_string: str) -> str:
    """The MJCF with every file reference removed, compilable on any machine.

    Mesh and height-field geoms become boxes of half-size 0.00123 m (placeholders: their
    symmetry is unknown), ``<mesh>``/``<hfield>``/``<skin>``/``<texture>`` assets are dropped and
    materials lose their texture. Bodies, joints, primitive geoms, sites keep their values,
    so kinematics are unchanged.
    """
    root = _parse_xml(xml_string)
    if root.find(".//include") is not None:
        raise MirrorgenError("model XML contains <include>, which cannot be resolved here",
                             key="model_file", hint="pass the fully expanded XML (env.sim.model.get_xml())")
    for parent in root.iter():
        for child in list(parent):
            if parent.tag == "asset" and child.tag in ("mesh", "hfield", "skin", "texture"):
                parent.remove(child)
            elif parent.tag == "deformable" and child.tag == "skin":
                parent.remove(child)
            elif child.tag == "material":
                child.attrib.pop("texture", None)
    size = f"{_PLACEHOLDER} {_PLACEHOLDER} {_PLACEHOLDER}"
    k = 0
    for geom in root.iter("geom"):
        if (geom.get("type") in ("mesh", "hfield", "sdf") or "mesh" in geom.attrib
                or "hfield" in geom.attrib):
            mesh = geom.attrib.pop("mesh", None)
            geom.attrib.pop("hfield", None)
            for a in ("fromto", "fitscale"):
                geom.attrib.pop(a, None)
            geom.set("type", "box")
            geom.set("size", size)
            if mesh is not None and geom.get("name") is None and not _in_default(root, geom):
                geom.set("name", f"__mirrorgen_mesh{k}__{mesh}")
                k += 1
    for el in root.iter():
        for a in _FILE_ATTRS:
            if a in el.attrib:
                raise MirrorgenError(f"<{el.tag}> references a file ({el.get(a)!r}), which the "
                                     "kinematic model cannot use", key="model_file",
                                     hint="only mesh, hfield, skin and texture files are supported")
    return _ET.tostring(root, encoding="unicode")


def _in_default(root, element) -> bool:
    for d in root.iter("default"):
        for g in d.iter("geom"):
            if g is element:
                return True
    return False


def kinematic_model(xml_string: str) -> mujoco.MjModel:
    """Compile :func:`kinematic_xml` of ``xml_string`` with MuJoCo."""
    text = kinematic_xml(xml_string)
    try:
        return mujoco.MjModel.from_xml_string(text)
    except Exception as exc:
        raise MirrorgenError(f"MuJoCo cannot compile the model XML without its assets ({exc})",
                             key="model_file") from None


def _mesh_names_by_geom(xml_string: str) -> dict[str, str]:
    """geom name -> mesh name for the named mesh geoms of the original XML."""
    root = _parse_xml(xml_string)
    out = {}
    world = root.find("worldbody")
    if world is None:
        return out
    for g in world.iter("geom"):
        if "mesh" in g.attrib and g.get("name"):
            out[g.get("name")] = g.get("mesh")
    return out


# ---------------------------------------------------------------------------------------
# Geometry helpers
# ---------------------------------------------------------------------------------------

def mj_name(model, obj, i) -> str | None:
    """The name of MuJoCo object ``i`` of type ``obj`` (``mjtObj``), or None if it has none."""
    return mujoco.mj_id2name(model, obj, int(i))


_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)


def _point_sets_close(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return bool(np.all(d.min(axis=1) <= atol) and np.all(d.min(axis=0) <= atol))


def _same_geom(a: Geom, b: Geom, atol: float) -> bool:
    """Whether geoms ``a`` and ``b`` occupy the same set (same kind of geom), within ``atol`` m."""
    if a.type != b.type or a.collision != b.collision or a.group != b.group:
        return False
    if np.linalg.norm(a.pos - b.pos) > atol:
        return False
    t = a.type
    if t == "sphere":
        return abs(a.size[0] - b.size[0]) <= atol
    if t in ("capsule", "cylinder"):
        if np.any(np.abs(a.size[:2] - b.size[:2]) > atol):
            return False
        ax, bx = a.rot[:, 2], b.rot[:, 2]
        return float(np.linalg.norm(np.cross(ax, bx))) * max(a.size[1], 1e-9) <= atol
    if t == "box":
        if np.any(np.abs(np.sort(a.size) - np.sort(b.size)) > atol):
            return False
        ca = a.pos + (_BOX_CORNERS * a.size) @ a.rot.T
        cb = b.pos + (_BOX_CORNERS * b.size) @ b.rot.T
        return _point_sets_close(ca, cb, atol)
    if t == "ellipsoid":
        ma = a.rot @ np.diag(a.size ** 2) @ a.rot.T
        mb = b.rot @ np.diag(b.size ** 2) @ b.rot.T
        scale = max(float(np.max(a.size)), 1e-9)
        return float(np.max(np.abs(ma - mb))) <= 2.0 * scale * atol
    if t == "plane":
        return (np.all(np.abs(a.size - b.size) <= atol)
                and float(np.linalg.norm(a.rot[:, 2] - b.rot[:, 2])) <= 1e-6)
    # mesh, hfield, sdf: the shape is unknown here, so no match (the caller reports why).
    return False


def geom_sets_match(a, b, atol: float = 1e-5) -> bool:
    """Whether geom lists ``a`` and ``b`` are equal as multisets (greedy matching within ``atol``)."""
    a, b = list(a), list(b)
    if len(a) != len(b):
        return False
    used = [False] * len(b)
    for ga in a:
        for j, gb in enumerate(b):
            if not used[j] and _same_geom(ga, gb, atol):
                used[j] = True
                break
        else:
            return False
    return True


def geom_set_symmetry_axes(geoms, atol: float = 1e-5, candidates=_AXES) -> tuple[np.ndarray, ...]:
    """The candidate local normals ``m`` whose reflection ``I - 2 m m^T`` (through the frame
    origin) maps ``geoms`` onto itself. An empty geom set is symmetric for every candidate."""
    geoms = list(geoms)
    out = []
    for m in np.asarray(candidates, dtype=np.float64):
        m = m / np.linalg.norm(m)
        c = np.eye(3) - 2.0 * np.outer(m, m)
        if geom_sets_match([g.transformed(c) for g in geoms], geoms, atol):
            m = m.copy()
            m.setflags(write=False)
            out.append(m)
    return tuple(out)


def _chiral_reason(geoms, axes) -> str | None:
    if axes:
        return None
    meshes = sorted({g.mesh or "?" for g in geoms if g.type in ("mesh", "hfield", "sdf")})
    if meshes:
        return ("has mesh/height-field geoms (" + ", ".join(meshes[:4]) + ") whose mirror symmetry "
                "cannot be checked from the XML")
    return "no reflection across its local x, y or z plane maps its geoms onto themselves"


def choose_axis(axes, local_normal) -> np.ndarray:
    """The axis among ``axes`` most aligned with ``local_normal`` (the mirror normal in the body
    frame); ties go to the earlier axis. With coordinate axes as candidates the choice is the
    same for a pose and its mirror image, which keeps mirroring an involution."""
    u = np.asarray(local_normal, dtype=np.float64)
    best, best_val = None, -1.0
    for m in axes:
        val = abs(float(m @ u))
        if val > best_val + 1e-9:
            best, best_val = m, val
    if best is None:
        raise MirrorgenError("no symmetry axis to choose from")
    return best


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
        objs = ", ".join(f"{o.body}({'chiral' if o.chiral else 'sym ' + _axes_str(o.symmetry_axes)})"
                         for o in self.free_objects)
        fixed = ", ".join(f"{b.body}({'chiral' if b.chiral else 'sym ' + _axes_str(b.symmetry_axes)})"
                          for b in self.fixed_bodies)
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
                 symmetry_geoms: str = "all") -> "SceneModel":
        """Analyse an MJCF string (robomimic ``model_file`` / ``env.sim.model.get_xml()``).

        ``q_ref`` defaults to :data:`KNOWN_INIT_QPOS` of the robot model found in the XML
        (from its mesh paths, or ``robot_name``). ``symmetry_geoms`` is ``"all"`` (visual geoms
        must be symmetric too) or ``"collision"`` (only what physics sees).
        """
        if symmetry_geoms not in ("all", "collision"):
            raise MirrorgenError(f"symmetry_geoms must be 'all' or 'collision', got {symmetry_geoms!r}")
        model = kinematic_model(xml_string)
        mesh_of = _mesh_names_by_geom(xml_string)
        warnings: list[str] = []
        J = mujoco.mjtObj.mjOBJ_JOINT
        B = mujoco.mjtObj.mjOBJ_BODY

        root_name = f"{robot_prefix}base"
        root_id = mujoco.mj_name2id(model, B, root_name)
        if root_id < 0:
            raise MirrorgenError(f"no robot base body {root_name!r} in the model XML", key="model_file",
                                 hint="pass robot_prefix= matching the robot's body names")
        parent = model.body_parentid

        def top_of(b: int) -> int:
            while parent[b] != 0:
                b = int(parent[b])
            return b

        def in_subtree(b: int, r: int) -> bool:
            while b != 0:
                if b == r:
                    return True
                b = int(parent[b])
            return False

        robot_ids = set()
        for b in range(1, model.nbody):
            nm = mj_name(model, B, top_of(b)) or ""
            if (in_subtree(b, root_id) or nm.startswith(robot_prefix) or nm.startswith(gripper_prefix)
                    or (mount_prefix and nm.startswith(mount_prefix))):
                robot_ids.add(b)

        # -- robot name and q_ref ------------------------------------------------------------
        if robot_name is None:
            robot_name = _robot_name_from_meshes(xml_string, robot_prefix)
        joint_kind = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide",
                      int(mujoco.mjtJoint.mjJNT_BALL): "ball", int(mujoco.mjtJoint.mjJNT_FREE): "free"}
        arm_ids, grip_ids, uncovered = [], [], []
        free_ids = []
        for j in range(model.njnt):
            name = mj_name(model, J, j) or f"<unnamed joint {j}>"
            b = int(model.jnt_bodyid[j])
            kind = joint_kind[int(model.jnt_type[j])]
            if b in robot_ids:
                if name.startswith(gripper_prefix):
                    grip_ids.append(j)
                elif name.startswith(robot_prefix) and kind in ("hinge", "slide"):
                    arm_ids.append(j)
                else:
                    uncovered.append((name, f"{kind} joint in the robot subtree that is neither an arm "
                                            f"joint ({robot_prefix}*, hinge/slide) nor a gripper joint "
                                            f"({gripper_prefix}*)"))
            elif kind == "free" and parent[b] == 0:
                free_ids.append(j)
            else:
                body = mj_name(model, B, b) or f"<body {b}>"
                uncovered.append((name, f"{kind} joint of scene body {body!r}: articulated scene objects "
                                        "are not mirrored (only free-joint objects and fixed bodies are)"))

        if q_ref is None:
            if robot_name not in KNOWN_INIT_QPOS:
                raise MirrorgenError(
                    f"unknown robot model {robot_name!r}: cannot pick the reference configuration q_ref",
                    key="model_file", hint="pass q_ref= (the robot's symmetric init_qpos); known: "
                    + ", ".join(KNOWN_INIT_QPOS))
            q_ref = KNOWN_INIT_QPOS[robot_name]
        q_ref = np.array(q_ref, dtype=np.float64).reshape(-1)
        if q_ref.shape[0] != len(arm_ids):
            names = [mj_name(model, J, j) for j in arm_ids]
            raise MirrorgenError(f"q_ref has {q_ref.shape[0]} values but the robot has {len(arm_ids)} "
                                 f"arm joints ({', '.join(map(str, names))})", key="q_ref")
        q_ref.setflags(write=False)

        # -- kinematics at q_ref ----------------------------------------------------------------
        data = mujoco.MjData(model)
        data.qpos[:] = model.qpos0
        for j, v in zip(arm_ids, q_ref):
            data.qpos[model.jnt_qposadr[j]] = v
        mujoco.mj_kinematics(model, data)

        base_rot = data.xmat[root_id].reshape(3, 3).copy()
        plane = Plane.from_normal_point(base_rot[:, 1], data.xpos[root_id].copy())
        n = plane.normal

        arm_joints = ()
        if arm_ids:
            axes = np.array([data.xaxis[j] for j in arm_ids])
            signs = joint_mirror_signs(axes, n, atol=axis_atol)  # the hinge rule
            # a slide joint is the opposite: a displacement along the normal flips, in-plane keeps
            signs = np.array([s if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE else -s
                              for j, s in zip(arm_ids, signs)])
            joints = []
            for j, s, qr in zip(arm_ids, signs, q_ref):
                rng = (float(model.jnt_range[j][0]), float(model.jnt_range[j][1])) if model.jnt_limited[j] else None
                mr = None
                if rng is not None:
                    mr = rng if s > 0 else (2 * float(qr) - rng[1], 2 * float(qr) - rng[0])
                joints.append(ArmJoint(mj_name(model, J, j), joint_kind[int(model.jnt_type[j])], int(j),
                                       int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j]),
                                       _ro(data.xaxis[j]), _ro(data.xanchor[j]), int(s), rng, mr))
            arm_joints = tuple(joints)
            for aj in arm_joints:
                if not aj.limits_symmetric:
                    lo, hi = aj.safe_range
                    warnings.append(
                        f"{aj.name}: range [{aj.range[0]:.4f}, {aj.range[1]:.4f}] is not symmetric about "
                        f"q_ref {q_ref[arm_ids.index(aj.joint_id)]:.4f}; demos that stay inside "
                        f"({lo:.4f}, {hi:.4f}) mirror exactly, others touch a limit their twin does not "
                        "(see mirrorgen.states.mirror_limit_slack)")

        gripper = None
        if grip_ids:
            slide = all(model.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE for j in grip_ids)
            along = all(abs(abs(float(data.xaxis[j] @ n)) - 1.0) <= axis_atol for j in grip_ids)
            if len(grip_ids) == 2 and slide and along:
                a1, a2 = data.xaxis[grip_ids[0]], data.xaxis[grip_ids[1]]
                gripper = GripperJoints(
                    (mj_name(model, J, grip_ids[0]), mj_name(model, J, grip_ids[1])),
                    (int(model.jnt_qposadr[grip_ids[0]]), int(model.jnt_qposadr[grip_ids[1]])),
                    (int(model.jnt_dofadr[grip_ids[0]]), int(model.jnt_dofadr[grip_ids[1]])),
                    int(-np.sign(float(a1 @ a2))))
            else:
                why = ("gripper is not a parallel pair of slide joints along the mirror normal at q_ref "
                       f"({len(grip_ids)} joints); its joint map is not known")
                uncovered.extend((mj_name(model, J, j), why) for j in grip_ids)

        grip_site = f"{gripper_prefix}grip_site"
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, grip_site)
        tool_normal = None
        if sid >= 0:
            tool_normal = _ro(data.site_xmat[sid].reshape(3, 3).T @ n)
        else:
            grip_site = None

        # -- geoms per top-level body -------------------------------------------------------------
        def geoms_of(top: int) -> list[Geom]:
            """Geoms of the subtree under top-level body ``top`` (0: the worldbody's own), in its frame."""
            r_top, p_top = data.xmat[top].reshape(3, 3), data.xpos[top]
            out = []
            for g in range(model.ngeom):
                b = int(model.geom_bodyid[g])
                if (top == 0 and b != 0) or (top != 0 and (b == 0 or top_of(b) != top)):
                    continue
                collision = bool(model.geom_contype[g] or model.geom_conaffinity[g])
                if symmetry_geoms == "collision" and not collision:
                    continue
                gname = mj_name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
                gtype = _GEOM_TYPE_NAMES.get(int(model.geom_type[g]), "unknown")
                mesh = None
                if gtype == "box" and np.allclose(model.geom_size[g], _PLACEHOLDER, rtol=0, atol=1e-12):
                    gtype = "mesh"
                    if gname and gname.startswith("__mirrorgen_mesh"):
                        mesh = gname.split("__", 3)[-1]
                        gname = None
                    else:
                        mesh = mesh_of.get(gname or "", None)
                rot = r_top.T @ data.geom_xmat[g].reshape(3, 3)
                pos = r_top.T @ (data.geom_xpos[g] - p_top)
                out.append(Geom(gname, gtype, model.geom_size[g].copy(), pos, rot, collision,
                                int(model.geom_group[g]), mesh))
            return out

        def frame_points(top: int) -> np.ndarray:
            """Origins of sites and child bodies of the subtree, in the top body's frame."""
            r_top, p_top = data.xmat[top].reshape(3, 3), data.xpos[top]
            pts = [data.xpos[b] for b in range(1, model.nbody) if b != top and top_of(b) == top]
            pts += [data.site_xpos[s] for s in range(model.nsite) if top_of(int(model.site_bodyid[s])) == top
                    and model.site_bodyid[s] != 0]
            if not pts:
                return np.zeros((0, 3))
            return (np.asarray(pts) - p_top) @ r_top

        def axes_for(top: int, geoms: list[Geom]):
            axes = geom_set_symmetry_axes(geoms, sym_atol)
            pts = frame_points(top)
            pref = tuple(m for m in axes if np.all(np.abs(pts @ m) <= sym_atol)) if len(pts) else axes
            return axes, (pref or axes), _chiral_reason(geoms, axes)

        free_objects = []
        for j in free_ids:
            b = int(model.jnt_bodyid[j])
            geoms = geoms_of(b)
            axes, pref, why = axes_for(b, geoms)
            free_objects.append(FreeObject(body=mj_name(model, B, b) or f"<body {b}>", joint=mj_name(model, J, j) or "",
                                           body_id=b, qpos_adr=int(model.jnt_qposadr[j]),
                                           qvel_adr=int(model.jnt_dofadr[j]), geoms=tuple(geoms),
                                           symmetry_axes=axes, preferred_axes=pref, chiral_reason=why))

        jointed_tops = {top_of(int(model.jnt_bodyid[j])) for j in range(model.njnt)}
        S, d = plane.linear, plane.offset
        fixed, symmetric = [], []
        for b in range(1, model.nbody):
            if parent[b] != 0 or b in robot_ids or b in jointed_tops:
                continue
            name = mj_name(model, B, b)
            local = geoms_of(b)
            r_b, p_b = data.xmat[b].reshape(3, 3), data.xpos[b]
            world_geoms = [g.transformed(r_b, p_b) for g in local]
            pts = frame_points(b) @ r_b.T + p_b
            in_place = (geom_sets_match([g.transformed(S, d) for g in world_geoms], world_geoms, sym_atol)
                        and abs(plane.signed_distance(p_b)) <= sym_atol
                        and _points_map(pts @ S.T + d, pts, sym_atol))
            if in_place:
                symmetric.append(name or f"<body {b}>")
                continue
            if name is None:
                warnings.append(f"unnamed top-level body {b} is not mirror-symmetric in place and cannot "
                                "be located in the XML to be reflected")
            axes, pref, why = axes_for(b, local)
            fixed.append(FixedBody(body=name or f"<body {b}>", body_id=b, pos=_ro(model.body_pos[b]),
                                   quat_wxyz=_ro(model.body_quat[b]), geoms=tuple(local), symmetry_axes=axes,
                                   preferred_axes=pref, chiral_reason=why))

        world = geoms_of(0)
        if not geom_sets_match([g.transformed(S, d) for g in world], world, sym_atol):
            bad = [g.name or g.type for g in world
                   if not any(_same_geom(g.transformed(S, d), h, sym_atol) for h in world)]
            warnings.append("worldbody geoms not symmetric about the mirror plane: " + ", ".join(bad[:8]))
        if model.nmocap:
            warnings.append(f"{model.nmocap} mocap bodies: their poses are not part of the state and are "
                            "not mirrored")

        return cls(model=model, robot_name=robot_name, robot_prefix=robot_prefix,
                   gripper_prefix=gripper_prefix, robot_root=root_name, q_ref=q_ref,
                   arm_joints=arm_joints, gripper=gripper, free_objects=tuple(free_objects),
                   fixed_bodies=tuple(fixed), symmetric_bodies=tuple(symmetric),
                   uncovered=tuple(uncovered), plane=plane, grip_site=grip_site,
                   tool_normal=tool_normal, warnings=tuple(warnings),
                   robot_body_ids=tuple(sorted(robot_ids)))

    # -- checks -------------------------------------------------------------------------------
    def mirror_robot_qpos(self, qpos: np.ndarray) -> np.ndarray:
        """Arm and gripper part of a full ``qpos`` (nq,) mirrored; other entries unchanged."""
        q = np.array(qpos, dtype=np.float64)
        adr = [j.qpos_adr for j in self.arm_joints]
        q[adr] = self.q_ref + self.joint_signs * (q[adr] - self.q_ref)
        if self.gripper is not None:
            a, b = self.gripper.qpos_adr
            q[a], q[b] = self.gripper.k * qpos[b], self.gripper.k * qpos[a]
        return q

    def check_robot_symmetry(self, n_samples: int = 16, seed: int = 0) -> RobotSymmetryCheck:
        """Sample arm/finger configurations within the joint ranges and compare the robot at
        ``q*`` with the reflection of the robot at ``q``: body origins as a set (fingers swap),
        and the grip site pose ``P(p)``, ``S R C_tool`` (``C_tool`` from :attr:`tool_normal`).

        Small numbers (~1e-7 m) mean the joint map is the robot's true mirror; a robot that
        is not symmetric at ``q_ref`` shows errors of centimetres.
        """
        m = self.model
        d = mujoco.MjData(m)
        rng = np.random.default_rng(seed)
        S, off = self.plane.linear, self.plane.offset
        sid = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, self.grip_site) if self.grip_site else -1)
        C = np.eye(3) - 2.0 * np.outer(self.tool_normal, self.tool_normal) if sid >= 0 else None
        bodies = list(self.robot_body_ids)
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
                er = max(er, float(np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1)))))
        return RobotSymmetryCheck(int(n_samples), eb, es, er)

    def check_plane(self, plane: Plane, atol: float = 1e-6) -> Plane:
        """Raise unless ``plane`` is this scene's robot plane (the joint map only mirrors across it)."""
        if plane is None:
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

def _ro(x) -> np.ndarray:
    a = np.array(x, dtype=np.float64)
    a.setflags(write=False)
    return a


def _points_map(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    if len(a) == 0:
        return True
    return _point_sets_close(np.asarray(a), np.asarray(b), atol)


def _axes_str(axes) -> str:
    names = []
    for m in axes:
        i = int(np.argmax(np.abs(m)))
        names.append("xyz"[i] if abs(abs(m[i]) - 1) < 1e-9 else str(np.round(m, 3).tolist()))
    return "/".join(names)


def _robot_name_from_meshes(xml_string: str, robot_prefix: str) -> str | None:
    root = _parse_xml(xml_string)
    found = set()
    for mesh in root.iter("mesh"):
        name, file = mesh.get("name") or "", mesh.get("file") or ""
        if not name.startswith(robot_prefix):
            continue
        mt = _ROBOT_DIR_RE.search(file)
        if mt:
            found.add(_ROBOT_MESH_DIRS.get(mt.group(1).lower(), mt.group(1)))
    if len(found) == 1:
        return found.pop()
    return None
