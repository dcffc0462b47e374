"""What is in a dataset and what `mirrorgen mirror` would do with it, as plain data
(for `mirrorgen inspect` tables and ``--json``).

Everything mirror-specific comes from the mirror's own code (:class:`mirrorgen.mirror.builder.TwinBuilder`:
its role registry, ``plan``, ``frames_for`` with the same plane and camera resolution, the
``--recentre`` reference frame, and a dry run of ``mirror_demo``), so inspect shows exactly
what mirror would do with the same ``--rule/--drop/--camera/--normal/--point`` settings. Where
mirror would stop at the first error, inspect collects every problem it finds and goes on.
Nothing is written.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import matrix_to_quat_xyzw, matrix_to_rotvec
from mirrorgen.io import dataset
from mirrorgen.io.hdf5 import decode, json_attr
from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder, standard_replay_note
from mirrorgen.mirror.layouts import derivable_shape
from mirrorgen.mirror.roles import ROLES, RoleRegistry
from mirrorgen.progress import progress_bar
from mirrorgen.scene import reset_placements
from mirrorgen.scene.states import mirror_limit_slack

ERROR, WARNING = "error", "warning"

#: controller_configs entries worth showing (the rest stay in --json's "controller.config")
_CONTROLLER_FIELDS = ("type", "control_delta", "input_min", "input_max", "output_min", "output_max", "kp",
                      "damping_ratio", "impedance_mode", "uncouple_pos_ori", "interpolation", "ramp_ratio")

#: how each action space's arm part mirrors (S: the plane's linear reflection, P: the point reflection)
_ACTION_RULES = {
    ("OSC_POSE", True): ("[dpos (3) | axis-angle drot (3) | gripper]", "(S dpos, -S drot, gripper)"),
    ("OSC_POSE", False): ("[pos (3) | axis-angle rot (3) | gripper]", "(P pos, S R C, gripper)"),
    ("OSC_POSITION", True): ("[dpos (3) | gripper]", "(S dpos, gripper)"),
    ("OSC_POSITION", False): ("[pos (3) | gripper]", "(P pos, gripper)"),
}


def installed_version(dist: str) -> str | None:
    """A distribution's installed version without importing it (robosuite is slow to import),
    from the name of its ``.dist-info`` folder on ``sys.path`` where one is there (the
    wheel-install spelling, ``name-version.dist-info``: a directory listing, where
    ``importlib.metadata`` costs ~20 ms of imports), else from ``importlib.metadata``."""
    prefix = dist.replace("-", "_").lower() + "-"
    for entry in sys.path:
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for name in names:
            if name.endswith(".dist-info") and name.lower().startswith(prefix):
                return name[len(prefix):-len(".dist-info")]
    import importlib.metadata

    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


class _Problems(list):
    def add(self, severity: str, message: str) -> None:
        if not any(p["message"] == message for p in self):
            self.append({"severity": severity, "message": message})

    def error(self, exc_or_text) -> None:
        self.add(ERROR, exc_or_text.one_line() if isinstance(exc_or_text, MirrorgenError) else str(exc_or_text))


def _unexpected(exc: BaseException, where: str) -> str:
    first = str(exc).splitlines()[0][:200] if str(exc) else ""
    return f"{where}: unexpected {type(exc).__name__}: {first}"


def _recorded_version(f: h5py.File, args: dict[str, Any]) -> tuple[str | None, str | None]:
    for where, value in (("env_args['env_version']", args.get("env_version")),
                         ("data.attrs['robosuite_version']", f["data"].attrs.get("robosuite_version")),
                         ("data.attrs['env_version']", f["data"].attrs.get("env_version"))):
        value = decode(value)
        if value is not None and str(value).strip():
            return str(value), where
    return None, None


def _mirrorgen_provenance(f: h5py.File) -> dict[str, Any] | None:
    """What mirrorgen wrote this file as (twin, merge, kept replay, centred source), if it did."""
    raw = decode(f["data"].attrs.get("mirrorgen"))
    try:
        prov = json.loads(raw) if isinstance(raw, str) else None
    except ValueError:
        return {"kind": "unreadable provenance"}
    if not isinstance(prov, dict):
        return None
    kind = prov.get("kind") or ("replayed twin (validate --replay)" if "validation" in prov else "twin")
    source, inputs = prov.get("source_file"), prov.get("inputs")
    if source is None and isinstance(inputs, dict) and isinstance(inputs.get("source"), dict):
        source = inputs["source"].get("file")  # a merge
    return {"kind": kind, "source_file": source, "mirrorgen_version": prov.get("mirrorgen_version"),
            "created": prov.get("created")}


def _controller(args: dict[str, Any], first: h5py.Group, problems: _Problems, file: str) -> tuple[dict, dict | None]:
    kwargs = args.get("env_kwargs") if isinstance(args.get("env_kwargs"), dict) else {}
    cfg = kwargs.get("controller_configs") if isinstance(kwargs.get("controller_configs"), dict) else {}
    controller = {k: cfg[k] for k in _CONTROLLER_FIELDS if k in cfg}
    controller["config"] = cfg
    try:
        space = dataset.action_space(args, file)
    except MirrorgenError as exc:
        problems.error(exc)
        return controller, None
    width = None
    if isinstance(first.get("actions"), h5py.Dataset) and first["actions"].ndim == 2:
        width = int(first["actions"].shape[1])
    layout, rule = _ACTION_RULES.get((space.controller, space.delta), ("", ""))
    info = {"name": space.name, "controller": space.controller, "delta": space.delta, "arm_dims": space.arm_dims,
            "width": width, "gripper_dims": None if width is None else width - space.arm_dims,
            "layout": layout, "mirror": rule}
    if width is not None and width <= space.arm_dims:
        problems.add(ERROR, f"{file}: key actions: {width} columns, but {space.name} needs {space.arm_dims} "
                            "arm dimensions and a gripper")
    return controller, info


def _key_rows(f: h5py.File, names: list[str], registry, problems: _Problems, file: str) -> list[dict]:
    """The first demo's keys with their roles; keys only other demos have are added (and
    checked for rules) too, each with the first demo that holds it."""
    user = RoleRegistry(rules=registry.rules, drop=(), defaults=())
    dropped = RoleRegistry(rules=(), drop=registry.drop, defaults=())
    rows: dict[str, dict] = {}
    first_paths: set[str] = set()
    differ: list[str] = []
    for i, name in enumerate(names):
        if i == 0:  # the table is the first demo's: without it there is nothing to show
            keys = dataset.describe_demo(f, name)
            first_paths = {k.path for k in keys}
        else:
            try:
                keys = dataset.describe_demo(f, name)
            except MirrorgenError as exc:
                problems.error(exc)
                continue
            paths = {k.path for k in keys}
            if paths != first_paths:
                missing, extra = sorted(first_paths - paths), sorted(paths - first_paths)
                differ.append(f"{name} " + "; ".join(s for s in (missing and f"lacks {', '.join(missing[:3])}",
                                                                 extra and f"has {', '.join(extra[:3])}") if s))
        for k in keys:
            if k.path in rows:
                continue
            role = registry.role_of(k.path)
            if user.role_of(k.path) is not None:
                source = "--rule"
            elif role == "drop" and dropped.role_of(k.path) == "drop":
                source = "--drop"
            else:
                source = "default" if role is not None else None
            if role is None and derivable_shape(k.path, k.shape, k.dtype):
                role, source = "derived", "model_file + states"
            if role is None:
                rule = "NO RULE"
                problems.add(ERROR, f"{file}: demo {name}: key {k.path}: no mirror rule, mirror refuses to copy it "
                                    f"unmirrored (--rule {k.path}=ROLE or --drop {k.path})")
            elif role == "drop":
                rule = "left out of the twin"
            else:
                rule = ROLES[role].description if role in ROLES else ""
            rows[k.path] = {"path": k.path, "shape": list(k.shape), "dtype": k.dtype, "role": role,
                            "rule_source": source, "rule": rule, "demo": name}
    if differ:
        problems.add(WARNING, f"{file}: {len(differ)} demo(s) have other keys than demo {names[0]} "
                              f"(e.g. demo {differ[0]})")
    return list(rows.values())


def _matrix_info(rot: np.ndarray) -> dict[str, Any]:
    rv = matrix_to_rotvec(rot)
    angle = float(np.linalg.norm(rv))
    axis = (rv / angle).tolist() if angle > 1e-12 else [0.0, 0.0, 1.0]
    return {"matrix": np.round(rot, 9).tolist(),
            "quat_xyzw": np.round(matrix_to_quat_xyzw(rot, canonical=True), 9).tolist(),
            "axis": np.round(axis, 9).tolist(), "angle_deg": round(float(np.degrees(angle)), 6)}


def _scene_info(frames, options) -> dict[str, Any]:
    import mujoco

    scene = frames.scene
    m = scene.model
    cams = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)]
    return {
        "plane": {"normal": np.round(frames.plane.normal, 9).tolist(),
                  "point": np.round(frames.plane.point, 9).tolist(),
                  "from": ("--normal/--point" if options.normal is not None or options.point is not None
                           else f"the robot's sagittal plane ({scene.robot_root}: normal along its lateral axis)")},
        "camera": dict(frames.camera_check),
        "cameras_in_model": [c for c in cams if c],
        "robot": {"name": scene.robot_name, "arm_joints": list(scene.arm_joint_names),
                  "joint_signs": scene.joint_signs.tolist(), "q_ref": np.round(scene.q_ref, 9).tolist(),
                  "asymmetric_limits": list(scene.asymmetric_limits),
                  "gripper": list(scene.gripper.names) if scene.gripper else None,
                  "gripper_partners": list(scene.gripper.partner) if scene.gripper else None,
                  "gripper_signs": list(scene.gripper.signs) if scene.gripper else None,
                  "gripper_mirror_image": bool(scene.gripper and scene.gripper.mirror_image),
                  "arm_mirror": scene.arm_mirror},
        "tool_normals": {"grip_site": np.round(frames.site_normal, 9).tolist(),
                         "hand": np.round(frames.hand_normal, 9).tolist()},
        "objects": [{"body": o.body, "chiral": o.chiral, "mirror_image": o.mirror_image,
                     "symmetry_axes": [np.round(a, 6).tolist() for a in o.symmetry_axes]}
                    for o in scene.free_objects],
        "fixed_bodies": [b.body for b in scene.fixed_bodies],
        "mirror_images": scene.mirror_image_info(),
        "uncovered": [n for n, _ in scene.uncovered],
        "standard_replay": standard_replay_note(scene),
        "warnings": list(scene.warnings) + [n for n in (standard_replay_note(scene),) if n],
    }


def _two_arm_scene_info(scene, check: dict) -> dict[str, Any]:
    """:func:`_scene_info` of a two-arm file (:class:`mirrorgen.scene.two_arm.TwoArmScene`): the plane,
    whether it exchanges the arms, each joint's partner."""
    import mujoco

    m, arm = scene.model, scene.arms[0]
    cams = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)]
    what = ("the image flip's plane, the bisector of the two robot bases: it exchanges robot0 and robot1"
            if scene.exchange else "the arms' shared sagittal plane: it maps each arm onto itself")
    return {
        "plane": {"normal": np.round(scene.plane.normal, 9).tolist(), "point": np.round(scene.plane.point, 9).tolist(),
                  "from": what},
        "two_arm": scene.plane_info(),
        "camera": dict(check),
        "cameras_in_model": [c for c in cams if c],
        "robot": {"name": arm.robot_name, "arm_joints": list(arm.arm_joint_names),
                  "joint_signs": arm.joint_signs.tolist(), "q_ref": np.round(arm.q_ref, 9).tolist(),
                  "asymmetric_limits": list(arm.asymmetric_limits),
                  "gripper": list(arm.gripper.names) if arm.gripper else None,
                  "gripper_partners": list(arm.gripper.partner) if arm.gripper else None,
                  "gripper_signs": list(arm.gripper.signs) if arm.gripper else None,
                  "gripper_mirror_image": False, "arm_mirror": "joint_map"},
        "tool_normals": None,
        "objects": [{"body": o.body, "chiral": o.chiral, "mirror_image": o.mirror_image,
                     "symmetry_axes": [np.round(a, 6).tolist() for a in o.symmetry_axes]}
                    for o in scene.free_objects],
        "fixed_bodies": [], "mirror_images": [], "uncovered": [],
        "warnings": list(scene.warnings),
    }


