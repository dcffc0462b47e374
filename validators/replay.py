"""`mirrorgen validate --replay`: execute a twin's demos in robosuite and keep the ones that work.

Per demo (one environment per worker, built once from ``env_args``): load the demo's
``model_file`` (:func:`~mirrorgen.validators.record.load_model_xml`), set ``states[0]``, step
``actions`` open loop; success is ``env._check_success()`` at any step (``success_at="any"``) or
at the last step (``"end"``). Successful demos are written to KEPT as a standard robomimic file
whose states, low-dim observations, rewards and dones come from the replay itself
(``states[t]`` before ``actions[t]``, ``obs[t]`` at ``states[t]``, ``next_obs[t]`` at the state
after it; :func:`~mirrorgen.validators.record._extract`).

Some environments keep task state outside the sim (computed in Python at construction);
:func:`environment_notes` finds the array attributes the success check reads and reports them,
because a mirrored ``model_file`` does not move them.

A demo whose simulation breaks (MuJoCo flags it unstable: ``mjWARN_BADQACC`` and friends, after
which MuJoCo silently resets the state; a non-finite state; any exception from ``env.step``)
fails with ``error`` in its row, and the run goes on with the next demo in a cleanly reloaded
(after an exception: rebuilt) environment. Finished demos are checkpointed
(:mod:`mirrorgen.io.checkpoint`) so that ``resume=True`` continues an interrupted run.
"""
from __future__ import annotations

import contextlib
import inspect
import json
import logging
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import h5py
import numpy as np

from mirrorgen import __version__
from mirrorgen.io import dataset
from mirrorgen.io.atomic import atomic_output, clean_stale_temporaries, refuse_input_as_output
from mirrorgen.io.checkpoint import Checkpoint
from mirrorgen.io.hdf5 import decode, read_provenance
from mirrorgen.io.robomimic_writer import RobomimicWriter
from mirrorgen.progress import progress_bar
from mirrorgen.errors import MirrorgenError, UsageError

log = logging.getLogger("mirrorgen")

GRIP_SITE = "gripper{}_grip_site"  # robot i's
SUCCESS_AT = ("any", "end")

#: what is known about environments' Python-side state, by env-name prefix
KNOWN_NOTES = {
    "PickPlace": ("not mirrored: the twin's env_args hold bin1_pos/bin2_pos at the bins' reflections, but the "
                  "success check (not_in_bin) gives each object the quadrant of bin2 its id says, which the mirror "
                  "maps onto another"),
    "NutAssembly": "fine: peg positions are read from the sim",
    "Stack": "fine: success is read from the sim",
    "Lift": "fine: success is read from the sim",
}


# ---------------------------------------------------------------------------------------------
# environments
# ---------------------------------------------------------------------------------------------

def build_env(env_args: dict, *, render: bool):
    """The replay env for ``env_args``; envs robosuite does not know are looked up in mimicgen."""
    from mirrorgen.validators.envs import ensure_env_registered, make_env

    ensure_env_registered(env_args.get("env_name"))
    return make_env(env_args, render_cameras=render, hard_reset=False)


def version_note(env_args: dict) -> str | None:
    from mirrorgen.validators.envs import import_robosuite

    have = import_robosuite().__version__
    want = env_args.get("env_version")
    if want and str(want) != str(have):
        return f"dataset recorded with robosuite {want}, replaying with {have}: results may differ"
    return None


def _python_constants(env) -> list[str]:
    """Array attributes of ``env`` read (directly or one call deep) by ``_check_success``."""
    cls = type(env)
    seen, names, written = set(), set(), set()
    todo = ["_check_success"]
    depth = 0
    while todo and depth < 3:
        nxt = []
        for meth in todo:
            if meth in seen:
                continue
            seen.add(meth)
            fn = getattr(cls, meth, None)
            if fn is None:
                continue
            try:
                src = inspect.getsource(fn)
            except (OSError, TypeError):
                continue
            written |= set(re.findall(r"self\.(\w+)\s*(?:\[[^\]]*\])?\s*=[^=]", src))
            for attr, call in re.findall(r"self\.(\w+)\s*(\()?", src):
                if call:
                    nxt.append(attr)
                else:
                    names.add(attr)
        todo, depth = nxt, depth + 1
    out = []
    for attr in sorted(names):
        if attr in ("sim", "robots", "model", "objects") or attr in written:  # state the check itself updates
            continue
        try:
            v = getattr(env, attr)
        except Exception:
            continue
        if isinstance(v, np.ndarray) and v.dtype.kind == "f" and v.size >= 2:
            out.append(attr)
    return out


