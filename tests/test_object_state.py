"""``obs/object`` layouts and their mirror (:mod:`mirrorgen.scene.object_state`).

Pure tests check the algebra (involution, unit quaternions, the relative-pose derivation for
off-origin frames, errors). Sim tests build the *physically* mirrored robosuite state by hand
(objects reflected about y = 0 with a geometric symmetry of each object, arm in the mirrored
joint configuration) and compare robosuite's own re-read ``object-state`` with
:func:`mirror_object_obs` of the original.
"""
from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mirrorgen.errors import MirrorgenError
from mirrorgen.scene.object_state import (
    KIND_WIDTHS,
    ObjectLayout,
    known_object_layouts,
    layout_from_dict,
    load_object_layout,
    mirror_object_obs, sensor_quat_bodies,
)
from mirrorgen.geometry.reflection import Plane

QUAT_KINDS = ("world_quat", "eef_frame_quat")


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def random_obs(layout: ObjectLayout, rng, T=7):
    x = rng.normal(size=(T, layout.width))
    for c in layout.components:
        if c.kind in QUAT_KINDS:
            # robosuite's mat2quat observables (float32) have w >= 0; xquat ones either sign
            x[:, c.slice] = Rotation.random(T, random_state=rng.integers(1 << 31)).as_quat(
                canonical=c.precision == "float32")
    return x


def random_normals(layout, rng):
    return {b: _unit(rng.normal(size=3)) for b in layout.bodies_needing_normals()}


def _hinge_safe_normals(layout, rng):
    """Normals for which every hinge axis is in (or along) the body's symmetry plane."""
    normals = random_normals(layout, rng)
    for c in layout.components:
        if c.kind == "hinge_angle":
            a = _unit(c.joint_axis)
            v = rng.normal(size=3)
            normals[c.body] = _unit(v - (v @ a) * a)
    return normals


# --------------------------------------------------------------------------------------------
# Shipped table
# --------------------------------------------------------------------------------------------

def test_shipped_table_header_and_known_envs():
    from importlib import resources

    doc = json.loads(resources.files("mirrorgen.data").joinpath("object_layouts.json").read_text())
    assert doc["schema"] == "mirrorgen.object_layouts/1"
    assert doc["generated_by"]["robosuite_version"] == "1.4.1"
    assert "gen_object_layouts.py" in doc["generated_by"]["command"]
    known = known_object_layouts()
    for name in ("Lift", "Stack", "PickPlaceCan", "NutAssemblySquare", "ToolHang", "Square_D0", "Stack_D1"):
        assert name in known
    # robomimic's published obs/object widths
    widths = {"Lift": 10, "PickPlaceCan": 14, "NutAssemblySquare": 14, "ToolHang": 44, "Stack": 23}
    for name, w in widths.items():
        assert load_object_layout(name).width == w


def test_lift_layout_contents():
    lay = load_object_layout("Lift")
    got = [(c.name, c.start, c.stop, c.kind, c.body) for c in lay.components]
    assert got == [("cube_pos", 0, 3, "world_position", "cube_main"),
                   ("cube_quat", 3, 7, "world_quat", "cube_main"),
                   ("gripper_to_cube_pos", 7, 10, "world_displacement", None)]
    assert lay.component("gripper_to_cube_pos").of == ("robot0_eef_pos", "cube_pos")
    assert lay.eef["orientation"]["name"] == "robot0_right_hand"


def test_square_relative_components_are_eef_frame():
    lay = load_object_layout("NutAssemblySquare")
    kinds = {c.name: c.kind for c in lay.components}
    assert kinds == {"SquareNut_pos": "world_position", "SquareNut_quat": "world_quat",
                     "SquareNut_to_robot0_eef_pos": "eef_frame_position",
                     "SquareNut_to_robot0_eef_quat": "eef_frame_quat"}


def test_mimicgen_aliases():
    assert load_object_layout("Square_D0").components == load_object_layout("NutAssemblySquare").components
    d1 = load_object_layout("Square_D1")
    assert d1.width == 17 and d1.components[-1].name == "peg1_pos" and not d1.verified_in_sim
    assert load_object_layout("Stack_D1").names == load_object_layout("Stack").names