def _plan_around(path, options, drop: tuple, derived: set, f: h5py.File, problems: _Problems, file: str):
    """Mirror's plan; a derived key that cannot be identified is reported, left out, and the
    plan retried, so the rest of the file is still checked."""
    while True:
        planner = TwinBuilder(path, dataclasses.replace(options, drop=drop))
        try:
            planner.plan(f)
            return planner, True
        except MirrorgenError as exc:
            problems.error(exc)
            if exc.key not in derived or exc.key in drop:
                return planner, False
            drop = drop + (exc.key, "next_" + exc.key)
        except Exception as exc:  # noqa: BLE001 - inspect reports, it does not crash
            problems.error(_unexpected(exc, f"{file}: plan"))
            return planner, False


def _scene(planner, first: h5py.Group, name: str, options, problems: _Problems, file: str):
    """The first demo's scene as mirror resolves it (plane, camera, objects), or None."""
    xml = dataset.model_xml(first, required=False)
    if xml is None:
        problems.add(ERROR, f"{file}: demo {name}: key model_file: attribute missing or empty (mirror needs "
                            "the scene to mirror states and to find the plane)")
        return None
    try:
        scene_info = (_two_arm_scene_info(*planner.two_arm_scene_for(xml, name)) if planner.two_arm
                      else _scene_info(planner.frames_for(xml, name), options))
    except MirrorgenError as exc:
        problems.error(exc)
        return None
    except Exception as exc:  # noqa: BLE001
        problems.error(_unexpected(exc, f"{file}: demo {name}: key model_file"))
        return None
    check = scene_info["camera"]
    if check.get("status") == "disagrees":
        problems.add(WARNING, f"{file}: the {check['camera']} image flip reflects about a plane "
                              f"{check['angle_deg']:.2f} deg / {check['distance_mm']:.1f} mm from the mirror "
                              "plane: flipped images would not be the mirror of the scene (see --centre)")
    elif check.get("status") not in ("agrees", None):
        problems.add(WARNING, f"{file}: --camera {check['camera']}: not in model_file, the image flip cannot "
                              "be checked against the plane (cameras: "
                              f"{', '.join(scene_info['cameras_in_model']) or 'none'})")
    return scene_info


