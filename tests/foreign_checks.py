"""The checks of issue #31 for one foreign recording (mirrorgen.validators.foreign) and its twin.

For each demo, in real robosuite:

* **replay before contact**: the original replays open loop in its own scene and the twin in the
  mirrored one (its own world: :func:`robot_checks.replay`); the twin's grip-site path against the
  reflection of the original's, up to the first step at which the original's robot touches
  anything that is not itself (MuJoCo's contacts), in mm;
* **sensors**: every low-dim key of the twin against robosuite's own observation of the twin's
  world at the instant the key was sampled: at ``states[t]`` for observations re-extracted from
  the states; for observations as ``env.step`` returns them, at the physics step within the
  control step where robosuite's observables sampled (found on the original: the substep whose
  observation equals the original's exactly), reached by stepping the twin's own action from its
  state. Relative to :func:`robot_checks.tolerances` (<= 1 passes).
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from robot_checks import FLOAT32_TOL, planned_layouts, reflected_gap, replay, tolerances


def _robot_geoms(env) -> set[int]:
    m = env.sim.model._model
    bodies = set()
    for r in env.robots:
        names = list(r.robot_model.bodies) + (list(r.gripper.bodies) if r.has_gripper else [])
        bodies |= {m.body(n).id for n in names if n in {m.body(i).name for i in range(m.nbody)}}
    return {g for g in range(m.ngeom) if int(m.geom_bodyid[g]) in bodies}


def first_contact(env, grp) -> int:
    """The first step after which the original's robot touches something else or one of its own
    arm joints' stops (its actions replayed open loop in its own scene), or the demo's length. A stop
    hit at speed is an impact as a contact is: the twin's arm, whose links' inertias are the
    reflection of the original's only to the model's decimals, leaves it a little apart."""
    import mujoco

    from mirrorgen.validators.record import load_model_xml, reset_to_state

    load_model_xml(env, grp.attrs["model_file"])
    reset_to_state(env, grp["states"][0])
    robot = _robot_geoms(env)
    m = env.sim.model._model
    stops = {m.joint(n).id for r in env.robots for n in r.robot_joints}  # the arms' (a gripper rests on its own)
    d = env.sim.data._data
    for t, a in enumerate(grp["actions"][()]):
        env.step(a)
        pairs = [(int(d.contact[i].geom1), int(d.contact[i].geom2)) for i in range(d.ncon)]
        if any((g1 in robot) != (g2 in robot) for g1, g2 in pairs):
            return t
        if any(d.efc_type[i] == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT and int(d.efc_id[i]) in stops
               for i in range(d.nefc)):
            return t
    return len(grp["actions"])


def _grippers(env) -> list:
    return [r.gripper for r in env.robots if r.has_gripper]


def _sampled_observations(env, states, actions, substeps: int, k: int) -> tuple[list[dict], list[dict]]:
    """robosuite's observation ``k`` physics steps into each action's control step, from its state
    (the loop body of ``env.step``, every observable read as it samples there), and at the step's
    end. Each step starts from its recorded state; the grippers' own command, which ramps over the
    steps and is no part of the state, is carried on from the step before."""
    from mirrorgen.validators.record import reset_to_state

    sampled, ends = [], []
    for g in _grippers(env):
        g.current_action = np.zeros(g.dof)
    for state, action in zip(states, actions):
        reset_to_state(env, state)
        for i in range(substeps):
            env.sim.forward()
            env._pre_action(action, i == 0)
            env.sim.step()
            if i + 1 == k:
                sampled.append(env._get_observations(force_update=True))
        env.sim.forward()
        ends.append(env._get_observations(force_update=True))
    return sampled, ends


def _as_stored(raw: dict, key: str) -> np.ndarray:
    return np.asarray(raw["object-state" if key == "object" else key], dtype=np.float64)


def _exact(grp, key: str) -> float:
    """What "equal" means for a stored key: float64 to 1e-9, float32 to its rounding (of values <= 2)."""
    return 1e-9 if grp[f"next_obs/{key}"].dtype == np.float64 else 2.4e-7


def sampling_substep(env, grp, substeps: int) -> int:
    """The physics step of its control step at which the original's ``env.step`` observations were
    sampled: the one that reproduces its first two ``next_obs`` rows."""
    from mirrorgen.validators.record import load_model_xml

    keys = [k for k in ("robot0_joint_pos_cos", "robot0_eef_pos", "object") if f"next_obs/{k}" in grp]
    errs = []
    for k in range(1, substeps + 1):
        load_model_xml(env, grp.attrs["model_file"])
        raws = _sampled_observations(env, grp["states"][:2], grp["actions"][:2], substeps, k)[0]
        errs.append(max(float(np.abs(_as_stored(r, key) - grp[f"next_obs/{key}"][t]).max()) / _exact(grp, key)
                        for key in keys for t, r in enumerate(raws)))
    best = int(np.argmin(errs))
    assert errs[best] <= 1.0, f"no substep reproduces the first next_obs rows (nearest {errs[best]:.2g} of exact)"
    return best + 1


#: velocities sampled within a step come out of MuJoCo's iterative constraint solver (its tolerance
#: 1e-8, relative to the forces), not from the state's kinematics: rad/s or m/s
SOLVER_VEL_TOL = 1e-7
#: a sample within a step may depart from the simulator's own step from the twin's state by this many
#: times that step's departure from the twin's next state (the largest of the row's and its
#: neighbours'): an arm held by its joints' dry friction sticks and slips within the step
GAP_FACTOR = 3.0


def _step_pairs(env, grp, keys: list[str], step_k: int) -> list[tuple]:
    """(part, key, stored, robosuite's, gap) rows of ``env.step`` observations: ``next_obs[t]`` against
    the observation ``step_k`` physics steps into action ``t`` from ``states[t]``, with the slack the
    simulator itself needs there: how far its own step from ``states[t]`` ends from ``states[t + 1]``
    (0 for the original, which the states were recorded from; a twin's world is the mirror of the
    original's up to MuJoCo's constraint solver, which solves the arm's joint friction together with
    every contact of the scene, and a mirror-image mesh makes other contacts than the original). ``obs[0]``, the reset's
    observation, against the first state exactly."""
    from mirrorgen.validators.record import reset_to_state
    from mirrorgen.validators.servo import start_in_twin_world

    states, actions = grp["states"][()], grp["actions"][()]
    first = start_in_twin_world(env, grp.attrs["model_file"], states[0], grp.attrs.get("mirrorgen_first_action"))
    if first is not None:  # the first on a fresh load's snapshot, in the twin's own world
        actions = np.concatenate([first[None], actions[1:]])
    sampled, ends = _sampled_observations(env, states, actions, int(round(env.control_timestep / env.model_timestep)),
                                          step_k)
    at_states = []
    for s in states[1:]:
        reset_to_state(env, s)
        at_states.append(env._get_observations(force_update=True))
    reset_to_state(env, states[0])
    start = env._get_observations(force_update=True)
    pairs = []
    for k in keys:
        ref = np.stack([_as_stored(r, k) for r in sampled])
        gap = np.abs(np.stack([_as_stored(r, k) for r in ends[:-1]]) - np.stack([_as_stored(r, k) for r in at_states]))
        gap = np.concatenate([gap, gap[-1:]]).max(axis=1)  # the last step has no next state
        gap = np.maximum.reduce([gap, np.append(gap[1:], gap[-1]), np.insert(gap[:-1], 0, gap[0])])[:, None]
        pairs.append(("next_obs", k, grp[f"next_obs/{k}"][()], ref, gap))
        pairs.append(("obs", k, grp[f"obs/{k}"][:1], _as_stored(start, k)[None]))
    return pairs


def sensor_error(env, grp, layouts: dict, step_k: int | None, rows: int | None = None) -> tuple[float, str]:
    """Worst |twin - robosuite| over every low-dim key relative to its tolerance, and where.
    ``step_k``: the sampling substep of ``env.step`` observations (None: at the states); ``rows``:
    only the first ones (a sample within a step of contact is no function of the twin's states:
    the contact solver's order is not mirror-symmetric, and the divergence grows within the step)."""
    from mirrorgen.validators.record import load_model_xml, reset_to_state

    load_model_xml(env, grp.attrs["model_file"])
    states, actions = grp["states"][()], grp["actions"][()]
    keys = [k for k in grp["obs"] if not k.endswith("_image")]
    if step_k is None:
        sensed = []
        for s in states:
            reset_to_state(env, s)
            sensed.append(env._get_observations(force_update=True))
        want = {k: np.stack([_as_stored(r, k) for r in sensed]) for k in keys}
        pairs = [("obs", k, grp[f"obs/{k}"][()], want[k]) for k in keys]
        pairs += [("next_obs", k, grp[f"next_obs/{k}"][:-1], want[k][1:]) for k in keys]
    else:
        pairs = _step_pairs(env, grp, keys, step_k)
    worst, where = 0.0, ""
    for part, key, got, ref, *gap in pairs:
        got, ref, gap = got[:rows], ref[:rows], [g[:rows] for g in gap]
        err = np.abs(got - ref) - (GAP_FACTOR * gap[0] if gap else 0.0)
        tol = tolerances(layouts, key, ref.shape[1])
        if gap and key.endswith(("_vel", "_qvel")):  # within a step a velocity is the constraint solver's output
            tol = np.maximum(tol, SOLVER_VEL_TOL)
        if got.dtype == np.float32:  # stored in float32: its rounding, whatever robosuite computed in
            tol = np.maximum(tol, FLOAT32_TOL)
        rel = np.maximum(err, 0.0) / tol
        if rel.size and float(rel.max()) > worst:
            worst, where = float(rel.max()), f"{part}/{key}[{int(np.argmax(rel.max(axis=1)))}]"
    return worst, where


#: the nudge of :func:`_nudged_replay` (rad): the size of the twin's own departures from an exact
#: mirror (joint maps and reflected models exact to ~1e-15, MuJoCo's contact ordering aside)
NUDGE_RAD = 1e-9


def _nudged_replay(env, grp) -> np.ndarray:
    """The original's grip-site path replayed from ``states[0]`` with its arm joints nudged by
    :data:`NUDGE_RAD`: how far the simulator itself carries a departure that small (a wrist near a
    singularity, driven hard, amplifies it a millionfold in a few steps; in contact, more)."""
    states = grp["states"][()].copy()
    m = env.sim.model._model
    arm = [int(m.jnt_qposadr[m.joint(n).id]) for n in env.robots[0].robot_joints]
    states[0, [1 + a for a in arm]] += NUDGE_RAD
    with h5py.File("nudged", "w", driver="core", backing_store=False) as f:
        g = f.create_group("demo")
        g.attrs["model_file"] = grp.attrs["model_file"]
        for k in ("states", "actions", "next_obs/robot0_eef_pos"):
            g[k] = states if k == "states" else grp[k][()]
        return replay(env, g)[3]


def check(src: Path, twin: Path, demos: int | None = None) -> dict:
    """Every check of one foreign recording: a JSON-serialisable row."""
    from mirrorgen.validators.envs import make_env
    from mirrorgen.validators.foreign import set_observables
    from mirrorgen.validators.servo import scene_of

    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        env_args = json.loads(fs["data"].attrs["env_args"])
        spec = json.loads(fs["data"].attrs["mirrorgen_foreign"])
        env = make_env(env_args, render_cameras=False)
        set_observables(env, spec["observables"])  # the recording's (ToolHang's object-state widens otherwise)
        try:
            names = sorted(fs["data"], key=lambda n: int(n.split("_")[1]))[:demos]
            substeps = int(round(env.control_timestep / env.model_timestep))
            layouts = planned_layouts(src)
            rows = []
            for n in names:
                contact = first_contact(env, fs["data"][n])
                orig, tw = replay(env, fs["data"][n]), replay(env, ft["data"][n])
                nudged = _nudged_replay(env, fs["data"][n])
                plane = scene_of(fs["data"][n].attrs["model_file"]).plane
                k = sampling_substep(env, fs["data"][n], substeps) if spec["obs"] == "step" else None
                sens = sensor_error(env, ft["data"][n], layouts, k, None if k is None else contact)
                src_sens = sensor_error(env, fs["data"][n], layouts, k)
                rows.append({"contact_step": contact, "sampling_substep": k,
                             "pre_contact_mm": 1000 * reflected_gap(plane, orig[3], tw[3], max(contact - 1, 0)),
                             "nudged_pre_contact_mm": 1000 * float(np.linalg.norm(
                                 orig[3][:contact] - nudged[:contact], axis=1).max(initial=0.0)),
                             "sensor_rel_err": sens[0], "sensor_worst_at": sens[1],
                             "source_sensor_rel_err": src_sens[0]})
        finally:
            env.close()
    worst = max(rows, key=lambda r: r["sensor_rel_err"])
    return {"spec": spec, "demos": len(rows), "pre_contact_mm": max(r["pre_contact_mm"] for r in rows),
            "nudged_pre_contact_mm": max(r["nudged_pre_contact_mm"] for r in rows),
            "contact_steps": [r["contact_step"] for r in rows], "sampling_substeps": [r["sampling_substep"] for r in rows],
            "sensor_rel_err": worst["sensor_rel_err"], "sensor_worst_at": worst["sensor_worst_at"],
            "source_sensor_rel_err": max(r["source_sensor_rel_err"] for r in rows)}
