"""The checks of issue #14 for one robot's recording and its twin, in real robosuite.

Used in-process by tests/test_robots.py (main venv, mujoco 3) and run as a script in the
mujoco 2.3.7 venv for the Sawyer (robosuite 1.4.1 loads its meshes only there)::

    python tests/robot_checks.py --robot Sawyer --demos 2 --dir DIR [--task Square_D0]   # one JSON row
    python tests/robot_checks.py --robot Sawyer --dir DIR --source REC.hdf5 --arm mirror_image

For each demo:

* the original replays open loop in its own scene (``model_file``, ``states[0]``, ``actions``),
  and the twin in the mirrored scene; success at any step, as robomimic counts it;
* the twin's grip-site path against its own ``next_obs/robot0_eef_pos`` (the reflected path),
  up to the first gripper-close action (the first contact with the object);
* every low-dim key of the twin against robosuite's own observation of the twin's states
  (``obs[t]`` at ``states[t]``, ``next_obs[t]`` at ``states[t + 1]``): 1e-9 for float64
  keys, 2e-6 for the float32 ``object`` components, as tests/test_sensor_exact.py.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import h5py
import numpy as np

FLOAT64_TOL = 1e-9
FLOAT32_TOL = 2e-6


def planned_layouts(src) -> dict:
    """The ``obs/`` layouts ``mirror`` resolves for ``src`` (the shipped table's, or derived from
    its first demo where the table has none, as for Threading_D0): which ``obs/object``
    components robosuite computes in float32."""
    from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder

    builder = TwinBuilder(src, MirrorOptions())
    with h5py.File(src, "r") as f:
        builder.plan(f)
    return builder.layouts


def tolerances(layouts: dict, key: str, width: int) -> np.ndarray:
    """1e-9 for every column of ``obs/<key>``, 2e-6 for the components its layout marks float32."""
    tol = np.full(width, FLOAT64_TOL)
    lay = layouts.get(f"obs/{key}")
    if lay is not None:
        for c in lay.components:
            if c.precision == "float32":
                tol[c.slice] = FLOAT32_TOL
    return tol


def replay(env, grp, servo: bool = False) -> tuple[bool, float, float, np.ndarray, int]:
    """(success, max grip-site deviation from ``next_obs/robot0_eef_pos`` before the first close
    action and over the whole demo (m), the replayed grip-site path (T, 3), the first close step).
    A twin replays in its own world (:func:`mirrorgen.validators.servo.start_in_twin_world`)."""
    from mirrorgen.validators.record import load_model_xml, reset_to_state
    from mirrorgen.validators.servo import start_in_twin_world

    load_model_xml(env, grp.attrs["model_file"])
    reset_to_state(env, grp["states"][0])
    first = start_in_twin_world(env, grp.attrs["model_file"], grp["states"][0], grp.attrs.get("mirrorgen_first_action"))
    site = env.sim.model.site_name2id("gripper0_grip_site")
    target, actions = grp["next_obs/robot0_eef_pos"][()], grp["actions"][()]
    close = int(np.argmax(actions[:, 6] > 0)) if np.any(actions[:, 6] > 0) else len(actions)
    ok, err, path = False, [], []
    if servo:
        from mirrorgen.io.dataset import action_space
        from mirrorgen.validators.servo import hold_nullspace_posture, servo_action, site_poses, twin_nullspace_posture

        if first is None:
            hold_nullspace_posture(env, twin_nullspace_posture(grp.attrs["model_file"], grp["states"][0]))
        space = action_space(json.loads(grp.file["data"].attrs["env_args"]))
        poses = site_poses(env, grp["states"][()])
        scale = np.asarray(space.output_max, dtype=np.float64)
    for t, a in enumerate(actions):
        if t == 0 and first is not None:
            a = first
        if servo and t > 0:
            a = servo_action(env, a, (poses[0][t], poses[1][t]), scale, space.arm_dims)
        env.step(a)
        env.sim.forward()
        path.append(env.sim.data.site_xpos[site].copy())
        err.append(float(np.linalg.norm(path[-1] - target[t])))
        ok = ok or bool(env._check_success())
    return ok, max(err[:close + 1]), max(err), np.array(path), close


def reflected_gap(plane, orig_path: np.ndarray, twin_path: np.ndarray, close: int) -> float:
    """Max distance (m) between the twin's replayed grip-site path and the reflection of the
    original's replayed path, up to the first close action: what the mirror adds to what
    replaying costs either demo (non-Panda originals do not replay bit for bit)."""
    return float(np.linalg.norm(plane.reflect_points(orig_path[:close + 1]) - twin_path[:close + 1], axis=1).max())


def sensor_error(env, grp, layouts: dict) -> tuple[float, str]:
    """Worst |twin - robosuite| over every low-dim key, relative to its tolerance (<= 1 passes),
    and the key and row where it is (``layouts``: :func:`planned_layouts` of the source)."""
    from mirrorgen.validators.record import load_model_xml, observation_at

    load_model_xml(env, grp.attrs["model_file"])
    rows = [observation_at(env, s) for s in grp["states"][()]]
    worst, where = 0.0, ""
    for key in rows[0]:
        want = np.stack([r[key] for r in rows])
        tol = tolerances(layouts, key, want.shape[1])
        for part, got, ref in (("obs", grp[f"obs/{key}"][()], want), ("next_obs", grp[f"next_obs/{key}"][:-1], want[1:])):
            rel = np.abs(got - ref) / tol
            if rel.size and float(rel.max()) > worst:
                worst, where = float(rel.max()), f"{part}/{key}[{int(np.argmax(rel.max(axis=1)))}]"
    return worst, where


def check(src: Path, twin: Path, demos: int | None = None, servo: bool = False) -> dict:
    """Every check for one robot (its first ``demos`` demos): a JSON-serialisable row. With
    ``servo`` the twins are also replayed goal-consistently (mirrorgen.validators.servo)."""
    from mirrorgen.validators.envs import make_env
    from mirrorgen.validators.servo import scene_of

    t0 = time.perf_counter()
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        env_args = json.loads(fs["data"].attrs["env_args"])
        env = make_env(env_args, render_cameras=False)
        try:
            names = sorted(fs["data"], key=lambda n: int(n.split("_")[1]))[:demos]
            orig = [replay(env, fs["data"][n]) for n in names]
            twins = [replay(env, ft["data"][n]) for n in names]
            servoed = [replay(env, ft["data"][n], servo=True) for n in names] if servo else []
            plane = scene_of(fs["data"][names[0]].attrs["model_file"]).plane
            gaps = [reflected_gap(plane, o[3], t[3], o[4]) for o, t in zip(orig, twins)]
            servo_gaps = [reflected_gap(plane, o[3], t[3], o[4]) for o, t in zip(orig, servoed)]
            layouts = planned_layouts(src)
            sensors = [sensor_error(env, ft["data"][n], layouts) for n in names]
        finally:
            env.close()
        attrs = [dict(ft["data"][n].attrs) for n in names]
        prov = json.loads(ft["data"].attrs["mirrorgen"])
        images = [b["kind"] for b in prov.get("mirror_images", [])]
    worst = max(sensors, key=lambda s: s[0])
    return {
        "robot": env_args["env_kwargs"]["robots"][0], "demos": len(names),
        "original_success": float(np.mean([o[0] for o in orig])),
        "twin_success": float(np.mean([t[0] for t in twins])),
        "pre_contact_mm": 1000 * max(t[1] for t in twins), "whole_demo_mm": 1000 * max(t[2] for t in twins),
        "original_pre_contact_mm": 1000 * max(o[1] for o in orig),
        "pre_contact_vs_reflected_replay_mm": 1000 * max(gaps),
        "servo_success": float(np.mean([t[0] for t in servoed])) if servo else None,
        "servo_pre_contact_vs_reflected_replay_mm": 1000 * max(servo_gaps) if servo else None,
        "sensor_rel_err": worst[0], "sensor_worst_at": worst[1],
        "arm_mirror": str(prov.get("arm_mirror", "joint_map")),
        "gripper_mirror": "mirror image" if {"gripper", "robot"} & set(images) else "joint map",
        "ik_error_mm": max(float(a.get("mirrorgen_ik_error_mm", 0.0)) for a in attrs),
        "ik_error_deg": max(float(a.get("mirrorgen_ik_error_deg", 0.0)) for a in attrs),
        "check_seconds": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", required=True)
    ap.add_argument("--task", default="Lift", help="Lift (cube on the left) or a task recorded on any side")
    ap.add_argument("--demos", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dir", type=Path, required=True)
    ap.add_argument("--servo", action="store_true", help="also replay the twins goal-consistently")
    ap.add_argument("--arm", default="auto", choices=["auto", "mirror_image"], help="mirror's --arm")
    ap.add_argument("--source", type=Path, help="check this recording instead of recording one")
    a = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from mirrorgen.commands.twin import MirrorOptions, mirror_file
    from mirrorgen.validators.record import record_dataset

    stem = f"{a.task.lower()}_{a.robot}"
    src, twin = a.dir / f"{stem}.hdf5", a.dir / f"{stem}_{a.arm}_twin.hdf5"
    rec = {"seconds": 0.0}
    if a.source is not None:
        src = a.source
    else:
        rec = record_dataset(src, a.task, a.demos, side="left" if a.task == "Lift" else "any", seed=a.seed,
                             robot=a.robot, progress=False, overwrite=True)
    t0 = time.perf_counter()
    mirror_file(src, twin, MirrorOptions(arm=a.arm), progress=False)
    mirror_seconds = time.perf_counter() - t0
    row = check(src, twin, servo=a.servo)
    import mujoco
    import robosuite

    row.update(record_seconds=round(rec["seconds"], 1), mirror_seconds=round(mirror_seconds, 1),
               mujoco=mujoco.__version__, robosuite=robosuite.__version__)
    json.dump(row, sys.stdout)


if __name__ == "__main__":
    main()
