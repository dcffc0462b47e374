"""`mirror --lerobot` / `merge --lerobot` read back by lerobot's own LeRobotDataset: lerobot 0.4.4
for the v3.0 layout, lerobot 0.3.3 (the last release that reads it) for ``--lerobot-format v2.1``.

The export of a lowdim file (Lift) and an image file (Stack, two 84x84 cameras) is loaded in a
cached venv holding that lerobot (``tests/lerobot_venv.py``) by ``tests/lerobot_reader.py``,
which returns every frame lerobot gives. Checked here against the HDF5 files:

* every frame's ``action`` and ``observation.state`` equal the HDF5 values (float32);
* episode order (each original, then its twin), boundaries, ``frame_index``, ``timestamp``,
  ``mirrored`` and ``source_demo``;
* decoded images within PSNR >= 38 dB of the HDF5 frames on every camera; videos at most a
  quarter of the raw frames' size;
* ``delta_timestamps`` windows (values and padding at episode edges);
* ``meta.stats`` equal to what lerobot's own compute_episode_stats / aggregate_stats give on
  the same frames (image ``std`` on true squares: lerobot's squares overflow uint8).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from venvs import run  # noqa: E402

pytestmark = pytest.mark.sim
READER = Path(__file__).with_name("lerobot_reader.py")
STATE = ("obs/robot0_eef_pos", "obs/robot0_eef_quat", "obs/robot0_gripper_qpos")
MIN_PSNR_DB = 38.0
#: the image cases name their tasks, the twins' differently; the lowdim cases use the env name
TASKS = ("stack the red cube on the green cube", "stack the red cube on the green cube, mirrored")
TASKS_OPTIONS = ("--lerobot-task", TASKS[0], "--lerobot-task-mirrored", TASKS[1])


#: (recording fixture, layout): the v3.0 cases read by lerobot 0.4.4, v2.1 by lerobot 0.3.3
CASES = [("lift_lowdim", "v3.0"), ("stack_images", "v3.0"), ("lift_lowdim", "v2.1"), ("stack_images", "v2.1")]


def _cli(*args):
    return run([sys.executable, "-m", "mirrorgen", *args], timeout=900)


def demo_arrays(path: Path) -> list[dict]:
    """Each demo's actions, state and camera frames, in file order (demo index)."""
    out = []
    with h5py.File(path, "r") as f:
        for name in sorted(f["data"], key=lambda n: int(n.split("_")[1])):
            g = f["data"][name]
            cams = {k[: -len("_image")]: g["obs"][k][()] for k in g["obs"] if k.endswith("_image")}
            out.append({"name": name, "action": g["actions"][()].astype(np.float32),
                        "state": np.concatenate([g[k][()].reshape(len(g["actions"]), -1) for k in STATE],
                                                axis=1).astype(np.float32), "cams": cams})
    return out


def expected_episodes(source: Path, twin: Path) -> list[dict]:
    eps = []
    for o, t in zip(demo_arrays(source), demo_arrays(twin)):
        eps += [{**o, "mirrored": False}, {**t, "mirrored": True, "name": o["name"]}]
    return eps


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


@pytest.fixture(scope="module", params=CASES, ids=[f"{f}-{v}" for f, v in CASES])
def export(request, tmp_path_factory):
    """mirror --lerobot and merge --lerobot of one file, and what lerobot read from the mirror's."""
    name, layout = request.param
    reader = request.getfixturevalue("lerobot04" if layout == "v3.0" else "lerobot03")
    source = request.getfixturevalue(name)
    d = tmp_path_factory.mktemp(f"lerobot-{name}-{layout}")
    twin, merged = d / "twin.hdf5", d / "merged.hdf5"
    fmt = ("--lerobot-format", layout, *(TASKS_OPTIONS if name == "stack_images" else ()))
    _cli("mirror", source, twin, "--lerobot", d / "mirror_lr", *fmt, "-q")
    _cli("merge", source, twin, merged, "--lerobot", d / "merge_lr", *fmt, "-q")
    eps = expected_episodes(source, twin)
    expected = {f"observation.images.{cam}/{i}": frames for i, e in enumerate(eps) for cam, frames in e["cams"].items()}
    np.savez(d / "expected.npz", **expected)
    proc = run([reader["python"], READER, d / "mirror_lr", d / "expected.npz", d / "read.npz"], timeout=1800)
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"name": name, "layout": layout, "dir": d, "eps": eps, "report": report, "read": dict(np.load(d / "read.npz")),
            "root": d / "mirror_lr", "merge_root": d / "merge_lr"}


