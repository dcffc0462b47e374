"""`make bench`: mirrorgen's costs as ratios to floors measured side by side in the same run.

Input: real recorded Stack demos (two 84x84 cameras) tiled into large robomimic files
(:mod:`bench.synth`, cached in bench/.cache/). Every measurement is a fresh process (time and
peak memory, :mod:`bench.measure`); the floor and the tool run alternately, repeated, and the
median is taken, because on a shared machine load drifts during a run.

  mirror        `mirrorgen mirror` vs a plain h5py copy, same chunks/compression/order
                (:mod:`bench.floors`), on both kinds of input (:data:`bench.synth.KINDS`:
                uncompressed and gzip) at 50 and 500 demos; `mirror --zarr` vs that copy plus
                writing the same arrays to zarr with the same chunks and codecs; peak RSS;
  workers       `mirror --workers 2` and 4 vs one process: on 200 gzip demos (the curve) and
                on the uncompressed input (where mirror must choose one process itself);
  startup       `inspect` of the shipped sample, and `mirror` of a small low-dim file vs the
                copy floor (start-up dominates both);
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

TARGETS = {  # ratio (lower is better), speed-up (higher is better) or seconds
    "mirror_plain": ("<=", 1.3), "mirror_plain_large": ("<=", 1.15), "mirror_gzip": ("<=", 1.2),
    "mirror_gzip_large": ("<=", 1.2), "mirror_zarr": ("<=", 1.3),
    "workers_gzip": (">=", 1.7), "workers_plain": (">=", 1.0),
    "startup_inspect_s": ("<=", 0.4), "startup_mirror": ("<=", 2.0),
    "replay": ("<=", 1.15), "replay_render": ("<=", 1.15), "replay_workers": (">=", 1.8), "lerobot": ("<=", 1.2),
}


def _env(**extra) -> dict:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent), *filter(None, [env.get("PYTHONPATH")])])
    env.update(extra)
    return env


def _compile_sources() -> None:
    """Byte-compile the project's sources first, as ``pip install`` does: an editable checkout
    under ``PYTHONDONTWRITEBYTECODE`` would otherwise compile every mirrorgen module from source
    in every measured process (about 0.1 s of start-up that no installed copy pays)."""
    import compileall

    for folder in ("mirrorgen", "cli", "validators", "bench"):
        compileall.compile_dir(str(HERE.parent / folder), quiet=1)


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


def warm(path: Path, block: int = 1 << 24) -> bool:
    """Read ``path`` once so that every case finds it in the page cache, as the first case would
    otherwise be the only one to read it from disk (a 500-demo floor once took 24.1 s cold and
    10.7 s warm). Skipped (False) for inputs larger than a third of the available memory."""
    try:
        with open("/proc/meminfo") as f:
            available = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration, ValueError):
        return False
    if path.stat().st_size > available // 3:
        return False
    with open(path, "rb", buffering=0) as f:
        buf = bytearray(block)
        while f.readinto(buf):
            pass
    return True


def alternate(cases: dict, work: Path, repeats: int, log, src: Path | None = None) -> dict:
    """Each case ``name -> argv(out, store)`` run in turn, ``repeats`` rounds (so load drift on
    a shared machine hits every case alike), each round starting one case further on (so no
    case always runs in the same place of a round: a place had a bias of its own, measured as
    a one-process run 10% slower when it always ran third); per case the median and peak
    memory. The input ``src`` is read into the page cache first (:func:`warm`), and before
    each case the last one's output is deleted and the disk's queue flushed (``sync``), so no
    case pays for another's writes."""
    runs: dict[str, list[dict]] = {k: [] for k in cases}
    out, store = work / "out.hdf5", work / "out.zarr"
    if src is not None and warm(src):
        log(f" input read into the page cache first ({src.stat().st_size / 1e9:.2f} GB)")
    names = list(cases)
    for i in range(repeats):
        log(f" round {i + 1}/{repeats}")
        for name in names[i % len(names):] + names[:i % len(names)]:
            _clean(out, store)
            os.sync()
            runs[name].append(_timed(name, cases[name](out, store), log))
    _clean(out, store)
    return {k: _summary(v) for k, v in runs.items()}


