"""ReplayBuffer-layout zarr v2 stores: round trip, format, atomicity, and real zarr 2.x readers.

The zarr-2 reader tests run diffusion policy's read path in a separate venv with zarr 2.12 (the
version diffusion policy, EquiDiff and MirrorDuo pin). That venv is built once and cached in
``$MIRRORGEN_TEST_ENV_CACHE`` (default ``~/.cache/mirrorgen-test-envs``; ``tests/venvs.py``);
they skip only if pip cannot install zarr 2 at all (no network). The JPEG 2000 path needs
``imagecodecs``: if the main venv lacks it, the writer runs in a second cached venv that layers
imagecodecs over the main venv's packages (the main venv itself is never modified).
"""
from __future__ import annotations

import hashlib
import json
import math
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numcodecs
import numpy as np
import pytest
import zarr

from mirrorgen.io import zarr_store
from mirrorgen.io.atomic import TMP_MARK
from mirrorgen.errors import MirrorgenError
from mirrorgen.io.zarr_store import ZarrEpisodeWriter, read_episode, store_summary

sys.path.insert(0, str(Path(__file__).parent))
from venvs import run  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
LOWDIM = {"action": (7,), "robot0_eef_pos": (3,), "robot0_eef_quat": (4,), "robot0_gripper_qpos": (2,)}
IMAGES = {"agentview_image": (84, 84, 3), "robot0_eye_in_hand_image": (84, 84, 3)}


# -- helpers ---------------------------------------------------------------------------------
def make_episodes(lengths=(17, 40, 5), seed=0, image_shape=None):
    """Synthetic episodes: float64 low-dim (as robomimic stores them) and uint8 images."""
    rng = np.random.default_rng(seed)
    episodes = []
    for T in lengths:
        ep = {key: rng.normal(size=(T, *shape)) for key, shape in LOWDIM.items()}
        for key, shape in IMAGES.items():
            shape = image_shape or shape
            # Smooth-ish images (a gradient plus noise) so lossy codecs behave like on renders.
            base = np.linspace(0, 200, shape[0] * shape[1]).reshape(shape[0], shape[1], 1)
            noise = rng.integers(0, 40, size=(T, *shape))
            ep[key] = (base + noise).astype(np.uint8)
        episodes.append(ep)
    return episodes


def sources_for(n):
    return [f"demo_{i // 2}" for i in range(n)]


def mirrored_for(n):
    return [bool(i % 2) for i in range(n)]


def write_store(target, episodes, **kwargs):
    kwargs.setdefault("attrs", {"tool": "mirrorgen", "mirror_plane": "xz", "n": len(episodes)})
    with ZarrEpisodeWriter(target, **kwargs) as writer:
        for ep, mirrored, source in zip(episodes, mirrored_for(len(episodes)), sources_for(len(episodes))):
            writer.add_episode(ep, mirrored=mirrored, source=source)
    return target


def stored(value):
    """What the store must hold for one input array."""
    value = np.asarray(value)
    return value if value.dtype == np.uint8 and value.ndim == 4 else value.astype(np.float32)


def sha(value):
    return hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()


def expected_digest(episodes, attrs):
    ends = np.cumsum([len(ep["action"]) for ep in episodes]).tolist()
    arrays = {}
    for key in episodes[0]:
        parts = [stored(ep[key]) for ep in episodes]
        arrays[key] = {
            "shape": [sum(len(p) for p in parts), *parts[0].shape[1:]],
            "dtype": parts[0].dtype.str,
            "sha256": [sha(p) for p in parts],
        }
    return {"episode_ends": ends, "mirrored": mirrored_for(len(episodes)),
            "sources": sources_for(len(episodes)), "attrs": {"mirrorgen": attrs}, "arrays": arrays}


def tree_bytes(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def zarray(store_dir: Path, name: str) -> dict:
    return json.loads((store_dir / name / ".zarray").read_text())


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if TMP_MARK in p.name)


