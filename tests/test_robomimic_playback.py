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

import json
import re
import statistics
import sys
from pathlib import Path

import h5py
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from venvs import run  # noqa: E402

RUNNER = Path(__file__).with_name("robomimic_playback.py")
N_DEMOS = 3

DIVERGED = re.compile(r"^warning: playback diverged by (\S+) at step (\d+)$")
EPISODE = re.compile(r"^Playing back episode: (\S+)$")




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