def _mirror_cmd(src: Path, *extra: str):
    return lambda o, z: [PY, "-m", "mirrorgen", "mirror", str(src), str(o), "-q",
                         *[str(z) if a == "{zarr}" else a for a in extra]]


def _floor_cmd(src: Path, kind: str = "copy"):
    return lambda o, z: [PY, "-m", "bench.floors", kind, str(src), str(o), *([str(z)] if kind == "zarr" else [])]


def bench_mirror(src: Path, work: Path, repeats: int, log, *, zarr: bool = False, workers: bool = False) -> dict:
    """``mirror`` and its copy floor (optionally ``--zarr`` and its floor, ``--workers 2``)."""
    cases = {"copy_floor": _floor_cmd(src), "mirror": _mirror_cmd(src)}
    if zarr:
        cases.update(zarr_floor=_floor_cmd(src, "zarr"), mirror_zarr=_mirror_cmd(src, "--zarr", "{zarr}"))
    if workers:
        cases["mirror_workers2"] = _mirror_cmd(src, "--workers", "2")
    return alternate(cases, work, repeats, log, src)


def bench_workers(src: Path, work: Path, repeats: int, log, counts=(1, 2, 4)) -> dict:
    """The workers curve: ``mirror --workers N`` for each N, alternately."""
    return alternate({f"workers{n}": _mirror_cmd(src, "--workers", str(n)) for n in counts}, work, repeats, log,
                     src)


def bench_startup(work: Path, repeats: int, log) -> dict:
    """Start-up: ``inspect`` of the shipped sample (seconds), and ``mirror`` of a small low-dim
    file (the sample without its images) against the copy floor. Minimum over rounds: start-up
    is a latency, and the minimum is the run the machine's other load disturbed least."""
    sample = HERE.parent / "mirrorgen" / "data" / "sample_stack.hdf5"
    lowdim = synth.lowdim(sample)
    cases = {"inspect": lambda o, z: [PY, "-m", "mirrorgen", "inspect", str(sample)],
             "copy_floor": _floor_cmd(lowdim), "mirror": _mirror_cmd(lowdim)}
    runs: dict[str, list[dict]] = {k: [] for k in cases}
    out = work / "out.hdf5"
    for _ in range(repeats):
        for name, cmd in cases.items():
            _clean(out)
            runs[name].append(measure.run(cmd(out, None), env=_env()))
    _clean(out)
    res = {k: {**_summary(v), "seconds_min": min(r["seconds"] for r in v)} for k, v in runs.items()}
    for k, v in res.items():
        log(f"  {k:<28} min {v['seconds_min']:.3f} s, median {v['seconds_median']:.3f} s")
    return res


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


def _ratio(m: dict | None, tool: str, floor: str) -> float | None:
    """The median of the rounds' own ratios: each round's ``tool`` run against the ``floor`` run
    beside it (:func:`alternate`), so that the machine's drift over a run, which moves its speed
    by more than the targets' margins between minutes, cancels within each pair instead of
    mixing slow rounds of one case with fast rounds of the other."""
    if not (m and tool in m and floor in m):
        return None
    return statistics.median(t / f for t, f in zip(m[tool]["seconds"], m[floor]["seconds"]))


