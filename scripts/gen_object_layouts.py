#!/usr/bin/env python
"""Generate ``mirrorgen/data/object_layouts.json``: what each slice of ``obs/object`` means.

robomimic stores robosuite's ``object-state`` as ``obs/object``: the concatenation, in the
env's observable order, of every enabled *and* active observable of modality ``"object"``.
This script instantiates robosuite 1.4.1's single-arm manipulation envs (Panda, OSC_POSE,
``use_object_obs=True``), activates observables exactly as robomimic's ``EnvRobosuite`` does
(every name containing ``joint_pos`` or ``eef_vel``; none of them is of modality "object", so
``object-state`` is robosuite's default), resets, and records for each env the ordered
components: name, slice, kind, and the sim body (and frame) each refers to.

The kind of each observable comes from a table of rules below, one per sensor function, written
from reading the sensor code in ``robosuite/environments/manipulation/*.py``. Nothing is taken
on trust: every component is checked numerically against the simulator at the reset state and
at randomly perturbed states (arm joints, free-object poses, hinge angles), and a wrong rule
fails the generation (``LayoutCheckError``). Components whose sensor has no rule are recorded
as kind ``"unknown"`` (and :func:`mirrorgen.object_state.mirror_object_obs` refuses them).

Run:  MUJOCO_GL=egl .venv/bin/python scripts/gen_object_layouts.py [--out FILE] [--check]

``--check`` regenerates in memory and fails if the shipped file differs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import robosuite  # noqa: E402
from robosuite.controllers import load_controller_config  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "mirrorgen" / "data" / "object_layouts.json"
COMMAND = "python scripts/gen_object_layouts.py"
SCHEMA = "mirrorgen.object_layouts/1"
SEED = 1234
N_PERTURBED = 3
TOL = 1e-9          # components read straight from MjData (float64)
TOL32 = 2e-6        # components robosuite computes through transform_utils in float32

ENVS = [
    "Door", "Lift", "NutAssembly", "NutAssemblyRound", "NutAssemblySquare", "PickPlace",
    "PickPlaceBread", "PickPlaceCan", "PickPlaceCereal", "PickPlaceMilk", "Stack", "ToolHang", "Wipe",
    "TwoArmTransport", "TwoArmPegInHole",
]
#: two-arm envs: two Pandas in this configuration (robot i's grip site is ``robot{i}_eef_pos``)
TWO_ARM = {"TwoArmTransport": "single-arm-opposed", "TwoArmPegInHole": "single-arm-opposed"}

#: Envs deliberately not tabulated, and why (recorded in the JSON).
EXCLUDED = {
    "PickPlaceSingle": "single_object_mode=1: the observed object is re-drawn at every reset, so the "
                       "layout (which body each slice refers to) changes per episode",
    "NutAssemblySingle": "single_object_mode=1: the observed nut is re-drawn at every reset",
    "TwoArm*": "other two-arm envs are not tabulated (TwoArmLift's and TwoArmHandover's layouts are derived from the data)",
}

#: MimicGen envs (NVlabs/mimicgen, mimicgen/envs/robosuite/*.py) whose object observables are
#: those of a robosuite base task. Read from MimicGen's source; MimicGen is not installed here,
#: so these are recorded with ``verified_in_sim: false``.
MIMICGEN_ALIASES = {
    "Stack_D0": {"base": "Stack", "note": "Stack_D0(Stack): only the placement initializer changes"},
    "Stack_D1": {"base": "Stack", "note": "Stack_D1(Stack_D0): wider placement bounds, camera"},
    "Square_D0": {"base": "NutAssemblySquare",
                  "note": "Square_D0(NutAssemblySquare): only the placement initializer changes"},
    "Square_D1": {"base": "NutAssemblySquare",
                  "note": "Square_D1(Square_D0) adds observable peg1_pos (body_xpos of peg1, "
                          "enabled+active) after the base observables; peg1 is randomised",
                  "append": [{"name": "peg1_pos", "kind": "world_position", "body": "peg1",
                              "frame": {"type": "body", "name": "peg1"}}]},
    "Square_D2": {"base": "NutAssemblySquare",
                  "note": "Square_D2(Square_D1): same observables as Square_D1",
                  "append": [{"name": "peg1_pos", "kind": "world_position", "body": "peg1",
                              "frame": {"type": "body", "name": "peg1"}}]},
    "NutAssembly_D0": {"base": "NutAssembly",
                       "note": "NutAssembly_D0(NutAssembly): only placement bounds change"},
    "PickPlace_D0": {"base": "PickPlace", "note": "PickPlace_D0(PickPlace): z_rotation=(0, pi/2) only"},
}

#: MimicGen tasks with their own observables (not tabulated: unknown without MimicGen installed).
MIMICGEN_UNKNOWN = [
    "Coffee_D0", "Coffee_D1", "Coffee_D2", "CoffeePreparation_D0", "CoffeePreparation_D1",
    "HammerCleanup_D0", "HammerCleanup_D1", "Kitchen_D0", "Kitchen_D1", "MugCleanup_D0",
    "MugCleanup_D1", "StackThree_D0", "StackThree_D1", "Threading_D0", "Threading_D1",
    "Threading_D2", "ThreePieceAssembly_D0", "ThreePieceAssembly_D1", "ThreePieceAssembly_D2",
]

KINDS = {
    "world_position": "world point p (3): P(p) = S p + d. For a geom/site point off its body's origin, "
                      "the mirrored object's point is P(p) - 2 (m.t) S R_F m_F (t = frame_pos_in_body, "
                      "m the body's local normal, m_F = R_BF^T m, R_F the frame's world rotation).",
    "world_quat": "world orientation R_F of a frame (xyzw, 4): S R_F C_F with C_F = I - 2 m_F m_F^T; "
                  "quaternion (n,0) x q x (m_F,0).",
    "world_displacement": "difference of two world points, value = of[0] - of[1] (3): S v.",
    "eef_frame_position": "R_eef^T (p_F - p_eef) (3): the frame point in the eef frame (position of "
                          "robot0_eef_pos = grip site, rotation of robot0_eef_quat = hand body). Mirror: "
                          "C_eef v, C_eef = I - 2 m_eef m_eef^T (plus the off-origin term, see world_position).",
    "eef_frame_quat": "orientation of the frame in the eef frame, R_eef^T R_F (xyzw, 4): C_eef R C_F; "
                      "quaternion (m_eef,0) x q x (m_F,0).",
    "hinge_angle": "qpos of a hinge joint (1): -theta if the joint axis lies in the body's symmetry "
                   "plane (m . a = 0), +theta if it is along m; anything else is refused.",
    "scalar_unchanged": "mirror-invariant scalar (1): proportions, radii, booleans, ids.",
    "unknown": "no rule: mirroring refuses it.",
}


class LayoutCheckError(AssertionError):
    pass


# --------------------------------------------------------------------------------------------
# Geometry helpers (on the live sim)
# --------------------------------------------------------------------------------------------

def mat_to_xyzw(mat) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(mat, dtype=np.float64).reshape(9))
    return np.array([q[1], q[2], q[3], q[0]])


def wxyz_to_xyzw(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.array([q[1], q[2], q[3], q[0]])


def frame_pose(sim, frame: dict):
    """World (position, rotation) of a body/geom/site frame."""
    m, d = sim.model, sim.data
    t, name = frame["type"], frame["name"]
    if t == "body":
        i = m.body_name2id(name)
        return np.array(d.body_xpos[i]), np.array(d.body_xmat[i]).reshape(3, 3)
    if t == "geom":
        i = m.geom_name2id(name)
        return np.array(d.geom_xpos[i]), np.array(d.geom_xmat[i]).reshape(3, 3)
    if t == "site":
        i = m.site_name2id(name)
        return np.array(d.site_xpos[i]), np.array(d.site_xmat[i]).reshape(3, 3)
    raise ValueError(f"frame type {t!r} has no pose")


def frame_meta(sim, frame: dict) -> dict:
    """Parent body of a frame, and the frame's pose in that body (geoms and sites)."""
    m = sim.model
    t, name = frame["type"], frame["name"]
    if t == "body":
        return {"body": name}
    if t == "geom":
        i = m.geom_name2id(name)
        body, pos, quat = m.geom_bodyid[i], m.geom_pos[i], m.geom_quat[i]
    elif t == "site":
        i = m.site_name2id(name)
        body, pos, quat = m.site_bodyid[i], m.site_pos[i], m.site_quat[i]
    else:
        raise ValueError(t)
    return {"body": m.body_id2name(int(body)), "frame_pos_in_body": _r(pos),
            "frame_quat_in_body_xyzw": _r(wxyz_to_xyzw(quat))}


