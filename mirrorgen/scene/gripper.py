"""A gripper's mirror map, read from its kinematic tree: each joint's partner and sign.

A gripper is mirrored in its own frame, not the world's: the twin's hand is the reflection of
the original's, ``R* = S R C`` with ``C = I - 2 m m^T`` a mirror symmetry of the gripper
(local normal ``m`` in the gripper's root body frame, plane through its origin). Reading the
joints in that frame makes the map independent of where the arm holds the hand, so it is the
same for arms mirrored through their joint map and for arms whose twin joints come from IK.

At the gripper's default configuration (``qpos0``, fingers open as the model defines them),
joint ``k`` is the partner of joint ``j`` when its anchor is the reflection of ``j``'s anchor
and its axis is ``±C u_j`` (and both are of one kind); ``j`` may be its own partner (a joint
on the symmetry plane). A turn by ``theta`` about ``u_j`` reflects to a turn by ``-theta``
about ``C u_j``, and a slide by ``d`` along ``u_j`` to a slide by ``d`` along ``C u_j``, so

* hinge: ``u_k = C u_j`` -> sign -1, ``u_k = -C u_j`` -> sign +1;
* slide: ``u_k = C u_j`` -> sign +1, ``u_k = -C u_j`` -> sign -1;

and ``q*[k] = sign * q[j]`` (velocities alike). When two joints qualify (the Panda's two
finger slides share their anchor at ``qpos0``), the one whose range is the image of ``j``'s
range wins: that is the one the twin's finger can actually reach. Joint couplings (the
Robotiq grippers' tendons and equality constraints) are symmetric too, which
:func:`coupling_error` checks: the map must send every fixed tendon onto a tendon of the
model. So is its collision geometry (:func:`collision_asymmetry`): the reflection of every
collision geom must be one of the hand's collision geoms, to 10 um, with the same contact
parameters. The twin's fingers move as the reflection of the original's only then: a hand
whose fingers touch each other or their own linkage settles where its contacts put it, and a
hand built from one mesh turned half a turn for the other side is symmetric under that turn,
not under the reflection. The Robotiq 2F-140 is such a hand (its two sides 0.02-0.15 mm from
each other's reflection): under its joint map the twin's inner fingers settled 27 mrad from
the reflected ones before any contact, and closed on Square_D0's nut 25 mm off.

Candidate normals ``m`` are the root frame's x, y and z axes; every candidate under which each
joint has a partner is a symmetry, and the one nearest the mirror normal seen from the hand
(``R_root^T n``) is used.

**A gripper with no joint mirror map** (the Jaco's three-finger hand: its thumb has no partner;
the Robotiq 2F-140: its collision geometry is not its own reflection) gets the rule for chiral objects (:func:`gripper_mirror_image`): the twin's scene holds the
*mirror image* of the hand, its subtree written reflected into ``model_file`` under
``C = I - 2 m m^T`` (:func:`mirrorgen.scene.mirror_image.reflect_subtree`, ``m`` in the root
body's frame), so its joints keep their values (the map is the identity with signs +1) and every
point of the twin's hand is the world reflection of the original's, provided the twin's root
body frame is ``P X C``. An arm mirrored by its joint map puts it there only for
``m = R_root^T n`` at ``q_ref`` (the arm's own reflection of that body); an arm mirrored by IK
targets the grip site at ``P X C`` (``SceneModel.flip_normal``), and ``m`` is then the root
frame's coordinate axis nearest ``R_root^T n``, as for free objects.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

__all__ = ["GripperJoints", "gripper_symmetry", "gripper_symmetry_normals", "gripper_mirror_image", "gripper_root",
           "coupling_error", "collision_asymmetry"]

_SLIDE = int(mujoco.mjtJoint.mjJNT_SLIDE)
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)


@dataclass(frozen=True, eq=False)
class GripperJoints:
    """A gripper's joints (in model order, which is robosuite's ``gripper.joints`` order and so
    the column order of ``robot0_gripper_qpos``) and their mirror map:
    ``q*[i] = signs[i] * q[partner[i]]``. ``normal`` is the gripper's symmetry normal ``m`` in
    its ``root`` body's frame.

    ``mirror_image``: the gripper has no joint mirror map (``reason`` says why) and the twin's
    scene holds its mirror image, reflected under ``I - 2 m m^T`` (``m = normal``): the map is
    the identity, joint values and velocities unchanged."""

    names: tuple[str, ...]
    qpos_adr: tuple[int, ...]
    qvel_adr: tuple[int, ...]
    partner: tuple[int, ...]
    signs: tuple[int, ...]
    root: str = ""
    normal: tuple[float, float, float] = (0.0, 1.0, 0.0)
    mirror_image: bool = False
    reason: str | None = None

    @property
    def k(self) -> int:
        """The two-finger factor of the old parallel-gripper rule ``(q1, q2) -> (k q2, k q1)``."""
        return int(self.signs[0])

    def mirror(self, q: np.ndarray) -> np.ndarray:
        """Rows ``(..., G)`` of this gripper's joint values (or velocities), mirrored."""
        q = np.asarray(q, dtype=np.float64)
        return np.asarray(self.signs, dtype=np.float64) * q[..., list(self.partner)]


