"""What each low-dim observation *is*, found from the dataset itself: ``model_file`` + ``states``.

A per-task table cannot keep up with the field (every MimicGen task adds observables), but a
dataset carries everything needed to recognise its observations: robosuite computed them from
the MuJoCo state, so the same quantities recomputed by forward kinematics from ``states`` match
them. :func:`derive_layout` builds the candidate quantities of the scene (no robosuite or
mimicgen import), matches them to the columns of one key (``obs/object`` or any low-dim key such
as MimicGen's ``robot0_eef_pos_rel_pod``) and returns an :class:`ObjectLayout` whose components
have the kind, and so the mirror rule, of what they are.

Candidates, per frame ``F`` (every named body, site and primitive geom outside the robot; mesh
geoms are excluded because the kinematic model replaces their meshes, which moves their frames):

* ``world_position`` ``p_F``; ``world_quat`` (xyzw) with MuJoCo's ``xquat`` sign (bodies,
  float64) or canonical ``w >= 0`` (``transform_utils.mat2quat``, float32);
* ``eef_frame_position`` ``R_hand^T (p_F - p_site)`` and ``eef_frame_quat`` (robosuite's
  ``*_to_robot0_eef_*``: position of the grip site, orientation of the hand body);
* ``frame_position`` ``R_B^T (p_F - p_B)`` and ``frame_quat`` for each body ``B``, ``F`` also the
  grip site with its own orientation (MimicGen's object-centric ``*_rel_*`` observables);
* ``world_displacement`` ``p_A - p_B`` between any two points (the grip site included);
* ``hinge_angle`` of each hinge/slide joint outside the robot;
* ``scalar_unchanged``: distances ``|p_A - p_B|``, which the mirror keeps.

Relative quantities between two frames of one rigid body are left out: they are constants
of the model and would match any constant column.

Matching is exact up to float32 rounding (``MATCH_TOL``), on the first demo. Two candidates that
both match a slice *and* differ in the twin (their values recomputed from the mirrored states in
the mirrored model) make the slice ambiguous: a one-line error names the key, the slice and the
candidates, as does a slice that matches nothing. Candidates that agree in the twin are the same
thing for the mirror; the first (bodies before sites before geoms) names the component.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import matrix_to_quat_xyzw
from mirrorgen.scene.mjcf import PLACEHOLDER, mj_name
from mirrorgen.scene.model import SceneModel
from mirrorgen.scene.object_state import EEF_SITE, ObjectLayout, layout_from_dict
from mirrorgen.scene.states import quat_wxyz_to_matrix, set_qpos_of_state
from mirrorgen.scene.symmetry import choose_axis

__all__ = ["MATCH_TOL", "SUBSTEP_NOTE", "LAG_NOTE", "LAG_SLACK", "Candidate", "lagged", "scene_candidates", "two_arm_candidates", "match_columns",
           "derive_layout",
           "fixed_body_normals", "HAND_BODY"]

#: |data - candidate| allowed for a match: float32 rounding of robosuite's transform_utils
MATCH_TOL = 2e-5
#: the layout source's note for observations one physics step behind their states
SUBSTEP_NOTE = "observations one physics step before their states (robosuite's env.step, as MimicGen writes them)"
#: the layout source's note for observations sampled at some physics step within the control step
#: before their states: what robosuite's ``env.step`` itself returns (each observable samples on a
#: timer of its own, never reset by ``env.reset``, so the substep depends on the env's history)
LAG_NOTE = "observations sampled within the control step before their states (robosuite's env.step)"
#: a lagged row may differ from its state's quantity by this many times the most the quantity moves in
#: a control step around it (:func:`lagged`), with room for the motion's curvature within the step
LAG_SLACK = 1.5
HAND_BODY = "robot0_right_hand"
_WIDTHS = (3, 4, 1)
_NEAREST = 3
_B, _S, _G = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_GEOM


@dataclass
class Candidate:
    """One quantity of the scene: its values in the source demo and in its twin, both ``(T, w)``,
    and the component fields (:func:`mirrorgen.scene.object_state.layout_from_dict` schema).
    ``signless``: quaternions compared up to sign per row (canonicalised by their sensor)."""

    label: str
    values: np.ndarray
    twin: np.ndarray
    fields: dict[str, Any]
    signless: bool = False
    #: ``(T,)`` per-row slack of comparisons with ``values`` and ``twin`` (lagged observations)
    slack: np.ndarray | None = None
    twin_slack: np.ndarray | None = None

    @property
    def width(self) -> int:
        return int(self.values.shape[1])


def _row_change(a: np.ndarray, b: np.ndarray, signless: bool) -> np.ndarray:
    """``(T,)`` max |a - b| per row (up to sign for ``signless`` quaternions); NaN rows: inf."""
    d = np.abs(a - b).max(axis=1)
    if signless:
        d = np.minimum(d, np.abs(a + b).max(axis=1))
    return np.nan_to_num(d, nan=np.inf)


def _lag_slack(values: np.ndarray, before: np.ndarray, substeps: int, signless: bool) -> np.ndarray:
    """:data:`LAG_SLACK` times the most a quantity moves in one control step around each row: its
    change over the control steps before and after the row, or its velocity at the row's state
    (``before``: its value one physics step earlier) times the ``substeps`` of a control step (a
    body resting in contact jitters within a step more than between steps). None for the first row,
    the reset's exact observation."""
    out = np.zeros(values.shape[0])
    if values.shape[0] > 1:
        step = _row_change(values[1:], values[:-1], signless)
        out[1:] = np.maximum(step, np.append(step[1:], 0.0))
        out[1:] = np.maximum(out[1:], substeps * _row_change(values[1:], before[1:], signless))
    return LAG_SLACK * out