def _ratios(r: dict) -> dict:
    out: dict = {}
    lerobot, replay, st = r.get("lerobot"), r.get("replay"), r.get("startup")
    if lerobot:   # CPU time: both run on one core, and wall time on a shared machine is others' load too
        out["lerobot"] = lerobot["lerobot_export"]["cpu_seconds_median"] / lerobot["lerobot_floor"]["cpu_seconds_median"]
        out["lerobot_wall"] = lerobot["lerobot_export"]["seconds_median"] / lerobot["lerobot_floor"]["seconds_median"]
    for kind in synth.KINDS:
        out[f"mirror_{kind}"] = _ratio(r.get(f"mirror_{kind}"), "mirror", "copy_floor")
        out[f"mirror_{kind}_large"] = _ratio(r.get(f"mirror_{kind}_large"), "mirror", "copy_floor")
    out["mirror_zarr"] = _ratio(r.get("mirror_gzip"), "mirror_zarr", "zarr_floor")
    out["workers_plain"] = _ratio(r.get("mirror_plain"), "mirror", "mirror_workers2")
    w = r.get("workers")
    if w:
        out["workers_gzip"] = _ratio(w, "workers1", "workers2")
        out["workers_curve"] = {k: round(_ratio(w, "workers1", k), 3) for k in w}
    if st:
        out["startup_inspect_s"] = st["inspect"]["seconds_min"]
        out["startup_mirror"] = st["mirror"]["seconds_min"] / st["copy_floor"]["seconds_min"]
    if replay:
        out["replay"] = replay["validate"]["per_demo_median"] / replay["bare"]["per_demo_median"]
        out["replay_render"] = replay["validate_render"]["per_demo_median"] / replay["bare_render"]["per_demo_median"]
        out["replay_workers"] = replay["validate"]["seconds_median"] / replay["validate_workers2"]["seconds_median"]
    return {k: v for k, v in out.items() if v is not None}


def _commit() -> str:
    try:
        c = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=HERE).stdout.strip()
        return c.strip() + ("-dirty" if dirty else "")
    except OSError:
        return ""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny inputs, one repeat (~3 min)")
    parser.add_argument("--demos", type=int, default=50, help="demos of the small inputs (both kinds)")
    parser.add_argument("--large", type=int, default=500, help="demos of the large inputs (both kinds)")
    parser.add_argument("--workers-demos", type=int, default=200, help="gzip demos of the workers curve")
    parser.add_argument("--repeats", type=int, default=5, help="rounds of the small mirror cases (median)")
    parser.add_argument("--large-repeats", type=int, default=2, help="rounds of the large cases")
    parser.add_argument("--workers-repeats", type=int, default=3,
                        help="rounds of the workers curve (two CPU-bound processes feel the host's other load "
                             "more than one: its rounds scatter most)")
    parser.add_argument("--startup-repeats", type=int, default=7, help="rounds of the start-up cases (minimum)")
    parser.add_argument("--replay-demos", type=int, default=24,
                        help="demos of the replay cases (setup, ~3 s a process, is amortised over them)")
    parser.add_argument("--replay-repeats", type=int, default=2,
                        help="rounds of validate --replay with 1 and 2 workers, alternately (median)")
    parser.add_argument("--render-demos", type=int, default=3, help="demos of the --render cases (CPU rendering is slow)")
    parser.add_argument("--markdown", metavar="RESULTS_JSON",
                        help="print the README's tables from a results file, and stop")
    parser.add_argument("--json", action="store_true",
                        help="print the results as JSON on stdout (the log and table go to stderr)")
    parser.add_argument("--kinds", default=",".join(synth.KINDS),
                        help="input kinds of the mirror part (gzip,plain): re-measure one kind alone")
    parser.add_argument("--only", default="startup,geometry,mirror,workers,replay,lerobot",
                        help="comma-separated parts: startup, geometry, mirror, workers, replay, lerobot")
    return parser


def _kinds(args) -> list[str]:
    kinds = [k for k in args.kinds.split(",") if k]
    unknown = [k for k in kinds if k not in synth.KINDS]
    if unknown:
        raise SystemExit(f"bench: --kinds: unknown {', '.join(unknown)} (kinds: {', '.join(synth.KINDS)})")
    return kinds


