"""Session-wide fixtures: scripted robomimic datasets recorded once per pytest session.

Each fixture returns the ``Path`` of an ``.hdf5`` recorded into ``tmp_path_factory``; all
tests share the file. Tests that use them are marked ``@pytest.mark.sim``; without
robosuite the fixtures skip.

Recording is the slow part of the suite, so the first time any recording fixture is
requested, every recording fixture the *collected* tests need is started in a small pool of
worker processes (``MIRRORGEN_TEST_JOBS``, default ``min(2, cpu_count)``; set it to 1 to
record in-process, one fixture at a time, when it is first requested). Recording times are
printed in the terminal summary ("mirrorgen recordings").

Under pytest-xdist (``make test`` runs ``-n 2``), the test processes themselves share the
recordings instead: each is made once, by the first worker that needs it, into the run's
common temporary directory, under a file lock (:class:`_SharedRecordings`). A worker that would
wait for a recording another worker is making records one nobody has started, so neither core
idles while the other records.

Developers running parts of the suite repeatedly may set ``MIRRORGEN_FIXTURE_CACHE=DIR``:
recordings are then kept in DIR, keyed by the spec and the recorder's and policies' source,
and reused. CI never sets it, so every CI run records afresh.
"""
from __future__ import annotations

import concurrent.futures as cf
import fcntl
import hashlib
import importlib.util
import json
import shutil
import multiprocessing
import os
import time
from pathlib import Path

import pytest

import sys as _sys

_sys.path.insert(0, str(Path(__file__).parent))
from venv_fixtures import (jpeg2k_writer, lerobot03, lerobot04, mujoco23_env, playback_env,  # noqa: E402,F401
                           robomimic_env, zarr2_env)  # every venv fixture

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] == "egl":
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

HAVE_ROBOSUITE = importlib.util.find_spec("robosuite") is not None

