"""What every command does the same way: -q/-v, logs on stderr only, --json on stdout only,
progress bars with rates on a terminal, exit codes, and the same bytes for the same input."""
from __future__ import annotations

import fcntl
import json
import os
import pty
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import click
import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mirrorgen.cli.main import main
from mirrorgen.samples import sample_path

SAMPLE = sample_path()


def cli(*args, env=None):
    return CliRunner(env=env).invoke(main, ["--no-config", *map(str, args)], catch_exceptions=False)


def process(*args, timeout=600):
    env = {**os.environ, "MIRRORGEN_CONFIG": ""}
    return subprocess.run([sys.executable, "-m", "mirrorgen", "--no-config", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=env, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    path = tmp_path_factory.mktemp("twin") / "twin.hdf5"
    assert cli("mirror", SAMPLE, path, "-q").exit_code == 0
    return path


def test_every_command_has_quiet_verbose_and_json():
    ctx = click.Context(main)
    for name in main.list_commands(ctx):
        cmd = main.get_command(ctx, name)
        opts = {o for p in cmd.params for o in getattr(p, "opts", [])}
        assert {"-q", "--quiet", "-v", "--verbose", "--json"} <= opts, name


def _commands(tmp: Path, twin: Path):
    """(name, argv) of a successful run of each command without a simulator."""
    return [
        ("inspect", ["inspect", SAMPLE]),
        ("mirror", ["mirror", SAMPLE, tmp / "m.hdf5", "--zarr", tmp / "m.zarr", "--overwrite"]),
        ("merge", ["merge", SAMPLE, twin, tmp / "all.hdf5", "--overwrite"]),
        ("validate", ["validate", twin, "--source", SAMPLE]),
    ]


def test_json_goes_to_stdout_and_parses_even_with_v(tmp_path, twin):
    for name, argv in _commands(tmp_path, twin):
        r = cli(*argv, "--json", "-v")
        assert r.exit_code == 0, (name, r.stderr)
        json.loads(r.stdout)  # nothing else on stdout
        assert f"{name} settings:" in r.stderr and "config: none" in r.stderr, (name, r.stderr)


def test_quiet_success_prints_nothing_on_stderr(tmp_path, twin):
    for name, argv in _commands(tmp_path, twin):
        r = cli(*argv, "-q")
        assert r.exit_code == 0, (name, r.stderr)
        assert r.stderr == "", (name, r.stderr)
        if name != "inspect":  # inspect's table is its output; the others write files
            assert r.stdout == "", (name, r.stdout)
    # without -q the data commands say what they wrote, on stderr; stdout stays empty
    r = cli("mirror", SAMPLE, tmp_path / "m.hdf5", "--overwrite")
    assert r.stdout == "" and "mirrored 3 demos" in r.stderr


def test_verbose_shows_settings_and_where_they_came_from(tmp_path):
    r = cli("mirror", SAMPLE, tmp_path / "t.hdf5", "--workers", "1", "--drop", "obs/robot0_joint_vel", "-v")
    assert r.exit_code == 0, r.stderr
    assert "workers=1 (command line)" in r.stderr and "camera='agentview' (default)" in r.stderr
    assert "drop=('obs/robot0_joint_vel',) (command line)" in r.stderr
    assert "mirror settings:" not in cli("mirror", SAMPLE, tmp_path / "t.hdf5", "--overwrite").stderr


def _on_a_terminal(*args) -> tuple[int, str]:
    """Run with stderr on a pseudo-terminal (tqdm draws bars only there); the bytes it drew."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))  # a new pty is 0 x 0
    env = {**os.environ, "MIRRORGEN_CONFIG": ""}
    proc = subprocess.Popen([sys.executable, "-m", "mirrorgen", "--no-config", *map(str, args)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave, env=env)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    return proc.wait(timeout=600), b"".join(chunks).decode("utf-8", "replace")


@pytest.mark.parametrize("desc,argv", [
    ("mirror", ["mirror", SAMPLE, "{tmp}/t.hdf5"]),
    ("merge", ["merge", SAMPLE, "{twin}", "{tmp}/all.hdf5"]),
    ("check", ["validate", "{twin}", "--source", SAMPLE]),
    ("inspect", ["inspect", SAMPLE, "--check-all", "--json"]),
])
def test_progress_bars_with_rates_on_a_terminal_and_none_with_quiet(tmp_path, twin, desc, argv):
    argv = [str(a).format(tmp=tmp_path, twin=twin) for a in argv]
    rc, shown = _on_a_terminal(*argv)
    assert rc == 0, shown
    assert f"{desc}:" in shown and "demo/s" in shown, shown
    if desc == "mirror":
        rc, shown = _on_a_terminal(*argv, "-q", "--overwrite")
        assert rc == 0 and shown == "", shown


def test_exit_codes(tmp_path):
    assert cli("inspect", SAMPLE).exit_code == 0
    r = cli("inspect", tmp_path / "missing.hdf5")
    assert r.exit_code == 1 and r.stderr.startswith("error: ") and "missing.hdf5: no such file" in r.stderr
    assert cli("mirror", SAMPLE).exit_code == 2                      # missing argument
    assert cli("mirror", SAMPLE, tmp_path / "t.hdf5", "--workers", "0").exit_code == 2
    r = cli("validate", SAMPLE, "--render")
    assert r.exit_code == 2 and "--render needs --replay" in r.stderr
    r = cli("mirror", SAMPLE, tmp_path / "t.hdf5", "--normal", "0,1")
    assert r.exit_code == 2 and "--normal must be three" in r.stderr
    for rule in ("foo", "obs/x=no_such_role"):
        r = cli("mirror", SAMPLE, tmp_path / "t.hdf5", "--rule", rule)
        assert r.exit_code == 2 and "--rule" in r.stderr and not (tmp_path / "t.hdf5").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text("[mirror]\nworkers = 'many'\n")
    r = CliRunner().invoke(main, ["--config", str(bad), "inspect", str(SAMPLE)])
    assert r.exit_code == 2 and "bad.toml: [mirror] workers" in r.stderr
    help_text = cli("--help").stdout
    assert "0 success, 1 error in the data or the run, 2 usage error" in help_text and "3" in help_text


# ---------------------------------------------------------------------------------------------
# determinism: same input and settings -> the same bytes in every array
# ---------------------------------------------------------------------------------------------
def _hdf5_arrays_and_attrs(path: Path) -> tuple[dict[str, tuple], dict[str, dict]]:
    arrays, attrs = {}, {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            attrs[name] = {k: (v.tobytes() if isinstance(v, np.ndarray) else v) for k, v in obj.attrs.items()}
            if isinstance(obj, h5py.Dataset):
                x = obj[()]
                arrays[name] = (x.dtype.str, x.shape, x.tobytes())
        attrs["/"] = dict(f.attrs)
        f.visititems(visit)
    return arrays, attrs


def _without_created(prov: dict) -> tuple[str, dict]:
    prov = dict(prov)
    return prov.pop("created"), prov


def _zarr_files(store: Path) -> dict[str, bytes]:
    return {str(p.relative_to(store)): p.read_bytes() for p in sorted(store.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_same_input_and_settings_give_the_same_bytes_in_every_array(tmp_path):
    runs = []
    for i, workers in enumerate((1, 1, 2)):
        out, store = tmp_path / f"twin{i}.hdf5", tmp_path / f"m{i}.zarr"
        r = cli("mirror", SAMPLE, out, "--zarr", store, "--recentre", "--workers", workers, "-q")
        assert r.exit_code == 0, r.stderr
        runs.append((out, store))
        if i == 0:
            time.sleep(1.1)  # provenance timestamps have 1 s resolution: make the later ones differ
    ref_arrays, ref_attrs = _hdf5_arrays_and_attrs(runs[0][0])
    ref_created, ref_prov = _without_created(json.loads(ref_attrs["data"].pop("mirrorgen")))
    ref_zarr = _zarr_files(runs[0][1])
    ref_zprov = json.loads(ref_zarr.pop(".zattrs"))["mirrorgen"]
    assert any(k.endswith("_image") for k in ref_arrays) and len(ref_arrays) > 60
    for out, store in runs[1:]:
        arrays, attrs = _hdf5_arrays_and_attrs(out)
        assert arrays.keys() == ref_arrays.keys()
        for k in arrays:
            assert arrays[k] == ref_arrays[k], k
        created, prov = _without_created(json.loads(attrs["data"].pop("mirrorgen")))
        assert prov == ref_prov and created != ref_created  # only the timestamp differs, and only in attrs
        assert attrs == ref_attrs  # every other attribute (model_file, num_samples, env_args, ...) is the same
        files = _zarr_files(store)
        zprov = json.loads(files.pop(".zattrs"))["mirrorgen"]
        assert files == ref_zarr  # every chunk and array header, byte for byte
        assert _without_created(zprov)[1] == _without_created(ref_zprov)[1]
    # no array carries a timestamp
    for _, (_, _, raw) in ref_arrays.items():
        assert ref_created.encode() not in raw


# ---------------------------------------------------------------------------------------------
# the simulator commands
# ---------------------------------------------------------------------------------------------
@pytest.mark.sim
def test_replay_and_record_quiet_and_json(stack_lowdim, tmp_path):
    pytest.importorskip("robosuite")
    twin = tmp_path / "twin.hdf5"
    assert cli("mirror", stack_lowdim, twin, "-q").exit_code == 0
    r = process("validate", "--replay", twin, "--report", tmp_path / "r.json", "--limit", "1",
                "--min-success-rate", "0.5", "-q", "--json")
    assert r.returncode == 0, r.stderr
    assert r.stderr == "" and json.loads(r.stdout)["total"] == 1
    r = process("record", tmp_path / "rec.hdf5", "--task", "Lift", "--demos", "1", "-q", "--json")
    assert r.returncode == 0, r.stderr
    assert r.stderr == "" and json.loads(r.stdout)["demos"] == 1
    # a task with no one-sided placement records at its own (robosuite's) placement by default
    r = process("record", tmp_path / "round.hdf5", "--task", "NutAssemblyRound", "--demos", "1", "-q", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["demos"] == 1 and json.loads(r.stdout)["side"] == "any"


def test_record_offers_every_scripted_task():
    """``mirrorgen record --task`` lists exactly the tasks that have a scripted solver."""
    from mirrorgen.cli.record_cmd import TASKS
    from mirrorgen.validators.policies import POLICIES

    assert sorted(TASKS) == sorted(POLICIES)