@pytest.mark.parametrize("name", ["Coffee_D2", "Threading_D0", "NoSuchEnv", "PickPlaceSingle"])
def test_unknown_env_error(name):
    with pytest.raises(MirrorgenError) as ei:
        load_object_layout(name)
    assert ei.value.key == "obs/object"
    assert "unknown" in ei.value.message and "--object-layout" in ei.value.one_line()


def test_custom_layout_file(tmp_path):
    one = {"components": [{"name": "thing_pos", "start": 0, "stop": 3, "kind": "world_position", "body": "thing"},
                          {"name": "thing_quat", "start": 3, "stop": 7, "kind": "world_quat", "body": "thing"}]}
    p = tmp_path / "one.json"
    p.write_text(json.dumps(one))
    lay = load_object_layout("Coffee_D2", path=p)
    assert lay.width == 7 and lay.names == ("thing_pos", "thing_quat")
    full = {"schema": "mirrorgen.object_layouts/1", "envs": {"Coffee_D2": one}}
    p2 = tmp_path / "full.json"
    p2.write_text(json.dumps(full))
    assert load_object_layout("Coffee_D2", path=p2).names == lay.names
    with pytest.raises(MirrorgenError, match="no entry for env 'Lift'"):
        load_object_layout("Lift", path=p2)


@pytest.mark.parametrize("bad, match", [
    ({"components": [{"name": "a", "start": 0, "stop": 3, "kind": "world_quat", "body": "b"}]}, "needs 4"),
    ({"components": [{"name": "a", "start": 1, "stop": 4, "kind": "world_position"}]}, "expected 0"),
    ({"components": [{"name": "a", "start": 0, "stop": 3, "kind": "velocity"}]}, "unknown kind"),
    ({"components": [{"name": "a", "start": 0, "stop": 4, "kind": "world_quat"}]}, "needs the name of its body"),
    ({"components": []}, "non-empty"),
])
def test_bad_layouts(bad, match):
    with pytest.raises(MirrorgenError, match=match) as ei:
        layout_from_dict("X", bad)
    assert ei.value.key == "obs/object"


# --------------------------------------------------------------------------------------------
# Pure mirror properties
# --------------------------------------------------------------------------------------------

PLANES = [Plane.world_y(), Plane(normal=[0.1, 1.0, -0.05], point=[0.2, 0.03, 0.8])]


@pytest.mark.parametrize("name", ["Lift", "Stack", "NutAssemblySquare", "PickPlace", "ToolHang", "Door",
                                  "Wipe", "Square_D2"])
@pytest.mark.parametrize("plane", PLANES, ids=["y0", "tilted"])
def test_involution_and_unit_quats(name, plane):
    rng = np.random.default_rng(7)
    lay = load_object_layout(name)
    x = random_obs(lay, rng)
    normals = _hinge_safe_normals(lay, rng)
    if name == "Door":
        # off-origin handle site: a normal with m . t = 0 keeps handle_pos / handle_to_eef_pos mirrorable
        t = np.asarray(lay.component("handle_pos").frame_pos_in_body)
        a = _unit(lay.component("handle_qpos").joint_axis)
        normals["Door_latch"] = _unit(np.cross(t, a))
    m_eef = _unit(rng.normal(size=3))
    y = mirror_object_obs(x, lay, plane, object_normals=normals, eef_tool_normal=m_eef)
    assert y.shape == x.shape and y.dtype == x.dtype
    z = mirror_object_obs(y, lay, plane, object_normals=normals, eef_tool_normal=m_eef)
    np.testing.assert_allclose(z, x, atol=1e-12)
    for c in lay.components:
        if c.kind in QUAT_KINDS:
            np.testing.assert_allclose(np.linalg.norm(y[:, c.slice], axis=1), 1.0, atol=1e-12)
            if c.precision == "float32":  # robosuite's mat2quat sign
                assert np.all(y[:, c.slice][:, 3] >= 0), c.name
        if c.kind == "scalar_unchanged":
            np.testing.assert_array_equal(y[:, c.slice], x[:, c.slice])


