"""The target pose a robosuite OSC action commands: the paper's action forms start here.

robosuite 1.4's OSC controller (``controllers/osc.py``, ``utils/control_utils.py``) turns a
native action into a goal for its control frame, the gripper's ``grip_site``:

* scaling: ``clip(a, input_min, input_max)`` mapped linearly onto ``[output_min, output_max]``
  (``±0.05 m`` / ``±0.5 rad`` by default);
* OSC_POSE delta: ``p_goal = p + dp`` and ``R_goal = exp(dw) R``, the rotation composed on the
  left in the world frame. robosuite updates the orientation goal only when some scaled
  ``dw`` component is nonzero (``math.isclose``); otherwise the previous goal holds. The first
  goal before any rotation command is taken as the current orientation at ``t = 0``;
* OSC_POSE absolute: the action is the goal (position, axis-angle);
* OSC_POSITION: ``p_goal = p + dp`` (or ``dp`` absolute) and the fixed top-down orientation
  robosuite sets, ``[[0, 1, 0], [1, 0, 0], [0, 0, -1]]``.

Input poses are world-from-site: positions ``(T, 3)`` (``robot0_eef_pos``) and rotations
``(T, 3, 3)``. Output: world-from-site goal poses ``(T, 4, 4)``.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.poses import pose_matrices
from mirrorgen.geometry.rotations import rotvec_to_matrix

#: robosuite's orientation goal when the controller does not control orientation.
POSITION_ONLY_ORIENTATION = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _vec(cfg: Mapping[str, Any], key: str, default: float, n: int) -> np.ndarray:
    v = np.asarray(cfg.get(key, default), dtype=float)
    return np.broadcast_to(v, (n,)).astype(float) if v.ndim == 0 else v[:n].astype(float)


def scale_actions(arm: np.ndarray, controller_config: Mapping[str, Any]) -> np.ndarray:
    """robosuite's ``Controller.scale_action`` for a batch ``(T, D)`` of arm actions.

    >>> cfg = {"input_max": 1, "input_min": -1, "output_max": [0.05] * 3 + [0.5] * 3,
    ...        "output_min": [-0.05] * 3 + [-0.5] * 3}
    >>> scale_actions(np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 0.5]]), cfg).tolist()
    [[0.05, 0.0, 0.0, 0.0, 0.0, 0.25]]
    """
    d = arm.shape[1]
    imax, imin = _vec(controller_config, "input_max", 1.0, d), _vec(controller_config, "input_min", -1.0, d)
    omax = _vec(controller_config, "output_max", 0.05, d)
    omin = _vec(controller_config, "output_min", -0.05, d)
    scale = np.abs(omax - omin) / np.abs(imax - imin)
    return (np.clip(arm, imin, imax) - (imax + imin) / 2.0) * scale + (omax + omin) / 2.0


def osc_targets(site_pos, site_rot, actions, controller_config: Mapping[str, Any]) -> np.ndarray:
    """World-from-site goal poses ``(T, 4, 4)`` commanded by ``actions`` ``(T, A)``."""
    pos = np.asarray(site_pos, dtype=float)
    rot = np.asarray(site_rot, dtype=float)
    a = np.asarray(actions, dtype=float)
    ctype = controller_config.get("type", "OSC_POSE")
    delta = bool(controller_config.get("control_delta", True))
    if ctype == "OSC_POSE":
        arm = a[:, :6]
        if not delta:
            return pose_matrices(arm[:, :3], rotvec_to_matrix(arm[:, 3:6]))
        s = scale_actions(arm, controller_config)
        goal_pos = pos + s[:, :3]
        step_rot = rotvec_to_matrix(s[:, 3:6])
        goal_rot = np.empty_like(rot)
        held = rot[0]
        for t in range(len(a)):
            if any(not math.isclose(float(x), 0.0) for x in s[t, 3:6]):
                held = step_rot[t] @ rot[t]
            goal_rot[t] = held
        return pose_matrices(goal_pos, goal_rot)
    if ctype == "OSC_POSITION":
        arm = a[:, :3]
        goal_pos = pos + scale_actions(arm, controller_config) if delta else arm
        return pose_matrices(goal_pos, np.broadcast_to(POSITION_ONLY_ORIENTATION, (len(a), 3, 3)))
    raise MirrorgenError(f"no target-pose definition for controller {ctype!r}", key="actions")
