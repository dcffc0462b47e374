"""`mirrorgen inspect`: what is in a file and what `mirror` would do with it, checked against
what `mirror` then actually does."""
from __future__ import annotations

import importlib.metadata
import json
import shutil

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mirrorgen.cli.main import main
from mirrorgen.commands.inspect import inspect_dataset
from mirrorgen.geometry.rotations import quat_xyzw_to_matrix
from mirrorgen.samples import sample_path
from mirrorgen.commands.twin import MirrorOptions, mirror_file


def cli(*args):
    return CliRunner().invoke(main, ["--no-config", *map(str, args)], catch_exceptions=False)


def inspect_json(*args) -> dict:
    r = cli("inspect", *args, "--json")
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)


def errors(info):
    return [p["message"] for p in info["problems"] if p["severity"] == "error"]


def warnings(info):
    return [p["message"] for p in info["problems"] if p["severity"] == "warning"]


@pytest.fixture(scope="module")
def sample_twin(tmp_path_factory):
    """The sample's twin with --recentre, and its provenance: what mirror did."""
    twin = tmp_path_factory.mktemp("twin") / "twin.hdf5"
    mirror_file(sample_path(), twin, MirrorOptions(recentre=True), progress=False)
    with h5py.File(twin, "r") as f:
        return twin, json.loads(f["data"].attrs["mirrorgen"])


def test_sample_shows_everything_mirror_uses(sample_twin):
    _, prov = sample_twin
    info = inspect_json(sample_path())
    assert info["env_name"] == "Stack" and info["demos"] == 3 and info["samples"] == 240
    assert sum(info["demo_lengths"].values()) == info["samples"]
    # controller and action space, from env_args
    assert info["controller"]["type"] == "OSC_POSE" and info["controller"]["control_delta"] is True
    assert info["controller"]["output_max"] == [0.05, 0.05, 0.05, 0.5, 0.5, 0.5]
    space = info["action_space"]
    assert (space["name"], space["width"], space["arm_dims"], space["gripper_dims"]) == \
        ("OSC_POSE (delta)", 7, 6, 1) == (prov["action_space"], 7, 6, 1)
    # versions: recorded in env_args, installed from package metadata
    assert info["robosuite_recorded"] == "1.4.1"
    try:
        installed = importlib.metadata.version("robosuite")
    except importlib.metadata.PackageNotFoundError:
        installed = None
    assert info["robosuite_installed"] == installed
    # every key's role is the role mirror recorded
    roles = {k["path"]: k["role"] for k in info["keys"]}
    assert roles == prov["roles"]
    # plane, camera check, tool normals, joint map: the same numbers mirror used
    scene = info["scene"]
    np.testing.assert_allclose(scene["plane"]["normal"], prov["plane"]["normal"], atol=1e-9)
    np.testing.assert_allclose(scene["plane"]["point"], prov["plane"]["point"], atol=1e-9)
    assert scene["camera"] == prov["camera_check"] and scene["camera"]["status"] == "agrees"
    np.testing.assert_allclose(scene["tool_normals"]["grip_site"], prov["tool_normals"]["grip_site"], atol=1e-9)
    assert scene["robot"]["joint_signs"] == prov["joint_signs"]
    np.testing.assert_allclose(scene["robot"]["q_ref"], prov["q_ref"], atol=1e-9)
    assert "agentview" in scene["cameras_in_model"]
    # Q and the reference pose that --recentre used
    ref = info["recentre_reference"]
    np.testing.assert_allclose(ref["Q"]["matrix"], prov["recentre"]["Q"], atol=1e-8)
    np.testing.assert_allclose(ref["F"], prov["recentre"]["F"], atol=1e-8)
    Q = np.array(ref["Q"]["matrix"])
    np.testing.assert_allclose(quat_xyzw_to_matrix(ref["Q"]["quat_xyzw"]), Q, atol=1e-7)
    np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-7)
    np.testing.assert_allclose(ref["position_mm"], np.array(prov["recentre"]["F"])[:3, 3] * 1000, atol=1e-3)
    # the reference position is on the mirror plane (it is a fixed point of the mirror)
    n, p = np.array(scene["plane"]["normal"]), np.array(scene["plane"]["point"])
    assert abs(n @ (np.array(ref["position_mm"]) / 1000 - p)) < 1e-6
    # the dry run mirrored the first demo; nothing would stop mirror
    assert info["dry_run"]["demos"] == ["demo_0"] and info["dry_run"]["failed"] == []
    assert info["dry_run"]["slack_min_rad"] > 0
    assert errors(info) == [] and info["would_mirror"] is True


