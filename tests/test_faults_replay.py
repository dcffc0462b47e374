"""Faults during `validate --replay`: SIGKILL at random moments, --resume, a simulation that breaks.

What these tests check (the style and helpers follow ``tests/test_faults.py``):

* after a SIGKILL at any moment (interpreter and robosuite start-up, env build, replay, writing
  KEPT and the report) the KEPT and report paths hold nothing or a complete result, equal to an
  uninterrupted run's; everything else left beside them is hidden and belongs to the run (the
  atomic writer's ``.<name>.mirrorgen-tmp-<pid>-*`` temporaries, removed by the next run, and the
  ``.<name>.mirrorgen-checkpoint`` directory, removed by the run that completes); the input is
  never modified;
* ``--resume`` replays only the demos an interrupted run had not finished, and gives the same
  KEPT (every array byte for byte, every attribute) and the same report as an uninterrupted
  run, except the timing fields: top-level ``seconds`` and ``seconds_per_demo``, each demo row's
  ``seconds``, and ``settings.workers`` (resumes here also switch ``--workers``);
* a resume with changed inputs or settings is refused with one line, exit 2;
* a demo whose simulation breaks (MuJoCo flags it unstable; env.step raises) fails with its
  error in the report, and the run goes on with the next demo in a clean environment.

The twin is Lift's five demos mirrored, replayed with ``--limit 4``: one run takes ~5 s, most
of it Python, robosuite and environment start-up.
"""
from __future__ import annotations

import hashlib
import json
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from mirrorgen.io.atomic import TMP_MARK
from mirrorgen.io.checkpoint import CHECKPOINT_MARK

pytestmark = pytest.mark.sim

KILLS = 20
LIMIT = 4
#: report fields allowed to differ between an interrupted-and-resumed run and an uninterrupted one
TIMING = ("seconds", "seconds_per_demo")


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "mirrorgen", "validate", "--replay", *map(str, args)]


@pytest.fixture(scope="module")
def twin(twins) -> Path:
    """The session's shared twin of ``lift_lowdim`` (conftest.py)."""
    return twins.twin("lift_lowdim")[1]


def contents(path: Path) -> dict:
    """Every dataset (dtype, shape, bytes) and every attribute of every object of an HDF5 file."""
    out = {}

    def visit(name, obj):
        attrs = {k: (v.tobytes() if isinstance(v, np.ndarray) else v) for k, v in obj.attrs.items()}
        if isinstance(obj, h5py.Dataset):
            arr = obj[()]
            out[name] = (str(arr.dtype), arr.shape, arr.tobytes(), attrs)
        else:
            out[name] = (list(obj.keys()), attrs)

    with h5py.File(path, "r") as f:
        out["/"] = (list(f.keys()), dict(f.attrs))
        f.visititems(visit)
    return out


def comparable(report: dict) -> dict:
    """The report without its timing fields (see the module docstring)."""
    r = json.loads(json.dumps(report))
    r["kept_file"] = Path(r["kept_file"]).name  # runs write into different directories
    for key in TIMING:
        r.pop(key)
    r["settings"].pop("workers")
    for row in r["demos"] + r.get("baseline", {}).get("demos", []):
        row.pop("seconds")
    return r


class Run:
    """One output directory: the twin replayed into kept.hdf5 + report.json."""

    def __init__(self, twin: Path, directory: Path):
        self.twin, self.dir = twin, directory
        self.kept, self.report = directory / "kept.hdf5", directory / "report.json"
        self.ckpt = directory / f".kept.hdf5{CHECKPOINT_MARK}"

    def args(self, *extra) -> list[str]:
        return cli(self.twin, "-o", self.kept, "--report", self.report, "--limit", LIMIT, "-q", *extra)

    def records(self) -> list[dict]:
        p = self.ckpt / "results.jsonl"
        if not p.exists():
            return []
        lines = p.read_bytes().split(b"\n")[:-1]  # a last line without its newline was cut short
        return [r for r in map(json.loads, lines) if "i" in r]

    def leftovers(self) -> list[Path]:
        return [p for p in self.dir.iterdir() if p.name not in ("kept.hdf5", "report.json")]

    def clear(self) -> None:
        for p in self.dir.iterdir():
            shutil.rmtree(p) if p.is_dir() else p.unlink()


@pytest.fixture(scope="module")
def reference(twin, tmp_path_factory):
    """An uninterrupted run: its KEPT contents, its report, and how long a run takes (the faster
    of two runs, so one load spike on a shared machine does not stretch every kill delay; the
    two must agree, like any two runs with the same input and settings)."""
    results = []
    for i in range(2):
        run = Run(twin, tmp_path_factory.mktemp(f"reference{i}"))
        t0 = time.perf_counter()
        r = subprocess.run(run.args(), capture_output=True, text=True, timeout=300)
        results.append((time.perf_counter() - t0, run))
        assert r.returncode == 0, r.stderr
        assert run.leftovers() == []
    (t_a, a), (t_b, b) = results
    report = json.loads(a.report.read_text())
    assert report["total"] == LIMIT and report["kept"] == LIMIT, report  # every demo kept: KEPT is worth checking
    assert comparable(json.loads(b.report.read_text())) == comparable(report)
    assert contents(a.kept) == contents(b.kept)
    return {"kept": contents(a.kept), "report": report, "seconds": min(t_a, t_b)}


