"""Quaternions at and near half turns: the twin's sign is robosuite's own, in every dtype (issue #31).

A top-down grasp holds a nut near a half turn from the hand at every step (``w`` of
``SquareNut_to_robot0_eef_quat`` between 0 and 0.07). There robosuite's ``mat2quat``, which
computes in float32 and returns ``w >= 0``, decides the sign of the whole quaternion by rounding,
and a twin that keeps the formula's sign is off by 2 in every component.

Here the poses are set, not recorded: NutAssemblySquare's nut is put at rotations from the hand
whose quaternion has ``|w|`` from 0 to 1e-3, both signs, about every axis (PickPlaceCan's can too;
the nut's and Lift's cube's world quaternions likewise), stored float64 and float32. The file is mirrored with default
settings (derived layout, checked against the shipped table) and every twin row must equal
robosuite's own sensor for the twin's state, sign included.
"""
from __future__ import annotations

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

pytestmark = pytest.mark.sim

W = (0.0, 1e-7, 1e-6, 1e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3)
AXES = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 0], [0, 1, 1], [1, 1, 1], [-1, 2, 0.5]], float)
FLOAT32_TOL = 2e-6
FLOAT64_TOL = 1e-9


def _near_half_turns() -> np.ndarray:
    """xyzw quaternions with ``w`` in ``±W`` about each axis (``-w``: the same turn about ``-axis``)."""
    out = []
    for axis in AXES / np.linalg.norm(AXES, axis=1, keepdims=True):
        for w in W:
            for sign in (1.0, -1.0):
                out.append(np.append(axis * np.sqrt(1 - w * w), sign * w))
    return np.array(out)


def _quat_xyzw_to_mat(q):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


def _mat_to_wxyz(R):
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _states(env, body: str, rel: bool) -> np.ndarray:
    """States of ``env`` (just reset) with ``body``'s free joint turned to each near-half-turn
    rotation: relative to the hand body (``rel``) or in the world; its position kept."""
    sim = env.sim
    base = sim.get_state().flatten()
    jid = sim.model.body_jntadr[sim.model.body_name2id(body)]
    adr = 1 + sim.model.jnt_qposadr[jid]
    R_hand = np.array(sim.data.body_xmat[sim.model.body_name2id("robot0_right_hand")]).reshape(3, 3)
    rows = []
    for q in _near_half_turns():
        R = _quat_xyzw_to_mat(q)
        x = base.copy()
        x[adr + 3:adr + 7] = _mat_to_wxyz(R_hand @ R if rel else R)
        rows.append(x)
    return np.array(rows)


def _record(path, task: str, body: str, rel: bool, dtype) -> None:
    from mirrorgen.io.robomimic_writer import RobomimicWriter
    from mirrorgen.validators.record import observation_at, recording_env

    env, env_args, xml, _ = recording_env(task, "any", 0, [], 84)
    try:
        env.reset()
        model = env.sim.model.get_xml()
        states = _states(env, body, rel)
        rows = [observation_at(env, s) for s in states]
        obs = {k: np.stack([r[k] for r in rows]) for k in rows[0]}
        obs["object"] = obs["object"].astype(dtype)
        T = len(states) - 1
        with RobomimicWriter(path, env_args, overwrite=True) as w:
            w.write_demo(None, actions=np.zeros((T, 7)), states=states[:-1],
                         obs={k: v[:-1] for k, v in obs.items()}, next_obs={k: v[1:] for k, v in obs.items()},
                         rewards=np.zeros(T), dones=np.zeros(T, dtype=np.int64), model_file=model)
    finally:
        env.close()


def _sensor(env, model_file: str, states: np.ndarray) -> np.ndarray:
    from mirrorgen.validators.record import load_model_xml, observation_at

    load_model_xml(env, model_file)
    return np.stack([observation_at(env, s)["object"] for s in states])


#: (task, body, relative to the hand): the nut's ``SquareNut_to_robot0_eef_quat`` and the can's
#: ``Can_to_robot0_eef_quat`` (float32 ``mat2pose``), their and the cube's world ``xquat`` (float64)
CASES = [("NutAssemblySquare", "SquareNut_main", True), ("NutAssemblySquare", "SquareNut_main", False),
         ("PickPlaceCan", "Can_main", True), ("Lift", "cube_main", False)]


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("task,body,rel", CASES, ids=[f"{t}-{'hand' if r else 'world'}" for t, _, r in CASES])
def test_twin_quaternions_near_half_turns_have_robosuites_sign(tmp_path, task, body, rel, dtype):
    from mirrorgen.scene.object_state import load_object_layout
    from mirrorgen.validators.envs import make_env

    src, twin = tmp_path / "src.hdf5", tmp_path / "twin.hdf5"
    _record(src, task, body, rel, dtype)
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "mirror", str(src), str(twin), "-q"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with h5py.File(twin, "r") as f:
        g = f["data/demo_0"]
        env = make_env(json.loads(f["data"].attrs["env_args"]), render_cameras=False)
        try:
            want = _sensor(env, g.attrs["model_file"], g["states"][()])
        finally:
            env.close()
        got = g["obs/object"][()]
        prov = json.loads(f["data"].attrs["mirrorgen"])
    tol = np.full(want.shape[1], FLOAT64_TOL if dtype == "float64" else FLOAT32_TOL)
    for c in load_object_layout(task).components:
        if c.precision == "float32":
            tol[c.slice] = FLOAT32_TOL
    err = np.abs(got - want) / tol
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= 1.0, (f"row {worst[0]} column {worst[1]}: twin {got[worst[0]].tolist()} vs robosuite "
                              f"{want[worst[0]].tolist()}", prov.get("layouts", prov))