#: fixture name -> record_dataset arguments
FIXTURE_SPECS = {
    "stack_lowdim": dict(task="Stack", n_demos=30, side="left", seed=0),
    "square_lowdim": dict(task="NutAssemblySquare", n_demos=30, side="left", seed=0),
    "stack_images": dict(task="Stack", n_demos=2, side="left", seed=1,
                         cameras=("agentview", "robot0_eye_in_hand"), image_size=84),
    "lift_lowdim": dict(task="Lift", n_demos=5, side="left", seed=0),
    # issue #14: the other robosuite arms (tests/test_robots.py); the Sawyer is recorded in the
    # mujoco 2.3.7 venv instead (robosuite 1.4.1 loads it only there)
    "lift_iiwa": dict(task="Lift", n_demos=2, side="left", seed=0, robot="IIWA"),
    "lift_kinova3": dict(task="Lift", n_demos=2, side="left", seed=0, robot="Kinova3"),
    "lift_ur5e": dict(task="Lift", n_demos=2, side="left", seed=0, robot="UR5e"),
    "lift_jaco": dict(task="Lift", n_demos=2, side="left", seed=0, robot="Jaco"),
    # issue #14's MimicGen robot-transfer task: Square_D0 with the other arms (the Panda's is square_d0)
    "square_d0_iiwa": dict(task="Square_D0", n_demos=2, side="any", seed=0, robot="IIWA"),
    "square_d0_ur5e": dict(task="Square_D0", n_demos=2, side="any", seed=0, robot="UR5e"),
    "square_d0_kinova3": dict(task="Square_D0", n_demos=2, side="any", seed=0, robot="Kinova3"),
    # the Jaco's: Threading_D0 (its three-finger hand cannot hold Square_D0's nut: docs/tasks.md)
    "threading_d0_jaco": dict(task="Threading_D0", n_demos=2, side="any", seed=0, robot="Jaco"),
    "stackthree_d1": dict(task="StackThree_D1", n_demos=2, side="any", seed=0),
    "stackthree_d0": dict(task="StackThree_D0", n_demos=2, side="any", seed=0),
    "stack_d0": dict(task="Stack_D0", n_demos=2, side="any", seed=0),
    "stack_d1": dict(task="Stack_D1", n_demos=2, side="any", seed=2),
    "square_d0": dict(task="Square_D0", n_demos=2, side="any", seed=0),
    "square_d1": dict(task="Square_D1", n_demos=2, side="any", seed=0),
    "square_d2": dict(task="Square_D2", n_demos=2, side="any", seed=3),
    "nutassembly_d0": dict(task="NutAssembly_D0", n_demos=2, side="any", seed=1),
    "nutassemblyround": dict(task="NutAssemblyRound", n_demos=2, side="any", seed=0),
    # issue #13: mirror-image objects (the can is a mesh; the door is hinged and latched)
    "pickplacecan": dict(task="PickPlaceCan", n_demos=2, side="any", seed=0),
    "pickplace": dict(task="PickPlace", n_demos=2, side="any", seed=0),  # all four objects
    "pickplace_d0": dict(task="PickPlace_D0", n_demos=1, side="any", seed=0),  # the same, yaws in [0, 90 deg]
    "door": dict(task="Door", n_demos=2, side="any", seed=0),
    # issue #13: tasks without a scripted solver, recorded by PushPolicy (the arm moves >= 45
    # steps, then pushes every free body the arm can move by 3 cm): record_push
    "coffee_d0_push": dict(task="Coffee_D0", n_demos=2, seed=0, recorder="push"),
    "coffee_d1_push": dict(task="Coffee_D1", n_demos=1, seed=0, recorder="push"),
    "coffee_d2_push": dict(task="Coffee_D2", n_demos=2, seed=0, recorder="push"),
    "threading_d0_push": dict(task="Threading_D0", n_demos=1, seed=0, recorder="push"),
    "threading_d1_push": dict(task="Threading_D1", n_demos=1, seed=0, recorder="push"),
    "toolhang_push": dict(task="ToolHang", n_demos=1, seed=0, recorder="push"),
    # ThreePieceAssembly (the base, 8.8 kg, is not pushed) and CoffeePreparation (its drawer is opened first)
    "threepiece_d1_push": dict(task="ThreePieceAssembly_D1", n_demos=1, seed=0, recorder="push"),
    "threepiece_d0_push": dict(task="ThreePieceAssembly_D0", n_demos=1, seed=0, recorder="push"),
    "coffeeprep_d0_push": dict(task="CoffeePreparation_D0", n_demos=1, seed=0, recorder="push"),
    "mugcleanup_d0_push": dict(task="MugCleanup_D0", n_demos=1, seed=0, recorder="push"),
    # two arms: TwoArmLift (two Pandas, single-arm-opposed; scripted: both handles grasped, the pot lifted)
    "twoarmlift": dict(task="TwoArmLift", n_demos=2, side="any", seed=0,
                       cameras=("agentview", "robot0_eye_in_hand", "robot1_eye_in_hand"), image_size=84),
    # TwoArmTransport (no solver): both arms rise 15 cm above the bins, no contact (the images: the plane
    # exchanges the arms); 1 demo of 30 steps, as each 84x84 render costs 0.37 s on one core
    "twoarmtransport_motion": dict(task="TwoArmTransport", n_demos=1, seed=0, recorder="motion", steps=30, rise=0.15,
                                   sweep=0.5, cameras=("agentview", "robot0_eye_in_hand", "robot1_eye_in_hand"),
                                   image_size=84),
    # TwoArmTransport pushed (TwoArmTransportPushPolicy: robot0 pulls the lid off by its handle and pushes
    # the payload in its bin, robot1 the trash in its bin); agentview only (the plane exchanging the
    # arms; each 84x84 render costs 0.37 s on one core, and the demo has about 360 steps)
    "twoarmtransport_push": dict(task="TwoArmTransport", n_demos=1, seed=0, recorder="push", cameras=("agentview",),
                                 image_size=84),
    # TwoArmHandover pushed (TwoArmHandoverPushPolicy: robot0 pushes the hammer, robot1 rises and sweeps),
    # low-dim: mirrored about the arms' shared sagittal plane, each arm onto itself
    "twoarmhandover_push": dict(task="TwoArmHandover", n_demos=1, seed=0, recorder="push"),
    # TwoArmPegInHole (no solver, no free bodies, no grippers: the peg and the hole are fixed in the hands):
    # both arms move, low-dim; mirrored about the arms' shared sagittal plane, the twin's model_file holding
    # the peg and the hole where their mirror images are
    "twoarmpeginhole_motion": dict(task="TwoArmPegInHole", n_demos=1, seed=0, recorder="motion", rise=0.15,
                                   sweep=0.5),
}
#: recordings of MimicGen tasks: they need the mimicgen package (``make install`` puts in the
#: wheel from ../shared/vendor/ when it is there)
MIMICGEN_FIXTURES = {"stackthree_d1", "stackthree_d0", "stack_d0", "stack_d1", "square_d0", "square_d1", "square_d2",
                     "nutassembly_d0", "square_d0_iiwa", "square_d0_ur5e", "square_d0_kinova3", "threading_d0_jaco", "coffee_d0_push",
                     "coffee_d1_push", "coffee_d2_push", "threading_d0_push", "threading_d1_push",
                     "threepiece_d1_push", "threepiece_d0_push", "coffeeprep_d0_push", "mugcleanup_d0_push",
                     "pickplace_d0"}
