"""Mirroring flattened MuJoCo states and the scene XML (``states``, ``model_file`` of a demo).

State layout (robosuite 1.4.1 ``MjSimState.flatten``): ``[time, qpos (nq), qvel (nv)]``,
length ``1 + nq + nv``; robosuite 1.4 asserts ``na == 0`` (no actuator activations in the
state), so models with activations are refused.

The mirror acts on each block of the state (``P(x) = S x + d`` the plane's reflection):

* time: unchanged;
* arm joints: ``q* = q_ref + s (q - q_ref)``, ``qd* = s qd`` (:mod:`mirrorgen.geometry.joints`);
* gripper joints: ``q*[i] = sign_i q[partner_i]``, velocities alike, the partners and signs
  read from the gripper's kinematic tree (:mod:`mirrorgen.scene.gripper`; Panda: ``(-q2, -q1)``,
  Robotiq 2F-85 / 2F-140: the six joints swap sides); a gripper with no joint mirror map (the
  Jaco's hand) is a mirror image in the twin's ``model_file``: its joints unchanged;
* hinge/slide joints inside a mirror image (Door's hinge and latch; the twin's ``model_file``
  reflects their axes, :mod:`mirrorgen.scene.mirror_image`): unchanged;
* free objects, qpos ``[p (3), quat wxyz (4)]`` and qvel ``[v (3) world frame, w (3) body
  frame]`` (MuJoCo's free joint convention): ``p* = P(p)``, orientation ``R* = S R C`` with the
  object's own mirror symmetry ``C = I - 2 m m^T`` (local normal ``m``), as the quaternion
  ``q* = (0, n) ⊗ q ⊗ (0, m)`` (wxyz; linear in ``q``, so sign-continuous, and an exact
  involution); ``v* = S v``; the angular velocity is a pseudovector: in the world frame
  ``w* = -S w``, hence in the body frame ``w_b* = R*^T w* = -C w_b``.

Which symmetry ``m`` an object uses (a cube has three) does not change the physical result,
but it decides what a learner sees, so it is chosen as a recording of the mirrored world
would hold it:

* **conjugate rule.** An object that is symmetric under the reflection taken in its own
  model frame (``m = n``: the mirror normal, read as a body-frame vector, is one of its
  symmetry axes) gets ``R* = S R S``, quaternion ``q* = (w, -S v)`` (wxyz). An object
  standing in its model orientation turned by yaw ``theta`` becomes the same object turned
  by ``-theta``: exactly what the env's placement sampler draws on the mirrored side
  (``(cos(-theta/2), 0, 0, sin(-theta/2))``, the same ``w``), and continuous over a demo.
* **otherwise** ``m`` is picked once per call from the first state (the local axis closest
  to the mirror normal), and ``q* = (0, n) ⊗ q ⊗ (0, m)``, continuous over a demo.

Both are exact involutions.
"""
from __future__ import annotations


import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.joints import mirror_joint_positions, mirror_joint_velocities
from mirrorgen.geometry.reflection import Plane
from mirrorgen.geometry.rotations import quat_xyzw_multiply
from mirrorgen.scene.ik import solve_mirrored_arm
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.mirror_image import (MeshReflections, reflect_meshes, reflect_subtree, refuse_frame_constraints,
                                          toggle_image_mark)
from mirrorgen.scene.mjcf import mj_name
from mirrorgen.scene.symmetry import choose_axis
from mirrorgen.scene.xml_edit import set_body_pose

__all__ = [
    "mirror_states",
    "object_symmetry_normals",
    "mirror_limit_slack",
    "mirror_free_pose_wxyz",
    "mirror_quat_conjugate_wxyz",
    "conjugate_axis",
    "body_quats_xyzw",
    "frame_rotations",
    "mirror_model_xml",
    "quat_wxyz_to_matrix",
    "set_qpos_of_state",
    "as_states",
    "free_object_normals",
    "mirror_free_objects",
]


