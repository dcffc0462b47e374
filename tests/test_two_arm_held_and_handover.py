"""robosuite's TwoArmPegInHole and TwoArmHandover (two Pandas, ``single-arm-opposed``) mirrored with
default settings. The task checks (replay, sensors, pushes) run in ``tests/test_mimicgen_tasks.py`` on
the low-dim ``twoarmpeginhole_motion`` and ``twoarmhandover_push`` recordings, mirrored about the arms'
shared sagittal plane (x = 0: each arm onto itself); here: what is special about them.

* TwoArmPegInHole's peg and hole are bodies fixed in the hands (robot0 holds the peg, robot1 the
  hole). The twin's ``model_file`` fixes each where its mirror image is: robosuite rounds the Panda
  hand's quaternion, which tilts the hand's flip 4.9e-4 rad, and the unchanged attachment would hold
  the hole 0.1 mm off its reflection. With images the plane is the images' flip, which exchanges the
  arms, and the twin's ``model_file`` moves the peg to robot1's hand and the hole to robot0's. Either
  way the twin's peg and hole geoms, at the twin's own states, are the reflection of the source's
  (1e-9 m); for the exchange twin (the task checks above cover the sagittal one) its replay follows
  the reflection and its low-dim keys are what robosuite reports for its states.
* ``obs/object`` is derived (positions, quaternions, ``peg_to_hole``) with the shipped table's three
  mirror-invariant scalars (``angle``, ``t``, ``d``), and ``inspect`` names the held bodies.
* TwoArmHandover files with images are refused in one line (the exchange makes robot0 the receiver,
  which robosuite's success check does not accept) and mirror about the sagittal plane once the
  images are dropped.
"""
from __future__ import annotations

import difflib
import json
import shutil

import h5py
import mujoco
import numpy as np
import pytest

from mirrorgen.errors import MirrorgenError
from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder
from mirrorgen.scene.mjcf import kinematic_model

pytestmark = pytest.mark.sim

#: robosuite 1.4.1's TwoArmPegInHole object-state, in its order
PEG_IN_HOLE = ("hole_pos", "hole_quat", "peg_to_hole", "peg_quat", "angle", "t", "d")


def _geoms_world(model, state, body: str) -> np.ndarray:
    """World positions and rotation columns ``(G, 12)`` of ``body``'s geoms at a flattened state."""
    d = mujoco.MjData(model)
    d.qpos[:] = state[1:1 + model.nq]
    mujoco.mj_kinematics(model, d)
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    return np.array([np.r_[d.geom_xpos[g], d.geom_xmat[g]] for g in range(model.ngeom) if model.geom_bodyid[g] == b])


def _with_agentview(src, path):
    """``src`` with an 8x8 agentview image in every obs/next_obs (the images' flip: y = 0 here)."""
    shutil.copyfile(src, path)
    with h5py.File(path, "r+") as f:
        args = json.loads(f["data"].attrs["env_args"])
        args["env_kwargs"].update(camera_names=["agentview"], use_camera_obs=True, camera_heights=8, camera_widths=8)
        f["data"].attrs["env_args"] = json.dumps(args)
        for demo in f["data"]:
            for group in ("obs", "next_obs"):
                g = f["data"][demo][group]
                n = g["robot0_eef_pos"].shape[0]
                g.create_dataset("agentview_image", data=np.zeros((n, 8, 8, 3), np.uint8))
    return path


@pytest.fixture(scope="module")
def peg_exchange(twoarmpeginhole_motion, tmp_path_factory):
    """(source with images, its twin): mirrored across the images' flip, which exchanges the arms."""
    from mirrorgen.commands.twin import mirror_file

    d = tmp_path_factory.mktemp("peg_exchange")
    src = _with_agentview(twoarmpeginhole_motion, d / "images.hdf5")
    mirror_file(src, d / "twin.hdf5", progress=False)
    return src, d / "twin.hdf5"


@pytest.mark.parametrize("plane", ["sagittal", "exchange"])
def test_the_twin_holds_the_peg_and_the_hole_at_their_reflections(twins, request, plane):
    src, twin = twins.twin("twoarmpeginhole_motion") if plane == "sagittal" else request.getfixturevalue("peg_exchange")
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        gs, gt = fs["data/demo_0"], ft["data/demo_0"]
        xs, xt = gs.attrs["model_file"], gt.attrs["model_file"]
        two = json.loads(ft["data"].attrs["mirrorgen"])["two_arm"]
        assert two["kind"] == plane and two["exchanges_arms"] == (plane == "exchange")
        holder = {"sagittal": ("robot0", "robot1"), "exchange": ("robot1", "robot0")}[plane]
        assert two["held_bodies"] == {"peg_main": {"held_by": "robot0", "twin_held_by": holder[0]},
                                      "hole_main": {"held_by": "robot1", "twin_held_by": holder[1]}}
        ms, mt = kinematic_model(xs), kinematic_model(xt)
        for body, hand in (("peg_main", holder[0]), ("hole_main", holder[1])):
            assert mt.body(int(mt.body(body).parentid[0])).name == f"{hand}_right_hand"
        if plane == "sagittal":  # nothing else in model_file changes
            changed = [line for line in difflib.unified_diff(xs.splitlines(), xt.splitlines(), lineterm="", n=0)
                       if line[:1] in "+-" and not line.startswith(("+++", "---"))]
            assert len(changed) == 4 and all('name="peg_main"' in c or 'name="hole_main"' in c for c in changed)
        assert (ms.nbody, ms.ngeom, ms.nq) == (mt.nbody, mt.ngeom, mt.nq)
        normal, point = np.array(two["normal"]), np.array(two["point"])
        S = np.eye(3) - 2 * np.outer(normal, normal)
        for s, t in zip(gs["states"][()][::10], gt["states"][()][::10]):
            for body in ("peg_main", "hole_main"):
                a, b = _geoms_world(ms, s, body), _geoms_world(mt, t, body)
                want_pos = (a[:, :3] - point) @ S + point
                assert np.abs(b[:, :3] - want_pos).max() < 1e-9, body
                # a box's faces: its axes reflected, each up to its own sign (the twin's is a rotation)
                ra, rb = a[:, 3:].reshape(-1, 3, 3), b[:, 3:].reshape(-1, 3, 3)
                dots = np.abs(np.einsum("gji,gjk->gik", S @ ra, rb))
                assert np.allclose(np.sort(dots, axis=-1)[..., -1], 1.0, atol=1e-9), body
                assert np.allclose(np.linalg.det(rb), 1.0)


