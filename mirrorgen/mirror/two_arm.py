"""The twin of a two-arm demo's low-dim data (robosuite's TwoArmLift, TwoArmTransport, TwoArmHandover
and TwoArmPegInHole, two Pandas, ``single-arm-opposed``), from its MuJoCo states and
:class:`mirrorgen.scene.two_arm.TwoArmScene`.

The twin's robot ``i`` is the reflection of the source's robot ``j = scene.robot_partner[i]``
(``j = 1 - i`` when the plane exchanges the arms), so each ``robot{i}_*`` key of the twin is the
single-arm rule applied to the source's ``robot{j}_*``:

* ``eef_pos``: ``P p``; ``eef_quat`` (hand body, xyzw): ``(n, 0) ⊗ q ⊗ (m, 0)`` with the hand's
  flip ``C = I - 2 m m^T = R_j^T S R_i`` read at the reference configuration, its sign the one
  MuJoCo's forward kinematics gives for the twin's own state (a sensor reads ``xquat``). The
  mirror itself is checked on the states, not on the observation: the twin's hand in the twin's
  states must be the reflection of the partner's hand in the source's states
  (:data:`HAND_MIRROR_ATOL`). The observation may be off its own state's hand (robosuite's
  ``env.step`` samples it within the control step before the state: up to 0.5 deg, 3.8e-3 in the
  components, on fast-moving arms), and the twin's is then off the twin's state by that rotation,
  mirrored: what the twin's sensor reads;
* ``joint_pos`` / ``_cos`` / ``_sin`` / ``_vel``: the joint partners' map ``q_ref + s (q - q_ref)``;
* ``gripper_qpos`` / ``_qvel``: ``sign_k q[partner_k]`` (the Panda's fingers swap; none for arms without a
  gripper, TwoArmPegInHole's);
* ``object``: by the layout derived from the data (:func:`mirrorgen.mirror.layouts.resolve_two_arm_layout`),
  each component by the single-arm rule of its kind (positions reflected, quaternions with the
  object's own symmetry and the sign the twin's state gives, the table's invariant scalars unchanged), except the
  displacements from a grip site: ``gripper{i}_to_X`` is the twin's own difference
  ``P X - P e_j = S (X - e_j)``, which under the exchange is *not* a reflected slice of the
  source's (TwoArmLift's ``gripper{j}_to_handle{j}`` is to the other handle, and Transport's
  source has no ``gripper1_to_lid_handle`` for the twin's ``gripper0_to_lid_handle``);
* ``actions``: each robot's half mirrored by the single-arm OSC rule, the halves exchanged
  (:func:`mirrorgen.geometry.actions.exchange_robot_actions`).

The plane: the image flip's (``exchange``, checked against the camera) when the file has
images, else the arms' shared sagittal plane (:func:`plane_kind_for`). ``mirror`` takes this path
for files :func:`mirrorgen.io.dataset.action_space` reads as two-robot
(:class:`mirrorgen.mirror.builder.TwinBuilder`).
"""
from __future__ import annotations

import mujoco
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.actions import exchange_robot_actions, mirror_osc_pose_delta
from mirrorgen.geometry.joints import mirror_joint_cos_sin, mirror_joint_positions, mirror_joint_velocities
from mirrorgen.geometry.poses import mirror_pos_quat_xyzw
from mirrorgen.geometry.reflection import reflection_normal
from mirrorgen.geometry.rotations import matrix_to_quat_xyzw_mat2quat, quat_xyzw_signs_like
from mirrorgen.mirror.frames import camera_check
from mirrorgen.mirror.rules import HALF_TURN_W
from mirrorgen.scene.object_state import mirror_object_obs, sensor_quat_bodies
from mirrorgen.scene.states import body_quats_xyzw, frame_rotations, free_object_normals
from mirrorgen.scene.two_arm import TwoArmScene

__all__ = ["TWO_ARM_ROLE", "ROBOT_SUFFIXES", "hand_normals", "object_normals", "mirror_two_arm_object",
           "mirror_two_arm_lowdim", "mirror_two_arm_actions", "two_arm_role", "plane_kind_for", "mirror_two_arm_demo",
           "two_arm_scene"]


