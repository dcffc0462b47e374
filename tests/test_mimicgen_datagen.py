"""Real MimicGen files: ``datagen_info`` and ``src_demo_*`` written by MimicGen's own scripts.

A MimicGen source dataset carries, per demo, ``datagen_info/eef_pose``, ``target_pose``,
``object_poses/<name>``, ``subtask_term_signals/<name>`` and ``gripper_action``, computed by
MimicGen's environment interface (``MG_Stack``, ``MG_Square``, ...) from each state of the demo
in its own scene; a generated dataset adds ``src_demo_inds`` / ``src_demo_labels`` per demo.
A twin is a valid MimicGen source when its ``datagen_info`` is what that same code computes from
the twin's states in the twin's scene. So:

* each task's recorded demos are prepared by MimicGen's ``prepare_src_dataset``, mirrored with
  default settings, and the twin is prepared again by MimicGen: every array of the twin's
  ``datagen_info`` must equal MimicGen's, poses to 1e-9 (no symmetry of an object may stand in
  for its orientation: MimicGen composes it into the trajectories it generates), signals and
  gripper actions exactly;
* MimicGen's ``generate_dataset`` runs on a twin as its source, and the generated file (with
  ``src_demo_inds`` / ``src_demo_labels``) is mirrored and checked the same way.

The scripts run in the robomimic playback venv (MimicGen's robomimic over the main venv's
robosuite, MuJoCo and mimicgen) through ``tests/mimicgen_script.py``, which says why.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest

from conftest import require_mimicgen
from mirrorgen.commands.twin import mirror_file

sys.path.insert(0, str(Path(__file__).parent))
from venvs import run  # noqa: E402

pytestmark = pytest.mark.sim

#: fixture -> (MimicGen task, its environment interface, its generation config template)
TASKS = {"stack_d0": ("Stack_D0", "MG_Stack", "stack"), "square_d0": ("Square_D0", "MG_Square", "square"),
         "stackthree_d1": ("StackThree_D1", "MG_StackThree", "stack_three")}
POSE_TOL = 1e-9
RUNNER = Path(__file__).with_name("mimicgen_script.py")
GENERATED_TRIALS = 3


def _script(python, name: str, *args) -> None:
    run([python, RUNNER, name, *args], timeout=1200)


def _prepare(python, src: Path, out: Path, interface: str) -> Path:
    """MimicGen's ``prepare_src_dataset`` of ``src`` written to ``out`` (``src`` is untouched)."""
    _script(python, "prepare_src_dataset", "--dataset", src, "--env_interface", interface,
            "--env_interface_type", "robosuite", "--output", out)
    return out


class _Prepared:
    """Per task, once per module: the prepared source, its twin, and MimicGen's preparation of the twin."""

    def __init__(self, request, python, root: Path):
        self.request, self.python, self.root, self.done = request, python, root, {}

    def __call__(self, fixture: str) -> tuple[Path, Path, Path]:
        if fixture not in self.done:
            _, interface, _ = TASKS[fixture]
            d = self.root / fixture
            d.mkdir()
            src = _prepare(self.python, self.request.getfixturevalue(fixture), d / "source.hdf5", interface)
            twin = d / "twin.hdf5"
            mirror_file(src, twin, progress=False)
            self.done[fixture] = (src, twin, _prepare(self.python, twin, d / "twin_by_mimicgen.hdf5", interface))
        return self.done[fixture]


@pytest.fixture(scope="module")
def prepared(request, playback_env, tmp_path_factory):
    require_mimicgen()
    return _Prepared(request, playback_env["python"], tmp_path_factory.mktemp("mimicgen-datagen"))


def _datagen_arrays(grp: h5py.Group) -> dict[str, np.ndarray]:
    out = {}
    grp["datagen_info"].visititems(lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None)
    return out


