"""Record scripted demonstrations into robomimic-format HDF5.

The recorder mirrors robomimic's own pipeline (collect states + actions, then
``dataset_states_to_obs``): the scripted policy runs in a simulator without rendering; for
every demo that succeeds, observations are *extracted from the recorded states* (set state,
``sim.forward()``, read every observable, render the cameras). So

* ``states[t]`` is the sim state before ``actions[t]``,
* ``obs[t]`` is the observation at ``states[t]`` (exactly: set-state-and-read reproduces it),
* ``next_obs[t]`` is the observation at the state reached by ``actions[t]``
  (so ``obs[t + 1] == next_obs[t]``),
* ``rewards[t]`` / ``dones[t]`` are the sparse env reward / done (robomimic ``done_mode=2``:
  success or last step) at that next state,

and only successful demos cost any rendering. Images are flipped vertically to be upright,
as robomimic stores them.

Open-loop playback (fresh env, ``reset_from_xml_string(edit_model_xml(model_file))``, set ``states[0]``,
step ``actions``) reproduces the recorded trajectory: the recorder gives the OSC controller
the internal state a deterministic reset from XML gives it
(:func:`align_controller_with_xml_reset`).
"""
from __future__ import annotations

import math
import random
import time
from pathlib import Path
from typing import Iterable, Sequence

import mujoco
import numpy as np

from mirrorgen import __version__ as MIRRORGEN_VERSION
from mirrorgen.errors import MirrorgenError, UsageError
from mirrorgen.io.dataset import TWO_ARM_TASKS
from mirrorgen.io.robomimic_writer import RobomimicWriter
from mirrorgen.progress import progress_bar
from mirrorgen.validators.envs import env_args_for, import_robosuite, make_env
from mirrorgen.validators.policies import POLICIES, POLICY_VERSION, make_policy

#: Low-dim observation keys stored per demo (robosuite names; ``object`` is robosuite's
#: ``object-state`` renamed, as robomimic does).
LOW_DIM_KEYS = (
    "object",
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_gripper_qvel",
    "robot0_joint_pos",
    "robot0_joint_pos_cos",
    "robot0_joint_pos_sin",
    "robot0_joint_vel",
)


def low_dim_keys(env, raw) -> tuple[str, ...]:
    """The low-dim keys stored for ``env``: :data:`LOW_DIM_KEYS`, and for MimicGen's envs every
    other ``robot0_*`` observable too, as robomimic's ``EnvRobosuite.get_observation`` stores
    them (MimicGen's object-centric ``robot0_eef_pos_rel_pod`` and friends, the eef velocities)."""
    if len(env.robots) > 1:  # robotN_* keys for every arm (TwoArmLift: robot0's, then robot1's), gripper
        # keys only for arms with a gripper (TwoArmPegInHole's hold the peg and the hole instead)
        keys = tuple(k.replace("robot0_", f"robot{i}_", 1) for i, r in enumerate(env.robots)
                     for k in LOW_DIM_KEYS if k.startswith("robot0_") and (r.has_gripper or "_gripper_" not in k))
        return tuple(k for k in LOW_DIM_KEYS if not k.startswith("robot0_")) + keys
    if not type(env).__module__.startswith("mimicgen"):
        return LOW_DIM_KEYS
    extra = sorted(k for k in raw if k.startswith("robot0_") and k not in LOW_DIM_KEYS
                   and not k.endswith(("proprio-state", "_image", "_depth")))
    return LOW_DIM_KEYS + tuple(extra)


SIDES = ("any", "left", "right")

#: Episode step limits per task (the scripted policies finish well within these).
MAX_STEPS = {"Lift": 200, "Stack": 300, "NutAssemblySquare": 400, "StackThree_D1": 600, "StackThree_D0": 600,
             "Stack_D0": 300, "Stack_D1": 300, "Square_D0": 400, "Square_D1": 400, "Square_D2": 400,
             "NutAssembly_D0": 700, "NutAssemblyRound": 400, "PickPlace": 1200, "PickPlace_D0": 1200, "PickPlaceCan": 400, "Door": 130,
             "TwoArmLift": 250, "Threading_D0": 500}

