"""MimicGen's tasks, recorded and mirrored with default settings (no ``--rule``, no ``--drop``).

Each task's demos come from a scripted solver (:mod:`mirrorgen.validators.policies`), are
recorded once per test run (session fixtures in ``conftest.py``) and mirrored once
(``twins``). Per task:

1. **replay**: the twin, played open loop in its own mirrored scene, has its grip site(s) and every
   free body follow the reflection of the source's recorded states within 1 mm until the first
   gripper-object contact, and within 5 mm for the 20 steps after it (the recorder starts its
   controller as a replay does, so replaying the source reproduces its states bit for bit: the
   source is read out, not replayed);
2. **sensors**: every low-dim key of the twin equals what robosuite computes from the twin's own
   states (1e-9; 2e-6 for the components robosuite computes in float32);
3. **success**: the twins succeed on replay at >= 95% of the sources' rate.

Each task has 2-3 short demos (the CI budget): the checks are exact per demo, not statistics.

Tasks without a scripted solver (``PUSH``) are recorded by the push policy: checks 1 and 2, and
every free body the arm can move pushed >= 2 cm; MimicGen's object-centric keys
(``robot0_eef_pos_rel_base`` ...) are derived ones.

The numbers are kept in :data:`RESULTS`; with ``MIRRORGEN_TASKS_REPORT=FILE.json`` the session
writes them there, and ``scripts/gen_tasks_table.py FILE.json`` regenerates the supported-tasks
table of ``docs/tasks.md`` from them. Without the mimicgen package these tests skip (outside CI)
or fail (``CI=true``): ``conftest.require_mimicgen``.
"""
from __future__ import annotations

import json

import h5py
import mujoco
import numpy as np
import pytest

import robot_checks
from conftest import RESULTS, require_mimicgen
from mirrorgen.errors import MirrorgenError
from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder
from mirrorgen.scene.model import SceneModel

pytestmark = pytest.mark.sim

#: fixture -> MimicGen task
TASKS = {"stackthree_d1": "StackThree_D1", "stackthree_d0": "StackThree_D0", "stack_d0": "Stack_D0",
         "stack_d1": "Stack_D1", "square_d0": "Square_D0", "square_d1": "Square_D1", "square_d2": "Square_D2",
         "nutassembly_d0": "NutAssembly_D0", "threepiece_d1_push": "ThreePieceAssembly_D1",
         "pickplacecan": "PickPlaceCan", "door": "Door", "nutassemblyround": "NutAssemblyRound",
         "pickplace": "PickPlace", "coffee_d0_push": "Coffee_D0", "coffee_d1_push": "Coffee_D1",
         "coffee_d2_push": "Coffee_D2", "threading_d0_push": "Threading_D0", "threading_d1_push": "Threading_D1",
         "threepiece_d0_push": "ThreePieceAssembly_D0", "coffeeprep_d0_push": "CoffeePreparation_D0",
         "mugcleanup_d0_push": "MugCleanup_D0", "pickplace_d0": "PickPlace_D0", "toolhang_push": "ToolHang",
         "twoarmlift": "TwoArmLift", "twoarmtransport_push": "TwoArmTransport",
         "twoarmhandover_push": "TwoArmHandover", "twoarmpeginhole_motion": "TwoArmPegInHole"}
#: robosuite's own tasks (no mimicgen needed): the can (a mesh) and the door (hinged, latched)
#: become mirror images; ToolHang's 0/1 flags come from the shipped table; NutAssemblyRound's
#: round nut goes onto peg2 (the square nut parked off the table); PickPlace carries all four
#: mesh objects (the can, milk, bread, cereal) into bin2; TwoArmLift and TwoArmTransport (pushed:
#: the lid pulled off, the payload and the trash pushed in their bins) have two arms (each twin
#: gripper follows the reflection of its partner robot's, :func:`_partner_order`)
ROBOSUITE = {"pickplacecan", "door", "toolhang_push", "nutassemblyround", "pickplace", "twoarmlift",
             "twoarmtransport_push", "twoarmhandover_push", "twoarmpeginhole_motion"}