def lagged(candidates: Sequence[Candidate], before: Sequence[Candidate], substeps: int) -> list[Candidate]:
    """``candidates`` compared with the slack of observations sampled within the control step before
    their states (:data:`LAG_NOTE`); ``before`` are the same candidates one physics step earlier
    (``substep_before=True``), ``substeps`` the physics steps of one control step."""
    out = []
    for c, b in zip(candidates, before):
        if c.label != b.label:
            raise ValueError(f"candidates out of step: {c.label} vs {b.label}")
        out.append(replace(c, slack=_lag_slack(c.values, b.values, substeps, c.signless),
                           twin_slack=_lag_slack(c.twin, b.twin, substeps, c.signless)))
    return out


@dataclass
class _Frame:
    """A frame of the scene (``type``, ``name``), the body it moves rigidly with (``host``,
    :func:`_rigid_host`) and its place in it."""

    type: str
    name: str
    idx: int
    host: str
    pos_in_host: np.ndarray
    quat_in_host: np.ndarray

    def fields(self, prefix: str = "") -> dict[str, Any]:
        # plain floats: this runs for every candidate, and numpy's per-call cost is 20x these sums
        on_origin = all(abs(v) <= 1e-12 for v in self.pos_in_host.tolist())
        identity = all(abs(abs(v) - w) <= 1e-12 + 1e-5 * w  # np.allclose(|q|, [0, 0, 0, 1], atol=1e-12)
                       for v, w in zip(self.quat_in_host.tolist(), (0.0, 0.0, 0.0, 1.0)))
        out = {f"{prefix}body" if prefix else "body": self.host,
               f"{prefix}frame": {"type": self.type, "name": self.name}}
        if self.type != "body" or not (on_origin and identity):
            out[f"{prefix}frame_pos_in_body"] = self.pos_in_host.tolist()
            out[f"{prefix}frame_quat_in_body_xyzw"] = self.quat_in_host.tolist()
        return out


@dataclass
class _Kinematics:
    """Frame poses over a demo: positions ``(T, N, 3)``, rotations ``(T, N, 3, 3)``, body
    ``xquat`` as xyzw ``(T, N, 4)`` (NaN for non-body frames), joint values ``(T, J)``."""

    pos: np.ndarray
    rot: np.ndarray
    xquat: np.ndarray
    eef_pos: np.ndarray
    hand_rot: np.ndarray
    site_rot: np.ndarray
    joints: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def _rigid_host(model, b: int) -> int:
    """The body that body ``b`` moves rigidly with: ``b`` itself or its nearest ancestor with
    a joint (a free object's root, Door's hinged door and latch, Coffee's lid), else its
    top-level body. A frame's place in its host is a constant of the model."""
    while model.body_jntnum[b] == 0 and model.body_parentid[b] != 0:
        b = int(model.body_parentid[b])
    return b


def _frames(scene: SceneModel) -> list[_Frame]:
    """Named bodies, sites and primitive geoms outside the robot, bodies first."""
    m, robot = scene.model, set(scene.robot_body_ids)
    out = []
    for b in range(1, m.nbody):
        if b not in robot and mj_name(m, _B, b):
            out.append(("body", mj_name(m, _B, b), b, b))
    for s in range(m.nsite):
        b = int(m.site_bodyid[s])
        if b != 0 and b not in robot and mj_name(m, _S, s):
            out.append(("site", mj_name(m, _S, s), s, b))
    placeholders = np.all(np.abs(m.geom_size - PLACEHOLDER) <= 1e-12, axis=1)
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        if b != 0 and b not in robot and mj_name(m, _G, g) and not placeholders[g]:
            out.append(("geom", mj_name(m, _G, g), g, b))
    def host(b: int) -> int:  # a body held in a robot's hand is its own frames' host (the robot is left out)
        h = _rigid_host(m, b)
        return h if h not in robot else b
    return [_Frame(t, n, i, mj_name(m, _B, host(b)) or "", np.zeros(3), np.array([0, 0, 0, 1.0]))
            for t, n, i, b in out]