def assert_whole(run: Run, reference) -> None:
    """Whatever is at the output paths is the complete result; what else is there is the run's own."""
    if run.kept.exists():
        assert contents(run.kept) == reference["kept"]
    if run.report.exists():
        assert comparable(json.loads(run.report.read_text())) == comparable(reference["report"])
    for p in run.leftovers():
        assert p.name.startswith((".kept.hdf5", ".report.json")), p.name
        assert TMP_MARK in p.name or p.name == run.ckpt.name, p.name


def kill_after(args: list[str], delay: float) -> None:
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def kill_at_record(run: Run, args: list[str], k: int, delay: float) -> None:
    """Kill once the checkpoint holds ``k`` records (then ``delay`` later): a moment inside the
    replay, or (``k`` = all) inside writing KEPT and the report, whatever the machine's load."""
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while len(run.records()) < k and time.time() < deadline and proc.poll() is None:
        time.sleep(0.005)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def finish(run: Run, *extra) -> subprocess.CompletedProcess:
    r = subprocess.run(run.args("--overwrite", *extra), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return r


def test_sigkill_at_random_moments(twin, reference, tmp_path):
    """20 kills of fresh and --resume runs: half at a random time of a run (start-up, env build,
    replay, writing; drawn from the measured run time), half at a random moment after a random
    number of demos finished (mid-replay, or after the last one: writing KEPT and the report).
    Then a --resume to completion."""
    digest = sha256(twin)
    run = Run(twin, tmp_path)
    full = reference["seconds"]
    rng = random.Random(2024)
    seen = {"nothing": 0, "complete": 0, "temporaries": 0, "checkpoint": 0, "partial_checkpoint": 0}
    for i in range(KILLS):
        mode = i % 4
        if mode in (0, 2):  # fresh runs, from a clean slate or over earlier results and checkpoints
            if mode == 2 or i % 8 == 0:
                run.clear()
            args = run.args("--overwrite")
        else:
            args = run.args("--overwrite", "--resume")
        if mode in (0, 1):
            kill_after(args, rng.uniform(0.05, full * 1.05))
        elif mode == 2:
            kill_at_record(run, args, rng.randint(1, LIMIT - 1), rng.uniform(0.0, 0.2))
        else:
            kill_at_record(run, args, LIMIT, rng.uniform(0.0, 0.3))
        assert_whole(run, reference)
        assert sha256(twin) == digest
        left = run.leftovers()
        seen["temporaries"] += any(TMP_MARK in p.name for p in left)
        seen["checkpoint"] += run.ckpt.exists()
        seen["partial_checkpoint"] += 0 < len(run.records()) < LIMIT
        seen["complete" if run.kept.exists() else "nothing"] += 1
    finish(run, "--resume")
    assert run.leftovers() == [], seen  # temporaries cleaned, checkpoint removed
    assert contents(run.kept) == reference["kept"]
    assert comparable(json.loads(run.report.read_text())) == comparable(reference["report"])
    assert sha256(twin) == digest
    assert seen["temporaries"] > 0 and seen["partial_checkpoint"] > 0, seen  # kills did land mid-write
    print(f"\n{KILLS} kills over a {full:.1f} s run: {seen}")


def test_kill_then_resume_gives_the_uninterrupted_result(twin, reference, tmp_path):
    """Kill mid-replay (after k demos), resume (with other --workers), get the same outputs; the
    finished demos are not replayed again (their rows keep the interrupted run's timings)."""
    digest = sha256(twin)
    rng = random.Random(7)
    for cycle, (k, workers) in enumerate([(1, 2), (3, 1), (1, 1)]):
        run = Run(twin, tmp_path / f"cycle{cycle}")
        run.dir.mkdir()
        kill_at_record(run, run.args(), k, rng.uniform(0.0, 0.1))
        assert not run.kept.exists() and not run.report.exists()
        if cycle == 2:  # interrupt the resumed run as well, after it finished more demos
            kill_at_record(run, run.args("--resume"), k + 2, rng.uniform(0.0, 0.1))
        done = {r["row"]["name"]: r["row"]["seconds"] for r in run.records()}
        assert k <= len(done) < LIMIT, done
        r = finish(run, "--resume", "--workers", workers)
        assert r.stderr.count("error") == 0, r.stderr
        report = json.loads(run.report.read_text())
        assert {d["name"]: d["seconds"] for d in report["demos"] if d["name"] in done} == done
        assert report["settings"]["workers"] == workers
        assert comparable(report) == comparable(reference["report"])
        assert contents(run.kept) == reference["kept"]
        assert run.leftovers() == []
    assert sha256(twin) == digest


def test_resume_refuses_changed_settings_or_input(twin, reference, tmp_path):
    """While a run holds its checkpoint, a second run on the same output fails at once; after a
    kill, a resume with other settings or a changed input is refused and the checkpoint kept."""
    run = Run(Path(shutil.copy(twin, tmp_path / "twin_copy.hdf5")), tmp_path / "out")
    run.dir.mkdir()
    proc = subprocess.Popen(run.args(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not run.records() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGSTOP)  # a live run, frozen while it holds the checkpoint
    try:
        r = subprocess.run(run.args("--resume"), capture_output=True, text=True, timeout=120)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "OpenGL_accelerate" not in ln]
        assert r.returncode == 1 and len(lines) == 1, r.stderr
        assert lines[0].startswith(f"error: {run.kept}: another run is validating into this output"), lines
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = run.records()
    assert before
    for change, expect in [(["--success-at", "end"], "success_at differs"),
                           (["--limit", LIMIT - 1], "the demos to replay differ")]:
        args = run.args("--resume")
        if change[0] == "--limit":
            args[args.index("--limit") + 1] = str(change[1])
        else:
            args += change
        r = subprocess.run(args, capture_output=True, text=True, timeout=120)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "OpenGL_accelerate" not in ln]
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert lines[0].startswith(f"error: {run.kept}: cannot resume: {expect}"), lines
    with h5py.File(run.twin, "r+") as f:  # the input changes (its bytes, not its demos)
        f["data"].attrs["note"] = "edited after the interrupted run"
    r = subprocess.run(run.args("--resume"), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "cannot resume: the twin file changed since the interrupted run" in r.stderr, r.stderr
    assert run.records() == before  # a refused resume leaves the checkpoint alone
    # a run without --resume discards the checkpoint, says so, and starts afresh
    r = subprocess.run(run.args(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "discarding the checkpoint of an interrupted run" in r.stderr
    assert run.leftovers() == []


# ---------------------------------------------------------------------------------------------
# a simulation that breaks inside one demo
# ---------------------------------------------------------------------------------------------

def test_simulator_error_fails_that_demo_and_the_run_goes_on(twin, reference, tmp_path):
    """demo_1: env.step raises (actions one column short); demo_2 starts with robot0_joint1
    spinning at 1e4 rad/s, which MuJoCo flags as unstable (mjWARN_BADQACC) and silently resets;
    demo_0 and demo_3 (right after each broken demo) replay exactly as in a clean run."""
    bad = tmp_path / "bad.hdf5"
    shutil.copy(twin, bad)
    with h5py.File(bad, "r+") as f:
        acts = f["data/demo_1/actions"][()]
        del f["data/demo_1/actions"]
        f["data/demo_1"].create_dataset("actions", data=acts[:, :6])
        states = f["data/demo_2/states"]
        assert states.shape[1] == 1 + 16 + 15  # [time, qpos (7 arm, 2 fingers, 7 cube), qvel (7, 2, 6)]
        s0 = states[0]
        s0[1 + 16 + 0] = 1e4  # qvel of robot0_joint1
        states[0] = s0
    out = tmp_path / "out"
    out.mkdir()
    run = Run(bad, out)
    r = subprocess.run(run.args("--min-success-rate", 0.75), capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert r.returncode == 3, r.stderr  # 2 of 4 < 0.75: the success-rate rule, not a crash
    assert "below --min-success-rate" in r.stderr and "Traceback" not in r.stderr
    assert "WARNING" not in r.stdout + r.stderr and not (tmp_path / "MUJOCO_LOG.TXT").exists()  # MuJoCo's own print
    report = json.loads(run.report.read_text())
    rows = {d["name"]: d for d in report["demos"]}
    assert report["total"] == 4 and report["kept"] == 2 and report["success_rate"] == 0.5
    e1, e2 = rows["demo_1"]["error"], rows["demo_2"]["error"]
    assert e1.startswith("simulator error at step 0: AssertionError: environment got invalid action dimension"), e1
    assert e2.startswith("simulation unstable at step 0: MuJoCo mjWARN_BADQACC"), e2
    assert "robot0_joint1" in e2
    for name in ("demo_1", "demo_2"):
        assert rows[name]["success"] is False and rows[name]["reason"] == rows[name]["error"]
        assert rows[name]["steps"] == 0
    ref_rows = {d["name"]: d for d in comparable(reference["report"])["demos"]}
    for name in ("demo_0", "demo_3"):
        row = dict(rows[name])
        row.pop("seconds")
        assert row == ref_rows[name] and row["error"] is None
    got = contents(run.kept)
    for key, value in reference["kept"].items():
        if key.startswith(("data/demo_0", "data/demo_3")):
            assert got[key] == value, key
    assert [k for k in got if k.count("/") == 1 and k.startswith("data/")] == ["data/demo_0", "data/demo_3"]
    assert run.leftovers() == []