#: fixtures without a scripted solver whose demos push every free body the arm can move by
#: >= 2 cm after >= 40 steps of arm motion (:class:`mirrorgen.validators.policies.PushPolicy`):
#: checks 1 and 2, and every such body moved >= 2 cm in the twin's replay too
PUSH = {name for name in TASKS if name.endswith("_push")}
PUSHED = 0.02  # m
#: fixtures whose scenes have nothing a gripper can touch (TwoArmPegInHole: no free bodies, no grippers;
#: the peg and the hole are fixed in the hands): their demos move the arms without contact, and
#: check 1 holds them within 1 mm for the whole demo; with no solver, check 3 does not apply
NO_CONTACT = {"twoarmpeginhole_motion"}
#: fixtures whose demos must move the arm this many steps before the first contact
MIN_STEPS_BEFORE_CONTACT = {"door": 40, **{name: 40 for name in PUSH}}
PRE_CONTACT_TOL = 1e-3
POST_CONTACT_TOL = 5e-3
POST_CONTACT_STEPS = 20


def _require(name: str) -> None:
    if name not in ROBOSUITE:
        require_mimicgen()


def _tracked(env) -> tuple[list[int], list[tuple[str, int]]]:
    """The grip site ids (one per robot) and the moving scene bodies (name, body id) of the env's
    current model: free bodies, and the bodies of hinge/slide joints outside the robots (Door's
    door and latch)."""
    m = env.sim.model._model
    n = len(env.robots)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"gripper{i}_grip_site") for i in range(n)]
    robot = tuple(f"{p}{i}_" for i in range(n) for p in ("robot", "gripper"))
    bodies = [(m.body(int(m.jnt_bodyid[j])).name, int(m.jnt_bodyid[j])) for j in range(m.njnt)
              if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE or not m.joint(j).name.startswith(robot)]
    # bodies fixed in a robot's hand that are not part of it (TwoArmPegInHole's peg and hole)
    held = [(m.body(b).name, b) for b in range(1, m.nbody) if not m.body(b).name.startswith(robot + ("mount",))
            and m.body(int(m.body_rootid[b])).name.startswith(robot)]
    return sites, bodies + held


def _success(env) -> bool:
    """robosuite's own success check."""
    return bool(env._check_success())


def _latch_turned(env) -> bool:
    """Door: the goal of :class:`mirrorgen.validators.policies.DoorHandlePolicy` (the latch
    turned by 0.3 rad; robosuite's success, hinge > 0.3, is not what it demonstrates)."""
    return abs(float(env.sim.data.qpos[env.sim.model.get_joint_qpos_addr("Door_latch_joint")])) > 0.3


#: fixture -> what its success means, when it is not robosuite's own check
GOALS = {"door": _latch_turned}
#: fixtures whose success check reads positions robosuite keeps in Python, not in the model:
#: PickPlace's bin quadrant of each object (``not_in_bin``: object i belongs to one quadrant of
#: bin2, which the mirror maps onto another). A twin's success is the check of its reflection,
#: :func:`_reflected_goal`.
PYTHON_SIDE_SUCCESS = {"pickplacecan", "pickplace", "pickplace_d0"}
OUT_OF_SCENE = 5.0  # m from the world origin


def _reflected_goal(scene: SceneModel, goal):
    """``goal`` evaluated at the reflection of the env's current state, as ``validate --replay``
    judges such twins (:func:`mirrorgen.validators.replay.reflected_success`)."""
    from mirrorgen.validators.replay import reflected_success

    def check(env) -> bool:
        return reflected_success(env, scene, goal)()
    return check


def _gripper_touches_object(env, objects: set[int]) -> bool:
    """Whether any robot's gripper touches one of ``objects`` (root body ids)."""
    m, d = env.sim.model._model, env.sim.data._data
    grippers = tuple(f"gripper{i}_" for i in range(len(env.robots)))
    for c in d.contact[:d.ncon]:
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        for g, o in ((b1, b2), (b2, b1)):
            if m.body(g).name.startswith(grippers) and int(m.body_rootid[o]) in objects:
                return True
    return False


