"""robomimic's own tools as clients of every task's twin (issue #31).

Each task's recording (one per task family that replays, docs/tasks.md) is mirrored with default
settings (``mirrorgen mirror SRC TWIN -q``), and MimicGen's robomimic (the playback venv,
``tests/venv_fixtures.py::playback_env``) runs on the source and on the twin, through
``tests/robomimic_clients.py``, on the first ``N_DEMOS`` demos:

* ``playback_dataset.py --use-actions``, robosuite's success check read after every step
  (success at any step, as robomimic counts it): the twin's rate must be at least the source's.
  Where it is not, :data:`MEASURED` holds the measured rates and why, the test asserts exactly
  those (a change either way shows), and docs/tasks.md says so; where the reason is the arm
  (a twin that needs mirrorgen's own replay), the twin's demos must carry
  ``mirrorgen_first_action``, the marker of that replay;
* ``dataset_states_to_obs.py`` (``--done_mode 2 --exclude-next-obs``): every low-dim key it
  re-extracts from the file's ``states`` and ``model_file`` against the file's own ``obs/``,
  max abs error per column; the twin's may exceed the source's by 1e-9, by 2e-6 in the
  ``obs/object`` components robosuite computes in float32 (``robot_checks.tolerances``). Where
  the script fails on the source itself (:data:`CLIENT_FAILS`), it must fail alike on the twin.

The docs table ("robomimic's own playback of twins" in docs/tasks.md) is generated from these
numbers: ``MIRRORGEN_UPDATE_DOCS=1`` writes it; a plain run checks its success and
``mirrorgen_first_action`` columns and prints the table.
"""
from __future__ import annotations

import json
import os
import re
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from robot_checks import planned_layouts, tolerances  # noqa: E402
from venvs import run  # noqa: E402

pytestmark = pytest.mark.sim

RUNNER = Path(__file__).with_name("robomimic_clients.py")
DOC = Path(__file__).resolve().parent.parent / "docs" / "tasks.md"
N_DEMOS = 2
#: one recording per task family that replays (tests/conftest.py FIXTURE_SPECS), mirrored with
#: default settings; case -> (fixture, extra ``mirror`` arguments)
CASES = {name: (name, ()) for name in (
    "lift_lowdim", "stack_lowdim", "square_lowdim", "pickplacecan", "door", "square_d0", "stackthree_d1",
    "threading_d0_jaco", "lift_ur5e", "lift_kinova3", "lift_iiwa", "twoarmlift")}
#: and the Jaco's Threading_D0 with --arm mirror-image, whose twins keep init_qpos (docs/tasks.md)
CASES["threading_d0_jaco+mirror-image"] = ("threading_d0_jaco", ("--arm", "mirror-image"))
#: case -> (source's, twin's success rate in robomimic's playback, why) where the twin's is
#: lower; "arm:" reasons are twins that need mirrorgen's own replay (``mirrorgen_first_action``)
MEASURED = {
    "pickplacecan": (1.0, 0.0, "check: robosuite's PickPlace check gives each object the quadrant of bin2 its id "
                               "says (not_in_bin), which the reflection puts on the other side; validate --replay "
                               "judges twins at their reflection (100%)"),
    "threading_d0_jaco": (1.0, 0.0, "arm: robosuite's OSC holds init_qpos in its null space, 3.9 rad (joint 4) "
                                    "from the twin's posture (the joint map's q_ref is far from init_qpos), and the "
                                    "twin leaves its path before the grasp; validate --replay starts in the twin's "
                                    "own world (100%)"),
}
#: case -> how robomimic's dataset_states_to_obs fails on the source itself (and so on the twin)
CLIENT_FAILS = {"stack_lowdim": "TypeError: Stack.reward() missing 1 required positional argument: 'action'"}
#: robosuite's check is not what the recorded demos do (docs/tasks.md "Tested tasks")
NOTES = {"door": "robosuite's check is the door opened (hinge > 0.3); the demos turn the handle only"}
TABLE_MARK = re.compile(r"(<!-- robomimic-clients-table: .*? -->\n)(.*?)(<!-- /robomimic-clients-table -->)", re.S)