def _ids(model, name: str, obj) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise MirrorgenError(f"model_file has no {name!r}", key="model_file")
    return i


def _in_model(frames: list[_Frame], model) -> list[_Frame]:
    """``frames`` with their ids in ``model`` (a twin's: moving a held body between the hands
    renumbers bodies, geoms and sites; joints and their addresses stay)."""
    kinds = {"body": _B, "site": _S, "geom": _G}
    return [replace(f, idx=_ids(model, f.name, kinds[f.type])) for f in frames]


def _kinematics(model, states: np.ndarray, frames: list[_Frame], scene: SceneModel, joints,
                substep_before: bool = False) -> _Kinematics:
    """Forward kinematics of every state; frame poses gathered per type. ``substep_before``: of
    each state moved back by one physics step (:func:`~mirrorgen.scene.states.set_qpos_of_state`)."""
    d = mujoco.MjData(model)
    T, N = len(states), len(frames)
    sid, hid = _ids(model, scene.grip_site, _S), _ids(model, HAND_BODY, _B)
    adr = [int(model.jnt_qposadr[j]) for j in joints]
    # the whole state of each step is copied out and the frames gathered once afterwards: a few
    # copies per step instead of a dozen fancy-indexed assignments
    sources = {"body": (d.xpos, d.xmat), "site": (d.site_xpos, d.site_xmat), "geom": (d.geom_xpos, d.geom_xmat)}
    raw = {t: (np.empty((T,) + xp.shape), np.empty((T,) + xm.shape)) for t, (xp, xm) in sources.items()}
    xq, jq = np.empty((T, model.nbody, 4)), np.empty((T, len(joints)))
    for t, row in enumerate(states):
        set_qpos_of_state(model, d, row, substep_before=substep_before)
        mujoco.mj_kinematics(model, d)
        for typ, (xp, xm) in sources.items():
            raw[typ][0][t], raw[typ][1][t] = xp, xm
        xq[t] = d.xquat
        jq[t] = d.qpos[adr]
    pos, rot = np.empty((T, N, 3)), np.empty((T, N, 3, 3))
    xquat = np.full((T, N, 4), np.nan)
    for typ in sources:
        k = [n for n, f in enumerate(frames) if f.type == typ]
        i = [f.idx for f in frames if f.type == typ]
        pos[:, k], rot[:, k] = raw[typ][0][:, i], raw[typ][1][:, i].reshape(T, len(i), 3, 3)
        if typ == "body":
            xquat[:, k] = xq[:, i][..., [1, 2, 3, 0]]
    xp, xm = raw["site"][0], raw["site"][1]
    return _Kinematics(pos, rot, xquat, xp[:, sid].copy(), raw["body"][1][:, hid].reshape(T, 3, 3),
                       xm[:, sid].reshape(T, 3, 3), jq)


def _place_frames(frames: list[_Frame], kin: _Kinematics) -> None:
    """Each frame's constant pose in its host body (read at the first state)."""
    index = {f.name: k for k, f in enumerate(frames) if f.type == "body"}
    tops = [index[f.host] for f in frames]
    r_top = np.swapaxes(kin.rot[0, tops], -1, -2)
    pos = np.round(np.einsum("nij,nj->ni", r_top, kin.pos[0] - kin.pos[0, tops]), 12)
    quat = np.round(matrix_to_quat_xyzw(r_top @ kin.rot[0]), 12)
    for f, p, q in zip(frames, pos, quat):
        f.pos_in_host, f.quat_in_host = p, q


def _canonical(q: np.ndarray) -> np.ndarray:
    """xyzw with ``w >= 0`` (``transform_utils.mat2quat``'s convention)."""
    return np.where(q[..., 3:4] < 0, -q, q)


def _scene_joints(scene: SceneModel) -> list[int]:
    """Hinge and slide joints outside the robot."""
    m, robot = scene.model, set(scene.robot_body_ids)
    return [j for j in range(m.njnt) if int(m.jnt_bodyid[j]) not in robot
            and m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)]


