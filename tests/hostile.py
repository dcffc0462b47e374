"""A corpus of hostile robomimic files, made from one valid small file.

``build_corpus(valid, out_dir)`` writes one malformed copy per :class:`Case`. Every case must
make ``mirrorgen mirror`` fail with one designed line (``error: <file>: demo <d>: key <k>: ...``)
that contains ``expect_words``; ``inspect_fails`` says whether ``mirrorgen inspect`` (which reads
the schema, not the values) must fail too — otherwise it may succeed, but never crash.

The valid file is expected to look like the test fixtures: ``data/demo_0..demo_4`` of a
robosuite Lift recording (low-dim obs, states, model_file, OSC_POSE actions).
"""
from __future__ import annotations

import json
import os
import random
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import h5py
import numpy as np


@dataclass
class Case:
    name: str
    path: Path
    expect_words: list[str] = field(default_factory=list)
    inspect_fails: bool = False   # inspect must fail too (structural damage)
    may_succeed: bool = False     # odd but usable: mirror may succeed, then with a complete output


# -- helpers on an open h5py file -----------------------------------------------------------------

def _replace(f: h5py.File, path: str, data=None, **kw) -> None:
    del f[path]
    if data is None:
        f.create_dataset(path, **kw)
    else:
        f.create_dataset(path, data=data, **kw)


def _env(f: h5py.File, fn: Callable[[dict], object]) -> None:
    args = json.loads(f["data"].attrs["env_args"])
    new = fn(args)
    f["data"].attrs["env_args"] = json.dumps(args if new is None else new)


def _T(f: h5py.File, demo: str = "demo_0") -> int:
    return int(f[f"data/{demo}/actions"].shape[0])


BILLION_LAUGHS = """<?xml version="1.0"?>
<!DOCTYPE lolz [
 <!ENTITY lol "lol">
 <!ENTITY lol1 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
 <!ENTITY lol2 "&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;">
 <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
 <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
 <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
 <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
 <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
 <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
 <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
]>
<mujoco model="&lol9;"><worldbody/></mujoco>
"""

EXTERNAL_ENTITY = """<?xml version="1.0"?>
<!DOCTYPE mujoco [ <!ENTITY x SYSTEM "file:///etc/passwd"> ]>
<mujoco model="&x;"><worldbody/></mujoco>
"""


def _set_model(demo: str, xml) -> Callable[[h5py.File], None]:
    def mutate(f):
        f[f"data/{demo}"].attrs["model_file"] = xml
    return mutate


def _external_link(target_dir: Path) -> Callable[[h5py.File], None]:
    def mutate(f):
        other = target_dir / "elsewhere.hdf5"
        with h5py.File(other, "w") as o:
            o.create_dataset("x", data=np.zeros((_T(f), 7)))
        del f["data/demo_0/obs/robot0_joint_pos"]
        f["data/demo_0/obs/robot0_joint_pos"] = h5py.ExternalLink(str(other), "/x")
    return mutate


def _rename(old: str, new: str) -> Callable[[h5py.File], None]:
    return lambda f: f.move(f"data/{old}", f"data/{new}")


