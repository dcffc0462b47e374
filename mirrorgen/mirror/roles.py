"""The role registry: which mirror rule every dataset key gets, and what each rule does.

A *role* names a rule (``image``: horizontal flip, ``eef_pos``: affine reflection, ...). Every
dataset inside a demo group must resolve to a role; a key with none is an error naming the
key and both ways out (``--rule KEY=ROLE`` or ``--drop KEY``), so nothing is ever copied
unmirrored by accident. Keys are matched by their path inside the demo group
(``obs/robot0_eef_pos``, ``datagen_info/object_poses/square_nut``); ``obs/`` patterns apply to
``next_obs/`` too. User rules and drops come first, then the defaults below, first match wins.
"""
from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from mirrorgen.errors import MirrorgenError, UsageError
from mirrorgen.mirror import rules


@dataclass(frozen=True)
class Role:
    """A role: its name, what its rule does (shown by ``mirrorgen inspect`` and in error
    messages), and the rule, ``rule(x, ctx, key) -> mirrored x`` (:mod:`mirrorgen.mirror.rules`).
    ``per_step``: the key has one row per step of the demo (checked against ``actions``)."""

    name: str
    description: str
    rule: Callable[[np.ndarray, Any, str], np.ndarray]
    per_step: bool = True


def _table(*roles: Role) -> dict[str, Role]:
    return {r.name: r for r in roles}


#: Every role, in one table: name -> :class:`Role` (its description and its rule).
ROLES: dict[str, Role] = _table(
    Role("image", "flip horizontally (every camera, eye-in-hand too; depth and segmentation alike)",
         rules.rule_image),
    Role("eef_pos", "world position of the controller site: reflect across the plane",
         rules.rule_world_point),
    Role("eef_quat", "world orientation (xyzw) of the hand body: q* = n (x) q (x) m_hand",
         rules.rule_eef_quat),
    Role("site_pose", "4x4 world pose of the controller site (MimicGen eef/target pose): P X C_site",
         rules.rule_site_pose),
    Role("object_pose", "4x4 world pose of a scene object: P X C_obj with the object's own symmetry",
         rules.rule_object_pose),
    Role("gripper_qpos", "gripper joint positions: each to its mirror partner, with its sign (Panda: (q1, q2) -> (-q2, -q1); "
                         "a hand with no joint mirror map, a mirror image in the twin's scene: unchanged)",
         rules.rule_gripper),
    Role("gripper_qvel", "gripper joint velocities: as the positions (Panda: (v1, v2) -> (-v2, -v1))",
         rules.rule_gripper),
    Role("joint_pos", "arm joints: q* = q_ref + s (q - q_ref), signs s from the kinematic tree",
         rules.rule_joint_pos),
    Role("joint_pos_cos", "cos of the mirrored arm joints (computed with the matching _sin key)",
         rules.rule_joint_cos),
    Role("joint_pos_sin", "sin of the mirrored arm joints (computed with the matching _cos key)",
         rules.rule_joint_sin),
    Role("joint_vel", "arm joint velocities: s qd",
         rules.rule_joint_vel),
    Role("world_point", "a world-frame point: reflect across the plane",
         rules.rule_world_point),
    Role("world_vector", "a world-frame displacement/velocity: S v",
         rules.rule_world_vector),
    Role("world_pseudovector", "a world-frame angular velocity/axis: -S w",
         rules.rule_world_pseudovector),
    Role("object", "robosuite object-state vector: each component by its meaning (layout table)",
         rules.rule_object),
    Role("derived", "low-dim key identified from model_file + states: each component by what it is "
         "(mirrorgen inspect shows the derived layout)", rules.rule_derived),
    Role("actions", "controller actions per env_args (OSC_POSE delta/absolute, OSC_POSITION); gripper unchanged",
         rules.rule_actions),
    Role("states", "flattened MuJoCo state: joints by the joint map, objects reflected with their symmetry",
         rules.rule_states),
    Role("recentred_pose", "re-centred 9-D pose [t, r1, r2] (MirrorDuo): RHO * v",
         rules.rule_recentred_pose),
    Role("recentred_action", "re-centred 10-D action (9-D pose + gripper): RHO * v, gripper unchanged",
         rules.rule_recentred_action),
    Role("unchanged", "copied as is (rewards, dones, gripper actions, task signals): mirror-invariant",
         rules.rule_unchanged),
    Role("per_demo", "a value of the whole demo, any length (MimicGen's src_demo_inds): copied as is",
         rules.rule_unchanged, per_step=False),
)