def _r(v) -> list:
    return [float(round(float(x), 12)) + 0.0 for x in np.asarray(v).reshape(-1)]


def quat_close(a, b, tol=TOL) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


def eef_pose(env):
    robot = env.robots[0]
    sim = env.sim
    p = np.array(sim.data.site_xpos[robot.eef_site_id])
    r = np.array(sim.data.body_xmat[sim.model.body_name2id(robot.robot_model.eef_name)]).reshape(3, 3)
    return p, r


# --------------------------------------------------------------------------------------------
# The rules: sensor function (qualname tail) -> semantics. Written from the env source.
# Each returns a partial component dict; `obs_name` is the observable's registered name.
# --------------------------------------------------------------------------------------------

def _body(name):
    return {"type": "body", "name": name}


def _wp(frame):
    return {"kind": "world_position", "frame": frame}


def _wq(frame):
    return {"kind": "world_quat", "frame": frame}


def _disp(a, b, frames):
    return {"kind": "world_displacement", "of": [a, b], "of_frames": frames}


def _eef(kind, frame):
    return {"kind": kind, "frame": frame}


EEF_POS, EEF_QUAT = "robot0_eef_pos", "robot0_eef_quat"
EEF_FRAME = {"type": "eef", "name": "eef"}


def _obj_prefix(obs_name: str) -> str:
    for suffix in ("_to_robot0_eef_pos", "_to_robot0_eef_quat", "_pos", "_quat"):
        if obs_name.endswith(suffix):
            return obs_name[: -len(suffix)]
    raise KeyError(obs_name)


