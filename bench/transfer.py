"""`make bench-transfer`: does a twin teach a policy the mirrored task? (MirrorDuo's Setting I, low-dim)

For each task (Lift, Stack, NutAssemblySquare):

1. one-sided scripted demos, objects on the robot's left (``record_dataset(side="left")``),
   cached in bench/.cache/ keyed by the recorder's source;
2. their twins, ``mirrorgen mirror`` with default settings (re-made every run: the twin is
   what is being measured);
3. a small BC-MLP (``robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, object`` ->
   7-D OSC_POSE delta action, inputs normalised with the training set's statistics) trained
   on the originals, on the twins only, and on both, for several seeds; all the models of a
   task train together as one batched ensemble;
4. every policy run closed loop in robosuite on the *original* placements (N placements
   drawn on the left from held-out seeds by the recorder's own side-restricted sampler, in
   the source's scene) and on their *mirror images* (positions y -> -y, orientations
   ``R -> S R S``, i.e. quaternion ``(w, v) -> (w, -S v)``, the arm's joints by its mirror
   map, in the twin's scene, which has NutAssembly's pegs reflected). Every policy sees the
   same placements; the N episodes of a case are split over the seeds.

A twin teaches the mirrored task only if what it holds is what the mirrored world shows a
policy, so twins-only on the mirrored side must do as well as originals-only on the original
side, while originals-only must fall off on the mirrored side (else the benchmark cannot
discriminate). Results: a markdown table and PASS/FAIL per target on stdout, JSON in
bench/results/.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CACHE = HERE / ".cache"
RESULTS = HERE / "results"

TASKS = ("Lift", "Stack", "NutAssemblySquare")
OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
TRAIN_SETS = ("originals", "twins", "both")
EVAL_SIDES = ("original", "mirrored")
RECORD_SEED = 0
#: first SeedSequence word of the evaluation placements; the recorder's attempts use the
#: recording seed (0) there, so no evaluation placement is a training placement
EVAL_SEED = 1_000_003
S = np.diag([1.0, -1.0, 1.0])  # the world reflection across the robot's sagittal plane y = 0

#: success needed of originals-only on its own side (the benchmark must show a learnable task)
OWN_SIDE_MIN = {"Lift": 0.70, "Stack": 0.70, "NutAssemblySquare": 0.40}
DROP_MIN = 0.30   # originals-only must be this much lower on the mirrored side
SLACK = 0.10      # twins / both may be this much below originals-only on its own side

FULL = dict(tasks=TASKS, demos=100, episodes=51, seeds=3)
QUICK = dict(tasks=("Lift",), demos=4, episodes=2, seeds=1, train_steps=150, horizon=40)
#: episode length: this many times the longest demo (capped by the recorder's own limit)
HORIZON_FACTOR = 1.5
#: gradient steps and the std of the Gaussian noise added to the normalised inputs while
#: training, per task. Scripted demos cover a thin tube of states; the noise teaches the
#: policy to act back towards it (Stack needs that most), but blurs the few-millimetre
#: handle grasp of NutAssemblySquare, which needs little noise and longer training instead.
TRAINING = {"Lift": {"steps": 4000, "noise": 0.3}, "Stack": {"steps": 8000, "noise": 0.3},
            "NutAssemblySquare": {"steps": 16000, "noise": 0.05}}


# ---------------------------------------------------------------------------------------
# data: recordings (cached), twins, arrays
# ---------------------------------------------------------------------------------------
def recorder_key() -> str:
    """Hash of the recorder's source, so a cached recording is redone when the recorder changes."""
    h = hashlib.sha256()
    for src in ("record.py", "policies.py", "envs.py"):
        h.update((ROOT / "validators" / src).read_bytes())
    return h.hexdigest()[:16]