def environment_notes(env, env_args: dict, scene=None, plane=None) -> dict[str, Any]:
    """What the success check reads besides the sim, and whether the mirror moves it.

    Python-side 3-vectors are treated as world points: on the mirror plane they are
    invariant (e.g. Stack's ``table_offset``, y = 0), off it they stay where the original
    scene had them (PickPlace's ``bin2_pos``) and the mirrored task is judged against them.
    Those named ``*size`` are extents (Coffee's ``pod_size``, ``pod_holder_size``: a radius and
    a half height): invariant when the reflection maps each world axis onto itself."""
    name = env_args.get("env_name", "")
    notes: dict[str, Any] = {"env_name": name}
    if plane is None and scene is not None:
        plane = scene.plane
    consts = []
    for attr in _python_constants(env):
        v = np.asarray(getattr(env, attr), dtype=np.float64)
        inv = None
        if plane is not None and v.shape == (3,) and attr.endswith("size"):
            inv = bool(np.linalg.norm(np.abs(plane.linear) @ v - v) < 1e-6)
        elif plane is not None and v.shape == (3,):
            inv = bool(np.linalg.norm(plane.reflect_points(v[None])[0] - v) < 1e-6)
        consts.append({"name": attr, "value": np.round(v, 6).tolist(), "mirror_invariant": inv})
    notes["python_side_state"] = consts
    moved = [c["name"] for c in consts if c["mirror_invariant"] is not True]
    known = next((v for k, v in KNOWN_NOTES.items() if name.startswith(k)), None)
    if moved:  # judged at each twin state's reflection (reflected_success)
        from mirrorgen.scene.reset_placements import placements_for, success_note

        placed = {p.kwarg for p in placements_for(name)} & set(moved)
        why = (f"{', '.join(sorted(placed))} at the reflection in the twin's env_args, but {success_note(name)}"
               if placed and success_note(name) else "which the twin's model_file cannot move")
        notes["success_check"] = (f"judged at the reflection of each twin state: the success check reads "
                                  f"{', '.join(moved)} (Python-side constants off the mirror plane; {why})")
        notes["success_reflected"] = moved
    elif known and known.startswith("not mirrored"):
        notes["success_check"] = known
    elif consts:
        notes["success_check"] = (f"fine: Python-side {', '.join(c['name'] for c in consts)} "
                                  "lie on the mirror plane")
    else:
        notes["success_check"] = known or "fine: the success check reads only the sim"
    v = version_note(env_args)
    if v:
        notes["version"] = v
    if scene is not None:
        notes["chiral_objects"] = list(scene.chiral_objects)
        notes["chiral_fixed_bodies"] = list(scene.chiral_fixed_bodies)
        notes["mirror_images"] = [b.body for b in scene.mirror_images]
        notes["arm_mirror"] = scene.arm_mirror
        if scene.arm_mirror == "ik":
            notes["images"] = (f"{scene.ik_reason}: the twin's arm joints come from IK, so its flipped camera images "
                               "show a mirror-image arm that its states do not hold; --render re-renders the true "
                               "images in the mirrored scene")
    return notes


# ---------------------------------------------------------------------------------------------
# one demo
# ---------------------------------------------------------------------------------------------

#: MuJoCo warnings after which it has reset the simulation (``mj_checkPos/Vel/Acc``)
UNSTABLE_WARNINGS = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC")


class SimulationUnstable(Exception):
    """MuJoCo flagged the simulation as unstable during a step (it then resets the state)."""


def _warning_counts(env) -> list[tuple[str, int, int]]:
    import mujoco

    data = getattr(env.sim.data, "_data", env.sim.data)
    out = []
    for name in UNSTABLE_WARNINGS:
        idx = int(getattr(mujoco.mjtWarning, name))
        out.append((name, idx, int(data.warning[idx].number)))
    return out


def _check_stable(env, before: list[tuple[str, int, int]], step: int) -> None:
    """Raise :class:`SimulationUnstable` if MuJoCo warned since ``before`` or the state is not finite."""
    import mujoco

    data = getattr(env.sim.data, "_data", env.sim.data)
    for name, idx, n0 in before:
        w = data.warning[idx]
        if int(w.number) > n0:
            what = name[len("mjWARN_BAD"):]
            model = getattr(env.sim.model, "_model", env.sim.model)
            where = f"{'qpos index' if what == 'QPOS' else 'DOF'} {int(w.lastinfo)}"
            if what in ("QVEL", "QACC") and 0 <= w.lastinfo < model.nv:
                joint = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(model.dof_jntid[w.lastinfo]))
                where += f" ({joint})" if joint else ""
            raise SimulationUnstable(f"simulation unstable at step {step}: MuJoCo {name}, NaN, Inf or huge "
                                     f"value in {what} at {where}")
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
        raise SimulationUnstable(f"simulation unstable at step {step}: non-finite qpos/qvel")


def _mujoco_warning(message: str) -> None:
    """MuJoCo's own warning text goes to the log (by default it prints to stdout, which would
    corrupt ``--json``, and appends to MUJOCO_LOG.TXT in the working directory)."""
    log.debug("MuJoCo warning: %s", message.strip())


def sync_reset_placements(env, plane=None) -> dict[str, np.ndarray]:
    """Set the env's Python-side reset placements (PickPlace's ``bin1_pos``/``bin2_pos``,
    :mod:`mirrorgen.scene.reset_placements`) to where its model has their bodies now (with
    ``plane``: to their reflections), as an env built from that scene's own ``env_args`` has
    them; return the values they had. A replay loads each file's ``model_file`` into one env,
    built from the twin's ``env_args``: the source's demos (``--baseline``) are judged against
    the source's bins, a twin's reflected states against the reflection of its own."""
    from mirrorgen.scene.reset_placements import placements_for

    old = {}
    for p in placements_for(type(env).__name__):
        if not hasattr(env, p.kwarg):
            continue
        pos = np.array(env.sim.model.body_pos[env.sim.model.body_name2id(p.body)], dtype=np.float64)
        old[p.kwarg] = getattr(env, p.kwarg)
        setattr(env, p.kwarg, plane.reflect_points(pos[None])[0] if plane is not None else pos)
    return old


