"""A twin holds exactly what robosuite's own sensors report for the twin's states.

For every task the tests record: mirror with default settings, re-create the env, load each
twin demo's ``model_file``, set each of its states, and read robosuite's observations. Every
low-dim key must equal the twin's, with no sign freedom: a policy sees ``-q`` as another input
than ``q``. Precision: 1e-9 for float64 keys (MuJoCo's ``xquat``/``xpos`` and joint values);
float32 precision (2e-6) for the ``obs/object`` components robosuite computes in float32
(``transform_utils.mat2quat`` relative poses), which the layout marks ``precision="float32"``.
``next_obs[t]`` is checked against ``states[t + 1]``; the last ``next_obs`` row has no stored
state and is checked for sign continuity.
"""
from __future__ import annotations

import h5py
import numpy as np
import pytest

from mirrorgen.scene.object_state import load_object_layout

pytestmark = pytest.mark.sim

FIXTURES = ["lift_lowdim", "stack_lowdim", "square_lowdim", "stack_images"]
FLOAT64_TOL = 1e-9
FLOAT32_TOL = 2e-6


def _tolerances(env_name: str, key: str, width: int) -> np.ndarray:
    tol = np.full(width, FLOAT64_TOL)
    if key == "object":
        for c in load_object_layout(env_name).components:
            if c.precision == "float32":
                tol[c.slice] = FLOAT32_TOL
    return tol


def _sensor_rows(env, grp, cameras=()):
    """Robosuite's observation of every state of a demo, stacked: key -> (T, D)."""
    from mirrorgen.validators.record import load_model_xml, observation_at

    xml = grp.attrs["model_file"]
    load_model_xml(env, xml.decode() if isinstance(xml, bytes) else xml)
    rows = [observation_at(env, s, cameras) for s in grp["states"][()]]
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


@pytest.mark.parametrize("name", FIXTURES)
def test_every_low_dim_key_is_what_robosuite_reports_for_the_twin_state(twins, replay_env, name):
    import json

    _, twin, _ = twins(name)
    env = replay_env(twin)
    worst: dict[str, float] = {}
    with h5py.File(twin, "r") as f:
        env_name = json.loads(f["data"].attrs["env_args"])["env_name"]
        for demo in f["data"]:
            grp = f["data"][demo]
            sensed = _sensor_rows(env, grp)
            for key, want in sensed.items():
                tol = _tolerances(env_name, key, want.shape[1])
                got = grp[f"obs/{key}"][()]
                err = np.abs(got - want)
                bad = np.argwhere(err > tol)
                assert not bad.size, (f"{demo} obs/{key}[{bad[0][0]}, {bad[0][1]}] = {got[tuple(bad[0])]!r}, "
                                      f"robosuite reports {want[tuple(bad[0])]!r} for the twin's state")
                nxt = grp[f"next_obs/{key}"][()]
                err_next = np.abs(nxt[:-1] - want[1:])
                bad = np.argwhere(err_next > tol)
                assert not bad.size, f"{demo} next_obs/{key}[{bad[0][0]}, {bad[0][1]}] differs from states[t + 1]"
                worst[key] = max(worst.get(key, 0.0), float(err.max()), float(err_next.max(initial=0.0)))
            last, before = grp["next_obs/robot0_eef_quat"][-1], grp["next_obs/robot0_eef_quat"][-2]
            assert float(last @ before) > 0, f"{demo} next_obs/robot0_eef_quat flips sign at its last row"
    print(f"\n{name}: worst |twin - robosuite| per key: " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))
    assert set(worst) >= {"robot0_eef_quat", "robot0_eef_pos", "object"}


@pytest.mark.parametrize("name", ["lift_lowdim", "square_lowdim"])
def test_the_sources_match_their_own_states(replay_env, request, name):
    """The premise: the recorder's own observations are robosuite's for its states, so the
    twin's exactness above is the mirror's doing, not a loose tolerance."""
    src = request.getfixturevalue(name)
    env = replay_env(src)
    with h5py.File(src, "r") as f:
        grp = f["data"]["demo_0"]
        for key, want in _sensor_rows(env, grp).items():
            np.testing.assert_array_equal(grp[f"obs/{key}"][()], want, err_msg=key)


