"""`make bench`: throughput of mirrorgen's pieces as ratios to a floor measured in the same run.

Absolute times on shared 2-core machines are noisy; ratios to a baseline timed in the same
process, with medians over repeats, are comparable across commits. Results are printed and
written as JSON to bench/results/.

Benchmarks now (the dataset-level ones arrive with `mirror` and `validate`):
  poses    mirror_pos_quat_xyzw on (T, 3)+(T, 4) vs. the floor of reading+writing the same
           arrays with one 3x3 matmul (what any per-step transform must at least cost);
  actions  mirror_osc_pose_delta on (T, 7) vs. a copy with two column sign flips;
  joints   mirror_joint_positions + cos/sin on (T, 7) vs. one fused numpy expression.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from mirrorgen import __version__
from mirrorgen.actions import mirror_osc_pose_delta
from mirrorgen.joints import mirror_joint_cos_sin, mirror_joint_positions
from mirrorgen.poses import mirror_pos_quat_xyzw
from mirrorgen.reflection import Plane

RESULTS = Path(__file__).resolve().parent / "results"


def median_time(fn, repeats: int) -> float:
    fn()  # warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="T: steps per array (200 demos x 1000)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    T = args.steps
    plane = Plane.world_y()
    S = plane.linear
    pos = rng.normal(size=(T, 3))
    quat = rng.normal(size=(T, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    actions = rng.uniform(-1, 1, (T, 7))
    q = rng.normal(size=(T, 7))
    q_ref = rng.normal(size=7)
    s = np.array([-1, 1, -1, 1, -1, 1, -1])
    tool_normal = np.array([1.0, 0.0, 0.0])

    cases = {
        "poses": (lambda: mirror_pos_quat_xyzw(pos, quat, plane, tool_normal),
                  lambda: (pos @ S.T + plane.offset, quat.copy())),
        "actions": (lambda: mirror_osc_pose_delta(actions, S),
                    lambda: actions * np.array([1, -1, 1, -1, 1, -1, 1.0])),
        "joints": (lambda: (mirror_joint_positions(q, q_ref, s), mirror_joint_cos_sin(np.cos(q), np.sin(q), q_ref, s)),
                   lambda: (q_ref + s * (q - q_ref), np.cos(q), np.sin(q))),
    }
    results = {}
    print(f"mirrorgen {__version__} bench, T={T}, median of {args.repeats}")
    print(f"{'case':<10}{'mirrorgen ms':>14}{'floor ms':>12}{'ratio':>8}")
    for name, (ours, floor) in cases.items():
        t_ours = median_time(ours, args.repeats)
        t_floor = median_time(floor, args.repeats)
        results[name] = {"seconds": t_ours, "floor_seconds": t_floor, "ratio": t_ours / t_floor}
        print(f"{name:<10}{t_ours * 1e3:>14.2f}{t_floor * 1e3:>12.2f}{t_ours / t_floor:>8.2f}")
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=RESULTS.parent).stdout.strip()
    except OSError:
        commit = ""
    RESULTS.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = RESULTS / f"geometry-{stamp}-{commit or 'nocommit'}.json"
    out.write_text(json.dumps({"version": __version__, "commit": commit, "steps": T, "machine": platform.platform(),
                               "results": results}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