def test_float32_input_keeps_dtype():
    lay = load_object_layout("Lift")
    x = random_obs(lay, np.random.default_rng(0)).astype(np.float32)
    y = mirror_object_obs(x, lay, Plane.world_y(), object_normals={"cube_main": [1, 0, 0]})
    assert y.dtype == np.float32


def test_width_mismatch_names_key_and_widths():
    lay = load_object_layout("NutAssemblySquare")
    with pytest.raises(MirrorgenError) as ei:
        mirror_object_obs(np.zeros((5, 10)), lay, Plane.world_y(), object_normals={}, eef_tool_normal=[0, 1, 0])
    assert ei.value.key == "obs/object"
    assert "10 columns" in ei.value.message and "has 14" in ei.value.message


def test_missing_normals_and_eef_normal_are_errors():
    lay = load_object_layout("NutAssemblySquare")
    x = random_obs(lay, np.random.default_rng(1))
    with pytest.raises(MirrorgenError, match="SquareNut_main") as ei:
        mirror_object_obs(x, lay, Plane.world_y(), object_normals={}, eef_tool_normal=[0, 1, 0])
    assert ei.value.key == "obs/object"
    with pytest.raises(MirrorgenError, match="eef_tool_normal"):
        mirror_object_obs(x, lay, Plane.world_y(), object_normals={"SquareNut_main": [0, 1, 0]})


def test_unknown_kind_refused():
    lay = layout_from_dict("X", {"components": [{"name": "mystery", "start": 0, "stop": 2, "kind": "unknown"}]})
    with pytest.raises(MirrorgenError, match="does not know"):
        mirror_object_obs(np.zeros((3, 2)), lay, Plane.world_y())


def test_hinge_rules():
    lay = load_object_layout("Door")
    x = random_obs(lay, np.random.default_rng(2))
    hinge = lay.component("hinge_qpos")          # Door_door, axis z
    t = np.asarray(lay.component("handle_pos").frame_pos_in_body)
    base = {"Door_latch": _unit(np.cross(t, [0, 1, 0]))}   # latch axis y in-plane, handle on-plane
    y = mirror_object_obs(x, lay, Plane.world_y(), object_normals=base | {"Door_door": [1, 0, 0]})
    np.testing.assert_array_equal(y[:, hinge.slice], -x[:, hinge.slice])
    y = mirror_object_obs(x, lay, Plane.world_y(), object_normals=base | {"Door_door": [0, 0, 1]})
    np.testing.assert_array_equal(y[:, hinge.slice], x[:, hinge.slice])
    with pytest.raises(MirrorgenError, match="neither in nor normal"):
        mirror_object_obs(x, lay, Plane.world_y(), object_normals=base | {"Door_door": [1, 0, 1]})
    # a normal putting the handle site off the latch's symmetry plane: displacement refused
    with pytest.raises(MirrorgenError, match="off the symmetry plane"):
        mirror_object_obs(x, lay, Plane.world_y(), object_normals={"Door_latch": [1, 0, 0], "Door_door": [1, 0, 0]})


# --------------------------------------------------------------------------------------------
# The derivation, against explicit rigid-body mirroring (no simulator)
# --------------------------------------------------------------------------------------------

def _obs_from_poses(p_b, r_b, t, r_bf, p_e, r_e):
    """ToolHang-style observables of a site F at (t, R_BF) in body B, robosuite's definitions."""
    p_f = p_b + r_b @ t
    r_f = r_b @ r_bf
    q = lambda r: Rotation.from_matrix(r).as_quat()  # noqa: E731
    return np.concatenate([p_f, q(r_f), r_e.T @ (p_f - p_e), q(r_e.T @ r_f), p_f - p_e])