# -- main venv (zarr 3) ----------------------------------------------------------------------
def test_round_trip_float32_lowdim_uint8_images_and_meta(tmp_path):
    episodes = make_episodes()
    attrs = {"tool": "mirrorgen", "mirror_plane": "xz", "n": 3}
    target = write_store(tmp_path / "demos.zarr", episodes, attrs=attrs)

    root = zarr.open_group(str(target), mode="r", zarr_format=2)
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64 and ends.tolist() == [17, 57, 62]
    assert root["meta/episode_mirrored"][:].tolist() == [False, True, False]
    assert root["meta/episode_mirrored"].dtype == np.bool_
    assert root["meta/episode_source"][:].tolist() == ["demo_0", "demo_0", "demo_1"]
    assert root["meta/episode_source"].dtype == np.dtype("<U6")
    assert dict(root.attrs) == {"mirrorgen": attrs}
    assert sorted(root["data"].array_keys()) == sorted([*LOWDIM, *IMAGES])
    for key in LOWDIM:
        assert root["data"][key].dtype == np.float32
        np.testing.assert_array_equal(root["data"][key][:],
                                      np.concatenate([ep[key] for ep in episodes]).astype(np.float32))
    for key in IMAGES:
        assert root["data"][key].dtype == np.uint8 and root["data"][key].shape == (62, 84, 84, 3)
        np.testing.assert_array_equal(root["data"][key][:], np.concatenate([ep[key] for ep in episodes]))

    for i, ep in enumerate(episodes):
        got = read_episode(target, i)
        assert sorted(got) == sorted(ep)
        for key in ep:
            np.testing.assert_array_equal(got[key], stored(ep[key]))
            assert got[key].dtype == stored(ep[key]).dtype
    np.testing.assert_array_equal(read_episode(target, -1)["action"], stored(episodes[-1]["action"]))
    with pytest.raises(MirrorgenError, match="out of range"):
        read_episode(target, 3)


def test_chunks_compressors_and_format_2_metadata(tmp_path):
    episodes = make_episodes()
    target = write_store(tmp_path / "demos.zarr", episodes)
    assert json.loads((target / ".zgroup").read_text()) == {"zarr_format": 2}
    for key, shape in IMAGES.items():
        meta = zarray(target, f"data/{key}")
        assert meta["zarr_format"] == 2 and meta["dtype"] == "|u1" and meta["order"] == "C"
        assert meta["chunks"] == [1, *shape]                  # one frame per chunk
        assert meta["compressor"]["id"] == "blosc" and meta["compressor"]["cname"] == "lz4"
        assert meta["filters"] is None and meta.get("dimension_separator", ".") == "."
        assert len([p for p in (target / "data" / key).iterdir() if not p.name.startswith(".")]) == 62
    for key, shape in LOWDIM.items():
        meta = zarray(target, f"data/{key}")
        rows = meta["chunks"][0]
        assert meta["dtype"] == "<f4" and meta["chunks"][1:] == list(shape)
        assert rows & (rows - 1) == 0 and rows * math.prod(shape) * 4 <= zarr_store.LOWDIM_CHUNK_BYTES
        assert rows * math.prod(shape) * 4 > zarr_store.LOWDIM_CHUNK_BYTES // 2
        assert meta["compressor"]["id"] == "blosc" and meta["compressor"]["cname"] == "zstd"
    for name in ("episode_ends", "episode_mirrored", "episode_source"):
        meta = zarray(target, f"meta/{name}")
        assert meta["compressor"] is None and meta["shape"] == [3] and meta["chunks"] == [3]
    assert zarray(target, "meta/episode_ends")["dtype"] == "<i8"
    assert zarray(target, "meta/episode_mirrored")["dtype"] == "|b1"
    root = zarr.open_group(str(target), mode="r", zarr_format=2)
    assert all(isinstance(root["data"][k].compressors[0], numcodecs.Blosc) for k in root["data"].array_keys())

    summary = store_summary(target)
    assert summary["n_episodes"] == 3 and summary["n_steps"] == 62 and summary["n_mirrored"] == 1
    assert summary["n_sources"] == 2 and summary["store"] == "directory"
    assert summary["episode_length"] == {"min": 5, "max": 40, "mean": pytest.approx(62 / 3)}
    assert summary["arrays"]["agentview_image"]["chunks"] == [1, 84, 84, 3]
    assert summary["arrays"]["action"]["compressor"]["id"] == "blosc"
    json.dumps(summary)