def _walk(env, states, goal=_success) -> dict:
    """Grip site(s) and free-body positions per state ``(len(states), robots + K, 3)``, the first
    state with a gripper-object contact and whether any state succeeds; ``states`` is an iterable
    that puts the sim in each state in turn (``env`` is in the demo's own scene)."""
    sites, bodies = _tracked(env)
    m = env.sim.model._model
    ids = {int(m.body_rootid[b]) for _, b in bodies}
    traj, contact, success = [], None, False
    for t, _ in enumerate(states):
        d = env.sim.data._data
        traj.append(np.concatenate([d.site_xpos[sites], d.xpos[[b for _, b in bodies]]]))
        if contact is None and _gripper_touches_object(env, ids):
            contact = t
        success = success or bool(goal(env))
    traj = np.array(traj)
    # bodies robosuite cleared out of the task space (PickPlace's single-object modes stack the
    # other objects at (10, 10, 10), where they tumble over each other) are not part of the demo
    r = len(sites)
    keep = np.r_[[True] * r, np.linalg.norm(traj[0, r:], axis=-1) < OUT_OF_SCENE]
    return {"traj": traj[:, keep], "names": [n for (n, _), k in zip(bodies, keep[r:]) if k], "contact": contact,
            "success": success}


def _two_arm(f: h5py.File) -> dict | None:
    """A twin's two-arm provenance (plane kind, ``robot_partner``), None for a single-arm twin."""
    return json.loads(f["data"].attrs["mirrorgen"]).get("two_arm")


def _partner_order(walk: dict, robot_partner) -> dict:
    """A two-arm twin's walk with its grip sites in the source's order: twin robot i is the mirror
    of source robot ``robot_partner[i]``, so source column j is twin column i with partner j."""
    n = len(robot_partner)
    order = [list(robot_partner).index(j) for j in range(n)] + list(range(n, walk["traj"].shape[1]))
    return {**walk, "traj": walk["traj"][:, order]}


def _recorded(env, grp, goal=_success) -> dict:
    """The source as recorded: its ``states`` read out in its own scene (forward kinematics and
    collision detection; no stepping). The recorder's controller starts as a replay's does, so a
    replay of the source reproduces these states bit for bit: replaying it would only repeat them."""
    from mirrorgen.validators.record import load_model_xml, reset_to_state

    load_model_xml(env, grp.attrs["model_file"])
    return _walk(env, (reset_to_state(env, s) for s in grp["states"][()]), goal)


def _replay(env, grp, goal=_success) -> dict:
    """Open-loop replay of one demo in its own scene from its first state: the state before
    every action and the one after the last."""
    from mirrorgen.validators.record import load_model_xml, reset_to_state

    load_model_xml(env, grp.attrs["model_file"])
    reset_to_state(env, grp["states"][0])

    def steps():
        yield
        for a in grp["actions"][()]:
            env.step(a)
            env.sim.forward()
            yield
    return _walk(env, steps(), goal)


@pytest.fixture(scope="module")
def replays(twins, replay_env):
    """Per task: (the sources as recorded, the twins replayed open loop, plane), each once per module;
    a two-arm twin's grip sites are put in its source's order (:func:`_partner_order`)."""
    out = {}

    def get(name):
        if name not in out:
            src, twin = twins.twin(name)
            env = replay_env(src)
            with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft:
                two_arm = _two_arm(ft)
                if two_arm is None:
                    plane = SceneModel.from_xml(fs["data/demo_0"].attrs["model_file"]).plane
                else:
                    from mirrorgen.scene.two_arm import TwoArmScene
                    plane = TwoArmScene.from_xml(fs["data/demo_0"].attrs["model_file"], plane=two_arm["kind"]).plane
                goal = GOALS.get(name, _success)
                twin_goal = {d: goal if name not in PYTHON_SIDE_SUCCESS else
                             _reflected_goal(SceneModel.from_xml(ft["data"][d].attrs["model_file"]), goal)
                             for d in fs["data"]}
                replayed = [_replay(env, ft["data"][d], twin_goal[d]) for d in fs["data"]]
                if two_arm is not None:
                    replayed = [_partner_order(w, two_arm["robot_partner"]) for w in replayed]
                out[name] = ([_recorded(env, fs["data"][d], goal) for d in fs["data"]], replayed, plane)
        return out[name]
    return get