def reflected_success(env, scene, goal=None):
    """A success check of the mirrored task for an env whose own check reads Python-side
    constants off the mirror plane (PickPlace's ``bin2_pos``, which the twin's ``model_file``
    cannot move): ``goal(env)`` (default robosuite's check) at the reflection of the env's
    current state (the twin's state mirrored back with ``scene``, the twin's own scene), and the
    Python-side reset placements at the reflection of the bodies they place
    (:func:`sync_reset_placements`), both put back after."""
    from mirrorgen.scene.states import mirror_states
    from mirrorgen.validators.record import reset_to_state

    goal = goal or (lambda e: e._check_success())

    def check() -> bool:
        x = env.sim.get_state().flatten()
        reset_to_state(env, mirror_states(x, scene))
        placed = sync_reset_placements(env, scene.plane)  # the reflection of the twin's bins: the source's
        try:
            return bool(goal(env))
        finally:
            for k, v in placed.items():
                setattr(env, k, v)
            reset_to_state(env, x)
    return check


def _play(env, actions: np.ndarray, ref: np.ndarray | None, at: list[int], servo=None, success=None, first=None):
    """Step ``actions`` open loop from the env's current state: the states after each step
    (first the start), the steps at which the task succeeded (``success()``, default robosuite's
    check), and the largest distance (m) of a robot's grip site from ``ref`` (``(T, robots, 3)``,
    each robot's ``next_obs`` eef positions). ``at[0]`` is the step being run. ``servo`` (the twin's grip-site poses, scale,
    arm dims) re-expresses each action after the first against the pose reached
    (:mod:`mirrorgen.validators.servo`); ``actions`` then receives the actions stepped. ``first``
    is stepped instead of ``actions[0]`` (a twin in its own world: ``actions[0]`` stays the
    file's, which robomimic's playback steps)."""
    from mirrorgen.validators.servo import servo_action

    success = success or env._check_success
    warned = _warning_counts(env)
    sids = [env.sim.model.site_name2id(GRIP_SITE.format(i)) for i in range(len(env.robots))]
    rec = [env.sim.get_state().flatten()]
    succ_steps, dev = [], 0.0
    for t, a in enumerate(actions):
        at[0] = t
        if servo is not None and t > 0:
            a = actions[t] = servo_action(env, a, (servo[0][t], servo[1][t]), servo[2], servo[3])
        env.step(first if t == 0 and first is not None else a)
        _check_stable(env, warned, t)
        env.sim.forward()
        rec.append(env.sim.get_state().flatten())
        if bool(success()):
            succ_steps.append(t)
        if ref is not None:
            dev = max(dev, float(np.linalg.norm(env.sim.data.site_xpos[sids] - ref[t], axis=-1).max()))
    at[0] = len(actions)
    return rec, succ_steps, dev


def _judge(row: dict[str, Any], succ_steps: list[int], n: int, success_at: str) -> None:
    """``success`` (any step, or the last with ``success_at="end"``), the first success and why not."""
    row["steps"] = int(n)
    row["first_success_step"] = succ_steps[0] if succ_steps else None
    final = bool(succ_steps) and succ_steps[-1] == n - 1
    row["success"] = final if success_at == "end" else bool(succ_steps)
    if not row["success"]:
        row["reason"] = ("not successful at the last step" if success_at == "end" and succ_steps
                         else "task never succeeded")


def replay_demo(env, grp: h5py.Group, name: str, *, success_at: str = "any", keep: bool = True,
                cameras: Sequence[str] = (), scene_cache: dict | None = None, servo: bool = False,
                reflect: bool = False) -> dict[str, Any]:
    """Replay one demo group. Returns the per-demo report row, plus ``arrays`` (for KEPT)
    when ``keep`` and it succeeded. ``servo``: the goal-consistent replay
    (:mod:`mirrorgen.validators.servo`); KEPT then holds the actions stepped. ``reflect``: a
    twin whose env's success check reads Python-side constants off the mirror plane, judged by
    :func:`reflected_success`.

    A broken replay fails the demo, never the run: ``error`` (also ``reason``) says why
    (``simulation unstable at step t: ...``, ``simulator error at step t: Type: first line``, or
    the demo's data error) and ``steps`` counts the steps completed. After an exception from the
    simulator the row carries ``_env_suspect`` (popped by the worker, which rebuilds its env)."""
    from mirrorgen.validators.record import extract_rendered, load_model_xml, reset_to_state

    t0 = time.perf_counter()
    row: dict[str, Any] = {"name": name, "success": False, "steps": 0, "first_success_step": None,
                           "max_eef_deviation_mm": None, "reason": None, "joint_limit_slack_min": None,
                           "error": None}
    at = [0]  # the step being run, for the error of a broken replay
    try:
        xml = dataset.model_xml(grp, demo=name)
        actions = grp["actions"][()]
        states = grp["states"][()]
        arms = len(env.robots)  # two arms: each arm's slack is not computed yet (as inspect)
        row["joint_limit_slack_min"] = _slack(xml, states, scene_cache) if arms == 1 else None
        keys = [f"next_obs/robot{i}_eef_pos" for i in range(arms)]
        ref = np.stack([grp[k][()] for k in keys], axis=1) if all(k in grp for k in keys) else None
        load_model_xml(env, xml)
        sync_reset_placements(env)  # the success check's bins where this file's model_file has them
        reset_to_state(env, states[0])
        first = None
        if arms == 1:   # a twin replays in its own world: the controller starts at the twin of init_qpos
            from mirrorgen.validators.servo import hold_nullspace_posture, start_in_twin_world, twin_nullspace_posture

            first = start_in_twin_world(env, xml, states[0], grp.attrs.get("mirrorgen_first_action"))
            if servo and first is None:   # a twin written before mirrorgen_first_action
                hold_nullspace_posture(env, twin_nullspace_posture(xml, states[0]))
        judge = reflected_success(env, _scene(xml, scene_cache)) if reflect else None
        rec, succ_steps, dev = _play(env, actions, ref, at, _servo_args(env, grp, states) if servo else None, judge,
                                     first=first)
        _judge(row, succ_steps, len(actions), success_at)
        row["max_eef_deviation_mm"] = round(dev * 1000.0, 3) if ref is not None else None
        if row["success"] and keep:
            obs, next_obs, rewards, dones = extract_rendered(env, np.array(rec), cameras)
            row["arrays"] = {"states": np.array(rec[:-1]), "actions": actions, "obs": obs, "next_obs": next_obs,
                             "rewards": rewards, "dones": dones, "model_file": xml}
    except MirrorgenError as exc:
        row["error"] = exc.one_line()
    except SimulationUnstable as exc:
        row["error"], row["steps"] = str(exc), at[0]
    except Exception as exc:  # a simulator error in this demo: it fails, the run goes on
        first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        row["error"], row["steps"] = f"simulator error at step {at[0]}: {type(exc).__name__}: {first}", at[0]
        row["_env_suspect"] = True
    if row["error"] is not None:
        row.pop("arrays", None)
        row["success"], row["reason"] = False, row["error"]
        row["first_success_step"] = row["max_eef_deviation_mm"] = None
    row["seconds"] = round(time.perf_counter() - t0, 3)
    return row