def _hand(i: int) -> str:
    return f"robot{i}_right_hand"


def hand_normals(scene: TwoArmScene) -> dict[int, np.ndarray]:
    """Twin robot ``i`` -> the normal ``m`` (source hand frame) of ``C = R_j^T S R_i``, the hand
    flip at the reference configuration; refused unless ``C`` is a reflection ``I - 2 m m^T``."""
    m, d = scene.model, mujoco.MjData(scene.model)
    d.qpos[:] = m.qpos0
    for a in scene.arms:
        d.qpos[[j.qpos_adr for j in a.arm_joints]] = a.q_ref
    mujoco.mj_kinematics(m, d)
    out = {}
    for i in (0, 1):
        j = scene.robot_partner[i]
        rot = [d.xmat[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, _hand(k))].reshape(3, 3) for k in (i, j)]
        n = reflection_normal(rot[1].T @ scene.plane.linear @ rot[0])
        if n is None:
            raise MirrorgenError(f"the hand flip of robot{i} is not a reflection at the reference configuration",
                                 key="model_file")
        out[i] = n
    return out


#: |reflection of the source's hand - the twin's hand| allowed, both MuJoCo's float64 forward
#: kinematics of the states (xyzw components): the joint map carries the hand to ``S R C`` at every
#: configuration, not only at the reference one where ``C`` is read. Measured 1.2e-15 on robosuite's
#: Pandas (TwoArmLift, TwoArmTransport, TwoArmHandover, TwoArmPegInHole, both planes); a joint paired
#: with an axis off its reflection (``TwoArmScene.from_xml``'s ``axis_atol`` lets 1e-3 through) shows
#: here as that error times the joint's travel. Equal to the tests' sensor tolerance of float64 keys.
HAND_MIRROR_ATOL = 1e-9
#: the most an observed hand may be from the hand of its own state and still take its sign from it:
#: robosuite's ``env.step`` samples observations up to a control step (0.05 s) before the state it
#: leaves (each observable's timer), in which a Panda hand turns at most ~0.83 rad (its joints' speed
#: limits, 2.175-2.61 rad/s, summed; fast two-arm motions measure up to 0.5 deg); a quaternion 90 deg
#: (|dot| 0.707) from its state's hand is no observation of it, and the state gives it no sign
HAND_LAG_MAX_DEG = 90.0


def _check_hand_mirror(fk_twin: np.ndarray, fk_source: np.ndarray, scene: TwoArmScene, m: np.ndarray,
                       i: int) -> None:
    """The twin's robot ``i`` hand in the twin's states against the reflection of its partner's hand
    in the source's states (both forward kinematics), within :data:`HAND_MIRROR_ATOL`."""
    j = scene.robot_partner[i]
    want = quat_xyzw_signs_like(mirror_pos_quat_xyzw(np.zeros((len(fk_source), 3)), fk_source, scene.plane, m)[1],
                                fk_twin)
    err = np.max(np.abs(want - fk_twin), axis=-1) if len(fk_twin) else np.zeros(0)
    if err.size and float(err.max()) > HAND_MIRROR_ATOL:
        t = int(np.argmax(err))
        raise MirrorgenError(f"at row {t} the twin's robot{i} hand is {err[t]:.2e} off the reflection of the "
                             f"source's robot{j} hand (xyzw {np.round(fk_twin[t], 6).tolist()} in the twin's state, "
                             f"{np.round(want[t], 6).tolist()} reflected from the source's): its joint map does not "
                             "mirror the hand away from the reference configuration", key=f"robot{i}_eef_quat")


