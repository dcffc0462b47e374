"""The mirror rules: one function per role, ``rule(x, ctx, key) -> mirrored x``.

Each rule checks the shape it needs and raises a one-line error naming the demo and key
(:meth:`DemoContext.error`); :mod:`mirrorgen.mirror.roles` pairs every role with its rule and
its description.
"""
from __future__ import annotations

import numpy as np

from mirrorgen.errors import MirrorgenError
from mirrorgen.geometry.actions import (mirror_osc_pose_absolute, mirror_osc_pose_delta, mirror_osc_position,
                                        mirror_osc_position_absolute)
from mirrorgen.geometry.joints import (mirror_joint_cos_sin, mirror_joint_positions, mirror_joint_velocities,
                                       mirror_parallel_gripper)
from mirrorgen.geometry.poses import mirror_pos_quat_xyzw, mirror_pose_matrices
from mirrorgen.geometry.recentre import RHO
from mirrorgen.geometry.rotations import (matrix_to_quat_xyzw_mat2quat, matrix_to_rotvec, quat_xyzw_signs_like,
                                          relative_quat_xyzw_mat2pose, rotvec_to_matrix)
from mirrorgen.io.buffers import large_arrays
from mirrorgen.mirror.frames import HAND_BODY, DemoContext
from mirrorgen.scene.centring import roll_images
from mirrorgen.scene.derived_layout import LAG_NOTE, SUBSTEP_NOTE
from mirrorgen.mirror.ik_rows import ik_arm_rows
from mirrorgen.scene.object_state import mirror_object_obs, sensor_quat_bodies

QUAT_TOL = 1e-3


def _unit_quats(ctx: DemoContext, key: str, q: np.ndarray) -> None:
    norms = np.linalg.norm(q.reshape(-1, 4), axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_TOL)
    if bad.size:
        raise ctx.error(key, f"quaternion at step {int(bad[0])} has norm {norms[bad[0]]:.4f}, expected 1",
                        hint="the file is corrupt or the key is not a quaternion (use --rule/--drop)")


def _check_poses(ctx: DemoContext, key: str, x: np.ndarray) -> None:
    if x.shape[1:] != (4, 4):
        raise ctx.error(key, f"expected (T, 4, 4) poses, got {x.shape}")


def _arm(ctx: DemoContext, key: str, x: np.ndarray):
    """``q_ref`` and the joint signs, after checking ``x`` has one column per arm joint."""
    s = ctx.frames.scene
    ctx.check_width(key, x, len(s.joint_signs))
    return s.q_ref, s.joint_signs


#: below this, numpy's flip is as fast as OpenCV's and spares importing it (inspect's dry run)
_CV2_FLIP_BYTES = 1 << 16


def flip_width(x: np.ndarray) -> np.ndarray:
    """``x[:, :, ::-1]`` as a new contiguous array. uint8 (T, H, W, C<=4) images go through
    OpenCV's row flip of the (T*H, W, C) rows, which gives the same bytes faster than numpy's
    strided copy of 3-byte pixels (docs/performance.md).

    >>> flip_width(np.arange(6, dtype=np.uint8).reshape(1, 1, 6, 1))[0, 0, :, 0].tolist()
    [5, 4, 3, 2, 1, 0]
    """
    if (x.dtype == np.uint8 and x.ndim == 4 and 1 <= x.shape[3] <= 4 and x.nbytes >= _CV2_FLIP_BYTES
            and x.flags.c_contiguous):
        import cv2

        T, H, W, C = x.shape
        out = large_arrays().empty(x.shape, x.dtype)
        cv2.flip(x.reshape(T * H, W, C), 1, dst=out.reshape(T * H, W, C))
        return out
    return np.ascontiguousarray(x[:, :, ::-1])


def centred(x: np.ndarray, ctx: DemoContext, key: str) -> np.ndarray:
    """``--centre``: the camera's images rolled so the demo's initial TCP is on the centre line."""
    if ctx.centre_key is None or key.rsplit("/", 1)[-1] != ctx.centre_key:
        return x
    return roll_images(x, ctx.centre_shift)