def _record(name: str, **numbers) -> None:
    RESULTS.setdefault(TASKS[name], {"fixture": name}).update(numbers)


@pytest.mark.parametrize("name", list(TASKS))
def test_twin_replays_as_the_reflection_of_the_source(replays, name):
    _require(name)
    sources, twins, plane = replays(name)
    pre = post = 0.0
    for s, t in zip(sources, twins):
        assert s["names"] == t["names"]
        want = plane.reflect_points(s["traj"])  # the twin's replay has one state more (after the last action)
        err = np.linalg.norm(t["traj"][:len(want)] - want, axis=-1).max(axis=1)  # worst tracked point per state
        c = s["contact"] if s["contact"] is not None else len(err)
        pre = max(pre, float(err[:c].max(initial=0.0)))
        post = max(post, float(err[c:c + POST_CONTACT_STEPS + 1].max(initial=0.0)))
    _record(name, replay_pre_contact_mm=pre * 1e3,
            replay_post_contact_mm=None if name in NO_CONTACT else post * 1e3)
    print(f"\n{name}: twin vs reflected source, before contact {pre * 1e3:.3f} mm, "
          f"{POST_CONTACT_STEPS} steps after {post * 1e3:.3f} mm")
    if name in NO_CONTACT:
        _record(name, demos=len(sources), solver="arm motion: nothing to touch")
        assert all(s["contact"] is None for s in sources) and pre <= PRE_CONTACT_TOL
        assert all(len(s["names"]) >= 2 for s in sources), [s["names"] for s in sources]  # the peg and the hole
        return
    assert all(s["contact"] is not None for s in sources), "a demo never touches an object"
    assert all(s["contact"] >= MIN_STEPS_BEFORE_CONTACT.get(name, 1) for s in sources), \
        [s["contact"] for s in sources]
    assert pre <= PRE_CONTACT_TOL and post <= POST_CONTACT_TOL


def _moved(walk: dict) -> dict[str, float]:
    """How far (m, horizontally) each tracked body got from where it started (the grip sites, one per
    robot, come first)."""
    r = walk["traj"].shape[1] - len(walk["names"])
    d = np.linalg.norm(walk["traj"][:, r:, :2] - walk["traj"][:1, r:, :2], axis=-1).max(axis=0)
    return dict(zip(walk["names"], d.tolist()))


@pytest.mark.parametrize("name", sorted(PUSH))
def test_push_demos_move_every_free_body(replays, twins, replay_env, name):
    """Every free body the push policy can move (<= 2 kg) moved >= 2 cm in each source;
    heavier ones (Coffee's machine, ToolHang's stand) are listed. How far each moved in the
    twins' open-loop replays is recorded beside it (a replay is held to the reflection for 20
    steps after the first contact, check 1; later pushes can go another way)."""
    _require(name)
    from mirrorgen.validators.policies import PushPolicy

    sources, replayed, _ = replays(name)
    src, _ = twins.twin(name)
    model = replay_env(src).sim.model._model  # the real model (meshes and their masses)
    free = {model.body(int(model.jnt_bodyid[j])).name: float(model.body_subtreemass[int(model.jnt_bodyid[j])])
            for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
            and not model.joint(j).name.startswith(("robot0_", "gripper0_"))}
    light = sorted(b for b, mass in free.items() if mass <= PushPolicy.max_mass)
    assert light, free
    worst = {b: min(_moved(s)[b] for s in sources) for b in light}
    twin = {b: min(_moved(t)[b] for t in replayed) for b in light}
    _record(name, demos=len(sources), solver="push policy",
            pushed_cm={b: round(v * 100, 2) for b, v in worst.items()},
            twin_pushed_cm={b: round(v * 100, 2) for b, v in twin.items()},
            not_pushed=sorted(set(free) - set(light)))
    print(f"\n{name}: least push of each body (cm), sources / twins replayed: "
          + ", ".join(f"{b} {worst[b] * 100:.2f} / {twin[b] * 100:.2f}" for b in light))
    assert min(worst.values()) >= PUSHED, worst