def _eef_quat(q_src: np.ndarray, fk_twin: np.ndarray, scene: TwoArmScene, m: np.ndarray, key: str) -> np.ndarray:
    """The formula's quaternion with the sign of the twin's forward kinematics (a sensor reads
    ``xquat``). The observation may be off its own state's hand (robosuite's ``env.step`` samples
    it within the control step before the state); the twin's is off the twin's state's hand by the
    same rotation, mirrored, which is what the twin's sensor reads at that instant. ``fk_twin`` may
    have one row fewer (``next_obs``: the state after the last action is not stored): that row keeps
    the sign continuous with the row before, as the sensor's is."""
    formula = mirror_pos_quat_xyzw(np.zeros((len(q_src), 3)), q_src, scene.plane, m)[1]
    n = len(fk_twin)
    out = quat_xyzw_signs_like(formula, _rows_of(fk_twin, len(formula)))
    dot = np.abs(np.sum(out[:n] * fk_twin, axis=-1)) / np.linalg.norm(out[:n], axis=-1)
    if n and float(dot.min()) < np.cos(np.radians(HAND_LAG_MAX_DEG) / 2.0):
        t = int(np.argmin(dot))
        raise MirrorgenError(f"at row {t} the observed hand is {np.degrees(2 * np.arccos(min(dot[t], 1.0))):.1f} deg "
                             f"from the hand of its own state (xyzw {np.round(out[t], 6).tolist()} mirrored, "
                             f"{np.round(fk_twin[t], 6).tolist()} in the twin's state; at most "
                             f"{HAND_LAG_MAX_DEG:g} deg): the state gives it no sign", key=key)
    return out


def _check_same_order(twin: tuple[str, ...], source: tuple[str, ...], by_name: dict) -> None:
    """The twin arm's joint k is the reflection of the source arm's joint k (the joint map's
    columns line up); refused otherwise."""
    got = tuple(by_name[n].source for n in twin)
    if got != tuple(source):
        raise MirrorgenError(f"arm joints {', '.join(twin)} pair with {', '.join(got)}, not with the other arm's "
                             "joints in order", key="model_file")


def _gripper_map(twin: tuple[str, ...], source: tuple[str, ...], by_name: dict) -> tuple[list[int], np.ndarray]:
    """Columns of the source gripper's ``gripper_qpos`` each twin finger comes from, and signs."""
    return ([source.index(by_name[n].source) for n in twin],
            np.array([by_name[n].sign for n in twin], dtype=np.float64))


def _robot_keys(obs: dict, scene: TwoArmScene, fk: dict, normals: dict) -> dict[str, np.ndarray]:
    out = {}
    by_name = {p.name: p for p in scene.partners}
    for i in (0, 1):
        j, arm = scene.robot_partner[i], scene.arms[i]
        s = np.array([by_name[a.name].sign for a in arm.arm_joints])
        q_ref = np.asarray(arm.q_ref)
        _check_same_order(arm.arm_joint_names, scene.arms[j].arm_joint_names, by_name)
        if not np.array_equal(q_ref, scene.arms[j].q_ref):
            raise MirrorgenError(f"robot{i} and robot{j} have different reference configurations", key="model_file")
        names = [a.gripper.names if a.gripper is not None else () for a in (arm, scene.arms[j])]  # None: no gripper
        g_idx, g_sign = _gripper_map(*names, by_name)
        src = {k[len(f"robot{j}_"):]: v for k, v in obs.items() if k.startswith(f"robot{j}_")}
        rules = {
            "eef_pos": lambda x: scene.plane.reflect_points(x),
            "eef_quat": lambda x: _eef_quat(x, fk[_hand(i)], scene, normals[i], f"robot{i}_eef_quat"),
            "joint_pos": lambda x: mirror_joint_positions(x, q_ref, s),
            "joint_vel": lambda x: mirror_joint_velocities(x, s),
            "gripper_qpos": lambda x: x[..., g_idx] * g_sign,
            "gripper_qvel": lambda x: x[..., g_idx] * g_sign,
        }
        for suffix, x in src.items():
            if suffix in rules:
                out[f"robot{i}_{suffix}"] = rules[suffix](np.asarray(x, dtype=np.float64))
            elif suffix not in ("joint_pos_cos", "joint_pos_sin"):
                raise MirrorgenError(f"no two-arm rule for robot{j}_{suffix}", key=f"robot{j}_{suffix}")
        if f"robot{j}_joint_pos_cos" in obs:
            out[f"robot{i}_joint_pos_cos"], out[f"robot{i}_joint_pos_sin"] = mirror_joint_cos_sin(
                obs[f"robot{j}_joint_pos_cos"], obs[f"robot{j}_joint_pos_sin"], q_ref, s)
    return out