def test_the_exchange_twin_is_what_robosuite_reports_and_replays_as_the_reflection(peg_exchange, replay_env):
    """The exchange twin in its own scene (the peg in robot1's hand): every low-dim key equals
    robosuite's observation of its states (1e-9), and replayed open loop its grip sites (each against
    its partner robot's) and the peg and the hole follow the reflection of the source (1 mm)."""
    from mirrorgen.validators.record import load_model_xml, observation_at, reset_to_state

    src, twin = peg_exchange
    env = replay_env(twin)
    m = env.sim.model._model
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
        gs, gt = fs["data/demo_0"], ft["data/demo_0"]
        two = json.loads(ft["data"].attrs["mirrorgen"])["two_arm"]
        load_model_xml(env, gt.attrs["model_file"])
        m = env.sim.model._model
        states = gt["states"][()]
        rows = [observation_at(env, x) for x in states]
        for key in rows[0]:
            want = np.stack([r[key] for r in rows])
            assert np.abs(gt[f"obs/{key}"][()] - want).max() < 1e-9, key
            assert np.abs(gt[f"next_obs/{key}"][()][:-1] - want[1:]).max() < 1e-9, key

        def points(model, d, order):
            return np.concatenate([[d.site_xpos[model.site(f"gripper{i}_grip_site").id] for i in order],
                                   [d.xpos[model.body(b).id] for b in ("peg_main", "hole_main")]])
        reset_to_state(env, states[0])
        got = [points(m, env.sim.data._data, two["robot_partner"])]
        for a in gt["actions"][()]:
            env.step(a)
            env.sim.forward()
            got.append(points(m, env.sim.data._data, two["robot_partner"]))
        ms, d = kinematic_model(gs.attrs["model_file"]), None
        d = mujoco.MjData(ms)
        want = []
        for x in gs["states"][()]:
            d.qpos[:] = x[1:1 + ms.nq]
            mujoco.mj_kinematics(ms, d)
            want.append(points(ms, d, (0, 1)))
    normal, point = np.array(two["normal"]), np.array(two["point"])
    S = np.eye(3) - 2 * np.outer(normal, normal)
    want = (np.array(want) - point) @ S + point
    err = np.linalg.norm(np.array(got)[:len(want)] - want, axis=-1).max()
    print(f"\nTwoArmPegInHole exchange twin: replayed vs reflected source {err * 1e3:.1e} mm")
    assert err < 1e-3


def test_peg_in_hole_layout_is_derived_with_the_tables_scalars(twoarmpeginhole_motion):
    builder = TwinBuilder(twoarmpeginhole_motion, MirrorOptions())
    with h5py.File(twoarmpeginhole_motion, "r") as f:
        builder.plan(f)
        assert "robot0_gripper_qpos" not in f["data/demo_0/obs"]  # no grippers
    lay = builder.layouts["obs/object"]
    assert lay.width == 17 and "agrees with" in lay.source and "mirror-invariant scalars" in lay.source, lay.source
    assert [c.kind for c in lay.components] == ["world_position", "world_quat", "world_displacement", "world_quat"] \
        + ["scalar_unchanged"] * 3
    assert [c.name for c in lay.components[-3:]] == list(PEG_IN_HOLE[-3:])
    assert lay.components[2].of == ("hole_main_pos", "peg_main_pos")


def test_inspect_names_the_held_bodies(twoarmpeginhole_motion):
    from click.testing import CliRunner

    from mirrorgen.cli.main import main

    text = CliRunner().invoke(main, ["--no-config", "inspect", str(twoarmpeginhole_motion)],
                              catch_exceptions=False).stdout
    assert "held bodies" in text and "peg_main (robot0's hand)" in text and "hole_main (robot1's hand)" in text
    assert "shared sagittal plane" in text and "mirror would run" in text


def test_handover_image_files_are_refused_in_one_line_and_mirror_once_the_images_are_dropped(
        twoarmhandover_push, tmp_path):
    from mirrorgen.commands.twin import mirror_file

    why = "TwoArmHandover: the images' flip exchanges the two arms, and robot0 hands the hammer"
    path = _with_agentview(twoarmhandover_push, tmp_path / "images.hdf5")
    with pytest.raises(MirrorgenError) as e:
        mirror_file(path, tmp_path / "twin.hdf5", progress=False)
    line = e.value.one_line()
    assert why in line and "--drop" in line and "sagittal" in line and "\n" not in line, line
    assert not (tmp_path / "twin.hdf5").exists()
    drop = MirrorOptions(drop=("obs/agentview_image", "next_obs/agentview_image"))
    summary = mirror_file(path, tmp_path / "dropped.hdf5", drop, progress=False)
    assert summary["demos"] == 1
    with h5py.File(tmp_path / "dropped.hdf5", "r") as f:
        assert json.loads(f["data"].attrs["mirrorgen"])["two_arm"]["kind"] == "sagittal"