def _reference(planner, f: h5py.File, options, problems: _Problems, file: str) -> dict[str, Any] | None:
    """The ``--recentre`` reference frame mirror would use."""
    try:
        ref = planner.reference if planner.reference is not None else planner.reference_frame(f)
        return {"F": np.round(ref.F, 9).tolist(), "Q": _matrix_info(ref.Q), "C": np.round(ref.C, 9).tolist(),
                "position_mm": np.round(ref.F[:3, 3] * 1000, 3).tolist(),
                "orientation": _matrix_info(ref.F[:3, :3]),
                "frame": "grip site (OSC control frame), aligned by Q; mean initial pose of all demos "
                         "and their twins, position on the mirror plane"}
    except MirrorgenError as exc:
        if options.recentre:
            problems.error(exc)
        return {"unavailable": exc.one_line()}
    except Exception as exc:  # noqa: BLE001
        problems.error(_unexpected(exc, f"{file}: --recentre reference"))
    return None


def _dry_run_demo(planner, grp: h5py.Group, name: str, dry: dict[str, Any], problems: _Problems,
                  file: str) -> None:
    """Mirror one demo in memory (its images' first step only: their rule is a flip, and the
    frames would be most of the demo's bytes); the tightest joint-limit slack of its twin."""
    try:
        planner.mirror_demo(grp, name, image_steps=1)
    except Exception as exc:  # noqa: BLE001
        dry["failed"].append(name)
        problems.error(exc if isinstance(exc, MirrorgenError) else _unexpected(exc, f"{file}: demo {name}"))
        return
    if "states" not in grp or planner.two_arm:  # two arms: the slack of each arm is not computed yet
        return
    scene = planner.frames_for(dataset.model_xml(grp, file=file, demo=name), name).scene
    try:
        s = mirror_limit_slack(grp["states"][()], scene)
    except MirrorgenError as exc:
        problems.error(exc)
        return
    if s.size and np.isfinite(s).any():
        t, j = np.unravel_index(int(np.argmin(s)), s.shape)
        v = float(s[t, j])
        if dry["slack_min_rad"] is None or v < dry["slack_min_rad"]:
            dry.update(slack_min_rad=round(v, 6), slack_joint=scene.arm_joints[j].name, slack_demo=name,
                       slack_step=int(t))