def object_normals(scene: TwoArmScene, source_states: np.ndarray) -> dict[str, np.ndarray]:
    """Each free object's body-frame symmetry normal for this demo, the one
    :meth:`TwoArmScene.mirror_states` uses (picked at the first state), and each held body's, the
    flip its robot's joint map gives it (:class:`~mirrorgen.scene.two_arm.HeldBody`)."""
    x0 = np.asarray(source_states, dtype=np.float64)[:1]
    free = {o.body: np.asarray(free_object_normals(o, x0[:, 1 + o.qpos_adr + 3:1 + o.qpos_adr + 7],
                                                   scene.plane.normal, "first", None)[0])
            for o in scene.free_objects}
    return {**free, **{h.body: np.asarray(h.normal) for h in scene.held}}


def _rows_of(fk: np.ndarray, n: int) -> np.ndarray:
    """``fk`` (one row per twin state) with NaN rows up to ``n`` (``next_obs``: the state after the
    last action is not stored; :func:`mirror_object_obs` continues the sign of the row before)."""
    return np.concatenate([fk, np.full((n - len(fk),) + fk.shape[1:], np.nan)]) if len(fk) < n else fk


def _grip_displacement(c, x: np.ndarray, obs: dict, scene: TwoArmScene) -> np.ndarray | None:
    """A displacement from robot i's grip site (``of`` names ``robot{i}_eef_pos``): the twin's own,
    ``P a - P e_j`` with ``j`` the partner of i, ``= S (d + e_i - e_j)`` for ``d = a - e_i`` (the
    sign flipped for ``e_i - a``); None for other components."""
    robots = [k for k, term in enumerate(c.of) if term[:5] == "robot" and term.endswith("_eef_pos")]
    if c.kind != "world_displacement" or len(robots) != 1:
        return None
    at, i = robots[0], int(c.of[robots[0]][5])
    j = scene.robot_partner[i]
    missing = [k for k in (f"robot{i}_eef_pos", f"robot{j}_eef_pos") if k not in obs]
    if missing:
        raise MirrorgenError(f"{c.name} is a displacement from robot{i}'s grip site: its twin needs "
                             f"{' and '.join(missing)}", key="object")
    shift = np.asarray(obs[f"robot{i}_eef_pos"], np.float64) - np.asarray(obs[f"robot{j}_eef_pos"], np.float64)
    return scene.plane.reflect_vectors(x[:, c.slice] + (shift if at == 1 else -shift))


def _half_turns(out: np.ndarray, layout, scene: TwoArmScene, twin_states: np.ndarray) -> np.ndarray:
    """Half turns of float32 quaternions (``|w| <=`` :data:`HALF_TURN_W`) read from the twin's own
    states with robosuite's ``mat2quat`` (its float32 rounding decides their sign)."""
    for c in layout.components:
        if c.kind != "world_quat" or c.precision != "float32" or not c.frame:
            continue
        rows = [t for t in np.flatnonzero(np.abs(out[:, c.stop - 1]) <= HALF_TURN_W) if t < len(twin_states)]
        if rows:
            out[rows, c.slice] = matrix_to_quat_xyzw_mat2quat(frame_rotations(scene.twin_model, twin_states[rows],
                                                                              [c.frame])[0])
    return out


def mirror_two_arm_object(x: np.ndarray, obs: dict, layout, scene: TwoArmScene, normals: dict,
                          twin_states: np.ndarray) -> np.ndarray:
    """``obs/object`` rows ``(T, D)`` of the twin by ``layout`` (:func:`mirrorgen.mirror.layouts.resolve_two_arm_layout`):
    each component by the single-arm rule of its kind (:func:`mirrorgen.scene.object_state.mirror_object_obs`;
    ``normals``: :func:`object_normals`), ``xquat`` signs as the twin's states give them, and each
    displacement from a grip site the twin's own (:func:`_grip_displacement`): under the exchange,
    ``gripper0_to_lid_handle`` is no reflected slice of the source's. ``obs``: the demo's robot keys."""
    x = np.asarray(x, dtype=np.float64)
    bodies = sensor_quat_bodies(layout)
    fk = (body_quats_xyzw(twin_states, scene.arms[0], sorted(set(bodies.values())), model=scene.twin_model)
          if bodies else {})
    refs = {name: _rows_of(fk[body], len(x)) for name, body in bodies.items()}
    out = mirror_object_obs(x, layout, scene.plane, object_normals=normals, sensor_quats_xyzw=refs)
    for c in layout.components:
        own = _grip_displacement(c, x, obs, scene)
        if own is not None:
            out[:, c.slice] = own
    return _half_turns(out, layout, scene, np.asarray(twin_states, dtype=np.float64))