def set_qpos_of_state(model, data, state, *, substep_before: bool = False) -> None:
    """``data.qpos`` from one flattened robosuite state ``[time, qpos (nq), qvel (nv), ...]``.

    ``substep_before``: the positions one physics step (``model.opt.timestep``) before the
    state, ``mj_integratePos`` with ``-timestep``: the exact inverse of the last position
    update of ``mj_step``, which ran the kinematics before it. Those are the positions
    robosuite computes ``env.step``'s observations from, so files that store those beside the
    state after the step (MimicGen's ``generate_dataset``) have observations of that time."""
    nq, nv = model.nq, model.nv
    data.qpos[:] = state[1:1 + nq]
    if substep_before:
        mujoco.mj_integratePos(model, data.qpos, state[1 + nq:1 + nq + nv], -model.opt.timestep)


def quat_wxyz_to_matrix(q_wxyz) -> np.ndarray:
    """``(..., 4)`` MuJoCo (wxyz) quaternions -> ``(..., 3, 3)`` rotation matrices (normalised)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _mirror_quat_wxyz(q_wxyz: np.ndarray, n: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``(0, n) ⊗ q ⊗ (0, m)`` in wxyz; ``m`` may be (3,) or per-row (..., 3)."""
    q_xyzw = np.concatenate([q_wxyz[..., 1:], q_wxyz[..., :1]], axis=-1)
    qn = np.concatenate([n, [0.0]])
    m = np.broadcast_to(m, q_xyzw.shape[:-1] + (3,))
    qm = np.concatenate([m, np.zeros(m.shape[:-1] + (1,))], axis=-1)
    out = quat_xyzw_multiply(quat_xyzw_multiply(qn, q_xyzw), qm)
    return np.concatenate([out[..., 3:], out[..., :3]], axis=-1)


def mirror_free_pose_wxyz(pos, quat_wxyz, plane: Plane, local_normal):
    """Mirror a rigid body pose: ``P(pos)`` and ``(0, n) ⊗ q ⊗ (0, m)`` (MuJoCo wxyz order).

    ``local_normal`` ``m`` is the body-frame normal of a mirror symmetry of the body
    (``(3,)`` or one per row). The result's rotation is ``S R (I - 2 m m^T)``.
    """
    pos = np.asarray(pos, dtype=np.float64)
    q = np.asarray(quat_wxyz, dtype=np.float64)
    m = np.asarray(local_normal, dtype=np.float64)
    m = m / np.linalg.norm(m, axis=-1, keepdims=True)
    return plane.reflect_points(pos), _mirror_quat_wxyz(q, plane.normal, m)


def conjugate_axis(obj, n) -> np.ndarray | None:
    """``n`` when the object is symmetric under the reflection taken in its own model frame
    (the mirror normal, as a body-frame vector, is one of its preferred symmetry axes), else
    None. Such objects mirror by the conjugate rule ``R* = S R S``."""
    n = np.asarray(n, dtype=np.float64)
    for m in obj.preferred_axes:
        if abs(float(np.asarray(m) @ n)) > 1.0 - 1e-9:
            return n.copy()
    return None