# longest first, so two workers finish at about the same time
_SUBMIT_ORDER = ("twoarmtransport_push", "square_lowdim", "pickplace", "pickplace_d0", "nutassembly_d0", "pickplacecan", "nutassemblyround", "stackthree_d1",
                 "stackthree_d0", "square_d2", "square_d1", "square_d0", "square_d0_iiwa", "square_d0_ur5e",
                 "square_d0_kinova3", "threading_d0_jaco", "stack_d1", "stack_d0", "twoarmlift", "twoarmtransport_motion", "stack_images", "stack_lowdim", "lift_ur5e",
                 "lift_kinova3", "lift_iiwa", "lift_lowdim", "door", "coffee_d0_push", "coffee_d2_push",
                 "threading_d0_push", "threading_d1_push", "coffee_d1_push", "toolhang_push", "lift_jaco",
                 "threepiece_d1_push", "threepiece_d0_push", "coffeeprep_d0_push",
                 "mugcleanup_d0_push", "twoarmhandover_push", "twoarmpeginhole_motion")
HAVE_MIMICGEN = importlib.util.find_spec("mimicgen") is not None


def require_mimicgen() -> None:
    """Skip (outside CI) or fail (in CI, ``CI=true``) when the mimicgen package is missing."""
    if HAVE_MIMICGEN:
        return
    msg = ("the mimicgen package is not installed: it is not on PyPI; `make install` installs "
           "../shared/vendor/mimicgen-1.0.0-py3-none-any.whl when that is there (built from "
           "github.com/NVlabs/mimicgen)")
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(msg)
    pytest.skip(msg)


#: name -> record_dataset summary (``seconds`` is the recording time inside its process)
RECORDINGS: dict[str, dict] = {}
#: task -> what the task tests measured (tests/test_mimicgen_tasks.py); written to
#: $MIRRORGEN_TASKS_REPORT at the end of the session, the source of docs/tasks.md's table
RESULTS: dict[str, dict] = {}


def _wanted(item) -> set[str]:
    """Recording fixtures a collected test uses: by argument name, or as a parametrize value
    naming one (tests that call ``request.getfixturevalue(name)``)."""
    names = {n for n in getattr(item, "fixturenames", ()) if n in FIXTURE_SPECS}
    callspec = getattr(item, "callspec", None)
    if callspec is not None:
        names |= {v for v in callspec.params.values() if isinstance(v, str) and v in FIXTURE_SPECS}
    return names