@pytest.mark.parametrize("name", [t for t in TASKS if t not in PUSH | NO_CONTACT])
def test_twins_succeed_like_their_sources(replays, name):
    _require(name)
    sources, twins, _ = replays(name)
    rs = np.mean([s["success"] for s in sources])
    rt = np.mean([t["success"] for t in twins])
    _record(name, demos=len(sources), source_success=float(rs), twin_success=float(rt),
            solver="scripted" if name not in GOALS else "scripted: handle turned, door not opened")
    assert rs > 0 and rt >= 0.95 * rs, (rs, rt)


@pytest.mark.parametrize("name", list(TASKS))
def test_every_low_dim_key_is_what_robosuite_reports_for_the_twin(twins, replay_env, name):
    _require(name)
    from mirrorgen.validators.record import load_model_xml, observation_at

    src, twin = twins.twin(name)
    builder = TwinBuilder(src, MirrorOptions())
    with h5py.File(src, "r") as f:
        builder.plan(f)
    env = replay_env(twin)
    worst: dict[str, float] = {}
    with h5py.File(twin, "r") as f:
        roles = json.loads(f["data"].attrs["mirrorgen"])["roles"]
        assert not any(r == "drop" for r in roles.values())
        for demo in f["data"]:
            grp = f["data"][demo]
            load_model_xml(env, grp.attrs["model_file"])
            rows = [observation_at(env, s) for s in grp["states"][()]]
            for key in rows[0]:
                want = np.stack([r[key] for r in rows])
                got = grp[f"obs/{key}"][()]
                tol = robot_checks.tolerances(builder.layouts, key, want.shape[1])
                bad = np.argwhere(np.abs(got - want) > tol)
                assert not bad.size, (f"{demo} obs/{key}[{bad[0][0]}, {bad[0][1]}] = {got[tuple(bad[0])]!r}, "
                                      f"robosuite reports {want[tuple(bad[0])]!r} for the twin's state")
                nxt = np.abs(grp[f"next_obs/{key}"][()][:-1] - want[1:])
                assert not np.argwhere(nxt > tol).size, f"{demo} next_obs/{key} differs from states[t + 1]"
                worst[key] = max(worst.get(key, 0.0), float(np.abs(got - want).max()))
    _record(name, sensor_keys=len(worst), sensor_worst=max(worst.values()),
            derived_keys=sorted(k for k, r in roles.items() if r == "derived" and k.startswith("obs/")))
    print(f"\n{name}: worst |twin - robosuite| per key: " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))
    assert "object" in worst


#: fixtures whose scenes hold mirror images: the can (a mesh), the door (hinged, latched under a
#: fixed body), Coffee's pod (a mesh) and machine (a free object with a hinged lid)
MIRROR_IMAGES = {"pickplacecan": {"Can_main", "Milk_main", "Bread_main", "Cereal_main", "VisualCan_main"},
                 "door": {"Door_main"}, "coffee_d0_push": {"coffee_pod_main", "coffee_machine_root"},
                 "coffee_d2_push": {"coffee_pod_main", "coffee_machine_root"}}
IMAGE_JOINTS = {"Door_main": ["Door_hinge", "Door_latch_joint"],
                "coffee_machine_root": ["coffee_machine_lid_main_joint0"]}


