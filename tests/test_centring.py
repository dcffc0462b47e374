"""Off-centre camera centring (mirrorgen.scene.centring): image roll, pinhole projection, mirror planes.

Pure tests use a synthetic camera or a tiny MJCF; the ``sim`` tests check the pixel convention
against real robosuite 1.4.1 renders (coloured marker centroids), robosuite's own camera
matrices, and the centring of an off-centre camera added to the Lift scene.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mirrorgen.scene.centring import (
    PinholeCamera,
    camera_from_model,
    camera_mirror_plane,
    centre_live_image,
    centred_camera,
    centred_camera_plane,
    centring_shift,
    filled_columns,
    pixel_rays,
    plane_agreement,
    project_points,
    roll_approximation_error,
    roll_images,
)
from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.reflection import Plane



def look_at(pos, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World-from-camera rotation (MuJoCo: x right, y up, looking along -z) aimed at ``target``."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return np.column_stack([x, y, -f])


def synthetic_camera(h=84, w=84, fovy=45.0, pos=(0.6, 0.35, 1.4), target=(0.0, 0.0, 0.9)) -> PinholeCamera:
    return PinholeCamera("synthetic", np.array(pos, float), look_at(pos, target), fovy, h, w)


# ---------------------------------------------------------------------------------------------
# roll
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("shift", [-83, -17, -1, 0, 1, 5, 40, 83])
def test_roll_is_np_roll_with_marked_strip(shift):
    rng = np.random.default_rng(shift + 100)
    imgs = rng.integers(1, 256, size=(3, 84, 84, 3), dtype=np.uint8)  # no zeros: the fill is visible
    before = imgs.copy()
    out = roll_images(imgs, shift)
    assert out.dtype == np.uint8 and out.shape == imgs.shape
    np.testing.assert_array_equal(imgs, before)  # pure
    ref = np.roll(imgs, shift, axis=2)
    strip = filled_columns(84, shift)
    mask = np.zeros(84, bool)
    mask[strip] = True
    assert mask.sum() == abs(shift)
    np.testing.assert_array_equal(out[:, :, ~mask], ref[:, :, ~mask])  # exact where not filled
    assert np.all(out[:, :, mask] == 0)
    if shift > 0:
        assert strip == slice(0, shift)
    elif shift < 0:
        assert strip == slice(84 + shift, 84)


def test_roll_shift_sign_and_fill_values():
    img = np.zeros((1, 2, 6, 3), np.uint8)
    img[0, :, 1] = 200  # a bright column at index 1
    right = roll_images(img, 2, fill=(255, 0, 255))
    assert np.all(right[0, :, 3] == 200)  # positive shift moves content right
    assert np.all(right[0, :, :2] == np.array([255, 0, 255], np.uint8))
    left = roll_images(img, -1, fill=7)
    assert np.all(left[0, :, 0] == 200) and np.all(left[0, :, 5] == 7)
    np.testing.assert_array_equal(roll_images(img, 0), img)
    f = np.random.default_rng(0).random((2, 4, 5, 1)).astype(np.float32)
    np.testing.assert_array_equal(roll_images(f, 1, fill=-1.0)[:, :, 1:], f[:, :, :4])


def test_centre_live_image_is_the_same_roll():
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, size=(4, 84, 84, 3), dtype=np.uint8)
    batch = roll_images(frames, -6)
    for t in range(4):
        np.testing.assert_array_equal(centre_live_image(frames[t], -6), batch[t])


@pytest.mark.parametrize("bad", [
    dict(shift=84), dict(shift=-84), dict(shift=1.5), dict(shift=True), dict(fill=256), dict(fill=-1),
    dict(fill=(1, 2)), dict(images=np.zeros((84, 84, 3), np.uint8)),
])
def test_roll_rejects_bad_arguments(bad):
    args = dict(images=np.zeros((1, 84, 84, 3), np.uint8), shift=3, fill=0)
    args.update(bad)
    with pytest.raises(MirrorgenError):
        roll_images(**args)


# ---------------------------------------------------------------------------------------------
# projection
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("h,w", [(84, 84), (84, 128), (120, 160)])
def test_optical_axis_projects_to_image_centre_and_axes_orientation(h, w):
    cam = synthetic_camera(h, w)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    np.testing.assert_allclose(cam.focal_px, (h / 2) / np.tan(np.radians(45.0) / 2), rtol=1e-12)
    on_axis = cam.position + np.outer([0.3, 1.0, 2.5], cam.forward)
    np.testing.assert_allclose(project_points(cam, on_axis), [[cx, cy]] * 3, atol=1e-9)
    p = cam.position + cam.forward + 0.1 * cam.x_axis + 0.1 * cam.y_axis  # right and up
    u, v = project_points(cam, p)
    assert u > cx and v < cy  # right -> larger column, up -> smaller row (upright image)
    np.testing.assert_allclose([u - cx, cy - v], [0.1 * cam.focal_px] * 2, rtol=1e-12)
    assert np.all(np.isnan(project_points(cam, cam.position - cam.forward)))  # behind


def test_pixel_rays_invert_projection():
    cam = synthetic_camera(84, 100)
    uv = np.random.default_rng(2).uniform(-0.5, 83.5, size=(50, 2))
    rays = pixel_rays(cam, uv)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(project_points(cam, cam.position + 1.7 * rays), uv, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# cameras from a model XML
# ---------------------------------------------------------------------------------------------

TINY_XML = """
<mujoco>
  <worldbody>
    <camera name="fixed" pos="1 0 1" xyaxes="0 1 0 -0.6 0 0.8" fovy="60"/>
    <body name="stand" pos="0 0 1"><camera name="on_stand" pos="0.1 0 0"/></body>
    <body name="hand"><joint name="j" type="hinge" axis="0 0 1"/><geom type="box" size=".1 .1 .1"/>
      <camera name="eye_in_hand" pos="0.1 0 0"/></body>
    <camera name="tracker" mode="targetbody" target="hand" pos="2 0 1"/>
  </worldbody>