def _dry_run(planner, f: h5py.File, names: list[str], check_all: bool, progress: bool, problems: _Problems,
             file: str) -> dict[str, Any]:
    """Mirror the first demo (every demo with ``check_all``) in memory; nothing is written."""
    dry = {"demos": [], "failed": [], "slack_min_rad": None, "slack_joint": None, "slack_demo": None}
    todo = names if check_all else names[:1]
    for name in progress_bar(todo, desc="inspect", enabled=progress and len(todo) > 1):
        dry["demos"].append(name)
        _dry_run_demo(planner, f["data"][name], name, dry, problems, file)
    if dry["slack_min_rad"] is not None and dry["slack_min_rad"] <= 0:
        problems.add(WARNING, f"{file}: demo {dry['slack_demo']}: joint {dry['slack_joint']} leaves its "
                              f"mirror-safe range at step {dry['slack_step']} "
                              f"({dry['slack_min_rad']:.3f} rad): the twin cannot follow it exactly there")
    return dry


def _lengths(f: h5py.File, names: list[str], problems: _Problems, file: str) -> np.ndarray:
    lengths = np.array([dataset.num_samples(f, n, file) for n in names])
    total = f["data"].attrs.get("total")
    if total is not None and np.asarray(total).size == 1 and int(np.asarray(total)) != int(lengths.sum()):
        problems.add(WARNING, f"{file}: data.attrs['total'] = {int(np.asarray(total))} but the demos hold "
                              f"{int(lengths.sum())} samples")
    return lengths