def _servo_args(env, grp: h5py.Group, states: np.ndarray):
    """The twin's grip-site poses at its states, the controller's output scale and arm dims."""
    from mirrorgen.validators.servo import site_poses

    space = dataset.action_space(json.loads(decode(grp.file["data"].attrs["env_args"])))
    pos, rot = site_poses(env, states)
    return pos, rot, np.asarray(space.output_max, dtype=np.float64), space.arm_dims


def _scene(xml: str, cache: dict | None):
    """The :class:`~mirrorgen.scene.model.SceneModel` of ``xml`` (the last one kept in ``cache``)."""
    from mirrorgen.scene.model import SceneModel

    cache = {} if cache is None else cache
    key = hash(xml)
    if key not in cache:
        cache.clear()
        cache[key] = SceneModel.from_xml(xml)
    return cache[key]


def _slack(xml: str, states: np.ndarray, cache: dict | None) -> float | None:
    from mirrorgen.scene.states import mirror_limit_slack

    s = mirror_limit_slack(states, _scene(xml, cache))
    v = float(np.min(s)) if s.size else float("inf")
    return None if not np.isfinite(v) else round(v, 6)


# ---------------------------------------------------------------------------------------------
# workers
# ---------------------------------------------------------------------------------------------
def _init(env_args: dict, render: bool, cameras: Sequence[str], success_at: str, xml0: str = "",
          plane: dict | None = None, servo: str | None = None) -> dict[str, Any]:
    """Once per worker: the environment is built here, never per demo (only again after a
    simulator exception, see :func:`_task`), and the report's environment notes are read from
    it while it is fresh (the parent builds no env of its own; :data:`NOTES_ITEM`). A failure
    to build it is raised by the worker's first task: raised here it would break a process
    pool without its message."""
    import os

    import mujoco

    os.environ.setdefault("MUJOCO_GL", "egl")
    state = {"files": {}, "cameras": tuple(cameras), "success_at": success_at, "scenes": {},
             "env_args": env_args, "render": render, "mj_warning": mujoco.get_mju_user_warning(),
             "env": None, "init_error": None, "servo": servo}  # servo: the twin's path, or None
    mujoco.set_mju_user_warning(_mujoco_warning)
    try:
        state["env"] = _new_env(state)
        state["notes"] = _notes(state["env"], env_args, xml0, plane)
    except Exception as exc:  # noqa: BLE001  (re-raised by _task, in the parent's order of results)
        state["init_error"] = exc
    return state


def _notes(env, env_args: dict, xml0: str, plane: dict | None) -> dict[str, Any]:
    """:func:`environment_notes` of a freshly built ``env`` for the twin's first ``model_file``
    and the provenance's mirror plane (``{"normal": ..., "point": ...}``)."""
    from mirrorgen.scene.model import SceneModel

    scene = None
    try:  # one arm's analysis (two arms: robot0's would call robot1 a mirror image)
        scene = SceneModel.from_xml(xml0) if xml0 and len(env.robots) == 1 else None
    except MirrorgenError:
        pass
    mirror_plane = None
    if isinstance(plane, dict):
        from mirrorgen.geometry.reflection import Plane

        mirror_plane = Plane.from_normal_point(plane["normal"], plane["point"])
    return environment_notes(env, env_args, scene, mirror_plane)


def _new_env(state: dict[str, Any]):
    env = build_env(state["env_args"], render=state["render"])
    cam_obs = [f"{c}_image" for c in state["cameras"]]
    if cam_obs:
        from mirrorgen.validators.record import set_cameras_enabled

        set_cameras_enabled(env, cam_obs, False)  # render only when extracting kept demos
    return env