def _pickplace_frame(env, obs_name):
    prefix = _obj_prefix(obs_name)
    obj = next(o for o in env.objects if o.name == prefix)
    return _body(obj.root_body)


def _nut_frame(env, obs_name):
    prefix = _obj_prefix(obs_name)
    nut = next(o for o in env.nuts if o.name == prefix)
    return _body(nut.root_body)


def _toolhang_frame(env, obs_name):
    # ToolHang._setup_observables: obj_names / query_names / query_types
    prefix = _obj_prefix(obs_name)
    return {"base": {"type": "geom", "name": "stand_base"},
            "frame": {"type": "site", "name": "frame_intersection_site"},
            "tool": _body(env.tool.root_body)}[prefix]


def _door_body(env):
    return _body(env.door.door_body)


def _door_handle(env):
    return {"type": "site", "name": env.door.important_sites["handle"]}


def _rule(env, qualname: str, obs_name: str) -> dict | None:
    cls, _, fn = qualname.partition(".")
    fn = fn.split(".")[-1]
    if cls == "Lift":
        cube = _body(env.cube.root_body)
        return {"cube_pos": _wp(cube), "cube_quat": _wq(cube),
                # eef_pos - cube_pos: from the cube to the gripper, in world
                "gripper_to_cube_pos": _disp(EEF_POS, "cube_pos", [EEF_FRAME, cube])}.get(fn)
    if cls == "Stack":
        a, b = _body(env.cubeA.root_body), _body(env.cubeB.root_body)
        return {"cubeA_pos": _wp(a), "cubeA_quat": _wq(a), "cubeB_pos": _wp(b), "cubeB_quat": _wq(b),
                "gripper_to_cubeA": _disp("cubeA_pos", EEF_POS, [a, EEF_FRAME]),
                "gripper_to_cubeB": _disp("cubeB_pos", EEF_POS, [b, EEF_FRAME]),
                "cubeA_to_cubeB": _disp("cubeB_pos", "cubeA_pos", [b, a])}.get(fn)
    if cls in ("PickPlace", "NutAssembly", "ToolHang") and fn in (
            "obj_pos", "obj_quat", "obj_to_eef_pos", "obj_to_eef_quat",
            "nut_pos", "nut_quat", "nut_to_eef_pos", "nut_to_eef_quat"):
        frame = {"PickPlace": _pickplace_frame, "NutAssembly": _nut_frame,
                 "ToolHang": _toolhang_frame}[cls](env, obs_name)
        kind = fn.split("_", 1)[1]
        # *_to_eef_*: T.pose_in_A_to_pose_in_B(obj_pose, world_pose_in_gripper)
        #   = inv(eef_pose) @ obj_pose: the object's pose expressed in the eef frame.
        # pose2mat / mat2pose / mat2quat (robosuite.utils.transform_utils) work in float32.
        f32 = {"precision": "float32"}
        quat = _wq(frame) | f32 if cls == "ToolHang" else _wq(frame)   # ToolHang: T.mat2quat(xmat)
        return {"pos": _wp(frame), "quat": quat, "to_eef_pos": _eef("eef_frame_position", frame) | f32,
                "to_eef_quat": _eef("eef_frame_quat", frame) | f32}[kind]
    if cls == "ToolHang" and fn in ("frame_is_assembled", "tool_on_frame"):
        check = {"frame_is_assembled": "_check_frame_assembled", "tool_on_frame": "_check_tool_on_frame"}[fn]
        return {"kind": "scalar_unchanged", "meaning": f"boolean ToolHang.{check}() as 0.0 / 1.0"}
    if cls == "Door":
        door, handle = _door_body(env), _door_handle(env)
        return {"door_pos": _wp(door), "handle_pos": _wp(handle),
                # door_pos - eef_pos: world, despite the name
                "door_to_eef_pos": _disp("door_pos", EEF_POS, [door, EEF_FRAME]),
                "handle_to_eef_pos": _disp("handle_pos", EEF_POS, [handle, EEF_FRAME]),
                "hinge_qpos": {"kind": "hinge_angle", "joint": env.door.joints[0]},
                "handle_qpos": {"kind": "hinge_angle", "joint": env.door.joints[1]}}.get(fn)
    if cls == "TwoArmTransport":
        t = env.transport
        payload, trash = _body(t.payload.root_body), _body(t.trash.root_body)
        handle = {"type": "geom", "name": t.lid.handle_geoms[0]}
        grip = [{"type": "site", "name": r.gripper.important_sites["grip_site"]} for r in env.robots]
        flags = {"payload_in_target_bin": "TransportGroup.payload_in_target_bin (contact of the payload "
                                          "with the target bin's base) as 0.0 / 1.0",
                 "trash_in_trash_bin": "TransportGroup.trash_in_trash_bin (contact of the trash with the trash "
                                       "bin's base) as 0.0 / 1.0"}
        rules = {"payload_pos": _wp(payload), "payload_quat": _wq(payload) | {"precision": "float32"},
                 "trash_pos": _wp(trash), "trash_quat": _wq(trash) | {"precision": "float32"},
                 "lid_handle_pos": _wp(handle), "lid_handle_quat": _wq(handle) | {"precision": "float32"},
                 "target_bin_pos": _wp({"type": "geom", "name": t.target_bin.base_geoms[0]}),
                 "trash_bin_pos": _wp({"type": "geom", "name": t.trash_bin.base_geoms[0]}),
                 "gripper0_to_payload": _disp("payload_pos", "robot0_eef_pos", [payload, grip[0]]),
                 "gripper0_to_lid_handle": _disp("lid_handle_pos", "robot0_eef_pos", [handle, grip[0]]),
                 "gripper1_to_payload": _disp("payload_pos", "robot1_eef_pos", [payload, grip[1]]),
                 "gripper1_to_trash": _disp("trash_pos", "robot1_eef_pos", [trash, grip[1]])}
        rules.update({k: {"kind": "scalar_unchanged", "meaning": v} for k, v in flags.items()})
        return rules.get(fn)
    if cls == "TwoArmPegInHole":  # the peg (robot0's hand) and the hole (robot1's): bodies of the hands
        hole, peg = _body(env.hole.root_body), _body(env.peg.root_body)
        why = ("TwoArmPegInHole._compute_orientation: the peg's axis against the hole's centre and normal; "
               "a mirror maps both, so it is unchanged")
        rules = {"hole_pos": _wp(hole), "hole_quat": _wq(hole), "peg_quat": _wq(peg),
                 "peg_to_hole": _disp("hole_pos", "peg_pos", [hole, peg]),
                 "angle": {"kind": "scalar_unchanged", "meaning": f"|cos| of the peg axis to the hole normal ({why})"},
                 "t": {"kind": "scalar_unchanged", "meaning": f"distance along the peg axis to the hole centre ({why})"},
                 "d": {"kind": "scalar_unchanged", "meaning": f"distance of the hole centre from the peg axis ({why})"}}
        return rules.get(fn)
    if cls == "Wipe":
        centroid = {"type": "derived", "name": "mean of the unwiped markers' body_xpos"}
        return {"proportion_wiped": {"kind": "scalar_unchanged", "meaning": "fraction of markers wiped"},
                "wipe_radius": {"kind": "scalar_unchanged",
                                "meaning": "max distance of unwiped markers from their centroid"},
                "wipe_centroid": _wp(centroid) | {"meaning": "zeros(3) once every marker is wiped"},
                "gripper_to_wipe_centroid": _disp("wipe_centroid", EEF_POS, [centroid, EEF_FRAME])}.get(fn)
    return None