@pytest.mark.parametrize("name", sorted(MIRROR_IMAGES))
def test_mirror_images_are_the_world_reflection_with_the_real_meshes(twins, name):
    """The twin's ``model_file`` compiled with its mesh files (the recording machine's paths):
    every vertex of the can's meshes (through ``mesh_vert``, ``geom_xpos``, ``geom_xmat``), every
    box corner, site and joint anchor of the mirror images, at each twin state, is the world
    reflection of the original's at the source state (1e-9 m); hinge axes are ``-S a``. The
    twin of the twin gives back the source's geometry, states and ``model_file``."""
    from toy_scene import image_bodies, kin, points, worst as worst_of

    _require(name)
    src, twin, back = twins(name)
    with h5py.File(src, "r") as fs, h5py.File(twin, "r") as ft, h5py.File(back, "r") as fb:
        for demo in fs["data"]:
            xml, twin_xml = fs["data"][demo].attrs["model_file"], ft["data"][demo].attrs["model_file"]
            scene = SceneModel.from_xml(xml)
            m0, m1 = mujoco.MjModel.from_xml_string(xml), mujoco.MjModel.from_xml_string(twin_xml)
            bodies = image_bodies(m0, scene)
            x, y = fs["data"][demo]["states"][()], ft["data"][demo]["states"][()]
            worst = 0.0
            for t in range(0, len(x), 10):
                d0, d1 = kin(m0, x[t]), kin(m1, y[t])
                worst = max(worst, worst_of(points(m1, d1, bodies), points(m0, d0, bodies), scene.plane))
                for j in range(m0.njnt):
                    if int(m0.jnt_bodyid[j]) in bodies and m0.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
                        np.testing.assert_allclose(d1.xaxis[j], -scene.plane.reflect_vectors(d0.xaxis[j]), atol=1e-9)
            print(f"\n{name} {demo}: mirror images {[b.body for b in scene.mirror_images]}, worst point "
                  f"{worst:.1e} m")
            assert worst < 1e-9
            np.testing.assert_allclose(m1.body_mass, m0.body_mass, rtol=1e-9, atol=0)
            assert fb["data"][demo].attrs["model_file"] == xml or _same_geometry(fb["data"][demo].attrs["model_file"], xml)
            assert np.abs(fb["data"][demo]["states"][()] - x).max() < 1e-12


def _same_geometry(a: str, b: str) -> bool:
    ma, mb = mujoco.MjModel.from_xml_string(a), mujoco.MjModel.from_xml_string(b)
    return all(np.allclose(getattr(ma, f), getattr(mb, f), rtol=0, atol=1e-9)
               for f in ("body_pos", "body_quat", "geom_pos", "geom_quat", "geom_size", "site_pos", "jnt_axis",
                         "jnt_pos", "mesh_vert", "body_mass"))


@pytest.mark.parametrize("name", sorted(MIRROR_IMAGES))
def test_inspect_and_provenance_name_the_mirror_images(twins, name):
    from click.testing import CliRunner

    from mirrorgen.cli.main import main

    _require(name)
    src, twin = twins.twin(name)
    want = MIRROR_IMAGES[name]
    r = CliRunner().invoke(main, ["--no-config", "inspect", "--json", str(src)], catch_exceptions=False)
    images = {b["body"]: b for b in json.loads(r.stdout)["scene"]["mirror_images"]}
    assert want <= set(images), images
    for body, joints in IMAGE_JOINTS.items():
        if body in want:
            assert images[body]["joints"] == joints and images[body]["reason"] == f"articulated ({', '.join(joints)})"
    text = CliRunner().invoke(main, ["--no-config", "inspect", str(src)], catch_exceptions=False).stdout
    assert "mirror images" in text and all(f"{b} (" in text for b in want)
    with h5py.File(twin, "r") as f:
        recorded = {b["body"] for b in json.loads(f["data"].attrs["mirrorgen"])["mirror_images"]}
    assert recorded == set(images)