def test_lowdim_rows_are_buffered_into_whole_chunks(tmp_path, monkeypatch):
    monkeypatch.setattr(zarr_store, "LOWDIM_CHUNK_BYTES", 64)   # action: 2 rows, eef_pos: 4 rows
    lengths = (3, 7, 1, 5, 2)
    episodes = make_episodes(lengths, image_shape=(8, 8, 3))
    target = tmp_path / "small.zarr"
    with ZarrEpisodeWriter(target) as writer:
        for i, ep in enumerate(episodes):
            writer.add_episode(ep, mirrored=False, source=f"demo_{i}")
            for spec in writer._specs.values():   # memory: less than one chunk stays buffered
                assert spec.pending_rows < spec.chunk_rows
    assert zarray(target, "data/action")["chunks"] == [2, 7]
    assert zarray(target, "data/robot0_eef_pos")["chunks"] == [4, 3]
    n = sum(lengths)
    assert len([p for p in (target / "data/action").iterdir() if not p.name.startswith(".")]) == math.ceil(n / 2)
    for i, ep in enumerate(episodes):
        got = read_episode(target, i)
        for key in ep:
            np.testing.assert_array_equal(got[key], stored(ep[key]))


@pytest.mark.parametrize("case, key, pattern", [
    ("image_shape", "agentview_image", r"uint8 image \(2, 64, 64, 3\).*\(T, 84, 84, 3\)"),
    ("lowdim_width", "action", r"float32 \(2, 6\).*float32 \(T, 7\)"),
    ("image_became_float", "agentview_image", "float32"),
    ("missing_key", "robot0_eef_quat", "missing"),
    ("extra_key", "object", "not in the first episode"),
    ("ragged_length", "robot0_eef_pos", "same length"),
    ("no_steps", None, "no steps"),
    ("scalar", "action", "scalar"),
    ("strings", "action", "unsupported dtype"),
    ("bad_source", None, "source must be a str"),
    ("bad_key", "obs/x", "invalid array name"),
])
def test_mismatched_episode_is_rejected_and_writer_stays_usable(tmp_path, case, key, pattern):
    good = make_episodes((4, 3), seed=1)
    target = tmp_path / "demos.zarr"
    with ZarrEpisodeWriter(target) as writer:
        writer.add_episode(good[0], mirrored=False, source="demo_0")
        bad = make_episodes((2,), seed=2)[0]
        source = "demo_1"
        if case == "image_shape":
            bad["agentview_image"] = np.zeros((2, 64, 64, 3), np.uint8)
        elif case == "lowdim_width":
            bad["action"] = np.zeros((2, 6))
        elif case == "image_became_float":
            bad["agentview_image"] = bad["agentview_image"].astype(np.float32)
        elif case == "missing_key":
            del bad["robot0_eef_quat"]
        elif case == "extra_key":
            bad["object"] = np.zeros((2, 10))
        elif case == "ragged_length":
            bad["robot0_eef_pos"] = np.zeros((3, 3))
        elif case == "no_steps":
            bad = {k: v[:0] for k, v in bad.items()}
        elif case == "scalar":
            bad["action"] = np.float64(1.0)
        elif case == "strings":
            bad["action"] = np.array([["a"] * 7] * 2)
        elif case == "bad_source":
            source = 7
        elif case == "bad_key":
            bad["obs/x"] = bad.pop("action")
        with pytest.raises(MirrorgenError, match=pattern) as info:
            writer.add_episode(bad, mirrored=True, source=source)
        if key is not None and case != "bad_key":
            assert f"key {key}" in str(info.value)
        writer.add_episode(good[1], mirrored=True, source="demo_0")
    assert read_episode(target, 1)["action"].shape == (3, 7)
    assert store_summary(target)["n_steps"] == 7