#: the first item of every run's task stream: its result is the worker's environment notes
NOTES_ITEM = ("notes", "", False)


def _task(state: dict[str, Any], item: tuple[str, str, bool]) -> dict[str, Any]:
    if state["init_error"] is not None:
        raise state["init_error"]
    if item == NOTES_ITEM:
        return state["notes"]
    path, name, keep = item
    files = state["files"]
    if path not in files:
        files[path] = h5py.File(path, "r")
    twins = state.setdefault("twins", {})
    if path not in twins:  # once per file: a twin carries mirrorgen's provenance
        twins[path] = read_provenance(files[path]) is not None
    row = replay_demo(state["env"], files[path]["data"][name], name, success_at=state["success_at"], keep=keep,
                      cameras=state["cameras"] if keep else (), scene_cache=state["scenes"],
                      servo=bool(state["servo"]) and path == state["servo"],
                      reflect=twins[path] and bool(state["notes"].get("success_reflected")))
    if row.pop("_env_suspect", False):
        # an exception inside robosuite/MuJoCo can leave Python-side env state half-updated:
        # the next demo gets a new env (the same as every worker's, so results stay identical)
        with contextlib.suppress(Exception):
            state["env"].close()
        state["env"] = _new_env(state)
    return row


def _close_worker(state: dict[str, Any]) -> None:
    import mujoco

    for f in state["files"].values():
        f.close()
    if state["env"] is not None:
        state["env"].close()
    mujoco.set_mju_user_warning(state["mj_warning"])


def _run(tasks: list[tuple[str, str, bool]], init_args: tuple, workers: int,
         executor: str = "local", ray_address: str | None = None) -> Iterator[dict[str, Any]]:
    """Results in task order."""
    from mirrorgen.executor import ordered_map

    return ordered_map(_init, init_args, _task, tasks, workers=workers, close=_close_worker, executor=executor,
                       ray_address=ray_address)


# ---------------------------------------------------------------------------------------------
# the whole file
# ---------------------------------------------------------------------------------------------

#: report fields that say when and how fast a run went, not what it found: a resumed run's
#: report equals an uninterrupted one's except these (top level), each demo row's ``seconds``
#: (``demos`` and ``baseline.demos``) and ``settings.workers`` / ``settings.executor``
TIMING_FIELDS = ("seconds", "seconds_per_demo")


@dataclass
class _TwinFacts:
    """What a replay reads from the twin before any worker starts."""

    names: list[str]
    env_args: dict[str, Any]
    prov: dict[str, Any] | None
    xml0: str
    mask: dict[str, list[str]]
    data_attrs: dict[str, Any]


def _read_twin(twin: Path, demos: Sequence[str] | None) -> _TwinFacts:
    with dataset.open_dataset(twin) as f:
        names = list(demos) if demos else dataset.require_demos(f, str(twin))
        prov = read_provenance(f)
        if prov is None:
            log.warning("warning: %s has no mirrorgen provenance: replaying it as a plain dataset", twin)
        return _TwinFacts(
            names, dataset.env_args(f, str(twin)), prov,
            dataset.model_xml(f["data"][names[0]], required=False) or "",
            {k: [decode(n) for n in f["mask"][k][()]] for k in f["mask"]} if "mask" in f else {},
            {k: v for k, v in f["data"].attrs.items() if k not in ("total", "env_args", "mirrorgen")})


def _render_cameras(env_args: dict[str, Any], render: bool) -> tuple[str, ...]:
    """The cameras ``--render`` re-renders (none without it)."""
    cams = env_args.get("env_kwargs", {}).get("camera_names") or []
    cams = [cams] if isinstance(cams, str) else list(cams)
    use_cams = bool(env_args.get("env_kwargs", {}).get("use_camera_obs", False)) and bool(cams)
    if render and not use_cams:
        raise UsageError("--render: the dataset's env_args have no camera observations to re-render")
    return tuple(cams) if render else ()


def _baseline_names(baseline, env_args: dict[str, Any], names: list[str]) -> list[str]:
    """The twin's demos that ``--baseline`` has too (its originals, replayed side by side)."""
    if baseline is None:
        return []
    with dataset.open_dataset(baseline) as b:
        b_args = dataset.env_args(b, str(baseline))
        if b_args.get("env_name") != env_args.get("env_name"):
            raise MirrorgenError(f"--baseline is a {b_args.get('env_name')} dataset, the twin is "
                                 f"{env_args.get('env_name')}", file=str(baseline))
        have = set(dataset.demo_names(b))
    return [n for n in names if n in have]


def _check_replay_args(twin: Path, kept, report_path, baseline, success_at: str, resume: bool,
                       overwrite: bool) -> Path | None:
    """The run's settings checked; its primary output (where the checkpoint lives)."""
    if success_at not in SUCCESS_AT:
        raise UsageError(f"--success-at must be one of {', '.join(SUCCESS_AT)}, got {success_at!r}")
    refuse_input_as_output([kept, report_path], [twin, baseline])
    primary = Path(kept) if kept is not None else Path(report_path) if report_path is not None else None
    if resume and primary is None:
        raise UsageError("--resume needs -o KEPT.hdf5 or --report REPORT.json (the checkpoint is kept beside it)")
    if kept is not None and Path(kept).exists() and not overwrite and not resume:
        raise MirrorgenError("output already exists", file=str(kept), hint="pass --overwrite to replace it")
    return primary