def test_layout_and_metadata(export):
    r, eps = export["report"], export["eps"]
    assert r["num_episodes"] == len(eps) and r["len"] == sum(len(e["action"]) for e in eps)
    assert r["fps"] == 20 and r["robot_type"] == "Panda"
    info = json.loads((export["root"] / "meta/info.json").read_text())
    assert info["codebase_version"] == export["layout"] and info["chunks_size"] == 1000
    if export["layout"] == "v3.0":
        files = ["meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet", "data/chunk-000/file-000.parquet"]
        assert info["data_files_size_in_mb"] == 100 and info["video_files_size_in_mb"] == 200
    else:
        files = ["meta/tasks.jsonl", "meta/episodes.jsonl", "meta/episodes_stats.jsonl",
                 *(f"data/chunk-000/episode_{i:06d}.parquet" for i in range(len(eps)))]
        assert info["total_chunks"] == 1
    for rel in ["meta/info.json", "meta/stats.json", *files]:
        assert (export["root"] / rel).is_file(), rel
    assert r["features"]["action"]["names"] == ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]
    assert len(r["features"]["observation.state"]["names"]) == 9
    assert [e["mirrored"] for e in r["episodes"]] == [e["mirrored"] for e in eps]
    assert [e["source_demo"] for e in r["episodes"]] == [e["name"] for e in eps]
    tasks = ("Lift", "Lift") if export["name"] == "lift_lowdim" else TASKS
    assert list(r["tasks"]) == [tasks[e["mirrored"]] for e in eps for _ in e["action"]]
    cams = sorted(eps[0]["cams"])
    assert sorted(r["video_keys"]) == [f"observation.images.{c}" for c in cams]


def test_every_frame_equals_the_hdf5(export):
    read, eps = export["read"], export["eps"]
    action = np.concatenate([e["action"] for e in eps])
    state = np.concatenate([e["state"] for e in eps])
    np.testing.assert_array_equal(read["action"], action)
    np.testing.assert_array_equal(read["observation.state"], state)
    episode = np.concatenate([np.full(len(e["action"]), i) for i, e in enumerate(eps)])
    frame = np.concatenate([np.arange(len(e["action"])) for e in eps])
    np.testing.assert_array_equal(read["episode_index"], episode)
    np.testing.assert_array_equal(read["frame_index"], frame)
    np.testing.assert_array_equal(read["index"], np.arange(len(frame)))
    np.testing.assert_allclose(read["timestamp"], (frame / 20).astype(np.float32), rtol=0, atol=1e-6)
    bounds = [(e["dataset_from_index"], e["dataset_to_index"]) for e in export["report"]["episodes"]]
    ends = np.cumsum([len(e["action"]) for e in eps])
    assert bounds == list(zip([0, *ends[:-1]], ends))


def test_images_psnr_and_size(export):
    eps, read = export["eps"], export["read"]
    if not eps[0]["cams"]:
        pytest.skip("lowdim file: no cameras")
    for cam in eps[0]["cams"]:
        want = np.concatenate([e["cams"][cam] for e in eps])
        got = read[f"observation.images.{cam}"]
        assert got.shape == want.shape
        db = psnr(got, want)
        worst = min(psnr(got[i:i + 1], want[i:i + 1]) for i in range(len(want)))
        size = sum(p.stat().st_size for p in (export["root"] / "videos").rglob("*.mp4")
                   if f"observation.images.{cam}" in p.parts)
        print(f"\n{export['name']} {export['layout']} {cam}: PSNR {db:.2f} dB (worst frame {worst:.2f} dB), "
              f"video {size} B = {size / want.nbytes:.3f} of raw")
        assert db >= MIN_PSNR_DB, (cam, db)
        assert size <= want.nbytes / 4, (cam, size, want.nbytes)