def test_overwrite_is_refused_unless_asked(tmp_path):
    for name in ("demos.zarr", "demos.zarr.zip"):
        target = write_store(tmp_path / name, make_episodes((3,)))
        before = target.stat().st_mtime_ns
        with pytest.raises(MirrorgenError, match="already exists"):
            ZarrEpisodeWriter(target)
        assert target.stat().st_mtime_ns == before and leftovers(tmp_path) == []
        write_store(target, make_episodes((5, 6)), overwrite=True)
        assert store_summary(target)["n_steps"] == 11
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("name", ["demos.zarr", "demos.zarr.zip"])
def test_exception_mid_write_leaves_no_target(tmp_path, name):
    target = tmp_path / name
    episodes = make_episodes((4, 5))
    with pytest.raises(RuntimeError, match="boom"):
        with ZarrEpisodeWriter(target) as writer:
            writer.add_episode(episodes[0], mirrored=False, source="demo_0")
            assert leftovers(tmp_path)       # the store is being built beside the target
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []

    # With overwrite=True an aborted run leaves the old store as it was.
    write_store(target, episodes)
    with pytest.raises(KeyboardInterrupt):
        with ZarrEpisodeWriter(target, overwrite=True) as writer:
            writer.add_episode(episodes[1], mirrored=False, source="demo_9")
            raise KeyboardInterrupt
    assert store_summary(target)["n_steps"] == 9 and leftovers(tmp_path) == []

    # close() without `with`, and abort().
    other = tmp_path / ("b-" + name)
    writer = ZarrEpisodeWriter(other)
    writer.add_episode(episodes[0], mirrored=False, source="demo_0")
    writer.abort()
    assert not other.exists() and leftovers(tmp_path) == []
    writer = ZarrEpisodeWriter(other)
    writer.add_episode(episodes[0], mirrored=False, source="demo_0")
    writer.close()
    assert store_summary(other)["n_episodes"] == 1
    with pytest.raises(MirrorgenError, match="closed"):
        writer.add_episode(episodes[0], mirrored=False, source="demo_0")


def test_zip_store_is_a_plain_stored_zip_of_the_directory_store(tmp_path):
    episodes = make_episodes()
    directory = write_store(tmp_path / "demos.zarr", episodes)
    zipped = write_store(tmp_path / "demos.zarr.zip", episodes)
    assert zipped.is_file() and leftovers(tmp_path) == []
    with zipfile.ZipFile(zipped) as zf:
        infos = zf.infolist()
        names = [i.filename for i in infos]
        assert names == sorted(names) and len(names) == len(set(names))
        assert all(i.compress_type == zipfile.ZIP_STORED for i in infos)
        assert {i.date_time for i in infos} == {zarr_store.ZIP_DATE_TIME}
        assert {n: zf.read(n) for n in names} == tree_bytes(directory)
    store = zarr.storage.ZipStore(zipped, mode="r")
    try:
        root = zarr.open_group(store, mode="r", zarr_format=2)
        assert root["meta/episode_ends"][:].tolist() == [17, 57, 62]
        np.testing.assert_array_equal(root["data/agentview_image"][17:57], episodes[1]["agentview_image"])
    finally:
        store.close()
    assert store_summary(zipped)["store"] == "zip"
    np.testing.assert_array_equal(read_episode(zipped, 2)["action"], stored(episodes[2]["action"]))


def test_same_input_gives_identical_bytes(tmp_path):
    episodes = make_episodes()
    a = write_store(tmp_path / "a.zarr", episodes)
    b = write_store(tmp_path / "b.zarr", episodes)
    assert tree_bytes(a) == tree_bytes(b)
    za = write_store(tmp_path / "a.zarr.zip", episodes)
    time.sleep(1.1)  # a zip that recorded the time would now differ
    zb = write_store(tmp_path / "b.zarr.zip", episodes)
    assert za.read_bytes() == zb.read_bytes()