def _pose_candidates(frames, k0: _Kinematics, k1: _Kinematics) -> list[Candidate]:
    """World and eef-frame positions and quaternions of every frame."""
    # One conversion per demo for all frames (the per-call overhead of numpy dominates
    # at these sizes).
    qc = [_canonical(matrix_to_quat_xyzw(kk.rot)) for kk in (k0, k1)]
    rel = [np.einsum("tji,tnj->tni", kk.hand_rot, kk.pos - kk.eef_pos[:, None]) for kk in (k0, k1)]
    rq = [_canonical(matrix_to_quat_xyzw(np.einsum("tji,tnjk->tnik", kk.hand_rot, kk.rot))) for kk in (k0, k1)]
    out = []
    for k, f in enumerate(frames):
        what = f"{f.type} {f.name}"
        base = f.fields()
        out.append(Candidate(f"world_position of {what}", k0.pos[:, k], k1.pos[:, k],
                             {**base, "kind": "world_position", "name": f"{f.name}_pos"}))
        if f.type == "body":
            out.append(Candidate(f"world_quat (xquat) of {what}", k0.xquat[:, k], k1.xquat[:, k],
                                 {**base, "kind": "world_quat", "name": f"{f.name}_quat"}))
        out.append(Candidate(f"world_quat (w >= 0) of {what}", qc[0][:, k], qc[1][:, k],
                             {**base, "kind": "world_quat", "name": f"{f.name}_quat", "precision": "float32"},
                             signless=True))
        out.append(Candidate(f"eef_frame_position of {what}", rel[0][:, k], rel[1][:, k],
                             {**base, "kind": "eef_frame_position", "name": f"{f.name}_to_robot0_eef_pos",
                              "precision": "float32"}))
        out.append(Candidate(f"eef_frame_quat of {what}", rq[0][:, k], rq[1][:, k],
                             {**base, "kind": "eef_frame_quat", "name": f"{f.name}_to_robot0_eef_quat",
                              "precision": "float32"}, signless=True))
    return out


def _with_eef(kin: _Kinematics) -> tuple[np.ndarray, np.ndarray]:
    """Positions and rotations of the frames plus the grip site as the last one."""
    return (np.concatenate([kin.pos, kin.eef_pos[:, None]], axis=1),
            np.concatenate([kin.rot, kin.site_rot[:, None]], axis=1))


def _relative_candidates(frames, k0: _Kinematics, k1: _Kinematics, grip_site: str) -> list[Candidate]:
    """``R_B^T (p_F - p_B)`` and ``R_B^T R_F`` for every body ``B`` and frame ``F`` (grip site too)."""
    eef = _Frame(EEF_SITE, grip_site, -1, "", np.zeros(3), np.array([0, 0, 0, 1.0]))
    every = frames + [eef]
    (p0, r0), (p1, r1) = _with_eef(k0), _with_eef(k1)
    out = []
    for b, fb in enumerate(frames):
        if fb.type != "body":
            continue
        rel_p = [np.einsum("tji,tfj->tfi", r[:, b], p - p[:, b:b + 1]) for p, r in ((p0, r0), (p1, r1))]
        rel_r = [np.einsum("tji,tfjk->tfik", r[:, b], r) for r in (r0, r1)]
        rel_q = [_canonical(matrix_to_quat_xyzw(x)) for x in rel_r]
        ref = fb.fields("ref_")
        for k, f in enumerate(every):
            if k == b or f.host == fb.host:  # two frames of one rigid body: a constant, matches any constant
                continue
            base = {**ref, **({"frame": {"type": EEF_SITE, "name": grip_site}} if f is eef else f.fields())}
            what = f"{'grip site' if f is eef else f.type + ' ' + f.name} in body {fb.name}"
            stem = "robot0_eef" if f is eef else f.name
            out.append(Candidate(f"frame_position of {what}", rel_p[0][:, k], rel_p[1][:, k],
                                 {**base, "kind": "frame_position", "name": f"{stem}_pos_rel_{fb.name}",
                                  "precision": "float32"}))
            out.append(Candidate(f"frame_quat of {what}", rel_q[0][:, k], rel_q[1][:, k],
                                 {**base, "kind": "frame_quat", "name": f"{stem}_quat_rel_{fb.name}",
                                  "precision": "float32"}, signless=True))
    return out


def _point_candidates(frames, k0: _Kinematics, k1: _Kinematics) -> list[Candidate]:
    """Displacements ``p_A - p_B`` and distances between bodies, sites and the grip site."""
    keep = [k for k, f in enumerate(frames) if f.type != "geom"]
    names = [frames[k] for k in keep] + [None]
    (p0, _), (p1, _) = _with_eef(k0), _with_eef(k1)
    idx = keep + [p0.shape[1] - 1]
    p0, p1 = p0[:, idx], p1[:, idx]
    out = []
    for a, fa in enumerate(names):
        for b, fb in enumerate(names):
            if a == b or (fa is not None and fb is not None and fa.host == fb.host):
                continue
            pts = [_point_fields(f) for f in (fa, fb)]
            la, lb = (("grip site" if f is None else f"{f.type} {f.name}") for f in (fa, fb))
            na, nb = (("robot0_eef" if f is None else f.name) for f in (fa, fb))
            d0, d1 = p0[:, a] - p0[:, b], p1[:, a] - p1[:, b]
            out.append(Candidate(f"world_displacement {la} - {lb}", d0, d1,
                                 {"kind": "world_displacement", "name": f"{nb}_to_{na}", "body": None,
                                  "of_points": pts}))
            if a < b:
                out.append(Candidate(f"distance {la} - {lb}", np.linalg.norm(d0, axis=1, keepdims=True),
                                     np.linalg.norm(d1, axis=1, keepdims=True),
                                     {"kind": "scalar_unchanged", "name": f"{na}_{nb}_dist", "body": None}))
    return out