# --------------------------------------------------------------------------------------------
# Building and checking a layout
# --------------------------------------------------------------------------------------------

def make_env(name: str):
    two = {"robots": ["Panda", "Panda"], "env_configuration": TWO_ARM[name]} if name in TWO_ARM else {"robots": "Panda"}
    env = robosuite.make(
        name, **two, controller_configs=load_controller_config(default_controller="OSC_POSE"),
        has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False, use_object_obs=True,
        ignore_done=True, control_freq=20, hard_reset=False,
    )
    # robomimic EnvRobosuite (robosuite v1): activate joint_pos and eef_vel observables.
    for ob_name in sorted(env.observation_names):
        if ("joint_pos" in ob_name) or ("eef_vel" in ob_name):
            env.modify_observable(observable_name=ob_name, attribute="active", modifier=True)
    return env


def active_object_observables(env):
    out, inactive = [], []
    for name, ob in env._observables.items():
        if ob.modality != "object":
            continue
        (out if (ob.is_enabled() and ob.is_active()) else inactive).append((name, ob))
    return out, [n for n, _ in inactive]


def _width(value) -> int:
    a = np.asarray(value)
    return 1 if a.ndim == 0 else int(a.shape[-1])


def build_layout(env, env_name: str) -> dict:
    obs = env._get_observations(force_update=True)
    active, inactive = active_object_observables(env)
    comps, start = [], 0
    for name, ob in active:
        width = _width(obs[name])
        qual = ob._sensor.__qualname__
        rule = _rule(env, qual, name)
        comp = {"name": name, "start": start, "stop": start + width, "sensor": qual, "precision": "float64"}
        if rule is None:
            comp.update({"kind": "unknown", "body": None})
        else:
            rule = dict(rule)
            of_frames = rule.pop("of_frames", None)
            comp.update(rule)
            frame = comp.get("frame")
            if frame is not None and frame["type"] in ("body", "geom", "site"):
                comp.update(frame_meta(env.sim, frame))
            elif comp["kind"] == "hinge_angle":
                m = env.sim.model
                j = m.joint_name2id(comp["joint"])
                if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise LayoutCheckError(f"{env_name}.{name}: joint {comp['joint']} is not a hinge")
                comp["body"] = m.body_id2name(int(m.jnt_bodyid[j]))
                comp["joint_axis"] = _r(m.jnt_axis[j])
            elif comp["kind"] == "world_displacement":
                # the bodies of the two points (for off-origin geom/site points)
                terms = []
                for f in of_frames:
                    terms.append(frame_meta(env.sim, f) | {"frame": f}
                                 if f["type"] in ("body", "geom", "site") else {"frame": f, "body": None})
                comp["of_points"] = terms
                comp["body"] = None
            else:
                comp.setdefault("body", None)
        comps.append(comp)
        start += width
    width = int(np.asarray(obs["object-state"]).shape[-1])
    if start != width:
        raise LayoutCheckError(f"{env_name}: components cover {start} of object-state's {width} columns")
    robot = env.robots[0]
    if len(env.robots) > 1:  # each robot's grip site is a site frame of the displacements (of_points)
        return {"robosuite_class": type(env).__name__, "width": width, "components": comps,
                "inactive_object_observables": sorted(inactive), "robots": len(env.robots)}
    return {
        "robosuite_class": type(env).__name__,
        "width": width,
        "components": comps,
        "inactive_object_observables": sorted(inactive),
        "eef": {"position": {"type": "site", "name": env.sim.model.site_id2name(robot.eef_site_id),
                             "observable": EEF_POS},
                "orientation": {"type": "body", "name": robot.robot_model.eef_name,
                                "observable": EEF_QUAT}},
    }