def test_key_map_renames_and_drops(tmp_path):
    ep = make_episodes((3,))[0]
    ep = {"actions": ep.pop("action"), "obs/agentview_image": ep.pop("agentview_image"),
          "states": np.zeros((3, 20)), **ep}
    target = tmp_path / "demos.zarr"
    key_map = {"actions": "action", "obs/agentview_image": "agentview_image", "states": None}
    with ZarrEpisodeWriter(target, key_map=key_map) as writer:
        writer.add_episode(ep, mirrored=False, source="demo_0")
        with pytest.raises(MirrorgenError, match="both map to"):
            writer.add_episode({**ep, "action": ep["actions"]}, mirrored=False, source="demo_1")
    got = read_episode(target, 0)
    assert "action" in got and "agentview_image" in got and "states" not in got
    np.testing.assert_array_equal(got["action"], ep["actions"].astype(np.float32))
    with pytest.raises(MirrorgenError, match="invalid array name"):
        ZarrEpisodeWriter(tmp_path / "x.zarr", key_map={"a": "obs/a"})


def test_attrs_sources_and_empty_store(tmp_path):
    with pytest.raises(MirrorgenError, match="plain JSON"):
        ZarrEpisodeWriter(tmp_path / "bad.zarr", attrs={"x": np.float32(1.0)})
    with pytest.raises(MirrorgenError, match="unknown image codec"):
        ZarrEpisodeWriter(tmp_path / "bad.zarr", image_codec="png")
    assert list(tmp_path.iterdir()) == []

    ep = make_episodes((2,))[0]
    target = tmp_path / "names.zarr"
    with ZarrEpisodeWriter(target) as writer:
        for source in ("démo_α", "", "demo_with_a_much_longer_name_10"):
            writer.add_episode(ep, mirrored=False, source=source)
    root = zarr.open_group(str(target), mode="r", zarr_format=2)
    assert root["meta/episode_source"][:].tolist() == ["démo_α", "", "demo_with_a_much_longer_name_10"]
    assert root["meta/episode_source"].dtype == np.dtype("<U31")

    empty = tmp_path / "empty.zarr"
    with ZarrEpisodeWriter(empty, attrs={"note": "nothing mirrored"}):
        pass
    summary = store_summary(empty)
    assert summary["n_episodes"] == 0 and summary["arrays"] == {} and summary["attrs"] == {"note": "nothing mirrored"}
    with pytest.raises(MirrorgenError, match="out of range"):
        read_episode(empty, 0)
    with pytest.raises(MirrorgenError, match="no such zarr store"):
        store_summary(tmp_path / "missing.zarr")


def test_jpeg2k_without_imagecodecs_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imagecodecs", None)
    monkeypatch.setitem(sys.modules, "imagecodecs.numcodecs", None)
    with pytest.raises(MirrorgenError, match="pip install imagecodecs"):
        ZarrEpisodeWriter(tmp_path / "j.zarr", image_codec="jpeg2k")
    assert list(tmp_path.iterdir()) == []




