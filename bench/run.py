"""`make bench`: mirrorgen's costs as ratios to floors measured side by side in the same run.

Input: real recorded Stack demos (two 84x84 cameras) tiled into large robomimic files
(:mod:`bench.synth`, cached in bench/.cache/). Every measurement is a fresh process (time and
peak memory, :mod:`bench.measure`); the floor and the tool run alternately, repeated, and the
median is taken, because on a shared machine load drifts during a run.

  mirror        `mirrorgen mirror` vs a plain h5py copy, same chunks/compression/order
                (:mod:`bench.floors`);
  mirror_zarr   `mirror --zarr` vs that copy plus writing the same arrays to zarr with the
                same chunks and codecs;
  workers       `mirror --workers 2` vs `--workers 1`;
  memory        peak RSS of `mirror` and `mirror --zarr` with the small and the large input;
  replay        `validate --replay` per demo vs a bare robosuite loop (:mod:`bench.replay`),
                without and with `--render` (vs a bare loop that renders the same cameras),
                `--workers 2` vs 1 (alternately, repeated), and robosuite.make calls per
                process (1 per worker; the parent builds none when there are workers);
  geometry      geometry-core micro-benchmarks vs numpy floors (:mod:`bench.geometry`);
  lerobot       the LeRobot export (``--lerobot``'s writer) vs encoding the same frames with the
                same codec and settings and writing the same parquet (:mod:`bench.lerobot`).

The page cache is not dropped (that needs root and disturbs other work): inputs are read warm
by the floor and the tool alike. Results: a table on stdout and JSON in bench/results/.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from bench import measure, synth

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
PY = sys.executable

TARGETS = {  # ratio (lower is better) or speed-up (higher is better)
    "mirror": ("<=", 1.3), "mirror_zarr": ("<=", 1.3), "replay": ("<=", 1.15), "replay_render": ("<=", 1.15),
    "mirror_workers": (">=", 1.8), "replay_workers": (">=", 1.8), "lerobot": ("<=", 1.2),
}


def _env(**extra) -> dict:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent), *filter(None, [env.get("PYTHONPATH")])])
    env.update(extra)
    return env


def _clean(*paths: Path) -> None:
    for p in paths:
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def _timed(label: str, cmd: list[str], log, **kw) -> dict:
    r = measure.run(cmd, env=kw.pop("env", None) or _env(), **kw)
    log(f"  {label:<28} {r['seconds']:7.2f} s  peak {r['maxrss_mb']:6.0f} MB (tree {r['tree_rss_mb']:6.0f} MB)")
    return r


def _summary(runs: list[dict]) -> dict:
    secs = [r["seconds"] for r in runs]
    return {"seconds_median": statistics.median(secs), "seconds": [round(s, 3) for s in secs],
            "maxrss_mb": round(max(r["maxrss_mb"] for r in runs), 1),
            "tree_rss_mb": round(max(r["tree_rss_mb"] for r in runs), 1)}


def bench_mirror(src: Path, work: Path, repeats: int, log) -> dict:
    """Floor and tool alternately, ``repeats`` rounds; medians."""
    cases = {
        "copy_floor": lambda o, z: [PY, "-m", "bench.floors", "copy", str(src), str(o)],
        "mirror": lambda o, z: [PY, "-m", "mirrorgen", "mirror", str(src), str(o), "-q"],
        "zarr_floor": lambda o, z: [PY, "-m", "bench.floors", "zarr", str(src), str(o), str(z)],
        "mirror_zarr": lambda o, z: [PY, "-m", "mirrorgen", "mirror", str(src), str(o), "--zarr", str(z), "-q"],
        "mirror_workers2": lambda o, z: [PY, "-m", "mirrorgen", "mirror", str(src), str(o), "--workers", "2", "-q"],
    }
    runs: dict[str, list[dict]] = {k: [] for k in cases}
    out, store = work / "out.hdf5", work / "out.zarr"
    for i in range(repeats):
        log(f" round {i + 1}/{repeats}")
        for name, cmd in cases.items():
            _clean(out, store)
            runs[name].append(_timed(name, cmd(out, store), log))
    _clean(out, store)
    return {k: _summary(v) for k, v in runs.items()}


def bench_lerobot(src: Path, work: Path, repeats: int, log) -> dict:
    """LeRobot export and its floor alternately, ``repeats`` rounds; medians."""
    out = work / "lerobot"
    cases = {"lerobot_floor": "floor", "lerobot_export": "export"}
    runs: dict[str, list[dict]] = {k: [] for k in cases}
    for i in range(repeats):
        log(f" round {i + 1}/{repeats}")
        for name, mode in cases.items():
            _clean(out)
            runs[name].append(_timed(name, [PY, "-m", "bench.lerobot", mode, str(src), str(out)], log))
            log(f"  {'':<28} {runs[name][-1]['cpu_seconds']:7.2f} s CPU")
    _clean(out)
    return {k: {**_summary(v), "cpu_seconds_median": statistics.median(r["cpu_seconds"] for r in v),
                "cpu_seconds": [round(r["cpu_seconds"], 3) for r in v]} for k, v in runs.items()}


def bench_memory(src: Path, work: Path, log) -> dict:
    out, store = work / "out.hdf5", work / "out.zarr"
    res = {}
    for name, extra in (("mirror", []), ("mirror_zarr", ["--zarr", str(store)])):
        _clean(out, store)
        res[name] = _summary([_timed(f"{name} (large)", [PY, "-m", "mirrorgen", "mirror", str(src), str(out),
                                                           *extra, "-q"], log)])
    _clean(out, store)
    return res


def bench_replay(twin: Path, work: Path, n: int, n_render: int, log, repeats: int = 1) -> dict:
    res: dict = {}
    makes = work / "makes.log"

    def tool(label, *extra, workers=1, n=n):
        _clean(makes, work / "kept.hdf5", work / "report.json")
        r = _timed(label, [PY, "-m", "mirrorgen", "validate", "--replay", str(twin), "--report",
                           str(work / "report.json"), "--limit", str(n), "--workers", str(workers), "-q", *extra],
                   log, env=_env(PYTHONPATH=os.pathsep.join([str(HERE / "_probe"), str(HERE.parent)]),
                                 MIRRORGEN_BENCH_MAKE_LOG=str(makes)))
        report = json.loads((work / "report.json").read_text())
        pids = makes.read_text().split() if makes.exists() else []
        per_proc = {p: pids.count(p) for p in set(pids)}
        # the parent builds no env with workers (a worker reports the env notes): 1 process per
        # worker, 1 env each
        return {"run": r, "per_demo": [d["seconds"] for d in report["demos"]],
                "success_rate": report["success_rate"], "env_builds": len(pids),
                "env_builds_per_process": sorted(per_proc.values())}

    def rounds(runs: list[dict]) -> dict:
        """Repeated tool runs as one case: median seconds; per-demo times of every round."""
        return {**_summary([t["run"] for t in runs]), "per_demo": [s for t in runs for s in t["per_demo"]],
                "success_rate": min(t["success_rate"] for t in runs),
                "env_builds": max(t["env_builds"] for t in runs),
                "env_builds_per_process": max((t["env_builds_per_process"] for t in runs), key=sum)}

    def bare(label, *extra, n=n):
        r = _timed(label, [PY, "-m", "bench.replay", str(twin), str(n), *extra], log)
        d = json.loads(r["stdout"])
        return {**_summary([r]), "per_demo": [x["seconds"] for x in d["demos"]],
                "success_rate": sum(x["success"] for x in d["demos"]) / len(d["demos"])}

    res["bare"] = bare("bare loop")
    # 1 and 2 workers alternately, so load drift on a shared machine hits both alike
    one, two = [], []
    for i in range(repeats):
        one.append(tool(f"validate --replay [{i + 1}/{repeats}]"))
        two.append(tool(f"validate --replay --workers 2 [{i + 1}/{repeats}]", workers=2))
    res["validate"] = rounds(one)
    res["bare_render"] = bare("bare loop, rendering", "--render", n=n_render)
    res["validate_render"] = rounds([tool("validate --replay --render -o", "--render", "-o",
                                          str(work / "kept.hdf5"), n=n_render)])
    res["validate_workers2"] = rounds(two)
    _clean(makes, work / "kept.hdf5", work / "report.json")
    for r in res.values():
        r["per_demo_median"] = statistics.median(r["per_demo"])
    return res


def _ratios(m: dict, replay: dict | None, lerobot: dict | None = None) -> dict:
    out = {}
    if lerobot:   # CPU time: both run on one core, and wall time on a shared machine is others' load too
        out["lerobot"] = lerobot["lerobot_export"]["cpu_seconds_median"] / lerobot["lerobot_floor"]["cpu_seconds_median"]
        out["lerobot_wall"] = lerobot["lerobot_export"]["seconds_median"] / lerobot["lerobot_floor"]["seconds_median"]
    if m:
        out["mirror"] = m["mirror"]["seconds_median"] / m["copy_floor"]["seconds_median"]
        out["mirror_zarr"] = m["mirror_zarr"]["seconds_median"] / m["zarr_floor"]["seconds_median"]
        out["mirror_workers"] = m["mirror"]["seconds_median"] / m["mirror_workers2"]["seconds_median"]
    if replay:
        out["replay"] = replay["validate"]["per_demo_median"] / replay["bare"]["per_demo_median"]
        out["replay_render"] = replay["validate_render"]["per_demo_median"] / replay["bare_render"]["per_demo_median"]
        out["replay_workers"] = replay["validate"]["seconds_median"] / replay["validate_workers2"]["seconds_median"]
    return out


def _commit() -> str:
    try:
        c = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=HERE).stdout.strip()
        return c.strip() + ("-dirty" if dirty else "")
    except OSError:
        return ""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny inputs, one repeat (~2 min)")
    parser.add_argument("--demos", type=int, default=50, help="demos of the input the ratios are measured on")
    parser.add_argument("--large", type=int, default=200, help="demos of the large input (memory, rates)")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of the mirror cases (median)")
    parser.add_argument("--replay-demos", type=int, default=24,
                        help="demos of the replay cases (setup, ~3 s a process, is amortised over them)")
    parser.add_argument("--replay-repeats", type=int, default=2,
                        help="rounds of validate --replay with 1 and 2 workers, alternately (median)")
    parser.add_argument("--render-demos", type=int, default=3, help="demos of the --render cases (CPU rendering is slow)")
    parser.add_argument("--only", default="geometry,mirror,memory,replay,lerobot",
                        help="comma-separated parts: geometry, mirror, memory, replay, lerobot")
    args = parser.parse_args(argv)
    if args.quick:
        args.demos, args.large, args.repeats, args.replay_demos, args.render_demos = 8, 16, 1, 2, 1
        args.replay_repeats = 1
    parts = set(args.only.split(","))
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    t0 = time.perf_counter()
    load_before = os.getloadavg()
    work = synth.CACHE / "work"
    work.mkdir(parents=True, exist_ok=True)
    results: dict = {"parts": sorted(parts)}

    small = synth.tiled(args.demos, log)
    results["input"] = synth.describe(small)
    log(f"input: {args.demos} demos, {results['input']['steps']} steps, "
        f"{results['input']['uncompressed_bytes'] / 1e9:.2f} GB uncompressed, "
        f"{results['input']['file_bytes'] / 1e6:.0f} MB on disk")
    if "geometry" in parts:
        from bench import geometry

        log("geometry")
        results["geometry"] = geometry.run(20_000 if args.quick else 200_000, 3 if args.quick else 7)
    m = None
    if "mirror" in parts:
        log(f"mirror ({args.repeats} rounds, floor and tool alternately)")
        m = results["mirror"] = bench_mirror(small, work, args.repeats, log)
    if "memory" in parts:
        large = synth.tiled(args.large, log)
        results["input_large"] = synth.describe(large)
        log(f"memory: large input {args.large} demos, {results['input_large']['uncompressed_bytes'] / 1e9:.2f} GB "
            f"uncompressed")
        results["memory_large"] = bench_memory(large, work, log)
    replay = None
    if "replay" in parts:
        twin = work / "twin.hdf5"
        _clean(twin)
        subprocess.run([PY, "-m", "mirrorgen", "mirror", str(small), str(twin), "-q"], check=True, env=_env())
        log(f"replay ({args.replay_demos} demos of the twin, {args.render_demos} with --render)")
        replay = results["replay"] = bench_replay(twin, work, args.replay_demos, args.render_demos, log,
                                                  args.replay_repeats)
    lerobot = None
    if "lerobot" in parts:
        log(f"lerobot ({args.repeats} rounds, floor and export alternately)")
        lerobot = results["lerobot"] = bench_lerobot(small, work, args.repeats, log)
    results["ratios"] = _ratios(m, replay, lerobot)
    results["seconds"] = round(time.perf_counter() - t0, 1)
    results["loadavg"] = {"before": load_before, "after": os.getloadavg()}
    results.update(commit=_commit(), machine=platform.platform(), cpus=os.cpu_count(),
                   python=platform.python_version(), created=datetime.now(timezone.utc).isoformat(timespec="seconds"))
    from mirrorgen import __version__

    results["version"] = __version__
    print_table(results, log)
    RESULTS.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = RESULTS / f"bench-{results['commit'] or 'nocommit'}-{stamp}{'-quick' if args.quick else ''}.json"
    out.write_text(json.dumps(results, indent=2))
    log(f"wrote {out.relative_to(HERE.parent)} ({results['seconds']:.0f} s)")
    return 0


def print_table(r: dict, log) -> None:
    inp = r["input"]
    log("")
    log(f"mirrorgen {r['version']} ({r['commit']}), {r['cpus']} cpus, load {r['loadavg']['before'][0]:.1f} -> "
        f"{r['loadavg']['after'][0]:.1f}")
    log(f"{'case':<34}{'tool s':>9}{'floor s':>9}{'ratio':>8}{'target':>9}  ok")

    def row(name, tool, floor, key):
        ratio = r["ratios"][key]
        op, want = TARGETS[key]
        ok = ratio <= want if op == "<=" else ratio >= want
        log(f"{name:<34}{tool:>9.2f}{floor:>9.2f}{ratio:>8.2f}{op + str(want):>9}  {'yes' if ok else 'NO'}")

    m = r.get("mirror")
    if m:
        row(f"mirror ({inp['demos']} demos)", m["mirror"]["seconds_median"], m["copy_floor"]["seconds_median"],
            "mirror")
        row("mirror --zarr", m["mirror_zarr"]["seconds_median"], m["zarr_floor"]["seconds_median"], "mirror_zarr")
        row("mirror --workers 2 (speed-up vs 1)", m["mirror_workers2"]["seconds_median"],
            m["mirror"]["seconds_median"], "mirror_workers")
    lr = r.get("lerobot")
    if lr:
        row(f"--lerobot export ({inp['demos']} demos), CPU s", lr["lerobot_export"]["cpu_seconds_median"],
            lr["lerobot_floor"]["cpu_seconds_median"], "lerobot")
        log(f"{'  (wall s)':<34}{lr['lerobot_export']['seconds_median']:>9.2f}{lr['lerobot_floor']['seconds_median']:>9.2f}"
            f"{r['ratios']['lerobot_wall']:>8.2f}")
    rp = r.get("replay")
    if rp:
        row("validate --replay, per demo", rp["validate"]["per_demo_median"], rp["bare"]["per_demo_median"], "replay")
        row("validate --replay --render, per demo", rp["validate_render"]["per_demo_median"],
            rp["bare_render"]["per_demo_median"], "replay_render")
        row("validate --replay --workers 2 (speed-up)", rp["validate_workers2"]["seconds_median"],
            rp["validate"]["seconds_median"], "replay_workers")
    if m:
        mb = inp["uncompressed_bytes"] / 1e6
        log("")
        log(f"rates ({inp['demos']} demos, {mb:.0f} MB uncompressed): "
            + ", ".join(f"{k} {inp['demos'] / v['seconds_median']:.1f} demos/s {mb / v['seconds_median']:.0f} MB/s"
                        for k, v in m.items()))
    lg = r.get("memory_large")
    if m or lg:
        log("")
        log(f"peak RSS (MB; largest demo {inp['largest_demo_bytes'] / 1e6:.1f} MB, target <= largest demo + 300)")
        for k in ("mirror", "mirror_zarr", "mirror_workers2", "copy_floor", "zarr_floor"):
            small = m[k]["maxrss_mb"] if m and k in m else None
            large = lg[k]["maxrss_mb"] if lg and k in lg else None
            tree = m[k]["tree_rss_mb"] if m and k in m else None
            log(f"  {k:<18} {inp['demos']} demos: {small if small is not None else '-':>7}"
                + (f"  {r['input_large']['demos']} demos: {large:>7}" if large is not None else "")
                + (f"  (all processes {tree})" if k == "mirror_workers2" and tree else ""))
    if rp:
        log("")
        log("replay env builds (robosuite.make) per process: " + ", ".join(
            f"{k} {v['env_builds_per_process']}" for k, v in rp.items() if "env_builds_per_process" in v))
        log("replay success: " + ", ".join(f"{k} {v['success_rate']:.0%}" for k, v in rp.items()))
    g = r.get("geometry")
    if g:
        log("")
        log(f"geometry (T={g['steps']}): " + ", ".join(f"{k} {v['ratio']:.2f}x numpy" for k, v in g["cases"].items()))


if __name__ == "__main__":
    raise SystemExit(main())
