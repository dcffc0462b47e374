"""The floor of ``validate --replay``: a bare robosuite loop over the same demos.

``python -m bench.replay TWIN N [--render]`` builds the environment once (the same
``env_args`` and construction as the tool: :func:`mirrorgen.validators.envs.make_env`), then
for each of the first N demos does what robomimic's playback does and nothing more: load the
demo's ``model_file``, set ``states[0]``, step its actions, ask ``_check_success()``. With
``--render`` the camera observations are on, so every step renders the dataset's cameras.
Prints JSON: per-demo seconds and successes, and the setup time.
"""
from __future__ import annotations

import json
import os
import sys
import time


def main(argv: list[str]) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    path, n = argv[0], int(argv[1])
    render = "--render" in argv
    t0 = time.perf_counter()
    import h5py

    from mirrorgen.io import dataset
    from mirrorgen.validators.envs import make_env

    with h5py.File(path, "r") as f:
        env_args = dataset.env_args(f, path)
        names = dataset.demo_names(f)[:n]
        env = make_env(env_args, render_cameras=render, hard_reset=False)
        setup = time.perf_counter() - t0
        rows = []
        for name in names:
            t = time.perf_counter()
            grp = f["data"][name]
            xml = grp.attrs["model_file"]
            actions, states = grp["actions"][()], grp["states"][()]
            env.reset_from_xml_string(env.edit_model_xml(xml.decode() if isinstance(xml, bytes) else xml))
            env.sim.reset()
            env.sim.set_state_from_flattened(states[0])
            env.sim.forward()
            success = False
            for a in actions:
                env.step(a)
                success |= bool(env._check_success())
            rows.append({"name": name, "seconds": time.perf_counter() - t, "success": success,
                         "steps": int(len(actions))})
    env.close()
    print(json.dumps({"setup_seconds": setup, "demos": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