def rule_image(x, ctx, key):
    if x.ndim < 3:
        raise ctx.error(key, f"image role needs (T, H, W[, C]) arrays, got shape {x.shape}")
    return flip_width(centred(x, ctx, key))


def rule_world_point(x, ctx, key):
    ctx.check_width(key, x, 3)
    return ctx.plane.reflect_points(x)


def rule_eef_quat(x, ctx, key):
    """The hand body's ``xquat`` (xyzw) in the twin: the mirrored rotation with the sign MuJoCo's
    forward kinematics of the twin's state gives (without states: the sign that holds for
    every configuration, found at the reference one)."""
    ctx.check_width(key, x, 4)
    _unit_quats(ctx, key, x)
    q = mirror_pos_quat_xyzw(np.zeros((len(x), 3)), x, ctx.plane, ctx.frames.hand_normal)[1]
    ref = ctx.simulated_quats_xyzw(key, HAND_BODY)
    if ref is None:
        return q * ctx.frames.hand_sign
    return quat_xyzw_signs_like(q, ref)


def rule_site_pose(x, ctx, key):
    _check_poses(ctx, key, x)
    return mirror_pose_matrices(x, ctx.plane, ctx.frames.site_flip)


def rule_object_pose(x, ctx, key):
    _check_poses(ctx, key, x)
    m = ctx.object_normals[_match_object(ctx, key, x[0, :3, 3])]
    return mirror_pose_matrices(x, ctx.plane, np.eye(3) - 2 * np.outer(m, m))


def _match_object(ctx: DemoContext, key: str, pos0: np.ndarray) -> str:
    """The body whose start position is this pose's start position: a free object (its
    position in ``states[0]``) or a fixed body of the scene (MimicGen's Square reads the pose of
    the peg, ``peg1``, a body without joints)."""
    if ctx.states is None:
        raise ctx.error(key, "object poses need the demo's states to identify the object")
    scene = ctx.frames.scene
    starts = [(o.body, ctx.states[0, 1 + o.qpos_adr: 4 + o.qpos_adr]) for o in scene.free_objects]
    starts += [(b.body, b.pos) for b in scene.fixed_bodies]
    starts += [(name, scene.model.body(name).pos) for name in scene.symmetric_bodies
               if int(scene.model.body(name).parentid[0]) == 0]  # top level: its pos is in the world
    best, dist = None, np.inf
    for body, start in starts:
        dd = float(np.linalg.norm(np.asarray(start, float) - pos0))
        if dd < dist:
            best, dist = body, dd
    if best is None or dist > 0.01:
        raise ctx.error(key, f"no free object or fixed body starts at {np.round(pos0, 4).tolist()} "
                        f"(closest {dist * 1000:.1f} mm)", hint="pass --rule KEY=ROLE or --drop KEY")
    if best not in ctx.object_normals:
        raise ctx.error(key, f"the pose is of body {best!r}, which has no mirror symmetry",
                        hint="pass --rule KEY=ROLE or --drop KEY")
    return best


def rule_gripper(x, ctx, key):
    """Gripper joint positions or velocities, one column per gripper joint in model order (the
    order of robosuite's ``gripper.joints``): ``x*[:, i] = sign_i x[:, partner_i]``; a hand with no
    joint mirror map (the Jaco's) is a mirror image in the twin's ``model_file`` and its map the
    identity: unchanged. A file whose model has no gripper joints keeps the two-finger rule
    ``(-q2, -q1)``."""
    g = ctx.frames.scene.gripper
    if g is None:
        if ctx.frames.scene.uncovered and any(n.startswith(ctx.frames.scene.gripper_prefix)
                                              for n, _ in ctx.frames.scene.uncovered):
            name, why = next((n, w) for n, w in ctx.frames.scene.uncovered
                             if n.startswith(ctx.frames.scene.gripper_prefix))
            raise ctx.error(key, f"cannot mirror the gripper joints ({name}): {why}")
        ctx.check_width(key, x, 2)
        return mirror_parallel_gripper(x)
    ctx.check_width(key, x, len(g.names))
    return g.mirror(x)


