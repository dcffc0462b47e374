"""mirrorgen.toml: settings from a file, command-line flags over them, bad files one line, exit 2."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mirrorgen.cli.main import main
from mirrorgen.samples import sample_path


def run(*args, cwd=None, env=None):
    """The CLI in this process (fast); ``cwd`` is where ./mirrorgen.toml is looked for."""
    runner = CliRunner(env=env)
    old = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        return runner.invoke(main, list(map(str, args)), catch_exceptions=False)
    finally:
        os.chdir(old)


def settings(*args, **kw) -> dict:
    r = run(*args, "inspect", sample_path(), "--json", **kw)
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)["settings"]


def write(path, text):
    path.write_text(text)
    return path


@pytest.fixture
def keyed(tmp_path):
    """The sample with one extra key that has no default rule."""
    src = tmp_path / "keyed.hdf5"
    shutil.copy(sample_path(), src)
    with h5py.File(src, "r+") as f:
        for d in f["data"]:
            g = f["data"][d]
            g["obs/my_key"] = np.tile([0.1, 0.2, 0.3], (g["actions"].shape[0], 1))
    return src


def test_config_sets_options_and_the_command_line_overrides_them(tmp_path, keyed):
    cfg = write(tmp_path / "ci.toml", """
[mirror]
camera = "frontview"
rule = { "obs/my_key" = "world_point" }
drop = ["obs/robot0_joint_vel"]
""")
    got = settings("--config", cfg)  # inspect takes [mirror]'s settings: it shows what mirror would do
    assert got["camera"] == "frontview"
    assert got["rules"] == ["obs/my_key=world_point"] and got["drop"] == ["obs/robot0_joint_vel"]
    r = run("--config", cfg, "inspect", sample_path(), "--json", "--camera", "agentview", "--drop", "obs/x")
    got = json.loads(r.stdout)["settings"]
    assert got["camera"] == "agentview" and got["drop"] == ["obs/x"]  # flags replace, not extend
    assert got["rules"] == ["obs/my_key=world_point"]
    # mirror itself: the rule from the file makes the unknown key mirror as a world point
    twin = tmp_path / "twin.hdf5"
    r = run("--config", cfg, "mirror", keyed, twin, "-q")
    assert r.exit_code == 0, r.stderr
    with h5py.File(twin, "r") as f, h5py.File(keyed, "r") as s:
        prov = json.loads(f["data"].attrs["mirrorgen"])
        assert prov["camera_check"]["camera"] == "frontview"
        assert prov["rules"] == ["obs/my_key=world_point"] and prov["dropped"] == ["obs/robot0_joint_vel"]
        assert "obs/robot0_joint_vel" not in f["data/demo_0/obs"]
        y = s["data/demo_0/obs/my_key"][()] * [1, -1, 1]  # the plane is y = 0 (through the base, y = 0)
        np.testing.assert_allclose(f["data/demo_0/obs/my_key"][()], y, atol=1e-12)
    # without the file the key has no rule: mirror refuses it
    r = run("--no-config", "mirror", keyed, tmp_path / "t2.hdf5")
    assert r.exit_code == 1 and "obs/my_key" in r.stderr


def test_rule_as_a_list_top_level_keys_and_dashes(tmp_path):
    cfg = write(tmp_path / "c.toml", """