def gripper_root(model: mujoco.MjModel, joint_ids: list[int], prefix: str) -> int:
    """The gripper's root body: the topmost ``prefix``-named body above its first joint."""
    b = int(model.jnt_bodyid[joint_ids[0]])
    root = b
    while b != 0:
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or ""
        if name.startswith(prefix):
            root = b
        b = int(model.body_parentid[b])
    return root


def _local_joints(model, data, joint_ids, root):
    """Anchors, axes (root frame) and kinds of the joints, at the configuration in ``data``."""
    r, p = data.xmat[root].reshape(3, 3), data.xpos[root]
    anchors = (data.xanchor[joint_ids] - p) @ r
    axes = data.xaxis[joint_ids] @ r
    return anchors, axes, [int(model.jnt_type[j]) for j in joint_ids]


def _range_mismatch(model, j: int, k: int, sign: int) -> float:
    if not (model.jnt_limited[j] and model.jnt_limited[k]):
        return 0.0
    lo, hi = sorted(sign * model.jnt_range[j])
    return float(abs(lo - model.jnt_range[k][0]) + abs(hi - model.jnt_range[k][1]))


def _partners(model, joint_ids, anchors, axes, kinds, m, pos_atol, axis_atol):
    """(partner, signs) under the reflection with local normal ``m``, or (None, unmatched names)."""
    c = np.eye(3) - 2.0 * np.outer(m, m)
    partner, signs, unmatched = [], [], []
    for a, (anc, ax, kind) in enumerate(zip(anchors, axes, kinds)):
        best = None
        for b in range(len(joint_ids)):
            if kinds[b] != kind or kind not in (_HINGE, _SLIDE):
                continue
            if np.linalg.norm(anchors[b] - c @ anc) > pos_atol:
                continue
            for same in (1, -1):
                if np.linalg.norm(axes[b] - same * (c @ ax)) <= axis_atol:
                    sign = -same if kind == _HINGE else same
                    score = _range_mismatch(model, joint_ids[a], joint_ids[b], sign)
                    if best is None or score < best[0] - 1e-12:
                        best = (score, b, sign)
        if best is None:
            unmatched.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint_ids[a]))
            continue
        partner.append(best[1])
        signs.append(best[2])
    if unmatched:
        return None, unmatched
    p = np.array(partner)
    if np.any(p[p] != np.arange(len(p))) or any(signs[i] != signs[partner[i]] for i in range(len(p))):
        return None, ["(partner map is not an involution)"]
    return tuple(int(x) for x in partner), tuple(int(s) for s in signs)


def coupling_error(model: mujoco.MjModel, g: GripperJoints) -> str | None:
    """Why the map does not preserve the gripper's fixed-tendon couplings (None when it does).

    A fixed tendon is a linear combination ``sum c_i q_i`` of joints; the twin obeys the same
    constraints only if the map sends each tendon onto one of the model's tendons (up to sign)."""
    jid = {int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)): i for i, n in enumerate(g.names)}
    vecs = []
    for t in range(model.ntendon):
        adr, num = int(model.tendon_adr[t]), int(model.tendon_num[t])
        if any(int(model.wrap_type[w]) != int(mujoco.mjtWrap.mjWRAP_JOINT) for w in range(adr, adr + num)):
            continue
        v = np.zeros(len(g.names))
        for w in range(adr, adr + num):
            j = int(model.wrap_objid[w])
            if j not in jid:
                break
            v[jid[j]] = model.wrap_prm[w]
        else:
            vecs.append((t, v))
    for t, v in vecs:
        w = np.zeros_like(v)
        w[list(g.partner)] = v * np.asarray(g.signs)  # coefficient of q_i moves to q*_partner(i)
        if not any(np.allclose(w, s * u, atol=1e-6) for _, u in vecs for s in (1, -1)):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_TENDON, t) or f"tendon {t}"
            return f"the mirror map does not send tendon {name!r} onto a tendon of the model"
    return None


#: how far (m) a collision geom may lie from the reflection of its partner: float noise in the
#: model's decimal poses is below 1e-6 m; the 2F-140's sides differ by 2e-5 to 1.5e-4 m
COLLISION_ATOL = 1e-5
_CONTACT_PARAMS = ("geom_friction", "geom_solref", "geom_solimp", "geom_condim", "geom_margin", "geom_gap",
                   "geom_priority", "geom_solmix")


