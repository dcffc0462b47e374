"""`mirrorgen merge`: originals + twins in one robomimic file."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from mirrorgen.errors import MirrorgenError, UsageError
from mirrorgen.commands.merge import FilterKey, MergeOptions, _first_difference, merge_files, parse_filter_key
from mirrorgen.commands.twin import mirror_file
from mirrorgen.io.content_digest import file_content_digest
from mirrorgen.io.hdf5 import file_digest

sim = pytest.mark.sim


# ---------------------------------------------------------------------------------------------
# helpers and fixtures
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pairs(twins, tmp_path_factory):
    """fixture name -> (source, twin, merged): the session's shared twin, merged once per module."""
    cache: dict[str, tuple[Path, Path, Path]] = {}

    def get(name: str):
        if name not in cache:
            src, twin = twins.twin(name)
            merged = tmp_path_factory.mktemp(f"merge_{name}") / "merged.hdf5"
            merge_files(src, twin, merged, progress=False)
            cache[name] = (src, twin, merged)
        return cache[name]

    return get


def _names(f) -> list[str]:
    return sorted(f["data"].keys(), key=lambda n: int(n[5:]))


def _mask(f, key) -> list[str]:
    """Read a filter key the way robomimic's SequenceDataset.load_demo_info does."""
    demos = [elem.decode("utf-8") for elem in np.array(f["mask/{}".format(key)][:])]
    inds = np.argsort([int(elem[5:]) for elem in demos])
    return [demos[i] for i in inds]


def _attrs(obj) -> dict:
    return {k: (v.tobytes() if isinstance(v, np.ndarray) else v) for k, v in obj.attrs.items()}


def _assert_same_group(a: h5py.Group, b: h5py.Group, skip_attrs=()) -> None:
    """Same tree, datasets equal byte for byte with the same creation properties."""
    assert list(a.keys()) == list(b.keys()), a.name
    assert {k: v for k, v in _attrs(a).items() if k not in skip_attrs} == \
        {k: v for k, v in _attrs(b).items() if k not in skip_attrs}, a.name
    for key, x in a.items():
        y = b[key]
        if isinstance(x, h5py.Group):
            _assert_same_group(x, y)
            continue
        assert (x.shape, x.dtype, x.chunks, x.compression, x.compression_opts, x.shuffle) == \
            (y.shape, y.dtype, y.chunks, y.compression, y.compression_opts, y.shuffle), x.name
        assert x[()].tobytes() == y[()].tobytes(), x.name
        assert _attrs(x) == _attrs(y), x.name


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mirrorgen", "merge", *map(str, args)], capture_output=True,
                          text=True, timeout=300)


