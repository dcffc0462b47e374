"""Two-arm recordings made the way other people's data looks (issue #31): low-dim, both arms
moving fast (hand turns of up to 0.2 rad a control step), observations stored

* as robosuite's ``env.step`` returns them (robomimic's ``get_observation`` while recording):
  each observable samples on a timer of its own, at some physics step within the control step,
  so a moving hand is observed up to a control step before the state stored beside it
  (TwoArmTransport's ``robot0_eef_quat`` 9e-4 off the hand of its own state); and
* as robomimic's ``dataset_states_to_obs`` re-extracts them from the states.

Each mirrors with default settings, and every low-dim key of its twin is what robosuite's own
sensors read in the twin's world: at the twin's states (re-extracted;
:func:`tests.robot_checks.sensor_error`), and, for ``env.step``'s observations, at the instant
the source's sensors sampled: the physics step the recorder saw them sample in, mirrored (the
sensors read the kinematics of that physics step's start and the joints of its end, as MuJoCo's
``mj_step`` leaves them)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import pytest
from robot_checks import planned_layouts, sensor_error, tolerances

from mirrorgen.commands.twin import MirrorOptions, mirror_file
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.rotations import quat_xyzw_multiply
from mirrorgen.io.robomimic_writer import RobomimicWriter
from mirrorgen.mirror.two_arm import mirror_two_arm_demo, mirror_two_arm_lowdim, plane_kind_for
from mirrorgen.scene.two_arm import TwoArmScene
from mirrorgen.validators.envs import import_robosuite
from mirrorgen.validators.record import (align_controller_with_xml_reset, attempt_seed, demo_model_xml,
                                         load_model_xml, low_dim_keys, recording_env, reset_to_state)

pytestmark = pytest.mark.sim

TASKS = ("TwoArmTransport", "TwoArmLift")
SEEDS = (0, 1)
STEPS = 80
TIMINGS = ("step", "states")


@dataclass
class Recording:
    """One demo of one task and seed: its files per timing, and for every observation row
    (``T + 1``: the reset's, then each step's) the source states before and after the physics
    step robosuite's sensors last sampled in."""

    paths: dict[str, Path] = field(default_factory=dict)
    before: np.ndarray | None = None
    after: np.ndarray | None = None


def _low_dim(env, raw: dict) -> dict[str, np.ndarray]:
    """The stored keys of one raw observation dict, as robomimic stores them."""
    return {k: np.array(raw["object-state" if k == "object" else k], dtype=np.float64) for k in low_dim_keys(env, raw)}


def _motion(rng: np.random.Generator, steps: int, robots: int, width: int) -> np.ndarray:
    """Each arm's OSC_POSE deltas: a 10 cm rise, then a Lissajous sweep with fast wrist turns
    (its own phases), grippers open."""
    t = np.arange(steps, dtype=np.float64)[:, None]
    out = []
    for _ in range(robots):
        ph = rng.uniform(0.0, 2.0 * np.pi, size=6)
        a = np.full((steps, width), -1.0)
        a[:, :3] = 0.5 * np.sin(t / np.array([7.0, 9.0, 11.0]) + ph[:3])
        a[:10, 2] = 1.0
        a[:, 3:6] = 0.4 * np.sin(t / np.array([5.0, 6.0, 8.0]) + ph[3:])
        out.append(a)
    return np.concatenate(out, axis=1)


def _rollout(env, actions: np.ndarray):
    """Step ``actions``: the states, ``env.step``'s observations, and for each observation the
    states before and after the physics step its sensors sampled in (the env's ``sim.step`` and
    ``_update_observables`` wrapped on the instance while it runs)."""
    probe = env._observables["robot0_eef_quat"]
    sim_step, update = env.sim.step, env._update_observables
    s0 = env.sim.get_state().flatten()
    last: dict = {"instant": (s0, s0)}  # the reset's own observation, until a sensor samples

    def step(*args, **kwargs):
        last["before"] = env.sim.get_state().flatten()
        sim_step(*args, **kwargs)

    def sample(*args, **kwargs):
        value = probe.obs
        update(*args, **kwargs)
        if probe.obs is not value and "before" in last:
            last["instant"] = (last["before"], env.sim.get_state().flatten())

    states, obs, instants = [s0], [_low_dim(env, env._get_observations(force_update=True))], [(s0, s0)]
    env.sim.step, env._update_observables = step, sample
    try:
        for a in actions:
            raw = env.step(a)[0]
            states.append(env.sim.get_state().flatten())
            obs.append(_low_dim(env, raw))
            instants.append(last["instant"])
    finally:
        env.sim.step, env._update_observables = sim_step, update
    return np.array(states), obs, instants