</mujoco>
"""


def test_camera_from_model_reads_pose_and_fov():
    cam = camera_from_model(TINY_XML, "fixed", 84, 84)
    np.testing.assert_allclose(cam.position, [1, 0, 1], atol=1e-12)
    np.testing.assert_allclose(cam.x_axis, [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(cam.y_axis, [-0.6, 0, 0.8], atol=1e-9)
    np.testing.assert_allclose(cam.forward, np.cross(cam.y_axis, cam.x_axis), atol=1e-9)  # -z
    assert cam.fovy_deg == 60.0 and cam.world_fixed and cam.body == "world"
    np.testing.assert_allclose(cam.focal_px, 42 / np.tan(np.radians(30)), rtol=1e-12)
    plane = camera_mirror_plane(cam)
    np.testing.assert_allclose(plane.normal, [0, 1, 0], atol=1e-9)
    assert camera_from_model(TINY_XML, "on_stand", 84, 84).world_fixed  # static body: fine


def test_missing_camera_names_the_cameras():
    with pytest.raises(MirrorgenError) as err:
        camera_from_model(TINY_XML, "agentview", 84, 84)
    assert err.value.key == "model_file"
    for name in ("fixed", "on_stand", "eye_in_hand", "tracker"):
        assert name in str(err.value)


@pytest.mark.parametrize("name", ["eye_in_hand", "tracker"])
def test_moving_cameras_are_refused_for_centring(name):
    cam = camera_from_model(TINY_XML, name, 84, 84)
    assert not cam.world_fixed
    with pytest.raises(MirrorgenError, match="not fixed in the world"):
        centring_shift(cam, [0.0, 0.0, 0.0])
    with pytest.raises(MirrorgenError, match="not fixed in the world"):
        centred_camera_plane(cam, 3)


# ---------------------------------------------------------------------------------------------
# shift and the centred plane
# ---------------------------------------------------------------------------------------------

def test_centring_shift_moves_point_to_centre_column_with_documented_rounding():
    cam = synthetic_camera()
    c = cam.centre_column
    rng = np.random.default_rng(3)
    for _ in range(200):
        u, v = rng.uniform(0, 83, size=2)
        p = cam.position + 1.2 * pixel_rays(cam, [u, v])
        s = centring_shift(cam, p)
        assert abs(u + s - c) <= 0.5 + 1e-9
        assert np.sign(s) == -np.sign(u - c) or s == 0  # TCP right of centre -> roll left
        # the mirrored image puts the point at column 2c - u: exactly the negated shift
        assert centring_shift(cam, cam.position + 1.2 * pixel_rays(cam, [2 * c - u, v])) == -s
    # halves round toward zero (the smaller roll)
    for u, want in [(c - 0.5, 0), (c + 0.5, 0), (c - 1.5, 1), (c + 2.5, -2), (c - 0.51, 1)]:
        assert centring_shift(cam, cam.position + pixel_rays(cam, [u, 40.0])) == want


def test_centring_shift_refuses_points_out_of_view():
    cam = synthetic_camera()
    with pytest.raises(MirrorgenError, match="behind"):
        centring_shift(cam, cam.position - cam.forward)
    with pytest.raises(MirrorgenError, match="outside"):
        centring_shift(cam, cam.position + cam.forward + 2.0 * cam.x_axis)


@pytest.mark.parametrize("shift", [-20, -6, 0, 3, 15])
def test_centred_plane_is_the_plane_of_the_fold_column(shift):
    cam = synthetic_camera()
    f, c = cam.focal_px, cam.centre_column
    plane = centred_camera_plane(cam, shift)
    assert abs(plane.signed_distance(cam.position)) < 1e-12
    assert abs(plane.normal @ cam.y_axis) < 1e-12  # contains the image y-axis
    # every point of the plane (in front of the camera) projects to column c - shift
    rng = np.random.default_rng(4)
    pts = plane.project_points(cam.position + cam.forward * rng.uniform(0.5, 2, (20, 1))
                               + rng.uniform(-0.4, 0.4, (20, 3)))
    np.testing.assert_allclose(project_points(cam, pts)[:, 0], c - shift, atol=1e-9)
    # ... i.e. the camera turned about its image y-axis by atan(shift / f)
    virt = centred_camera(cam, shift)
    angle = np.degrees(np.arctan2(np.cross(cam.forward, virt.forward) @ cam.y_axis, cam.forward @ virt.forward))
    np.testing.assert_allclose(angle, np.degrees(np.arctan(shift / f)), atol=1e-9)
    np.testing.assert_allclose(project_points(cam, cam.position + virt.forward), [c - shift, 83 / 2], atol=1e-9)
    if shift == 0:
        agree = plane_agreement(plane, camera_mirror_plane(cam), cam.position + cam.forward)
        assert agree["angle_deg"] < 1e-9 and agree["distance_mm"] < 1e-9


def test_roll_approximation_error_matches_documented_table():
    cam = PinholeCamera("t", np.zeros(3), np.eye(3), 45.0, 84, 84)
    zero = roll_approximation_error(cam, 0)
    assert max(zero.values()) < 1e-9  # a plain flip about the optical axis is exact
    table = {  # shift: rotation max, mirror max, mirror centre-row max, mirror max within 10 px
        2: (0.46, 0.96, 0.68, 0.16), 5: (1.10, 2.46, 1.74, 0.40), 10: (2.01, 5.10, 3.61, 0.79),
        20: (3.21, 10.8, 7.64, 1.57)}
    for s, (rot, mir, mir_row, near) in table.items():
        for sign in (1, -1):
            e = roll_approximation_error(cam, sign * s)
            np.testing.assert_allclose([e["rotation_max_px"], e["mirror_max_px"], e["mirror_centre_row_max_px"]],
                                       [rot, mir, mir_row], atol=0.01)
            assert roll_approximation_error(cam, sign * s, within_px=10)["mirror_max_px"] == pytest.approx(near,
                                                                                                         abs=0.01)


def test_plane_agreement_units():
    a = Plane.world_y()
    b = Plane.from_normal_point([0.0, 1.0, 0.0], [0.0, 0.004, 0.0])
    got = plane_agreement(a, b, [0.0, 0.0, 1.0])
    assert got["angle_deg"] == pytest.approx(0.0, abs=1e-12)
    assert got["distance_mm"] == pytest.approx(4.0)
    tilted = Plane.from_normal_point([np.sin(np.radians(2)), np.cos(np.radians(2)), 0.0], [0, 0, 0])
    assert plane_agreement(a, tilted, [[0, 0, 0], [0.1, 0, 0]])["angle_deg"] == pytest.approx(2.0)


# ---------------------------------------------------------------------------------------------
# robosuite 1.4.1: real renders
# ---------------------------------------------------------------------------------------------

CAMERAS = ["agentview", "frontview", "sideview"]
OFFCENTRE_POS = np.array([0.6, 0.35, 1.4])
MARKER = np.array([0.1, -0.15, 0.86])
MARKER_RES = 256


def _vec(x) -> str:
    return " ".join(f"{float(v):.10g}" for v in x)


@pytest.fixture(scope="module")
def lift():
    """Lift with an off-centre camera, its centred twin camera and a magenta marker added."""
    suite = pytest.importorskip("robosuite")
    from robosuite.controllers import load_controller_config

    env = suite.make("Lift", robots="Panda", controller_configs=load_controller_config(default_controller="OSC_POSE"),
                     has_renderer=False, has_offscreen_renderer=True, use_camera_obs=True, camera_names=CAMERAS,
                     camera_heights=84, camera_widths=84, initialization_noise=None)
    obs = env.reset()
    sid = env.sim.model.site_name2id("gripper0_grip_site")
    tcp = env.sim.data.site_xpos[sid].copy()
    np.testing.assert_allclose(obs["robot0_eef_pos"], tcp, atol=1e-9)  # what robomimic stores
    # robosuite's image observations are MuJoCo's bottom-up render (robomimic flips them upright)
    np.testing.assert_array_equal(obs["agentview_image"], env.sim.render(camera_name="agentview", height=84, width=84))
    root = ET.fromstring(env.sim.model.get_xml())
    world = root.find("worldbody")
    ET.SubElement(root.find("asset"), "material", name="mg_marker", rgba="1 0 1 1", emission="1", specular="0")
    ET.SubElement(world, "geom", name="mg_marker", type="sphere", size="0.01", pos=_vec(MARKER),
                  material="mg_marker", contype="0", conaffinity="0", group="1")
    rot = look_at(OFFCENTRE_POS, (0.0, 0.0, 0.85))
    ET.SubElement(world, "camera", name="offcentre", pos=_vec(OFFCENTRE_POS), xyaxes=_vec(np.r_[rot[:, 0], rot[:, 1]]))
    cam = camera_from_model(ET.tostring(root, encoding="unicode"), "offcentre", 84, 84)
    shift = centring_shift(cam, tcp)
    virt = centred_camera(cam, shift)
    ET.SubElement(world, "camera", name="offcentre_centred", pos=_vec(OFFCENTRE_POS),
                  xyaxes=_vec(np.r_[virt.x_axis, virt.y_axis]))
    xml = ET.tostring(root, encoding="unicode")
    env.reset_from_xml_string(xml)
    np.testing.assert_allclose(env.sim.data.site_xpos[sid], tcp, atol=1e-9)  # deterministic reset

    def render(name, size=84):  # robomimic's upright image
        return env.sim.render(camera_name=name, height=size, width=size)[::-1]

    yield dict(env=env, xml=xml, tcp=tcp, shift=shift, render=render, obs=obs)
    env.close()


def _marker_centroid(img: np.ndarray) -> np.ndarray:
    x = img.astype(float) / 255.0
    w = np.clip(np.minimum(x[..., 0], x[..., 2]) - x[..., 1], 0.0, None)
    w[w < 0.2] = 0.0
    assert w.sum() > 5, "marker not visible"
    rows, cols = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    return np.array([(w * cols).sum(), (w * rows).sum()]) / w.sum()  # (u, v)


@pytest.mark.sim
@pytest.mark.parametrize("name", CAMERAS + ["offcentre", "offcentre_centred"])
def test_projection_lands_on_rendered_marker(lift, name):
    """The pixel convention, against a real render: upright rows, pixel-index coordinates."""
    from robosuite.utils.camera_utils import get_camera_transform_matrix

    env = lift["env"]
    cam = camera_from_model(lift["xml"], name, MARKER_RES, MARKER_RES)
    uv = project_points(cam, MARKER)
    seen = _marker_centroid(lift["render"](name, MARKER_RES))
    assert np.max(np.abs(uv - seen)) < 0.25, (uv, seen)
    # robosuite's matrix: same upright image, pixel-corner coordinates (cx = W/2), i.e. ours + 0.5
    m = get_camera_transform_matrix(env.sim, name, MARKER_RES, MARKER_RES)
    h = m @ np.r_[MARKER, 1.0]
    np.testing.assert_allclose(h[:2] / h[2], uv + 0.5, atol=1e-6)


@pytest.mark.sim
def test_grip_site_projection_matches_robosuite_and_obs_images(lift):
    from robosuite.utils.camera_utils import get_camera_transform_matrix, project_points_from_world_to_camera

    env, tcp = lift["env"], lift["tcp"]
    for name in CAMERAS:
        cam = camera_from_model(lift["xml"], name, 84, 84)
        uv = project_points(cam, tcp)
        m = get_camera_transform_matrix(env.sim, name, 84, 84)
        h = m @ np.r_[tcp, 1.0]
        assert np.max(np.abs(h[:2] / h[2] - 0.5 - uv)) < 0.5  # (exactly 0, see the marker test)
        row, col = project_points_from_world_to_camera(tcp[None], m, 84, 84)[0]
        assert abs(col - uv[0]) <= 1.0 and abs(row - uv[1]) <= 1.0


@pytest.mark.sim
def test_agentview_plane_is_world_y(lift):
    cam = camera_from_model(lift["xml"], "agentview", 84, 84)
    agree = plane_agreement(camera_mirror_plane(cam), Plane.world_y(), lift["tcp"])
    assert agree["angle_deg"] < 1.0 and agree["distance_mm"] < 10.0
    assert centring_shift(cam, lift["tcp"]) == 0


@pytest.mark.sim
def test_offcentre_camera_is_centred_on_the_tcp(lift):
    tcp, shift = lift["tcp"], lift["shift"]
    cam = camera_from_model(lift["xml"], "offcentre", 84, 84)
    u = project_points(cam, tcp)[0]
    assert shift != 0 and abs(u - cam.centre_column) > 3
    assert abs(u + shift - cam.centre_column) <= 0.5
    plain, centred = camera_mirror_plane(cam), centred_camera_plane(cam, shift)
    assert abs(plain.signed_distance(tcp)) > 0.02  # the flip of the raw image mirrors about the wrong plane
    assert abs(centred.signed_distance(tcp)) < 0.01
    # the centred camera, rendered for real, sees the TCP on its centre line, and its image
    # matches the rolled image around that line far better than the raw image does
    virt = camera_from_model(lift["xml"], "offcentre_centred", 84, 84)
    assert abs(project_points(virt, tcp)[0] - virt.centre_column) < 0.6
    rolled = roll_images(lift["render"]("offcentre")[None], shift)[0].astype(float)
    real = lift["render"]("offcentre_centred").astype(float)
    raw = lift["render"]("offcentre").astype(float)
    band = slice(31, 53)
    assert np.abs(rolled[:, band] - real[:, band]).mean() < 0.35 * np.abs(raw[:, band] - real[:, band]).mean()
    # sideview: off-centre too; centring brings its TCP to the centre line as well
    side = camera_from_model(lift["xml"], "sideview", 84, 84)
    s = centring_shift(side, tcp)
    assert abs(project_points(side, tcp)[0] + s - side.centre_column) <= 0.5
    assert abs(centred_camera_plane(side, s).signed_distance(tcp)) < 0.01


@pytest.mark.sim
def test_eye_in_hand_is_refused(lift):
    cam = camera_from_model(lift["xml"], "robot0_eye_in_hand", 84, 84)
    assert not cam.world_fixed and cam.body != "world"
    with pytest.raises(MirrorgenError, match="not fixed in the world"):
        centring_shift(cam, lift["tcp"])