#: y ranges (relative to the table centre, world y = 0 in these tasks) of each placement
#: sampler, per side. "any" keeps robosuite's defaults. The robot base is at y = 0 facing
#: +x, so y > 0 is the robot's left.
SIDE_Y_RANGES = {
    "Lift": {  # default UniformRandomSampler y_range (-0.03, 0.03): a side of it is 1-6 cm from the
        # other, too close for a policy to need the other side's demos; a clear side instead
        "left": {"ObjectSampler": (0.08, 0.18)},
        "right": {"ObjectSampler": (-0.18, -0.08)},
    },
    "Stack": {  # default (-0.08, 0.08), both cubes in one sampler
        "left": {"ObjectSampler": (0.01, 0.08)},
        "right": {"ObjectSampler": (-0.08, -0.01)},
    },
    "NutAssemblySquare": {  # defaults: square nut (0.11, 0.225) [already left], round (-0.225, -0.11)
        "left": {"SquareNutSampler": (0.11, 0.225), "RoundNutSampler": (-0.225, -0.11)},
        # the round nut is hidden in NutAssemblySquare; it is moved to the other side so the
        # two samplers never compete for the same area
        "right": {"SquareNutSampler": (-0.225, -0.11), "RoundNutSampler": (0.11, 0.225)},
    },
}

DEFAULT_POST_SUCCESS_STEPS = 12


# ---------------------------------------------------------------------------------------
# environment helpers
# ---------------------------------------------------------------------------------------
def _samplers(env) -> dict:
    """Name -> UniformRandomSampler of the env's placement initializer (none for a scene without
    placed objects: TwoArmPegInHole's peg and hole are parts of the robots' hands)."""
    init = getattr(env, "placement_initializer", None)
    if init is None:
        return {}
    subs = getattr(init, "samplers", None)
    if subs is not None:
        return dict(subs)
    return {init.name: init}


def apply_side(env, task: str, side: str) -> dict:
    """Restrict the env's placement sampler(s) to one side; return the ranges now in use.

    Works on the live sampler objects (robosuite keeps them across resets), so ``env_args``
    stays exactly what robomimic records.
    """
    if side not in SIDES:
        raise UsageError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
    samplers = _samplers(env)
    if side != "any":
        try:
            ranges = SIDE_Y_RANGES[task][side]
        except KeyError:
            raise UsageError(f"side={side!r} is not supported for task {task!r}",
                             hint=f"supported: {', '.join(SIDE_Y_RANGES)}") from None
        for name, y_range in ranges.items():
            if name not in samplers:
                raise MirrorgenError(f"{task} has no placement sampler {name!r} (robosuite version?)")
            samplers[name].y_range = tuple(float(v) for v in y_range)
    return {name: {"x_range": [float(v) for v in s.x_range], "y_range": [float(v) for v in s.y_range]}
            for name, s in samplers.items()}


def align_controller_with_xml_reset(env) -> None:
    """Give the arm controller the internal state a replay from XML would give it.

    robosuite's OSC controller keeps two things that are not part of the sim state:

    * ``initial_joint``, the nullspace posture target: the *noisy* initial joints after a
      normal reset, but the noise-free ``init_qpos`` after ``reset_from_xml_string`` (a
      deterministic reset);
    * a cached kinematic snapshot (eef pose, Jacobian, mass matrix) taken when the
      controller is created and used unrefreshed for the first substep of the first action.
      After ``reset_from_xml_string`` + ``set_state_from_flattened(states[0])`` that
      snapshot is of the noise-free posture, not of ``states[0]``.

    A robomimic-style open-loop replay therefore starts with a different controller than
    the recording had, and drifts by millimetres. Here the recorder puts its controller in
    the replay's situation (snapshot and nullspace target at ``init_qpos``, gripper joints at
    the model default, zero velocities), then restores the recorded state, so recorded
    actions replay exactly.
    """
    sim = env.sim
    state = sim.get_state().flatten()
    qpos = sim.data.qpos
    for robot in env.robots:
        qpos[robot._ref_joint_pos_indexes] = np.asarray(robot.init_qpos, dtype=np.float64)
        if robot.has_gripper:
            idx = robot._ref_gripper_joint_pos_indexes
            qpos[idx] = sim.model.qpos0[idx]
    sim.data.qvel[:] = 0.0
    sim.forward()
    for robot in env.robots:
        ctrl = robot.controller
        ctrl.update(force=True)
        if hasattr(ctrl, "update_initial_joints"):
            ctrl.update_initial_joints(np.array(ctrl.joint_pos))
        ctrl.new_update = False  # first substep uses this snapshot, as after a fresh load
    sim.set_state_from_flattened(state)
    sim.forward()


