"""Recordings made the way other people's data looks, not the way ``record`` makes its own.

``record`` writes what robomimic's pipeline writes for its scripted policies: observations
re-extracted from the states, ``robot0_joint_pos`` switched on, one grasp per task. Users bring
other data (issue #31), so the tests record it too, along four axes of :class:`ForeignSpec`:

* ``motion``: ``explore`` (noisy OSC_POSE deltas toward the nearest free body, the gripper
  opening and closing at random: contact at speed), ``scripted`` (the task's scripted policy) or
  ``keep_yaw`` (the scripted policy with the hand kept at its start yaw: a top-down grasp that
  never turns the hand, so a nut is held near a half turn from it);
* ``obs``: ``step`` (what ``env.step`` returns, robomimic's ``get_observation``: body
  positions from the last physics substep's start, one substep behind the stored state) or
  ``states`` (re-extracted from each state, as ``dataset_states_to_obs`` does);
* ``observables``: ``default`` (robosuite's: no ``robot0_joint_pos``) or ``robomimic`` (robomimic's
  activation, ``joint_pos`` and ``eef_vel`` on);
* ``object_dtype``: ``obs/object`` stored as float64 (robomimic) or float32.

States and actions are those the env stepped; no ``sim.forward()`` is added after a step (a
recorder that adds one changes nothing the env's next step reads: it forwards first itself).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from mirrorgen.errors import UsageError
from mirrorgen.io.robomimic_writer import RobomimicWriter
from mirrorgen.validators.envs import import_robosuite
from mirrorgen.validators.record import (align_controller_with_xml_reset, attempt_seed, demo_model_xml,
                                         recording_env, reset_to_state)

MOTIONS = ("explore", "scripted", "keep_yaw")
OBS_TIMINGS = ("step", "states")
OBSERVABLES = ("default", "robomimic")
OBJECT_DTYPES = ("float64", "float32")


@dataclasses.dataclass(frozen=True)
class ForeignSpec:
    """One foreign recording: ``demos`` demos of ``steps`` env steps of ``task`` with ``robot``."""

    task: str
    robot: str = "Panda"
    motion: str = "explore"
    obs: str = "step"
    observables: str = "default"
    object_dtype: str = "float64"
    seed: int = 0
    demos: int = 2
    steps: int = 80

    def __post_init__(self):
        for value, allowed in ((self.motion, MOTIONS), (self.obs, OBS_TIMINGS), (self.observables, OBSERVABLES),
                               (self.object_dtype, OBJECT_DTYPES)):
            if value not in allowed:
                raise UsageError(f"{value!r} is not one of {', '.join(allowed)}")

    @property
    def name(self) -> str:
        return (f"{self.task}-{self.robot}-{self.motion}-{self.obs}-{self.observables}-{self.object_dtype}"
                f"-s{self.seed}")


class ExplorePolicy:
    """Noisy OSC_POSE deltas toward the free body nearest each arm's grip site (re-chosen every
    ``retarget`` steps), random wrist turns, the gripper toggled at random: exploratory,
    contact-rich motion like a teleoperator's first minutes. Every arm of a two-arm env moves.
    Deterministic in ``rng``."""

    retarget = 25

    def __init__(self, env, rng: np.random.Generator):
        import mujoco

        self.env, self.rng = env, rng
        m = env.sim.model._model
        self.free_bodies = sorted({int(m.jnt_bodyid[j]) for j in range(m.njnt)
                                   if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE})
        self.sites = [env.sim.model.site_name2id(f"gripper{i}_grip_site") for i in range(len(env.robots))]
        self.t = 0
        self.bodies: list[int | None] = [None] * len(self.sites)
        self.grips = [-1.0] * len(self.sites)

    def act(self) -> np.ndarray:
        width = self.env.action_dim // len(self.env.robots)
        out = [self._arm_action(i, width) for i in range(len(self.sites))]
        self.t += 1
        return np.concatenate(out)

    def _arm_action(self, i: int, width: int) -> np.ndarray:
        data = self.env.sim.data
        eef = np.array(data.site_xpos[self.sites[i]])
        if self.t % self.retarget == 0:
            self.bodies[i] = self._nearest(eef)
        if self.rng.random() < 0.06:
            self.grips[i] = -self.grips[i]
        body = self.bodies[i]
        target = eef + self.rng.normal(0.0, 0.03, 3) if body is None else \
            np.array(data.xpos[body]) + self.rng.normal(0.0, 0.02, 3)
        a = np.zeros(width)
        a[:3] = np.clip(8.0 * (target - eef) + self.rng.normal(0.0, 0.15, 3), -1.0, 1.0)
        a[3:6] = np.clip(self.rng.normal(0.0, 0.25, 3), -0.5, 0.5)
        if width > 6:
            a[6] = self.grips[i]
        return a

    def _nearest(self, eef: np.ndarray) -> int | None:
        if not self.free_bodies:
            return None
        pos = self.env.sim.data.xpos[self.free_bodies]
        return self.free_bodies[int(np.argmin(np.linalg.norm(pos - eef, axis=1)))]


def keep_yaw_policy(cls):
    """``cls`` (a scripted pick policy) with every grasp and carry at the hand's start yaw."""

    class KeepYaw(cls):
        def reset(self) -> None:
            super().reset()
            self._start_yaw = self.eef_yaw()

        def pick_phases(self, grasp_point, grasp_yaw):
            return super().pick_phases(grasp_point, self._start_yaw)

        def servo(self, target_pos, target_yaw, gripper, **kw):
            return super().servo(target_pos, self._start_yaw, gripper, **kw)

    KeepYaw.__name__ = f"KeepYaw{cls.__name__}"
    return KeepYaw


