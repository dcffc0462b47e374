"""`--executor ray`: the same bytes as the local executor, on a real local Ray instance.

One Ray instance (2 CPUs) serves the whole module: the CLI, run in this process, finds it
initialised and uses it as a caller's session (left running); one test connects to it from a
second process by address, as a driver on a cluster node does.
"""
from __future__ import annotations

import json
import logging
import shutil
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mirrorgen.cli.main import main as cli

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def ray_address():
    ctx = ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
                   logging_level=logging.WARNING)
    yield ctx.address_info["gcs_address"]
    ray.shutdown()


def run(*args, env=None):
    return CliRunner().invoke(cli, [str(a) for a in args], env=env, catch_exceptions=False)


def datasets(path) -> dict[str, bytes]:
    """Every dataset of an HDF5 file or a zarr store: path -> (dtype, shape, raw bytes)."""
    out = {}
    if str(path).endswith(".zarr"):
        import zarr

        root = zarr.open(str(path), mode="r")

        def walk(group, prefix):
            for name, arr in group.arrays():
                out[prefix + name] = (str(arr.dtype), arr.shape, arr[...].tobytes())
            for name, sub in group.groups():
                walk(sub, prefix + name + "/")

        walk(root, "")
        return out
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, (str(obj.dtype), obj.shape, obj[()].tobytes()))
                     if isinstance(obj, h5py.Dataset) else None)
    return out


def assert_same_arrays(a, b):
    da, db = datasets(a), datasets(b)
    assert da.keys() == db.keys()
    assert len(da) > 10
    for k in da:
        assert da[k] == db[k], k


def one_error_line(result) -> str:
    lines = [ln for ln in result.stderr.splitlines() if ln.strip() and "OpenGL_accelerate" not in ln]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


@pytest.mark.parametrize("name", ["lift_lowdim", "stack_images"])
def test_mirror_on_ray_gives_the_local_bytes(request, ray_address, tmp_path, name):
    src = request.getfixturevalue(name)
    # RAY_ADDRESS (set on cluster nodes) does not turn a local run into a Ray run
    r = run("mirror", src, tmp_path / "local.hdf5", "--zarr", tmp_path / "local.zarr", "-q",
            env={"RAY_ADDRESS": "127.0.0.1:1"})
    assert r.exit_code == 0, r.stderr
    r = run("mirror", src, tmp_path / "ray.hdf5", "--zarr", tmp_path / "ray.zarr", "--executor", "ray",
            "--workers", "2", "-q")
    assert r.exit_code == 0, r.stderr
    assert ray.is_initialized()  # the caller's Ray session is used, not shut down
    assert_same_arrays(tmp_path / "local.hdf5", tmp_path / "ray.hdf5")
    assert_same_arrays(tmp_path / "local.zarr", tmp_path / "ray.zarr")
    with h5py.File(tmp_path / "local.hdf5", "r") as a, h5py.File(tmp_path / "ray.hdf5", "r") as b:
        assert list(a["data"]) == list(b["data"])
        pa, pb = (json.loads(f["data"].attrs["mirrorgen"]) for f in (a, b))
        pa.pop("created", None), pb.pop("created", None)
        assert pa == pb  # the provenance does not depend on the executor


def test_chunks_of_several_demos_come_back_in_order(lift_lowdim, ray_address):
    from mirrorgen.io import dataset
    from mirrorgen.executor import ordered_map
    from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder
    from mirrorgen.mirror.workers import worker_init as _worker_init, worker_mirror as _worker_mirror

    builder = TwinBuilder(lift_lowdim, MirrorOptions())
    with dataset.open_dataset(lift_lowdim) as f:
        builder.plan(f)
    names = builder.names[::-1] + builder.names  # 10 items, chunks of 3: the last one is short
    args = (str(lift_lowdim), builder.options, builder.reference, False)
    local = list(ordered_map(_worker_init, args, _worker_mirror, names))
    remote = list(ordered_map(_worker_init, args, _worker_mirror, names, workers=2, executor="ray", chunk_size=3))
    assert [r[0] for r in remote] == names
    for (_, a, _, _, da), (_, b, _, _, db) in zip(local, remote):
        assert da == db  # the source content digest, hashed where the demo was read
        assert a.keys() == b.keys()
        for k in a:
            assert a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes(), k


def test_replay_on_ray_gives_the_local_kept_file_and_report(lift_lowdim, ray_address, tmp_path):
    from mirrorgen.commands.twin import mirror_file

    twin = tmp_path / "twin.hdf5"
    mirror_file(lift_lowdim, twin, progress=False)
    reports = {}
    for how, extra in (("local", ()), ("ray", ("--executor", "ray", "--workers", "2"))):
        r = run("validate", "--replay", twin, "-o", tmp_path / f"kept_{how}.hdf5", "--report",
                tmp_path / f"{how}.json", "--baseline", lift_lowdim, "-q", *extra)
        assert r.exit_code == 0, r.stderr
        reports[how] = json.loads((tmp_path / f"{how}.json").read_text())
    assert_same_arrays(tmp_path / "kept_local.hdf5", tmp_path / "kept_ray.hdf5")
    local, remote = reports["local"], reports["ray"]
    assert local["kept"] == remote["kept"] > 0
    assert remote["settings"]["executor"] == "ray" and local["settings"]["executor"] == "local"

    def untimed(rows):
        return [{k: v for k, v in row.items() if k != "seconds"} for row in rows]

    assert untimed(local["demos"]) == untimed(remote["demos"])
    assert untimed(local["baseline"]["demos"]) == untimed(remote["baseline"]["demos"])