READER = textwrap.dedent('''
    """What diffusion policy does with a ReplayBuffer store, under zarr 2.x."""
    import hashlib, json, sys
    import numpy as np
    import zarr, numcodecs

    args = json.loads(sys.argv[1])
    out = {"zarr": zarr.__version__, "numcodecs": numcodecs.__version__, "stores": {}}

    def open_root(path):
        if path.endswith(".zip"):
            # robomimic_replay_image_dataset: zarr.ZipStore(path, mode="r") -> copy_from_store,
            # which opens it with zarr.group(store)
            store = zarr.ZipStore(path, mode="r")
            return store, zarr.group(store)
        # ReplayBuffer.create_from_path / copy_from_path: zarr.open(path, "r")
        root = zarr.open(path, mode="r")
        return None, root

    if args.get("try_unregistered"):
        store, root = open_root(args["stores"][0])
        try:
            root["data"][args["try_unregistered"]][0]
            out["unregistered"] = "read without registering"
        except Exception as exc:
            out["unregistered"] = f"{type(exc).__name__}: {exc}"
        if store is not None:
            store.close()
    if args.get("register"):
        from imagecodecs.numcodecs import register_codecs
        register_codecs()

    for path in args["stores"]:
        store, root = open_root(path)
        meta = root["meta"]
        ends = meta["episode_ends"][:]
        starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
        sources = meta["episode_source"][:]
        digest = {
            "episode_ends": ends.tolist(), "ends_dtype": ends.dtype.str,
            "mirrored": meta["episode_mirrored"][:].tolist(),
            "mirrored_dtype": meta["episode_mirrored"].dtype.str,
            "sources": [str(s) for s in sources], "source_dtype": sources.dtype.str,
            "source_item_is_str": all(isinstance(s, str) for s in sources),
            "attrs": root.attrs.asdict(), "arrays": {},
        }
        for key, arr in root["data"].items():
            parts = [arr[s:e] for s, e in zip(starts, ends)]
            info = {
                "shape": list(arr.shape), "dtype": arr.dtype.str, "chunks": list(arr.chunks),
                "compressor": None if arr.compressor is None else arr.compressor.get_config(),
                "sha256": [hashlib.sha256(np.ascontiguousarray(p).tobytes()).hexdigest() for p in parts],
            }
            ref = args.get("reference", {}).get(key)
            if ref:
                want = np.load(ref).astype(np.int16)
                diff = np.abs(arr[:].astype(np.int16) - want)
                info["max_abs_diff"] = int(diff.max())
                info["mean_abs_diff"] = float(diff.mean())
            digest["arrays"][key] = info
        # ReplayBuffer.copy_from_store: copy meta and every data array's chunks into memory.
        mem = zarr.MemoryStore()
        copy = zarr.group(mem)
        zarr.copy_store(root.store, mem, source_path="/meta", dest_path="/meta")
        copy.create_group("data")
        for key in root["data"]:
            zarr.copy_store(root.store, mem, source_path="/data/" + key, dest_path="/data/" + key)
        digest["memory_copy_equal"] = bool(
            np.array_equal(copy["meta"]["episode_ends"][:], ends)
            and all(np.array_equal(copy["data"][k][:], root["data"][k][:]) for k in root["data"]))
        if store is not None:
            store.close()
        out["stores"][path] = digest
    print(json.dumps(out))
''')


def run_reader(env, tmp_path, stores, **args):
    script = tmp_path / "zarr2_reader.py"
    script.write_text(READER)
    proc = run([env["python"], script, json.dumps({"stores": [str(s) for s in stores], **args})],
                timeout=300, cwd=tmp_path)
    return json.loads(proc.stdout)


def test_zarr2_reads_directory_and_zip_stores(zarr2_env, tmp_path):
    episodes = make_episodes()
    attrs = {"tool": "mirrorgen", "source_file": "lift/ph/image.hdf5", "mirror": {"plane": "xz"}}
    directory = write_store(tmp_path / "demos.zarr", episodes, attrs=attrs)
    zipped = write_store(tmp_path / "demos.zarr.zip", episodes, attrs=attrs)
    refs = {}
    for key in IMAGES:
        refs[key] = str(tmp_path / f"{key}.npy")
        np.save(refs[key], np.concatenate([ep[key] for ep in episodes]))

    out = run_reader(zarr2_env, tmp_path, [directory, zipped], reference=refs)
    assert out["zarr"] == zarr2_env["zarr"]
    expected = expected_digest(episodes, attrs)
    for path in (directory, zipped):
        got = out["stores"][str(path)]
        assert got["episode_ends"] == expected["episode_ends"] and got["ends_dtype"] == "<i8"
        assert got["mirrored"] == expected["mirrored"] and got["mirrored_dtype"] == "|b1"
        assert got["sources"] == expected["sources"] and got["source_item_is_str"]
        assert got["source_dtype"] == "<U6"
        assert got["attrs"] == expected["attrs"]
        assert got["memory_copy_equal"]
        assert sorted(got["arrays"]) == sorted(expected["arrays"])
        for key, want in expected["arrays"].items():
            arr = got["arrays"][key]
            assert (arr["shape"], arr["dtype"], arr["sha256"]) == (want["shape"], want["dtype"], want["sha256"]), key
            assert arr["compressor"]["id"] == "blosc"
            if key in IMAGES:
                assert arr["chunks"] == [1, 84, 84, 3] and arr["max_abs_diff"] == 0