class _Collector:
    """The replay's results in task order, each taken from the checkpoint (done by an
    interrupted run) or from the workers (checkpointed as it arrives), and written to KEPT."""

    def __init__(self, n_twin: int, ckpt, done: dict, fresh, writer, tf, render: bool):
        self.n_twin, self.ckpt, self.done, self.fresh = n_twin, ckpt, done, fresh
        self.writer, self.tf, self.render = writer, tf, render
        self.rows: list[dict] = []
        self.base_rows: list[dict] = []
        self.n_ok = 0

    def take(self, i: int) -> None:
        if i in self.done:
            row = dict(self.done[i]["row"])
            arrays = self.ckpt.arrays(i) if self.writer is not None and self.done[i].get("arrays") else None
        else:
            row = next(self.fresh)
            arrays = row.pop("arrays", None)
            if self.ckpt is not None:
                row = self.ckpt.add(i, row, arrays)
        if i >= self.n_twin:
            self.base_rows.append(row)
            return
        self.rows.append(row)
        self.n_ok += bool(row["success"])
        if self.writer is not None and arrays is not None:
            _write_kept(self.writer, self.tf["data"][row["name"]], row["name"], arrays, self.render)

    def collect(self, n_tasks: int, progress: bool) -> None:
        bar = progress_bar(desc="replay", total=n_tasks, enabled=progress)
        try:
            for i in range(n_tasks):
                self.take(i)
                bar.update(1)
                bar.set_postfix(success=f"{self.n_ok / max(1, len(self.rows)):.0%}")
        finally:
            bar.close()
            if self.fresh is not None:
                self.fresh.close()  # stops the workers (also if the loop was left early)


def _resume_or_start(outer: contextlib.ExitStack, primary, resume: bool, meta_of):
    """The checkpoint (None without a primary output), whether it resumes a run, and its meta."""
    if primary is None:
        return None, False, None
    ckpt = outer.enter_context(Checkpoint.acquire(primary))
    meta, resumed = None, False
    if resume:
        meta = meta_of()
        resumed = ckpt.resume(meta)
        if not resumed:
            log.info("%s: no checkpoint to resume, starting from the first demo", primary)
    return ckpt, resumed, meta


def _open_kept(stack: contextlib.ExitStack, kept, twin: Path, facts: _TwinFacts, validation: dict,
               overwrite: bool, kept_published: bool):
    """KEPT's writer and the twin open for its unchanged keys (None, None when not written)."""
    if kept is None or kept_published:
        if kept_published:  # the interrupted run got as far as publishing KEPT
            clean_stale_temporaries(Path(kept))
        return None, None
    provenance = dict(facts.prov or {})
    provenance["validation"] = validation
    attrs = dict(facts.data_attrs)
    attrs["mirrorgen"] = json.dumps(provenance)
    writer = stack.enter_context(RobomimicWriter(kept, facts.env_args, overwrite=overwrite, data_attrs=attrs))
    return writer, stack.enter_context(h5py.File(twin, "r"))


def _write_report(report_path, report: dict[str, Any]) -> None:
    if report_path is not None:
        with atomic_output(report_path, overwrite=True) as tmp:
            Path(tmp).write_text(json.dumps(report, indent=2, default=str))


def _plan_replay(twin: Path, kept, baseline, facts: _TwinFacts, render: bool, success_at: str,
                 servo: bool = False):
    """The cameras to re-render, the tasks (twin demos, then baseline demos), what the kept
    file records about the validation, and the workers' init arguments."""
    cameras = _render_cameras(facts.env_args, render)
    tasks = [(str(twin), n, kept is not None) for n in facts.names]
    tasks += [(str(baseline), n, False) for n in _baseline_names(baseline, facts.env_args, facts.names)]
    validation = {"replayed": str(twin.name), "success_at": success_at, "render": bool(render),
                  "cameras": list(cameras), "robosuite_version": _robosuite_version(),
                  "mirrorgen_version": __version__, "baseline": str(Path(baseline).name) if baseline else None,
                  "servo": bool(servo)}
    plane = facts.prov.get("plane") if facts.prov and isinstance(facts.prov.get("plane"), dict) else None
    return cameras, tasks, validation, (facts.env_args, render, cameras, success_at, facts.xml0, plane,
                                        str(twin) if servo else None)