def rule_joint_pos(x, ctx, key):
    rows = ik_arm_rows(ctx, key, x, velocity=False)
    if rows is not None:
        return rows
    q_ref, s = _arm(ctx, key, x)
    return mirror_joint_positions(x, q_ref, s)


def rule_joint_vel(x, ctx, key):
    rows = ik_arm_rows(ctx, key, x, velocity=True)
    if rows is not None:
        return rows
    _, s = _arm(ctx, key, x)
    return mirror_joint_velocities(x, s)


def rule_joint_cos(x, ctx, key):
    rows = ik_arm_rows(ctx, key, x, velocity=False)
    if rows is not None:
        return np.cos(rows)
    q_ref, s = _arm(ctx, key, x)
    return mirror_joint_cos_sin(x, ctx.sibling(key[: -len("_cos")] + "_sin"), q_ref, s)[0]


def rule_joint_sin(x, ctx, key):
    rows = ik_arm_rows(ctx, key, x, velocity=False)
    if rows is not None:
        return np.sin(rows)
    q_ref, s = _arm(ctx, key, x)
    return mirror_joint_cos_sin(ctx.sibling(key[: -len("_sin")] + "_cos"), x, q_ref, s)[1]


def rule_world_vector(x, ctx, key):
    ctx.check_width(key, x, 3)
    return ctx.plane.reflect_vectors(x)


def rule_world_pseudovector(x, ctx, key):
    ctx.check_width(key, x, 3)
    return -ctx.plane.reflect_vectors(x)


def mirror_with_layout(x, ctx, key, layout):
    """``x`` (rows of ``key``) mirrored component by component by ``layout``, quaternion signs
    as the twin's own states give them (half turns of ``mat2quat`` sensors: :func:`_half_turns`)."""
    try:
        refs = {}
        for name, body in sensor_quat_bodies(layout).items():
            ref = ctx.simulated_quats_xyzw(key, body)
            if ref is not None:
                refs[name] = ref
        out = mirror_object_obs(x, layout, ctx.plane, object_normals=ctx.object_normals,
                                eef_tool_normal=ctx.frames.hand_normal, sensor_quats_xyzw=refs,
                                eef_site_normal=ctx.frames.site_normal,
                                mirror_image_bodies=ctx.mirror_image_bodies)
        return _half_turns(out, ctx, key, layout)
    except MirrorgenError as exc:
        raise ctx.place(exc, key) from None


#: |w| at or below which a ``mat2quat`` quaternion is a half turn whose sign float32 rounding decides
HALF_TURN_W = 1e-4
#: the same for rows sampled within the control step before their state (LAG_NOTE): the state's value
#: is of another instant, so only where ``w`` is within float32 rounding of 0 is its sign the better
#: guess; above it the formula's ``w >= 0`` is robosuite's (a hand turning 6e-5 in ``w`` within the
#: step crosses 0 between the sample and the state)
LAGGED_HALF_TURN_W = 2e-6


_FRAME_TYPES = ("body", "geom", "site")