SYNTH = {"components": [
    {"name": "f_pos", "start": 0, "stop": 3, "kind": "world_position", "body": "B", "frame": {"type": "site", "name": "F"}},
    {"name": "f_quat", "start": 3, "stop": 7, "kind": "world_quat", "body": "B", "frame": {"type": "site", "name": "F"}},
    {"name": "f_to_eef_pos", "start": 7, "stop": 10, "kind": "eef_frame_position", "body": "B",
     "frame": {"type": "site", "name": "F"}},
    {"name": "f_to_eef_quat", "start": 10, "stop": 14, "kind": "eef_frame_quat", "body": "B",
     "frame": {"type": "site", "name": "F"}},
    {"name": "gripper_to_f", "start": 14, "stop": 17, "kind": "world_displacement", "of": ["f_pos", "eef_pos"],
     "of_points": [{"body": "B"}, {"body": None}]},
]}


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("plane", PLANES, ids=["y0", "tilted"])
def test_relative_components_match_rigid_mirror(seed, plane):
    rng = np.random.default_rng(seed)
    t = rng.normal(size=3) * 0.1
    r_bf = Rotation.random(random_state=seed).as_matrix()
    m_b = _unit(rng.normal(size=3))
    m_e = _unit(rng.normal(size=3))
    comps = json.loads(json.dumps(SYNTH))
    for c in comps["components"]:
        if c.get("frame"):
            c["frame_pos_in_body"] = t.tolist()
            c["frame_quat_in_body_xyzw"] = Rotation.from_matrix(r_bf).as_quat().tolist()
    # the displacement's point is off-plane too: exclude it (refused, see test_hinge_rules)
    comps["components"] = comps["components"][:4]
    lay = layout_from_dict("synthetic", comps)
    S, c_b, c_e = plane.linear, np.eye(3) - 2 * np.outer(m_b, m_b), np.eye(3) - 2 * np.outer(m_e, m_e)
    p_b, r_b = rng.normal(size=3), Rotation.random(random_state=seed + 100).as_matrix()
    p_e, r_e = rng.normal(size=3), Rotation.random(random_state=seed + 200).as_matrix()
    x = _obs_from_poses(p_b, r_b, t, r_bf, p_e, r_e)[:14]
    # physically mirrored scene: the body and the hand reflected as rigid bodies
    want = _obs_from_poses(plane.reflect_points(p_b), S @ r_b @ c_b, t, r_bf,
                           plane.reflect_points(p_e), S @ r_e @ c_e)[:14]
    got = mirror_object_obs(x[None], lay, plane, object_normals={"B": m_b}, eef_tool_normal=m_e)[0]
    for c in lay.components:
        a, b = got[c.slice], want[c.slice]
        if c.kind in QUAT_KINDS:
            assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-12, c.name
        else:
            np.testing.assert_allclose(a, b, atol=1e-12, err_msg=c.name)


def test_displacement_on_plane_point():
    lay = layout_from_dict("synthetic", {"components": [SYNTH["components"][4] | {"start": 0, "stop": 3}]})
    v = np.array([[0.1, 0.2, 0.3]])
    np.testing.assert_allclose(mirror_object_obs(v, lay, Plane.world_y()), [[0.1, -0.2, 0.3]])


# --------------------------------------------------------------------------------------------
# Against the simulator
# --------------------------------------------------------------------------------------------

HAVE_ROBOSUITE = importlib.util.find_spec("robosuite") is not None
PANDA_S = np.array([-1, 1, -1, 1, -1, 1, -1])


def _box_corners(model, g):
    size = model.geom_size[g]
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    r = Rotation.from_quat(np.roll(model.geom_quat[g], -1)).as_matrix()
    return (signs * size) @ r.T + model.geom_pos[g]


def _body_symmetry_normal(model, body_name):
    """First local axis (x, y, z) whose reflection maps the body's box geoms onto themselves."""
    import mujoco

    b = model.body_name2id(body_name)
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == b]
    assert geoms and all(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX for g in geoms), body_name
    corners = [np.round(_box_corners(model, g), 9) for g in geoms]
    key = lambda pts: sorted(map(tuple, pts))  # noqa: E731
    shapes = sorted(key(c) for c in corners)
    for axis in np.eye(3):
        c = np.eye(3) - 2 * np.outer(axis, axis)
        if sorted(key(np.round(pts @ c.T, 9)) for pts in corners) == shapes:
            return axis
    return None