def test_table_has_the_sections_and_aligned_columns():
    r = cli("inspect", sample_path())
    assert r.exit_code == 0 and r.stderr == ""
    out = r.stdout
    for title in ("dataset", "controller and actions", "mirror plane and camera", "--recentre reference",
                  "keys (first demo) and the mirror rule each gets:", "mirror dry run", "problems: none",
                  "mirror would run"):
        assert title in out, title
    assert "recorded 1.4.1" in out and "OSC_POSE (delta): 7-D" in out and "agentview: agrees" in out
    assert "Q quat xyzw" in out and "Q axis-angle" in out and " mm" in out
    key_lines = out.split("keys (first demo) and the mirror rule each gets:\n")[1].split("\n\n")[0].splitlines()
    assert len(key_lines) == 26
    # columns aligned: path, shape, dtype and role start at the same offsets in every row
    starts = {tuple(i for i in range(2, len(ln)) if ln[i] != " " and ln[i - 2:i] == "  ") for ln in key_lines}
    assert len(starts) == 1 and len(starts.pop()) == 4, key_lines[:3]
    assert all(not ln.endswith(" ") for ln in out.splitlines())


def test_settings_change_what_inspect_shows_like_they_change_mirror(tmp_path):
    twin = tmp_path / "twin.hdf5"
    info = inspect_json(sample_path(), "--camera", "sideview")
    mirror_file(sample_path(), twin, MirrorOptions(camera="sideview"), progress=False)
    with h5py.File(twin, "r") as f:
        prov = json.loads(f["data"].attrs["mirrorgen"])
    assert info["scene"]["camera"] == prov["camera_check"] and prov["camera_check"]["status"] == "disagrees"
    assert any("sideview image flip" in w for w in warnings(info)) and errors(info) == []
    assert info["settings"]["camera"] == "sideview"
    # a tilted plane: the joint map cannot mirror across it; inspect says so, mirror fails on it
    info = inspect_json(sample_path(), "--normal", "0,1,0.05")
    np.testing.assert_allclose(info["scene"]["plane"]["normal"], np.array([0, 1, 0.05]) / np.hypot(1, 0.05))
    assert info["scene"]["plane"]["from"] == "--normal/--point"
    assert any("sagittal plane" in e for e in errors(info)), info["problems"]
    r = cli("mirror", sample_path(), tmp_path / "tilted.hdf5", "--normal", "0,1,0.05")
    assert r.exit_code == 1 and "sagittal plane" in r.stderr


def _problem_file(path, *, unknown_key=True, bad_quat=True, no_model_file=False):
    shutil.copy(sample_path(), path)
    with h5py.File(path, "r+") as f:
        g = f["data/demo_0"]
        if unknown_key:
            g["obs/my_key"] = np.zeros((g["actions"].shape[0], 3))
        if bad_quat:
            q = g["obs/robot0_eef_quat"][()]
            q[5] *= 1.5
            g["obs/robot0_eef_quat"][...] = q
        if no_model_file:
            del f["data/demo_1"].attrs["model_file"]
    return path