def _point_fields(f: _Frame | None) -> dict[str, Any]:
    if f is None:
        return {"body": None, "frame": {"type": "eef", "name": "eef"}}
    d = f.fields()
    out = {"body": d["body"], "frame": d["frame"]}
    if "frame_pos_in_body" in d:
        out["frame_pos_in_body"] = d["frame_pos_in_body"]
    return out


def _joint_candidates(scene: SceneModel, joints, k0: _Kinematics, k1: _Kinematics) -> list[Candidate]:
    m, out = scene.model, []
    for c, j in enumerate(joints):
        name = mj_name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint {j}"
        b = int(m.jnt_bodyid[j])
        out.append(Candidate(f"hinge_angle of joint {name}", k0.joints[:, c:c + 1], k1.joints[:, c:c + 1],
                             {"kind": "hinge_angle", "name": name, "body": mj_name(m, _B, b), "joint": name,
                              "joint_axis": np.asarray(m.jnt_axis[j], float).tolist()}))
    return out


def scene_candidates(scene: SceneModel, twin_model, states: np.ndarray, twin_states: np.ndarray, *,
                     substep_before: bool = False) -> list[Candidate]:
    """Every candidate quantity of the scene over one demo, with its value in the twin
    (``twin_model``: the compiled mirrored ``model_file``; ``twin_states``: the mirrored states).

    ``substep_before``: the quantities one physics step before each state. robosuite computes
    the observations ``env.step`` returns from the positions MuJoCo's last ``mj_step`` started
    from (``mj_step`` runs the kinematics, then integrates), so files that store those
    observations beside the state after the step (MimicGen's ``generate_dataset``) hold
    observations one physics step (``timestep``) behind their states; robomimic's
    ``dataset_states_to_obs`` recomputes them from the states (``substep_before=False``)."""
    frames = _frames(scene)
    joints = _scene_joints(scene)
    k0 = _kinematics(scene.model, states, frames, scene, joints, substep_before)
    k1 = _kinematics(twin_model, twin_states, frames, scene, joints, substep_before)
    _place_frames(frames, k0)
    return (_pose_candidates(frames, k0, k1) + _relative_candidates(frames, k0, k1, scene.grip_site)
            + _point_candidates(frames, k0, k1) + _joint_candidates(scene, joints, k0, k1))


@dataclass(frozen=True)
class _RobotsOut:
    """What :func:`_frames` and :func:`_kinematics` read of a scene, for a scene of several robots:
    every robot's bodies left out; ``grip_site`` is robot0's (the ``eef_*`` fields, unused here)."""

    model: Any
    robot_body_ids: tuple[int, ...]
    grip_site: str