def _policy(spec: ForeignSpec, env, rng: np.random.Generator):
    if spec.motion == "explore":
        return ExplorePolicy(env, rng)
    from mirrorgen.validators.policies import POLICIES

    if spec.task not in POLICIES:
        raise UsageError(f"no scripted policy for task {spec.task!r}", hint="use motion='explore'")
    cls = POLICIES[spec.task] if spec.motion == "scripted" else keep_yaw_policy(POLICIES[spec.task])
    policy = cls(env, rng=rng)
    policy.reset()
    return policy


def set_observables(env, observables: str) -> None:
    """robosuite's default activation (``make_env`` applies robomimic's) when ``default``."""
    if observables == "default":
        for name in env.observation_names:
            if name.endswith("joint_pos") or "eef_vel" in name:
                env.modify_observable(observable_name=name, attribute="active", modifier=False)


def _low_dim(raw: dict, object_dtype: str) -> dict[str, np.ndarray]:
    """robomimic's ``get_observation`` of one raw dict: ``object`` and every ``robotN_`` key."""
    out = {"object": np.array(raw["object-state"], dtype=object_dtype)}
    for k, v in raw.items():
        if k.startswith("robot") and not k.endswith(("proprio-state", "_image", "_depth")):
            out[k] = np.array(v, dtype=np.float64)
    return out


def _rollout(env, policy, spec: ForeignSpec):
    """(states, actions, observations per state) of one demo from the current state."""
    states = [env.sim.get_state().flatten()]
    per_state = [_low_dim(env._get_observations(force_update=True), spec.object_dtype)]
    actions, rewards = [], []
    for _ in range(spec.steps):
        a = np.asarray(policy.act(), dtype=np.float64)
        raw, reward, _, _ = env.step(a)
        actions.append(a)
        rewards.append(float(reward))
        states.append(env.sim.get_state().flatten())
        per_state.append(_low_dim(raw, spec.object_dtype))
    if spec.obs == "states":  # dataset_states_to_obs: set each state, forward, read
        per_state = []
        for st in states:
            reset_to_state(env, st)
            per_state.append(_low_dim(env._get_observations(force_update=True), spec.object_dtype))
    return np.array(states), np.array(actions), per_state, np.array(rewards)


def record_foreign(out_path, spec: ForeignSpec, *, overwrite: bool = False) -> dict:
    """Record ``spec`` into ``out_path`` (robomimic's HDF5 layout); every demo is kept."""
    t_start = time.perf_counter()
    out_path = Path(out_path)
    import_robosuite()
    env, env_args, model_xml, _ = recording_env(spec.task, "any", spec.seed, [], 84, spec.robot)
    set_observables(env, spec.observables)
    try:
        with RobomimicWriter(out_path, env_args, overwrite=overwrite) as writer:
            for i in range(spec.demos):
                a_seed = attempt_seed(spec.seed, i)
                np.random.seed(a_seed)
                env.reset()
                xml = demo_model_xml(env, model_xml)
                align_controller_with_xml_reset(env)
                policy = _policy(spec, env, np.random.default_rng(a_seed))
                states, actions, per_state, rewards = _rollout(env, policy, spec)
                stacked = {k: np.stack([o[k] for o in per_state]) for k in per_state[0]}
                dones = np.zeros(len(actions), dtype=np.int64)
                dones[-1] = 1
                writer.write_demo(None, actions=actions, states=states[:-1],
                                  obs={k: v[:-1] for k, v in stacked.items()},
                                  next_obs={k: v[1:] for k, v in stacked.items()},
                                  rewards=rewards, dones=dones, model_file=xml,
                                  attrs={"mirrorgen_seed": a_seed})
            writer.set_data_attr("mirrorgen_foreign", dataclasses.asdict(spec))
            writer.write_train_valid_masks(val_ratio=0.5, seed=spec.seed)
    finally:
        env.close()
    return {"path": str(out_path), "spec": spec.name, "demos": spec.demos, "seconds": time.perf_counter() - t_start}