camera = "sideview"            # top level: every command with --camera (mirror, inspect)
workers = 2                    # mirror and validate
[mirror]
rule = ["obs/a=world_point", "obs/b=world_vector"]
image-codec = "blosc"
[validate]
min_success_rate = 0.9
success-at = "end"
""")
    got = settings("--config", cfg)
    assert got["camera"] == "sideview" and got["rules"] == ["obs/a=world_point", "obs/b=world_vector"]
    from mirrorgen.config import load_config

    dm = load_config(main, str(cfg)).default_map
    assert dm["mirror"]["workers"] == 2 and dm["validate"]["workers"] == 2
    assert dm["mirror"]["rules"] == ("obs/a=world_point", "obs/b=world_vector")
    assert dm["validate"] == {"workers": 2, "min_success_rate": 0.9, "success_at": "end"}
    # replay settings in [validate] do not break the static check (they are for --replay)
    r = run("--config", cfg, "validate", sample_path(), "-v")
    assert r.exit_code == 1 and "needs --replay" not in r.stderr
    assert "not a mirrorgen twin" in r.stderr
    # -v shows where the config came from and which values it set
    assert f"config: {cfg} (from --config)" in r.stderr
    assert "min_success_rate=0.9 (config)" in r.stderr and "workers=2 (config)" in r.stderr


def test_found_in_the_current_directory_env_var_and_no_config(tmp_path):
    here = tmp_path / "repo"
    here.mkdir()
    write(here / "mirrorgen.toml", '[mirror]\ncamera = "frontview"\n')
    assert settings(cwd=here)["camera"] == "frontview"
    assert settings("--no-config", cwd=here)["camera"] == "agentview"
    other = write(tmp_path / "other.toml", '[inspect]\ncamera = "birdview"\n')
    assert settings(cwd=here, env={"MIRRORGEN_CONFIG": str(other)})["camera"] == "birdview"
    assert settings("--config", here / "mirrorgen.toml", env={"MIRRORGEN_CONFIG": str(other)})["camera"] == \
        "frontview"
    r = run("inspect", sample_path(), "-v", cwd=here)
    assert "config: " in r.stderr and "mirrorgen.toml (from ./mirrorgen.toml)" in r.stderr
    assert "camera='frontview' (config)" in r.stderr
    # [inspect] wins over [mirror] for inspect
    write(here / "mirrorgen.toml", '[mirror]\ncamera = "frontview"\n[inspect]\ncamera = "sideview"\n')
    assert settings(cwd=here)["camera"] == "sideview"


def test_relative_paths_are_relative_to_the_config_file(tmp_path):
    layout = tmp_path / "conf" / "layout.json"
    layout.parent.mkdir()
    layout.write_text("{}")
    cfg = write(tmp_path / "conf" / "m.toml", '[mirror]\nobject_layout = "layout.json"\n')
    assert settings("--config", cfg)["object_layout"] == str(layout)
    bad = write(tmp_path / "conf" / "bad.toml", '[mirror]\nobject_layout = "missing.json"\n')
    r = run("--config", bad, "mirror", "a", "b")
    assert r.exit_code == 2 and "object_layout" in r.stderr and "does not exist" in r.stderr


@pytest.mark.parametrize("text,words", [
    ("[mirorr]\nworkers = 2\n", ["[mirorr]", "unknown table"]),
    ("[mirror]\nworker = 2\n", ["[mirror] worker", "unknown key", "workers"]),
    ("frobnicate = 1\n", ["frobnicate", "unknown key"]),
    ("[mirror]\nsource = 'x.hdf5'\n", ["[mirror] source", "unknown key"]),   # arguments are not options
    ("[mirror]\nworkers = 'two'\n", ["[mirror] workers", "'two'"]),
    ("[mirror]\nworkers = 0\n", ["[mirror] workers", "0"]),
    ("[mirror]\nworkers = true\n", ["[mirror] workers", "number"]),
    ("[mirror]\ncamera = 3\n", ["[mirror] camera", "string"]),
    ("[mirror]\nrecentre = 'yes'\n", ["[mirror] recentre", "true or false"]),
    ("[mirror]\ndrop = [['a']]\n", ["[mirror] drop[0]"]),
    ("[mirror]\nimage_codec = 'png'\n", ["[mirror] image_codec", "png"]),
    ("[validate]\nmin_success_rate = -1\n", ["[validate] min_success_rate"]),
    ("[mirror\ncamera = 'x'\n", ["not valid TOML", "line 1"]),
])
def test_bad_config_is_one_line_naming_file_and_key_exit_2(tmp_path, text, words):
    cfg = write(tmp_path / "bad.toml", text)
    r = run("--config", cfg, "mirror", "in.hdf5", "out.hdf5")
    assert r.exit_code == 2, (r.exit_code, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {cfg}: "), r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not (tmp_path / "out.hdf5").exists()


def test_missing_config_file_is_a_usage_error(tmp_path):
    r = run("--config", tmp_path / "nope.toml", "inspect", sample_path())
    assert r.exit_code == 2 and "nope.toml: no such config file" in r.stderr
    r = run("inspect", sample_path(), cwd=tmp_path, env={"MIRRORGEN_CONFIG": str(tmp_path / "gone.toml")})
    assert r.exit_code == 2 and "gone.toml: no such config file" in r.stderr


def test_the_documented_example_is_a_valid_config(tmp_path):
    readme = (Path(__file__).resolve().parent.parent / "docs" / "commands.md").read_text()
    block = readme.split("```toml\n# mirrorgen.toml\n", 1)[1].split("```", 1)[0]
    cfg = write(tmp_path / "mirrorgen.toml", block)
    from mirrorgen.config import load_config

    dm = load_config(main, str(cfg)).default_map
    assert dm["mirror"]["workers"] == 2 and dm["validate"]["min_success_rate"] == 0.9
    assert "obs/my_velocity=world_vector" in dm["mirror"]["rules"]
    assert dm["inspect"]["drop"] == dm["mirror"]["drop"]