def _hand_quats(scene: TwoArmScene, twin_states: np.ndarray, source_states: np.ndarray | None,
                normals: dict[int, np.ndarray]) -> dict[str, np.ndarray]:
    """Both hands' ``xquat`` (xyzw) in the twin's states, each checked against the reflection of
    its partner's in the source's states (:func:`_check_hand_mirror`). ``source_states`` default:
    the twin's mirrored back (the joint map is an involution; the hands depend on no object)."""
    if source_states is None:
        source_states = scene.mirror_states(twin_states)
    hands = [_hand(0), _hand(1)]
    fk = body_quats_xyzw(twin_states, scene.arms[0], hands, model=scene.twin_model)
    src = body_quats_xyzw(np.asarray(source_states, dtype=np.float64), scene.arms[0], hands, model=scene.model)
    for i in (0, 1):
        _check_hand_mirror(fk[_hand(i)], src[_hand(scene.robot_partner[i])], scene, normals[i], i)
    return fk


def mirror_two_arm_lowdim(obs: dict[str, np.ndarray], twin_states: np.ndarray, scene: TwoArmScene,
                          layout, normals: dict, source_states: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The twin's low-dim observations (keys without ``obs/``: ``robot0_eef_pos``, ...,
    ``object``), each row observed at the matching row of ``twin_states`` (the twin's MuJoCo
    states: :meth:`TwoArmScene.mirror_states` of the source's ``source_states``; for ``next_obs``,
    ``states[1:]``, one row fewer). ``layout``: ``obs/object``'s; ``normals``: :func:`object_normals`."""
    twin_states = np.asarray(twin_states, dtype=np.float64)
    hands = hand_normals(scene)
    out = _robot_keys(obs, scene, _hand_quats(scene, twin_states, source_states, hands), hands)
    for key, x in obs.items():
        if key == "object":
            out[key] = mirror_two_arm_object(x, obs, layout, scene, normals, twin_states)
        elif key not in out and not key.startswith(("robot0_", "robot1_")):
            raise MirrorgenError(f"no two-arm rule for {key}", key=key)
    return out


def mirror_two_arm_actions(actions, scene: TwoArmScene) -> np.ndarray:
    """OSC_POSE delta actions of both robots: each half by the single-arm rule, exchanged as the
    plane exchanges the robots."""
    S = scene.plane.linear
    return exchange_robot_actions(actions, scene.robot_partner, lambda h: mirror_osc_pose_delta(h, S))


# ---------------------------------------------------------------------------------------
# One demo of a file (mirror's two-arm path, mirrorgen.mirror.builder)
# ---------------------------------------------------------------------------------------

#: the role every key of a two-arm demo that this module mirrors gets in the plan
TWO_ARM_ROLE = "two_arm"
#: the robot keys robomimic stores for each robot of a two-arm task
ROBOT_SUFFIXES = ("eef_pos", "eef_quat", "joint_pos", "joint_pos_cos", "joint_pos_sin", "joint_vel",
                  "gripper_qpos", "gripper_qvel")


def two_arm_role(path: str) -> str | None:
    """``two_arm`` for the keys :func:`mirror_two_arm_demo` mirrors, ``unchanged`` for rewards and
    dones, None for a key it has no rule for."""
    if path in ("actions", "states"):
        return TWO_ARM_ROLE
    if path in ("rewards", "dones"):
        return "unchanged"
    head, _, key = path.partition("/")
    if head not in ("obs", "next_obs"):
        return None
    if key == "object" or key.endswith("_image"):
        return TWO_ARM_ROLE
    if key[:7] in ("robot0_", "robot1_") and key[7:] in ROBOT_SUFFIXES:
        return TWO_ARM_ROLE
    return None