@pytest.mark.parametrize("name", ["coffee_d0_push", "pickplacecan"])
def test_replay_notes_say_whether_the_success_check_is_mirrored(twins, replay_env, name):
    """``validate --replay``'s note on the success check, from the real env: Coffee's reads the
    pod's and holder's sizes (extents, which the mirror keeps) besides the sim, so its twins are
    judged fairly; PickPlace's reads ``bin2_pos``, a point off the mirror plane, so it is not."""
    _require(name)
    from mirrorgen.validators.replay import environment_notes

    src, _ = twins.twin(name)
    with h5py.File(src, "r") as f:
        args = json.loads(f["data"].attrs["env_args"])
        scene = SceneModel.from_xml(f["data/demo_0"].attrs["model_file"])
    notes = environment_notes(replay_env(src), args, scene)
    consts = {c["name"]: c["mirror_invariant"] for c in notes["python_side_state"]}
    if name == "coffee_d0_push":
        assert consts["pod_size"] is True and consts["pod_holder_size"] is True, consts
        assert notes["success_check"].startswith("fine"), notes
    else:
        assert consts["bin2_pos"] is False and "bin2_pos" in notes["success_reflected"], notes
        assert notes["success_check"].startswith("judged at the reflection"), notes


def _validate_replay(twin, src, tmp_path) -> dict:
    """``validate --replay TWIN --baseline SRC -o tmp_path/kept.hdf5``: its report, every source and
    twin a success."""
    from click.testing import CliRunner

    from mirrorgen.cli.main import main

    report = tmp_path / "r.json"
    r = CliRunner().invoke(main, ["--no-config", "validate", "--replay", str(twin), "--baseline", str(src),
                                  "--report", str(report), "-o", str(tmp_path / "kept.hdf5")], catch_exceptions=False)
    assert r.exit_code == 0, r.stderr
    rep = json.loads(report.read_text())
    assert rep["baseline"]["success_rate"] == 1.0 and rep["success_rate"] == 1.0, rep
    return rep


@pytest.mark.parametrize("name", ["pickplacecan", "pickplace"])
def test_validate_replay_judges_pickplace_twins_in_their_mirrored_bins(twins, tmp_path, name):
    """``validate --replay`` of PickPlaceCan and PickPlace twins: each replay runs among the
    twin's mirrored bins (put back where its ``model_file`` has them after robosuite's reset moved
    them), and success is robosuite's check at the reflection of each twin state (its check reads
    ``bin2_pos`` from Python), so the twins are kept as their sources are."""
    src, twin = twins.twin(name)
    rep = _validate_replay(twin, src, tmp_path)
    assert "bin2_pos" in rep["environment"]["success_reflected"], rep["environment"]
    with h5py.File(tmp_path / "kept.hdf5", "r") as f:
        assert len(f["data"]) == len(rep["demos"])


ROBOT1_OFFSET = 0.004  # m, test_validate_replay_of_two_arm_twins_checks_both_grippers