def _load_own_model_xml(env) -> str:
    """Switch ``env`` to the sim built from its own saved MJCF; return that MJCF string.

    ``model_file`` is MuJoCo's ``mj_saveLastXML`` output, which prints reals with 6
    significant digits (e.g. joint armature 1.6666667 -> 1.66667), so a replay env loaded
    from it has a slightly different model than the one the recording env built from
    robosuite's Python MJCF, and contact dynamics amplify the difference. Recording in the
    reloaded model makes recording and replay use the identical model. (With
    ``hard_reset=False`` later ``env.reset()`` calls keep this sim and re-sample placements.)
    """
    env.reset()
    nq, nv, nbody = env.sim.model.nq, env.sim.model.nv, env.sim.model.nbody
    xml = env.sim.model.get_xml()  # mj_saveLastXML: the model most recently loaded (this env's)
    load_model_xml(env, xml)
    if (env.sim.model.nq, env.sim.model.nv, env.sim.model.nbody) != (nq, nv, nbody):
        raise MirrorgenError("saved MJCF does not reproduce the environment's model (nq/nv/nbody differ)")
    return xml


def demo_model_xml(env, model_xml: str) -> str:
    """The MJCF of the episode ``env.reset()`` just began: ``model_xml`` (the env's own saved
    one), unless the reset moved bodies in the model itself (robosuite's Door places its door
    frame by ``model.body_pos``/``body_quat``, not by a joint). Then the episode's MJCF is saved
    (``mj_saveLastXML`` writes the model's current values) and the sim reloaded from it at the
    same state, so the recording runs in the model a replay of its ``model_file`` builds (as
    :func:`_load_own_model_xml` does once per env)."""
    xml = env.sim.model.get_xml()
    if xml == model_xml:
        return model_xml
    state = env.sim.get_state().flatten()
    load_model_xml(env, xml)
    reset_to_state(env, state)
    return xml


def _camera_observables(env, cameras: Sequence[str]) -> list[str]:
    return [f"{cam}_image" for cam in cameras if f"{cam}_image" in env.observation_names]


def set_cameras_enabled(env, names: Iterable[str], enabled: bool) -> None:
    for name in names:
        env.modify_observable(observable_name=name, attribute="enabled", modifier=enabled)


def reset_to_state(env, state) -> None:
    env.sim.set_state_from_flattened(np.asarray(state, dtype=np.float64))
    env.sim.forward()


