"""`mirrorgen preview`: pictures and videos of a demo beside its twin (mirrorgen.commands.preview).

Everything runs on the shipped sample (3 Stack demos, agentview + eye-in-hand 84x84) and its
twin made with ``mirror_file``; no simulator recording. The projection of the end-effector path
is checked against MuJoCo's own renderer of the demo's ``model_file`` (a marker sphere at the
recorded ``robot0_eef_pos``, its centroid in the upright render).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import mujoco
import numpy as np
import pytest

from mirrorgen.scene.centring import camera_from_model, project_points
from mirrorgen.errors import UsageError
from mirrorgen.commands.preview import PreviewOptions, panel_boxes, scaled_pixels, time_steps, write_preview
from mirrorgen.samples import sample_path
from mirrorgen.scene.mjcf import kinematic_model
from mirrorgen.commands.twin import mirror_file

SAMPLE = sample_path()
CAMERAS = ("agentview", "robot0_eye_in_hand")


@pytest.fixture(scope="module")
def twin(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("preview") / "stack_twin.hdf5"
    mirror_file(SAMPLE, path, progress=False)
    return path


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mirrorgen", "preview", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def _model_and_states(path, demo="demo_0"):
    with h5py.File(path, "r") as f:
        g = f["data"][demo]
        return g.attrs["model_file"], g["states"][()], g["obs/robot0_eef_pos"][()], g["obs/agentview_image"][()]


# ---------------------------------------------------------------------------------------------
# the projection, against MuJoCo's camera
# ---------------------------------------------------------------------------------------------

def _marker_centroids(xml: str, states: np.ndarray, points: np.ndarray, camera: str, size: int) -> np.ndarray:
    """Centroid (u, v) of a small emissive sphere at each point, rendered by MuJoCo from ``camera``
    with every model geom and site hidden (nothing can occlude it), in upright pixel-index
    coordinates."""
    model = kinematic_model(xml)
    model.vis.global_.offwidth = max(size, model.vis.global_.offwidth)
    model.vis.global_.offheight = max(size, model.vis.global_.offheight)
    data = mujoco.MjData(model)
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 0
    opt.sitegroup[:] = 0
    out = []
    with mujoco.Renderer(model, size, size) as r:
        for state, p in zip(states, points):
            data.qpos[:] = state[1:1 + model.nq]
            mujoco.mj_forward(model, data)
            r.update_scene(data, camera=camera, scene_option=opt)
            g = r.scene.geoms[r.scene.ngeom]
            mujoco.mjv_initGeom(g, int(mujoco.mjtGeom.mjGEOM_SPHERE), np.array([0.004, 0, 0]), p,
                                np.eye(3).reshape(-1), np.array([1.0, 0.0, 0.0, 1.0], np.float32))
            g.emission = 1.0
            r.scene.ngeom += 1
            img = r.render()  # mujoco.Renderer returns rows top-down (it flips OpenGL's bottom-up read)
            mask = (img[..., 0] > 128) & (img[..., 1] < 80)
            assert mask.sum() > 10, "marker not visible"
            rows, cols = np.nonzero(mask)
            out.append((cols.mean(), rows.mean()))
    return np.array(out)


@pytest.mark.sim
def test_projection_matches_mujoco_render(twin):
    """The eef path's pixels are where MuJoCo itself draws the eef: < 1 px at 84x84, for the
    original in its scene and the twin in its mirrored scene."""
    errors = {}
    for path in (SAMPLE, twin):
        xml, states, eef, _ = _model_and_states(path)
        ts = np.linspace(0, len(eef) - 1, 6).round().astype(int)
        cam84 = camera_from_model(xml, "agentview", 84, 84)
        uv84 = project_points(cam84, eef[ts])
        scale = 4  # render 4x larger for a precise centroid; compare in 84-px units
        centroids = _marker_centroids(xml, states[ts], eef[ts], "agentview", 84 * scale)
        err = np.linalg.norm((centroids + 0.5) / scale - 0.5 - uv84, axis=1)
        errors[path.name] = err.max()
        assert err.max() < 1.0, (path.name, err)
        # the panel coordinates of an upscaled frame are the same projection at the larger size
        big = project_points(camera_from_model(xml, "agentview", 84 * scale, 84 * scale), eef[ts])
        np.testing.assert_allclose(scaled_pixels(uv84, scale), big, atol=1e-9)
    print(f"\nprojection vs MuJoCo render, max error in 84-px units: {errors}")


def test_projection_uses_mujoco_camera_pose_and_recorded_eef():
    """robot0_eef_pos is the grip site MuJoCo computes from the state, and the projection is the
    pinhole of MuJoCo's cam_xpos / cam_xmat / cam_fovy (independently written here)."""
    xml, states, eef, _ = _model_and_states(SAMPLE)
    model = kinematic_model(xml)
    data = mujoco.MjData(model)
    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "agentview")
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "gripper0_grip_site")
    cam = camera_from_model(xml, "agentview", 84, 84)
    for t in range(0, len(eef), 7):
        data.qpos[:] = states[t, 1:1 + model.nq]
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(data.site_xpos[sid], eef[t], atol=1e-6)
        local = data.cam_xmat[cid].reshape(3, 3).T @ (eef[t] - data.cam_xpos[cid])
        f = 42.0 / np.tan(np.radians(model.cam_fovy[cid]) / 2)
        expect = (41.5 + f * local[0] / -local[2], 41.5 - f * local[1] / -local[2])
        np.testing.assert_allclose(project_points(cam, eef[t]), expect, atol=1e-9)