def _clients(env: dict, command: str, paths: list[Path], cwd: Path, outputs: list[str] = ()) -> dict[str, list]:
    """robomimic_clients.py COMMAND on every file in one process: file -> its JSON lines."""
    args = ["--dataset", *paths, "--n", N_DEMOS] + (["--output", *outputs] if outputs else [])
    proc = run([env["python"], RUNNER, command, *args], timeout=1200, check=False, cwd=cwd)
    lines: dict[str, list] = {str(p): [] for p in paths}
    for line in proc.stdout.splitlines():
        if line.startswith('{"dataset"'):
            row = json.loads(line)
            lines[row["dataset"]].append(row)
    failed = any("error" in r for rows in lines.values() for r in rows)
    assert failed or proc.returncode == 0, \
        f"robomimic_clients.py {command} failed ({proc.returncode}): {proc.stderr[-3000:]}"
    return lines


def _mirror(src: Path, d: Path, args: tuple = ()) -> dict[str, Path]:
    """The source (linked into ``d``: dataset_states_to_obs writes beside its input) and its twin."""
    d.mkdir()
    (d / "source.hdf5").symlink_to(src)
    run([sys.executable, "-m", "mirrorgen", "mirror", src, d / "twin.hdf5", *args, "-q"], timeout=900)
    return {"source": d / "source.hdf5", "twin": d / "twin.hdf5"}


@pytest.fixture(scope="module")
def clients(request, playback_env, tmp_path_factory):
    """case -> {"source"/"twin": {"file", "playback": [row per demo], "extracted": row}}; a case
    whose recording is unavailable (no mimicgen) -> {"skipped": why}, whose mirror failed ->
    {"mirror_error": its output}. Two runner processes in all."""
    root, out, t0 = tmp_path_factory.mktemp("clients"), {}, time.perf_counter()
    for name, (fixture, args) in CASES.items():
        try:
            src = request.getfixturevalue(fixture)
        except pytest.skip.Exception as exc:
            out[name] = {"skipped": str(exc)}
            continue
        try:
            out[name] = {side: {"file": p} for side, p in _mirror(src, root / name, args).items()}
        except RuntimeError as exc:   # venvs.run: the command and its output
            out[name] = {"mirror_error": str(exc)}
    t1 = time.perf_counter()
    sides = [(name, side) for name, r in out.items() if "source" in r for side in ("source", "twin")]
    paths = [out[n][s]["file"] for n, s in sides]
    played = _clients(playback_env, "success", paths, root)
    t2 = time.perf_counter()
    extracted = _clients(playback_env, "states-to-obs", paths, root, [f"{s}_states_to_obs.hdf5" for _, s in sides])
    t3 = time.perf_counter()
    for (name, side), path in zip(sides, paths):
        rows = extracted[str(path)] or [{"error": "no output"}]
        out[name][side].update(playback=played[str(path)], extracted=rows[0])
    print(f"\nrobomimic clients: recordings + mirror {t1 - t0:.1f} s, playback {t2 - t1:.1f} s, "
          f"states_to_obs {t3 - t2:.1f} s ({len(paths)} files, {N_DEMOS} demos each)")
    return out


def _task(clients: dict, name: str) -> dict:
    r = clients[name]
    if "skipped" in r:
        pytest.skip(r["skipped"])
    assert "mirror_error" not in r, f"{name}: mirror failed: {r['mirror_error'][-3000:]}"
    return r


def _success_rate(side: dict) -> float:
    rows = side["playback"]
    bad = [r for r in rows if "error" in r]
    assert not bad, f"{side['file']}: robomimic playback failed: {bad[0]['error']}\n{bad[0]['traceback']}"
    assert len(rows) == N_DEMOS, f"{side['file']}: {len(rows)} demos played back, not {N_DEMOS}"
    return sum(r["success"] for r in rows) / len(rows)