def _make_env(name):
    import robosuite
    from robosuite.controllers import load_controller_config

    env = robosuite.make(name, robots="Panda", controller_configs=load_controller_config(default_controller="OSC_POSE"),
                         has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False,
                         use_object_obs=True, ignore_done=True, control_freq=20)
    for ob in sorted(env.observation_names):
        if "joint_pos" in ob or "eef_vel" in ob:
            env.modify_observable(ob, "active", True)
    return env


def _free_bodies(env):
    import mujoco

    m = env.sim.model
    return [(j, m.body_id2name(int(m.jnt_bodyid[j]))) for j in range(m.njnt)
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]


def _mirror_sim_state(env, normals, plane):
    """Set the physically mirrored state: free objects reflected, arm by the joint map."""
    sim, robot = env.sim, env.robots[0]
    m = sim.model
    S = plane.linear
    for j, body in _free_bodies(env):
        adr = m.jnt_qposadr[j]
        p, q_wxyz = sim.data.qpos[adr:adr + 3].copy(), sim.data.qpos[adr + 3:adr + 7].copy()
        mb = normals[body]
        r = Rotation.from_quat(np.roll(q_wxyz, -1)).as_matrix()
        r_star = S @ r @ (np.eye(3) - 2 * np.outer(mb, mb))
        sim.data.qpos[adr:adr + 3] = plane.reflect_points(p)
        sim.data.qpos[adr + 3:adr + 7] = np.roll(Rotation.from_matrix(r_star).as_quat(), 1)
    qi = np.asarray(robot._ref_joint_pos_indexes, dtype=int)
    gi = np.asarray(robot._ref_gripper_joint_pos_indexes, dtype=int)
    q_ref = np.asarray(robot.init_qpos)
    sim.data.qpos[qi] = q_ref + PANDA_S * (sim.data.qpos[qi] - q_ref)
    g1, g2 = sim.data.qpos[gi].copy()
    sim.data.qpos[gi] = [-g2, -g1]
    sim.forward()


def _frame_normals(env, plane):
    """m = R(q_ref)^T n for the hand body (frame of robot0_eef_quat) and the grip site."""
    sim, robot = env.sim, env.robots[0]
    qi = np.asarray(robot._ref_joint_pos_indexes, dtype=int)
    saved = sim.data.qpos.copy()
    sim.data.qpos[qi] = robot.init_qpos
    sim.forward()
    r_hand = sim.data.body_xmat[sim.model.body_name2id(robot.robot_model.eef_name)].reshape(3, 3)
    r_site = sim.data.site_xmat[robot.eef_site_id].reshape(3, 3)
    m_hand, m_site = r_hand.T @ plane.normal, r_site.T @ plane.normal
    sim.data.qpos[:] = saved
    sim.forward()
    return m_hand, m_site


def _assert_match(lay, got, want, label):
    for c in lay.components:
        a, b = got[c.slice], want[c.slice]
        if c.kind in QUAT_KINDS:
            err = min(np.abs(a - b).max(), np.abs(a + b).max())
        else:
            err = np.abs(a - b).max()
        assert err < 1e-6, f"{label}: {c.name} ({c.kind}) off by {err:.2e}: mirrored {a} vs sim {b}"