def perturb(env, rng):
    """Random arm joints, free-object poses and hinge angles; kinematics only (sim.forward)."""
    sim = env.sim
    m = sim.model
    robot_joints = set()
    for robot in env.robots:
        qi = np.asarray(robot._ref_joint_pos_indexes, dtype=int)
        sim.data.qpos[qi] = robot.init_qpos + rng.uniform(-0.6, 0.6, len(qi))
        if robot.has_gripper:  # TwoArmPegInHole's arms have none
            gi = np.asarray(robot._ref_gripper_joint_pos_indexes, dtype=int)
            sim.data.qpos[gi] = rng.uniform(-0.02, 0.02, len(gi))
        robot_joints |= set(robot.robot_joints) | set(robot.gripper.joints)
    for j in range(m.njnt):
        name = m.joint_id2name(j)
        if name in robot_joints:
            continue
        adr = m.jnt_qposadr[j]
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            sim.data.qpos[adr:adr + 3] += rng.uniform(-0.05, 0.05, 3)
            q = rng.normal(size=4)
            sim.data.qpos[adr + 3:adr + 7] = q / np.linalg.norm(q)
        elif m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-1.0, 1.0)
            sim.data.qpos[adr] = rng.uniform(lo, hi)
    sim.forward()


def check_layout(env, env_name: str, layout: dict, label: str):
    """Every component against the simulator at the current state."""
    obs = env._get_observations(force_update=True)
    state = np.asarray(obs["object-state"], dtype=np.float64)
    p_eef, r_eef = eef_pose(env)
    sim = env.sim
    values = {}

    def fail(comp, msg):
        raise LayoutCheckError(f"{env_name} [{label}] {comp['name']} ({comp['kind']}): {msg}")

    def point_of(f):
        if f["type"] == "eef":
            return p_eef
        if f["type"] == "derived":
            return wipe_centroid(env)
        return frame_pose(sim, f)[0]

    for c in layout["components"]:
        v = state[c["start"]:c["stop"]]
        own = np.atleast_1d(np.asarray(obs[c["name"]], dtype=np.float64))
        if not np.allclose(v, own, atol=0, rtol=0):
            fail(c, "slice differs from the observable's own value")
        values[c["name"]] = v
        kind = c["kind"]
        tol = TOL32 if c["precision"] == "float32" else TOL
        if kind == "unknown":
            continue
        if kind == "world_position":
            want = point_of(c["frame"])
            if np.abs(v - want).max() > TOL:
                fail(c, f"not the world position of {c['frame']}: {v} vs {want}")
        elif kind == "world_quat":
            want = mat_to_xyzw(frame_pose(sim, c["frame"])[1])
            if not quat_close(v, want, tol):
                fail(c, f"not the world xyzw quaternion of {c['frame']}: {v} vs {want}")
        elif kind == "world_displacement":
            a, b = (point_of(p["frame"]) for p in c["of_points"])
            if np.abs(v - (a - b)).max() > TOL:
                fail(c, f"not {c['of'][0]} - {c['of'][1]} in world: {v} vs {a - b}")
            # both terms observations: the difference of them too (TwoArmPegInHole's peg_pos is none)
            if all(term in obs for term in c["of"]) and \
                    np.abs(v - (np.asarray(obs[c["of"][0]]) - np.asarray(obs[c["of"][1]]))).max() > TOL:
                fail(c, "not the difference of the named observations")
            if not any(term in obs for term in c["of"]):
                fail(c, f"neither of {c['of']} is an observation")
        elif kind == "eef_frame_position":
            p, _ = frame_pose(sim, c["frame"])
            want = r_eef.T @ (p - p_eef)
            if np.abs(v - want).max() > tol:
                fail(c, f"not R_eef^T (p - p_eef): {v} vs {want}")
            if np.abs(v - (p - p_eef)).max() < 1e-3:
                fail(c, "indistinguishable from the world difference at this state (bad test state)")
        elif kind == "eef_frame_quat":
            _, r = frame_pose(sim, c["frame"])
            want = mat_to_xyzw(r_eef.T @ r)
            if not quat_close(v, want, tol):
                fail(c, f"not quat(R_eef^T R): {v} vs {want}")
            if quat_close(v, mat_to_xyzw(r), 1e-3):
                fail(c, "indistinguishable from the world quaternion at this state (bad test state)")
        elif kind == "hinge_angle":
            j = sim.model.joint_name2id(c["joint"])
            want = sim.data.qpos[sim.model.jnt_qposadr[j]]
            if v.shape != (1,) or abs(v[0] - want) > TOL:
                fail(c, f"not qpos of {c['joint']}: {v} vs {want}")
        elif kind == "scalar_unchanged":
            if v.shape != (1,):
                fail(c, f"width {v.shape[0]} for a scalar")
            want = scalar_truth(env, c["name"])
            if abs(v[0] - want) > TOL:
                fail(c, f"value {v[0]} but the source computes {want}")
        else:
            fail(c, "unhandled kind")
        width = {"world_position": 3, "world_quat": 4, "world_displacement": 3, "eef_frame_position": 3,
                 "eef_frame_quat": 4, "hinge_angle": 1, "scalar_unchanged": 1}[kind]
        if c["stop"] - c["start"] != width:
            fail(c, f"width {c['stop'] - c['start']}, kind needs {width}")