def _subtree(model: mujoco.MjModel, root: int) -> set[int]:
    """The bodies at or below ``root``."""
    out = {root}
    for b in range(root + 1, model.nbody):   # MuJoCo numbers a body after its parent
        if int(model.body_parentid[b]) in out:
            out.add(b)
    return out


def _geom_points(model: mujoco.MjModel, data: mujoco.MjData, g: int, r: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` in the root frame (``r``, ``p``: its world rotation and origin) that fix
    geom ``g``'s shape and pose: a mesh's vertices, a box's corners, the ends of an ellipsoid's
    axes, a capsule's or cylinder's axis ends (its radius is compared separately), a sphere's
    centre."""
    kind = int(model.geom_type[g])
    size = model.geom_size[g]
    if kind == int(mujoco.mjtGeom.mjGEOM_MESH):
        mid = int(model.geom_dataid[g])
        local = model.mesh_vert[model.mesh_vertadr[mid]:model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
    elif kind == int(mujoco.mjtGeom.mjGEOM_BOX):
        local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * size
    elif kind == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        local = np.vstack([np.diag(size), -np.diag(size)])
    elif kind in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
        local = np.array([[0.0, 0.0, size[1]], [0.0, 0.0, -size[1]]])
    else:
        local = np.zeros((1, 3))
    world = data.geom_xpos[g] + np.asarray(local, dtype=np.float64) @ data.geom_xmat[g].reshape(3, 3).T
    return (world - p) @ r


def _hausdorff(a: np.ndarray, b: np.ndarray, chunk: int = 512) -> float:
    """The Hausdorff distance between point sets ``a`` and ``b`` (brute force, in chunks: a hand's
    meshes have a few thousand vertices, and scipy's KD-tree would cost its import at start-up)."""
    def one_way(x, y):
        worst = 0.0
        for i in range(0, len(x), chunk):
            d2 = ((x[i:i + chunk, None, :] - y[None, :, :]) ** 2).sum(axis=-1)
            worst = max(worst, float(d2.min(axis=1).max()))
        return worst
    return float(np.sqrt(max(one_way(a, b), one_way(b, a))))


def collision_asymmetry(model: mujoco.MjModel, data: mujoco.MjData, root: int, m: np.ndarray,
                        atol: float = COLLISION_ATOL, joint_ids=()) -> str | None:
    """Why the hand below body ``root`` (and below the bodies of its ``joint_ids``: fingers
    hung from the arm's last link directly) is not its own mirror image in collision under the
    reflection with root-frame normal ``m`` (None when it is), at the configuration in ``data``.

    Every collision geom (``contype`` or ``conaffinity`` set) of the hand, reflected, must lie
    within ``atol`` of a collision geom of the hand of the same type, size and contact
    parameters. A geom may be its own partner (the palm)."""
    r, p = data.xmat[root].reshape(3, 3), data.xpos[root]
    c = np.eye(3) - 2.0 * np.outer(m, m)
    bodies = _subtree(model, root)
    for j in joint_ids:
        bodies |= _subtree(model, int(model.jnt_bodyid[j]))
    geoms = [g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies
             and (model.geom_contype[g] or model.geom_conaffinity[g])]
    points = {g: _geom_points(model, data, g, r, p) for g in geoms}

    def same_kind(g: int, h: int) -> bool:
        if model.geom_type[g] != model.geom_type[h] or len(points[g]) != len(points[h]):
            return False
        if not np.allclose(model.geom_size[g], model.geom_size[h], atol=1e-9):
            return False
        return all(np.array_equal(getattr(model, f)[g], getattr(model, f)[h]) for f in _CONTACT_PARAMS)

    worst, where = 0.0, None
    for g in geoms:
        image = points[g] @ c   # c is symmetric
        best = min((_hausdorff(image, points[h]) for h in geoms if same_kind(g, h)
                    and np.linalg.norm(image.mean(axis=0) - points[h].mean(axis=0)) <= 10 * atol + 1e-3), default=np.inf)
        if best > atol and best >= worst:
            worst, where = best, g
    if where is None:
        return None
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, where) or f"geom {where}"
    far = "no collision geom of the same shape and contact parameters" if not np.isfinite(worst) else \
        f"{worst * 1000:.3f} mm from every collision geom of the hand"
    return (f"its collision geometry is not its own mirror image: the reflection of {name!r} lies {far} "
            f"(tolerance {atol * 1000:g} mm), so its fingers would not move as the reflection of the original's")


def gripper_symmetry(model: mujoco.MjModel, data: mujoco.MjData, joint_ids: list[int], prefix: str,
                     normal_world: np.ndarray, *, pos_atol: float = 5e-4,
                     axis_atol: float = 2e-3) -> tuple[GripperJoints | None, str | None]:
    """The gripper's mirror map (and None), or None and why it has none (naming the joints).

    ``data`` holds the kinematics of the reference configuration; the gripper's own joints are
    read at ``qpos0`` (a copy is used). ``normal_world`` picks among several symmetries."""
    root = gripper_root(model, joint_ids, prefix)
    d = mujoco.MjData(model)
    d.qpos[:] = data.qpos
    for j in joint_ids:
        adr = int(model.jnt_qposadr[j])
        d.qpos[adr] = model.qpos0[adr]
    mujoco.mj_kinematics(model, d)
    seen = d.xmat[root].reshape(3, 3).T @ np.asarray(normal_world, dtype=np.float64)
    found, why = _symmetries(model, d, joint_ids, root, pos_atol, axis_atol, nearest=seen)
    return (found[0], None) if found else (None, why)


def gripper_symmetry_normals(model: mujoco.MjModel, joint_ids: list[int], prefix: str) -> tuple[int, list]:
    """The gripper's root body and the normals ``m`` (its frame) of its mirror symmetries with a
    joint map: what the arm's reference configuration must turn onto the mirror normal
    (:func:`mirrorgen.scene.reference.search_reference`); [] for a hand without one."""
    root = gripper_root(model, joint_ids, prefix)
    d = mujoco.MjData(model)
    mujoco.mj_kinematics(model, d)
    found, _ = _symmetries(model, d, joint_ids, root, 5e-4, 2e-3)
    return root, [np.asarray(g.normal, dtype=np.float64) for g in found]


def _symmetries(model, d, joint_ids, root, pos_atol, axis_atol,
                nearest: np.ndarray | None = None) -> tuple[list[GripperJoints], str | None]:
    """Every joint map of the gripper (candidate normals: the root frame's axes) that keeps its
    couplings and collision geometry, with ``d`` at the gripper's ``qpos0``; else [] and why.
    With ``nearest`` (a direction in the root frame), only the first that holds, the candidates
    tried nearest it first."""
    anchors, axes, kinds = _local_joints(model, d, joint_ids, root)
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joint_ids)
    found, failures, why = [], [], None
    candidates = np.eye(3)
    if nearest is not None:   # stable: ties keep the x, y, z order
        candidates = candidates[np.argsort(-np.abs(candidates @ np.asarray(nearest, float)), kind="stable")]
    for m in candidates:
        partner, signs = _partners(model, joint_ids, anchors, axes, kinds, m, pos_atol, axis_atol)
        if partner is None:
            failures.append(signs)
            continue
        g = GripperJoints(names, tuple(int(model.jnt_qposadr[j]) for j in joint_ids),
                          tuple(int(model.jnt_dofadr[j]) for j in joint_ids), partner, signs,
                          mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root) or "",
                          tuple(float(x) for x in m))
        broken = coupling_error(model, g) or collision_asymmetry(model, d, root, m, joint_ids=joint_ids)
        if broken:
            why = why or broken
        else:
            found.append(g)
            if nearest is not None:
                break
    if found or why:
        return found, why
    worst = min(failures, key=len)
    return [], (f"no mirror symmetry of the gripper maps every joint onto a joint: no partner for "
                f"{', '.join(worst)} (anchors within {pos_atol * 1000:g} mm, axes within {axis_atol:g})")


def gripper_mirror_image(model: mujoco.MjModel, data: mujoco.MjData, joint_ids: list[int], prefix: str,
                         normal_world: np.ndarray, reason: str, *, exact: bool) -> GripperJoints:
    """The map of a gripper that becomes its own mirror image in the twin's scene: identity,
    signs +1 (joint values kept; the twin's ``model_file`` reflects the hand's axes), and the
    reflection's normal ``m`` in the root body's frame, from ``data`` (the kinematics at the
    reference configuration): ``R_root^T n`` itself with ``exact`` (an arm mirrored by its joint
    map: the twin's root frame is then ``P X C`` for exactly that ``m``), else the root frame's
    coordinate axis nearest it (an arm mirrored by IK, which targets whichever ``C`` is used)."""
    root = gripper_root(model, joint_ids, prefix)
    seen = data.xmat[root].reshape(3, 3).T @ np.asarray(normal_world, dtype=np.float64)
    if exact:
        m = seen / np.linalg.norm(seen)
    else:
        m = np.eye(3)[int(np.argmax(np.abs(seen)))]
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joint_ids)
    return GripperJoints(names, tuple(int(model.jnt_qposadr[j]) for j in joint_ids),
                         tuple(int(model.jnt_dofadr[j]) for j in joint_ids), tuple(range(len(joint_ids))),
                         (1,) * len(joint_ids), mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root) or "",
                         tuple(float(x) for x in m), mirror_image=True, reason=reason)