def _first_action(path: Path) -> bool:
    """Whether every demo played carries ``mirrorgen_first_action`` (mirrorgen's own replay's first step)."""
    with h5py.File(path, "r") as f:
        demos = sorted(f["data"], key=lambda n: int(n[5:]))[:N_DEMOS]
        return all("mirrorgen_first_action" in f["data"][d].attrs for d in demos)


@pytest.mark.parametrize("name", CASES)
def test_playback_of_the_twin_succeeds_wherever_the_sources_does(clients, name):
    r = _task(clients, name)
    src, twin = _success_rate(r["source"]), _success_rate(r["twin"])
    first = _first_action(r["twin"]["file"])
    drift = {side: max(x["grip_site_off_states_mm"] for x in r[side]["playback"]) for side in ("source", "twin")}
    r["rates"] = {"source": src, "twin": twin, "first_action": first, "drift_mm": drift}
    print(f"\n{name}: robomimic playback --use-actions success, source {src:.0%}, twin {twin:.0%}; "
          f"mirrorgen_first_action {'set' if first else 'not set'}; grip site off the file's states, "
          f"source {drift['source']:.3f} mm, twin {drift['twin']:.3f} mm")
    per_demo = {side: [(x["demo"], x["success"]) for x in r[side]["playback"]] for side in ("source", "twin")}
    if name not in MEASURED:
        assert twin >= src, \
            f"{r['twin']['file']}: robomimic playback success twin {twin:.0%} < source {src:.0%}: {per_demo}"
        return
    m_src, m_twin, why = MEASURED[name]
    assert (src, twin) == (m_src, m_twin), (f"{r['twin']['file']}: robomimic playback success source {src:.0%}, "
                                            f"twin {twin:.0%}; measured {m_src:.0%} / {m_twin:.0%} ({why}): {per_demo}")
    assert first or not why.startswith("arm:"), f"{r['twin']['file']}: no mirrorgen_first_action, but {why}"


def _low_dim_errors(path: Path, extracted: Path) -> dict[str, dict[str, np.ndarray] | None]:
    """obs key -> {demo: max |file - re-extracted| per column} over the first N_DEMOS demos; None
    for a key the script did not write in the file's shape."""
    out: dict[str, dict | None] = {}
    with h5py.File(path, "r") as f, h5py.File(extracted, "r") as g:
        for demo in sorted(f["data"], key=lambda n: int(n[5:]))[:N_DEMOS]:
            for key, ds in f["data"][demo]["obs"].items():
                if ds.ndim != 2 or key.endswith(("_image", "_depth")):
                    continue
                got = g["data"][demo]["obs"].get(key)
                if got is None or got.shape != ds.shape:
                    out[key] = None
                elif out.setdefault(key, {}) is not None:
                    out[key][demo] = np.abs(ds[()].astype(np.float64) - got[()]).max(axis=0)
    return out


def _extraction_errors(side: dict) -> dict[str, dict[str, np.ndarray]]:
    row = side["extracted"]
    assert "error" not in row, \
        f"{side['file']}: dataset_states_to_obs failed: {row['error']}\n{row.get('traceback', '')}"
    errs = _low_dim_errors(side["file"], Path(row["output"]))
    missing = sorted(k for k, v in errs.items() if v is None)
    assert not missing, f"{side['file']}: dataset_states_to_obs did not write obs/{missing} as the file has them"
    return errs