def _inputs(args, parts: set[str], log) -> dict[str, Path]:
    """The inputs the chosen parts need (built and cached on first use), described in the log."""
    want = {}
    if "mirror" in parts:
        for kind in _kinds(args):
            want[f"{kind}"] = (args.demos, kind)
            want[f"{kind}_large"] = (args.large, kind)
    if "workers" in parts:
        want["workers"] = (args.workers_demos, "gzip")
    if {"replay", "lerobot"} & parts:
        want["gzip"] = (args.demos, "gzip")
    paths = {}
    for key, (n, kind) in want.items():
        paths[key] = synth.tiled(n, log, kind=kind)
    return paths


def _run_parts(args, parts: set[str], inputs: dict[str, Path], work: Path, log) -> dict:
    results: dict = {"inputs": {k: synth.describe(v) for k, v in inputs.items()}}
    for k, d in results["inputs"].items():
        log(f"input {k}: {d['demos']} demos, {d['steps']} steps, {d['uncompressed_bytes'] / 1e9:.2f} GB "
            f"uncompressed, {d['file_bytes'] / 1e6:.0f} MB on disk")
    if "startup" in parts:
        log(f"startup ({args.startup_repeats} rounds)")
        results["startup"] = bench_startup(work, args.startup_repeats, log)
    if "geometry" in parts:
        from bench import geometry

        log("geometry")
        results["geometry"] = geometry.run(20_000 if args.quick else 200_000, 3 if args.quick else 7)
    if "mirror" in parts:
        for kind in _kinds(args):
            log(f"mirror, {kind} input ({args.repeats} rounds, floor and tool alternately)")
            results[f"mirror_{kind}"] = bench_mirror(inputs[kind], work, args.repeats, log, zarr=kind == "gzip",
                                                     workers=kind == "plain")
            log(f"mirror, {kind} input, large ({args.large_repeats} rounds)")
            results[f"mirror_{kind}_large"] = bench_mirror(inputs[f"{kind}_large"], work, args.large_repeats, log)
    if "workers" in parts:
        log(f"workers curve, {args.workers_demos} gzip demos ({args.workers_repeats} rounds)")
        results["workers"] = bench_workers(inputs["workers"], work, args.workers_repeats, log)
    if "replay" in parts:
        twin = work / "twin.hdf5"
        _clean(twin)
        subprocess.run([PY, "-m", "mirrorgen", "mirror", str(inputs["gzip"]), str(twin), "-q"], check=True, env=_env())
        log(f"replay ({args.replay_demos} demos of the twin, {args.render_demos} with --render)")
        results["replay"] = bench_replay(twin, work, args.replay_demos, args.render_demos, log, args.replay_repeats)
    if "lerobot" in parts:
        log(f"lerobot ({args.repeats} rounds, floor and export alternately)")
        results["lerobot"] = bench_lerobot(inputs["gzip"], work, args.repeats, log)
    return results


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.markdown:
        print(markdown(json.loads(Path(args.markdown).read_text())))
        return 0
    if args.quick:
        args.demos, args.large, args.workers_demos, args.repeats, args.large_repeats = 8, 16, 16, 1, 1
        args.workers_repeats = 1
        args.startup_repeats, args.replay_demos, args.render_demos, args.replay_repeats = 3, 2, 1, 1
    parts = set(args.only.split(","))
    stream = sys.stderr if args.json else sys.stdout
    log = lambda msg: print(msg, flush=True, file=stream)  # noqa: E731
    t0 = time.perf_counter()
    load_before = os.getloadavg()
    work = synth.CACHE / "work"
    work.mkdir(parents=True, exist_ok=True)
    inputs = _inputs(args, parts, log)
    _compile_sources()
    results = {"parts": sorted(parts), **_run_parts(args, parts, inputs, work, log)}
    results["ratios"] = _ratios(results)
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
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