class _Recorder:
    """Starts the recordings (in worker processes or in-process) and hands out paths."""

    def __init__(self, session, tmp_path_factory):
        self.tmp = tmp_path_factory
        self.paths: dict[str, Path] = {}
        self.futures: dict[str, cf.Future] = {}
        self.t0 = time.perf_counter()
        self.wall: float | None = None
        jobs = int(os.environ.get("MIRRORGEN_TEST_JOBS", min(2, os.cpu_count() or 1)))
        self.pool = None
        needed = {n for item in session.items for n in _wanted(item)}
        self.cache = os.environ.get("MIRRORGEN_FIXTURE_CACHE")
        needed = {n for n in needed if self._cached(n) is None and (HAVE_MIMICGEN or n not in MIMICGEN_FIXTURES)}
        self.shared = None
        if os.environ.get("PYTEST_XDIST_WORKER"):
            order = [n for n in _SUBMIT_ORDER if n in needed] + sorted(needed - set(_SUBMIT_ORDER))
            self.shared = _SharedRecordings(shared_recordings_dir(tmp_path_factory), order)
        elif jobs > 1 and len(needed) > 1:
            self.pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))
            for name in _SUBMIT_ORDER:
                if name in needed:
                    self._submit(name)

    def _path(self, name: str) -> Path:
        if name not in self.paths:
            self.paths[name] = self.tmp.mktemp(name) / f"{name}.hdf5"
        return self.paths[name]

    def _submit(self, name: str) -> None:
        self.futures[name] = self.pool.submit(*_recorder_call(self._path(name), FIXTURE_SPECS[name]))

    def _cache_file(self, name: str) -> Path | None:
        if not self.cache:
            return None
        root = Path(__file__).resolve().parent.parent / "validators"
        h = hashlib.sha256(json.dumps(FIXTURE_SPECS[name], sort_keys=True).encode())
        for src in ("record.py", "policies.py", "envs.py"):
            h.update((root / src).read_bytes())
        return Path(self.cache) / f"{name}-{h.hexdigest()[:16]}.hdf5"

    def _cached(self, name: str) -> Path | None:
        f = self._cache_file(name)
        return f if f is not None and f.exists() and f.with_suffix(".json").exists() else None

    def get(self, name: str) -> Path:
        if name not in RECORDINGS and self._cached(name) is not None:
            hit = self._cached(name)
            shutil.copyfile(hit, self._path(name))
            RECORDINGS[name] = json.loads(hit.with_suffix(".json").read_text())
        if name not in RECORDINGS and self.shared is not None:
            self.paths[name], RECORDINGS[name] = self.shared.get(name)
            self._store(name)
        if name not in RECORDINGS:
            if self.pool is not None:
                if name not in self.futures:
                    self._submit(name)
                RECORDINGS[name] = self.futures[name].result()
            else:
                fn, *args = _recorder_call(self._path(name), FIXTURE_SPECS[name])
                RECORDINGS[name] = fn(*args)
            if all(n in RECORDINGS for n in self.futures):
                self.wall = time.perf_counter() - self.t0
            self._store(name)
        return self.paths[name]

    def _store(self, name: str) -> None:
        """Keep a fresh recording in ``MIRRORGEN_FIXTURE_CACHE`` when that is set."""
        target = self._cache_file(name)
        if target is None or self._cached(name) is not None:
            return
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.{os.getpid()}")
        shutil.copyfile(self.paths[name], tmp)
        target.with_suffix(".json").write_text(json.dumps(RECORDINGS[name], default=str))
        os.replace(tmp, target)

    def close(self) -> None:
        if self.pool is None:
            return
        for fut in self.futures.values():
            fut.cancel()
        # terminate only our own workers that are still recording (interrupted session)
        procs = list(getattr(self.pool, "_processes", {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive() and any(not f.done() for f in self.futures.values()):
                proc.terminate()
        self.pool = None


_RECORDER: _Recorder | None = None


def shared_recordings_dir(tmp_path_factory) -> Path:
    """Where xdist workers share recordings: the run's common temporary directory (each worker's
    own is a folder inside it, the controller's is it)."""
    base = tmp_path_factory.getbasetemp()
    return (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "recordings"


class _SharedRecordings:
    """Recordings made once per run for all xdist workers: ``DIR/NAME/NAME.hdf5`` beside its
    summary ``NAME.json`` (written last: a recording is there when its summary is), made under
    the lock ``NAME.lock`` by whichever worker takes it first."""

    def __init__(self, root: Path, order: list[str]):
        self.root, self.order = root, order
        root.mkdir(parents=True, exist_ok=True)

    def _files(self, name: str) -> tuple[Path, Path, Path]:
        d = self.root / name
        return d / f"{name}.hdf5", d / f"{name}.json", self.root / f"{name}.lock"

    def done(self, name: str) -> bool:
        return self._files(name)[1].exists()

    def _record_locked(self, name: str, block: bool) -> bool:
        """Make ``name`` unless it is made; False when another worker holds its lock (and
        ``block`` is false)."""
        h5, summary, lock = self._files(name)
        with open(lock, "a") as fd:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
            except BlockingIOError:
                return False
            if not summary.exists():
                h5.parent.mkdir(exist_ok=True)
                tmp = h5.with_name(f".{h5.name}.{os.getpid()}")
                tmp.unlink(missing_ok=True)
                fn, *args = _recorder_call(tmp, FIXTURE_SPECS[name])
                result = fn(*args)
                os.replace(tmp, h5)
                part = summary.with_name(f".{summary.name}.{os.getpid()}")
                part.write_text(json.dumps(result, default=str))
                os.replace(part, summary)
        return True

    def get(self, name: str) -> tuple[Path, dict]:
        """``name``'s file and summary. While another worker records it, record the first
        recording nobody has started (its own failure is left to the test that needs it)."""
        while not self.done(name):
            if self._record_locked(name, block=False):
                break
            for other in self.order:
                if other != name and not self.done(other):
                    try:
                        if self._record_locked(other, block=False):
                            break
                    except Exception:  # noqa: BLE001  reported by the test that asks for it
                        continue
            else:
                self._record_locked(name, block=True)
        h5, summary, _ = self._files(name)
        return h5, json.loads(summary.read_text())


def _recorder_call(path: Path, spec: dict) -> tuple:
    """``(function, *args)`` recording a fixture spec: ``record_push`` for ``recorder="push"``,
    ``record_motion`` (60 steps a demo unless the spec says ``steps``) for ``"motion"``, else ``record_dataset`` (a scripted solver)."""
    from functools import partial

    from mirrorgen.validators.record import record_dataset, record_motion, record_push

    spec = dict(spec)
    recorder = spec.pop("recorder", None)
    task, n = spec.pop("task"), spec.pop("n_demos")
    if recorder == "push":
        return partial(record_push, **spec), path, task, n
    if recorder == "motion":
        return partial(record_motion, **{"steps": 60, **spec}), path, task, n
    return partial(record_dataset, progress=False, **spec), path, task, n


def _recording(request, tmp_path_factory, name: str) -> Path:
    global _RECORDER
    if not HAVE_ROBOSUITE:
        pytest.skip("robosuite is not installed (pip install 'mirrorgen[sim]')")
    if name in MIMICGEN_FIXTURES:
        require_mimicgen()
    if _RECORDER is None:
        _RECORDER = _Recorder(request.session, tmp_path_factory)
    return _RECORDER.get(name)


@pytest.fixture(scope="session")
def stack_lowdim(request, tmp_path_factory) -> Path:
    """30 Stack demos, both cubes on the robot's left (y > 0), no cameras."""
    return _recording(request, tmp_path_factory, "stack_lowdim")


@pytest.fixture(scope="session")
def square_lowdim(request, tmp_path_factory) -> Path:
    """30 NutAssemblySquare demos, square nut on the left (robosuite's default side)."""
    return _recording(request, tmp_path_factory, "square_lowdim")


@pytest.fixture(scope="session")
def stack_images(request, tmp_path_factory) -> Path:
    """2 Stack demos (left) with agentview and robot0_eye_in_hand 84x84 images."""
    return _recording(request, tmp_path_factory, "stack_images")


@pytest.fixture(scope="session")
def lift_lowdim(request, tmp_path_factory) -> Path:
    """5 Lift demos, cube on the left, no cameras."""
    return _recording(request, tmp_path_factory, "lift_lowdim")


@pytest.fixture(scope="session")
def lift_iiwa(request, tmp_path_factory) -> Path:
    """2 Lift demos (left) with the IIWA and its Robotiq 2F-140."""
    return _recording(request, tmp_path_factory, "lift_iiwa")


@pytest.fixture(scope="session")
def lift_kinova3(request, tmp_path_factory) -> Path:
    """2 Lift demos (left) with the Kinova3 and its Robotiq 2F-85."""
    return _recording(request, tmp_path_factory, "lift_kinova3")


@pytest.fixture(scope="session")
def lift_ur5e(request, tmp_path_factory) -> Path:
    """2 Lift demos (left) with the UR5e and its Robotiq 2F-85."""
    return _recording(request, tmp_path_factory, "lift_ur5e")


@pytest.fixture(scope="session")
def lift_jaco(request, tmp_path_factory) -> Path:
    """2 Lift demos (left) with the Jaco and its three-finger hand (its twin holds the hand's mirror image)."""
    return _recording(request, tmp_path_factory, "lift_jaco")


@pytest.fixture(scope="session")
def stackthree_d1(request, tmp_path_factory) -> Path:
    """2 MimicGen StackThree_D1 demos (scripted: cubeA onto cubeB, cubeC onto cubeA), no cameras."""
    return _recording(request, tmp_path_factory, "stackthree_d1")


@pytest.fixture(scope="session")
def stackthree_d0(request, tmp_path_factory) -> Path:
    """2 MimicGen StackThree_D0 demos (scripted, as StackThree_D1; the cubes placed over a smaller range)."""
    return _recording(request, tmp_path_factory, "stackthree_d0")


@pytest.fixture(scope="session")
def stack_d0(request, tmp_path_factory) -> Path:
    """2 MimicGen Stack_D0 demos (scripted: cubeA onto cubeB), no cameras."""
    return _recording(request, tmp_path_factory, "stack_d0")


@pytest.fixture(scope="session")
def stack_d1(request, tmp_path_factory) -> Path:
    """2 MimicGen Stack_D1 demos (cubes placed and turned over a wider range), no cameras."""
    return _recording(request, tmp_path_factory, "stack_d1")


@pytest.fixture(scope="session")
def square_d0(request, tmp_path_factory) -> Path:
    """2 MimicGen Square_D0 demos (scripted: the square nut onto peg1), no cameras."""
    return _recording(request, tmp_path_factory, "square_d0")


@pytest.fixture(scope="session")
def square_d0_iiwa(request, tmp_path_factory) -> Path:
    """2 MimicGen Square_D0 demos (scripted) with the IIWA and its Robotiq 2F-140."""
    return _recording(request, tmp_path_factory, "square_d0_iiwa")


@pytest.fixture(scope="session")
def square_d0_ur5e(request, tmp_path_factory) -> Path:
    """2 MimicGen Square_D0 demos (scripted) with the UR5e and its Robotiq 2F-85."""
    return _recording(request, tmp_path_factory, "square_d0_ur5e")


@pytest.fixture(scope="session")
def square_d0_kinova3(request, tmp_path_factory) -> Path:
    """2 MimicGen Square_D0 demos (scripted) with the Kinova3 and its Robotiq 2F-85."""
    return _recording(request, tmp_path_factory, "square_d0_kinova3")


@pytest.fixture(scope="session")
def threading_d0_jaco(request, tmp_path_factory) -> Path:
    """2 MimicGen Threading_D0 demos (scripted) with the Jaco and its three-finger hand."""
    return _recording(request, tmp_path_factory, "threading_d0_jaco")


@pytest.fixture(scope="session")
def square_d1(request, tmp_path_factory) -> Path:
    """2 MimicGen Square_D1 demos (peg1 placed at random in the model, peg2 out of the scene)."""
    return _recording(request, tmp_path_factory, "square_d1")


@pytest.fixture(scope="session")
def square_d2(request, tmp_path_factory) -> Path:
    """2 MimicGen Square_D2 demos (peg1 placed and turned at random, the nut over the whole table)."""
    return _recording(request, tmp_path_factory, "square_d2")


@pytest.fixture(scope="session")
def nutassembly_d0(request, tmp_path_factory) -> Path:
    """2 MimicGen NutAssembly_D0 demos (scripted: the square nut onto peg1, then the round nut onto peg2)."""
    return _recording(request, tmp_path_factory, "nutassembly_d0")


@pytest.fixture(scope="session")
def pickplace(request, tmp_path_factory) -> Path:
    """2 PickPlace demos: milk, bread, cereal and can each carried into its quadrant of bin2."""
    return _recording(request, tmp_path_factory, "pickplace")


@pytest.fixture(scope="session")
def pickplace_d0(request, tmp_path_factory) -> Path:
    """1 MimicGen PickPlace_D0 demo (robosuite's PickPlace with the objects' yaws in [0, 90 deg];
    scripted as PickPlace)."""
    return _recording(request, tmp_path_factory, "pickplace_d0")


@pytest.fixture(scope="session")
def nutassemblyround(request, tmp_path_factory) -> Path:
    """2 NutAssemblyRound demos (the round nut onto peg2; robosuite parks the square nut)."""
    return _recording(request, tmp_path_factory, "nutassemblyround")


@pytest.fixture(scope="session")
def pickplacecan(request, tmp_path_factory) -> Path:
    """2 robosuite PickPlaceCan demos (robomimic's "Can"; scripted: the can, a mesh object, into bin2)."""
    return _recording(request, tmp_path_factory, "pickplacecan")


@pytest.fixture(scope="session")
def door(request, tmp_path_factory) -> Path:
    """2 robosuite Door demos (scripted: 45 steps of approach, then the handle pressed down until
    the latch has turned 0.3 rad; the door itself is not opened). Each demo has its own
    ``model_file``: Door places its door frame in the model at reset."""
    return _recording(request, tmp_path_factory, "door")


@pytest.fixture(scope="session")
def coffee_d0_push(request, tmp_path_factory) -> Path:
    """2 MimicGen Coffee_D0 push demos (no solver: PushPolicy pushes the pod 3 cm; the machine,
    6.6 kg, is a free object with a hinged lid, a mirror image in the twin)."""
    return _recording(request, tmp_path_factory, "coffee_d0_push")


@pytest.fixture(scope="session")
def coffee_d1_push(request, tmp_path_factory) -> Path:
    """1 MimicGen Coffee_D1 push demo (as Coffee_D0; the machine placed over a wider range)."""
    return _recording(request, tmp_path_factory, "coffee_d1_push")


@pytest.fixture(scope="session")
def coffee_d2_push(request, tmp_path_factory) -> Path:
    """2 MimicGen Coffee_D2 push demos (the MirrorDuo paper's task; the machine placed and turned at random)."""
    return _recording(request, tmp_path_factory, "coffee_d2_push")


@pytest.fixture(scope="session")
def threading_d0_push(request, tmp_path_factory) -> Path:
    """1 MimicGen Threading_D0 push demo: the needle, then the tripod, each pushed 3 cm."""
    return _recording(request, tmp_path_factory, "threading_d0_push")


@pytest.fixture(scope="session")
def threading_d1_push(request, tmp_path_factory) -> Path:
    """1 MimicGen Threading_D1 push demo (the objects placed over a wider range)."""
    return _recording(request, tmp_path_factory, "threading_d1_push")


@pytest.fixture(scope="session")
def toolhang_push(request, tmp_path_factory) -> Path:
    """1 robomimic ToolHang push demo: the frame, then the tool, each pushed 3 cm (the stand is
    over 2 kg and not pushed)."""
    return _recording(request, tmp_path_factory, "toolhang_push")


@pytest.fixture(scope="session")
def threepiece_d1_push(request, tmp_path_factory) -> Path:
    """1 MimicGen ThreePieceAssembly_D1 push demo: both pieces pushed 3 cm (the base, 8.8 kg, is
    not); MimicGen's object-centric ``robot0_eef_*_rel_*`` keys are derived ones."""
    return _recording(request, tmp_path_factory, "threepiece_d1_push")


@pytest.fixture(scope="session")
def threepiece_d0_push(request, tmp_path_factory) -> Path:
    """1 MimicGen ThreePieceAssembly_D0 push demo (the base at the table's centre)."""
    return _recording(request, tmp_path_factory, "threepiece_d0_push")


@pytest.fixture(scope="session")
def coffeeprep_d0_push(request, tmp_path_factory) -> Path:
    """1 MimicGen CoffeePreparation_D0 push demo: the drawer pulled open by its handle, then the
    pod (in the drawer) and the mug each pushed 3 cm (the machine, 6.6 kg, is not)."""
    return _recording(request, tmp_path_factory, "coffeeprep_d0_push")


@pytest.fixture(scope="session")
def mugcleanup_d0_push(request, tmp_path_factory) -> Path:
    """1 MimicGen MugCleanup_D0 push demo: the mug pushed 3 cm (the drawer, a slide below a fixed
    body, is a mirror image)."""
    return _recording(request, tmp_path_factory, "mugcleanup_d0_push")


@pytest.fixture(scope="session")
def twoarmlift(request, tmp_path_factory) -> Path:
    """2 robosuite TwoArmLift demos (two Pandas, ``single-arm-opposed``; scripted: robot i grasps
    handle i, both lift the pot level) with agentview and both eye-in-hand cameras at 84x84."""
    return _recording(request, tmp_path_factory, "twoarmlift")


@pytest.fixture(scope="session")
def twoarmtransport_motion(request, tmp_path_factory) -> Path:
    """1 robosuite TwoArmTransport demo of both arms rising without contact (30 steps; two Pandas,
    ``single-arm-opposed``) with agentview and both eye-in-hand cameras at 84x84."""
    return _recording(request, tmp_path_factory, "twoarmtransport_motion")


@pytest.fixture(scope="session")
def twoarmtransport_push(request, tmp_path_factory) -> Path:
    """1 robosuite TwoArmTransport push demo (two Pandas, ``single-arm-opposed``; the lid pulled off by
    its handle, the payload and the trash pushed in their bins) with agentview at 84x84."""
    return _recording(request, tmp_path_factory, "twoarmtransport_push")


@pytest.fixture(scope="session")
def twoarmpeginhole_motion(request, tmp_path_factory) -> Path:
    """1 robosuite TwoArmPegInHole demo of both arms moving (60 steps; the peg in robot0's hand, the
    hole in robot1's), low-dim."""
    return _recording(request, tmp_path_factory, "twoarmpeginhole_motion")


@pytest.fixture(scope="session")
def twoarmhandover_push(request, tmp_path_factory) -> Path:
    """1 robosuite TwoArmHandover push demo (two Pandas, ``single-arm-opposed``; robot0 pushes the
    hammer 3 cm, robot1 moves without contact), low-dim."""
    return _recording(request, tmp_path_factory, "twoarmhandover_push")


class _Twins:
    """Twins of the recording fixtures, each mirrored (default settings) at most once per
    session: ``twins(name)`` is (source, twin, twin of the twin), ``twins.twin(name)`` is
    (source, twin) without making the twin of the twin."""

    def __init__(self, request, tmp_path_factory):
        self.request, self.tmp = request, tmp_path_factory
        self.made: dict[str, tuple[Path, Path]] = {}
        self.backs: dict[str, Path] = {}

    def twin(self, name: str, arm: str = "auto") -> tuple[Path, Path]:
        """The recording ``name`` and its twin (``arm``: mirror's ``--arm``)."""
        from mirrorgen.commands.twin import MirrorOptions, mirror_file

        key = name if arm == "auto" else f"{name}:{arm}"
        if key not in self.made:
            src = self.request.getfixturevalue(name)
            twin = self.tmp.mktemp(f"twin_{name}") / "twin.hdf5"
            mirror_file(src, twin, MirrorOptions(arm=arm), progress=False)
            self.made[key] = (src, twin)
        return self.made[key]

    def __call__(self, name: str) -> tuple[Path, Path, Path]:
        from mirrorgen.commands.twin import mirror_file

        src, twin = self.twin(name)
        if name not in self.backs:
            back = twin.parent / "back.hdf5"
            mirror_file(twin, back, progress=False)
            self.backs[name] = back
        return src, twin, self.backs[name]


@pytest.fixture(scope="session")
def twins(request, tmp_path_factory) -> _Twins:
    """The session's shared twins (:class:`_Twins`): every test that reads a default twin of a
    recording uses these, so each is mirrored once per run."""
    return _Twins(request, tmp_path_factory)


@pytest.fixture(scope="session")
def replay_env():
    """A robosuite env per ``env_args`` (built from a file's, no cameras): a twin's may differ from
    its source's (PickPlace's ``bin1_pos`` / ``bin2_pos``), and its success check reads them."""
    import json

    import h5py

    from mirrorgen.validators.envs import make_env

    envs = {}

    def get(path):
        with h5py.File(path, "r") as f:
            args = json.loads(f["data"].attrs["env_args"])
        key = json.dumps(args, sort_keys=True)
        if key not in envs:
            envs[key] = make_env(args, render_cameras=False)
        return envs[key]

    yield get
    for e in envs.values():
        e.close()


#: fixtures that build a venv with pip (network on first use)
VENV_FIXTURES = {"robomimic_env", "playback_env", "zarr2_env", "jpeg2k_writer", "lerobot04", "lerobot03",
                 "mujoco23_env"}


def pytest_collection_modifyitems(config, items):
    """``slow``: tests that need a recording, the simulator or a venv; ``network``: a venv."""
    for item in items:
        names = set(getattr(item, "fixturenames", ()))
        if names & VENV_FIXTURES:
            item.add_marker(pytest.mark.network)
        if _wanted(item) or names & VENV_FIXTURES or item.get_closest_marker("sim") is not None \
                or item.get_closest_marker("network") is not None:
            item.add_marker(pytest.mark.slow)


def pytest_sessionfinish(session, exitstatus):
    report = os.environ.get("MIRRORGEN_TASKS_REPORT")
    if report and RESULTS:  # xdist workers each add theirs
        with open(f"{report}.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            old = json.loads(Path(report).read_text()) if Path(report).exists() else {}
            old.update(RESULTS)
            Path(report).write_text(json.dumps(old, indent=1, sort_keys=True))
    if _RECORDER is not None:
        _RECORDER.close()


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    recordings = dict(RECORDINGS)
    if not recordings and not hasattr(config, "workerinput") and getattr(config.option, "numprocesses", None):
        shared = shared_recordings_dir(config._tmp_path_factory)  # the xdist workers' recordings
        recordings = {n: json.loads((shared / n / f"{n}.json").read_text()) for n in FIXTURE_SPECS
                      if (shared / n / f"{n}.json").exists()}
    if not recordings:
        return
    tr = terminalreporter
    tr.section("mirrorgen recordings")
    total = 0.0
    for name, s in recordings.items():
        total += s["seconds"]
        tr.write_line(
            f"{name:14s} {s['task']:18s} demos={s['demos']:3d} attempts={s['attempts']:3d} "
            f"success={s['success_rate']:.0%} steps={s['steps']:5d} "
            f"time={s['seconds']:6.1f}s ({s['seconds'] / s['demos']:.2f}s/demo)")
    wall = _RECORDER.wall if _RECORDER is not None else None
    line = f"recording time {total:.1f}s summed"
    if wall is not None and _RECORDER.futures:
        line += f", {wall:.1f}s wall with {len(_RECORDER.futures)} recordings in parallel workers"
    tr.write_line(line)
