"""`mirrorgen validate`: the static checks of a twin, and replaying it in robosuite (--replay)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest


pytestmark = pytest.mark.sim
N_REPLAY = 10  # demos replayed per task (test time)


@pytest.fixture(scope="module")
def twin_of(twins):
    """fixture name -> (source, twin): the session's shared twins (conftest.py)."""
    return twins.twin


def run_cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "mirrorgen", "validate", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def one_error_line(r) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "OpenGL_accelerate" not in ln]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr
    return lines[0]


# ---------------------------------------------------------------------------------------------
# static
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["lift_lowdim", "stack_lowdim"])
def test_static_passes_on_a_real_twin(twin_of, tmp_path, name):
    src, twin = twin_of(name)
    report_path = tmp_path / "report.json"
    r = run_cli(twin, "--source", src, "--report", report_path)
    assert r.returncode == 0, r.stderr
    report = json.loads(report_path.read_text())
    assert report["ok"] and not report["failures"]
    for check in ("provenance", "lengths", "finite", "unit_quats", "kinematics", "source_digest", "relations"):
        assert report["checks"][check]["failed"] == 0, check
    assert report["checks"]["kinematics"]["passed"] == report["demos"]
    assert report["checks"]["kinematics"]["max_pos_mm"] < 1e-3
    assert report["checks"]["relations"]["max_abs_error"] <= 1e-6
    assert "OK" in r.stderr
    r = run_cli(twin, "--json")  # without a source: the file's own checks
    assert r.returncode == 0 and json.loads(r.stdout)["ok"]


def test_static_fails_on_a_flipped_sign(twin_of, tmp_path):
    src, twin = twin_of("lift_lowdim")
    bad = tmp_path / "bad.hdf5"
    shutil.copy(twin, bad)
    with h5py.File(bad, "r+") as f:
        ds = f["data/demo_1/obs/robot0_eef_pos"]
        x = ds[()]
        x[:, 1] *= -1
        ds[...] = x
    r = run_cli(bad, "-q")
    assert r.returncode == 1
    line = one_error_line(r)
    assert "kinematics" in line and "demo_1" in line and "obs/robot0_eef_pos" in line
    report_path = tmp_path / "r.json"
    r = run_cli(bad, "--source", src, "--report", report_path, "-q")
    assert r.returncode == 1
    one_error_line(r)
    report = json.loads(report_path.read_text())
    assert not report["ok"]
    failed = {(fl["check"], fl["demo"]) for fl in report["failures"]}
    assert ("kinematics", "demo_1") in failed and ("relations", "demo_1") in failed
    assert report["checks"]["relations"]["passed"] == report["demos"] - 1


def test_static_fails_without_provenance_and_on_the_wrong_source(twin_of, tmp_path):
    src, twin = twin_of("lift_lowdim")
    r = run_cli(src)
    assert r.returncode == 1
    assert "not a mirrorgen twin" in one_error_line(r)
    other, _ = twin_of("stack_lowdim")
    r = run_cli(twin, "--source", other, "-q")
    assert r.returncode == 1
    assert "source_digest" in one_error_line(r)


# ---------------------------------------------------------------------------------------------
# replay
# ---------------------------------------------------------------------------------------------

def _plain_robosuite_success(path: Path) -> list[bool]:
    """Replay a robomimic file with robosuite only: no mirrorgen code at all."""
    import robosuite

    with h5py.File(path, "r") as f:
        args = json.loads(f["data"].attrs["env_args"])
        kwargs = dict(args["env_kwargs"])
        kwargs.update(has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False)
        env = robosuite.make(args["env_name"], **kwargs)
        out = []
        try:
            for name in f["data"]:
                grp = f["data"][name]
                env.reset_from_xml_string(env.edit_model_xml(grp.attrs["model_file"]))
                env.sim.reset()
                env.sim.set_state_from_flattened(grp["states"][0])
                env.sim.forward()
                ok = False
                for a in grp["actions"][()]:
                    env.step(a)
                    ok = ok or bool(env._check_success())
                out.append(ok)
        finally:
            env.close()
    return out