def replay_file(twin: str | Path, kept: str | Path | None, *, report_path: str | Path | None = None,
                render: bool = False, baseline: str | Path | None = None, success_at: str = "any",
                workers: int = 1, progress: bool = True, overwrite: bool = False,
                demos: Sequence[str] | None = None, resume: bool = False,
                min_success_rate: float | None = None, executor: str = "local",
                ray_address: str | None = None, servo: bool = False) -> dict[str, Any]:
    """Replay every demo of ``twin``; write the successful ones to ``kept``; return the report
    (also written to ``report_path`` as JSON).

    Every finished demo is checkpointed beside the primary output (``kept``, else
    ``report_path``; :mod:`mirrorgen.io.checkpoint`). ``resume=True`` continues an interrupted run
    from there, replaying only the demos it had not finished: KEPT then has the same arrays and
    attributes, and the report the same content, as an uninterrupted run, except the timing
    fields (:data:`TIMING_FIELDS`, each row's ``seconds``, ``settings.workers`` and ``executor``: results do not
    depend on the number of workers, so a resume may use another). It is refused if the inputs
    or settings changed. A run without ``resume`` discards an earlier run's checkpoint; a
    successful run removes its own.
    """
    t0 = time.perf_counter()
    twin = Path(twin)
    primary = _check_replay_args(twin, kept, report_path, baseline, success_at, resume, overwrite)
    facts = _read_twin(twin, demos)
    names = facts.names
    if servo and len(facts.env_args.get("env_kwargs", {}).get("robots") or ()) > 1:
        raise UsageError("--servo is not supported for two-arm files yet", file=str(twin))
    cameras, tasks, validation, init_args = _plan_replay(twin, kept, baseline, facts, render, success_at, servo)
    with contextlib.ExitStack() as outer:
        ckpt, resumed, meta = _resume_or_start(
            outer, primary, resume, lambda: _checkpoint_meta(twin, baseline, kept, tasks, validation))
        # after the checks above, so that a refused resume or an existing output fail at once
        done = ckpt.done if resumed else {}
        todo = [t for i, t in enumerate(tasks) if i not in done]
        # the workers start now: they spawn and build their envs while this process hashes its
        # inputs and creates KEPT (the first result is awaited in the background, see _Started)
        fresh = _Started(_run([NOTES_ITEM, *todo], init_args, workers, executor, ray_address),
                         background=executor == "local" and workers > 1) if todo else None
        if fresh is not None:
            outer.callback(fresh.close)  # stops the workers if anything below fails
        if ckpt is not None and meta is None:
            meta = _checkpoint_meta(twin, baseline, kept, tasks, validation)
        with contextlib.ExitStack() as stack:
            writer, tf = _open_kept(stack, kept, twin, facts, validation, overwrite,
                                    resumed and kept is not None and ckpt.published(kept))
            if ckpt is not None and not resumed:
                if ckpt.has_results():
                    log.warning("warning: discarding the checkpoint of an interrupted run of %s "
                                "(pass --resume to continue it instead)", primary)
                ckpt.start(meta)
            if done:
                log.info("resuming: %d of %d replays were done by the interrupted run", len(done), len(tasks))
            # a worker's notes; with nothing left to replay (a resume of a finished run), a probe env's
            notes = fresh.first() if fresh is not None else _probe_notes(*init_args)
            if notes.get("version"):
                log.warning("warning: %s", notes["version"])
            results = _Collector(len(names), ckpt, done, fresh, writer, tf, render)
            results.collect(len(tasks), progress)
            kept_names = [r["name"] for r in results.rows if r["success"]] if kept is not None else []
            if writer is not None:
                for key, members in facts.mask.items():
                    writer.write_mask(key, [n for n in members if n in kept_names])
        # KEPT is published (renamed into place) here
        if writer is not None and ckpt is not None:
            ckpt.mark_published(kept)
        report = _report(twin, kept, results.rows, results.base_rows, kept_names, notes, baseline=baseline,
                         success_at=success_at, render=render, workers=workers, executor=executor,
                         cameras=cameras, min_success_rate=min_success_rate, t0=t0)
        _write_report(report_path, report)
        if ckpt is not None:
            ckpt.remove()
    return report


def _robosuite_version() -> str:
    """robosuite's version from its install metadata: with workers this process never imports
    robosuite (a slow import, which would delay the first worker)."""
    from importlib import metadata

    try:
        return metadata.version("robosuite")
    except metadata.PackageNotFoundError:  # run from a source tree
        from mirrorgen.validators.envs import import_robosuite

        return import_robosuite().__version__


def _probe_notes(env_args: dict, render: bool, cameras, success_at: str, xml0: str,
                 plane: dict | None, servo: str | None = None) -> dict[str, Any]:
    """Environment notes from a probe env in this process, for a resumed run that has no
    demo left to replay (so no worker that would report them)."""
    probe = build_env(env_args, render=False)
    try:
        return _notes(probe, env_args, xml0, plane)
    finally:
        probe.close()