def record(task: str, demos: int, cache: Path = CACHE, log=print) -> Path:
    """``demos`` left-side scripted demos of ``task`` (recorded on first use)."""
    from mirrorgen.validators.record import record_dataset

    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"transfer-{task}-left-n{demos}-s{RECORD_SEED}-{recorder_key()}.hdf5"
    if not path.exists():
        log(f"recording {demos} {task} demos (side left) into {path} (once)")
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        record_dataset(tmp, task, demos, side="left", seed=RECORD_SEED, progress=False, overwrite=True)
        os.replace(tmp, path)
    return path


def mirror(src: Path, out: Path) -> Path:
    """The twin of ``src`` with ``mirrorgen mirror``'s default settings."""
    out.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "mirrorgen", "--no-config", "mirror", str(src), str(out),
                    "--overwrite", "-q"], check=True)
    return out


@dataclass
class Demos:
    """One file's low-dim inputs and actions, demo by demo, plus what evaluation needs."""
    obs: list          # (T, D) float64 per demo, OBS_KEYS concatenated
    actions: list      # (T, 7) per demo
    model_file: str    # demo_0's MJCF (the scene; every demo of a recording shares it)
    env_args: dict


def load(path: Path) -> Demos:
    with h5py.File(path, "r") as f:
        data = f["data"]
        names = sorted(data, key=lambda n: int(n.split("_")[1]))
        obs = [np.concatenate([np.asarray(data[n]["obs"][k], dtype=np.float64) for k in OBS_KEYS], axis=1)
               for n in names]
        actions = [np.asarray(data[n]["actions"], dtype=np.float64) for n in names]
        model = data[names[0]].attrs["model_file"]
        return Demos(obs, actions, model.decode() if isinstance(model, bytes) else str(model),
                     json.loads(data.attrs["env_args"]))


def obs_vector(obs: dict) -> np.ndarray:
    """The policy input from a robosuite observation dict (``object-state`` is robomimic's ``object``)."""
    return np.concatenate([np.asarray(obs["object-state" if k == "object" else k], dtype=np.float64)
                           for k in OBS_KEYS])


