"""robomimic's own tools as clients of a file (run in the playback venv): ``python
robomimic_clients.py success|states-to-obs ...``.

Not a test module: ``tests/test_robomimic_clients.py`` runs it with the Python of the robomimic
playback venv (``tests/venv_fixtures.py::playback_env``: MimicGen's robomimic over the main venv's
robosuite, MuJoCo and mimicgen), as ``tests/robomimic_playback.py`` runs ``playback_dataset.py``,
and with the same detour of ``robomimic.utils.file_utils``' training imports (its
:func:`~robomimic_playback.file_utils_without_training_stack`).

* ``success --dataset F [F ...] [--n N]``: for each demo, what ``playback_dataset.py
  --use-actions`` does, step for step: the environment built by
  ``EnvUtils.create_env_from_metadata`` from the file's ``env_args``
  (``FileUtils.get_env_metadata_from_dataset``), ``env.reset()``, ``env.reset_to`` the demo's
  ``states[0]`` and ``model_file``, then ``env.step`` of every action; besides, after each step,
  whether ``env.is_success()["task"]`` holds, and how far robot0's grip site in the state the
  step reached (``env.get_state()``, which the script compares with ``states[i + 1]``) is from
  the grip site in ``states[i + 1]`` (``grip_site_off_states_mm``, the worst step). One JSON line
  per demo on stdout.
* ``states-to-obs --dataset F [F ...] --output G [G ...] [--n N]``: robomimic's
  ``scripts/dataset_states_to_obs.py`` itself (``runpy``, as ``__main__``) with ``--dataset F
  --output_name G --done_mode 2 --exclude-next-obs --n N``, which writes G beside F; one JSON
  line per file.

Several files share one process (importing torch and robosuite is most of a small file's
time); a file that fails prints ``{"dataset": F, "error": ..., "traceback": ...}`` and the
others still run (exit status 1 then).

robomimic's ``EnvRobosuite`` imports ``mimicgen_envs``, the name MimicGen's environments had
before its 1.0 release; MimicGen 1.0 registers them with robosuite when ``mimicgen`` is imported,
so a MimicGen task's environment is registered that way first (its prints go to stderr).
"""
from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import runpy
import sys
import traceback

import h5py
import numpy as np

from robomimic_playback import file_utils_without_training_stack


def register_envs(dataset: str) -> None:
    """MimicGen's environments registered with robosuite, if the file's environment is one of them."""
    from robosuite.environments.base import REGISTERED_ENVS

    with h5py.File(dataset, "r") as f:
        env_name = json.loads(f["data"].attrs["env_args"])["env_name"]
    if env_name not in REGISTERED_ENVS:
        with contextlib.redirect_stdout(sys.stderr):
            import mimicgen  # noqa: F401  registers MimicGen's tasks with robosuite


class GripSite:
    """robot0's grip site at a flattened state (``[time, qpos, qvel]``), by forward kinematics in a
    ``MjData`` of its own: the env's simulation is not touched."""

    def __init__(self, base_env):
        import mujoco

        self.mujoco, self.model = mujoco, base_env.sim.model._model
        self.data = mujoco.MjData(self.model)
        name = base_env.robots[0].gripper.important_sites["grip_site"]
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name)

    def at(self, state: np.ndarray) -> np.ndarray:
        self.data.qpos[:] = state[1:1 + self.model.nq]
        self.mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site].copy()

    def distance(self, a: np.ndarray, b: np.ndarray) -> float:
        return float(np.linalg.norm(self.at(a) - self.at(b)))


def demo_names(f: h5py.File, n: int | None) -> list[str]:
    """robomimic's order: by demo number, the first ``n``."""
    demos = sorted(f["data"], key=lambda name: int(name[5:]))
    return demos if n is None else demos[:n]


def success(dataset: str, n: int | None) -> None:
    """playback_dataset.py --use-actions, recording robosuite's success check after every step."""
    import robomimic.utils.env_utils as EnvUtils
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils

    # as the script: ObsUtils needs a spec, any will do for playback
    ObsUtils.initialize_obs_utils_with_obs_specs(obs_modality_specs=dict(obs=dict(low_dim=["robot0_eef_pos"], rgb=[])))
    env_meta = FileUtils.get_env_metadata_from_dataset(dataset_path=dataset)
    env = EnvUtils.create_env_from_metadata(env_meta=env_meta, render=False, render_offscreen=False)
    with h5py.File(dataset, "r") as f:
        for ep in demo_names(f, n):
            grp = f["data"][ep]
            states, actions = grp["states"][()], grp["actions"][()]
            env.reset()
            env.reset_to({"states": states[0], "model": grp.attrs["model_file"]})
            site = GripSite(env.env)
            hits, drift = [], []
            for i, a in enumerate(actions):
                env.step(a)
                hits.append(bool(env.is_success()["task"]))
                if i < len(actions) - 1:   # env.get_state()["states"], without its model XML
                    drift.append(site.distance(np.array(env.env.sim.get_state().flatten()), states[i + 1]))
            print(json.dumps({"dataset": dataset, "demo": ep, "steps": len(actions), "success": any(hits),
                              "success_at_end": bool(hits and hits[-1]),
                              "first_success_step": hits.index(True) if any(hits) else None,
                              "grip_site_off_states_mm": max(drift, default=0.0) * 1e3}), flush=True)


def states_to_obs(dataset: str, output: str, n: int | None) -> None:
    """robomimic's dataset_states_to_obs.py, as ``python -m robomimic.scripts.dataset_states_to_obs``."""
    if os.path.dirname(output) not in ("", os.path.dirname(os.path.abspath(dataset))):
        raise ValueError(f"{output}: dataset_states_to_obs writes beside {dataset}; give a file name")
    argv = ["--dataset", dataset, "--output_name", os.path.basename(output), "--done_mode", "2",
            "--exclude-next-obs"] + ([] if n is None else ["--n", str(n)])
    sys.argv = [os.path.join("robomimic", "scripts", "dataset_states_to_obs.py"), *argv]
    runpy.run_module("robomimic.scripts.dataset_states_to_obs", run_name="__main__", alter_sys=True)
    print(json.dumps({"dataset": dataset,
                      "output": os.path.join(os.path.dirname(dataset), os.path.basename(output))}), flush=True)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("success", "states-to-obs"):
        p = sub.add_parser(name)
        p.add_argument("--dataset", nargs="+", required=True)
        p.add_argument("--n", type=int, default=None)
        if name == "states-to-obs":
            p.add_argument("--output", nargs="+", required=True,
                           help="file names, one per --dataset, each written beside it")
    args = parser.parse_args(argv)
    outputs = getattr(args, "output", [None] * len(args.dataset))
    if len(outputs) != len(args.dataset):
        parser.error(f"{len(args.dataset)} --dataset but {len(outputs)} --output")
    if importlib.util.find_spec("torchvision") is None:
        file_utils_without_training_stack()
    failed = 0
    for dataset, output in zip(args.dataset, outputs):
        try:
            register_envs(dataset)
            if args.command == "success":
                success(dataset, args.n)
            else:
                states_to_obs(dataset, output, args.n)
        except Exception as exc:  # noqa: BLE001  reported per file; the other files still run
            print(json.dumps({"dataset": dataset, "error": f"{type(exc).__name__}: {exc}",
                              "traceback": traceback.format_exc()[-3000:]}), flush=True)
            failed += 1
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
