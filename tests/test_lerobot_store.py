"""The LeRobot export's guarantees without the lerobot reader: same bytes with any --workers,
one-line errors for bad settings, atomic publication under SIGKILL, PNG image features.

What lerobot itself reads from an export is checked in ``tests/test_lerobot.py``.
"""
from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mirrorgen.io.atomic import TMP_MARK

pytestmark = pytest.mark.sim
pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("av")


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "mirrorgen", *map(str, args)]


def run(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cli(*args), capture_output=True, text=True, timeout=600, **kw)


def tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def assert_complete(root: Path, episodes: int) -> None:
    """A published export is whole: metadata, every episode row, every frame, every video."""
    info = json.loads((root / "meta/info.json").read_text())
    assert info["total_episodes"] == episodes
    rows = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet")
    assert rows.num_rows == episodes
    frames = sum(pq.read_metadata(p).num_rows for p in (root / "data").rglob("*.parquet"))
    assert frames == info["total_frames"] == sum(rows.column("length").to_pylist())
    for key, ft in info["features"].items():
        if ft["dtype"] == "video":
            assert (root / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)).stat().st_size > 0
    assert json.loads((root / "meta/stats.json").read_text())


def test_workers_write_the_same_bytes(stack_images, tmp_path):
    outs = {}
    for workers in (1, 2):
        d = tmp_path / f"w{workers}"
        d.mkdir()
        r = run("mirror", stack_images, d / "twin.hdf5", "--lerobot", d / "lr", "--workers", workers, "-q")
        assert r.returncode == 0, r.stderr
        outs[workers] = tree(d / "lr")
    assert sorted(outs[1]) == sorted(outs[2])
    differ = [k for k in outs[1] if outs[1][k] != outs[2][k] and k != "meta/mirrorgen.json"]
    assert differ == []