def _half_turns(out, ctx, key, layout):
    """``out`` with the half turns of its float32 quaternion components (``|w| <=``
    :data:`HALF_TURN_W`) read from the twin's own state, as robosuite's sensor reads them: a world
    ``world_quat`` as ``mat2quat`` of the frame's rotation (:func:`matrix_to_quat_xyzw_mat2quat`),
    a body's ``eef_frame_quat`` as robosuite's object sensors compute it from the hand's and the
    body's ``xquat`` (:func:`relative_quat_xyzw_mat2pose`). There ``w`` is 0 up to float32
    rounding, and the sign of the whole quaternion goes with it: the mirror of the source's rounded
    value has its own rounding, so only the twin's state gives robosuite's sign (a twin of an object
    at yaw 0 whose symmetry normal is its x axis is a half turn). ``frame_quat`` components and
    relative ones of geoms and sites (and of layouts read one physics step before the states) keep
    the formula's sign: robosuite's arithmetic for them is the task's own code."""
    substep, lag = SUBSTEP_NOTE in layout.source, LAG_NOTE in layout.source
    for c in layout.components:
        if c.precision != "float32" or not c.frame or c.frame[0] not in _FRAME_TYPES:
            continue
        relative = c.kind == "eef_frame_quat" and c.frame[0] == "body" and not substep  # xquat: no substep
        if c.kind != "world_quat" and not relative:
            continue
        w_max = LAGGED_HALF_TURN_W if lag else HALF_TURN_W
        rows = np.flatnonzero(np.abs(out[..., c.stop - 1]) <= w_max) if out.ndim == 2 else np.zeros(0, int)
        if not rows.size:
            continue
        rows, sim = _simulated_rows(ctx, key, c, rows, relative, substep)
        if rows.size:  # lagged rows: their values are of another physics step, only the sign is the state's
            out[rows, c.start:c.stop] = quat_xyzw_signs_like(out[rows, c.start:c.stop], sim) if lag else sim
    return out


def _simulated_rows(ctx, key, c, rows, relative: bool, substep: bool):
    """The rows of ``rows`` the twin's states know, and component ``c``'s value there as
    robosuite's sensor computes it (see :func:`_half_turns`)."""
    if relative:
        hand, body = ctx.simulated_quats_xyzw(key, HAND_BODY), ctx.simulated_quats_xyzw(key, c.frame[1])
        if hand is None or body is None:
            return rows[:0], None
        known = rows[~np.isnan(hand[rows, 0]) & ~np.isnan(body[rows, 0])]
        return known, relative_quat_xyzw_mat2pose(hand[known], body[known])
    rot = ctx.twin_rotations(key, [tuple(c.frame)], rows, substep_before=substep)
    if rot is None:
        return rows[:0], None
    known = ~np.isnan(rot[0, :, 0, 0])
    return rows[known], matrix_to_quat_xyzw_mat2quat(rot[0, known])


def rule_object(x, ctx, key):
    if ctx.object_layout is None:
        raise ctx.error(key, "the object-state layout of this environment is unknown",
                        hint="pass --object-layout FILE.json, or --drop obs/object")
    return mirror_with_layout(x, ctx, key, ctx.object_layout)


def rule_derived(x, ctx, key):
    """A low-dim key without a default rule, identified from the scene (its derived layout)."""
    path = "obs/" + key[len("next_obs/"):] if key.startswith("next_obs/") else key
    layout = ctx.layouts.get(path)
    if layout is None:
        raise ctx.error(key, "no mirror rule for this key and no layout derived for it",
                        hint=f"give it one with --rule {key}=ROLE or leave it out with --drop {key}")
    return mirror_with_layout(x, ctx, key, layout)


def rule_actions(x, ctx, key):
    a = mirrored_actions(x, ctx, key)
    return first_action_for_stale_snapshot(a, ctx) if ctx.space.delta else a


def first_action_in_twin_world(x, ctx, key) -> np.ndarray | None:
    """The first row of ``rule_actions`` for a replay whose controller starts at the twin of
    ``init_qpos`` (the demo attribute ``mirrorgen_first_action``,
    :func:`mirrorgen.validators.servo.start_in_twin_world`), or None where that snapshot is
    robosuite's own (:func:`_stale_snapshot_differs`)."""
    if not ctx.space.delta or not _stale_snapshot_differs(ctx) or not len(x):
        return None
    return mirrored_actions(x[:1], ctx, key)[0]


def _stale_snapshot_differs(ctx: DemoContext) -> bool:
    """Whether a replay's first-step snapshot at ``init_qpos`` is not the mirror of itself: an
    IK arm, or a joint map about another ``q_ref`` (the frames then hold the grip site there)."""
    return ctx.frames.init_site is not None