@pytest.mark.parametrize("name,workers", [("stack_lowdim", 1), ("square_lowdim", 2)])
def test_replay_keeps_working_twins(twin_of, tmp_path, name, workers):
    from mirrorgen.validators.replay import replay_file

    src, twin = twin_of(name)
    with h5py.File(twin, "r") as f:
        demos = sorted(f["data"], key=lambda n: int(n.split("_")[1]))[:N_REPLAY]
        twin_states0 = {n: f[f"data/{n}/states"][0] for n in demos}
    kept = tmp_path / "kept.hdf5"
    report = replay_file(twin, kept, report_path=tmp_path / "report.json", baseline=src, workers=workers,
                         progress=False, demos=demos)
    assert report["total"] == len(demos)
    base = report["baseline"]["success_rate"]
    assert base > 0.5
    assert report["success_rate"] >= 0.95 * base, (report["success_rate"], base)
    assert [r["name"] for r in report["demos"]] == demos  # deterministic order
    for r in report["demos"]:
        for key in ("name", "success", "steps", "first_success_step", "max_eef_deviation_mm", "reason",
                    "joint_limit_slack_min", "original_success"):
            assert key in r
        if r["success"]:
            assert r["max_eef_deviation_mm"] < 20.0
    assert json.loads((tmp_path / "report.json").read_text())["kept"] == report["kept"]
    assert report["environment"]["success_check"].startswith("fine")
    with h5py.File(kept, "r") as f:
        names = [n for n in f["data"]]
        assert names == [r["name"] for r in report["demos"] if r["success"]]
        assert int(f["data"].attrs["total"]) == sum(len(f[f"data/{n}/actions"]) for n in names)
        prov = json.loads(f["data"].attrs["mirrorgen"])
        assert prov["validation"]["success_at"] == "any" and "plane" in prov
        for n in names:
            g = f["data"][n]
            T = len(g["actions"])
            assert g["states"].shape[0] == T and g["obs/robot0_eef_pos"].shape == (T, 3)
            np.testing.assert_allclose(g["states"][0], twin_states0[n])
            np.testing.assert_allclose(g["obs/robot0_eef_pos"][1:], g["next_obs/robot0_eef_pos"][:-1])
        for key in f["mask"]:
            assert set(m.decode() for m in f["mask"][key][()]) <= set(names)
    assert all(_plain_robosuite_success(kept))


def test_replay_render_gives_mirrored_images(twin_of, tmp_path):
    from mirrorgen.validators.replay import replay_file

    src, twin = twin_of("stack_images")
    kept = tmp_path / "kept.hdf5"
    report = replay_file(twin, kept, render=True, progress=False)
    assert report["kept"] == report["total"] == 2
    key = "obs/agentview_image"
    with h5py.File(kept, "r") as k, h5py.File(twin, "r") as t, h5py.File(src, "r") as s:
        for n in k["data"]:
            rendered = k[f"data/{n}/{key}"][()].astype(float)
            flipped = t[f"data/{n}/{key}"][()].astype(float)
            original = s[f"data/{n}/{key}"][()].astype(float)
            assert rendered.shape == flipped.shape
            d_render = np.abs(rendered - flipped).mean()
            d_unflipped = np.abs(original - flipped).mean()
            assert 0.0 < d_render < 0.75 * d_unflipped, (d_render, d_unflipped)
    # without --render the twin's images are copied
    kept2 = tmp_path / "kept2.hdf5"
    replay_file(twin, kept2, render=False, progress=False, demos=["demo_0"])
    with h5py.File(kept2, "r") as k, h5py.File(twin, "r") as t:
        assert np.array_equal(k[f"data/demo_0/{key}"][()], t[f"data/demo_0/{key}"][()])


def test_min_success_rate_exits_3(twin_of, tmp_path):
    _, twin = twin_of("lift_lowdim")
    report_path = tmp_path / "r.json"
    r = run_cli("--replay", twin, "-o", tmp_path / "kept.hdf5", "--report", report_path, "--limit", "2",
                "--min-success-rate", "1.01", "--success-at", "end")
    assert r.returncode == 3, r.stderr
    assert "below --min-success-rate" in r.stderr
    report = json.loads(report_path.read_text())
    for key in ("total", "kept", "success_rate", "settings", "environment", "demos"):
        assert key in report
    assert report["total"] == 2 and report["settings"]["success_at"] == "end"
    assert report["settings"]["min_success_rate"] == 1.01