def wipe_centroid(env):
    pts = [np.array(env.sim.data.body_xpos[env.sim.model.body_name2id(mk.root_body)])
           for mk in env.model.mujoco_arena.markers if mk not in env.wiped_markers]
    return np.mean(pts, axis=0) if pts else np.zeros(3)


def scalar_truth(env, name):
    if name == "proportion_wiped":
        return len(env.wiped_markers) / env.num_markers
    if name == "wipe_radius":
        pts = np.array([env.sim.data.body_xpos[env.sim.model.body_name2id(mk.root_body)]
                        for mk in env.model.mujoco_arena.markers if mk not in env.wiped_markers])
        return float(np.max(np.linalg.norm(pts - pts.mean(0), axis=1))) if len(pts) else 0.0
    if name == "frame_is_assembled":
        return float(env._check_frame_assembled())
    if name == "tool_on_frame":
        return float(env._check_tool_on_frame())
    if name in ("payload_in_target_bin", "trash_in_trash_bin"):
        return float(getattr(env.transport, name))
    if name in ("t", "d", "angle"):
        return float(dict(zip(("t", "d", "angle"), env._compute_orientation()))[name])
    raise LayoutCheckError(f"no independent computation for scalar {name}")


def generate() -> dict:
    np.random.seed(SEED)
    envs = {}
    for name in ENVS:
        env = make_env(name)
        try:
            env.reset()
            layout = build_layout(env, name)
            check_layout(env, name, layout, "reset")
            rng = np.random.default_rng(SEED)
            for k in range(N_PERTURBED):
                perturb(env, rng)
                check_layout(env, name, layout, f"perturbed {k}")
            envs[name] = layout
            kinds = ", ".join(f"{c['name']}:{c['kind']}" for c in layout["components"])
            print(f"{name:18s} width {layout['width']:3d}  {kinds}", file=sys.stderr)
        finally:
            env.close()
    aliases = {}
    for alias, spec in sorted(MIMICGEN_ALIASES.items()):
        base = envs[spec["base"]]
        entry = {"base": spec["base"], "source": "NVlabs/mimicgen mimicgen/envs/robosuite (read, not run)",
                 "verified_in_sim": False, "note": spec["note"]}
        if "append" in spec:
            entry["append"] = [dict(c) for c in spec["append"]]
        entry["width"] = base["width"] + 3 * len(spec.get("append", []))
        aliases[alias] = entry
    return {
        "schema": SCHEMA,
        "generated_by": {
            "command": COMMAND,
            "robosuite_version": robosuite.__version__,
            "mujoco_version": mujoco.__version__,
            "robot": "Panda",
            "controller": "OSC_POSE",
            "env_kwargs": {"use_object_obs": True, "use_camera_obs": False, "control_freq": 20},
            "observable_activation": "as robomimic EnvRobosuite: names containing 'joint_pos' or 'eef_vel' "
                                     "set active (none is of modality 'object'); object-state = enabled and "
                                     "active observables of modality 'object', in the env's order",
            "checks": f"every component verified against the sim at reset and {N_PERTURBED} perturbed "
                      f"states (tolerance {TOL}; {TOL32} for components robosuite computes in float32)",
        },
        "kinds": KINDS,
        "envs": envs,
        "mimicgen_aliases": aliases,
        "mimicgen_unknown": sorted(MIMICGEN_UNKNOWN),
        "excluded": EXCLUDED,
    }


def dumps(doc: dict) -> str:
    return json.dumps(doc, indent=1, sort_keys=True) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--check", action="store_true", help="fail if the file on disk differs")
    args = ap.parse_args(argv)
    text = dumps(generate())
    if args.check:
        old = args.out.read_text() if args.out.exists() else ""
        if old != text:
            print(f"{args.out} is out of date; rerun {COMMAND}", file=sys.stderr)
            return 1
        print(f"{args.out} is up to date", file=sys.stderr)
        return 0
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(text)
    tmp.replace(args.out)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
