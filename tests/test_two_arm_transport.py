"""robosuite's TwoArmTransport (robomimic's "Transport": two Pandas, ``single-arm-opposed``) mirrored
with default settings, on the ``twoarmtransport_motion`` recording (both arms rising without contact,
agentview and both eye-in-hand cameras at 84x84, so the plane is agentview's flip, y = 0, which
exchanges the arms). The task checks (replay, sensors, pushes) run in ``tests/test_mimicgen_tasks.py``
on the push fixture (``twoarmtransport_push``: agentview only, to keep its recording short); here: what
is special about the task's files, the eye-in-hand cameras included.

* ``obs/object`` (41 columns) is derived from the data (two-arm candidates: positions, quaternions,
  displacements from each robot's grip site) and agrees with the shipped table (its 0/1 contact flags
  ``payload_in_target_bin`` and ``trash_in_trash_bin`` come from the table);
* images: every camera is its partner's flipped (agentview its own, robot0's eye-in-hand camera
  robot1's); the shoulder cameras have no partner across the plane, so their images are refused, and
  ``validate --replay --render`` renders them in the twin's scene;
* ``inspect`` shows the plane, the camera partners and the layout.
"""
from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest

from mirrorgen.errors import MirrorgenError
from mirrorgen.mirror.builder import MirrorOptions, TwinBuilder

pytestmark = pytest.mark.sim

#: robosuite 1.4.1's TwoArmTransport object-state, in its order
OBJECT = ("payload_pos", "payload_quat", "trash_pos", "trash_quat", "lid_handle_pos", "lid_handle_quat", "target_bin_pos",
          "trash_bin_pos", "gripper0_to_payload", "gripper0_to_lid_handle", "gripper1_to_payload", "gripper1_to_trash",
          "payload_in_target_bin", "trash_in_trash_bin")


def test_object_layout_is_derived_and_agrees_with_the_table(twoarmtransport_motion):
    builder = TwinBuilder(twoarmtransport_motion, MirrorOptions())
    with h5py.File(twoarmtransport_motion, "r") as f:
        builder.plan(f)
    lay = builder.layouts["obs/object"]
    assert lay.width == 41 and "agrees with" in lay.source and "0/1 flags" in lay.source, lay.source
    kinds = [c.kind for c in lay.components]
    assert kinds == ["world_position", "world_quat"] * 3 + ["world_position"] * 2 + ["world_displacement"] * 4 \
        + ["scalar_unchanged"] * 2, kinds
    # each displacement names the robot whose grip site it is from: the rule of the exchange needs it
    assert [c.of[1] for c in lay.components if c.kind == "world_displacement"] == \
        ["robot0_eef_pos", "robot0_eef_pos", "robot1_eef_pos", "robot1_eef_pos"]
    assert [c.name for c in lay.components[-2:]] == list(OBJECT[-2:])
    assert all(c.precision == "float32" for c in lay.components if c.kind == "world_quat")  # mat2quat


def test_images_are_flipped_and_exchanged_with_the_arms(twins):
    src, twin = twins.twin("twoarmtransport_motion")
    with h5py.File(twin, "r") as f, h5py.File(src, "r") as s:
        prov = json.loads(f["data"].attrs["mirrorgen"])
        two = prov["two_arm"]
        assert two["kind"] == "exchange" and two["exchanges_arms"] and np.allclose(prov["plane"]["normal"], [0, 1, 0])
        cams = two["camera_partners"]
        assert cams["agentview"] == "agentview" and cams["robot0_eye_in_hand"] == "robot1_eye_in_hand"
        assert cams["shouldercamera0"] is None and cams["shouldercamera1"] is None
        for demo in s["data"]:
            g, o = f["data"][demo], s["data"][demo]
            for group in ("obs", "next_obs"):
                flip = {k: o[f"{group}/{k}_image"][()][:, :, ::-1] for k in ("agentview", "robot0_eye_in_hand",
                                                                              "robot1_eye_in_hand")}
                assert np.array_equal(g[f"{group}/agentview_image"][()], flip["agentview"])
                assert np.array_equal(g[f"{group}/robot0_eye_in_hand_image"][()], flip["robot1_eye_in_hand"])
                assert np.array_equal(g[f"{group}/robot1_eye_in_hand_image"][()], flip["robot0_eye_in_hand"])
            # robot0's keys come from robot1's; the twin's gripper0_to_lid_handle is no slice of the source's
            assert np.allclose(g["obs/robot0_eef_pos"][()], o["obs/robot1_eef_pos"][()] * [1, -1, 1])


def test_a_camera_without_a_mirror_partner_is_refused_in_one_line(twoarmtransport_motion, tmp_path):
    """robomimic's Transport image files hold shouldercamera0/1: the reflection of either is no camera
    of the scene (0.85 m apart in x), so no camera of the twin's scene sees its flipped image."""
    from mirrorgen.commands.twin import mirror_file

    path = tmp_path / "shoulder.hdf5"
    shutil.copyfile(twoarmtransport_motion, path)
    with h5py.File(path, "r+") as f:
        for demo in f["data"]:
            for group in ("obs", "next_obs"):
                g = f["data"][demo][group]
                g.create_dataset("shouldercamera0_image", data=g["agentview_image"][()])
    with pytest.raises(MirrorgenError) as e:
        mirror_file(path, tmp_path / "twin.hdf5", progress=False)
    line = e.value.one_line()
    assert "shouldercamera0_image" in line and "has no mirror partner" in line and "--drop" in line and "\n" not in line
    assert "validate --replay --render" in line
    assert not (tmp_path / "twin.hdf5").exists()
    summary = mirror_file(path, tmp_path / "dropped.hdf5", MirrorOptions(drop=("obs/shouldercamera0_image",
                                                                              "next_obs/shouldercamera0_image")),
                          progress=False)
    assert summary["demos"] == 1


def test_inspect_shows_the_plane_the_camera_partners_and_the_layout(twoarmtransport_motion):
    from click.testing import CliRunner

    from mirrorgen.cli.main import main

    r = CliRunner().invoke(main, ["--no-config", "inspect", "--json", str(twoarmtransport_motion)],
                           catch_exceptions=False)
    info = json.loads(r.stdout)
    assert info["scene"]["two_arm"]["exchanges_arms"] and info["scene"]["mirror_images"] == []
    assert [c["name"] for c in info["layouts"]["obs/object"]["components"]][-2:] == list(OBJECT[-2:])
    assert info["would_mirror"], info["problems"]
    text = CliRunner().invoke(main, ["--no-config", "inspect", str(twoarmtransport_motion)],
                              catch_exceptions=False).stdout
    assert "exchanged" in text and "camera partners" in text and "robot0_eye_in_hand <- robot1_eye_in_hand" in text
    assert "obs/object: layout derived" in text
    assert "transport_start_bin_lid_handle - grip site gripper0_grip_site" in text  # gripper0_to_lid_handle