def _write(path: Path, env_args: dict, xml: str, states, obs: list[dict], actions) -> None:
    stacked = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
    dones = np.zeros(len(actions), dtype=np.int64)
    dones[-1] = 1
    with RobomimicWriter(path, env_args, overwrite=True) as writer:
        writer.write_demo(None, actions=actions, states=states[:-1], obs={k: v[:-1] for k, v in stacked.items()},
                          next_obs={k: v[1:] for k, v in stacked.items()}, rewards=np.zeros(len(actions)),
                          dones=dones, model_file=xml)
        writer.write_train_valid_masks(val_ratio=0.5, seed=0)


def _record_task(task: str, out: Path) -> tuple[object, dict]:
    """The env of ``task`` and one :class:`Recording` per seed, each written in both timings."""
    env, env_args, model_xml, _ = recording_env(task, "any", SEEDS[0], [], 84, "Panda")
    recs = {}
    for seed in SEEDS:
        np.random.seed(attempt_seed(seed, 0))
        env.reset()
        xml = demo_model_xml(env, model_xml)
        align_controller_with_xml_reset(env)
        actions = _motion(np.random.default_rng(seed), STEPS, len(env.robots), env.action_dim // len(env.robots))
        states, stepped, instants = _rollout(env, actions)
        rec = Recording(before=np.array([b for b, _ in instants]), after=np.array([a for _, a in instants]))
        extracted = []
        for s in states:
            reset_to_state(env, s)
            extracted.append(_low_dim(env, env._get_observations(force_update=True)))
        for timing, obs in (("step", stepped), ("states", extracted)):
            rec.paths[timing] = out / f"{task}_s{seed}_{timing}.hdf5"
            _write(rec.paths[timing], env_args, xml, states, obs, actions)
        recs[seed] = rec
    return env, recs


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Task -> (its env, seed -> :class:`Recording`)."""
    import_robosuite()
    out = tmp_path_factory.mktemp("two_arm_foreign")
    done = {task: _record_task(task, out) for task in TASKS}
    yield done
    for env, _ in done.values():
        env.close()


@pytest.fixture(scope="module")
def twins(recorded, tmp_path_factory):
    """(task, seed, timing) -> the twin ``mirror`` writes with default settings."""
    out = tmp_path_factory.mktemp("two_arm_foreign_twins")
    paths = {}
    for task, (_, recs) in recorded.items():
        for seed, rec in recs.items():
            for timing, src in rec.paths.items():
                paths[task, seed, timing] = out / f"{src.stem}_twin.hdf5"
                mirror_file(src, paths[task, seed, timing], MirrorOptions(), progress=False)
    return paths


def _sensors_at(env, before: np.ndarray, after: np.ndarray) -> dict[str, np.ndarray]:
    """robosuite's low-dim observation as its sensors read it right after the physics step from
    ``before`` to ``after``: MuJoCo's ``mj_step`` leaves the kinematics (bodies, sites) of the step's
    start and the joints' positions and velocities of its end."""
    reset_to_state(env, before)
    nq = env.sim.model.nq
    env.sim.data.qpos[:] = after[1:1 + nq]
    env.sim.data.qvel[:] = after[1 + nq:]
    return _low_dim(env, env._get_observations(force_update=True))


def _worst_at_instants(env, grp, before: np.ndarray, after: np.ndarray, layouts: dict) -> tuple[float, str]:
    """Worst |stored - robosuite at the sampling instants| over every low-dim key of ``grp``,
    relative to the key's tolerance (:func:`tests.robot_checks.tolerances`; <= 1 passes)."""
    load_model_xml(env, grp.attrs["model_file"])
    rows = [_sensors_at(env, b, a) for b, a in zip(before, after)]
    worst, where = 0.0, ""
    for key in rows[0]:
        want = np.stack([r[key] for r in rows])
        tol = tolerances(layouts, key, want.shape[1])
        for part, got, ref in (("obs", grp[f"obs/{key}"][()], want[:-1]), ("next_obs", grp[f"next_obs/{key}"][()],
                                                                            want[1:])):
            rel = np.abs(got - ref) / tol
            if float(rel.max()) > worst:
                worst, where = float(rel.max()), f"{part}/{key}[{int(np.argmax(rel.max(axis=1)))}]"
    return worst, where


def _twin_instants(rec: Recording, twin_grp, src_grp) -> tuple[np.ndarray, np.ndarray]:
    """The twin's states at the source's sampling instants: each mirrored as ``mirror`` mirrors the
    demo (its first row the demo's first state, where each object's symmetry is picked), checked
    against the twin's stored states."""
    states = src_grp["states"][()]
    keys = [f"obs/{k}" for k in src_grp["obs"]]
    scene = TwoArmScene.from_xml(src_grp.attrs["model_file"], plane=plane_kind_for(keys))
    n = len(states)
    mirrored = scene.mirror_states(np.concatenate([states, rec.before, rec.after]))
    np.testing.assert_array_equal(mirrored[:n], twin_grp["states"][()])
    return mirrored[n:n + len(rec.before)], mirrored[n + len(rec.before):]


@pytest.mark.parametrize("task", TASKS)
def test_every_recording_mirrors_with_default_settings(twins, task):
    for seed in SEEDS:
        for timing in TIMINGS:
            with h5py.File(twins[task, seed, timing], "r") as f:
                assert len(f["data"]) == 1 and "obs/robot0_eef_quat" in f["data/demo_0"]


@pytest.mark.parametrize("task", TASKS)
def test_the_recorder_knows_when_robosuite_sampled(recorded, task):
    """The source's own ``env.step`` observations are robosuite's sensors at the recorded
    instants (what makes the twin's check below robosuite's word), and are off the states they are
    stored beside: the lag the twin must keep."""
    env, recs = recorded[task]
    for seed, rec in recs.items():
        with h5py.File(rec.paths["step"], "r") as f:
            layouts = planned_layouts(rec.paths["step"])
            worst, where = _worst_at_instants(env, f["data/demo_0"], rec.before, rec.after, layouts)
            assert worst <= 1.0, f"{task} seed {seed}: {where} {worst:.2f} x its tolerance"
            lag = sensor_error(env, f["data/demo_0"], layouts)
            assert lag[0] > 100.0, f"{task} seed {seed}: env.step's observations are their states' ({lag})"


@pytest.mark.parametrize("task", TASKS)
def test_env_step_twin_is_what_robosuite_reads_in_the_twin_world_when_it_sampled(recorded, twins, task):
    env, recs = recorded[task]
    for seed, rec in recs.items():
        with h5py.File(rec.paths["step"], "r") as fs, h5py.File(twins[task, seed, "step"], "r") as ft:
            before, after = _twin_instants(rec, ft["data/demo_0"], fs["data/demo_0"])
            worst, where = _worst_at_instants(env, ft["data/demo_0"], before, after, planned_layouts(rec.paths["step"]))
        assert worst <= 1.0, f"{task} seed {seed}: twin's {where} is {worst:.2f} x its tolerance off robosuite's"


@pytest.mark.parametrize("task", TASKS)
def test_re_extracted_twin_is_what_robosuite_reads_at_the_twin_states(recorded, twins, task):
    env, recs = recorded[task]
    for seed, rec in recs.items():
        with h5py.File(twins[task, seed, "states"], "r") as ft:
            worst, where = sensor_error(env, ft["data/demo_0"], planned_layouts(rec.paths["states"]))
        assert worst <= 1.0, f"{task} seed {seed}: twin's {where} is {worst:.2f} x its tolerance off robosuite's"


def _demo_arrays(path: Path) -> tuple[dict[str, np.ndarray], TwoArmScene]:
    with h5py.File(path, "r") as f:
        grp = f["data/demo_0"]
        arrays = {k: grp[k][()] for k in ("states", "actions")}
        arrays.update({f"{p}/{k}": grp[f"{p}/{k}"][()] for p in ("obs", "next_obs") for k in grp[p]
                       if k.startswith("robot")})
        return arrays, TwoArmScene.from_xml(grp.attrs["model_file"], plane="sagittal")


def test_an_observed_hand_far_from_its_state_is_refused_naming_both(recorded):
    """A hand 120 deg from the hand of its own state is no observation of it (robosuite's lag is
    a fraction of a degree): refused, the row, the angle and both quaternions named."""
    arrays, scene = _demo_arrays(recorded["TwoArmLift"][1][SEEDS[0]].paths["states"])
    q = arrays["obs/robot1_eef_quat"]
    turn = np.array([np.sin(np.radians(60.0)), 0.0, 0.0, np.cos(np.radians(60.0))])  # 120 deg about the hand's x
    q[5] = quat_xyzw_multiply(q[5], turn)
    with pytest.raises(MirrorgenError, match=r"obs/robot1_eef_quat.*at row 5 the observed hand is 120.0 deg from "
                                             r"the hand of its own state \(xyzw \[.*\] mirrored, \[.*\] in the twin"):
        mirror_two_arm_demo(arrays, scene, lambda x: x)


def test_a_hand_the_joint_map_does_not_mirror_is_refused_naming_both(recorded):
    """The mirror checked on the states: source states whose arm is 1e-6 rad off the one the twin's
    states mirror are refused, both hands' quaternions named."""
    arrays, scene = _demo_arrays(recorded["TwoArmLift"][1][SEEDS[0]].paths["states"])
    states = arrays["states"]
    twin_states = scene.mirror_states(states)
    shifted = states.copy()
    shifted[7, 1 + scene.arms[0].arm_joints[1].qpos_adr] += 1e-6
    low = {k[4:]: v for k, v in arrays.items() if k.startswith("obs/")}
    with pytest.raises(MirrorgenError, match=r"at row 7 the twin's robot0 hand is [\d.e-]+ off the reflection of the "
                                             r"source's robot0 hand \(xyzw \[.*\] in the twin's state, \[.*\] reflected"):
        mirror_two_arm_lowdim(low, twin_states, scene, None, {}, shifted)
