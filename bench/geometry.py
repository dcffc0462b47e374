"""Geometry-core micro-benchmarks: ratios to a numpy floor timed in the same process.

Part of `make bench` (:mod:`bench.run`); ``python -m bench.geometry`` runs it alone.
  poses    mirror_pos_quat_xyzw on (T, 3)+(T, 4) vs. the floor of reading+writing the same
           arrays with one 3x3 matmul (what any per-step transform must at least cost);
  actions  mirror_osc_pose_delta on (T, 7) vs. a copy with two column sign flips;
  joints   mirror_joint_positions + cos/sin on (T, 7) vs. one fused numpy expression.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from mirrorgen import __version__
from mirrorgen.geometry.actions import mirror_osc_pose_delta
from mirrorgen.geometry.joints import mirror_joint_cos_sin, mirror_joint_positions
from mirrorgen.geometry.poses import mirror_pos_quat_xyzw
from mirrorgen.geometry.reflection import Plane



def median_time(fn, repeats: int) -> float:
    fn()  # warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(steps: int = 200_000, repeats: int = 7, log=print) -> dict:
    rng = np.random.default_rng(0)
    T = steps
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
    for name, (ours, floor) in cases.items():
        t_ours = median_time(ours, repeats)
        t_floor = median_time(floor, repeats)
        results[name] = {"seconds": t_ours, "floor_seconds": t_floor, "ratio": t_ours / t_floor}
    return {"steps": T, "repeats": repeats, "cases": results}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="T: steps per array (200 demos x 1000)")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    res = run(args.steps, args.repeats)
    print(f"mirrorgen {__version__} geometry bench, T={res['steps']}, median of {args.repeats}")
    print(f"{'case':<10}{'mirrorgen ms':>14}{'floor ms':>12}{'ratio':>8}")
    for name, r in res["cases"].items():
        print(f"{name:<10}{r['seconds'] * 1e3:>14.2f}{r['floor_seconds'] * 1e3:>12.2f}{r['ratio']:>8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