def mirrored_actions(x, ctx, key) -> np.ndarray:
    """The actions mirrored, the first row as a replay whose controller starts at the twin of
    ``init_qpos`` steps it (:func:`first_action_for_stale_snapshot` corrects it for a replay
    that starts at ``init_qpos``, robomimic's)."""
    sp = ctx.space
    if x.ndim != 2 or x.shape[1] < sp.arm_dims:
        raise ctx.error(key, f"{sp.name} actions need at least {sp.arm_dims} columns, got shape {x.shape}")
    if sp.controller == "OSC_POSE":
        if sp.delta:
            return mirror_osc_pose_delta(x, ctx.plane.linear)
        return mirror_osc_pose_absolute(x, ctx.plane, ctx.frames.site_flip)
    if sp.delta:
        return mirror_osc_position(x, ctx.plane.linear)
    return mirror_osc_position_absolute(x, ctx.plane)


def first_action_for_stale_snapshot(a: np.ndarray, ctx: DemoContext) -> np.ndarray:
    """The mirrored delta actions with the first one corrected for robosuite's stale snapshot.

    A replay from ``model_file`` (robomimic's, robosuite's ``reset_from_xml_string``) builds its
    OSC controller at ``init_qpos`` and computes the *first* goal from that snapshot, not from
    ``states[0]``: goal ``e_init + dp``, ``exp(dw) R_init`` (the recorder gives its own
    controller the same snapshot, so the original's first goal is that too). The twin's goal
    must be the mirror of it, ``P(e_init) + S dp`` and ``exp(-S dw) S R_init C``, while its replay
    starts from the same ``e_init``, ``R_init``. For arms with a joint map at ``q_ref =
    init_qpos`` that is its own mirror, so nothing changes; otherwise the first row gets ``dp += P(e_init) - e_init`` and
    ``exp(dw*) = exp(-S dw) S R_init C R_init^T`` (in action units: ``output_max`` scaling). The
    result is clipped to [-1, 1] as robosuite clips it; what clipping loses is not carried into
    later rows, whose goals are relative to the pose reached, not to the snapshot. An arm with
    a joint map whose ``q_ref`` is not its ``init_qpos`` (:mod:`mirrorgen.scene.reference`: the
    UR5e's) gets the same correction: its twin starts from the mirror of ``init_qpos``, another
    posture, while the snapshot is taken at ``init_qpos`` (an arm far
    from its own mirror at init_qpos, the Sawyer's 16 cm, jerks in the first step: see
    ``mirrorgen.validators.servo`` for the replay that takes it back)."""
    if not _stale_snapshot_differs(ctx) or not len(a) or not ctx.space.output_max:
        return a
    out = a.copy()
    e, r = ctx.frames.init_site
    scale = np.asarray(ctx.space.output_max, dtype=np.float64)
    out[0, :3] += (ctx.plane.reflect_points(e[None])[0] - e) / scale[:3]
    if ctx.space.arm_dims == 6:
        k = ctx.plane.linear @ r @ ctx.frames.site_flip @ r.T
        w = rotvec_to_matrix(out[0, 3:6] * scale[3:6]) @ k
        out[0, 3:6] = matrix_to_rotvec(w) / scale[3:6]
    out[0, :ctx.space.arm_dims] = np.clip(out[0, :ctx.space.arm_dims], -1.0, 1.0)
    return out


def rule_states(x, ctx, key):
    return ctx.mirrored_states()


def rule_unchanged(x, ctx, key):
    return x


def rule_recentred_pose(x, ctx, key):
    ctx.check_width(key, x, 9)
    return x * RHO


def rule_recentred_action(x, ctx, key):
    if x.ndim != 2 or x.shape[1] < 9:
        raise ctx.error(key, f"expected (T, 9 + gripper), got {x.shape}")
    out = x.copy()
    out[:, :9] *= RHO
    return out