def two_arm_candidates(model, robot_body_ids, grip_sites: Sequence[str], states: np.ndarray,
                       twin_states: np.ndarray, *, substep_before: bool = False,
                       held: Sequence[str] = (), twin_model=None) -> list[Candidate]:
    """The candidates of a scene with several robots (robosuite's TwoArm tasks; ``robot_body_ids``:
    the bodies of all of them, ``grip_sites[i]``: robot ``i``'s grip site, ``robot{i}_eef_pos``).
    Per frame outside the robots: its world position and quaternion (MuJoCo's ``xquat``, and
    ``mat2quat``'s ``w >= 0``), and its displacement from each robot's grip site both ways (robosuite's
    ``gripper{i}_to_*``), ``of`` naming the observations it is the difference of, so the rule knows
    robot ``i``. A twin value is the same quantity of the twin (robot ``i``'s grip site in the twin's
    states), which under an exchange plane is not the reflection of the source's quantity of robot ``i``.
    ``held``: bodies in the robots' hands that are not part of them (TwoArmPegInHole's peg and hole;
    leave them out of ``robot_body_ids``): also the displacement of each from each other one
    (``peg_to_hole``). ``twin_model``: the twin's compiled ``model_file`` (its held bodies fixed where
    their mirror images are: :class:`mirrorgen.scene.two_arm.HeldBody`), default ``model``."""
    scene = _RobotsOut(model, tuple(robot_body_ids), grip_sites[0])
    frames = _frames(scene)
    n = len(frames)
    grips = [_Frame("site", g, _ids(model, g, _S), "", np.zeros(3), np.array([0, 0, 0, 1.0])) for g in grip_sites]
    joints = _scene_joints(scene)
    twin_model = model if twin_model is None else twin_model
    k0 = _kinematics(model, states, frames + grips, scene, joints, substep_before)
    k1 = _kinematics(twin_model, twin_states, _in_model(frames + grips, twin_model), scene, joints, substep_before)
    own = [_Kinematics(k.pos[:, :n], k.rot[:, :n], k.xquat[:, :n], k.eef_pos, k.hand_rot, k.site_rot, k.joints)
           for k in (k0, k1)]
    _place_frames(frames, own[0])
    out = []
    for c in _pose_candidates(frames, *own):
        if c.fields["kind"] in ("world_position", "world_quat"):
            out.append(c)
    for i, g in enumerate(grip_sites):
        grip = {"body": None, "frame": {"type": "site", "name": g}}
        for k, f in enumerate(frames):
            d0, d1 = k0.pos[:, k] - k0.pos[:, n + i], k1.pos[:, k] - k1.pos[:, n + i]
            pts, of = [_point_fields(f), grip], [f"{f.name}_pos", f"robot{i}_eef_pos"]
            out.append(Candidate(f"world_displacement {f.type} {f.name} - grip site {g}", d0, d1,
                                 {"kind": "world_displacement", "name": f"gripper{i}_to_{f.name}", "body": None,
                                  "of": of, "of_points": pts}))
            out.append(Candidate(f"world_displacement grip site {g} - {f.type} {f.name}", -d0, -d1,
                                 {"kind": "world_displacement", "name": f"{f.name}_to_gripper{i}", "body": None,
                                  "of": of[::-1], "of_points": pts[::-1]}))
    ids = {f.name: k for k, f in enumerate(frames) if f.type == "body"}
    for a in held:
        for b in held:
            if a != b:
                ka, kb = ids[a], ids[b]
                out.append(Candidate(f"world_displacement body {b} - body {a}", k0.pos[:, kb] - k0.pos[:, ka],
                                     k1.pos[:, kb] - k1.pos[:, ka],
                                     {"kind": "world_displacement", "name": f"{a}_to_{b}", "body": None,
                                      "of": [f"{b}_pos", f"{a}_pos"],
                                      "of_points": [_point_fields(frames[kb]), _point_fields(frames[ka])]}))
    return out + _joint_candidates(scene, joints, *own)


# ---------------------------------------------------------------------------------------
# matching
# ---------------------------------------------------------------------------------------

def _errors(data: np.ndarray, cands: Sequence[Candidate]) -> np.ndarray:
    """Max |data - candidate| of each candidate (up to sign per row for ``signless`` ones)."""
    vals = np.stack([c.values for c in cands])
    err = np.abs(vals - data[None])
    signless = np.array([c.signless for c in cands])
    if signless.any():
        flipped = np.abs(-vals - data[None]).max(axis=2)
        rows = np.where(signless[:, None], np.minimum(err.max(axis=2), flipped), err.max(axis=2))
    else:
        rows = err.max(axis=2)
    slack = np.stack([np.zeros(len(data)) if c.slack is None else c.slack for c in cands])
    canonical = np.array([c.signless and c.width == 4 for c in cands])
    if canonical.any():  # a w >= 0 sensor cannot have written rows whose w is negative
        negative = (data[None, :, 3] < -(MATCH_TOL + slack)).any(axis=1)
        rows = np.where((canonical & negative)[:, None], np.inf, rows)
    rows = np.maximum(rows - slack, 0.0)
    return np.where(np.isfinite(rows), rows, np.inf).max(axis=1)