def test_image_features_and_chosen_state(stack_images, tmp_path):
    """--lerobot-images image: PNG frames in the parquet (lossless); --lerobot-state picks keys."""
    root = tmp_path / "lr"
    r = run("mirror", stack_images, tmp_path / "twin.hdf5", "--lerobot", root, "--lerobot-images", "image",
            "--lerobot-state", "robot0_joint_pos,robot0_gripper_qpos", "--lerobot-task", "stack the red cube",
            "--lerobot-task-mirrored", "stack the red cube (mirrored)", "-q")
    assert r.returncode == 0, r.stderr
    info = json.loads((root / "meta/info.json").read_text())
    assert info["video_path"] is None and not (root / "videos").exists()
    assert info["features"]["observation.images.agentview"]["dtype"] == "image"
    assert info["features"]["observation.state"]["shape"] == [9]
    assert info["features"]["observation.state"]["names"][0] == "robot0_joint_pos.0"
    table = pq.read_table(root / "data/chunk-000/file-000.parquet")
    import cv2
    import h5py

    with h5py.File(stack_images) as f:
        want = f["data/demo_0/obs/agentview_image"][()]
    png = table.column("observation.images.agentview").combine_chunks().field("bytes")
    first = cv2.imdecode(np.frombuffer(png[0].as_py(), np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    np.testing.assert_array_equal(first, want[0])
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pydict()
    assert tasks["__index_level_0__"] == ["stack the red cube", "stack the red cube (mirrored)"]
    assert sorted(set(table.column("task_index").to_pylist())) == [0, 1]


def test_dropped_camera_is_not_exported(stack_images, tmp_path):
    root = tmp_path / "lr"
    r = run("mirror", stack_images, tmp_path / "twin.hdf5", "--drop", "obs/agentview_image", "--lerobot", root, "-q")
    assert r.returncode == 0, r.stderr
    info = json.loads((root / "meta/info.json").read_text())
    assert [k for k in info["features"] if k.startswith("observation.images.")] == [
        "observation.images.robot0_eye_in_hand"]
    assert not (root / "videos/observation.images.agentview").exists()
    assert_complete(root, info["total_episodes"])


def test_sim_states_and_model_file_beside_the_data(lift_lowdim, tmp_path):
    import h5py

    root = tmp_path / "lr"
    r = run("mirror", lift_lowdim, tmp_path / "twin.hdf5", "--lerobot", root, "-q")
    assert r.returncode == 0, r.stderr
    with h5py.File(lift_lowdim) as f, h5py.File(tmp_path / "twin.hdf5") as t:
        for i, (src, mirrored) in enumerate([(f, False), (t, True)]):
            sim = np.load(root / f"sim/chunk-000/episode_{i:06d}.npz")
            np.testing.assert_array_equal(sim["states"], src["data/demo_0/states"][()])
            assert str(sim["model_file"]) == src["data/demo_0"].attrs["model_file"]


@pytest.mark.parametrize("args, words", [
    (["--lerobot-vcodec", "nosuchcodec"], "not in this FFmpeg build"),
    (["--lerobot-vcodec", "av1"], "needs --lerobot-pix-fmt yuv420p"),
    (["--lerobot-crf", "99"], "between 0 and 63"),
    (["--lerobot-state", "robot0_nope"], "no low-dim obs/robot0_nope"),
    (["--lerobot-task-mirrored", "x"], "needs --lerobot-task"),
], ids=["codec", "pixfmt", "crf", "state", "task"])
def test_bad_settings_are_one_line_usage_errors(lift_lowdim, tmp_path, args, words):
    r = run("mirror", lift_lowdim, tmp_path / "twin.hdf5", "--lerobot", tmp_path / "lr", *args)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: ") and words in r.stderr, r.stderr
    assert not (tmp_path / "lr").exists() and not (tmp_path / "twin.hdf5").exists()


def test_lerobot_option_without_lerobot(lift_lowdim, tmp_path):
    r = run("mirror", lift_lowdim, tmp_path / "twin.hdf5", "--lerobot-format", "v2.1")
    assert r.returncode == 2 and "--lerobot-format needs --lerobot DIR" in r.stderr, r.stderr


def test_missing_extra_names_the_install_command(lift_lowdim, tmp_path):
    """Without pyarrow (import blocked in the child) the error names the extra to install."""
    code = ("import sys; sys.modules['pyarrow'] = None; sys.argv[0] = 'mirrorgen'; "
            "from mirrorgen.cli.main import main; main()")
    r = subprocess.run([sys.executable, "-c", code, "mirror", str(lift_lowdim), str(tmp_path / "t.hdf5"),
                        "--lerobot", str(tmp_path / "lr")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr
    assert r.stderr.count("\n") == 1 and "pip install 'mirrorgen[lerobot]'" in r.stderr, r.stderr


def test_existing_target_needs_overwrite(lift_lowdim, tmp_path):
    (tmp_path / "lr").mkdir()
    r = run("mirror", lift_lowdim, tmp_path / "twin.hdf5", "--lerobot", tmp_path / "lr")
    assert r.returncode == 1 and "already exists" in r.stderr and r.stderr.count("\n") == 1, r.stderr


KILLS = 10


def test_sigkill_leaves_nothing_or_a_complete_dataset(stack_images, tmp_path):
    """SIGKILL at random moments of `mirror --lerobot --workers 2`: the directory is absent or whole,
    temporaries are hidden, and the next complete run removes them."""
    root = tmp_path / "lr"
    args = cli("mirror", stack_images, tmp_path / "twin.hdf5", "--lerobot", root, "--workers", "2",
               "--overwrite", "-q")
    t0 = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, timeout=300)
    full = time.perf_counter() - t0
    episodes = json.loads((root / "meta/info.json").read_text())["total_episodes"]
    shutil.rmtree(root)
    rng = random.Random(15)
    left_any = False
    for i in range(KILLS):
        if i % 3 == 0:
            shutil.rmtree(root, ignore_errors=True)
        proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(rng.uniform(0.05, full * 1.05))
        os.killpg(proc.pid, signal.SIGKILL)   # the run and its encoder processes
        proc.wait()
        if root.exists():
            assert_complete(root, episodes)
        left = [p for p in tmp_path.iterdir() if TMP_MARK in p.name]
        assert all(p.name.startswith(".") for p in left)
        left_any |= any(p.name.startswith(f".{root.name}{TMP_MARK}") for p in left)
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert [p for p in tmp_path.iterdir() if TMP_MARK in p.name] == []
    assert_complete(root, episodes)
    assert left_any  # some kills did land while the dataset was being written