def _facts(f: h5py.File, names: list[str], builder, problems: _Problems, file: str) -> dict[str, Any]:
    """What the file holds, before asking the mirror: lengths, controller, keys, masks, versions."""
    args = dataset.env_args(f, file)
    first = f["data"][names[0]]
    if not isinstance(first, h5py.Group):
        raise MirrorgenError("demo is not a group", file=file, demo=names[0])
    lengths = _lengths(f, names, problems, file)
    controller, space = _controller(args, first, problems, file)
    keys = _key_rows(f, names, builder.registry, problems, file)
    masks = {}
    if isinstance(f.get("mask"), h5py.Group):
        masks = {k: int(len(v)) for k, v in f["mask"].items() if isinstance(v, h5py.Dataset) and v.ndim == 1}
    recorded, recorded_from = _recorded_version(f, args)
    installed = installed_version("robosuite")
    if recorded and installed and recorded != installed:
        problems.add(WARNING, f"{file}: recorded with robosuite {recorded}, installed {installed} "
                              "(validate --replay runs in the installed one)")
    return {
        "env_name": args.get("env_name"), "robosuite_recorded": recorded, "robosuite_recorded_from": recorded_from,
        "robosuite_installed": installed, "controller": controller, "action_space": space,
        "demos": len(names), "demo_lengths": {n: int(t) for n, t in zip(names, lengths)},
        "samples": int(lengths.sum()), "length_min": int(lengths.min()), "length_mean": float(lengths.mean()),
        "length_max": int(lengths.max()),
        "cameras": sorted({k["path"].split("/")[-1][: -len("_image")] for k in keys if k["path"].endswith("_image")}),
        "masks": masks, "mirrorgen": _mirrorgen_provenance(f), "keys": keys,
    }


def _environment_notes(f: h5py.File, env_name: str) -> list[str]:
    """What an environment built from the file's ``env_args`` resets into, and what robosuite's
    success check of a twin cannot mirror (:mod:`mirrorgen.scene.reset_placements`), one line each."""
    env = str(env_name or "")
    prov = json_attr(f["data"].attrs.get("mirrorgen"))
    prov = prov if isinstance(prov, dict) else {}
    record = prov.get("env_args") if isinstance(prov.get("env_args"), dict) else {}
    placements = reset_placements.placements_for(env)
    notes = []
    if prov.get("kind") == "merge":
        differ = record.get("differ_in") or {}
        if differ:
            notes.append(f"env_args are the originals' ({', '.join(differ)} differ from the twins', kept in "
                         "data.attrs['mirrorgen_twin_env_args']): tools that build the environment from env_args "
                         "(robomimic's playback, MimicGen) reset the twins' demos among the original's "
                         + ", ".join(str(d.get("body")) for d in differ.values()))
    elif record.get("env_kwargs_mirrored"):
        notes.append("env_args mirrored: " + ", ".join(f"{k} {v.get('from')} -> {v.get('to')}" for k, v in
                                                        record["env_kwargs_mirrored"].items())
                     + f" ({env} re-places {', '.join(p.body for p in placements) or 'those bodies'} from them on "
                       "every reset: an env built from these env_args resets into the twin's scene)")
    elif placements and prov.get("source_digest"):  # a twin written before its env_args were mirrored
        notes.append(f"env_args are the source's: an env built from them resets this twin among the source's "
                     f"{', '.join(p.body for p in placements)} (mirror the source again to mirror them)")
    elif placements:
        notes.append(f"{env} re-places {', '.join(p.body for p in placements)} from env_kwargs on every reset, an "
                     f"XML reset included: the twin's env_args get {', '.join(p.kwarg for p in placements)} at "
                     "their reflections")
    success = reset_placements.success_note(env)
    if success:
        notes.append(f"{env}: {success}")
    return notes