def test_delta_timestamps_windows(export):
    w, eps = export["report"]["windows"], export["eps"]
    action = np.concatenate([e["action"] for e in eps])
    starts = np.cumsum([0] + [len(e["action"]) for e in eps])
    for probe in w["probes"]:
        idx, ep = probe["index"], probe["episode_index"]
        a, b = starts[ep], starts[ep + 1]
        want_pad = [not (a <= idx + k < b) for k in range(4)]
        assert probe["action_is_pad"] == want_pad, probe["index"]
        np.testing.assert_array_equal(np.asarray(probe["action"]), action[np.clip(idx + np.arange(4), a, b - 1)])
        assert probe["observation.state_is_pad"] == [idx - 1 < a, False]
        for cam in eps[0]["cams"]:
            key = f"observation.images.{cam}"
            assert probe[f"{key}_shape"] == [2, 3, *eps[0]["cams"][cam].shape[1:3]]
            frames = np.asarray(probe[f"{key}_frames"], dtype=np.uint8).transpose(0, 2, 3, 1)
            want = np.concatenate([e["cams"][cam] for e in eps])[np.clip(idx + np.arange(-1, 1), a, b - 1)]
            assert psnr(frames, want) >= MIN_PSNR_DB - 3


def test_stats_as_lerobot_computes_them(export):
    ours, theirs = export["report"]["meta_stats"], export["report"]["lerobot_stats"]
    assert set(ours) == set(theirs)
    for key in ours:
        for stat, value in theirs[key].items():
            if stat == "std_uint8":
                continue
            got, want = np.asarray(ours[key][stat], dtype=np.float64), np.asarray(value, dtype=np.float64)
            assert got.shape == want.shape, (key, stat)
            # float64 here, float32 in lerobot (std of e.g. eef z: mean of squares minus square of mean)
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=2e-4 if stat == "std" else 1e-5,
                                       err_msg=f"{key} {stat}")


def test_merge_export_is_the_mirror_export(export):
    """merge --lerobot from the merged file writes the same dataset, file for file."""
    a, b = export["root"], export["merge_root"]
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files:
        if rel.as_posix() != "meta/mirrorgen.json":
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_av1_by_choice(stack_images, lerobot04, tmp_path):
    """--lerobot-vcodec av1 (SVT-AV1, lerobot's own default codec, at its crf 30) loads in lerobot too."""
    twin, root = tmp_path / "twin.hdf5", tmp_path / "lr"
    _cli("mirror", stack_images, twin, "--lerobot", root, "--lerobot-vcodec", "av1", "--lerobot-pix-fmt", "yuv420p",
         "--lerobot-crf", "30", "-q")
    info = json.loads((root / "meta/info.json").read_text())
    assert info["features"]["observation.images.agentview"]["info"]["video.codec"] == "av1"
    eps = expected_episodes(stack_images, twin)
    np.savez(tmp_path / "expected.npz", **{f"observation.images.{c}/{i}": fr for i, e in enumerate(eps)
                                           for c, fr in e["cams"].items()})
    run([lerobot04["python"], READER, root, tmp_path / "expected.npz", tmp_path / "read.npz"], timeout=1800)
    read = np.load(tmp_path / "read.npz")
    np.testing.assert_array_equal(read["action"], np.concatenate([e["action"] for e in eps]))
    for cam in eps[0]["cams"]:
        db = psnr(read[f"observation.images.{cam}"], np.concatenate([e["cams"][cam] for e in eps]))
        print(f"\nav1 crf 30 {cam}: PSNR {db:.2f} dB")
        assert db >= 33, (cam, db)
