"""robomimic's own ``playback_dataset.py --use-actions`` on the source, the twin and the KEPT file.

The script resets to each demo's ``model_file`` and ``states[0]``, plays ``actions`` open loop
and prints ``warning: playback diverged by ERR at step I`` whenever the simulator's state after
step I is not exactly (``np.equal``) ``states[I + 1]``. Run on a recorded Lift file (cube on
the table and grasped: contacts from the first step on):

- the source replays exactly: no warning;
- the KEPT file of ``mirrorgen validate --replay`` of its twin holds the replay's own states:
  no warning either;
- the twin holds the mirror image of the source's states, which a re-simulation of the
  mirrored scene does not reproduce to the last digit: warnings are counted and their errors
  printed (docs/commands.md, "Which file is dynamically exact", has the numbers), and they must be
  there, which shows the parser sees divergence when there is some.

robomimic is MimicGen's pin, the wheel in ``<repo>/../shared/vendor/`` (PyPI's 0.3.0 imports
``mujoco_py`` and cannot build a robosuite 1.4 environment). Its venv (``tests/venvs.py``,
cached) holds that wheel ``--no-deps``, the CPU torch and what the playback script imports
beyond the main venv (imageio, matplotlib), and sees the main venv's site-packages through a
``.pth`` line, so the playback runs on the very robosuite, MuJoCo, numpy and h5py builds that
recorded and replayed the files; ``tests/robomimic_playback.py`` runs the script there.
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import re
import statistics
import sys
import sysconfig
import tomllib
from pathlib import Path

import h5py
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from venvs import Unavailable, cached_env, env_python, pip, run  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
WHEEL = REPO.parent / "shared" / "vendor" / "robomimic-0.3.0-py3-none-any.whl"
RUNNER = Path(__file__).with_name("robomimic_playback.py")
#: torch pinned exactly: the CPU wheel on this machine's disk (a range would fetch a CUDA build).
#: robomimic's obs_utils imports torch; the playback script imports imageio, and matplotlib
#: through robomimic.utils.vis_utils. Everything else comes from the main venv.
PLAYBACK_REQS = ["torch==2.13.0", "imageio==2.38.2", "matplotlib==3.11.2"]
#: what must come from the main venv (the builds mirrorgen recorded and replayed with)
LAYERED = ("robosuite", "mujoco", "numpy", "h5py")
N_DEMOS = 3
_PROBE = """
import importlib, importlib.metadata as m, json, sys, sysconfig
mods = {n: importlib.import_module(n) for n in ("robomimic", "torch", "robosuite", "mujoco", "numpy", "h5py",
                                                "imageio", "matplotlib")}
own = sysconfig.get_paths()["purelib"]
print(json.dumps({"versions": {n: m.version(n) for n in mods},
                  "files": {n: mod.__file__ for n, mod in mods.items()},
                  "own_site": own,
                  "own_dists": sorted(d.metadata["Name"].lower() for d in m.distributions(path=[own]))}))