def test_zarr2_reads_jpeg2k_images(zarr2_env, jpeg2k_writer, tmp_path):
    if not zarr2_env.get("imagecodecs"):
        pytest.skip("imagecodecs does not install in the zarr 2 reader venv")
    episodes = make_episodes((6, 9, 4), seed=3)
    data = tmp_path / "episodes.npz"
    np.savez(data, **{f"{i}/{k}": v for i, ep in enumerate(episodes) for k, v in ep.items()})
    targets = [tmp_path / n for n in ("a.zarr", "b.zarr", "a.zarr.zip", "b.zarr.zip")]
    writer_script = tmp_path / "write_jpeg2k.py"
    writer_script.write_text(textwrap.dedent(f'''
        import json, sys
        sys.path.insert(0, {str(REPO)!r})
        import numpy as np
        from mirrorgen.io.zarr_store import ZarrEpisodeWriter, read_episode, store_summary
        npz = np.load({str(data)!r})
        n = {len(episodes)}
        episodes = [{{k.split("/", 1)[1]: npz[k] for k in npz.files if k.split("/")[0] == str(i)}} for i in range(n)]
        report = {{}}
        for target in {[str(t) for t in targets]!r}:
            with ZarrEpisodeWriter(target, image_codec="jpeg2k", attrs={{"codec": "jpeg2k"}}) as w:
                for i, ep in enumerate(episodes):
                    w.add_episode(ep, mirrored=bool(i % 2), source=f"demo_{{i // 2}}")
            back = read_episode(target, 1)
            report[target] = {{
                "max_abs_diff": int(np.abs(back["agentview_image"].astype(int) - episodes[1]["agentview_image"]).max()),
                "lowdim_exact": bool(np.array_equal(back["action"], episodes[1]["action"].astype(np.float32))),
                "compressor": store_summary(target)["arrays"]["agentview_image"]["compressor"],
            }}
        print(json.dumps(report))
    '''))
    written = json.loads(run([jpeg2k_writer["python"], writer_script], timeout=300, cwd=tmp_path).stdout)
    a, b, za, zb = targets
    for target in targets:
        rep = written[str(target)]
        assert rep["compressor"] == {"id": "imagecodecs_jpeg2k", "level": zarr_store.JPEG2K_LEVEL}
        assert rep["lowdim_exact"] and 0 < rep["max_abs_diff"] <= 12   # lossy, but close
    assert tree_bytes(a) == tree_bytes(b) and za.read_bytes() == zb.read_bytes()
    # Only keys every Jpeg2k.__init__ accepts (diffusion policy ships a 2022 copy of the class).
    assert zarray(a, "data/agentview_image")["compressor"] == {"id": "imagecodecs_jpeg2k", "level": 50}
    assert zarray(a, "data/agentview_image")["chunks"] == [1, 84, 84, 3]
    assert zarray(a, "data/action")["compressor"]["id"] == "blosc"
    if jpeg2k_writer["python"] != sys.executable:   # this venv lacks imagecodecs
        with pytest.raises(MirrorgenError, match="pip install imagecodecs"):
            read_episode(a, 0)

    refs = {}
    for key in IMAGES:
        refs[key] = str(tmp_path / f"{key}.npy")
        np.save(refs[key], np.concatenate([ep[key] for ep in episodes]))
    out = run_reader(zarr2_env, tmp_path, [a, za], reference=refs, register=True,
                     try_unregistered="agentview_image")
    # Without register_codecs() zarr 2 cannot even open the array: the docstring's recipe is needed.
    assert "imagecodecs_jpeg2k" in out["unregistered"], out["unregistered"]
    expected = expected_digest(episodes, {"codec": "jpeg2k"})
    for path in (a, za):
        got = out["stores"][str(path)]
        assert got["episode_ends"] == expected["episode_ends"] and got["memory_copy_equal"]
        for key, want in expected["arrays"].items():
            arr = got["arrays"][key]
            assert arr["shape"] == want["shape"] and arr["dtype"] == want["dtype"]
            if key in IMAGES:
                assert arr["compressor"]["id"] == "imagecodecs_jpeg2k" and arr["chunks"] == [1, 84, 84, 3]
                assert arr["max_abs_diff"] <= 12 and arr["mean_abs_diff"] < 3
            else:
                assert arr["sha256"] == want["sha256"]