class _Matcher:
    """Tiles a ``(T, D)`` array with candidates, left to right, backtracking on dead ends."""

    def __init__(self, key: str, data: np.ndarray, candidates: Sequence[Candidate], tol: float):
        self.key, self.data, self.tol = key, data, tol
        self.by_width = {w: [c for c in candidates if c.width == w] for w in _WIDTHS}
        self.memo: dict[int, list | None] = {}
        self.furthest = 0

    def at(self, start: int, width: int) -> tuple[list[Candidate], list[tuple[float, Candidate]]]:
        """Candidates matching columns ``[start, start + width)``, and the nearest ones."""
        cands = self.by_width[width]
        if not cands or start + width > self.data.shape[1]:
            return [], []
        err = _errors(self.data[:, start:start + width], cands)
        order = np.argsort(err, kind="stable")
        hits = [cands[i] for i in order if err[i] <= self.tol]
        return hits, [(float(err[i]), cands[i]) for i in order[:_NEAREST]]

    def tile(self, start: int) -> list | None:
        if start == self.data.shape[1]:
            return []
        if start in self.memo:
            return self.memo[start]
        self.furthest = max(self.furthest, start)
        result = None
        for w in _WIDTHS:
            hits, _ = self.at(start, w)
            if not hits:
                continue
            rest = self.tile(start + w)
            if rest is not None:
                result = [(start, start + w, hits)] + rest
                break
        self.memo[start] = result
        return result

    def unmatched_error(self) -> MirrorgenError:
        s = self.furthest
        near = []
        for w in _WIDTHS:
            near += self.at(s, w)[1]
        near = sorted(near, key=lambda t: t[0])[:_NEAREST]
        text = "; ".join(f"{c.label} [{s}:{s + c.width}] off by {e:.2g}" for e, c in near) or "none"
        return MirrorgenError(f"columns from {s} on ({self.data.shape[1]} in all) match no quantity of the scene "
                              f"(nearest candidates: {text})", key=self.key,
                              hint=f"pass --rule {self.key}=ROLE or --drop {self.key}, or --object-layout FILE.json "
                                   "for obs/object")


def _bodies(c: Candidate) -> set[str]:
    return {b for b in (c.fields.get("body"), c.fields.get("ref_body")) if b}


def _stem(body: str) -> str:
    for tail in ("_root", "_main"):
        body = body[: -len(tail)] if body.endswith(tail) else body
    return body


def _score(key: str, c: Candidate, previous: Candidate | None, lagged: bool) -> int:
    """How well ``c`` fits robosuite's grouping of an object's observables: named after the body the
    key names, of the slice before's body; ``lagged`` (see :func:`_preferred`): of its own frame
    body first, a quantity of one frame before one between two."""
    named = any(_stem(b) in key for b in _bodies(c))
    near = previous is not None and bool(_bodies(c) & _bodies(previous))
    if not lagged:
        return 2 * named + near
    same = previous is not None and c.fields.get("body") is not None \
        and c.fields.get("body") == previous.fields.get("body")
    return 4 * named + 2 * same + near + (c.fields.get("ref_body") is None)


def _preferred(key: str, hits: list[Candidate], previous: Candidate | None, lagged: bool = False) -> list[Candidate]:
    """Hits that mirror alike are one thing; name it after the body the key names, else the body
    of the slice before (robosuite groups an object's observables), else the first. ``lagged``
    hits the rows cannot tell apart (:func:`_closest`) are told by that grouping alone."""
    return sorted(hits, key=lambda c: _score(key, c, previous, lagged), reverse=True)


def _mirror_apart(first: Candidate, other: Candidate, tol: float) -> bool:
    """Whether two candidates' twins differ by more than ``tol`` anywhere (element by element, up to
    sign for ``signless`` ones; unknown, NaN, values ignored), beyond lagged rows' timing."""
    diff = np.abs(other.twin - first.twin)
    if other.signless or first.signless:
        diff = np.minimum(diff, np.abs(other.twin + first.twin))
    slack = [c.twin_slack for c in (first, other) if c.twin_slack is not None]
    if slack:  # lagged observations: twins closer than their rows' timing cannot be told apart
        diff = np.maximum(np.fmax.reduce(diff, axis=1) - np.maximum.reduce(slack), 0.0)
    return bool(np.nanmax(diff, initial=0.0) > tol)


def _closest(data: np.ndarray, hits: list[Candidate]) -> Candidate | None:
    """Of lagged hits, the one the rows tell apart from every hit that mirrors apart from it: on the
    rows where two hits differ by more than both their slacks, its error is the smaller on each.
    None when the rows cannot tell (a body resting on another chatters within a physics step by
    more than the two differ): then the grouping of the observables decides (:func:`_preferred`)."""
    if not any(c.slack is not None for c in hits):
        return None
    errs = [_row_change(data, c.values, c.signless) for c in hits]

    def beats(i: int, j: int) -> bool:
        apart = _row_change(hits[i].values, hits[j].values, hits[i].signless or hits[j].signless)
        rows = apart > 2.0 * np.maximum(hits[i].slack, hits[j].slack)
        return bool(rows.any()) and bool((errs[i][rows] < errs[j][rows]).all())

    for i, c in enumerate(hits):
        rivals = [j for j, o in enumerate(hits) if j != i and _mirror_apart(c, o, MATCH_TOL)]
        if rivals and all(beats(i, j) for j in rivals):
            return c
    return None