def _check_datagen(source: Path, twin: Path, by_mimicgen: Path) -> dict[str, float]:
    """The twin's datagen_info against MimicGen's for the twin, demo by demo; worst pose error per key."""
    worst: dict[str, float] = {}
    with h5py.File(source, "r") as fs, h5py.File(twin, "r") as ft, h5py.File(by_mimicgen, "r") as fm:
        assert list(ft["data"]) == list(fs["data"])
        for demo in fs["data"]:
            src, ours, theirs = (_datagen_arrays(f["data"][demo]) for f in (fs, ft, fm))
            assert sorted(ours) == sorted(src) == sorted(theirs), (demo, sorted(ours), sorted(theirs))
            assert dict(ft["data"][demo]["datagen_info"].attrs) == dict(fs["data"][demo]["datagen_info"].attrs)
            for key, want in theirs.items():
                got = ours[key]
                assert got.shape == want.shape and got.dtype == want.dtype, (demo, key, got.dtype, want.dtype)
                if key.startswith(("subtask_term_signals/", "gripper_action")):
                    np.testing.assert_array_equal(got, want, err_msg=f"{demo} datagen_info/{key}")
                    continue
                err = float(np.abs(got - want).max(initial=0.0))
                worst[key] = max(worst.get(key, 0.0), err)
                assert err <= POSE_TOL, f"{demo} datagen_info/{key}: {err:.3g} from MimicGen's value for the twin"
            # the twin is not its source: every pose off the mirror plane moved
            moved = [k for k in src if k.startswith(("eef_pose", "object_poses/")) and np.abs(src[k][:, 1, 3]).max() > 1e-3]
            assert moved and all(np.abs(ours[k] - src[k]).max() > 1e-3 for k in moved), (demo, moved)
    return worst


@pytest.mark.parametrize("fixture", list(TASKS))
def test_twin_datagen_info_is_what_mimicgen_computes_for_the_twin(prepared, fixture):
    source, twin, by_mimicgen = prepared(fixture)
    worst = _check_datagen(source, twin, by_mimicgen)
    print(f"\n{fixture} ({TASKS[fixture][1]}): worst |twin - MimicGen on the twin|: "
          + ", ".join(f"{k} {v:.1e}" for k, v in sorted(worst.items())))


def _generation_config(template: str, task: str, source: Path, folder: Path) -> Path:
    """MimicGen's own config template for ``task``, generating from ``source`` without videos."""
    import mimicgen

    cfg = json.loads((Path(mimicgen.__file__).parent / "exps" / "templates" / "robosuite" / f"{template}.json").read_text())
    exp = cfg["experiment"]
    exp["source"]["dataset_path"] = str(source)
    exp["generation"].update(path=str(folder), num_trials=GENERATED_TRIALS, keep_failed=False)
    exp["task"]["name"] = task
    exp.update(render_video=False, seed=1)
    path = folder / "config.json"
    path.write_text(json.dumps(cfg))
    return path


def _one_step_before(xml: str, states: np.ndarray, site: str, bodies) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """World poses (T, 4, 4) of ``site`` and ``bodies`` one physics step before each state, by
    MuJoCo alone (the model compiled with its own assets): what robosuite reports after a step."""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    nq, nv = model.nq, model.nv

    def pose(p, r):
        x = np.eye(4)
        x[:3, :3], x[:3, 3] = r.reshape(3, 3), p
        return x

    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    bids = {b: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in bodies}
    eef, objs = [], {b: [] for b in bodies}
    for row in states:
        data.qpos[:] = row[1:1 + nq]
        mujoco.mj_integratePos(model, data.qpos, row[1 + nq:1 + nq + nv], -model.opt.timestep)
        mujoco.mj_kinematics(model, data)
        eef.append(pose(data.site_xpos[sid], data.site_xmat[sid]))
        for b, i in bids.items():
            objs[b].append(pose(data.xpos[i], data.xmat[i]))
    return np.array(eef), {b: np.array(v) for b, v in objs.items()}


def _deviation_from_mujoco(grp: h5py.Group, names: list[str]) -> dict[str, float]:
    """Per key, the largest |value - MuJoCo's one physics step before the demo's states| of
    its eef and object poses (``names``: MimicGen's object names, bodies ``<name>_main``)."""
    eef, objs = _one_step_before(grp.attrs["model_file"], grp["states"][()], "gripper0_grip_site",
                                 [f"{n}_main" for n in names])
    dev = {"datagen_info/eef_pose": np.abs(grp["datagen_info/eef_pose"][()] - eef).max(),
           "obs/robot0_eef_pos": np.abs(grp["obs/robot0_eef_pos"][()] - eef[:, :3, 3]).max()}
    dev.update({f"datagen_info/object_poses/{n}": np.abs(grp[f"datagen_info/object_poses/{n}"][()]
                                                          - objs[f"{n}_main"]).max() for n in names})
    return dev