def _renamed_copy(src: Path, dst: Path, mapping: dict[str, str]) -> None:
    """A copy of ``src`` with demos renamed (masks follow)."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for old, new in mapping.items():
            f["data"].move(old, f"tmp_{new}")
        for new in mapping.values():
            f["data"].move(f"tmp_{new}", new)
        for key in list(f["mask"]):
            names = [mapping[n.decode()].encode() for n in f["mask"][key][()]]
            del f["mask"][key]
            f["mask"][key] = np.array(names, dtype="S16")


# ---------------------------------------------------------------------------------------------
# no simulator
# ---------------------------------------------------------------------------------------------

def test_parse_filter_key():
    assert parse_filter_key("few=10,5") == FilterKey("few", 10, 5)
    assert parse_filter_key("only_twins=0,3") == FilterKey("only_twins", 0, 3)
    for bad in ("few", "few=10", "few=a,b", "=1,2", "a/b=1,1", "x=-1,2", "x=0,0", "x=1,2,3"):
        with pytest.raises(UsageError):
            parse_filter_key(bad)


def test_first_difference():
    a = {"env_name": "Lift", "env_kwargs": {"robots": ["Panda"], "x": 1}}
    assert _first_difference(a, json.loads(json.dumps(a))) is None
    assert _first_difference(a, {**a, "env_kwargs": {"robots": ["Sawyer"], "x": 1}}) == "env_kwargs.robots[0]"
    assert _first_difference(a, {**a, "type": 1}) == "type"


# ---------------------------------------------------------------------------------------------
# structure and values
# ---------------------------------------------------------------------------------------------

@sim
@pytest.mark.parametrize("name", ["lift_lowdim", "stack_images"])
def test_merged_demos_equal_their_inputs(pairs, name):
    src, twin, merged = pairs(name)
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft, h5py.File(merged, "r") as fm:
        names = _names(fs)
        n = len(names)
        assert list(fm["data"].keys()) == [f"demo_{i}" for i in range(2 * n)]
        assert sorted(fm.keys()) == ["data", "mask"]
        assert _attrs(fm) == _attrs(fs)
        for i, old in enumerate(names):
            for f_in, new, origin in ((fs, f"demo_{i}", "original"), (ft, f"demo_{n + i}", "mirrored")):
                g = fm["data"][new]
                assert g.attrs["mirrorgen_origin"] == origin
                assert g.attrs["mirrorgen_source_demo"] == old
                _assert_same_group(f_in["data"][old], g, skip_attrs=("mirrorgen_origin", "mirrorgen_source_demo"))
        data = fm["data"].attrs
        assert int(data["total"]) == sum(int(fm["data"][d].attrs["num_samples"]) for d in fm["data"])
        assert int(data["total"]) == int(fs["data"].attrs["total"]) + int(ft["data"].attrs["total"])
        assert data["env_args"] == fs["data"].attrs["env_args"]
        for k, v in fs["data"].attrs.items():  # SOURCE's other data attrs are kept
            if k not in ("total", "mirrorgen"):
                assert data[k] == v, k
        if name == "stack_images":
            assert fm["data/demo_0/obs/agentview_image"].dtype == np.uint8


@sim
def test_renumbering_is_contiguous_in_integer_order(lift_lowdim, tmp_path):
    # lexicographic order would put demo_10 and demo_20 before demo_3
    mapping = {"demo_0": "demo_3", "demo_1": "demo_20", "demo_2": "demo_1", "demo_3": "demo_10", "demo_4": "demo_4"}
    src = tmp_path / "renamed.hdf5"
    _renamed_copy(lift_lowdim, src, mapping)
    twin, merged = tmp_path / "twin.hdf5", tmp_path / "merged.hdf5"
    mirror_file(src, twin, progress=False)
    summary = merge_files(src, twin, merged, progress=False)
    assert summary["originals"] == summary["mirrored"] == 5
    order = ["demo_1", "demo_3", "demo_4", "demo_10", "demo_20"]
    with h5py.File(src, "r") as fs, h5py.File(merged, "r") as fm:
        assert [fm["data"][f"demo_{i}"].attrs["mirrorgen_source_demo"] for i in range(10)] == order + order
        assert [fm["data"][f"demo_{i}"].attrs["mirrorgen_origin"] for i in range(10)] == \
            ["original"] * 5 + ["mirrored"] * 5
        for i, old in enumerate(order):
            np.testing.assert_array_equal(fm["data"][f"demo_{i}/actions"][()], fs["data"][old]["actions"][()])
        # masks are renamed too: valid listed some of the old names
        valid_old = sorted(_mask(fs, "valid"), key=order.index)
        assert _mask(fm, "valid") == [f"demo_{order.index(o)}" for o in valid_old] + \
            [f"demo_{5 + order.index(o)}" for o in valid_old]


# ---------------------------------------------------------------------------------------------
# masks and filter keys
# ---------------------------------------------------------------------------------------------

@sim
def test_masks_carry_over_for_both_halves(pairs):
    src, _, merged = pairs("lift_lowdim")
    with h5py.File(src, "r") as fs, h5py.File(merged, "r") as fm:
        n = len(fs["data"])
        assert set(fm["mask"]) == set(fs["mask"]) | {"original", "mirrored"}
        for key in fs["mask"]:
            old = _mask(fs, key)
            idx = [int(o[5:]) for o in old]  # lift's demos are demo_0..demo_{n-1}: same index
            assert _mask(fm, key) == [f"demo_{i}" for i in idx] + [f"demo_{n + i}" for i in idx]
            assert fm["mask"][key].dtype.kind == "S"
        train, valid = set(_mask(fm, "train")), set(_mask(fm, "valid"))
        assert not train & valid and len(train | valid) == 2 * n
        # robomimic-style reading of the half masks
        originals = _mask(fm, "original")
        assert originals == [f"demo_{i}" for i in range(n)]
        assert [fm["data"][d].attrs["mirrorgen_origin"] for d in originals] == ["original"] * n
        assert sum(int(fm["data"][d].attrs["num_samples"]) for d in originals) == int(fs["data"].attrs["total"])
        mirrored = _mask(fm, "mirrored")
        assert mirrored == [f"demo_{i}" for i in range(n, 2 * n)]
        assert all(fm["data"][d].attrs["mirrorgen_origin"] == "mirrored" for d in mirrored)


@sim
def test_filter_keys(pairs, tmp_path):
    src, twin, _ = pairs("lift_lowdim")
    out = tmp_path / "m.hdf5"
    opts = MergeOptions(filter_keys=(FilterKey("few", 3, 1), FilterKey("twins2", 0, 2)))
    summary = merge_files(src, twin, out, opts, progress=False)
    assert summary["masks"]["few"] == 4 and summary["masks"]["twins2"] == 2
    with h5py.File(out, "r") as fm:
        assert _mask(fm, "few") == ["demo_0", "demo_1", "demo_2", "demo_5"]
        assert _mask(fm, "twins2") == ["demo_5", "demo_6"]
        prov = json.loads(fm["data"].attrs["mirrorgen"])
        assert prov["filter_keys"] == {"few": {"originals": 3, "mirrored": 1},
                                       "twins2": {"originals": 0, "mirrored": 2}}
    for bad in (FilterKey("big", 6, 0), FilterKey("train", 1, 1), FilterKey("original", 1, 1)):
        with pytest.raises(UsageError):
            merge_files(src, twin, tmp_path / "x.hdf5", MergeOptions(filter_keys=(bad,)), progress=False)
    assert not (tmp_path / "x.hdf5").exists()


@sim
def test_provenance(pairs):
    src, twin, merged = pairs("lift_lowdim")
    with h5py.File(twin, "r") as ft, h5py.File(merged, "r") as fm:
        prov = json.loads(fm["data"].attrs["mirrorgen"])
        assert prov["kind"] == "merge"
        assert prov["inputs"] == {"source": {"file": src.name, "digest": file_content_digest(src), "digest_checked": True},
                                  "twin": {"file": twin.name}}
        assert prov["twin_mirrorgen"] == json.loads(ft["data"].attrs["mirrorgen"])
        assert prov["masks"] == sorted(["train", "valid", "original", "mirrored"])
        assert "source_digest" not in prov  # a merged file must not pass for a twin


# ---------------------------------------------------------------------------------------------
# is TWIN the twin of SOURCE?
# ---------------------------------------------------------------------------------------------

def _mutated_twin(twin: Path, dst: Path, fn) -> Path:
    shutil.copy(twin, dst)
    with h5py.File(dst, "r+") as f:
        fn(f)
    return dst


def _set_env_arg(f):
    args = json.loads(f["data"].attrs["env_args"])
    args["env_kwargs"]["control_freq"] = 10
    f["data"].attrs["env_args"] = json.dumps(args)


@sim
def test_twin_check_errors(pairs, tmp_path):
    src, twin, merged = pairs("lift_lowdim")
    _, stack_twin, _ = pairs("stack_images")
    out = tmp_path / "out.hdf5"

    def error(s, t, **kw) -> str:
        with pytest.raises(MirrorgenError) as exc:
            merge_files(s, t, out, MergeOptions(**kw), progress=False)
        assert not out.exists()
        assert "\n" not in exc.value.one_line()
        return exc.value.one_line()

    msg = error(src, stack_twin)  # a twin of another file
    assert "is not a twin of" in msg and "stack_images.hdf5" in msg and "--no-check" in msg
    msg = error(src, stack_twin, check_digest=False)  # the structure is still checked
    assert "demos differ" in msg
    assert "not a mirrorgen twin" in error(src, src)
    assert "swapped" in error(twin, src)  # SOURCE has a twin's provenance, TWIN has none
    assert "merged file" in error(src, merged)
    cases = {
        "num_samples": (lambda f: f["data/demo_1"].attrs.__setitem__("num_samples", 3), ["demo demo_1", "samples"]),
        "missing_key": (lambda f: f["data/demo_2/obs"].__delitem__("robot0_joint_vel"),
                        ["demo demo_2", "obs/robot0_joint_vel", "missing in the twin"]),
        "env_args": (_set_env_arg, ["env_args", "env_kwargs.control_freq"]),
        "missing_demo": (lambda f: f["data"].__delitem__("demo_4"), ["demo_4", "not in the twin"]),
    }
    for case, (fn, words) in cases.items():
        bad = _mutated_twin(twin, tmp_path / f"{case}.hdf5", fn)
        msg = error(src, bad)
        for w in words:
            assert w in msg, (case, msg)
    # SOURCE already has a mask merge writes itself
    src2 = tmp_path / "src_with_original.hdf5"
    shutil.copy(src, src2)
    with h5py.File(src2, "r+") as f:
        f["mask/original"] = np.array([b"demo_0"])
    assert "mask/original" in error(src2, twin, check_digest=False)


@sim
def test_inputs_are_never_written(pairs, tmp_path):
    src, twin, _ = pairs("lift_lowdim")
    before = file_digest(src), file_digest(twin)
    for target in (src, twin):
        with pytest.raises(MirrorgenError, match="never writes to its inputs"):
            merge_files(src, twin, target, MergeOptions(overwrite=True), progress=False)
    with pytest.raises(MirrorgenError, match="never writes to its inputs"):
        merge_files(src, twin, tmp_path / "m.hdf5", MergeOptions(overwrite=True), zarr_path=src, progress=False)
    merge_files(src, twin, tmp_path / "m.hdf5", progress=False)
    assert (file_digest(src), file_digest(twin)) == before


# ---------------------------------------------------------------------------------------------
# zarr
# ---------------------------------------------------------------------------------------------

@sim
def test_zarr_from_the_merged_file(pairs, tmp_path):
    from mirrorgen.io.zarr_store import read_episode, store_summary

    src, twin, _ = pairs("stack_images")
    out, store = tmp_path / "m.hdf5", tmp_path / "m.zarr"
    merge_files(src, twin, out, zarr_path=store, progress=False)
    s = store_summary(store)
    with h5py.File(out, "r") as fm:
        n2 = len(fm["data"])
        assert s["n_episodes"] == n2 and s["n_mirrored"] == n2 // 2
        assert s["attrs"] == json.loads(fm["data"].attrs["mirrorgen"])
        import zarr

        root = zarr.open_group(str(store), mode="r", zarr_format=2)
        assert root["meta/episode_mirrored"][:].tolist() == [False] * (n2 // 2) + [True] * (n2 // 2)
        assert [str(x) for x in root["meta/episode_source"][:]] == \
            [fm["data"][f"demo_{i}"].attrs["mirrorgen_source_demo"] for i in range(n2)]
        for i in (0, n2 - 1):
            ep, g = read_episode(store, i), fm["data"][f"demo_{i}"]
            np.testing.assert_array_equal(ep["agentview_image"], g["obs/agentview_image"][()])
            np.testing.assert_array_equal(ep["action"], g["actions"][()].astype(np.float32))
            assert set(ep) == {"action", *g["obs"].keys()}


# ---------------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------------

@sim
def test_cli_exit_codes(pairs, tmp_path):
    src, twin, _ = pairs("lift_lowdim")
    _, stack_twin, _ = pairs("stack_images")
    out = tmp_path / "out.hdf5"

    r = _run_cli(src, twin, out, "--json", "--filter-key", "few=2,2")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["demos"] == 10 and summary["masks"]["few"] == 4 and out.exists()
    with h5py.File(out, "r") as f:
        assert _mask(f, "few") == ["demo_0", "demo_1", "demo_5", "demo_6"]

    r = _run_cli(src, stack_twin, tmp_path / "bad.hdf5")  # bad data
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "not a twin of" in lines[0]
    assert "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.hdf5"]  # no output, no temporaries

    r = _run_cli(src, twin, out)  # exists, no --overwrite
    assert r.returncode == 1 and "already exists" in r.stderr
    assert _run_cli(src, twin, out, "--overwrite", "-q").returncode == 0

    for usage in ([src, twin], [src, twin, tmp_path / "u.hdf5", "--filter-key", "few"],
                  [src, twin, tmp_path / "u.hdf5", "--filter-key", "few=99,1"], [src, twin, out, "--bogus"]):
        r = _run_cli(*usage)
        assert r.returncode == 2, (usage, r.stderr)
    assert not (tmp_path / "u.hdf5").exists()


def test_cli_help_documents_subsets():
    r = subprocess.run([sys.executable, "-m", "mirrorgen", "merge", "--help"], capture_output=True, text=True)
    assert r.returncode == 0
    for word in ("original", "mirrored", "--filter-key", "N originals + K twins", "hdf5_filter_key"):
        assert word in r.stdout


@sim
def test_recentred_twin_merges_with_the_originals_recentred_keys(stack_lowdim, tmp_path):
    """A ``--recentre`` twin merges: the originals get the re-centred keys, equal to what ``mirror --zarr`` computes from the originals' own poses, so every merged demo
    has the same keys, as robomimic requires. (The store holds float32: compared to 1e-6.)"""
    from mirrorgen.commands.twin import MirrorOptions
    from mirrorgen.io.zarr_store import read_episode

    twin, store, merged = tmp_path / "twin.hdf5", tmp_path / "m.zarr", tmp_path / "merged.hdf5"
    mirror_file(stack_lowdim, twin, MirrorOptions(recentre=True), zarr_path=store, progress=False)
    merge_files(stack_lowdim, twin, merged, progress=False)
    with h5py.File(merged, "r") as f, h5py.File(stack_lowdim, "r") as fs, h5py.File(twin, "r") as ft:
        names = _names(fs)
        n = len(names)
        layouts = {tuple(sorted(p for p, _ in _walk(f["data"][d]))) for d in f["data"]}
        assert len(layouts) == 1  # one key set for every demo
        worst = 0.0
        for i, name in enumerate(names[:5]):
            ep = read_episode(store, 2 * i)  # originals are the even episodes
            g = f["data"][f"demo_{i}"]
            for path, zkey in (("obs/robot0_eef_pose_recentred", "robot0_eef_pose_recentred"),
                               ("actions_recentred_delta", "action_recentred_delta"),
                               ("actions_recentred_relative", "action_recentred_relative")):
                worst = max(worst, float(np.abs(g[path][()] - ep[zkey]).max()))
            t = f["data"][f"demo_{n + i}"]
            np.testing.assert_array_equal(t["actions_recentred_delta"][()],
                                          ft["data"][name]["actions_recentred_delta"][()])
        assert worst < 1e-6, worst


def _walk(grp, prefix=""):
    for k, v in grp.items():
        if isinstance(v, h5py.Group):
            yield from _walk(v, prefix + k + "/")
        else:
            yield prefix + k, v
