"""The twin of a two-arm demo's low-dim data (phase 1: robosuite TwoArmLift, two Pandas,
``single-arm-opposed``), from its MuJoCo states and :class:`mirrorgen.scene.two_arm.TwoArmScene`.

The twin's robot ``i`` is the reflection of the source's robot ``j = scene.robot_partner[i]``
(``j = 1 - i`` when the plane exchanges the arms), so each ``robot{i}_*`` key of the twin is the
single-arm rule applied to the source's ``robot{j}_*``:

* ``eef_pos``: ``P p``; ``eef_quat`` (hand body, xyzw): ``(n, 0) ⊗ q ⊗ (m, 0)`` with the hand's
  flip ``C = I - 2 m m^T = R_j^T S R_i`` read at the reference configuration, its sign the one
  MuJoCo's forward kinematics gives for the twin's own state (a sensor reads ``xquat``);
* ``joint_pos`` / ``_cos`` / ``_sin`` / ``_vel``: the joint partners' map ``q_ref + s (q - q_ref)``;
* ``gripper_qpos`` / ``_qvel``: ``sign_k q[partner_k]`` (the Panda's fingers swap);
* ``object`` (TwoArmLift's ``object-state``): ``pot_pos`` reflected, ``pot_quat`` as the twin's
  state holds it, ``handle{k}_xpos`` reflected (the pot's symmetry keeps each handle's colour),
  ``gripper{i}_to_handle{i}`` the twin's own difference ``P h_i - P e_j = S (h_i - e_j)``: under
  the exchange it is *not* a reflected slice of the source's (``gripper{j}_to_handle{j}`` is to the
  other handle);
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
from mirrorgen.mirror.frames import camera_check
from mirrorgen.scene.states import body_quats_xyzw, free_object_normals, mirror_quat_conjugate_wxyz
from mirrorgen.scene.two_arm import TwoArmScene

__all__ = ["TWO_ARM_LIFT_OBJECT", "TWO_ARM_ROLE", "ROBOT_SUFFIXES", "hand_normals", "pot_normal", "mirror_two_arm_lowdim",
           "mirror_two_arm_actions", "two_arm_role", "plane_kind_for", "mirror_two_arm_demo", "two_arm_scene"]

#: TwoArmLift's ``object-state``: (name, width) in robosuite 1.4.1's order
TWO_ARM_LIFT_OBJECT = (("pot_pos", 3), ("pot_quat", 4), ("handle0_xpos", 3), ("handle1_xpos", 3),
                       ("gripper0_to_handle0", 3), ("gripper1_to_handle1", 3))
_POT = "pot_root"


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
        c = rot[1].T @ scene.plane.linear @ rot[0]
        w, v = np.linalg.eigh((c + c.T) / 2.0)
        n = v[:, 0]
        if w[0] > -1 + 1e-9 or np.max(np.abs(c - (np.eye(3) - 2 * np.outer(n, n)))) > 1e-9:
            raise MirrorgenError(f"the hand flip of robot{i} is not a reflection at the reference configuration",
                                 key="model_file")
        out[i] = n
    return out


def _eef_quat(q_src: np.ndarray, fk_twin: np.ndarray, scene: TwoArmScene, m: np.ndarray, key: str) -> np.ndarray:
    """The formula's quaternion with the sign of the twin's forward kinematics, checked against it.
    ``fk_twin`` may have one row fewer (``next_obs``: the state after the last action is not
    stored): that row keeps the sign continuous with the row before, as the sensor's is."""
    formula = mirror_pos_quat_xyzw(np.zeros((len(q_src), 3)), q_src, scene.plane, m)[1]
    n = len(fk_twin)
    sign = np.where(np.sum(formula[:n] * fk_twin, axis=-1) < 0.0, -1.0, 1.0)
    out = formula.copy()
    out[:n] *= sign[:, None]
    if len(out) > n > 0 and float(out[n] @ out[n - 1]) < 0.0:
        out[n] = -out[n]
    err = float(np.max(np.abs(out[:n] - fk_twin))) if n else 0.0
    if err > 1e-6:
        raise MirrorgenError(f"the twin's hand is {err:.2e} off the reflection of its partner's", key=key)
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
        g_idx, g_sign = _gripper_map(arm.gripper.names, scene.arms[j].gripper.names, by_name)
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