def test_problems_are_collected_not_fatal(tmp_path):
    bad = _problem_file(tmp_path / "bad.hdf5")
    r = cli("inspect", bad, "--camera", "nocam")
    assert r.exit_code == 0, r.stderr
    assert "mirror would fail" in r.stdout
    info = inspect_json(bad, "--camera", "nocam")
    errs = errors(info)
    # a low-dim key without a rule is identified from the scene; zeros are nothing of the scene
    assert next(k for k in info["keys"] if k["path"] == "obs/my_key")["role"] == "derived"
    assert any("key obs/my_key" in e and "match no quantity" in e and "--rule obs/my_key=ROLE" in e
               for e in errs), errs
    # the dry run (with the unknown key left out) still finds the non-unit quaternion in demo_0
    assert any("demo demo_0" in e and "obs/robot0_eef_quat" in e and "norm" in e for e in errs), errs
    assert info["dry_run"]["failed"] == ["demo_0"]
    assert any("--camera nocam: not in model_file" in w and "agentview" in w for w in warnings(info))
    assert any("other keys than demo demo_0" in w for w in warnings(info))
    assert info["would_mirror"] is False
    # what inspect called errors is what mirror fails on
    r = cli("mirror", bad, tmp_path / "t.hdf5")
    assert r.exit_code == 1 and "obs/my_key" in r.stderr
    r = cli("mirror", bad, tmp_path / "t.hdf5", "--drop", "obs/my_key")
    assert r.exit_code == 1 and "obs/robot0_eef_quat" in r.stderr and "demo_0" in r.stderr


def test_rule_and_drop_settle_the_unknown_key(tmp_path):
    bad = _problem_file(tmp_path / "bad.hdf5", bad_quat=False)
    info = inspect_json(bad, "--rule", "obs/my_key=world_point")
    row = next(k for k in info["keys"] if k["path"] == "obs/my_key")
    assert (row["role"], row["rule_source"]) == ("world_point", "--rule")
    assert errors(info) == [] and info["would_mirror"]
    info = inspect_json(bad, "--drop", "obs/my_key")
    row = next(k for k in info["keys"] if k["path"] == "obs/my_key")
    assert (row["role"], row["rule_source"]) == ("drop", "--drop")
    assert errors(info) == []
    # --strict turns "mirror would fail" into exit 1, with the first error on one line
    r = cli("inspect", bad, "--strict")
    assert r.exit_code == 1 and r.stderr.startswith("error: mirror would fail: ") and "obs/my_key" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert cli("inspect", bad, "--strict", "--drop", "obs/my_key").exit_code == 0


def test_plan_errors_are_reported_and_the_dry_run_says_it_did_not_run(tmp_path):
    bad = _problem_file(tmp_path / "bad.hdf5", unknown_key=False, bad_quat=False, no_model_file=True)
    info = inspect_json(bad)
    assert any("demo demo_1" in e and "model_file" in e for e in errors(info)), info["problems"]
    assert info["dry_run"]["demos"] == []
    assert "not run: mirror's plan of the file failed" in cli("inspect", bad).stdout


@pytest.mark.sim
def test_square_check_all(square_lowdim):
    info = inspect_dataset(square_lowdim, check_all=True)
    assert info["env_name"] == "NutAssemblySquare" and info["demos"] == 30
    assert len(info["dry_run"]["demos"]) == 30 and info["dry_run"]["failed"] == []
    assert errors(info) == [] and info["would_mirror"]
    # the pegs are fixed bodies that mirror reflects in model_file
    assert any("peg" in b for b in info["scene"]["fixed_bodies"]), info["scene"]["fixed_bodies"]
    # the joint-limit slack inspect reports is the minimum of mirror_limit_slack over every demo
    from mirrorgen.scene.model import SceneModel
    from mirrorgen.scene.states import mirror_limit_slack

    with h5py.File(square_lowdim, "r") as f:
        scene = SceneModel.from_xml(f["data/demo_0"].attrs["model_file"])
        worst = min(float(np.min(mirror_limit_slack(f[f"data/{d}/states"][()], scene))) for d in f["data"])
    assert info["dry_run"]["slack_min_rad"] == pytest.approx(worst, abs=1e-6)
    # the default dry run is the first demo only
    assert inspect_dataset(square_lowdim)["dry_run"]["demos"] == ["demo_0"]


def test_says_what_mirrorgen_wrote_the_file_as(sample_twin):
    twin, prov = sample_twin
    assert inspect_json(sample_path())["mirrorgen"] is None
    made = inspect_json(twin)["mirrorgen"]
    assert made == {"kind": "twin", "source_file": "sample_stack.hdf5", "mirrorgen_version": prov["mirrorgen_version"],
                    "created": prov["created"]}
    assert "written by   mirrorgen" in cli("inspect", twin).stdout