def test_an_error_inside_a_ray_task_is_the_same_one_line(lift_lowdim, ray_address, tmp_path):
    bad = tmp_path / "bad.hdf5"
    shutil.copy(lift_lowdim, bad)
    with h5py.File(bad, "r+") as f:
        f["data/demo_3/actions"][1, 0] = np.inf  # found when demo_3 is mirrored, inside its task
    lines = {}
    for how, extra in (("local", ()), ("ray", ("--executor", "ray", "--workers", "2"))):
        r = run("mirror", bad, tmp_path / f"{how}.hdf5", "--zarr", tmp_path / f"{how}.zarr", *extra)
        assert r.exit_code == 1, r.stderr
        lines[how] = one_error_line(r)
        assert not (tmp_path / f"{how}.hdf5").exists() and not (tmp_path / f"{how}.zarr").exists()
    assert "demo demo_3" in lines["ray"] and "non-finite" in lines["ray"]
    assert lines["ray"] == lines["local"]


def test_a_mirrorgen_version_mismatch_on_a_node_is_one_clear_error(lift_lowdim, ray_address):
    from mirrorgen.io import dataset
    from mirrorgen.errors import MirrorgenError
    from mirrorgen.executor import _ray_chunk, _ray_result
    from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder
    from mirrorgen.mirror.workers import worker_init as _worker_init, worker_mirror as _worker_mirror

    builder = TwinBuilder(lift_lowdim, MirrorOptions())
    with dataset.open_dataset(lift_lowdim) as f:
        builder.plan(f)
    args = (str(lift_lowdim), builder.options, builder.reference, False)
    ref = ray.remote(_ray_chunk).remote("k", _worker_init, args, _worker_mirror, None, ["demo_0"], "0.0.0+other")
    with pytest.raises(MirrorgenError, match="same mirrorgen version on every node") as info:
        _ray_result(ray, ref)
    assert "driver runs mirrorgen 0.0.0+other" in info.value.one_line()


@pytest.mark.parametrize("address,code,words", [
    ("127.0.0.1:1", 1, "no Ray head answers there"),  # nothing listens
    ("head-without-port", 2, "must be auto, HOST:PORT or ray://HOST:PORT"),
])
def test_a_bad_ray_address_fails_fast_with_one_line(lift_lowdim, ray_address, tmp_path, address, code, words):
    t0 = time.perf_counter()
    r = run("mirror", lift_lowdim, tmp_path / "twin.hdf5", "--executor", "ray", "--ray-address", address)
    assert time.perf_counter() - t0 < 10
    assert r.exit_code == code, r.stderr
    line = one_error_line(r)
    assert words in line and address in line
    assert not (tmp_path / "twin.hdf5").exists()


def test_an_address_that_is_not_a_ray_head_fails_within_seconds(lift_lowdim, tmp_path):
    """No Ray session in that process: Ray itself tries to connect (a firewall drops the packets,
    or a proxy accepts the connection without being Ray); bounded, one line, no output."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "mirror", lift_lowdim, tmp_path / "twin.hdf5",
                        "--executor", "ray", "--ray-address", "10.255.255.1:6379"],
                       capture_output=True, text=True, timeout=120)
    seconds = time.perf_counter() - t0
    assert r.returncode == 1, r.stderr
    line = one_error_line(r)
    assert "10.255.255.1:6379" in line
    assert "no Ray head answers there" in line or "cannot start or reach Ray" in line
    assert seconds < 45, seconds
    assert not (tmp_path / "twin.hdf5").exists()


def test_ray_options_need_ray(lift_lowdim, tmp_path):
    r = run("mirror", lift_lowdim, tmp_path / "twin.hdf5", "--ray-address", "auto")
    assert r.exit_code == 2 and "--ray-address needs --executor ray" in r.stderr
    r = run("validate", tmp_path / "twin.hdf5", "--executor", "ray")
    assert r.exit_code == 2 and "--executor ray needs --replay" in r.stderr


def test_a_second_driver_connects_to_the_running_instance_by_address(lift_lowdim, ray_address, tmp_path):
    """As on a cluster: `--ray-address HEAD:PORT` from another process; the instance stays up."""
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "mirror", lift_lowdim, tmp_path / "ray.hdf5",
                        "--executor", "ray", "--ray-address", ray_address, "--workers", "2", "-q"],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert run("mirror", lift_lowdim, tmp_path / "local.hdf5", "-q").exit_code == 0
    assert_same_arrays(tmp_path / "local.hdf5", tmp_path / "ray.hdf5")
    assert ray.get(ray.remote(lambda: 42).remote(), timeout=60) == 42  # not shut down by that driver