"""

DIVERGED = re.compile(r"^warning: playback diverged by (\S+) at step (\d+)$")
EPISODE = re.compile(r"^Playing back episode: (\S+)$")


def _fail_or_skip(msg: str):
    if os.environ.get("CI") == "true":
        pytest.fail(msg, pytrace=False)
    pytest.skip(msg)


def _sim_pin(name: str) -> str:
    sim = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]["sim"]
    return next(r.split("==")[1] for r in sim if r.startswith(f"{name}=="))


@pytest.fixture(scope="session")
def playback_env(tmp_path_factory):
    if not WHEEL.exists():
        _fail_or_skip(f"vendored robomimic wheel not found: {WHEEL} (shared/ beside the repo)")
    layer = Path(sysconfig.get_paths()["purelib"])
    layer_dists = sorted({(d.metadata["Name"].lower(), d.version)
                          for d in importlib.metadata.distributions(path=[str(layer)])})
    for name in ("robosuite", "mujoco"):
        want = _sim_pin(name)
        assert dict(layer_dists).get(name) == want, f"main venv has {name} {dict(layer_dists).get(name)}, sim extra pins {want}"

    def build(env_dir):
        py = env_python(env_dir)
        own = Path(run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
        # appended to sys.path after the venv's own site-packages; its .pth hooks (the editable
        # mirrorgen) are not run, so the playback venv sees installed distributions only
        (own / "mirrorgen-main-venv.pth").write_text(f"{layer}\n")
        constraints = env_dir / "main-venv-constraints.txt"
        constraints.write_text("".join(f"{n}=={v}\n" for n, v in layer_dists))
        for args in (["-c", constraints, *PLAYBACK_REQS], ["--no-deps", WHEEL]):
            proc = pip(env_dir, *args, check=False)
            if proc.returncode:
                raise Unavailable(f"pip install {' '.join(map(str, args))}: {proc.stderr.strip()[-800:]}")
        return json.loads(run([py, "-c", _PROBE], cwd=env_dir).stdout)

    key = [hashlib.sha256(WHEEL.read_bytes()).hexdigest(), PLAYBACK_REQS, str(layer), layer_dists]
    try:
        info = cached_env("robomimic-playback", key, build, tmp_path_factory)
    except Unavailable as exc:
        _fail_or_skip(f"pip cannot build the robomimic playback venv: {exc}")
    print(f"\nrobomimic playback venv: {'cached' if info['cached'] else 'built'}, "
          f"built in {info['install_seconds']} s: {info['versions']}")
    v, files = info["versions"], info["files"]
    assert v["robomimic"] == "0.3.0" and v["torch"] == "2.13.0+cpu", v
    assert v["robosuite"] == "1.4.1" and v["mujoco"] == _sim_pin("mujoco"), v
    for name in LAYERED:       # from the main venv, not shadowed by a copy of the playback venv's
        assert files[name].startswith(str(layer) + os.sep), (name, files[name])
        assert name not in info["own_dists"], (name, info["own_dists"])
    for name in ("robomimic", "torch"):
        assert files[name].startswith(info["own_site"] + os.sep), (name, files[name])
    return info


def parse_playback(stdout: str) -> dict[str, list[tuple[int, float]]]:
    """demo -> [(step, error)] of every divergence warning, in the order robomimic printed them.
    A line that mentions divergence but does not read as the script's warning is an error."""
    episodes: dict[str, list[tuple[int, float]]] = {}
    current = None
    for line in stdout.splitlines():
        line = line.strip()
        if m := EPISODE.match(line):
            current = episodes.setdefault(m.group(1), [])
        elif m := DIVERGED.match(line):
            assert current is not None, f"divergence before any episode: {line!r}"
            current.append((int(m.group(2)), float(m.group(1))))
        elif "diverged" in line:
            raise AssertionError(f"unparsed playback line: {line!r}")
    return episodes


def _demo_lengths(path: Path) -> dict[str, int]:
    with h5py.File(path, "r") as f:
        demos = sorted(f["data"], key=lambda n: int(n[5:]))[:N_DEMOS]
        return {n: len(f["data"][n]["actions"]) for n in demos}


def _playback(env: dict, path: Path, cwd: Path) -> dict:
    proc = run([env["python"], RUNNER, "--dataset", path, "--use-actions", "--n", N_DEMOS],
               timeout=600, check=False, cwd=cwd)
    assert proc.returncode == 0, f"playback of {path.name} failed ({proc.returncode}): {proc.stderr[-2000:]}"
    episodes = parse_playback(proc.stdout)
    lengths = _demo_lengths(path)
    # ran to completion: every demo started, in robomimic's order, and the script returned 0
    assert list(episodes) == list(lengths), (path.name, list(episodes), list(lengths))
    for demo, warns in episodes.items():
        steps = [s for s, _ in warns]
        assert steps == sorted(set(steps)) and all(0 <= s < lengths[demo] - 1 for s in steps), (demo, steps)
    return {"episodes": episodes, "lengths": lengths, "stderr": proc.stderr}