def test_mimicgen_generates_from_a_twin_and_its_output_mirrors(prepared, tmp_path):
    """MimicGen's ``generate_dataset`` with a twin as its source. Its output is what users
    download from MimicGen: ``src_demo_inds`` / ``src_demo_labels`` per demo, and observations
    and datagen_info recorded during generation, one physics step behind the states (robosuite's
    ``env.step``). That file mirrors with default settings: the twin's ``src_demo_*`` are the
    file's, its datagen_info poses are MuJoCo's one physics step before the twin's states, and
    once prepared by MimicGen (exact datagen_info) it mirrors to MimicGen's values exactly."""
    fixture = "stack_d0"
    task, interface, template = TASKS[fixture]
    _, twin, _ = prepared(fixture)
    folder = tmp_path / "generated"
    folder.mkdir()
    _script(prepared.python, "generate_dataset", "--config", _generation_config(template, task, twin, folder),
            "--auto-remove-exp")
    generated = folder / "demo" / "demo.hdf5"
    with h5py.File(generated, "r") as f, h5py.File(twin, "r") as ft:
        demos, n_src = list(f["data"]), len(ft["data"])
        assert demos, "MimicGen generated no successful demo from the twin"
        for d in demos:
            g = f["data"][d]
            inds, labels = g["src_demo_inds"][()], g["src_demo_labels"][()]
            assert inds.size and inds.min() >= 0 and inds.max() < n_src, (d, inds)
            assert labels.shape == (len(g["actions"]), 1) and set(labels.ravel()) <= set(inds), (d, labels)
    # 1. the generated file as MimicGen wrote it; inspect says which timing its observations have
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "inspect", str(generated), "--json"], capture_output=True,
                       text=True, timeout=300)
    assert "physics step before" in json.loads(r.stdout)["layouts"]["obs/object"]["source"], r.stdout[-2000:]
    mirrored = tmp_path / "generated_twin.hdf5"
    mirror_file(generated, mirrored, progress=False)
    worst = 0.0
    with h5py.File(generated, "r") as fs, h5py.File(mirrored, "r") as ft:
        for d in fs["data"]:
            gs, gt = fs["data"][d], ft["data"][d]
            for key in ("src_demo_inds", "src_demo_labels", "datagen_info/gripper_action",
                        "datagen_info/subtask_term_signals/grasp"):
                assert gt[key].dtype == gs[key].dtype, (d, key)
                np.testing.assert_array_equal(gt[key][()], gs[key][()], err_msg=f"{d} {key}")
            names = list(gt["datagen_info/object_poses"])
            # MimicGen's values differ from MuJoCo's by its own rounding (eef rotations, ~2e-7):
            # the twin's must differ from the twin's MuJoCo poses by no more than the source's do
            src_dev, twin_dev = (_deviation_from_mujoco(g, names) for g in (gs, gt))
            for key, err in twin_dev.items():
                assert err <= src_dev[key] + POSE_TOL, (d, key, err, src_dev[key])
                worst = max(worst, err - src_dev[key])
    # validate's static check takes the observations' timing from the file (1 physics step behind)
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "validate", str(mirrored), "--source", str(generated),
                        "--json"], capture_output=True, text=True, timeout=300)
    report = json.loads(r.stdout)
    assert r.returncode == 0 and report["ok"], r.stdout[-3000:] + r.stderr[-2000:]
    kin = report["checks"]["kinematics"]
    assert kin["physics_steps_behind_states"] == 1 and kin["max_pos_mm"] < 1e-6, kin
    # 2. the generated file prepared by MimicGen: its twin's datagen_info is MimicGen's for the twin
    source = _prepare(prepared.python, generated, tmp_path / "generated_prepared.hdf5", interface)
    twin2 = tmp_path / "generated_prepared_twin.hdf5"
    mirror_file(source, twin2, progress=False)
    exact = _check_datagen(source, twin2, _prepare(prepared.python, twin2, tmp_path / "twin2_by_mimicgen.hdf5",
                                                   interface))
    print(f"\n{len(demos)} of {GENERATED_TRIALS} demos generated from the twin; their twin's poses vs MuJoCo one step "
          f"before its states, beyond the source's own deviation: {worst:.1e}; prepared by MimicGen, worst: "
          + ", ".join(f"{k} {v:.1e}" for k, v in sorted(exact.items())))