def markdown(r: dict) -> str:
    """The README's tables (one per input kind, then workers and start-up) from a results JSON:
    ``python -m bench.run --markdown bench/results/FILE.json``."""
    ratios, lines = r["ratios"], []
    for kind, title in (("plain", "uncompressed input"), ("gzip", "gzip input")):
        rows = []
        for suffix in ("", "_large"):
            part = f"mirror_{kind}{suffix}"
            if part not in r:
                continue
            d, m = r["inputs"][f"{kind}{suffix}"], r[part]
            t, fl = m["mirror"]["seconds_median"], m["copy_floor"]["seconds_median"]
            rows.append(f"| {d['demos']} demos, {d['uncompressed_bytes'] / 1e9:.2f} GB | {fl:.2f} s | {t:.2f} s "
                        f"({d['uncompressed_bytes'] / 1e6 / t:.0f} MB/s) | **{ratios[part]:.2f}** "
                        f"(<= {TARGETS[part][1]}) | {m['mirror']['maxrss_mb']:.0f} MB |")
        if kind == "gzip" and "mirror_zarr" in ratios:
            m = r["mirror_gzip"]
            rows.append(f"| `--zarr`, {r['inputs']['gzip']['demos']} demos | {m['zarr_floor']['seconds_median']:.2f} s "
                        f"(zarr floor) | {m['mirror_zarr']['seconds_median']:.2f} s | **{ratios['mirror_zarr']:.2f}** "
                        f"(<= {TARGETS['mirror_zarr'][1]}) | {m['mirror_zarr']['maxrss_mb']:.0f} MB |")
        if rows:
            lines += [f"| {title} | copy floor | `mirror` | ratio | peak RSS |", "|---|---|---|---|---|", *rows, ""]
    if "workers_curve" in ratios:
        curve = ", ".join(f"{k[7:]} workers {v:.2f}x" for k, v in ratios["workers_curve"].items())
        lines.append(f"- `--workers` on {r['inputs']['workers']['demos']} gzip demos: {curve} "
                     f"(target for 2: >= {TARGETS['workers_gzip'][1]}).")
    if "workers_plain" in ratios:
        lines.append(f"- `--workers 2` on uncompressed input: {ratios['workers_plain']:.2f}x of one process "
                     "(mirror chooses one process there, and says so).")
    if "startup_inspect_s" in ratios:
        st = r["startup"]
        lines.append(f"- Start-up: `inspect` of the shipped sample {ratios['startup_inspect_s']:.2f} s (<= 0.4); "
                     f"`mirror` of a small low-dim file {st['mirror']['seconds_min']:.2f} s, "
                     f"{ratios['startup_mirror']:.2f}x its copy floor (<= 2).")
    lines.append("- Times are medians of the rounds; a ratio is the median of each round's own ratio (the tool "
                 "against the floor run beside it).")
    lines.append(f"- Run: commit {r['commit']}, {r['created']}, load {r['loadavg']['before'][0]:.1f} -> "
                 f"{r['loadavg']['after'][0]:.1f}, {r['seconds'] / 60:.0f} min.")
    return "\n".join(lines)


def _met(key: str, value: float) -> bool:
    op, want = TARGETS[key]
    return value <= want if op == "<=" else value >= want