@pytest.mark.sim
@pytest.mark.skipif(not HAVE_ROBOSUITE, reason="needs robosuite")
@pytest.mark.parametrize("env_name", ["Lift", "Stack", "NutAssemblySquare"])
def test_mirror_matches_physically_mirrored_sim(env_name):
    env = _make_env(env_name)
    try:
        env.reset()
        plane = Plane.world_y()
        lay = load_object_layout(env_name)
        normals = {body: _body_symmetry_normal(env.sim.model, body) for _, body in _free_bodies(env)}
        if env_name == "NutAssemblySquare":
            # the handle sticks out along local x: x is not a symmetry, y is
            np.testing.assert_array_equal(normals["SquareNut_main"], [0, 1, 0])
        m_hand, m_site = _frame_normals(env, plane)
        assert abs(m_hand[1]) > 0.999 and abs(m_site[0]) > 0.999   # hand: y, grip site: x
        rng = np.random.default_rng(11)
        for trial in range(3):
            env.reset()
            sim, robot = env.sim, env.robots[0]        # a hard reset rebuilds the sim
            qi = np.asarray(robot._ref_joint_pos_indexes, dtype=int)
            gi = np.asarray(robot._ref_gripper_joint_pos_indexes, dtype=int)
            sim.data.qpos[qi] = robot.init_qpos + rng.uniform(-0.4, 0.4, 7)
            sim.data.qpos[gi] = [0.025, -0.01]
            for j, _ in _free_bodies(env):   # off-plane, tilted objects: nothing symmetric by accident
                adr = sim.model.jnt_qposadr[j]
                sim.data.qpos[adr:adr + 3] += rng.uniform(-0.05, 0.05, 3)
                sim.data.qpos[adr + 3:adr + 7] = np.roll(Rotation.random(random_state=rng.integers(1 << 31)).as_quat(), 1)
            sim.forward()
            x = np.asarray(env._get_observations(force_update=True)["object-state"], dtype=np.float64)
            assert x.shape == (lay.width,)
            got = mirror_object_obs(x[None], lay, plane, object_normals=normals, eef_tool_normal=m_hand)[0]
            _mirror_sim_state(env, normals, plane)
            want = np.asarray(env._get_observations(force_update=True)["object-state"], dtype=np.float64)
            _assert_match(lay, got, want, f"{env_name} trial {trial}")
            assert np.abs(got - x).max() > 1e-2      # the mirror did something
            if any(c.kind.startswith("eef_frame") for c in lay.components):
                # the relative pose is in the *hand* frame: the grip site's normal is the wrong flip
                wrong = mirror_object_obs(x[None], lay, plane, object_normals=normals, eef_tool_normal=m_site)[0]
                with pytest.raises(AssertionError):
                    _assert_match(lay, wrong, want, "grip-site normal")
    finally:
        env.close()


@pytest.mark.parametrize("name", ["Lift", "Stack", "NutAssemblySquare", "PickPlace"])
def test_body_quats_take_the_sensor_sign(name):
    """xquat components take exactly the sign of the reference rows given for them (the twin's
    own MuJoCo state); NaN rows continue the previous row's sign; other components are unaffected."""
    rng = np.random.default_rng(3)
    lay = load_object_layout(name)
    x = random_obs(lay, rng, T=9)
    normals = _hinge_safe_normals(lay, rng)
    m_eef = _unit(rng.normal(size=3))
    plane = Plane.world_y()
    y = mirror_object_obs(x, lay, plane, object_normals=normals, eef_tool_normal=m_eef)
    bodies = sensor_quat_bodies(lay)
    assert bodies and all(lay.component(c).kind == "world_quat" for c in bodies)
    signs = rng.choice([-1.0, 1.0], size=(9, 1))
    refs = {c: signs * y[:, lay.component(c).slice] for c in bodies}
    for r in refs.values():
        r[-1] = np.nan
    z = mirror_object_obs(x, lay, plane, object_normals=normals, eef_tool_normal=m_eef, sensor_quats_xyzw=refs)
    for c in lay.components:
        if c.name in bodies:
            np.testing.assert_array_equal(z[:-1, c.slice], (signs * y[:, c.slice])[:-1])
            last = z[-1, c.slice]  # unknown reference: +-y, in the hemisphere of the row before
            assert np.array_equal(last, y[-1, c.slice]) or np.array_equal(last, -y[-1, c.slice])
            assert last @ z[-2, c.slice] > 0
        else:
            np.testing.assert_array_equal(z[:, c.slice], y[:, c.slice])