def _pick(key: str, start: int, stop: int, hits: list[Candidate], tol: float,
          previous: Candidate | None = None, tie_break=None, data: np.ndarray | None = None) -> Candidate:
    """The one candidate of a slice: the one ``tie_break(start, stop, hits)`` names, else (lagged
    rows, ``data`` the slice's) the clearly closest, else the preferred one; an error when matching
    ones differ in the twin."""
    chosen = tie_break(start, stop, hits) if tie_break is not None else None
    if chosen is None and data is not None:
        chosen = _closest(data, hits)
    if chosen is not None:
        return chosen
    lagged = any(c.slack is not None for c in hits)
    hits = _preferred(key, hits, previous, lagged)
    first = hits[0]
    for other in hits[1:]:
        if lagged and _score(key, other, previous, True) < _score(key, first, previous, True):
            continue  # the rows cannot tell them apart, the grouping can
        if _mirror_apart(first, other, tol):
            raise MirrorgenError(f"slice [{start}:{stop}] matches {first.label} and {other.label}, which mirror "
                                 "differently", key=key,
                                 hint=f"pass --object-layout FILE.json, --rule {key}=ROLE or --drop {key}")
    return first


def match_columns(key: str, data, candidates: Sequence[Candidate], tol: float = MATCH_TOL,
                  tie_break=None) -> list[tuple[int, int, Candidate]]:
    """``(start, stop, candidate)`` tiling the columns of ``data`` ``(T, D)``; raises naming the key,
    the slice and the candidates when a slice matches nothing or matches things that mirror apart
    (unless ``tie_break(start, stop, hits)`` returns the one it is, :func:`derive_layout`)."""
    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] == 0:
        raise MirrorgenError(f"expected a (T, D) array to identify, got shape {x.shape}", key=key)
    m = _Matcher(key, x, candidates, tol)
    tiles = m.tile(0)
    if tiles is None:
        raise m.unmatched_error()
    out, prev = [], None
    for a, b, hits in tiles:
        prev = _pick(key, a, b, hits, tol, prev, tie_break, x[:, a:b])
        out.append((a, b, prev))
    return out


def derive_layout(key: str, data, candidates: Sequence[Candidate], env_name: str,
                  reference: ObjectLayout | None = None) -> ObjectLayout:
    """The layout of ``key``'s columns (see :func:`match_columns`), each named after what it is.

    ``reference`` (the shipped table's layout of the env) settles a slice that several
    quantities match in this demo: the one of the reference's body, kind and precision for
    those columns. Two may mirror differently (ToolHang's stand, never turned, has the table's
    orientation), or only in their sign (a body's ``xquat`` and its ``mat2quat``, ``w >= 0``,
    agree while it stays near its start)."""
    comps, seen = [], set()
    tie_break = None if reference is None else (lambda a, b, hits: _as_in(reference, a, b, hits))
    for a, b, c in match_columns(key, data, candidates, tie_break=tie_break):
        d = dict(c.fields, start=a, stop=b)
        name, n = d["name"], 2
        while d["name"] in seen:
            d["name"], n = f"{name}_{n}", n + 1
        seen.add(d["name"])
        d["derived_from"] = c.label
        comps.append(d)
    lay = layout_from_dict(env_name, {"components": comps}, source=f"derived from {key}, model_file and states",
                           verified_in_sim=False)
    return lay


def _as_in(reference: ObjectLayout, start: int, stop: int, hits: list[Candidate]) -> Candidate | None:
    """The hit that is what ``reference`` has at columns ``[start, stop)``: the same kind and
    body (its precision preferred); None when the reference has no such component or it names
    none of the hits."""
    comp = next((c for c in reference.components if c.start == start and c.stop == stop), None)
    if comp is None:
        return None
    same = [h for h in hits if h.fields.get("kind") == comp.kind and h.fields.get("body") == comp.body]
    same.sort(key=lambda h: h.fields.get("precision", "float64") != comp.precision)
    return same[0] if same else None


def fixed_body_normals(scene: SceneModel) -> dict[str, np.ndarray]:
    """Body-frame mirror normals of the scene's fixed bodies, as their mirrored ``model_file``
    uses them (:func:`mirrorgen.scene.states.mirror_model_xml`); bodies symmetric in place map
    onto themselves, ``m = R^T n``."""
    n, out = scene.plane.normal, {}
    for b in scene.fixed_bodies:
        if not b.chiral:
            out[b.body] = np.asarray(choose_axis(b.preferred_axes, quat_wxyz_to_matrix(b.quat_wxyz).T @ n), float)
    m = scene.model
    for name in scene.symmetric_bodies:
        bid = mujoco.mj_name2id(m, _B, name)
        if bid > 0:
            out[name] = quat_wxyz_to_matrix(m.body_quat[bid]).T @ n
    return out