def _object(x: np.ndarray, obs: dict, scene: TwoArmScene, pot_normal: np.ndarray) -> np.ndarray:
    """TwoArmLift's ``object`` vector of the twin; ``pot_quat`` is what its mirrored state holds
    (a free joint's quaternion is what its body's ``xquat`` reads, normalised): ``(n, 0) ⊗ q ⊗ (m, 0)``
    with the pot's symmetry normal ``m``, or the conjugate rule ``(w, -S v)`` when ``m = n``."""
    if x.shape[-1] != sum(w for _, w in TWO_ARM_LIFT_OBJECT):
        raise MirrorgenError(f"object has {x.shape[-1]} columns, TwoArmLift's has "
                             f"{sum(w for _, w in TWO_ARM_LIFT_OBJECT)}", key="object")
    cols, at = {}, 0
    for name, w in TWO_ARM_LIFT_OBJECT:
        cols[name], at = x[:, at:at + w], at + w
    P = scene.plane
    if abs(float(pot_normal @ P.normal)) > 1.0 - 1e-9:  # the conjugate rule S R S, as the state mirror
        pot_quat = np.roll(mirror_quat_conjugate_wxyz(np.roll(cols["pot_quat"], 1, axis=-1), P.normal), -1, axis=-1)
    else:
        pot_quat = mirror_pos_quat_xyzw(np.zeros((len(x), 3)), cols["pot_quat"], P, pot_normal)[1]
    out = {"pot_pos": P.reflect_points(cols["pot_pos"]), "pot_quat": pot_quat,
           "handle0_xpos": P.reflect_points(cols["handle0_xpos"]),
           "handle1_xpos": P.reflect_points(cols["handle1_xpos"])}
    for i in (0, 1):
        j = scene.robot_partner[i]
        e_j = np.asarray(obs[f"robot{j}_eef_pos"], dtype=np.float64)
        out[f"gripper{i}_to_handle{i}"] = P.reflect_vectors(cols[f"handle{i}_xpos"] - e_j)
    return np.concatenate([out[name] for name, _ in TWO_ARM_LIFT_OBJECT], axis=-1)


def pot_normal(scene: TwoArmScene, source_states: np.ndarray) -> np.ndarray:
    """The pot's body-frame symmetry normal for this demo (the one the state mirror uses)."""
    pot = next((o for o in scene.free_objects if o.body == _POT), None)
    if pot is None:
        raise MirrorgenError(f"the scene has no free body {_POT!r} (TwoArmLift's pot)", key="model_file")
    q = np.asarray(source_states, dtype=np.float64)[:1, 1 + pot.qpos_adr + 3:1 + pot.qpos_adr + 7]
    return np.asarray(free_object_normals(pot, q, scene.plane.normal, "first", None)[0])


def mirror_two_arm_lowdim(obs: dict[str, np.ndarray], twin_states: np.ndarray, scene: TwoArmScene,
                          pot_m: np.ndarray) -> dict[str, np.ndarray]:
    """The twin's low-dim observations (keys without ``obs/``: ``robot0_eef_pos``, ...,
    ``object``), each row observed at the matching row of ``twin_states`` (the twin's MuJoCo
    states: :meth:`TwoArmScene.mirror_states` of the source's; for ``next_obs``, ``states[1:]``,
    one row fewer). ``pot_m``: :func:`pot_normal`."""
    twin_states = np.asarray(twin_states, dtype=np.float64)
    fk = body_quats_xyzw(twin_states, scene.arms[0], [_hand(0), _hand(1)], model=scene.model)
    out = _robot_keys(obs, scene, fk, hand_normals(scene))
    for key, x in obs.items():
        if key == "object":
            out[key] = _object(np.asarray(x, dtype=np.float64), obs, scene, pot_m)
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
    """Every camera flipped; an eye-in-hand camera's twin is its partner robot's, flipped."""
    name = key[len(prefix):]
    if name[:7] in ("robot0_", "robot1_") and name.endswith("_eye_in_hand_image"):
        j = scene.robot_partner[int(name[5])]
        name = f"robot{j}_{name[7:]}"
        if prefix + name not in arrays:
            raise MirrorgenError(f"{key}'s twin needs {prefix + name}", key=prefix + name)
    return flip(arrays[prefix + name])


def mirror_two_arm_demo(arrays: dict[str, np.ndarray], scene: TwoArmScene, flip) -> dict[str, np.ndarray]:
    """The twin of one demo's arrays (HDF5 paths in the demo group -> values, every key of role
    ``two_arm`` or ``unchanged``): states, OSC_POSE delta actions, ``obs/`` and ``next_obs/``
    low-dim keys and images (``flip``: the image rule's width flip)."""
    if "states" not in arrays:
        raise MirrorgenError("two-arm demos need their states (the twin's quaternion signs and the pot)",
                             key="states")
    states = np.asarray(arrays["states"], dtype=np.float64)
    twin_states = scene.mirror_states(states)
    m = pot_normal(scene, states)
    out = {"states": twin_states}
    for prefix, rows in (("obs/", twin_states), ("next_obs/", twin_states[1:])):
        low = {k[len(prefix):]: np.asarray(v) for k, v in arrays.items()
               if k.startswith(prefix) and not k.endswith("_image")}
        if low:
            try:
                twin = mirror_two_arm_lowdim(low, rows, scene, m)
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