# ---------------------------------------------------------------------------------------
# policy: a BC-MLP ensemble trained in one batch
# ---------------------------------------------------------------------------------------
def train(sets: list[tuple[np.ndarray, np.ndarray]], seeds: list[int], *, steps: int, hidden=(256, 256),
          batch: int = 128, lr: float = 1e-3, noise: float = 0.0) -> list[dict]:
    """Train one MLP per (training set, seed), all at once; return their numpy parameters.

    Every model is the same shape, so the ensemble is a stack of weight tensors and one
    ``baddbmm`` per layer trains them all (one core, no Python loop over models).
    Inputs are normalised with each training set's own mean and std (plus ``noise``); MSE on
    the actions.
    """
    import torch

    torch.set_num_threads(1)
    models = [(x, y, s) for x, y in sets for s in seeds]
    E, D, A = len(models), sets[0][0].shape[1], sets[0][1].shape[1]
    stats = [(x.mean(0), x.std(0) + 1e-6) for x, _, _ in models]
    xs = [torch.tensor((x - m) / sd, dtype=torch.float32) for (x, _, _), (m, sd) in zip(models, stats)]
    ys = [torch.tensor(y, dtype=torch.float32) for _, y, _ in models]
    dims = [D, *hidden, A]
    params = []
    for i, o in zip(dims[:-1], dims[1:]):
        w = torch.empty(E, i, o)
        for e, (_, _, seed) in enumerate(models):
            g = torch.Generator().manual_seed(int(seed) * 1009 + len(params))
            w[e] = (torch.rand(i, o, generator=g) * 2 - 1) / math.sqrt(i)  # PyTorch's Linear init range
        params += [w.requires_grad_(), torch.zeros(E, 1, o, requires_grad=True)]
    opt = torch.optim.Adam(params, lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
    gens = [torch.Generator().manual_seed(int(seed)) for _, _, seed in models]

    def forward(h):
        for j in range(0, len(params), 2):
            h = torch.baddbmm(params[j + 1], h, params[j])
            if j + 2 < len(params):
                h = torch.relu(h)
        return h

    for _ in range(steps):
        idx = [torch.randint(len(x), (batch,), generator=g) for x, g in zip(xs, gens)]
        xb = torch.stack([x[i] for x, i in zip(xs, idx)])
        if noise > 0:
            xb = xb + noise * torch.randn(xb.shape, generator=gens[0])
        yb = torch.stack([y[i] for y, i in zip(ys, idx)])
        loss = ((forward(xb) - yb) ** 2).mean(dim=(1, 2)).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        n = min(len(x) for x in xs)
        final = (forward(torch.stack([x[:n] for x in xs])) - torch.stack([y[:n] for y in ys])) ** 2
        losses = final.mean(dim=(1, 2)).tolist()
    return [{"mean": m, "std": sd, "layers": [(params[j][e].detach().double().numpy(),
                                              params[j + 1][e, 0].detach().double().numpy())
                                             for j in range(0, len(params), 2)], "loss": losses[e]}
            for e, (m, sd) in enumerate(stats)]


def _train_job(fit: tuple) -> list[dict]:
    """:func:`train` on ``(sets, seeds, {"steps", "noise"})``, picklable for a worker process."""
    sets, seeds, cfg = fit
    return train(sets, seeds, steps=cfg["steps"], noise=cfg["noise"])


def act(policy: dict, x: np.ndarray) -> np.ndarray:
    """The policy's action for one input vector (numpy: no torch needed to evaluate)."""
    h = (x - policy["mean"]) / policy["std"]
    layers = policy["layers"]
    for j, (w, b) in enumerate(layers):
        h = h @ w + b
        if j + 1 < len(layers):
            h = np.maximum(h, 0.0)
    return np.clip(h, -1.0, 1.0)


# ---------------------------------------------------------------------------------------
# placements and their mirror images
# ---------------------------------------------------------------------------------------
def make_eval_env(demos: Demos):
    """A robosuite env for ``demos``' env_args, in the file's own scene, without rendering."""
    from mirrorgen.validators.envs import make_env
    from mirrorgen.validators.record import load_model_xml

    env = make_env(demos.env_args, render_cameras=False, hard_reset=False)
    load_model_xml(env, demos.model_file)
    return env


def _free_joints(model) -> list[str]:
    return [model.joint(j).name for j in range(model.njnt) if model.jnt_type[j] == 0]  # mjJNT_FREE


def sample_placements(env, task: str, n: int) -> list[dict]:
    """``n`` start configurations drawn by the recorder's sampler restricted to the left.

    Each is ``{"arm": (7,), "gripper": (2,), "objects": {free joint: (7,) qpos}}`` as the
    env's own reset leaves them (initialisation noise included), seeded by
    ``SeedSequence([EVAL_SEED, i])``.
    """
    from robosuite.utils import RandomizationError

    from mirrorgen.validators.record import apply_side

    apply_side(env, task, "left")
    robot, sim = env.robots[0], env.sim
    joints = _free_joints(sim.model)
    out, i = [], 0
    while len(out) < n:
        np.random.seed(int(np.random.SeedSequence([EVAL_SEED, i]).generate_state(1)[0]))
        i += 1
        try:
            env.reset()
        except RandomizationError:
            continue
        out.append({"arm": np.array(sim.data.qpos[robot._ref_joint_pos_indexes]),
                    "gripper": np.array(sim.data.qpos[robot._ref_gripper_joint_pos_indexes]),
                    "objects": {j: np.array(sim.data.get_joint_qpos(j)) for j in joints}})
    return out


def reflect_pose(qpos7: np.ndarray) -> np.ndarray:
    """A free joint's (pos, quat wxyz) mirrored: ``p -> S p``, ``R -> S R S`` i.e. ``(w, v) -> (w, -S v)``."""
    p, q = np.asarray(qpos7[:3], dtype=np.float64), np.asarray(qpos7[3:], dtype=np.float64)
    return np.concatenate([S @ p, [q[0]], -(S @ q[1:])])


def arm_mirror(env) -> tuple[np.ndarray, np.ndarray]:
    """(q_ref, signs) of the arm's joint mirror map about y = 0, from its axes at ``init_qpos``."""
    from mirrorgen.geometry.joints import joint_mirror_signs

    robot, sim = env.robots[0], env.sim
    saved = sim.get_state().flatten()
    q_ref = np.asarray(robot.init_qpos, dtype=np.float64)
    sim.data.qpos[robot._ref_joint_pos_indexes] = q_ref
    sim.forward()
    ids = [sim.model.joint_name2id(n) for n in robot.robot_joints]
    signs = joint_mirror_signs(np.array(sim.data.xaxis[ids]), [0.0, 1.0, 0.0])
    sim.set_state_from_flattened(saved)
    sim.forward()
    return q_ref, signs


def mirror_placement(p: dict, q_ref: np.ndarray, signs: np.ndarray) -> dict:
    """The mirror image of a placement: arm by its joint map, fingers swapped, objects reflected."""
    from mirrorgen.geometry.joints import mirror_joint_positions, mirror_parallel_gripper

    return {"arm": mirror_joint_positions(p["arm"], q_ref, signs),
            "gripper": mirror_parallel_gripper(p["gripper"]),
            "objects": {j: reflect_pose(q) for j, q in p["objects"].items()}}


def start(env, p: dict) -> dict:
    """Reset ``env`` and put it at placement ``p`` at rest; return the observation there.

    The controller gets the internal state the recorder gives it (nullspace target at
    ``init_qpos``), so episodes start as the demos did. Raises if robosuite's own object
    observables do not read the placement back.
    """
    from mirrorgen.validators.record import align_controller_with_xml_reset

    env.reset()
    robot, sim = env.robots[0], env.sim
    sim.data.qpos[robot._ref_joint_pos_indexes] = p["arm"]
    sim.data.qpos[robot._ref_gripper_joint_pos_indexes] = p["gripper"]
    for j, q in p["objects"].items():
        sim.data.set_joint_qpos(j, q)
    sim.data.qvel[:] = 0.0
    sim.forward()
    align_controller_with_xml_reset(env)
    obs = env._get_observations(force_update=True)
    for j, q in p["objects"].items():
        body = sim.model.body(sim.model.jnt_bodyid[sim.model.joint_name2id(j)]).name
        key = body.removesuffix("_main") + "_pos"
        if key in obs and not np.allclose(obs[key], q[:3], atol=1e-9):
            raise RuntimeError(f"{key} reads {obs[key]} after placing {j} at {q[:3]}")
    return obs


def rollout(env, policy: dict, obs: dict, horizon: int) -> tuple[bool, int]:
    """Closed loop until the env's own success check holds (then stop) or ``horizon`` steps.

    The policy sees each state's observation as the recorder extracted it for training
    (``sim.forward()`` then a forced observable update).
    """
    for t in range(horizon):
        env.step(act(policy, obs_vector(obs)))
        env.sim.forward()
        if env._check_success():
            return True, t + 1
        obs = env._get_observations(force_update=True)
    return False, horizon


def evaluate(job: dict) -> dict:
    """One (task, side, training set): each seed's policy on its share of the placements.

    Self-contained (builds its own env), so it runs in a worker process as well.
    """
    from mirrorgen.validators.envs import import_robosuite

    import_robosuite()
    t0 = time.perf_counter()
    env = make_eval_env(job["demos"])
    out = {}
    try:
        for name, policy, episodes in job["runs"]:
            res = []
            for i in episodes:
                ok, steps = rollout(env, policy, start(env, job["placements"][i]), job["horizon"])
                res.append({"placement": int(i), "success": bool(ok), "steps": int(steps)})
            out[name] = res
    finally:
        env.close()
    return {"task": job["task"], "side": job["side"], "episodes": out, "seconds": time.perf_counter() - t0}


# ---------------------------------------------------------------------------------------
# statistics, targets, report
# ---------------------------------------------------------------------------------------
def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95% interval of a success rate k/n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def summarise(episodes: list[dict], seeds: list[int]) -> dict:
    k, n = sum(e["success"] for e in episodes), len(episodes)
    lo, hi = wilson(k, n)
    per_seed = {str(s): [e["success"] for e in episodes if e["seed"] == s] for s in seeds}
    return {"successes": int(k), "episodes": int(n), "rate": k / n if n else math.nan, "ci95": [lo, hi],
            "per_seed": {s: {"successes": int(sum(v)), "episodes": len(v)} for s, v in per_seed.items()},
            "mean_steps": float(np.mean([e["steps"] for e in episodes])) if n else math.nan}


def targets(task: str, cases: dict) -> list[dict]:
    """The benchmark's targets for one task, each with its value, threshold and verdict."""
    r = {(t, s): cases[t][s]["rate"] for t in cases for s in cases[t]}
    own = r[("originals", "original")]
    rows = [
        ("originals on original side", own, OWN_SIDE_MIN[task]),
        ("originals: original - mirrored", own - r[("originals", "mirrored")], DROP_MIN),
        ("twins on mirrored side", r[("twins", "mirrored")], own - SLACK),
        ("both on original side", r[("both", "original")], own - SLACK),
        ("both on mirrored side", r[("both", "mirrored")], own - SLACK),
    ]
    return [{"task": task, "target": name, "value": v, "min": m, "pass": bool(v >= m - 1e-12)}
            for name, v, m in rows]


def table(results: dict) -> str:
    """README-ready markdown: success rate (Wilson 95% CI) per task, training set and side."""
    lines = ["| task | trained on | original side | mirrored side |", "|---|---|---|---|"]
    for task, tr in results["tasks"].items():
        for ts in TRAIN_SETS:
            cells = []
            for side in EVAL_SIDES:
                c = tr["cases"][ts][side]
                cells.append(f"{c['rate']:.0%} [{c['ci95'][0]:.0%}, {c['ci95'][1]:.0%}] "
                             f"({c['successes']}/{c['episodes']})")
            lines.append(f"| {task} | {ts} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def _git() -> dict:
    def git(*a):
        try:
            return subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True, text=True,
                                  check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None
    return {"commit": git("rev-parse", "--short", "HEAD"), "subject": git("log", "-1", "--format=%s"),
            "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}


# ---------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------
def run(*, tasks=TASKS, demos: int, episodes: int, seeds: int, train_steps: int | None = None,
        horizon: int | None = None,
        workers: int = 1, sources: dict | None = None, log=print) -> dict:
    """The whole benchmark; returns the results dict (see :func:`main` for where it is written).

    ``sources`` maps a task to an existing left-side recording to use instead of recording
    (the quick test passes its session fixture). ``horizon`` caps the episode length; by
    default it is HORIZON_FACTOR x the longest demo. ``workers`` > 1 records the missing
    tasks and evaluates the (task, side) jobs in that many processes.
    """
    from mirrorgen.validators.record import MAX_STEPS

    t_all = time.perf_counter()
    seed_list = list(range(seeds))
    timings: dict = {}
    t0 = time.perf_counter()
    sources = {t: Path(sources[t]) for t in (sources or {}) if t in tasks}
    todo = [t for t in tasks if t not in sources]
    if workers > 1 and len(todo) > 1:
        with cf.ProcessPoolExecutor(min(workers, len(todo))) as pool:
            sources.update(zip(todo, pool.map(record, todo, [demos] * len(todo))))
    else:
        sources.update({t: record(t, demos, log=log) for t in todo})
    timings["record"] = time.perf_counter() - t0
    prepared = {}
    with tempfile.TemporaryDirectory(prefix="mirrorgen-transfer-") as tmp:
        for task in tasks:
            t0 = time.perf_counter()
            twin = mirror(sources[task], Path(tmp) / f"{task}-twin.hdf5")
            timings[f"{task}/mirror"] = time.perf_counter() - t0
            prepared[task] = (sources[task], load(sources[task]), load(twin))

    # one batched ensemble per task: (originals, twins, both) x seeds
    t0 = time.perf_counter()
    fits = []
    for task, (_, orig, twin) in prepared.items():
        xo, yo = np.concatenate(orig.obs), np.concatenate(orig.actions)
        xt, yt = np.concatenate(twin.obs), np.concatenate(twin.actions)
        sets = [(xo, yo), (xt, yt), (np.concatenate([xo, xt]), np.concatenate([yo, yt]))]
        cfg = dict(TRAINING[task], **({"steps": train_steps} if train_steps else {}))
        fits.append((sets, seed_list, cfg))
    if workers > 1 and len(fits) > 1:
        order = sorted(range(len(fits)), key=lambda i: -fits[i][2]["steps"])  # longest first
        with cf.ProcessPoolExecutor(min(workers, len(fits))) as pool:
            by_index = dict(zip(order, pool.map(_train_job, [fits[i] for i in order])))
        fitted = [by_index[i] for i in range(len(fits))]
    else:
        fitted = [_train_job(f) for f in fits]
    timings["train_wall"] = time.perf_counter() - t0

    jobs, trained = [], {}
    for (task, (src, orig, twin)), models, (sets, _, cfg) in zip(prepared.items(), fitted, fits):
        policies = {(ts, s): models[i * seeds + j] for i, ts in enumerate(TRAIN_SETS) for j, s in enumerate(seed_list)}
        longest = max(len(a) for a in orig.actions)
        h = min(int(math.ceil(HORIZON_FACTOR * longest)), MAX_STEPS[task])
        h = min(h, horizon) if horizon else h
        env = make_eval_env(orig)
        try:
            placements = sample_placements(env, task, episodes)
            q_ref, signs = arm_mirror(env)
        finally:
            env.close()
        mirrored = [mirror_placement(p, q_ref, signs) for p in placements]
        trained[task] = {"policies": policies, "horizon": h, "longest_demo": longest, "training": cfg,
                         "samples": {ts: int(len(x)) for ts, (x, _) in zip(TRAIN_SETS, sets)},
                         "final_loss": {f"{ts}/{s}": p["loss"] for (ts, s), p in policies.items()}}
        # placement i is evaluated by the seed-(i mod seeds) policy of every training set
        for side, demos_, pl in (("original", orig, placements), ("mirrored", twin, mirrored)):
            # the mirrored placements are run in the twin's scene (NutAssembly's pegs reflected)
            for ts in TRAIN_SETS:
                runs = [(f"{ts}/{s}", policies[(ts, s)], list(range(j, episodes, seeds)))
                        for j, s in enumerate(seed_list)]
                jobs.append({"task": task, "side": side, "demos": demos_, "placements": pl, "runs": runs,
                             "horizon": h})
    log(f"evaluating {len(jobs)} (task, side, training set) jobs on {workers} worker(s)")
    t0 = time.perf_counter()
    if workers > 1:
        # longest episodes first, so the workers finish together
        order = sorted(range(len(jobs)), key=lambda i: -trained[jobs[i]["task"]]["horizon"])
        with cf.ProcessPoolExecutor(workers) as pool:
            by_index = dict(zip(order, pool.map(evaluate, [jobs[i] for i in order])))
        done = [by_index[i] for i in range(len(jobs))]
    else:
        done = [evaluate(j) for j in jobs]
    timings["evaluate_wall"] = time.perf_counter() - t0

    results = {"benchmark": "transfer", "git": _git(), "created": datetime.now(timezone.utc).isoformat(),
               "settings": {"tasks": list(tasks), "demos": demos, "episodes_per_case": episodes,
                            "seeds": seed_list, "obs_keys": list(OBS_KEYS),
                            "record_seed": RECORD_SEED, "eval_seed": EVAL_SEED, "workers": workers},
               "tasks": {}, "timings": timings}
    for task in tasks:
        cases = {ts: {} for ts in TRAIN_SETS}
        for side in EVAL_SIDES:
            mine = [d for d in done if d["task"] == task and d["side"] == side]
            timings[f"{task}/evaluate_{side}"] = sum(d["seconds"] for d in mine)
            episodes_of = {name: eps for d in mine for name, eps in d["episodes"].items()}
            for ts in TRAIN_SETS:
                eps = [{**e, "seed": s} for s in seed_list for e in episodes_of[f"{ts}/{s}"]]
                cases[ts][side] = summarise(eps, seed_list)
        info = {k: v for k, v in trained[task].items() if k != "policies"}
        results["tasks"][task] = {"source": str(prepared[task][0]), **info, "cases": cases,
                                  "targets": targets(task, cases)}
    results["all_pass"] = all(t["pass"] for tr in results["tasks"].values() for t in tr["targets"])
    timings["total"] = time.perf_counter() - t_all
    return results


def report(results: dict) -> str:
    out = [table(results), "", "targets:"]
    for tr in results["tasks"].values():
        for t in tr["targets"]:
            out.append(f"  {'PASS' if t['pass'] else 'FAIL'}  {t['task']:<18} {t['target']:<32} "
                       f"{t['value']:+.2f} (min {t['min']:+.2f})")
    return "\n".join(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one task, few demos and steps: a smoke run")
    parser.add_argument("--tasks", help=f"comma-separated subset of {','.join(TASKS)}")
    parser.add_argument("--demos", type=int, help="recorded demos per task (default 100)")
    parser.add_argument("--episodes", type=int, help="evaluation episodes per case, split over the seeds (default 51)")
    parser.add_argument("--seeds", type=int, help="training seeds (default 3)")
    parser.add_argument("--train-steps", type=int, help="gradient steps for every task (default: per task, TRAINING)")
    parser.add_argument("--horizon", type=int, help=f"cap on the episode length (default {HORIZON_FACTOR}x the longest demo)")
    parser.add_argument("--workers", type=int, default=1, help="evaluation processes (default 1)")
    parser.add_argument("--source", action="append", default=[], metavar="TASK=PATH",
                        help="use this left-side recording of TASK instead of recording one")
    parser.add_argument("--out", type=Path, help="results JSON (default bench/results/transfer-<commit>-<time>.json)")
    args = parser.parse_args(argv)
    cfg = dict(QUICK if args.quick else FULL)
    for k in ("demos", "episodes", "seeds", "train_steps", "horizon"):
        if getattr(args, k) is not None:
            cfg[k] = getattr(args, k)
    if args.tasks:
        bad = sorted(set(args.tasks.split(",")) - set(TASKS))
        if bad:
            parser.error(f"unknown task(s) {', '.join(bad)}; choose from {', '.join(TASKS)}")
        cfg["tasks"] = tuple(args.tasks.split(","))
    sources = {}
    for item in args.source:
        task, sep, path = item.partition("=")
        if not sep or task not in TASKS or not Path(path).is_file():
            parser.error(f"--source {item!r}: expected TASK=PATH with TASK in {', '.join(TASKS)} and an existing file")
        sources[task] = Path(path)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    results = run(workers=args.workers, sources=sources, log=lambda m: print(m, file=sys.stderr, flush=True), **cfg)
    RESULTS.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = args.out or RESULTS / f"transfer-{results['git']['commit'] or 'nocommit'}-{stamp}{'-quick' if args.quick else ''}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(report(results))
    print(f"\nresults: {out}  ({results['timings']['total']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