def observation_at(env, state, cameras: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """The stored observation dict at ``state`` (sets the sim to it)."""
    reset_to_state(env, state)
    raw = env._get_observations(force_update=True)
    out = {}
    for key in low_dim_keys(env, raw):
        src = "object-state" if key == "object" else key
        if src not in raw:
            raise MirrorgenError(f"robosuite observation {src!r} missing (observables not activated?)",
                                 key=src)
        out[key] = np.array(raw[src], dtype=np.float64)
    for cam in cameras:
        img = raw[f"{cam}_image"]
        out[f"{cam}_image"] = np.ascontiguousarray(img[::-1]).astype(np.uint8)  # upright
    return out


def postprocess_xml(env, model_file: str) -> str:
    """Re-point the asset paths of a stored MJCF at this robosuite install.

    robosuite <= 1.3 has ``robosuite.utils.mjcf_utils.postprocess_model_xml``; 1.4 removed it
    in favour of the env method ``edit_model_xml`` (robomimic switches the same way).
    """
    if hasattr(env, "edit_model_xml"):
        return env.edit_model_xml(model_file)
    from robosuite.utils.mjcf_utils import postprocess_model_xml  # robosuite < 1.4

    return postprocess_model_xml(model_file)


def load_model_xml(env, model_file: str) -> None:
    """Reset ``env`` to the MJCF ``model_file`` (robomimic's ``reset_to({"model": ...})``).

    ``reset_from_xml_string`` builds a new sim; robosuite points its observables' sensors at it
    only on a hard reset. With ``hard_reset=False`` (the recorder's and replay's envs) a sensor
    that captured one of the old sim's arrays (ToolHang's object sensors keep
    ``sim.data.geom_xpos`` itself) would read the old sim forever, so the sensors are renewed
    here as robosuite's hard reset does."""
    env.reset_from_xml_string(postprocess_xml(env, model_file))
    env.sim.reset()
    if not getattr(env, "hard_reset", True):
        for name, observable in env._setup_observables().items():
            env.modify_observable(observable_name=name, attribute="sensor", modifier=observable._sensor)
    restore_model_bodies(env, model_file)


def restore_model_bodies(env, model_file: str) -> list[str]:
    """Put back the top-level bodies the env's reset moved away from where ``model_file`` has
    them, and return their names. robosuite's PickPlace puts its bins at Python-side places
    (``bin1_pos``/``bin2_pos``) on every reset, an XML reset included, and Door places its frame
    at random: without this a twin would be replayed among unmirrored bins or another door.

    The places are read from the text (:func:`top_level_body_poses`), not by compiling it:
    MuJoCo's ``mj_saveLastXML`` (robosuite's ``sim.model.get_xml()``) saves the model compiled
    last in the process, which must stay the env's own."""
    m = env.sim.model._model
    moved = []
    for name, (pos, quat) in top_level_body_poses(model_file).items():
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        if b < 0 or m.body_parentid[b] != 0:
            continue
        if np.abs(m.body_pos[b] - pos).max() > 1e-9 or np.abs(m.body_quat[b] - quat).max() > 1e-9:
            m.body_pos[b], m.body_quat[b] = pos, quat
            moved.append(name)
    if moved:
        env.sim.forward()
    return moved


def top_level_body_poses(xml: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Named children of ``<worldbody>`` with their ``pos`` and unit ``quat`` (wxyz), as the MJCF
    text gives them (``mj_saveLastXML`` writes both; bodies oriented otherwise are left out)."""
    from mirrorgen.scene.xml_edit import TAG, get_attr, has_attr, vector_attr

    out, depth, inside = {}, 0, False
    for tok in TAG.finditer(xml):
        closing, name = tok.group(1), tok.group(2)
        if name is None:
            continue
        if name == "worldbody":
            inside = not closing and not tok.group(4)
            depth = 0
            continue
        if not inside or name != "body":
            continue
        if closing:
            depth -= 1
            continue
        tag = tok.group(0)
        if depth == 0 and get_attr(tag, "name") and not any(has_attr(tag, a) for a in ("euler", "axisangle",
                                                                                        "xyaxes", "zaxis")):
            q = vector_attr(tag, "quat", [1.0, 0.0, 0.0, 0.0])
            out[get_attr(tag, "name")] = (vector_attr(tag, "pos", [0.0, 0.0, 0.0]), q / np.linalg.norm(q))
        if not tok.group(4):
            depth += 1
    return out


def playback(env, model_file: str, states: np.ndarray, actions: np.ndarray, *,
             check_states: bool = False) -> dict:
    """Open-loop playback of one demo: load ``model_file``, set ``states[0]``, step ``actions``.

    Returns ``{"success": bool (any step), "final_success": bool, "first_success": int|None,
    "max_state_error": float (if check_states)}``.
    """
    load_model_xml(env, model_file)
    reset_to_state(env, states[0])
    first = None
    succ = False
    max_err = 0.0
    for t, action in enumerate(np.asarray(actions)):
        env.step(action)
        env.sim.forward()
        succ = bool(env._check_success())
        if succ and first is None:
            first = t
        if check_states and t + 1 < len(states):
            cur = env.sim.get_state().flatten()
            max_err = max(max_err, float(np.max(np.abs(cur[1:] - states[t + 1][1:]))))
    out = {"success": first is not None, "final_success": succ, "first_success": first}
    if check_states:
        out["max_state_error"] = max_err
    return out


# ---------------------------------------------------------------------------------------
# recording
# ---------------------------------------------------------------------------------------
_MODEL_SEED_SLOT = 1 << 30  # SeedSequence slot for env/model construction (attempts use 0, 1, ...)


def attempt_seed(seed: int, attempt: int) -> int:
    """Seed of attempt ``attempt`` (robosuite samples placements/noise from global np.random)."""
    return int(np.random.SeedSequence([int(seed), int(attempt)]).generate_state(1)[0])


def _rollout(env, policy, max_steps: int, post_success_steps: int):
    """Run the policy from the current (just reset) state. Returns (states, actions, ok)."""
    states = [env.sim.get_state().flatten()]
    actions = []
    first = None
    success = False
    for t in range(max_steps):
        action = policy.act()
        env.step(action)
        env.sim.forward()  # positions at the stepped state (robosuite forwards before each substep anyway)
        actions.append(action)
        states.append(env.sim.get_state().flatten())
        success = policy.goal_reached()
        if success and first is None:
            first = t
        if first is not None and t >= first + post_success_steps:
            break
    return np.array(states), np.array(actions, dtype=np.float64), (first is not None and success)


def extract_observations(env, states: np.ndarray, cameras: Sequence[str]):
    """Observations, rewards and dones from the T+1 recorded states."""
    T = len(states) - 1
    per_state = []
    rewards = np.zeros(T, dtype=np.float64)
    successes = np.zeros(T, dtype=bool)
    for i, st in enumerate(states):
        per_state.append(observation_at(env, st, cameras))
        if i > 0:
            rewards[i - 1] = float(env.reward(None))
            successes[i - 1] = bool(env._check_success())
    keys = list(per_state[0])
    stacked = {k: np.stack([o[k] for o in per_state]) for k in keys}
    obs = {k: v[:-1] for k, v in stacked.items()}
    next_obs = {k: v[1:] for k, v in stacked.items()}
    dones = successes.astype(np.int64)
    dones[-1] = 1
    return obs, next_obs, rewards, dones


def extract_rendered(env, states: np.ndarray, cameras: Sequence[str]):
    """:func:`extract_observations` with the cameras' observables enabled while it runs (they
    stay disabled otherwise, so stepping the env does not render)."""
    cam_obs = [f"{c}_image" for c in cameras]
    if cam_obs:
        set_cameras_enabled(env, cam_obs, True)
    try:
        return extract_observations(env, states, cameras)
    finally:
        if cam_obs:
            set_cameras_enabled(env, cam_obs, False)


def _check_record_args(out_path: Path, task: str, side: str, n_demos: int, overwrite: bool) -> None:
    if task not in POLICIES:
        raise UsageError(f"no scripted policy for task {task!r}", hint=f"scripted tasks: {', '.join(POLICIES)}")
    if side not in SIDES:
        raise UsageError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
    if n_demos < 1:
        raise UsageError(f"number of demos must be >= 1, got {n_demos}")
    if out_path.exists() and not overwrite:
        raise MirrorgenError("output already exists", file=str(out_path), hint="pass --overwrite to replace it")


def recording_env(task: str, side: str, seed: int, cameras: list[str], image_size: int, robot: str = "Panda"):
    """The env demos are recorded in (seeded, one-sided, cameras off), its env_args, its own
    saved MJCF and the placement ranges."""
    config = TWO_ARM_TASKS.get(task)  # a two-arm task: ``robot`` drives both arms, in the configuration mirrored
    extra = {"env_configuration": config} if config else {}
    env_args = env_args_for(task, cameras, image_size, robots=(robot,) * (2 if config else 1), **extra)
    # model construction draws from np.random too (e.g. Lift's cube size is sampled in
    # [0.020, 0.022] when the MJCF is built), so seed before building the env
    np.random.seed(attempt_seed(seed, _MODEL_SEED_SLOT))
    random.seed(int(seed))
    # hard_reset=False: same model every episode, no per-episode model rebuild / GL context
    env = make_env(env_args, render_cameras=bool(cameras), hard_reset=False)
    cam_obs = _camera_observables(env, cameras)
    missing = sorted(set(f"{c}_image" for c in cameras) - set(cam_obs))
    if missing:
        env.close()
        raise UsageError(f"unknown camera(s) for {task}: {', '.join(m[:-6] for m in missing)}")
    ranges = apply_side(env, task, side)
    set_cameras_enabled(env, cam_obs, False)  # render only when extracting successful demos
    return env, env_args, _load_own_model_xml(env), ranges


def _attempt(env, task: str, a_seed: int, post_success_steps: int, cameras: list[str], model_xml: str):
    """One seeded attempt: (actions, states, obs, next_obs, rewards, dones, model_xml), or None
    if it failed (``model_xml``: the episode's, :func:`demo_model_xml`)."""
    from robosuite.utils import RandomizationError

    np.random.seed(a_seed)
    random.seed(a_seed)
    try:
        env.reset()
    except RandomizationError:  # placement sampler gave up: count as a failed attempt
        return None
    xml = demo_model_xml(env, model_xml)
    align_controller_with_xml_reset(env)
    policy = make_policy(task, env, rng=np.random.default_rng(a_seed))
    policy.reset()
    states, actions, ok = _rollout(env, policy, MAX_STEPS[task], post_success_steps)
    if not ok:
        return None
    return (actions, states, *extract_rendered(env, states, cameras), xml)


def record_dataset(out_path, task: str, n_demos: int, *, side: str = "any", seed: int = 0,
                   cameras: Sequence[str] = (), image_size: int = 84, overwrite: bool = False,
                   max_attempts: int | None = None, progress: bool = True,
                   post_success_steps: int = DEFAULT_POST_SUCCESS_STEPS, val_ratio: float = 0.1,
                   robot: str = "Panda") -> dict:
    """Record ``n_demos`` successful scripted demos of ``task`` into ``out_path`` with ``robot``
    (a robosuite arm, with its default gripper).

    Returns a summary dict: ``path, task, side, seed, demos, attempts, success_rate, steps``
    (total samples), ``mean_steps, seconds``. Raises :class:`MirrorgenError` if fewer than
    ``n_demos`` succeed within ``max_attempts`` (default ``2 * n_demos + 10``); nothing is
    written in that case.
    """
    t_start = time.perf_counter()
    out_path, n_demos = Path(out_path), int(n_demos)
    _check_record_args(out_path, task, side, n_demos, overwrite)
    cameras = [c for c in (cameras or ()) if c]
    max_attempts = int(max_attempts) if max_attempts is not None else 2 * n_demos + 10
    import_robosuite()
    env, env_args, model_xml, ranges = recording_env(task, side, seed, cameras, image_size, robot)
    record_meta = {
        "task": task, "robot": robot, "seed": int(seed), "side": side, "policy": POLICIES[task].__name__,
        "policy_version": POLICY_VERSION, "mirrorgen_version": MIRRORGEN_VERSION,
        "placement": ranges, "post_success_steps": int(post_success_steps),
        "cameras": list(cameras), "image_size": int(image_size) if cameras else None,
    }
    bar = progress_bar(desc=f"record {task}", total=n_demos, enabled=progress)
    attempts = total_steps = 0
    try:
        with RobomimicWriter(out_path, env_args, overwrite=overwrite) as writer:
            while len(writer.demo_names) < n_demos:
                if attempts >= max_attempts:
                    raise MirrorgenError(
                        f"only {len(writer.demo_names)} of {n_demos} {task} demos succeeded in {attempts} attempts",
                        file=str(out_path), hint="raise max_attempts")
                a_seed = attempt_seed(seed, attempts)
                attempts += 1
                demo = _attempt(env, task, a_seed, post_success_steps, cameras, model_xml)
                if demo is None:
                    continue
                actions, states, obs, next_obs, rewards, dones, xml = demo
                writer.write_demo(None, actions=actions, states=states[:-1], obs=obs, next_obs=next_obs,
                                  rewards=rewards, dones=dones, model_file=xml,
                                  attrs={"mirrorgen_seed": a_seed})
                total_steps += len(actions)
                bar.update(1)
            writer.write_train_valid_masks(val_ratio=val_ratio, seed=seed)
            record_meta.update({"demos": len(writer.demo_names), "attempts": attempts})
            writer.set_data_attr("mirrorgen_record", record_meta)
    finally:
        bar.close()
        env.close()
    return {
        "path": str(out_path), "task": task, "robot": robot, "side": side, "seed": int(seed), "cameras": list(cameras),
        "demos": n_demos, "attempts": attempts, "success_rate": n_demos / attempts if attempts else math.nan,
        "steps": int(total_steps), "mean_steps": total_steps / n_demos, "seconds": time.perf_counter() - t_start,
    }


def _motion_actions(steps: int, rng: np.random.Generator, robots: int = 1, rise: float = 0.05,
                    sweep: float = 1.0, width: int = 7) -> np.ndarray:
    """Smooth OSC_POSE deltas of each robot (``width`` per robot, concatenated as robosuite takes
    them: 7, or 6 for an arm without a gripper, TwoArmPegInHole's): the eef rises ``rise`` m (5 mm a
    step), then sweeps on a Lissajous path of its own phases, its horizontal amplitude scaled by
    ``sweep`` (no contact)."""
    t = np.arange(steps, dtype=np.float64)
    up = int(round(rise / 0.005))
    out = []
    for _ in range(robots):
        ph = rng.uniform(0, 2 * np.pi, size=6)
        a = np.full((steps, width), -1.0)  # the gripper, if any, open
        a[:, 0] = 0.25 * sweep * np.sin(t / 9.0 + ph[0])
        a[:, 1] = 0.25 * sweep * np.sin(t / 7.0 + ph[1])
        a[:, 2] = np.where(t < up, 0.1, 0.05 * np.sin(t / 5.0 + ph[2]))
        a[:, 3:6] = 0.15 * np.sin(t[:, None] / np.array([6.0, 8.0, 5.0]) + ph[3:6])
        out.append(a)
    return np.concatenate(out, axis=1)


def push_policy(env):
    """The push policy of ``env``: :class:`~mirrorgen.validators.policies.TwoArmTransportPushPolicy` for
    TwoArmTransport (each arm pushes the bodies on its side), :class:`TwoArmHandoverPushPolicy
    <mirrorgen.validators.policies.TwoArmHandoverPushPolicy>` for TwoArmHandover (robot0 pushes the
    hammer, robot1 moves without contact), else
    :class:`~mirrorgen.validators.policies.DrawerPushPolicy` (:class:`PushPolicy
    <mirrorgen.validators.policies.PushPolicy>`'s pushes, a drawer that holds a body opened first)."""
    from mirrorgen.validators.policies import DrawerPushPolicy, TwoArmHandoverPushPolicy, TwoArmTransportPushPolicy

    two_arm = {"TwoArmTransport": TwoArmTransportPushPolicy, "TwoArmHandover": TwoArmHandoverPushPolicy}
    return two_arm.get(type(env).__name__, DrawerPushPolicy)(env)


def record_push(out_path, task: str, n_demos: int, *, seed: int = 0, overwrite: bool = False,
                robot: str = "Panda", max_attempts: int | None = None, cameras: Sequence[str] = (),
                image_size: int = 84) -> dict:
    """Demos of contact for tasks without a scripted solver: the arm moves for at least 45
    steps, then pushes every free body of the scene by 3 cm (:func:`push_policy`; a drawer that
    holds one is opened first; two arms: each pushes the bodies on its side). A demo is kept when
    every body moved at least 2 cm; observations (``cameras`` rendered) are extracted from the
    states as :func:`record_dataset` does."""
    t_start = time.perf_counter()
    out_path, n_demos = Path(out_path), int(n_demos)
    max_attempts = int(max_attempts) if max_attempts is not None else 2 * n_demos + 4
    cameras = [c for c in cameras if c]
    import_robosuite()
    env, env_args, model_xml, _ = recording_env(task, "any", seed, cameras, image_size, robot)
    attempts = steps = 0
    try:
        with RobomimicWriter(out_path, env_args, overwrite=overwrite) as writer:
            while len(writer.demo_names) < n_demos:
                if attempts >= max_attempts:
                    raise MirrorgenError(f"only {len(writer.demo_names)} of {n_demos} {task} push demos moved every "
                                         f"free body 2 cm in {attempts} attempts", file=str(out_path))
                np.random.seed(attempt_seed(seed, attempts))
                attempts += 1
                env.reset()
                xml = demo_model_xml(env, model_xml)
                align_controller_with_xml_reset(env)
                policy = push_policy(env)
                policy.reset()
                states, actions, ok = _rollout(env, policy, policy.max_steps(), 5)
                if not ok:
                    continue
                obs, next_obs, rewards, dones = extract_rendered(env, states, cameras)
                writer.write_demo(None, actions=actions, states=states[:-1], obs=obs, next_obs=next_obs,
                                  rewards=rewards, dones=dones, model_file=xml)
                steps += len(actions)
            writer.write_train_valid_masks(val_ratio=0.5, seed=seed)
    finally:
        env.close()
    return {"path": str(out_path), "task": task, "demos": n_demos, "attempts": attempts,
            "success_rate": n_demos / attempts, "steps": steps, "seconds": time.perf_counter() - t_start}


def record_motion(out_path, task: str, n_demos: int, *, steps: int = 60, seed: int = 0,
                  overwrite: bool = False, robot: str = "Panda", cameras: Sequence[str] = (),
                  image_size: int = 84, rise: float = 0.05, sweep: float = 1.0) -> dict:
    """Demos of arm motion without contact, for tasks without a scripted solver (or arms it does
    not drive): they exercise every observation (robot and objects) and a twin's replay before
    any contact; every arm of a two-arm task moves (``rise``, ``sweep``: :func:`_motion_actions`). Observations (``cameras`` rendered) are
    extracted from the states as :func:`record_dataset` does; rewards are the env's."""
    t_start = time.perf_counter()
    out_path = Path(out_path)
    cameras = [c for c in cameras if c]
    import_robosuite()
    env, env_args, model_xml, _ = recording_env(task, "any", seed, cameras, image_size, robot)
    rng = np.random.default_rng(seed)
    try:
        with RobomimicWriter(out_path, env_args, overwrite=overwrite) as writer:
            for i in range(int(n_demos)):
                np.random.seed(attempt_seed(seed, i))
                env.reset()
                xml = demo_model_xml(env, model_xml)
                align_controller_with_xml_reset(env)
                width = env.action_dim // len(env.robots)
                actions = _motion_actions(int(steps), rng, len(env.robots), rise, sweep, width)
                states = [env.sim.get_state().flatten()]
                for a in actions:
                    env.step(a)
                    env.sim.forward()
                    states.append(env.sim.get_state().flatten())
                states = np.array(states)
                obs, next_obs, rewards, dones = extract_rendered(env, states, cameras)
                writer.write_demo(None, actions=actions, states=states[:-1], obs=obs, next_obs=next_obs,
                                  rewards=rewards, dones=dones, model_file=xml)
            writer.write_train_valid_masks(val_ratio=0.5, seed=seed)
    finally:
        env.close()
    return {"path": str(out_path), "task": task, "demos": int(n_demos), "attempts": int(n_demos),
            "success_rate": float("nan"), "steps": int(n_demos) * int(steps), "seconds": time.perf_counter() - t_start}