def _cli(*args):
    return run([sys.executable, "-m", "mirrorgen", *args], timeout=900)


@pytest.fixture(scope="module")
def files(lift_lowdim, tmp_path_factory):
    d = tmp_path_factory.mktemp("playback")
    out = {"source": lift_lowdim, "twin": d / "twin.hdf5", "kept": d / "kept.hdf5"}
    _cli("mirror", lift_lowdim, out["twin"], "-q")
    _cli("validate", "--replay", out["twin"], "-o", out["kept"], "--limit", N_DEMOS,
         "--report", d / "replay.json", "-q")
    assert json.loads((d / "replay.json").read_text())["kept"] == N_DEMOS
    return out


@pytest.fixture(scope="module")
def playbacks(playback_env, files, tmp_path_factory):
    cwd = tmp_path_factory.mktemp("playback_cwd")
    return {name: _playback(playback_env, path, cwd) for name, path in files.items()}


def _summary(result: dict) -> dict:
    errs = [e for warns in result["episodes"].values() for _, e in warns]
    checked = sum(n - 1 for n in result["lengths"].values())   # steps compared with states[i + 1]
    def median(errs):
        return statistics.median(errs) if errs else 0.0

    by_step = [dict(result["episodes"][d]) for d in result["lengths"]]
    early = [e.get(i, 0.0) for e in by_step for i in range(10)]             # before any grasp
    late = [e.get(i, 0.0) for e, n in zip(by_step, result["lengths"].values()) for i in range(n - 11, n - 1)]
    return {"warnings": len(errs), "steps_checked": checked,
            "warnings_per_step": round(len(errs) / checked, 3),
            "median_error": median(errs), "max_error": max(errs, default=0.0),
            "median_error_first_10_steps": median(early), "median_error_last_10_steps": median(late),
            "first_warning_step": {d: w[0][0] if w else None for d, w in result["episodes"].items()}}


@pytest.mark.sim
@pytest.mark.parametrize("name", ["source", "kept"])
def test_playback_reproduces_the_file_step_for_step(playbacks, name):
    s = _summary(playbacks[name])
    print(f"\nrobomimic playback --use-actions of the {name}: {s}")
    assert s["warnings"] == 0, f"{name}: {s}; first: {next(w for w in playbacks[name]['episodes'].values() if w)[:3]}"


@pytest.mark.sim
def test_twin_states_are_a_mirror_image_not_a_resimulation(playbacks):
    """Counted, not bounded; but robomimic must see the divergence (so the parser does too)."""
    s = _summary(playbacks["twin"])
    print(f"\nrobomimic playback --use-actions of the twin: {s}")
    episodes, lengths = playbacks["twin"]["episodes"], playbacks["twin"]["lengths"]
    for demo, warns in episodes.items():
        assert warns, f"twin {demo}: no divergence warning seen"
        assert all(e > 0 for _, e in warns), (demo, warns[:5])
        # a state that has left the recorded one does not come back to it bit for bit: the last
        # compared step diverges too, which shows robomimic played every action of the demo
        assert warns[-1][0] == lengths[demo] - 2, (demo, warns[-1], lengths[demo])


def test_parser_reads_robomimics_lines():
    out = ("Created environment with name Lift\nPlaying back episode: demo_0\n"
           "warning: playback diverged by 1.5e-06 at step 0\nwarning: playback diverged by 0.25 at step 7\n"
           "Playing back episode: demo_1\n")
    assert parse_playback(out) == {"demo_0": [(0, 1.5e-06), (7, 0.25)], "demo_1": []}
    with pytest.raises(AssertionError, match="unparsed"):
        parse_playback("Playing back episode: demo_0\nwarning: playback diverged by  at step x\n")