def plane_kind_for(paths) -> str:
    """The plane a file is mirrored across: the image flip's (``exchange``) when it has images,
    else the arms' shared sagittal plane."""
    return "exchange" if any(p.endswith("_image") for p in paths) else "sagittal"


def _image(key: str, arrays: dict, prefix: str, scene: TwoArmScene, flip) -> np.ndarray:
    """The twin's image of a camera: its partner camera's (:attr:`TwoArmScene.camera_partners`:
    itself for agentview, the other robot's eye-in-hand camera under the exchange), flipped; a
    camera without one is refused (its flipped image is the view of no camera of the twin's scene)."""
    name = key[len(prefix):-len("_image")]
    partners = dict(scene.camera_partners)
    if partners.get(name) is None:
        why = "is not in model_file" if name not in partners else "has no mirror partner across the plane"
        raise MirrorgenError(f"camera {name!r} {why}: no camera of the twin's scene sees its flipped image",
                             key=key, hint=f"--drop {key} (and its next_obs/ twin); `mirrorgen validate --replay "
                                           "--render` then renders it in the twin's scene")
    source = f"{prefix}{partners[name]}_image"
    if source not in arrays:
        raise MirrorgenError(f"{key}'s twin needs {source}", key=source)
    return flip(arrays[source])


def mirror_two_arm_demo(arrays: dict[str, np.ndarray], scene: TwoArmScene, flip, layout=None) -> dict[str, np.ndarray]:
    """The twin of one demo's arrays (HDF5 paths in the demo group -> values, every key of role
    ``two_arm`` or ``unchanged``): states, OSC_POSE delta actions, ``obs/`` and ``next_obs/``
    low-dim keys and images (``flip``: the image rule's width flip); ``layout``: ``obs/object``'s."""
    if "states" not in arrays:
        raise MirrorgenError("two-arm demos need their states (the twin's quaternion signs and objects)",
                             key="states")
    states = np.asarray(arrays["states"], dtype=np.float64)
    twin_states = scene.mirror_states(states)
    normals = object_normals(scene, states)
    out = {"states": twin_states}
    for prefix, rows, source_rows in (("obs/", twin_states, states), ("next_obs/", twin_states[1:], states[1:])):
        low = {k[len(prefix):]: np.asarray(v) for k, v in arrays.items()
               if k.startswith(prefix) and not k.endswith("_image")}
        if low:
            if "object" in low and layout is None:
                raise MirrorgenError("no layout for obs/object", key=prefix + "object")
            try:
                twin = mirror_two_arm_lowdim(low, rows, scene, layout, normals, source_rows)
            except MirrorgenError as exc:
                raise exc.at(key=prefix + (exc.key or "")) from None
            out.update({prefix + k: v for k, v in twin.items()})
        for k in arrays:
            if k.startswith(prefix) and k.endswith("_image"):
                out[k] = _image(k, arrays, prefix, scene, flip)
    for k, v in arrays.items():
        if k == "actions":
            out[k] = mirror_two_arm_actions(v, scene)
        elif k not in out:
            out[k] = np.array(v)
    return out


def two_arm_scene(xml: str, kind: str, camera: str) -> tuple[TwoArmScene, dict]:
    """The file's :class:`TwoArmScene` across the plane ``kind`` and ``camera``'s check against it
    (:func:`mirrorgen.mirror.frames.camera_check`). The exchange plane must be the image flip's."""
    scene = TwoArmScene.from_xml(xml, plane=kind)
    m, d = scene.model, mujoco.MjData(scene.model)
    d.qpos[:] = m.qpos0
    for a in scene.arms:
        d.qpos[[j.qpos_adr for j in a.arm_joints]] = a.q_ref
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_camlight(m, d)
    check = camera_check(scene.arms[0], d, scene.plane, camera)
    if kind == "exchange" and check.get("status") != "agrees":
        raise MirrorgenError(f"the images' flip is not the plane exchanging the arms: camera {camera!r} "
                             f"{check.get('status')} ({check.get('angle_deg')} deg, {check.get('distance_mm')} mm)",
                             key="model_file", hint="--camera names the camera whose flip the twin follows")
    return scene, check