@pytest.mark.parametrize("name", CASES)
def test_states_to_obs_reextracts_the_twin_as_closely_as_the_source(clients, name):
    r = _task(clients, name)
    if name in CLIENT_FAILS:
        for side in ("source", "twin"):
            got = r[side]["extracted"].get("error")
            assert got == CLIENT_FAILS[name], \
                f"{r[side]['file']}: dataset_states_to_obs gave {got!r}, not {CLIENT_FAILS[name]!r}"
        r["errors"] = None
        return
    src, twin = _extraction_errors(r["source"]), _extraction_errors(r["twin"])
    assert sorted(src) == sorted(twin), f"{r['twin']['file']}: obs keys {sorted(twin)}, source's {sorted(src)}"
    layouts = planned_layouts(r["source"]["file"])
    r["errors"] = {k: tuple(max(float(e.max()) for e in side[k].values()) for side in (src, twin)) for k in sorted(src)}
    print(f"\n{name}: dataset_states_to_obs max |file - re-extracted|, source / twin: "
          + ", ".join(f"{k} {a:.1e} / {b:.1e}" for k, (a, b) in r["errors"].items()))
    for key in sorted(src):
        ref = np.max(list(src[key].values()), axis=0)   # the source's worst, per column
        tol = tolerances(layouts, key, len(ref))
        for demo, err in twin[key].items():
            over = np.flatnonzero(err > ref + tol)
            assert not over.size, (f"{r['twin']['file']}: {demo}: obs/{key}[:, {over.tolist()}] re-extracted "
                                   f"{err[over].max():.3e} off, the source's {ref[over].max():.3e} "
                                   f"(+{tol[over].max():.0e} allowed)")


def _row(name: str, r: dict) -> str:
    with h5py.File(r["source"]["file"], "r") as f:
        kw = json.loads(f["data"].attrs["env_args"])
    robots = kw["env_kwargs"]["robots"]
    robots = ", ".join(robots) if isinstance(robots, list) else robots
    if CASES[name][1]:
        robots += f" (`{' '.join(CASES[name][1])}`)"
    p, errs = r["rates"], r["errors"]
    worst = "fails on the source alike: " + CLIENT_FAILS[name].split(": ", 1)[1] if errs is None else \
        "{:.0e} / {:.0e}".format(max(a for a, _ in errs.values()), max(b for _, b in errs.values()))
    note = MEASURED[name][2].split(": ", 1)[1] if name in MEASURED else NOTES.get(name, "-")
    return (f"| {kw['env_name']} | {robots} | {p['source']:.0%} / {p['twin']:.0%} | "
            f"{'set' if p['first_action'] else '-'} | {p['drift_mm']['source']:.2f} / {p['drift_mm']['twin']:.2f} mm | "
            f"{worst} | {note} |")


def test_docs_table(clients):
    """docs/tasks.md's table from the numbers above (run with the tests above)."""
    done = {n: r for n, r in clients.items() if "rates" in r and "errors" in r}
    if len(done) < 2:
        pytest.skip("needs the tests above in the same run")
    table = ("| task | robot | robomimic playback success, sources / twins | `mirrorgen_first_action` | "
             "grip site off the file's states, source / twin (worst step) | "
             "`dataset_states_to_obs`, worst low-dim error, source / twin | why the twin's rate differs |\n"
             "|---|---|---|---|---|---|---|\n"
             + "\n".join(_row(n, r) for n, r in done.items()) + "\n")
    print(f"\nrobomimic's own playback of twins ({N_DEMOS} demos each):\n{table}")
    text = DOC.read_text()
    m = TABLE_MARK.search(text)
    assert m, "docs/tasks.md has no robomimic-clients-table markers"
    if os.environ.get("MIRRORGEN_UPDATE_DOCS") == "1":
        DOC.write_text(text[:m.start(2)] + table + text[m.end(2):])
        return

    def cells(ln):   # task, robot, success rates, mirrorgen_first_action
        return tuple(c.strip() for c in ln.split("|")[1:5])

    documented = {cells(ln) for ln in m.group(2).splitlines()[2:] if ln}
    for ln in table.splitlines()[2:]:
        assert cells(ln) in documented, \
            f"docs/tasks.md: {cells(ln)} not in its robomimic table (MIRRORGEN_UPDATE_DOCS=1 to regenerate)"