#: (pattern, role), first match wins. Patterns are fnmatch globs on the path in a demo group.
DEFAULT_RULES: tuple[tuple[str, str], ...] = (
    ("actions", "actions"),
    ("states", "states"),
    ("rewards", "unchanged"),
    ("dones", "unchanged"),
    ("obs/*_image", "image"),
    ("obs/*_depth", "image"),
    ("obs/*_segmentation*", "image"),
    ("obs/robot0_eef_pos", "eef_pos"),
    ("obs/robot0_eef_quat", "eef_quat"),
    ("obs/robot0_gripper_qpos", "gripper_qpos"),
    ("obs/robot0_gripper_qvel", "gripper_qvel"),
    ("obs/robot0_joint_pos", "joint_pos"),
    ("obs/robot0_joint_pos_cos", "joint_pos_cos"),
    ("obs/robot0_joint_pos_sin", "joint_pos_sin"),
    ("obs/robot0_joint_vel", "joint_vel"),
    ("obs/robot0_eef_vel_lin", "world_vector"),
    ("obs/robot0_eef_vel_ang", "world_pseudovector"),
    ("obs/object", "object"),
    ("obs/robot0_eef_pose_recentred", "recentred_pose"),
    ("actions_recentred_*", "recentred_action"),
    ("datagen_info/eef_pose", "site_pose"),
    ("datagen_info/target_pose", "site_pose"),
    ("datagen_info/object_poses/*", "object_pose"),
    ("datagen_info/gripper_action", "unchanged"),
    ("datagen_info/subtask_term_signals/*", "unchanged"),
    # MimicGen's generated demos: which source demos (by index in the source file) each was
    # made from, and per step which one; the twin's sources are the twins of those, in order
    ("src_demo_inds", "per_demo"),
    ("src_demo_labels", "unchanged"),
)


def _normalise(path: str) -> str:
    """``next_obs/x`` follows the rules of ``obs/x``."""
    return "obs/" + path[len("next_obs/"):] if path.startswith("next_obs/") else path


@dataclass(frozen=True)
class RoleRegistry:
    """Resolve keys to roles: user rules, then drops, then the defaults."""

    rules: tuple[tuple[str, str], ...] = ()
    drop: tuple[str, ...] = ()
    defaults: tuple[tuple[str, str], ...] = field(default=DEFAULT_RULES)

    @classmethod
    def from_options(cls, rules=(), drop=()) -> "RoleRegistry":
        parsed = []
        for item in rules:
            if isinstance(item, str):
                if "=" not in item:
                    raise UsageError(f"--rule {item!r} must be KEY=ROLE", hint=_roles_hint())
                key, role = (s.strip() for s in item.split("=", 1))
            else:
                key, role = item
            if role not in ROLES:
                raise UsageError(f"--rule {key}={role}: unknown role {role!r}", hint=_roles_hint())
            parsed.append((_normalise(key), role))
        return cls(tuple(parsed), tuple(_normalise(d) for d in drop))

    def role_of(self, path: str) -> str | None:
        """The role of ``path``, ``"drop"``, or None when no rule applies."""
        p = _normalise(path)
        for pattern, role in self.rules:
            if fnmatch.fnmatchcase(p, pattern):
                return role
        if any(fnmatch.fnmatchcase(p, d) for d in self.drop):
            return "drop"
        for pattern, role in self.defaults:
            if fnmatch.fnmatchcase(p, pattern):
                return role
        return None

    def require(self, path: str, *, file: str | None = None, demo: str | None = None) -> str:
        role = self.role_of(path)
        if role is None:
            raise MirrorgenError(
                "no mirror rule for this key, refusing to copy it unmirrored", file=file, demo=demo, key=path,
                hint=f"give it one with --rule {path}=ROLE (roles: {', '.join(ROLES)}) or leave it out with --drop {path}")
        return role


def _roles_hint() -> str:
    return "roles: " + ", ".join(ROLES)