def test_validate_replay_of_two_arm_twins_checks_both_grippers(twins, replay_env, tmp_path):
    """``validate --replay`` of TwoArmLift twins: robosuite's success check (the pot lifted, read
    from the sim), the eef deviation of both robots' grip sites from their ``next_obs`` (robot1's
    included), no single-arm analysis of robot0 in the notes (it would call robot1's base a mirror
    image), the joint-limit slack not computed for two arms (as ``inspect``); ``--servo`` refused."""
    import shutil

    from click.testing import CliRunner

    from mirrorgen.cli.main import main

    src, twin0 = twins.twin("twoarmlift")
    twin = tmp_path / "twin.hdf5"  # a copy whose demo_1 says robot1's eef went 4 mm higher than it does
    shutil.copyfile(twin0, twin)
    with h5py.File(twin, "r+") as f:
        f["data/demo_1/next_obs/robot1_eef_pos"][:, 2] += ROBOT1_OFFSET
    rep = _validate_replay(twin, src, tmp_path)
    assert "mirror_images" not in rep["environment"] and rep["environment"]["success_check"].startswith("fine")
    env = replay_env(twin)
    worst = []
    with h5py.File(twin, "r") as f:
        for row in rep["demos"]:
            grp = f["data"][row["name"]]
            assert row["joint_limit_slack_min"] is None
            # each robot's grip site in this file's own open-loop replay against its next_obs
            sites = _replay(env, grp)["traj"][1:, :2]
            dev = [np.linalg.norm(sites[:, i] - grp[f"next_obs/robot{i}_eef_pos"][()], axis=-1).max() * 1e3
                   for i in (0, 1)]
            worst.append(dev)
            assert abs(row["max_eef_deviation_mm"] - max(dev)) < 2e-3, (row, dev)
            assert (row["max_eef_deviation_mm"] < 0.5) == (row["name"] == "demo_0"), row  # demo_1: robot1's 4 mm
    print(f"\ntwoarmlift validate --replay: eef deviation per demo (robot0, robot1) "
          f"{np.round(worst, 4).tolist()} mm")
    r = CliRunner().invoke(main, ["--no-config", "validate", "--replay", "--servo", str(twin),
                                  "--report", str(tmp_path / "s.json")])
    assert r.exit_code == 2 and "--servo is not supported for two-arm files yet" in r.stderr, r.stderr


def test_validate_render_gives_back_a_camera_the_mirror_dropped(twins, tmp_path):
    """A camera with no partner across the exchange plane (TwoArmLift's sideview here; robomimic's
    Transport image files have two, the shoulder cameras) is refused by ``mirror``, which says to
    ``--drop`` it; ``validate --replay --render`` renders every camera of env_args in the twin's
    scene, the dropped one included: the kept file has it again, and its re-rendered eye-in-hand
    images are close to the twin's flipped and exchanged ones."""
    import shutil

    from mirrorgen.commands.twin import mirror_file
    from mirrorgen.validators.replay import replay_file

    src, _ = twins.twin("twoarmlift")
    path = tmp_path / "sideview.hdf5"
    shutil.copyfile(src, path)
    with h5py.File(path, "r+") as f:
        args = json.loads(f["data"].attrs["env_args"])
        args["env_kwargs"]["camera_names"] = list(args["env_kwargs"]["camera_names"]) + ["sideview"]
        f["data"].attrs["env_args"] = json.dumps(args)
        for group in ("obs", "next_obs"):
            g = f["data/demo_0"][group]
            g.create_dataset("sideview_image", data=np.zeros_like(g["agentview_image"][()]))
        for demo in [d for d in f["data"] if d != "demo_0"]:
            del f["data"][demo]
    twin, kept = tmp_path / "twin.hdf5", tmp_path / "kept.hdf5"
    with pytest.raises(MirrorgenError, match="'sideview' has no mirror partner") as e:
        mirror_file(path, twin, progress=False)
    assert "validate --replay --render" in e.value.one_line()
    drop = ("obs/sideview_image", "next_obs/sideview_image")
    mirror_file(path, twin, MirrorOptions(drop=drop), progress=False)
    report = replay_file(twin, kept, render=True, progress=False)
    assert report["kept"] == report["total"] == 1
    key = "obs/robot0_eye_in_hand_image"
    with h5py.File(kept, "r") as k, h5py.File(twin, "r") as t, h5py.File(path, "r") as s:
        g = k["data/demo_0"]
        side = g["obs/sideview_image"][()]
        assert "obs/sideview_image" not in t["data/demo_0"] and "next_obs/sideview_image" in g
        assert side.shape == s["data/demo_0/obs/sideview_image"].shape and side.std() > 10
        rendered, flipped = g[key][()].astype(float), t[f"data/demo_0/{key}"][()].astype(float)
        unflipped = s[f"data/demo_0/{key}"][()].astype(float)
        d_render, d_unflipped = np.abs(rendered - flipped).mean(), np.abs(unflipped - flipped).mean()
        assert 0.0 < d_render < 0.75 * d_unflipped, (d_render, d_unflipped)