@pytest.mark.sim
def test_zarr2_reads_the_store_mirror_writes(zarr2_env, stack_images, tmp_path):
    """The real reader on the real output: `mirrorgen mirror --zarr` read by zarr 2.x the way
    diffusion policy's ReplayBuffer reads it, episode by episode equal to the HDF5 files."""
    import h5py

    from mirrorgen.commands.twin import mirror_file

    twin, store = tmp_path / "twin.hdf5", tmp_path / "merged.zarr.zip"
    mirror_file(stack_images, twin, zarr_path=store, progress=False)
    got = run_reader(zarr2_env, tmp_path, [store])["stores"][str(store)]
    with h5py.File(stack_images, "r") as fs, h5py.File(twin, "r") as ft:
        names = list(fs["data"])
        assert got["sources"] == [n for n in names for _ in (0, 1)]
        assert got["mirrored"] == [False, True] * len(names)
        want_ends = np.cumsum([len(f["data"][n]["actions"]) for n in names for f in (fs, ft)]).tolist()
        assert got["episode_ends"] == want_ends
        for key, arr in got["arrays"].items():
            path = "actions" if key == "action" else f"obs/{key}"
            for e, (n, f) in enumerate((n, f) for n in names for f in (fs, ft)):
                x = f["data"][n][path][()]
                x = x if x.dtype == np.uint8 else x.astype(np.float32)
                assert arr["sha256"][e] == sha(x), (key, e)
        assert got["attrs"]["mirrorgen"]["source_file"] == stack_images.name


@pytest.mark.sim
def test_zarr2_reads_the_store_merge_writes(zarr2_env, stack_images, tmp_path):
    """`mirrorgen merge --zarr` (the command line, a directory store) read by zarr 2.x as
    ReplayBuffer reads it: one episode per demo of the merged HDF5 file, in its order, equal."""
    import h5py

    from mirrorgen.commands.twin import mirror_file

    twin, merged, store = tmp_path / "twin.hdf5", tmp_path / "merged.hdf5", tmp_path / "merged.zarr"
    mirror_file(stack_images, twin, progress=False)
    run([sys.executable, "-m", "mirrorgen", "merge", stack_images, twin, merged, "--zarr", store, "-q"])
    got = run_reader(zarr2_env, tmp_path, [store])["stores"][str(store)]
    with h5py.File(merged, "r") as fm:
        names = sorted(fm["data"], key=lambda n: int(n[5:]))
        demos = [fm["data"][n] for n in names]
        n = len(names) // 2
        assert got["mirrored"] == [False] * n + [True] * n
        assert got["sources"] == [g.attrs["mirrorgen_source_demo"] for g in demos]
        assert got["episode_ends"] == np.cumsum([g.attrs["num_samples"] for g in demos]).tolist()
        assert sorted(got["arrays"]) == sorted(["action", *demos[0]["obs"]])
        for key, arr in got["arrays"].items():
            path = "actions" if key == "action" else f"obs/{key}"
            for e, g in enumerate(demos):
                x = g[path][()]
                assert arr["sha256"][e] == sha(x if x.dtype == np.uint8 else x.astype(np.float32)), (key, e)
        assert got["memory_copy_equal"]
        assert got["attrs"]["mirrorgen"] == json.loads(fm["data"].attrs["mirrorgen"])