# name -> (mutation, expected words in the mirror error, inspect must fail)
# A mutation is ("raw", fn(path)) or ("h5", fn(h5py.File)).
def _mutations(out_dir: Path) -> dict[str, tuple[str, Callable, list[str], bool]]:
    rng = random.Random(1234)

    def cut(n):  # keep the first n bytes (negative: drop the last -n)
        def m(p: Path):
            raw = p.read_bytes()
            p.write_bytes(raw[:n])
        return m

    def random_bytes(p: Path):
        p.write_bytes(bytes(rng.randrange(256) for _ in range(4096)))

    def signature_then_garbage(p: Path):
        p.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(rng.randrange(256) for _ in range(4096)))

    def empty_hdf5(p: Path):
        with h5py.File(p, "w"):
            pass

    def data_is_dataset(p: Path):
        with h5py.File(p, "w") as f:
            f.create_dataset("data", data=np.zeros(3))

    M: dict[str, tuple[str, Callable, list[str], bool]] = {
        # -- not an HDF5 file / damaged container
        "zero_length": ("raw", lambda p: p.write_bytes(b""), ["not an HDF5 file"], True),
        "random_bytes": ("raw", random_bytes, ["not an HDF5 file"], True),
        "signature_then_garbage": ("raw", signature_then_garbage, [], True),
        "truncated_8": ("raw", cut(8), [], True),
        "truncated_2k": ("raw", cut(2048), ["truncated or corrupt"], True),
        "truncated_third": ("raw", lambda p: cut(p.stat().st_size // 3)(p), ["truncated or corrupt"], True),
        "truncated_last_byte": ("raw", cut(-1), ["truncated or corrupt"], True),
        "hdf5_without_data": ("raw", empty_hdf5, ["no 'data' group"], True),
        "data_is_a_dataset": ("raw", data_is_dataset, ["no 'data' group"], True),
        # -- groups, demos, names
        "no_demos": ("h5", lambda f: [f["data"].__delitem__(d) for d in list(f["data"])], ["no demo_"], True),
        "demo_x": ("h5", _rename("demo_2", "demo_x"), ["data/demo_x"], False),
        "duplicate_demo_index": ("h5", lambda f: f.copy("data/demo_1", "data/demo_01"), ["demo_01", "demo_1"], True),
        "empty_demo_group": ("h5", lambda f: [f["data/demo_0"].__delitem__(k) for k in list(f["data/demo_0"])],
                             ["demo demo_0"], True),
        "no_obs": ("h5", lambda f: f["data/demo_1"].__delitem__("obs"), ["demo demo_1", "obs"], False),
        "no_env_args": ("h5", lambda f: f["data"].attrs.__delitem__("env_args"), ["env_args", "missing"], True),
        "no_model_file": ("h5", lambda f: f["data/demo_1"].attrs.__delitem__("model_file"),
                          ["demo demo_1", "model_file"], False),
        "no_num_samples": ("h5", lambda f: f["data/demo_3"].attrs.__delitem__("num_samples"),
                           ["demo demo_3", "num_samples"], False),
        "num_samples_not_a_number": ("h5", lambda f: f["data/demo_2"].attrs.__setitem__("num_samples", "many"),
                                     ["demo demo_2", "num_samples"], True),
        # -- dtypes
        "actions_strings": ("h5", lambda f: _replace(f, "data/demo_0/actions", np.full((_T(f), 7), b"1.0")),
                            ["demo demo_0", "actions", "dtype"], False),
        "eef_pos_vlen_strings": ("h5", lambda f: _replace(
            f, "data/demo_1/obs/robot0_eef_pos", np.array(["x"] * _T(f, "demo_1"), dtype=object),
            dtype=h5py.string_dtype()), ["demo demo_1", "obs/robot0_eef_pos", "dtype"], False),
        "joint_pos_vlen_floats": ("h5", lambda f: _vlen(f, "data/demo_0/obs/robot0_joint_pos"),
                                  ["demo demo_0", "obs/robot0_joint_pos", "dtype"], False),
        "actions_complex": ("h5", lambda f: _replace(f, "data/demo_2/actions",
                                                     f["data/demo_2/actions"][()].astype(np.complex128)),
                            ["demo demo_2", "actions", "dtype"], False),
        "gripper_bool": ("h5", lambda f: _replace(f, "data/demo_0/obs/robot0_gripper_qpos",
                                                  f["data/demo_0/obs/robot0_gripper_qpos"][()] > 0),
                         ["demo demo_0", "obs/robot0_gripper_qpos", "boolean"], False),
        "states_compound": ("h5", lambda f: _replace(
            f, "data/demo_0/states", np.zeros(_T(f), dtype=[("a", "f8"), ("b", "i4")])),
            ["demo demo_0", "states", "dtype"], False),
        # -- shapes
        "eef_pos_T_by_2": ("h5", lambda f: _replace(f, "data/demo_0/obs/robot0_eef_pos",
                                                    f["data/demo_0/obs/robot0_eef_pos"][:, :2]),
                           ["demo demo_0", "obs/robot0_eef_pos", "shape"], False),
        "actions_1d": ("h5", lambda f: _replace(f, "data/demo_1/actions", f["data/demo_1/actions"][:, 0]),
                       ["demo demo_1", "actions", "shape"], False),
        "actions_scalar": ("h5", lambda f: _replace(f, "data/demo_1/actions", np.float64(1.0)),
                           ["demo demo_1", "actions"], False),
        "image_wrong_rank": ("h5", lambda f: [f.create_dataset(f"data/{d}/obs/agentview_image",
                                                               data=np.zeros((_T(f, d), 84), np.uint8))
                                              for d in f["data"]],
                             ["demo demo_0", "obs/agentview_image", "shape"], False),
        "states_too_narrow": ("h5", lambda f: _replace(f, "data/demo_0/states", f["data/demo_0/states"][:, :5]),
                              ["demo demo_0", "states"], False),
        # -- lengths
        "obs_shorter_than_actions": ("h5", lambda f: _replace(f, "data/demo_3/next_obs/robot0_joint_pos",
                                                              f["data/demo_3/next_obs/robot0_joint_pos"][:-1]),
                                     ["demo demo_3", "next_obs/robot0_joint_pos", "rows"], False),
        "states_longer_than_actions": ("h5", lambda f: _replace(f, "data/demo_1/states", np.concatenate(
            [f["data/demo_1/states"][()]] * 2)), ["demo demo_1", "states", "rows"], False),
        "num_samples_disagrees": ("h5", lambda f: f["data/demo_4"].attrs.__setitem__("num_samples", _T(f, "demo_4") + 1),
                                  ["demo demo_4", "num_samples"], False),
        "num_samples_10e12": ("h5", lambda f: f["data/demo_0"].attrs.__setitem__("num_samples", 10 ** 12),
                              ["demo demo_0", "num_samples"], False),
        # -- values
        "nan_states": ("h5", lambda f: f["data/demo_2/states"].__setitem__((3, 4), np.nan),
                       ["demo demo_2", "states", "NaN"], False),
        "neg_inf_object": ("h5", lambda f: f["data/demo_1/next_obs/object"].__setitem__((0, 1), -np.inf),
                           ["demo demo_1", "next_obs/object", "non-finite"], False),
        "nan_rewards": ("h5", lambda f: f["data/demo_4/rewards"].__setitem__(2, np.nan),
                        ["demo demo_4", "rewards", "NaN"], False),
        "zero_quaternion": ("h5", lambda f: f["data/demo_3/next_obs/robot0_eef_quat"].__setitem__(7, [0, 0, 0, 0]),
                            ["demo demo_3", "next_obs/robot0_eef_quat", "norm"], False),
        # -- env_args
        "env_args_json_list": ("h5", lambda f: f["data"].attrs.__setitem__("env_args", "[1, 2, 3]"),
                               ["env_args"], True),
        "env_args_not_utf8": ("h5", lambda f: f["data"].attrs.__setitem__("env_args", np.void(b"\xff\xfe{")),
                              ["env_args"], True),
        "env_args_number": ("h5", lambda f: f["data"].attrs.__setitem__("env_args", 42), ["env_args"], True),
        "unknown_env_name": ("h5", lambda f: _env(f, lambda a: a.__setitem__("env_name", "Teleport")),
                             ["Teleport"], False),
        "unknown_controller": ("h5", lambda f: _env(f, lambda a: a["env_kwargs"]["controller_configs"].__setitem__(
            "type", "IK_POSE")), ["env_args", "IK_POSE", "not supported"], False),
        "bimanual": ("h5", lambda f: _env(f, lambda a: a["env_kwargs"].__setitem__("env_configuration", "bimanual")),
                     ["env_args", "multi-arm"], False),
        "env_kwargs_list": ("h5", lambda f: _env(f, lambda a: a.__setitem__("env_kwargs", [1, 2])),
                            ["env_args", "env_kwargs"], False),
        "output_max_text": ("h5", lambda f: _env(f, lambda a: a["env_kwargs"]["controller_configs"].__setitem__(
            "output_max", "big")), ["env_args", "output_max"], False),
        "robots_number": ("h5", lambda f: _env(f, lambda a: a["env_kwargs"].__setitem__("robots", 7)),
                          ["env_args", "robots"], False),
        # -- model_file
        "model_file_not_xml": ("h5", _set_model("demo_0", "this is <not xml"), ["demo demo_0", "model_file"], False),
        "model_file_not_mjcf": ("h5", _set_model("demo_0", "<robot><link/></robot>"),
                                ["demo demo_0", "model_file"], False),
        "model_file_number": ("h5", _set_model("demo_1", 3.5), ["demo demo_1", "model_file"], False),
        "billion_laughs": ("h5", _set_model("demo_0", BILLION_LAUGHS), ["demo demo_0", "model_file"], False),
        "external_entity": ("h5", _set_model("demo_0", EXTERNAL_ENTITY), ["demo demo_0", "model_file"], False),
        # -- absurd sizes
        "huge_declared_width": ("h5", lambda f: _replace(
            f, "data/demo_0/obs/robot0_joint_vel", shape=(_T(f), 10 ** 9), dtype="f8", chunks=(1, 1024),
            maxshape=(None, None)), ["demo demo_0", "obs/robot0_joint_vel"], False),
        "huge_declared_actions": ("h5", lambda f: _replace(
            f, "data/demo_1/actions", shape=(10 ** 12, 7), dtype="f8", chunks=(1024, 7), maxshape=(None, 7)),
            ["demo demo_1"], False),
        # -- links
        "dangling_soft_link": ("h5", lambda f: (f["data/demo_1/obs"].__delitem__("robot0_eef_pos"),
                                                f["data/demo_1/obs"].__setitem__("robot0_eef_pos",
                                                                                 h5py.SoftLink("/nowhere/x"))),
                               ["demo demo_1", "obs/robot0_eef_pos", "link"], False),
        "external_link": ("h5", _external_link(out_dir), ["demo demo_0", "obs/robot0_joint_pos", "link"], False),
    }
    return M


#: robomimic's loader needs num_samples, but mirrorgen documents the fallback to len(actions)
#: odd but usable; an env name no table knows is one: the layouts come from model_file + states
MAY_SUCCEED = {"no_num_samples", "unknown_env_name"}


def _vlen(f: h5py.File, path: str) -> None:
    old = f[path][()]
    del f[path]
    ds = f.create_dataset(path, (len(old),), dtype=h5py.vlen_dtype(np.float64))
    for i, row in enumerate(old):
        ds[i] = row


def build_corpus(valid_path: str | os.PathLike, out_dir: str | os.PathLike) -> list[Case]:
    """Write every hostile case into ``out_dir`` (one file each) and describe them."""
    valid_path, out_dir = Path(valid_path), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = []
    for name, (kind, mutate, words, inspect_fails) in _mutations(out_dir).items():
        path = out_dir / f"{name}.hdf5"
        shutil.copy(valid_path, path)
        if kind == "raw":
            mutate(path)
        else:
            with h5py.File(path, "r+") as f:
                mutate(f)
        cases.append(Case(name, path, list(words), inspect_fails, may_succeed=name in MAY_SUCCEED))
    return cases


def case_names() -> list[str]:
    """The corpus' case names (for test parametrization; nothing is written)."""
    return list(_mutations(Path(os.devnull)))


if __name__ == "__main__":  # python tests/hostile.py VALID.hdf5 OUT_DIR
    import sys

    for c in build_corpus(sys.argv[1], sys.argv[2]):
        print(c.name, c.path)