def test_twin_path_is_the_mirrored_path(twin):
    """The twin's path, projected with the twin's own model_file, is the original's reflected
    about the image's centre column (agentview looks along the mirror plane)."""
    xml_s, _, eef_s, _ = _model_and_states(SAMPLE)
    xml_t, _, eef_t, _ = _model_and_states(twin)
    uv_s = project_points(camera_from_model(xml_s, "agentview", 84, 84), eef_s)
    uv_t = project_points(camera_from_model(xml_t, "agentview", 84, 84), eef_t)
    np.testing.assert_allclose(uv_t[:, 0], 83.0 - uv_s[:, 0], atol=0.05)
    np.testing.assert_allclose(uv_t[:, 1], uv_s[:, 1], atol=0.05)
    assert np.ptp(uv_s[:, 0]) > 5  # the path does move sideways: the check has teeth


# ---------------------------------------------------------------------------------------------
# the picture
# ---------------------------------------------------------------------------------------------

def _frames(path, demo, steps):
    with h5py.File(path, "r") as f:
        return {c: f["data"][demo][f"obs/{c}_image"][steps] for c in CAMERAS}


def _panel(img, box):
    x, y, w, h = box
    return img[y:y + h, x:x + w]


def test_png_panels_are_the_stored_frames_and_flips(twin, tmp_path):
    out = tmp_path / "bare.png"
    r = _cli(SAMPLE, twin, "--demo", "demo_1", "--at", "0,30,60", "--no-overlay", "-o", out, "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["time_steps"] == [0, 30, 60] and summary["cameras"] == list(CAMERAS)
    assert summary["path_cameras"] == [] and summary["warnings"] == []
    img = cv2.imread(str(out))
    # 2 cameras x (252 | 4 | 252) + 18 between + label column 64 + margins 14; 3 rows of 252 + 6,
    # title 50, header 44, plot 300, bottom margin 14
    assert img.shape == (50 + 44 + 3 * 258 + 300 + 14, 14 + 64 + 2 * 508 + 18 + 14, 3)
    assert summary["size"] == [img.shape[1], img.shape[0]]
    src = _frames(SAMPLE, "demo_1", [0, 30, 60])
    boxes = panel_boxes([(84, 84), (84, 84)], 3)
    for r_i in range(3):
        for c_i, cam in enumerate(CAMERAS):
            po, pm = (_panel(img, b) for b in boxes[r_i][c_i])
            stored = src[cam][r_i][..., ::-1]  # RGB -> BGR
            np.testing.assert_array_equal(po, np.repeat(np.repeat(stored, 3, 0), 3, 1))
            np.testing.assert_array_equal(pm, po[:, ::-1])  # the twin's frame is the flip, exactly
            assert po.std() > 10  # a real image, not an empty panel


def test_png_overlay_only_on_third_person_camera_and_on_the_path(twin, tmp_path):
    bare, drawn = tmp_path / "bare.png", tmp_path / "drawn.png"
    for out, extra in ((bare, ["--no-overlay"]), (drawn, [])):
        write_preview(SAMPLE, twin, out, PreviewOptions(demo="demo_0", at=(40,), overlay=not extra))
    a, b = cv2.imread(str(bare)), cv2.imread(str(drawn))
    (ao, am), (eo, em) = panel_boxes([(84, 84), (84, 84)], 1)[0]
    np.testing.assert_array_equal(_panel(a, eo), _panel(b, eo))  # eye-in-hand: moving camera, no path
    np.testing.assert_array_equal(_panel(a, em), _panel(b, em))
    xml, _, eef, _ = _model_and_states(SAMPLE)
    uv = scaled_pixels(project_points(camera_from_model(xml, "agentview", 84, 84), eef[40]), 3)
    for box, colour in ((ao, (200, 110, 30)), (am, (20, 125, 240))):
        pa, pb = _panel(a, box).astype(int), _panel(b, box).astype(int)
        changed = np.any(pa != pb, axis=2)
        assert changed.sum() > 200
        # the current point's ring is drawn around the projected eef (twin: at the mirrored column)
        u = uv[0] if box is ao else 251 - uv[0]
        ring = pb[int(round(uv[1])) - 10:int(round(uv[1])) + 11, int(round(u)) - 10:int(round(u)) + 11]
        assert np.any(np.all(np.abs(ring - colour) < 30, axis=2)), "the ring is not at the projected eef"


def test_png_without_cameras_is_the_plot_alone(twin, tmp_path):
    """No image keys: the preview is the eef plot, and stderr says so."""
    paths = []
    for path in (SAMPLE, twin):
        copy = tmp_path / path.name
        shutil.copy(path, copy)
        with h5py.File(copy, "a") as f:
            for c in CAMERAS:
                del f[f"data/demo_0/obs/{c}_image"]
        paths.append(copy)
    out = tmp_path / "plot.png"
    r = _cli(*paths, "--no-check", "-o", out)
    assert r.returncode == 0, r.stderr
    assert "no camera images" in r.stderr and "plot only" in r.stderr
    img = cv2.imread(str(out))
    assert img.shape == (50 + 300 + 14, 900, 3)
    blue = np.all(np.abs(img.astype(int) - (200, 110, 30)) < 30, axis=2)
    orange = np.all(np.abs(img.astype(int) - (20, 125, 240)) < 30, axis=2)
    assert blue.sum() > 500 and orange.sum() > 300  # both curves are drawn


def test_time_steps():
    assert time_steps(74) == [0, 24, 49, 73]
    assert time_steps(74, steps=2) == [0, 73]
    assert time_steps(3, steps=10) == [0, 1, 2]
    assert time_steps(74, at=[40, 0, 40]) == [0, 40]
    for kwargs in ({"at": [74]}, {"steps": 0}, {"steps": 2, "at": [1]}, {"at": []}):
        with pytest.raises(UsageError):
            time_steps(74, **kwargs)


# ---------------------------------------------------------------------------------------------
# the video
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_video_has_one_frame_per_step(twin, tmp_path, suffix):
    out = tmp_path / f"preview{suffix}"
    summary = write_preview(SAMPLE, twin, out, PreviewOptions(demo="demo_2", fps=20))
    with h5py.File(SAMPLE, "r") as f:
        T = f["data/demo_2/actions"].shape[0]
    assert summary["frames"] == T and summary["output"] == str(out)
    cap = cv2.VideoCapture(str(out))
    try:
        assert cap.isOpened()
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == T
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(20, abs=0.01)
        n, frame = 0, None
        while True:
            ok, f = cap.read()
            if not ok:
                break
            if n == 0:
                frame = f
            n += 1
    finally:
        cap.release()
    assert n == T
    assert frame.shape[1] == summary["size"][0] and frame.shape[0] == summary["size"][1]
    # the first frame shows the stored first frames (lossy codec: compare loosely)
    top = 50 + 44
    stored = _frames(SAMPLE, "demo_2", [0])["robot0_eye_in_hand"][0][..., ::-1]
    (_, _), (eo, em) = panel_boxes([(84, 84), (84, 84)], 1)[0]
    x, _, w, h = eo
    got = frame[top:top + h, x - 64:x - 64 + w].astype(float)  # the video has no label column
    expect = np.repeat(np.repeat(stored, 3, 0), 3, 1).astype(float)
    assert np.abs(got - expect).mean() < 12
    assert not list(tmp_path.glob(".*mirrorgen-tmp*"))


# ---------------------------------------------------------------------------------------------
# errors and warnings
# ---------------------------------------------------------------------------------------------

def _one_error_line(r, code, *words):
    assert r.returncode == code, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_errors_are_one_line(twin, tmp_path):
    out = tmp_path / "p.png"
    _one_error_line(_cli(SAMPLE, twin, "--demo", "demo_9", "-o", out), 1, "demo demo_9", "no such demo",
                    "sample_stack.hdf5")
    _one_error_line(_cli(SAMPLE, twin, "-o", tmp_path / "p.gif"), 2, "p.gif", ".gif")
    _one_error_line(_cli(SAMPLE, twin, "-o", tmp_path / "p"), 2, "no suffix")
    _one_error_line(_cli(SAMPLE, twin, "--at", "0,500", "-o", out), 2, "500", "0..73")
    _one_error_line(_cli(SAMPLE, twin, "--at", "a,b", "-o", out), 2, "--at")
    _one_error_line(_cli(SAMPLE, twin, "--steps", "3", "-o", tmp_path / "p.mp4"), 2, "every step")
    _one_error_line(_cli(SAMPLE, tmp_path / "missing.hdf5", "-o", out), 1, "missing.hdf5", "no such file")
    assert not list(tmp_path.iterdir())  # nothing written, no temporaries

    out.write_bytes(b"keep")
    _one_error_line(_cli(SAMPLE, twin, "-o", out), 1, "already exists", "--overwrite")
    assert out.read_bytes() == b"keep"


def test_lengths_differ_is_an_error(twin, tmp_path):
    short = tmp_path / "short_twin.hdf5"
    shutil.copy(twin, short)
    with h5py.File(short, "a") as f:
        g = f["data/demo_0/obs"]
        x = g["robot0_eef_pos"][()]
        del g["robot0_eef_pos"]
        g["robot0_eef_pos"] = x[:-5]
    r = _cli(SAMPLE, short, "-o", tmp_path / "p.png")
    _one_error_line(r, 1, "short_twin.hdf5", "demo demo_0", "lengths differ")
    assert not (tmp_path / "p.png").exists()


def test_not_a_twin_of_source_warns(twin, tmp_path):
    """A TWIN that does not record SOURCE (digest) still previews, with a warning."""
    other = tmp_path / "other.hdf5"
    shutil.copy(SAMPLE, other)
    with h5py.File(other, "a") as f:
        f["data"].attrs["note"] = "changed"  # a different file: its digest differs
    r = _cli(other, twin, "-o", tmp_path / "a.png")
    assert r.returncode == 0, r.stderr
    assert "warning:" in r.stderr and "sample_stack.hdf5" in r.stderr and "digest" in r.stderr
    r = _cli(twin, SAMPLE, "-o", tmp_path / "b.png")  # swapped
    assert r.returncode == 0, r.stderr
    assert "no mirrorgen provenance" in r.stderr and "swapped" in r.stderr
    r = _cli(SAMPLE, twin, "-o", tmp_path / "c.png")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