class _Started:
    """The ordered results of :func:`_run`, begun at once.

    With ``background`` the first result (the notes, :data:`NOTES_ITEM`) is awaited in a
    thread: the pool's first submits spawn the workers (robosuite import and env build,
    seconds each), and meanwhile this process hashes the inputs for the checkpoint and creates KEPT.
    After :meth:`first` the results are read in the calling thread."""

    def __init__(self, results: Iterator[Any], *, background: bool):
        import threading

        self._results = results
        self._first: Any = None
        self._error: BaseException | None = None
        self._thread = None
        if background:
            self._thread = threading.Thread(target=self._read_first, name="mirrorgen-replay-start", daemon=True)
            self._thread.start()

    def _read_first(self) -> None:
        try:
            self._first = next(self._results)
        except BaseException as exc:  # noqa: BLE001  (re-raised in the calling thread by first())
            self._error = exc

    def _join(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        else:
            self._read_first()

    def first(self) -> Any:
        self._join()
        if self._error is not None:
            raise self._error
        return self._first

    def __next__(self) -> Any:
        return next(self._results)

    def close(self) -> None:
        if self._thread is not None:  # a generator cannot be closed while another thread runs it
            self._thread.join()
            self._thread = None
        if hasattr(self._results, "close"):
            self._results.close()


def _checkpoint_meta(twin: Path, baseline, kept, tasks: list[tuple[str, str, bool]],
                     validation: dict[str, Any]) -> dict[str, Any]:
    """What a run's results depend on; a resume is refused if any of it differs."""
    from mirrorgen.io.hdf5 import file_digest

    return {
        "twin": str(twin.resolve()), "twin_digest": file_digest(twin),
        "baseline": str(Path(baseline).resolve()) if baseline else None,
        "baseline_digest": file_digest(baseline) if baseline else None,
        "kept": str(Path(kept).resolve()) if kept is not None else None,
        **{k: validation[k] for k in ("success_at", "render", "cameras", "robosuite_version", "mirrorgen_version",
                                      "servo")},
        "tasks": [["twin" if path == str(twin) else "baseline", name, bool(keep)] for path, name, keep in tasks],
    }


def _report(twin: Path, kept, rows: list[dict], base_rows: list[dict], kept_names: list[str], notes: dict, *,
            baseline, success_at: str, render: bool, workers: int, executor: str, cameras: Sequence[str],
            min_success_rate: float | None, t0: float) -> dict[str, Any]:
    total = len(rows)
    n_ok = sum(bool(r["success"]) for r in rows)
    report: dict[str, Any] = {
        "file": str(twin), "kept_file": str(kept) if kept is not None else None,
        "total": total, "kept": len(kept_names) if kept is not None else n_ok,
        "success_rate": n_ok / total if total else 0.0,
        "settings": {"success_at": success_at, "render": bool(render), "workers": int(workers), "executor": executor,
                     "baseline": str(baseline) if baseline else None, "cameras": list(cameras)},
        "environment": notes,
        "demos": rows,
    }
    if min_success_rate is not None:
        report["settings"]["min_success_rate"] = min_success_rate
    if baseline is not None:
        b_ok = sum(r["success"] for r in base_rows)
        by_name = {r["name"]: r for r in base_rows}
        report["baseline"] = {
            "file": str(baseline), "total": len(base_rows),
            "success_rate": b_ok / len(base_rows) if base_rows else 0.0,
            "demos": base_rows,
        }
        for r in rows:
            b = by_name.get(r["name"])
            r["original_success"] = None if b is None else bool(b["success"])
    secs = [r["seconds"] for r in rows]
    report["seconds"] = round(time.perf_counter() - t0, 3)
    report["seconds_per_demo"] = round(float(np.mean(secs)), 3) if secs else None
    return report


def _write_kept(writer, tgrp: h5py.Group, name: str, arrays: dict, render: bool) -> None:
    obs, next_obs = dict(arrays["obs"]), dict(arrays["next_obs"])
    for group, target in (("obs", obs), ("next_obs", next_obs)):
        if group not in tgrp:
            continue
        for key, ds in tgrp[group].items():
            if not isinstance(ds, h5py.Dataset):
                continue
            if key in target and (not key.endswith("_image") or render):
                continue  # from the replay
            if key not in target:
                target[key] = ds[()]  # camera images without --render, and keys robosuite does not give
    for group, target in (("obs", obs), ("next_obs", next_obs)):
        if group in tgrp:
            for key in list(target):
                if key not in tgrp[group] and not (render and key.endswith("_image")):
                    del target[key]  # same keys as the twin, and with --render every camera rendered: one the
                    # twin had to drop (no camera's flipped image is its view) is back, as the twin's scene shows it
    attrs = {k: v for k, v in tgrp.attrs.items() if k not in ("num_samples", "model_file")}
    writer.write_demo(name, actions=arrays["actions"], states=arrays["states"], obs=obs, next_obs=next_obs,
                      rewards=arrays["rewards"], dones=arrays["dones"], model_file=arrays["model_file"],
                      attrs=attrs)


def summary_lines(report: dict[str, Any]) -> list[str]:
    base = report.get("baseline")
    head = f"{'demo':10s} {'mirrored':>8s} " + (f"{'original':>8s} " if base else "") + \
        f"{'steps':>5s} {'first':>5s} {'dev_mm':>7s} {'slack':>7s}  reason"
    lines = [head]
    for r in report["demos"]:
        orig = "" if not base else f"{('-' if r.get('original_success') is None else ('yes' if r['original_success'] else 'NO')):>8s} "
        dev = "-" if r["max_eef_deviation_mm"] is None else f"{r['max_eef_deviation_mm']:.2f}"
        slack = "-" if r["joint_limit_slack_min"] is None else f"{r['joint_limit_slack_min']:.3f}"
        first = "-" if r["first_success_step"] is None else str(r["first_success_step"])
        lines.append(f"{r['name']:10s} {('yes' if r['success'] else 'NO'):>8s} {orig}{r['steps']:5d} {first:>5s} "
                     f"{dev:>7s} {slack:>7s}  {r['reason'] or ''}")
    line = f"mirrored open-loop success {report['success_rate']:.1%} ({report['kept']}/{report['total']})"
    if base:
        line += f", original {base['success_rate']:.1%} ({sum(r['success'] for r in base['demos'])}/{base['total']})"
    lines.append(line)
    env = report["environment"]
    lines.append(f"environment {env.get('env_name')}: {env.get('success_check')}")
    if env.get("mirror_images"):
        lines.append(f"replaced by their mirror images in the twin's model_file: {', '.join(env['mirror_images'])}")
    if env.get("version"):
        lines.append(env["version"])
    if env.get("images"):
        lines.append(f"images: {env['images']}")
    return lines