def print_table(r: dict, log) -> None:
    log("")
    log(f"mirrorgen {r['version']} ({r['commit']}), {r['cpus']} cpus, load {r['loadavg']['before'][0]:.1f} -> "
        f"{r['loadavg']['after'][0]:.1f}")
    log(f"{'case':<44}{'tool s':>9}{'floor s':>9}{'ratio':>8}{'target':>9}  ok")
    log("(times: medians of the rounds; ratio: the median of each round's tool time over the floor beside it)")
    ratios = r["ratios"]

    def row(name, tool, floor, key):
        if key not in ratios:
            return
        op, want = TARGETS[key]
        log(f"{name:<44}{tool:>9.2f}{floor:>9.2f}{ratios[key]:>8.2f}{op + str(want):>9}  "
            f"{'yes' if _met(key, ratios[key]) else 'NO'}")

    med = lambda part, case: r[part][case]["seconds_median"]  # noqa: E731
    inputs = r["inputs"]
    for kind in ("plain", "gzip"):
        for suffix in ("", "_large"):
            part = f"mirror_{kind}{suffix}"
            if part in r:
                d = inputs[f"{kind}{suffix}"]
                label = f"mirror, {'uncompressed' if kind == 'plain' else 'gzip'} {d['demos']} demos " \
                        f"({d['uncompressed_bytes'] / 1e9:.1f} GB)"
                row(label, med(part, "mirror"), med(part, "copy_floor"), part)
    if "mirror_gzip" in r:
        row("mirror --zarr (gzip, vs zarr floor)", med("mirror_gzip", "mirror_zarr"), med("mirror_gzip", "zarr_floor"),
            "mirror_zarr")
    if "mirror_plain" in r:
        row("--workers 2 vs 1, uncompressed (speed-up)", med("mirror_plain", "mirror_workers2"),
            med("mirror_plain", "mirror"), "workers_plain")
    if "workers" in r:
        row(f"--workers 2 vs 1, {inputs['workers']['demos']} gzip demos (speed-up)", med("workers", "workers2"),
            med("workers", "workers1"), "workers_gzip")
        log(f"{'  workers curve (speed-up)':<44}" + ", ".join(f"{k[7:]}: {v:.2f}x" for k, v in ratios["workers_curve"].items()))
    st = r.get("startup")
    if st:
        row("inspect, shipped sample (s, minimum)", st["inspect"]["seconds_min"], 0.0, "startup_inspect_s")
        row("mirror, small low-dim file (minimum)", st["mirror"]["seconds_min"], st["copy_floor"]["seconds_min"],
            "startup_mirror")
    lr = r.get("lerobot")
    if lr:
        row("--lerobot export (gzip input), CPU s", lr["lerobot_export"]["cpu_seconds_median"],
            lr["lerobot_floor"]["cpu_seconds_median"], "lerobot")
    rp = r.get("replay")
    if rp:
        row("validate --replay, per demo", rp["validate"]["per_demo_median"], rp["bare"]["per_demo_median"], "replay")
        row("validate --replay --render, per demo", rp["validate_render"]["per_demo_median"],
            rp["bare_render"]["per_demo_median"], "replay_render")
        row("validate --replay --workers 2 (speed-up)", rp["validate_workers2"]["seconds_median"],
            rp["validate"]["seconds_median"], "replay_workers")
    _print_memory(r, log)
    if rp:
        log("replay env builds (robosuite.make) per process: " + ", ".join(
            f"{k} {v['env_builds_per_process']}" for k, v in rp.items() if "env_builds_per_process" in v))
        log("replay success: " + ", ".join(f"{k} {v['success_rate']:.0%}" for k, v in rp.items()))
    g = r.get("geometry")
    if g:
        log(f"geometry (T={g['steps']}): " + ", ".join(f"{k} {v['ratio']:.2f}x numpy" for k, v in g["cases"].items()))


def _print_memory(r: dict, log) -> None:
    """Peak RSS of every mirror case against the target (largest demo + 300 MB)."""
    rows = []
    for part in ("mirror_plain", "mirror_plain_large", "mirror_gzip", "mirror_gzip_large", "workers"):
        if part not in r:
            continue
        d = r["inputs"]["workers" if part == "workers" else part[len("mirror_"):]]
        limit = d["largest_demo_bytes"] / 1e6 + 300
        for case, v in r[part].items():
            if "floor" not in case:
                ok = v["maxrss_mb"] <= limit
                rows.append(f"  {part:<20} {case:<16} {v['maxrss_mb']:7.0f} MB (all processes {v['tree_rss_mb']:5.0f})"
                            f"  <= {limit:.0f}: {'yes' if ok else 'NO'}")
    if rows:
        log("")
        log("peak RSS, largest single process (target: largest demo + 300 MB)")
        for line in rows:
            log(line)


if __name__ == "__main__":
    raise SystemExit(main())