def mirror_quat_conjugate_wxyz(q_wxyz, n) -> np.ndarray:
    """``(w, v) -> (w, -S v)`` (wxyz, ``S = I - 2 n n^T``): the quaternion of ``S R S``.

    It keeps ``w``, so a yaw ``theta`` about an axis in the plane's normal direction's
    complement becomes ``-theta`` with the sign a sampler of ``-theta`` gives.

    >>> mirror_quat_conjugate_wxyz([0.9, 0.1, 0.2, 0.3], [0.0, 1.0, 0.0]).round(3).tolist()
    [0.9, -0.1, 0.2, -0.3]
    """
    q = np.array(q_wxyz, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    v = q[..., 1:]
    q[..., 1:] = 0.0 - (v - 2.0 * (v @ n)[..., None] * n)  # 0.0 - : no negative zeros
    return q


def _axes_for_rows(obj, quats_wxyz: np.ndarray, n: np.ndarray, axis_choice: str) -> np.ndarray:
    """Body-frame symmetry normal per state row (T, 3): ``n`` itself under the conjugate rule."""
    conj = conjugate_axis(obj, n)
    if conj is not None:
        return np.broadcast_to(conj, (len(quats_wxyz), 3))
    rots = quat_wxyz_to_matrix(quats_wxyz)
    local_n = np.einsum("tji,j->ti", rots, n)  # R^T n
    if axis_choice == "first":
        m = choose_axis(obj.preferred_axes, local_n[0])
        return np.broadcast_to(m, (len(quats_wxyz), 3))
    return np.array([choose_axis(obj.preferred_axes, u) for u in local_n])


def object_symmetry_normals(states, scene: SceneModel, plane: Plane | None = None) -> dict[str, np.ndarray]:
    """The body-frame symmetry normal ``m`` each free object uses for this demo (a mirror-image
    object: the normal of its mirror image, the same for every demo).

    Picked from the first state like :func:`mirror_states` does (``axis_choice="first"``), so
    object poses stored elsewhere (observations, ``(T, 4, 4)`` poses, xyzw quaternions) can be
    mirrored with the same ``C = I - 2 m m^T`` and agree with the mirrored states. Keys are
    body names (``FreeObject.body``).
    """
    plane = scene.check_plane(plane)
    x = np.asarray(states, dtype=np.float64)
    x0 = x if x.ndim == 1 else x[0]
    if x0.shape[-1] != scene.state_size:
        raise MirrorgenError(f"states have {x0.shape[-1]} columns, expected {scene.state_size}", key="states")
    out = {}
    for o in scene.free_objects:
        if o.mirror_image:
            out[o.body] = np.array(o.mirror_normal)
            continue
        q = x0[1 + o.qpos_adr + 3:1 + o.qpos_adr + 7]
        if np.linalg.norm(q) < 1e-9:
            raise MirrorgenError(f"free object {o.body!r} has a zero quaternion in states[0]", key="states")
        out[o.body] = np.array(_axes_for_rows(o, q[None], plane.normal, "first")[0])
    return out


def _given_normal(obj, normals: dict) -> np.ndarray:
    m = np.asarray(normals[obj.body], dtype=np.float64)
    m = m / np.linalg.norm(m)
    if not any(abs(float(a @ m)) > 1 - 1e-9 for a in obj.symmetry_axes):
        raise MirrorgenError(f"normal {np.round(m, 6).tolist()} given for {obj.body!r} is not one of its mirror "
                             f"symmetries ({[a.tolist() for a in obj.symmetry_axes]})", key="normals")
    return m


def as_states(states, scene: SceneModel) -> np.ndarray:
    """``(T, 1+nq+nv)`` float64 states of this scene, finite; a one-line error otherwise."""
    x = np.array(states, dtype=np.float64)
    x = x[None] if x.ndim == 1 else x
    if x.ndim != 2:
        raise MirrorgenError(f"states must have shape (T, {scene.state_size}), got {np.shape(states)}",
                             key="states")
    if scene.na:
        raise MirrorgenError(f"the model has {scene.na} actuator activations; robosuite 1.4 states "
                             "[time, qpos, qvel] cannot hold them", key="states")
    if x.shape[1] != scene.state_size:
        raise MirrorgenError(
            f"states have {x.shape[1]} columns, expected 1 + nq + nv = 1 + {scene.nq} + {scene.nv} = "
            f"{scene.state_size} for this model_file", key="states",
            hint="states and model_file must come from the same demo (robosuite 1.4 layout [time, qpos, qvel])")
    if not np.all(np.isfinite(x)):
        raise MirrorgenError("states contain non-finite values", key="states")
    return x


def _check_mirrorable(scene: SceneModel) -> None:
    """Refuse scenes with joints the mirror does not cover (chiral free objects are covered: the
    twin's ``model_file`` holds their mirror image, :func:`mirror_model_xml`)."""
    if scene.uncovered:
        name, why = scene.uncovered[0]
        more = f" (and {len(scene.uncovered) - 1} more)" if len(scene.uncovered) > 1 else ""
        raise MirrorgenError(f"joint {name!r} cannot be mirrored: {why}{more}", key="states",
                             hint="remove it from the scene, or extend mirrorgen.scene.model with its mirror map")


def _mirror_robot(scene: SceneModel, qpos, qvel, oq, ov, done_q, done_v, ik_stats: dict | None = None) -> None:
    """Arm joints by the joint map (or IK, :mod:`mirrorgen.scene.ik`), gripper joints by their
    partners (into ``oq``/``ov``)."""
    if scene.arm_joints and scene.arm_mirror == "ik":
        m = np.asarray(scene.tool_normal, dtype=np.float64)
        sol = solve_mirrored_arm(scene, qpos, qvel, np.eye(3) - 2.0 * np.outer(m, m))
        qa = [j.qpos_adr for j in scene.arm_joints]
        va = [j.qvel_adr for j in scene.arm_joints]
        oq[:, qa], ov[:, va] = sol.q, sol.qd
        done_q[qa] = True
        done_v[va] = True
        if ik_stats is not None:
            ik_stats.update(ik_error_mm=sol.max_pos_err * 1000.0, ik_error_deg=float(np.degrees(sol.max_rot_err)))
    elif scene.arm_joints:
        s = scene.joint_signs
        qa = [j.qpos_adr for j in scene.arm_joints]
        va = [j.qvel_adr for j in scene.arm_joints]
        oq[:, qa] = mirror_joint_positions(qpos[:, qa], scene.q_ref, s)
        ov[:, va] = mirror_joint_velocities(qvel[:, va], s)
        done_q[qa] = True
        done_v[va] = True
    g = scene.gripper
    if g is not None:
        qa, va = list(g.qpos_adr), list(g.qvel_adr)
        oq[:, qa] = g.mirror(qpos[:, qa])
        ov[:, va] = g.mirror(qvel[:, va])
        done_q[qa] = True
        done_v[va] = True


def _mirror_object(o, plane: Plane, qpos, qvel, oq, ov, m: np.ndarray) -> None:
    """A free object's pose and velocity reflected with its symmetry normals ``m`` (per row)."""
    a, b, n = o.qpos_adr, o.qvel_adr, plane.normal
    quat = qpos[:, a + 3:a + 7]
    oq[:, a:a + 3] = plane.reflect_points(qpos[:, a:a + 3])
    conj = np.abs(np.sum(m * n, axis=-1)) > 1.0 - 1e-9  # m = +-n: the conjugate rule S R S
    oq[:, a + 3:a + 7] = np.where(conj[:, None], mirror_quat_conjugate_wxyz(quat, n),
                                  _mirror_quat_wxyz(quat, n, m))
    ov[:, b:b + 3] = plane.reflect_vectors(qvel[:, b:b + 3])
    w = qvel[:, b + 3:b + 6]
    ov[:, b + 3:b + 6] = -(w - 2.0 * np.sum(w * m, axis=-1, keepdims=True) * m)


def free_object_normals(o, quat: np.ndarray, n: np.ndarray, axis_choice: str, normals: dict | None) -> np.ndarray:
    if np.any(np.linalg.norm(quat, axis=-1) < 1e-9):
        a = o.qpos_adr
        raise MirrorgenError(f"free object {o.body!r} has a zero quaternion in qpos[{a + 3}:{a + 7}]",
                             key="states")
    if o.mirror_image:  # the reflection its mirror image in model_file is written with
        return np.broadcast_to(o.mirror_normal, (len(quat), 3))
    if normals is not None and o.body in normals:
        return np.broadcast_to(_given_normal(o, normals), (len(quat), 3))
    return _axes_for_rows(o, quat, n, axis_choice)


def mirror_free_objects(objects, plane: Plane, qpos, qvel, oq, ov, done_q, done_v, axis_choice: str = "first",
                        normals: dict | None = None) -> None:
    """Every free object's qpos/qvel rows mirrored into ``oq``/``ov`` (each with its symmetry
    normals, :func:`free_object_normals`), and marked in ``done_q``/``done_v``."""
    for o in objects:
        m = free_object_normals(o, qpos[:, o.qpos_adr + 3:o.qpos_adr + 7], plane.normal, axis_choice, normals)
        _mirror_object(o, plane, qpos, qvel, oq, ov, m)
        done_q[o.qpos_adr:o.qpos_adr + 7] = True
        done_v[o.qvel_adr:o.qvel_adr + 6] = True


def mirror_states(states, scene: SceneModel, plane: Plane | None = None, *,
                  axis_choice: str = "first", normals: dict | None = None,
                  ik_stats: dict | None = None) -> np.ndarray:
    """Mirror flattened states ``(T, 1+nq+nv)`` (or one ``(1+nq+nv,)``) across ``plane``.

    ``plane`` must be the scene's robot plane (default ``scene.plane``). ``axis_choice``:
    ``"first"`` picks each object's symmetry from the first state (continuous quaternions;
    the same as :func:`object_symmetry_normals`), ``"each"`` per state. ``normals`` (body name
    -> body-frame normal) fixes an object's symmetry instead. Raises :class:`MirrorgenError` when the layout does not fit the
    scene or when a joint is not covered by the mirror (a chiral free object is mirrored with
    the reflection its mirror image in ``model_file`` is written with). For an
    arm mirrored by IK (``scene.arm_mirror == "ik"``) a dict ``ik_stats`` receives the worst
    IK errors (``ik_error_mm``, ``ik_error_deg``).
    """
    if axis_choice not in ("first", "each"):
        raise MirrorgenError(f"axis_choice must be 'first' or 'each', got {axis_choice!r}")
    plane = scene.check_plane(plane)
    single = np.ndim(states) == 1
    x = as_states(states, scene)
    _check_mirrorable(scene)
    if x.shape[0] == 0:
        return x[0] if single else x
    nq = scene.nq
    qpos, qvel = x[:, 1:1 + nq], x[:, 1 + nq:]
    out = x.copy()
    oq, ov = out[:, 1:1 + nq], out[:, 1 + nq:]
    done_q, done_v = np.zeros(nq, bool), np.zeros(scene.nv, bool)
    _mirror_robot(scene, qpos, qvel, oq, ov, done_q, done_v, ik_stats)
    mirror_free_objects(scene.free_objects, plane, qpos, qvel, oq, ov, done_q, done_v, axis_choice, normals)
    for b in scene.free_objects + scene.fixed_bodies:  # joints inside a mirror image keep their values
        done_q[list(b.joint_qpos_adr)] = True
        done_v[list(b.joint_qvel_adr)] = True
    if not (done_q.all() and done_v.all()):  # cannot happen for a consistent SceneModel
        raise MirrorgenError(f"qpos entries {np.flatnonzero(~done_q).tolist()} / qvel entries "
                             f"{np.flatnonzero(~done_v).tolist()} are not covered by the mirror", key="states")
    return out[0] if single else out


#: frame type -> (MuJoCo object type, the ``MjData`` field of its world rotation)
_FRAME_XMAT = {"body": (mujoco.mjtObj.mjOBJ_BODY, "xmat"), "geom": (mujoco.mjtObj.mjOBJ_GEOM, "geom_xmat"),
               "site": (mujoco.mjtObj.mjOBJ_SITE, "site_xmat")}


def frame_rotations(model: mujoco.MjModel, states, frames, *, substep_before: bool = False) -> np.ndarray:
    """World rotations ``(len(frames), T, 3, 3)`` of named frames (``("body" | "geom" | "site",
    name)``) at each flattened state of ``model`` (each moved back one physics step with
    ``substep_before``); NaN rows for states that are NaN. Unknown names raise."""
    x = np.asarray(states, dtype=np.float64)
    x = x[None] if x.ndim == 1 else x
    ids = []
    for typ, name in frames:
        i = mujoco.mj_name2id(model, _FRAME_XMAT[typ][0], name)
        if i < 0:
            raise MirrorgenError(f"model_file has no {typ} {name!r}", key="model_file")
        ids.append((_FRAME_XMAT[typ][1], i))
    d = mujoco.MjData(model)
    out = np.full((len(frames), len(x), 3, 3), np.nan)
    for t, row in enumerate(x):
        if np.isnan(row).any():
            continue
        set_qpos_of_state(model, d, row, substep_before=substep_before)
        mujoco.mj_kinematics(model, d)
        for k, (field_name, i) in enumerate(ids):
            out[k, t] = getattr(d, field_name)[i].reshape(3, 3)
    return out


def body_quats_xyzw(states, scene: SceneModel, bodies, *, model: mujoco.MjModel | None = None,
                    data: mujoco.MjData | None = None) -> dict[str, np.ndarray]:
    """What MuJoCo's forward kinematics reports as each body's ``xquat`` for each state,
    as xyzw ``(T, 4)`` per body name (robosuite's ``convert_quat(body_xquat, to="xyzw")``).
    ``model``: the compiled model the states belong to (a twin's states: the twin's model,
    :meth:`mirrorgen.mirror.frames.SceneFrames.twin_model`); default ``scene.model``.
    ``data``: scratch ``MjData`` of that model to reuse (its ``qpos`` and kinematics are
    overwritten; a new one costs more than a demo's kinematics).

    This is the sign a sensor reading ``xquat`` shows: a product of the bodies' and joints'
    quaternions along the tree (free joints: the qpos quaternion, normalised), continuous in
    the state and never canonicalised. Unknown body names raise.
    """
    x = np.asarray(states, dtype=np.float64)
    x = x[None] if x.ndim == 1 else x
    if x.shape[-1] != scene.state_size:
        raise MirrorgenError(f"states have {x.shape[-1]} columns, expected {scene.state_size}", key="states")
    model = scene.model if model is None else model
    ids = {}
    for name in bodies:
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise MirrorgenError(f"model_file has no body {name!r}", key="model_file")
        ids[name] = bid
    data = mujoco.MjData(model) if data is None else data
    rows = np.fromiter(ids.values(), dtype=np.intp, count=len(ids))
    wxyz = np.empty((len(x), len(ids), 4))
    qpos, xquat = data.qpos, data.xquat  # views of data's own arrays, bound once (a property each)
    for t, row in enumerate(x[:, 1:1 + scene.nq]):
        qpos[:] = row
        mujoco.mj_kinematics(model, data)
        np.take(xquat, rows, axis=0, out=wxyz[t])
    xyzw = np.roll(wxyz, -1, axis=-1)
    return {name: np.ascontiguousarray(xyzw[:, i]) for i, name in enumerate(ids)}


def mirror_limit_slack(states, scene: SceneModel) -> np.ndarray:
    """Per state and arm joint, how far inside its mirror-safe range the joint is, ``(T, J)``.

    The joint map is exact only while neither the original nor its twin is against a joint
    limit the other is not against. For joints whose limits are not symmetric about ``q_ref``
    (Panda joint 7: range +-2.8973 about q_ref = pi/4) the safe range is the intersection of
    the range and its mirror image (:attr:`ArmJoint.safe_range`). Slack <= 0 marks states where
    the twin will behave differently (e.g. the original wrist stops at its limit, the twin's
    does not); unlimited joints have slack ``inf``.
    """
    x = np.asarray(states, dtype=np.float64)
    if x.ndim == 1:
        x = x[None]
    if x.shape[-1] != scene.state_size:
        raise MirrorgenError(f"states have {x.shape[-1]} columns, expected {scene.state_size}", key="states")
    out = np.full((x.shape[0], len(scene.arm_joints)), np.inf)
    for k, j in enumerate(scene.arm_joints):
        if j.range is None:
            continue
        lo, hi = j.safe_range
        q = x[:, 1 + j.qpos_adr]
        out[:, k] = np.minimum(q - lo, hi - q)
    return out


# ---------------------------------------------------------------------------------------
# model_file
# ---------------------------------------------------------------------------------------

def mirror_model_xml(xml_string: str, scene: SceneModel, plane: Plane | None = None) -> str:
    """The model XML of the twin's scene: the scene's fixed non-robot bodies reflected (e.g.
    NutAssembly's pegs), and every chiral or articulated body replaced by its mirror image.

    A fixed body's start tag gets position ``P(p)`` and orientation ``S R C`` (``pos``,
    ``quat``; an ``euler``/``axisangle``/``xyaxes``/``zaxis`` orientation is replaced by the
    equivalent ``quat``), ``C`` its own symmetry. A body without one (mesh geoms, chiral
    primitives) or with hinge/slide joints inside (Door) has ``C`` the reflection of its
    mirror image (:attr:`~mirrorgen.scene.model.MovedBody.mirror_normal`) and its contents
    rewritten by :func:`mirrorgen.scene.mirror_image.reflect_subtree` (meshes by their
    ``scale``); free objects keep their start tag (the state places them). A gripper with no
    joint mirror map (:attr:`~mirrorgen.scene.model.SceneModel.gripper_image`) has its subtree
    rewritten the same way about its normal, its root's start tag (the attachment) kept: the twin's
    arm puts that frame at ``P X C`` (joint map or IK). A robot that is its own mirror image
    (:attr:`~mirrorgen.scene.model.SceneModel.robot_image`) has its whole subtree rewritten about
    its base's normal, the hand's frame turned to the tool flip, and the XML marked (or
    unmarked: the twin of such a twin is the robot itself). The rest of the string, asset paths
    included, is kept byte for byte; the rest of the robot is symmetric or mirrored by its joints.
    """
    plane = scene.check_plane(plane)
    out = xml_string
    n = plane.normal
    meshes = MeshReflections()
    for body in scene.fixed_bodies:
        if body.body.startswith("<"):
            raise MirrorgenError(f"unnamed top-level body {body.body} must be reflected but cannot be located "
                                 "in the XML", key="model_file", hint="name the body in the MJCF")
        r = quat_wxyz_to_matrix(body.quat_wxyz)
        m = body.mirror_normal if body.mirror_image else choose_axis(body.preferred_axes, r.T @ n)
        out = set_body_pose(out, body.body, *mirror_free_pose_wxyz(body.pos, body.quat_wxyz, plane, m))
        if body.mirror_image:
            out = reflect_subtree(out, body.body, m, meshes, free_top=False)[0]
    for o in scene.free_objects:
        if o.mirror_image:
            out = reflect_subtree(out, o.body, o.mirror_normal, meshes, free_top=True)[0]
    if scene.gripper_image is not None:
        out = reflect_subtree(out, scene.gripper_image.body, scene.gripper_image.mirror_normal, meshes,
                              free_top=False)[0]
    if scene.robot_image is not None:
        image = scene.robot_image
        out = reflect_subtree(out, image.body, image.mirror_normal, meshes, free_top=False,
                              chosen=image.chosen_normals)[0]
        out = toggle_image_mark(out, scene.robot_prefix)
    bodies = set(scene.mirror_image_normals)
    if bodies:
        m = scene.model
        sites = {mj_name(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in range(m.nsite)
                 if mj_name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.site_bodyid[s])) in bodies}
        refuse_frame_constraints(out, bodies, sites - {None})
    return reflect_meshes(out, meshes)