def _layouts(planner) -> dict[str, Any]:
    """The layout of ``obs/object`` and of every derived key, as mirror uses them."""
    out = {}
    for key, lay in sorted(planner.layouts.items()):
        out[key] = {"source": lay.source, "components": [
            {"slice": [c.start, c.stop], "name": c.name, "kind": c.kind, "body": c.body,
             "frame": list(c.frame) if c.frame else None, "ref_frame": list(c.ref_frame) if c.ref_frame else None,
             "precision": c.precision, "is": c.derived_from} for c in lay.components]}
    return out


def inspect_dataset(path: str | Path, options=None, *, check_all: bool = False,
                    progress: bool = False) -> dict[str, Any]:
    """Describe ``path`` and what ``mirror`` would do with it under ``options``
    (:class:`mirrorgen.mirror.builder.MirrorOptions`). The mirror is dry-run on the first demo
    (every demo with ``check_all``); problems are collected in ``"problems"`` (``severity``
    error: mirror would fail; warning: it would run, but look). Only an unreadable file, one
    without demos or without readable ``env_args`` raises."""
    path = Path(path)
    file = str(path)
    options = options or MirrorOptions()
    problems = _Problems()
    builder = TwinBuilder(path, options)  # a bad --rule is the user's to fix: raises
    with dataset.open_dataset(path) as f:
        names = dataset.require_demos(f, file)
        facts = _facts(f, names, builder, problems, file)
        # the mirror's own plan, with keys that have no rule left out so it can check the rest
        unknown = tuple(k["path"] for k in facts["keys"] if k["role"] is None)
        derived = {k["path"] for k in facts["keys"] if k["role"] == "derived"}
        planner, planned = _plan_around(path, options, tuple(options.drop) + unknown, derived, f, problems, file)
        if planned and planner.two_arm:  # the keys' roles are the two-arm plan's, not the single-arm table's
            for k in facts["keys"]:
                if k["path"] in planner.roles:
                    k["role"], k["rule_source"] = planner.roles[k["path"]], "two-arm rule"
                    if k["role"] == "two_arm":
                        k["rule"] = "mirrored from the partner robot's key (mirrorgen.mirror.two_arm)"
        scene_info = _scene(planner, f["data"][names[0]], names[0], options, problems, file)
        env_notes = _environment_notes(f, facts["env_name"])
        if scene_info is not None:  # shown with the scene's notes
            scene_info["warnings"] = [*scene_info["warnings"], *env_notes]
        reference = _reference(planner, f, options, problems, file) if planned else None
        dry = (_dry_run(planner, f, names, check_all, progress, problems, file) if planned else
               {"demos": [], "failed": [], "slack_min_rad": None, "slack_joint": None, "slack_demo": None})
        size = path.stat().st_size
    facts["layouts"] = _layouts(planner) if planned else {}
    settings = {"camera": options.camera, "normal": options.normal, "point": options.point,
                "rules": list(options.rules), "drop": list(options.drop), "recentre": options.recentre,
                "centre": options.centre, "object_layout": options.object_layout,
                "arm": options.arm}
    return {"file": file, "size_bytes": size, **facts, "settings": settings, "scene": scene_info,
            "environment_notes": env_notes,
            "recentre_reference": reference, "dry_run": dry,
            "would_mirror": not any(p["severity"] == ERROR for p in problems), "problems": list(problems)}