def _observed_by_robosuite(env, path) -> None:
    """``path`` with every low-dim ``obs``/``next_obs`` key of every demo what robosuite reports for
    its states (in its own ``model_file``; the last ``next_obs`` row has no state and is kept)."""
    with h5py.File(path, "r+") as f:
        for demo in f["data"]:
            grp = f["data"][demo]
            for key, v in _sensor_rows(env, grp).items():
                grp[f"obs/{key}"][...] = v
                grp[f"next_obs/{key}"][:-1] = v[1:]


#: axes of the half turns the can is put at relative to the hand (rows 0..7 of the test demo)
HALF_TURN_AXES = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1], [1, -1, 0]],
                          dtype=float)


def test_relative_half_turns_take_the_sign_robosuite_gives_the_twin(pickplacecan, replay_env, tmp_path):
    """PickPlaceCan's ``Can_to_robot0_eef_quat`` is ``mat2quat`` (float32) of the can's rotation in
    the hand's frame. At a half turn its ``w`` is 0 up to float32 rounding, and the sign of the whole
    quaternion goes with that rounding: the mirror of the source's value has a rounding of its own,
    so only the twin's state gives robosuite's sign. A file whose twin holds the can at half turns
    about 8 axes relative to the hand (made by mirroring such a file twice, every file's keys observed
    by robosuite): the twin's keys are robosuite's, signs included."""
    import shutil

    import mujoco

    from mirrorgen.commands.twin import mirror_file
    from mirrorgen.validators.record import load_model_xml

    env = replay_env(pickplacecan)
    mirror_file(pickplacecan, tmp_path / "t1.hdf5", progress=False)
    y = tmp_path / "y.hdf5"
    shutil.copyfile(tmp_path / "t1.hdf5", y)
    with h5py.File(y, "r+") as f:
        grp = f["data/demo_0"]
        load_model_xml(env, grp.attrs["model_file"])
        m = env.sim.model._model
        d = mujoco.MjData(m)
        adr = int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "Can_joint0")])
        hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0_right_hand")
        states = grp["states"][()]
        for t, a in enumerate(HALF_TURN_AXES / np.linalg.norm(HALF_TURN_AXES, axis=1, keepdims=True)):
            d.qpos[:] = states[t, 1:1 + m.nq]
            mujoco.mj_kinematics(m, d)
            rot = d.xmat[hand].reshape(3, 3) @ (2 * np.outer(a, a) - np.eye(3))  # a half turn about a, in the hand
            q = np.empty(4)
            mujoco.mju_mat2Quat(q, rot.reshape(-1))
            states[t, 1 + adr + 3:1 + adr + 7] = q
        grp["states"][...] = states
    _observed_by_robosuite(env, y)
    mirror_file(y, tmp_path / "x.hdf5", progress=False)
    _observed_by_robosuite(env, tmp_path / "x.hdf5")  # the source: robosuite's own values only
    z = tmp_path / "z.hdf5"
    mirror_file(tmp_path / "x.hdf5", z, progress=False)
    comps = {c.name: c for c in load_object_layout("PickPlaceCan").components}
    rel = comps["Can_to_robot0_eef_quat"].slice
    with h5py.File(z, "r") as f, h5py.File(y, "r") as fy:
        grp = f["data/demo_0"]
        assert np.abs(grp["states"][()] - fy["data/demo_0/states"][()]).max() < 1e-9  # mirror of mirror
        want = _sensor_rows(env, grp)["object"]
        got = grp["obs/object"][()]
        n = len(HALF_TURN_AXES)
        assert np.abs(want[:n, rel.stop - 1]).max() < 1e-6  # half turns: w at rounding level
        err = np.abs(got - want)
        assert err[:, rel].max() <= FLOAT32_TOL, err[:n, rel]
        assert err.max() <= FLOAT32_TOL
