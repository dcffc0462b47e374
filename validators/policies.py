"""Scripted demonstrators for robosuite single-arm tasks (Panda, OSC_POSE delta control).

Each policy is a small state machine that reads the *true* poses from the simulator (the
gripper site, object bodies and sites, the pegs) and emits robosuite's 7-D OSC_POSE delta
action::

    [dx, dy, dz, rx, ry, rz, gripper]

with the first six in [-1, 1] (the controller scales them by ``output_max``: 0.05 m and
0.5 rad, axis-angle in the world frame) and ``gripper`` -1 open / +1 closed.

The gripper is kept pointing straight down; only its yaw about world z changes. In
robosuite 1.4's Panda model the fingers close along the gripper site's local x axis, which
at the nominal downward pose points along world +y (:data:`R_DOWN`).

Policies are deterministic functions of the sim state (optional action noise draws from the
``rng`` passed in), so a recording is reproducible from its seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Bumped whenever a policy's behaviour changes (recorded in ``mirrorgen_record``).
POLICY_VERSION = "2"

#: Nominal gripper-site orientation (columns = site axes in world): x -> +y (closing axis),
#: y -> +x, z -> -z (pointing down).
R_DOWN = np.array([[0.0, 1.0, 0.0],
                   [1.0, 0.0, 0.0],
                   [0.0, 0.0, -1.0]])

POS_SCALE = 0.05  # OSC_POSE output_max for position (m per unit action)
ROT_SCALE = 0.5   # OSC_POSE output_max for rotation (rad per unit action)
OPEN, CLOSE = -1.0, 1.0


def wrap(angle: float, period: float = 2 * math.pi) -> float:
    """``angle`` wrapped to (-period/2, period/2]."""
    half = period / 2
    a = (angle + half) % period - half
    return half if a == -half else a


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def axis_angle(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of rotation matrix ``R``."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = math.acos(cos)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-8:
        return 0.5 * v
    if math.pi - angle < 1e-4:  # near pi: use the symmetric part
        axis = np.sqrt(np.maximum((np.diag(R) + 1.0) / 2.0, 0.0))
        i = int(np.argmax(axis))
        axis = (R[:, i] + np.eye(3)[:, i]) / 2.0
        axis /= np.linalg.norm(axis)
        return axis * angle
    return v / (2.0 * math.sin(angle)) * angle


def body_yaw(xmat: np.ndarray) -> float:
    """Yaw (about world z) of a body whose orientation matrix is ``xmat`` (3x3)."""
    return math.atan2(xmat[1, 0], xmat[0, 0])


class ScriptedPolicy:
    """Base class: gripper-site servoing helpers and the phase bookkeeping.

    Call :meth:`reset` after every ``env.reset()``; call :meth:`act` once per step. The
    policy reads the sim directly, so call ``env.sim.forward()`` after ``env.step`` if you
    want it to see positions at the stepped state (the recorder does; it does not change
    the trajectory, robosuite forwards before every substep anyway).
    """

    task = ""
    #: proportional gains (fraction of the error commanded per step, before scaling)
    kp_pos = 10.0
    kp_rot = 2.0
    max_pos_action = 1.0
    max_rot_action = 1.0

    def __init__(self, env, *, rng: np.random.Generator | None = None, noise: float = 0.0):
        self.env = env
        self.rng = rng
        self.noise = float(noise)
        self.phase = "start"
        self.phase_steps = 0
        self.steps = 0

    # -- sim readouts --------------------------------------------------------------------
    @property
    def sim(self):
        return self.env.sim

    @property
    def robot(self):
        return self.env.robots[0]

    def eef_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.robot.eef_site_id])

    def eef_mat(self) -> np.ndarray:
        return np.array(self.sim.data.site_xmat[self.robot.eef_site_id]).reshape(3, 3)

    def eef_yaw(self) -> float:
        M = self.eef_mat() @ R_DOWN.T
        return math.atan2(M[1, 0], M[0, 0])

    def body_pos(self, body_id: int) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[body_id])

    def body_mat(self, body_id: int) -> np.ndarray:
        return np.array(self.sim.data.body_xmat[body_id]).reshape(3, 3)

    def gripper_closed_amount(self) -> np.ndarray:
        qpos_ids = self.robot._ref_gripper_joint_pos_indexes
        return np.array(self.sim.data.qpos[qpos_ids])

    def gripper_qvel(self) -> np.ndarray:
        return np.array(self.sim.data.qvel[self.robot._ref_gripper_joint_vel_indexes])

    # -- action helpers ------------------------------------------------------------------
    def servo(self, target_pos, target_yaw: float, gripper: float, *, max_pos: float | None = None,
              xy_first: float = 0.0) -> np.ndarray:
        """Action moving the gripper site towards ``target_pos`` with yaw ``target_yaw``.

        ``xy_first`` > 0 slows the vertical motion while the horizontal error exceeds it
        (descending onto a grasp point or a peg without sweeping sideways).
        """
        err = np.asarray(target_pos, dtype=float) - self.eef_pos()
        dpos = self.kp_pos * err / POS_SCALE
        if xy_first > 0:
            xy_err = float(np.linalg.norm(err[:2]))
            dpos[2] *= float(np.clip(2.0 - xy_err / xy_first, 0.15, 1.0))
        lim = self.max_pos_action if max_pos is None else max_pos
        norm = np.linalg.norm(dpos)
        if norm > lim:
            dpos *= lim / norm
        R_target = rot_z(target_yaw) @ R_DOWN
        rot_err = axis_angle(R_target @ self.eef_mat().T)
        drot = np.clip(self.kp_rot * rot_err / ROT_SCALE, -self.max_rot_action, self.max_rot_action)
        action = np.concatenate([dpos, drot, [gripper]])
        if self.noise > 0 and self.rng is not None:
            action[:6] += self.rng.normal(scale=self.noise, size=6)
        action[:6] = np.clip(action[:6], -1.0, 1.0)
        return action

    #: the object being carried (a robosuite MujocoObject), for grippers other than the Panda's
    grasp_object = None

    def holding(self) -> bool:
        """Fingers stopped on something. The Panda's: the finger gap (fully closed is about 0.0
        per finger). Other grippers' joints mean other things (the Robotiq's six coupled
        joints, the Rethink's slides), so for them both finger pads must touch the carried
        object (robosuite's own ``_check_grasp``)."""
        if type(self.robot.gripper).__name__ != "PandaGripper" and self.grasp_object is not None:
            return bool(self.env._check_grasp(gripper=self.robot.gripper, object_geoms=self.grasp_object))
        q = self.gripper_closed_amount()
        return float(q[0] - q[1]) > 0.008

    max_regrasps = 2

    def check_regrasp(self, carrying_phases) -> None:
        """Restart from the approach if the fingers closed on nothing while carrying."""
        if self.phase in carrying_phases and not self.holding() and self.regrasps < self.max_regrasps:
            self.regrasps += 1
            self.goto("reopen")

    def reopen_action(self) -> np.ndarray | None:
        """Open and back off 1 cm up for 8 steps, then go back to the approach."""
        if self.phase != "reopen":
            return None
        if self.phase_steps < 8:
            return self.servo(self.eef_pos() + [0.0, 0.0, 0.01], self.eef_yaw(), OPEN)
        self.goto("approach")
        return None

    def yaw_error(self, target_yaw: float) -> float:
        return abs(wrap(target_yaw - self.eef_yaw()))

    def goto(self, phase: str) -> None:
        self.phase = phase
        self.phase_steps = 0

    def reset(self) -> None:
        self.phase_steps = 0
        self.steps = 0
        self.regrasps = 0
        self.goto(self.first_phase())

    def first_phase(self) -> str:
        return "approach"

    def act(self) -> np.ndarray:
        action = self._act()
        self.phase_steps += 1
        self.steps += 1
        return np.asarray(action, dtype=np.float64)

    def _act(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def goal_reached(self) -> bool:
        """Whether the demo reached what the script is for: robosuite's own success check,
        unless a policy demonstrates less than the task (:class:`DoorHandlePolicy`)."""
        return bool(self.env._check_success())

    @property
    def done(self) -> bool:
        """True once the script has nothing left to do."""
        return self.phase == "idle"


class _PickMixin:
    """Approach / descend / grasp / lift phases on one graspable point with a yaw."""

    approach_height = 0.08
    grasp_steps = 10
    xy_tol = 0.006
    z_tol = 0.006
    yaw_tol = 0.06

    def pick_phases(self, grasp_point, grasp_yaw) -> np.ndarray | None:
        """Return an action while approaching, descending or closing; None once grasped."""
        above = np.array(grasp_point) + [0.0, 0.0, self.approach_height]
        if self.phase == "approach":
            xy_err = np.linalg.norm(above[:2] - self.eef_pos()[:2])
            if (xy_err < 0.01 and self.yaw_error(grasp_yaw) < self.yaw_tol) or self.phase_steps > 80:
                self.goto("descend")
            else:
                return self.servo(above, grasp_yaw, OPEN)
        if self.phase == "descend":
            err = np.asarray(grasp_point) - self.eef_pos()
            if (np.linalg.norm(err[:2]) < self.xy_tol and abs(err[2]) < self.z_tol) or self.phase_steps > 60:
                self.goto("grasp")
            else:
                return self.servo(grasp_point, grasp_yaw, OPEN, max_pos=0.6, xy_first=0.004)
        if self.phase == "grasp":
            if self.phase_steps >= self.grasp_steps:
                self.goto("lift")
                self._lift_xy = self.eef_pos()[:2]
            else:
                return self.servo(grasp_point, grasp_yaw, CLOSE, max_pos=0.3)
        return None


class LiftPolicy(ScriptedPolicy, _PickMixin):
    """Lift: grasp the cube and raise it 15 cm."""

    task = "Lift"

    def reset(self) -> None:
        super().reset()
        self.cube_id = self.sim.model.body_name2id(self.env.cube.root_body)
        self.grasp_object = self.env.cube

    def _act(self):
        cube = self.body_pos(self.cube_id)
        yaw = wrap(body_yaw(self.body_mat(self.cube_id)), math.pi / 2)
        self.check_regrasp(("lift",))
        action = self.reopen_action()
        if action is not None:
            return action
        if self.phase in ("approach", "descend", "grasp"):
            self._grasp = (cube, yaw)
            action = self.pick_phases(cube, yaw)
            if action is not None:
                return action
        cube_g, yaw_g = self._grasp
        target = np.array([*self._lift_xy, cube_g[2] + 0.15])
        if self.phase == "lift" and (self.eef_pos()[2] > target[2] - 0.01 or self.phase_steps > 60):
            self.goto("idle")
        return self.servo(target, yaw_g, CLOSE)  # lift, then hold the cube up


class StackPolicy(ScriptedPolicy, _PickMixin):
    """Stack: pick cubeA, carry it above cubeB, lower it on top, release, retreat."""

    task = "Stack"
    carry_clearance = 0.04

    def reset(self) -> None:
        super().reset()
        self.a_id = self.sim.model.body_name2id(self.env.cubeA.root_body)
        self.b_id = self.sim.model.body_name2id(self.env.cubeB.root_body)
        self.a_half = float(self.env.cubeA.size[2])
        self.b_half = float(self.env.cubeB.size[2])

    def grasp_yaw(self, a: np.ndarray, b: np.ndarray) -> float:
        """Gripper yaw closing across two faces of cubeA.

        Of the two face pairs, take the one with the smaller turn, unless cubeB is close
        (< 10 cm): then close across the pair whose finger axis is most perpendicular to
        the direction to cubeB, so an open finger does not land on cubeB.
        """
        base = body_yaw(self.body_mat(self.a_id))
        options = [wrap(base, math.pi / 2), wrap(wrap(base, math.pi / 2) + math.pi / 2, math.pi)]
        d = (b - a)[:2]
        dist = float(np.linalg.norm(d))
        if dist >= 0.10:
            return options[0]
        d /= max(dist, 1e-9)

        def along(yaw):  # |cos| between the finger axis (-sin, cos) and the direction to B
            return abs(-math.sin(yaw) * d[0] + math.cos(yaw) * d[1])

        return min(options, key=lambda y: (round(along(y), 3), abs(y)))

    def _act(self):
        a = self.body_pos(self.a_id)
        b = self.body_pos(self.b_id)
        self.check_regrasp(("lift", "carry", "lower"))
        action = self.reopen_action()
        if action is not None:
            return action
        if self.phase in ("approach", "descend", "grasp"):
            yaw = self.grasp_yaw(a, b)
            self._yaw = yaw
            action = self.pick_phases(a, yaw)
            if action is not None:
                return action
        yaw = self._yaw
        eef = self.eef_pos()
        offset = eef - a  # gripper site relative to cubeA's centre (measured, closed loop)
        stack_z = b[2] + self.b_half + self.a_half  # cubeA centre when resting on cubeB
        carry_z = stack_z + self.carry_clearance
        if self.phase == "lift":
            target = np.array([*self._lift_xy, carry_z + offset[2]])
            if a[2] > carry_z - 0.01 or self.phase_steps > 60:
                self.goto("carry")
            else:
                return self.servo(target, yaw, CLOSE)
        if self.phase == "carry":
            target = np.array([b[0] + offset[0], b[1] + offset[1], carry_z + offset[2]])
            if np.linalg.norm(a[:2] - b[:2]) < 0.004 or self.phase_steps > 100:
                self.goto("lower")
            else:
                return self.servo(target, yaw, CLOSE)
        if self.phase == "lower":
            target = np.array([b[0] + offset[0], b[1] + offset[1], stack_z + 0.004 + offset[2]])
            if a[2] < stack_z + 0.008 or self.phase_steps > 40:
                self.goto("release")
            else:
                return self.servo(target, yaw, CLOSE, max_pos=0.5)
        if self.phase == "release":
            if self.phase_steps >= 8:
                self.goto("retreat")
                self._retreat_from = eef.copy()
            else:
                return np.array([0, 0, 0, 0, 0, 0, OPEN], dtype=float)
        if self.phase == "retreat":
            target = self._retreat_from + [0.0, 0.0, 0.08]
            if eef[2] > target[2] - 0.01:
                self.goto("idle")
            return self.servo(target, yaw, OPEN)
        return np.array([0, 0, 0, 0, 0, 0, OPEN], dtype=float)


class StackThreePolicy(StackPolicy):
    """MimicGen's StackThree: cubeA onto cubeB, then cubeC onto cubeA (Stack's pick-and-place
    twice; the second starts when the first has released and retreated)."""

    task = "StackThree_D1"

    def reset(self) -> None:
        super().reset()
        self.stage = 0

    def _act(self):
        if self.phase == "idle" and self.stage == 0:
            self.stage = 1
            self.a_id, self.b_id = self.sim.model.body_name2id(self.env.cubeC.root_body), self.a_id
            self.a_half, self.b_half = float(self.env.cubeC.size[2]), self.a_half
            self.regrasps = 0
            self.goto("approach")
        return super()._act()

    def goal_reached(self) -> bool:
        """Whether the demo reached what the script is for: robosuite's own success check,
        unless a policy demonstrates less than the task (:class:`DoorHandlePolicy`)."""
        return bool(self.env._check_success())

    @property
    def done(self) -> bool:
        return self.phase == "idle" and self.stage == 1


class NutAssemblySquarePolicy(ScriptedPolicy, _PickMixin):
    """NutAssemblySquare: grasp the square nut by its handle, put it over peg1, drop it.

    The gripper closes across the handle (yaw from the nut's orientation), at the middle of
    the part of the handle that sticks out of the nut's ring so the fingers clear the ring.
    While carrying, the gripper turns so that the nut's sides line up with the square peg
    (nut yaw the peg's yaw plus a multiple of 90 degrees), and the nut's *centre* (its body origin, not the
    handle) is servoed above peg1 before descending. A failed grasp (fingers closed on
    nothing) restarts from the approach; a nut that sits on the peg top instead of sliding
    down is lifted and lined up again.
    """

    task = "NutAssemblySquare"
    #: the range the last joint (q7) is kept in, per robot: the Panda's keeps a demo mirror-safe
    #: (see :meth:`choose_nut_yaw`); the IIWA's (limits +-3.05, same kinematics about its base
    #: and wrist) keeps its wrist off its stops (measured: 3 of 5 attempts succeed with it, 1 of
    #: 4 without); the other arms' last joints turn without a nearby stop
    wrist_safe_range = {"Panda": (-1.0, 2.55), "IIWA": (-1.0, 2.55)}
    #: distance (m, in the table plane) from the arm's base beyond which a pointing-down gripper
    #: cannot reach a grip point at the carry height, for arms shorter there than the Panda
    #: (its 0.83 is a soft cost below): the Kinova3 stalls 4 cm short of a sideways grip over
    #: peg1, at 0.75; of the nut's four yaws over peg1 it reaches only the handle pointing back
    max_reach = {"Kinova3": 0.76}
    #: grip points further out along the handle than :attr:`grasp_along_handle`, per robot: the
    #: Kinova3 lowering the nut onto peg1 is at full reach (elbow straight, its elbow singularity),
    #: where the mirrored grip pose can lie beyond its twin's reach (its lateral offsets: measured
    #: 0.035 mm out of reach with 0.062, which mirror's layout check refuses); 8 mm closer, inside
    grasp_along_handle_for = {"Kinova3": 0.07}
    approach_height = 0.07
    grasp_steps = 10
    grasp_along_handle = 0.062  # m from the nut centre along its local x (handle: 0.029-0.079)
    carry_z = 1.0        # nut centre height while carrying (peg1 top is at 0.95)
    release_z = 0.862    # nut centre height at which the gripper opens (success: < 0.87)
    max_reinserts = 2

    def reset(self) -> None:
        super().reset()
        nut = self.env.nuts[self.env.nut_id]
        self.nut_id = self.sim.model.body_name2id(nut.root_body)
        self.handle_sid = self.sim.model.site_name2id(nut.important_sites["handle"])
        self.peg_id = self.env.peg1_body_id
        self._target_nut_yaw = None
        self._grasp_flip = None
        self.reinserts = 0
        self.grasp_along_handle = self.grasp_along_handle_for.get(self.robot.name, type(self).grasp_along_handle)
        if type(self.robot.gripper).__name__ != "PandaGripper":
            self.grasp_object = nut   # holding(): both pads on the nut

    def wrist_safe(self, q7: float) -> bool:
        """Whether the wrist angle ``q7`` is inside :data:`wrist_safe_range` (always true for arms
        without one)."""
        if self.robot.name not in self.wrist_safe_range:
            return True
        lo, hi = self.wrist_safe_range[self.robot.name]
        return lo < q7 < hi

    def choose_nut_yaw(self, nut_yaw: float) -> float:
        """Nut yaw to carry with: its sides parallel to the square peg's.

        Of the peg's yaw plus the four multiples of 90 degrees, take the cheapest: the turn (rad) plus a reach
        penalty for where the gripper must be when the nut is on peg1 (the handle points
        along the nut's yaw). The handle pointing towards the robot (-x) keeps the gripper
        6 cm closer than peg1; pointing away (+x) puts it at the edge of the Panda's
        workspace, sideways (+-y) is in between. Gripper yaws beyond +-100 degrees are
        avoided (the wrist winds into awkward postures).

        Mirror safety: the Panda's last joint has limits +-2.8973 that are not symmetric about
        its reference angle pi/4, so a twin is exact only while q7 stays inside
        (-1.3265, 2.8973) (a demo that presses the wrist against its stop has a mirror that
        would need a stop the robot does not have). A world-z turn of the pointing-down
        gripper by ``turn`` moves q7 by about ``-turn``; targets whose predicted q7 leaves
        (-1.0, 2.55) are avoided.
        """
        grasp_yaw = self.eef_yaw()
        q7 = self.predicted_q7(self.body_pos(self.peg_id), 0.0)
        peg = self.body_pos(self.peg_id)[:2]
        base = np.array(self.sim.data.body_xpos[self.sim.model.body_name2id(self.robot.robot_model.root_body)])[:2]
        best, best_cost = None, None
        peg_yaw = body_yaw(self.body_mat(self.peg_id))  # 0 but in MimicGen's Square_D2
        for side in (math.pi, math.pi / 2, -math.pi / 2, 0.0):
            target = wrap(side + peg_yaw)
            turn = wrap(target - nut_yaw)
            final = grasp_yaw + turn
            grip_xy = peg + self.grasp_along_handle * np.array([math.cos(target), math.sin(target)])
            reach = float(np.linalg.norm(grip_xy - base))
            cost = abs(turn) + 8.0 * max(0.0, reach - 0.74)
            cost += 10.0 if abs(final) > math.radians(100) else 0.0
            cost += 20.0 if not self.wrist_safe(q7 - turn) else 0.0
            cost += 10.0 if reach > 0.83 else 0.0
            cost += 30.0 if reach > self.max_reach.get(self.robot.name, math.inf) else 0.0
            if best_cost is None or cost < best_cost:
                best, best_cost = target, cost
        return best

    def predicted_q7(self, target_xyz, turn: float) -> float:
        """q7 after moving the pointing-down gripper over ``target_xyz`` and turning it by
        ``turn`` about world z: the base joint swings by the change of bearing, and the
        gripper's world yaw is q1 - q7 up to a constant, so q7 follows q1 and opposes ``turn``."""
        idx = self.robot._ref_joint_pos_indexes
        q7 = float(self.sim.data.qpos[idx[-1]])
        base = self.sim.data.body_xpos[self.sim.model.body_name2id(self.robot.robot_model.root_body)]
        eef = self.eef_pos()
        bearing_now = math.atan2(eef[1] - base[1], eef[0] - base[0])
        bearing = math.atan2(target_xyz[1] - base[1], target_xyz[0] - base[0])
        return q7 + wrap(bearing - bearing_now) - turn

    def _act(self):
        nut = self.body_pos(self.nut_id)
        R_nut = self.body_mat(self.nut_id)
        nut_yaw = body_yaw(R_nut)
        peg = self.body_pos(self.peg_id)
        eef = self.eef_pos()
        self.check_regrasp(("lift", "carry", "insert"))
        if self.phase == "reopen":
            self._target_nut_yaw = None
            self._grasp_flip = None
        action = self.reopen_action()
        if action is not None:
            return action
        if self.phase in ("approach", "descend", "grasp"):
            # fingers close along the nut's local y axis (across the handle); of the two
            # gripper yaws that do (180 degrees apart), keep the wrist mirror-safe (see
            # choose_nut_yaw), chosen once per grasp so the approach stays smooth
            yaw = wrap(nut_yaw, math.pi)
            if self._grasp_flip is None:
                q7 = self.predicted_q7(nut, 0.0)
                here = self.eef_yaw()
                turn = {flip: wrap(yaw + flip - here) for flip in (0.0, math.pi)}  # servo turns the short way
                safe = [flip for flip in turn if self.wrist_safe(q7 - turn[flip])]
                self._grasp_flip = min(safe, key=lambda fl: abs(turn[fl])) if safe else 0.0
            yaw = yaw + self._grasp_flip
            self._yaw = yaw
            handle_z = float(self.sim.data.site_xpos[self.handle_sid][2])
            grasp = nut + R_nut[:, 0] * self.grasp_along_handle
            grasp[2] = handle_z + 0.002
            action = self.pick_phases(grasp, yaw)
            if action is not None:
                return action
        if self._target_nut_yaw is None:
            self._target_nut_yaw = self.choose_nut_yaw(nut_yaw)
        # gripper yaw that brings the nut to its target yaw (closed loop on the nut's yaw)
        yaw = self.eef_yaw() + wrap(self._target_nut_yaw - nut_yaw)
        offset = eef - nut
        if self.phase == "lift":
            target = np.array([*self._lift_xy, self.carry_z + offset[2]])
            if nut[2] > self.carry_z - 0.015 or self.phase_steps > 60:
                self.goto("carry")
            else:
                return self.servo(target, yaw, CLOSE)
        if self.phase == "carry":
            target = np.array([peg[0] + offset[0], peg[1] + offset[1], self.carry_z + offset[2]])
            aligned = (np.linalg.norm(nut[:2] - peg[:2]) < 0.003
                       and abs(wrap(self._target_nut_yaw - nut_yaw)) < 0.05)
            if aligned or self.phase_steps > 120:
                self.goto("insert")
            else:
                return self.servo(target, yaw, CLOSE)
        if self.phase == "insert":
            target = np.array([peg[0] + offset[0], peg[1] + offset[1], self.release_z - 0.01 + offset[2]])
            stuck = self.phase_steps > 50 and nut[2] > self.release_z + 0.03  # resting on the peg top
            if stuck and self.reinserts < self.max_reinserts:
                self.reinserts += 1
                self.goto("carry")  # lift back to the carry height and line up again
            elif nut[2] < self.release_z or self.phase_steps > 80:
                self.goto("release")
            else:
                return self.servo(target, yaw, CLOSE, max_pos=0.3, xy_first=0.002)
        if self.phase == "release":
            q = self.gripper_closed_amount()
            if (self.phase_steps >= 4 and float(q[0] - q[1]) > 0.07) or self.phase_steps >= 15:
                self.goto("retreat")
                self._retreat_from = eef.copy()
                self._retreat_yaw = self.eef_yaw()
            else:
                return self.servo(eef, self.eef_yaw(), OPEN, max_pos=0.0)
        if self.phase == "retreat":
            target = self._retreat_from + [0.0, 0.0, 0.1]
            if eef[2] > target[2] - 0.01:
                self.goto("idle")
            return self.servo(target, self._retreat_yaw, OPEN)
        return self.servo(eef, self.eef_yaw(), OPEN, max_pos=0.0)


class NutAssemblyPolicy(NutAssemblySquarePolicy):
    """NutAssembly (both nuts): the square nut onto peg1 as :class:`NutAssemblySquarePolicy`
    does, then the round nut onto peg2 the same way (its handle sticks out of the ring from
    5.4 to 8.5 cm along its local x; the round peg needs no yaw, but lining the nut up as for
    the square one costs nothing)."""

    task = "NutAssembly_D0"
    round_grasp_along_handle = 0.07

    def reset(self) -> None:
        ScriptedPolicy.reset(self)
        self._select(0)
        self.stage = 0

    def _select(self, i: int) -> None:
        nut = self.env.nuts[i]
        self.nut_id = self.sim.model.body_name2id(nut.root_body)
        self.handle_sid = self.sim.model.site_name2id(nut.important_sites["handle"])
        self.peg_id = (self.env.peg1_body_id, self.env.peg2_body_id)[i]
        self.grasp_along_handle = (NutAssemblySquarePolicy.grasp_along_handle, self.round_grasp_along_handle)[i]
        self._target_nut_yaw = None
        self._grasp_flip = None
        self.reinserts = 0
        if type(self.robot.gripper).__name__ != "PandaGripper":
            self.grasp_object = nut

    def _act(self):
        if self.phase == "idle" and self.stage == 0:
            self.stage = 1
            self._select(1)
            self.regrasps = 0
            self.goto("approach")
        return super()._act()

    def goal_reached(self) -> bool:
        """Whether the demo reached what the script is for: robosuite's own success check,
        unless a policy demonstrates less than the task (:class:`DoorHandlePolicy`)."""
        return bool(self.env._check_success())

    @property
    def done(self) -> bool:
        return self.phase == "idle" and self.stage == 1


class NutAssemblyRoundPolicy(NutAssemblyPolicy):
    """NutAssemblyRound: the round nut onto peg2, as :class:`NutAssemblyPolicy`'s second stage
    (robosuite parks the square nut off the table)."""

    task = "NutAssemblyRound"

    def reset(self) -> None:
        ScriptedPolicy.reset(self)
        self._select(1)
        self.stage = 1


class PickPlaceCanPolicy(ScriptedPolicy, _PickMixin):
    """PickPlaceCan: grasp the can (a mesh object) from above, carry it over its target spot in
    bin2 (``env.target_bin_placements``), lower it, release and rise (robosuite's success
    check wants the gripper away from the can)."""

    task = "PickPlaceCan"
    carry_z = 1.05       # grip-site height while carrying (bin walls are at about 0.85)

    def reset(self) -> None:
        super().reset()
        i = self.env.object_to_id["can"]
        self.grasp_object = self.env.objects[i]
        self.can_id = self.env.obj_body_id[self.grasp_object.name]
        self.target = np.array(self.env.target_bin_placements[i], dtype=float)
        self.yaw = self.eef_yaw()

    def _act(self):
        can = self.body_pos(self.can_id)
        self.check_regrasp(("lift", "carry", "lower"))
        action = self.reopen_action()
        if action is not None:
            return action
        if self.phase in ("approach", "descend", "grasp"):
            action = self.pick_phases(can + [0.0, 0.0, 0.01], self.yaw)
            if action is not None:
                return action
        eef = self.eef_pos()
        above = np.array([self.target[0], self.target[1], self.carry_z])
        if self.phase == "lift":
            if eef[2] > self.carry_z - 0.02 or self.phase_steps > 60:
                self.goto("carry")
            return self.servo([*self._lift_xy, self.carry_z], self.yaw, CLOSE)
        if self.phase == "carry":
            if np.linalg.norm((above - eef)[:2]) < 0.01 or self.phase_steps > 120:
                self.goto("lower")
            return self.servo(above, self.yaw, CLOSE)
        if self.phase == "lower":
            if eef[2] < self.target[2] + 0.08 or self.phase_steps > 60:
                self.goto("release")
            return self.servo([*above[:2], self.target[2] + 0.07], self.yaw, CLOSE, max_pos=0.5)
        if self.phase == "release":
            if self.phase_steps >= 10:
                self.goto("idle")
            return self.servo(eef, self.yaw, OPEN)
        return self.servo([*above[:2], self.carry_z], self.yaw, OPEN)  # rise and hold


class PickPlacePolicy(ScriptedPolicy, _PickMixin):
    """PickPlace (all four objects), tallest first: each is grasped from above across the shorter
    horizontal side of its collision geom's bounding box (the cereal box's 3 cm; the milk
    carton's square section from the side with more room), near its top for the tall ones,
    carried over its spot in bin2 (``env.target_bin_placements``), lowered, released; the gripper
    rises and goes back towards the robot before the next (measured: 7 of 8 attempts succeed)."""

    task = "PickPlace"
    carry_z = 1.08       # grip-site height while carrying (bin walls are at about 0.85)
    rise = 0.08          # m the gripper rises after a release: going back up to carry_z over the
    #                      far spots of bin2 stretches the arm to its elbow limit
    home = np.array([-0.05, 0.0, 1.05])  # where the gripper goes between objects (world, m)
    drop = 0.05          # m above bin2's floor an object is released: lower, the far spots of
    #                      bin2 are at the arm's reach, with its shoulder and elbow at their limits
    below_top = 0.035    # m below an object's top the fingers close, for tall objects
    wrist_margin = 0.3   # rad from a limit of the last arm joint a grasp yaw must leave it
    above_centre = 0.01  # ... and above its centre for short ones

    def reset(self) -> None:
        super().reset()
        m = self.sim.model._model
        self.geoms = {i: self._collision_geom(m, self.env.obj_body_id[o.name])
                      for i, o in enumerate(self.env.objects)}
        # tallest first: a tall neighbour is what a finger lands on
        self.queue = sorted(self.geoms, key=lambda i: -float(np.max(m.geom_aabb[self.geoms[i]][3:])))
        self._select()

    @staticmethod
    def _collision_geom(m, body: int) -> int:
        """The body's collision geom with the largest bounding box (a mesh geom's frame is its
        inertial frame, which MuJoCo may turn relative to the body)."""
        geoms = [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == body and m.geom_contype[g]]
        return max(geoms, key=lambda g: float(np.prod(m.geom_aabb[g][3:])))

    def _select(self) -> None:
        i = self.queue[0]
        self.grasp_object = self.env.objects[i]
        self.obj_id = self.env.obj_body_id[self.grasp_object.name]
        self.geom = self.geoms[i]
        self.target = np.array(self.env.target_bin_placements[i], dtype=float)
        self.regrasps = 0
        self._turned = None  # whether this object's grasp yaw is the other of its two (grasp_pose)

    def grasp_pose(self) -> tuple[np.ndarray, float]:
        """Grasp point (world) and yaw: the fingers (at yaw ψ they close along (-sin ψ, cos ψ))
        close along the geom's shorter horizontal axis; across a square section, along the
        axis whose fingertips have more room."""
        m, d = self.sim.model._model, self.sim.data._data
        half = m.geom_aabb[self.geom][3:]
        axes = d.geom_xmat[self.geom].reshape(3, 3)
        centre = d.geom_xpos[self.geom] + axes @ m.geom_aabb[self.geom][:3]
        up = int(np.argmax(np.abs(axes[2])))
        side = [k for k in range(3) if k != up]
        if abs(half[side[0]] - half[side[1]]) < 1e-3:  # a square section: the side with more room
            k = max(side, key=lambda j: self._clearance(centre, axes[:, j]))
        else:
            k = min(side, key=lambda j: half[j])
        # of the two yaws that close along it, the one nearer the nominal yaw 0: the wrist's
        # turns do not add up over the four objects; unless it turns the last arm joint to
        # within :attr:`wrist_margin` of a limit (pressed into one, the arm no longer moves as
        # its mirror image does), chosen once per object
        yaw = wrap(math.atan2(-axes[0, k], axes[1, k]), math.pi)
        if self._turned is None:
            self._turned = self._wrist_slack(yaw) < self.wrist_margin < self._wrist_slack(wrap(yaw + math.pi))
        if self._turned:
            yaw = wrap(yaw + math.pi)
        z = max(centre[2] + self.above_centre, centre[2] + half[up] - self.below_top)
        self.height = z - (centre[2] - half[up])  # grasp point above the object's bottom
        return np.array([centre[0], centre[1], z]), yaw

    def _wrist_slack(self, yaw: float) -> float:
        """How far (rad) the last arm joint would be from its nearer limit at gripper yaw
        ``yaw`` (a turn about world z moves it by the turn times its axis's z component)."""
        m, d = self.sim.model._model, self.sim.data._data
        j = self.robot._ref_joint_indexes[-1]
        axis_z = float(d.xaxis[j][2])
        q = float(d.qpos[m.jnt_qposadr[j]]) + axis_z * wrap(yaw - self.eef_yaw())
        lo, hi = m.jnt_range[j]
        return min(q - lo, hi - q)

    def _clearance(self, centre: np.ndarray, closing: np.ndarray, reach: float = 0.05) -> float:
        """Horizontal room (m) around the open fingertips (``reach`` either side of ``centre``
        along ``closing``) left by the other objects' bounding circles."""
        m, d = self.sim.model._model, self.sim.data._data
        out = np.inf
        for g in self.geoms.values():
            if g == self.geom:
                continue
            radius = float(np.linalg.norm(m.geom_aabb[g][3:5]))
            for s in (-1.0, 1.0):
                out = min(out, float(np.linalg.norm((centre + s * reach * closing - d.geom_xpos[g])[:2])) - radius)
        return out

    def _act(self):
        self.check_regrasp(("lift", "carry", "lower"))
        action = self.reopen_action()
        if action is not None:
            return action
        if self.phase in ("approach", "descend", "grasp"):
            point, yaw = self.grasp_pose()
            self._grasp = (point, yaw, self.height)
            action = self.pick_phases(point, yaw)
            if action is not None:
                return action
        _, yaw, height = self._grasp  # height: grasp point above the object's bottom
        eef = self.eef_pos()
        above = np.array([self.target[0], self.target[1], self.carry_z])
        if self.phase == "lift":
            if eef[2] > self.carry_z - 0.02 or self.phase_steps > 60:
                self.goto("carry")
            return self.servo([*self._lift_xy, self.carry_z], yaw, CLOSE)
        if self.phase == "carry":
            if np.linalg.norm((above - eef)[:2]) < 0.01 or self.phase_steps > 120:
                self.goto("lower")
            return self.servo(above, yaw, CLOSE)
        if self.phase == "lower":
            low = self.target[2] + height + self.drop
            if eef[2] < low + 0.01 or self.phase_steps > 60:
                self.goto("release")
            return self.servo([*above[:2], low], yaw, CLOSE, max_pos=0.5)
        if self.phase == "release":
            if self.phase_steps >= 10:
                self.goto("rise")
                self._released = eef.copy()
            return self.servo(eef, yaw, OPEN)
        up = self._released + [0.0, 0.0, self.rise]
        if self.phase == "rise":
            if eef[2] > up[2] - 0.01 or self.phase_steps > 40:
                self.queue.pop(0)
                self.goto("retreat" if self.queue else "idle")
            return self.servo(up, yaw, OPEN)
        if self.phase == "retreat":  # bend the arm back from bin2's far spots before the next object
            if np.linalg.norm(self.home - eef) < 0.03 or self.phase_steps > 60:
                self._select()
                self.goto("approach")
            return self.servo(self.home, 0.0, OPEN)
        return self.servo(up, yaw, OPEN)  # hold


class DoorHandlePolicy(ScriptedPolicy):
    """Door, as far as turning the handle: come slowly over the end of the handle (the
    ``Door_handle`` site) 6 cm above it, then press it down 7 cm with the gripper closed, which
    turns the latch. Not an opener: its goal (:meth:`goal_reached`) is the latch turned by
    0.3 rad, not robosuite's success (hinge > 0.3)."""

    task = "Door"
    approach_steps = 45  # the arm moves this long before it can touch the handle

    def reset(self) -> None:
        super().reset()
        self.site_id = self.sim.model.site_name2id("Door_handle")
        self.latch_adr = self.sim.model.get_joint_qpos_addr("Door_latch_joint")
        self.yaw = self.eef_yaw()
        self.start = self.sim.data.site_xpos[self.site_id].copy()

    def goal_reached(self) -> bool:
        return abs(float(self.sim.data.qpos[self.latch_adr])) > 0.3

    def _act(self):
        above = self.start + [0.0, 0.0, 0.06]
        if self.phase == "approach":
            if self.phase_steps >= self.approach_steps:
                self.goto("press")
            return self.servo(above, self.yaw, CLOSE, max_pos=0.25)
        if self.phase == "press":
            if self.phase_steps > 60:
                self.goto("idle")
            return self.servo(self.start - [0.0, 0.0, 0.07], self.yaw, CLOSE, max_pos=0.4)
        return self.servo(self.eef_pos(), self.yaw, CLOSE)


class PushPolicy(ScriptedPolicy):
    """Any task, no solver: the arm moves for at least :attr:`min_steps_before_contact` steps,
    then pushes every free body of the scene in turn by :attr:`push_distance` along world +x
    (away from the robot; sideways for bodies near its base, :attr:`near_base`), low on its near
    side, with the gripper closed; between pushes it
    rises above every body. It demonstrates contact and object motion, not the task: its goal
    (:meth:`goal_reached`) is every body pushed. Bodies heavier than :attr:`max_mass` (Coffee's
    machine, 6.6 kg: the OSC controller's push is a few newtons) are left alone (``heavy``).

    Body extents come from MuJoCo's geom bounding boxes (``geom_aabb``, MuJoCo >= 3; the
    bounding sphere ``geom_rbound`` before), read at the start of each push."""

    task = "push"
    min_steps_before_contact = 45
    push_distance = 0.03   # m each body is pushed (the goal: >= 2 cm)
    standoff = 0.04        # m between the body's near side and the grip site before a push
    clearance = 0.07       # m above the tallest body while moving between pushes
    direction = np.array([1.0, 0.0, 0.0])
    max_mass = 2.0         # kg
    wrist_height = 0.09    # m below a body's top a sideways push may go
    #: sideways pushes turn the hand across the push (:meth:`_push_yaw`) and clear the wrist
    turn_sideways = True

    def reset(self) -> None:
        super().reset()
        m = self.sim.model._model
        free = [int(m.jnt_bodyid[j]) for j in range(m.njnt)
                if m.jnt_type[j] == 0 and not m.body(int(m.jnt_bodyid[j])).name.startswith(("robot", "gripper"))
                and np.linalg.norm(self.sim.data.body_xpos[int(m.jnt_bodyid[j])]) < 5.0]
        self.heavy = [b for b in free if m.body_subtreemass[b] > self.max_mass]
        self.bodies = [b for b in free if b not in self.heavy]
        self.starts = {b: self.body_pos(b).copy() for b in self.bodies}
        self.yaw = self.eef_yaw()
        self.index = 0
        self._yaw_for = None  # (body index, direction) push_yaw was chosen for
        self.safe_z = max(self.extent(b)[1] for b in self.bodies) + self.clearance if self.bodies else 1.0

    def distance(self, body: int) -> float:
        """How far (m) ``body`` is pushed."""
        return self.push_distance

    def push_point(self, body: int) -> np.ndarray:
        """The point whose line along the push the gripper pushes on (the body's origin)."""
        return self.body_pos(body)

    def standoff_of(self, body: int) -> float:
        """m between the pushed geoms' near side and the grip site before the push."""
        return self.standoff

    def pushed_geoms(self, body: int) -> list[int]:
        """The geoms of ``body`` the gripper pushes (all of its subtree's)."""
        m = self.sim.model._model
        return [g for g in range(m.ngeom) if int(m.body_rootid[m.geom_bodyid[g]]) == body]

    def extent(self, body: int) -> tuple[float, float, float]:
        """The lowest and highest points (world z) of the geoms pushed (:meth:`pushed_geoms`) and
        their reach behind the body's origin against the push direction (m)."""
        m, d = self.sim.model._model, self.sim.data._data
        lo, hi, back = np.inf, -np.inf, 0.0
        origin = d.xpos[body]
        for g in self.pushed_geoms(body):
            R = d.geom_xmat[g].reshape(3, 3)
            if hasattr(m, "geom_aabb"):
                c, h = R @ m.geom_aabb[g, :3] + d.geom_xpos[g], m.geom_aabb[g, 3:]
                half_z, half_d = np.abs(R[2]) @ h, np.abs(R.T @ self.direction) @ h
            else:
                c, half_z = d.geom_xpos[g], m.geom_rbound[g]
                half_d = half_z
            lo, hi = min(lo, c[2] - half_z), max(hi, c[2] + half_z)
            back = max(back, -float((c - origin) @ self.direction) + half_d)
        return float(lo), float(hi), float(back)

    def goal_reached(self) -> bool:
        return all(np.linalg.norm(self.body_pos(b)[:2] - self.starts[b][:2]) >= 0.02 for b in self.bodies)

    def max_steps(self) -> int:
        """Steps a recording gives this policy to reach its goal (call after :meth:`reset`)."""
        return 170 * len(self.bodies) + 60

    #: bodies nearer the robot's base than this (m, along its forward axis x) are pushed sideways
    #: (along +-y, away from y = 0): behind them, low over the table, the arm is folded against itself
    near_base = 0.40

    def _direction(self, body: int) -> np.ndarray:
        p = self.body_pos(body)
        base = self.body_pos(self.sim.model.body_name2id(self.robot.robot_model.root_body))
        if p[0] - base[0] >= self.near_base:
            return np.array([1.0, 0.0, 0.0])
        return np.array([0.0, 1.0 if p[1] >= 0 else -1.0, 0.0])

    def sideways(self) -> bool:
        """Whether the push (:attr:`direction`) is across the robot's forward axis (its base's x)."""
        base = self.sim.model.body_name2id(self.robot.robot_model.root_body)
        forward = self.body_mat(base)[:, 0]
        return abs(float(self.direction @ forward)) <= 0.5

    def _push_yaw(self) -> float:
        """The gripper's yaw for a push along :attr:`direction`: the start yaw for pushes along
        +x. For sideways pushes, a yaw that turns the hand's long side (along the fingers, which
        at yaw psi open along (-sin psi, cos psi)) across the push, so the hand, 20 cm long and
        about 6 cm above the fingertips, does not land on a tall part of the body behind its
        near side; of the two, the one that puts the wrist behind the tool axis (the Panda's
        link6 sits 9 cm off it), away from the body."""
        if not (self.turn_sideways and self.sideways()):
            return self.yaw
        across = math.atan2(self.direction[1], self.direction[0])
        m = self.sim.model._model
        wrist = int(m.jnt_bodyid[self.robot._ref_joint_indexes[-2]])
        offset = (self.body_pos(wrist) - self.eef_pos())[:2]
        now = self.eef_yaw()

        def ahead(yaw: float) -> float:  # how far the wrist would be towards the body
            return float((rot_z(yaw - now)[:2, :2] @ offset) @ self.direction[:2])
        return min((wrap(across), wrap(across + math.pi)), key=ahead)

    def _plan(self, body: int) -> None:
        self.direction = self._direction(body)
        if self._yaw_for != (self.index, tuple(self.direction)):
            # chosen once per push: re-chosen while the wrist turns, the choice can flip
            self.push_yaw, self._yaw_for = self._push_yaw(), (self.index, tuple(self.direction))
        lo, hi, back = self.extent(body)
        p = self.push_point(body)
        table = getattr(self.env, "table_offset", None)
        floor = float(table[2]) + 0.02 if table is not None else -np.inf  # the fingertips clear the table
        low = max(lo + 0.02, floor)
        if self.turn_sideways and self.sideways():  # the arm folded: the wrist (about 10 cm above
            low = max(low, hi - self.wrist_height)  # the fingertips) must clear the body's top
        self.push_z = min(low, hi - 0.005)
        self.approach = np.array([*(p[:2] - self.direction[:2] * (back + self.standoff_of(body))), self.push_z])
        self.push_from = self.body_pos(body).copy()

    def _over_then_down(self, point: np.ndarray, yaw: float, down: str, then: str, timeout: int) -> np.ndarray:
        """Gripper closed, to above ``point`` at :attr:`safe_z` (slowly at first), turned to
        ``yaw``; after :attr:`min_steps_before_contact` steps (or ``timeout`` in this phase) it
        goes on to phase ``down``: straight down onto ``point``, then phase ``then``."""
        if self.phase != down:
            above = np.array([*point[:2], self.safe_z])
            turned = abs(wrap(self.eef_yaw() - yaw)) < 0.1
            if (np.linalg.norm(above - self.eef_pos()) < 0.01 and turned and self.steps >= self.min_steps_before_contact) \
                    or self.phase_steps > timeout:
                self.goto(down)
            return self.servo(above, yaw, CLOSE, max_pos=0.5)
        if np.linalg.norm(point - self.eef_pos()) < 0.005 or self.phase_steps > 60:
            self.goto(then)
        return self.servo(point, yaw, CLOSE, max_pos=0.5, xy_first=0.004)

    def _act(self):
        if self.index >= len(self.bodies):
            self.goto("idle")
            return self.servo(self.eef_pos(), self.yaw, CLOSE)
        body = self.bodies[self.index]
        if self.phase in ("approach", "descend"):  # up and over the near side of the body, then down
            if self.phase == "approach":
                self._plan(body)
            return self._over_then_down(self.approach, self.push_yaw, "descend", "push", 120)
        if self.phase == "push":
            moved = np.linalg.norm(self.body_pos(body)[:2] - self.push_from[:2])
            if moved >= self.distance(body) or self.phase_steps > max(100, 1000 * self.distance(body)):
                self.goto("retreat")
            # 1 cm ahead of the grip site along the push, at the push height: a steady slow push
            ahead = np.array([*(self.eef_pos()[:2] + self.direction[:2] * 0.01), self.push_z])
            return self.servo(ahead, self.push_yaw, CLOSE, max_pos=0.3)
        if self.phase == "retreat":  # back off the body, then up above everything
            if self.phase_steps > 30 or self.eef_pos()[2] > self.safe_z - 0.01:
                self.index += 1
                self.goto("approach")
            back = self.eef_pos() - self.direction * 0.02
            return self.servo([back[0], back[1], self.safe_z], self.push_yaw, CLOSE, max_pos=0.5)
        return self.servo(self.eef_pos(), self.yaw, CLOSE)


class DrawerPushPolicy(PushPolicy):
    """:class:`PushPolicy` for a scene where free bodies start in a closed drawer
    (CoffeePreparation's pod; without one it pushes as PushPolicy does): the drawer is opened first, by hooking the closed fingers behind
    its handle bar and pulling it :attr:`pull` along its slide, then every free body is pushed;
    a body resting in the drawer is pushed towards the drawer's back (its side walls and front
    guide it), the others as :class:`PushPolicy` pushes them.

    The drawer is the body of the scene's one slide joint outside the robot whose geoms include
    a handle (``*handle*``: its bar is the longest of them); the hook point is halfway between
    the bar and the drawer front, at the bar's height, between its legs."""

    pull = 0.15        # m the drawer is opened
    hook_depth = 0.0   # m the grip site goes below the bar's centre

    def reset(self) -> None:
        super().reset()
        m, d = self.sim.model._model, self.sim.data._data
        slides = [j for j in range(m.njnt) if m.jnt_type[j] == 2
                  and not m.body(int(m.jnt_bodyid[j])).name.startswith(("robot", "gripper"))]
        handles = {j: [g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == int(m.jnt_bodyid[j])
                       and "handle" in m.geom(g).name] for j in slides}
        self.drawer_joint = next((j for j in slides if handles[j]), None)
        self.goto("hook_above" if self.drawer_joint is not None else "approach")
        if self.drawer_joint is None:
            return
        j = self.drawer_joint
        body = int(m.jnt_bodyid[j])
        self.opening = -d.xmat[body].reshape(3, 3) @ m.jnt_axis[j]  # world direction the drawer opens
        if m.jnt_range[j][1] - 0.0 > 0.0 - m.jnt_range[j][0]:  # room on the positive side
            self.opening = -self.opening
        self.drawer_qadr = int(m.jnt_qposadr[j])
        self.drawer_q0 = float(d.qpos[self.drawer_qadr])
        bar = max(handles[j], key=lambda g: float(np.max(m.geom_size[g][:2])))
        front = max(max(c @ self.opening for c in self._geom_lo_hi(g)) for g in range(m.ngeom)
                    if int(m.geom_bodyid[g]) == body and g not in handles[j] and m.geom_contype[g])
        bar_lo, bar_hi = self._geom_lo_hi(bar)
        bar_near = min(float(bar_lo @ self.opening), float(bar_hi @ self.opening))  # its side facing the drawer
        centre = (bar_lo + bar_hi) / 2
        along = centre - self.opening * float(centre @ self.opening)  # the bar's centre, across the opening
        self.hook = along + self.opening * (front + bar_near) / 2
        self.hook[2] = centre[2] - self.hook_depth
        across = np.cross([0.0, 0.0, 1.0], self.opening)  # fingers close along the bar
        self.hook_yaw = min((wrap(math.atan2(-across[0], across[1])), wrap(math.atan2(across[0], -across[1]))),
                            key=lambda y: abs(wrap(y - self.yaw)))
        def footprint(g: int) -> float:
            lo, hi = self._geom_lo_hi(g)
            return float(np.prod((hi - lo)[:2]))
        self.drawer_bottom = max((g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == body and m.geom_contype[g]
                                  and g not in handles[j]), key=footprint)
        if not any(self._in_drawer(b) for b in self.bodies):  # nothing to take out: push as PushPolicy does
            self.drawer_joint = None
            self.goto("approach")

    def _in_drawer(self, body: int) -> bool:
        """Whether ``body`` rests inside the drawer's footprint (its largest horizontal geom)."""
        lo, hi = self._geom_lo_hi(self.drawer_bottom)
        p = self.body_pos(body)
        return bool(np.all(p[:2] > lo[:2]) and np.all(p[:2] < hi[:2]))

    def _geom_lo_hi(self, g: int) -> tuple[np.ndarray, np.ndarray]:
        """The world bounding box (lowest and highest corners) of geom ``g``."""
        m, d = self.sim.model._model, self.sim.data._data
        R = d.geom_xmat[g].reshape(3, 3)
        c, h = R @ m.geom_aabb[g, :3] + d.geom_xpos[g], np.abs(R) @ m.geom_aabb[g, 3:]
        return c - h, c + h

    def max_steps(self) -> int:
        return super().max_steps() + (250 if self.drawer_joint is not None else 0)  # 250 to open the drawer

    def opened(self) -> float:
        """How far (m) the drawer is open."""
        return abs(float(self.sim.data.qpos[self.drawer_qadr]) - self.drawer_q0)

    def _direction(self, body: int) -> np.ndarray:
        if self.drawer_joint is not None and self._in_drawer(body):
            return -self.opening
        return super()._direction(body)

    def _act(self):
        if self.phase in ("hook_above", "hook_down"):
            return self._over_then_down(self.hook, self.hook_yaw, "hook_down", "pull", 150)
        if self.phase == "pull":
            if self.opened() >= self.pull or self.phase_steps > 200:
                self.goto("unhook")
            ahead = self.eef_pos() + self.opening * 0.01
            return self.servo([ahead[0], ahead[1], self.hook[2]], self.hook_yaw, CLOSE, max_pos=0.3)
        if self.phase == "unhook":  # back off the bar, then up above everything
            if self.phase_steps > 30 or self.eef_pos()[2] > self.safe_z - 0.01:
                # the bodies in the drawer came out with it; each must still be pushed 2 cm
                self.starts = {b: self.body_pos(b).copy() for b in self.bodies}
                self.goto("approach")
            back = self.eef_pos() - self.opening * 0.02
            return self.servo([back[0], back[1], self.safe_z], self.hook_yaw, CLOSE, max_pos=0.5)
        return super()._act()


class _ArmServo(ScriptedPolicy):
    """:class:`ScriptedPolicy`'s readouts and servo for robot ``arm`` of a multi-arm env."""

    def __init__(self, env, arm: int, **kwargs):
        super().__init__(env, **kwargs)
        self.arm = int(arm)

    @property
    def robot(self):
        return self.env.robots[self.arm]


@dataclass(frozen=True)
class Push:
    """One push of :class:`_ArmPush`: ``body`` (id) along ``direction`` (world) by ``distance`` (m),
    on ``geom`` alone (None: the whole body), from the line through the body's origin moved by
    ``offset`` (world, m), starting ``standoff`` m from the pushed geoms."""

    body: int
    direction: tuple[float, float, float]
    distance: float = PushPolicy.push_distance
    geom: str | None = None
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    standoff: float = PushPolicy.standoff


class _ArmPush(_ArmServo, PushPolicy):
    """:class:`PushPolicy` for robot ``arm`` of a two-arm env, on its own ``plan`` of :class:`Push`
    es, in order, the hand kept at its start yaw (each push's geometry is planned with it)."""

    turn_sideways = False

    def __init__(self, env, arm: int, plan, **kwargs):
        super().__init__(env, arm, **kwargs)
        self.plan = {p.body: p for p in plan}

    def reset(self) -> None:
        PushPolicy.reset(self)
        self.bodies = list(self.plan)
        self.starts = {b: self.body_pos(b).copy() for b in self.bodies}
        self.safe_z = max(self.extent(b)[1] for b in self.bodies) + self.clearance

    def _push(self, body: int) -> Push:
        return self.plan.get(body) or Push(body, tuple(self.direction))

    def _direction(self, body: int) -> np.ndarray:
        return np.asarray(self._push(body).direction, dtype=float)

    def distance(self, body: int) -> float:
        return self._push(body).distance

    def standoff_of(self, body: int) -> float:
        return self._push(body).standoff

    def pushed_geoms(self, body: int) -> list[int]:
        geom = self._push(body).geom
        return [self.sim.model.geom_name2id(geom)] if geom else PushPolicy.pushed_geoms(self, body)

    def push_point(self, body: int) -> np.ndarray:
        return self.body_pos(body) + np.asarray(self._push(body).offset, dtype=float)


class TwoArmTransportPushPolicy(ScriptedPolicy):
    """TwoArmTransport (two Pandas, ``single-arm-opposed``; no solver): each arm pushes the free bodies
    on its side (:class:`_ArmPush`), both at once. robot0 (at y = -0.81) first pulls the start bin's
    lid :attr:`lid_pull` towards itself by its handle, which uncovers the far side of the bin, then
    pushes the payload (the hammer, lying along y with its head on the far side) 3 cm along -x by its
    handle next to the head, inside the bin, the hand's long axis along x; robot1 (y = +0.81) pushes the trash 3 cm towards itself
    inside the target bin. The bins (26 kg) are not pushed. The goal: every
    pushed body moved 2 cm, both arms done. The action is robot0's 7 values, then robot1's."""

    task = "push"
    lid_pull = 0.14   # m: the lid's far edge uncovers the payload's far side
    payload_at = (0.0, 0.07, 0.0)   # m from the payload's origin (the handle's middle): next to the head
    #: m: the hand is 21 cm long along the fingers' axis (world x here), the bin 28 cm inside: from the
    #: handle's +x side (the payload lies 4 mm off the bin's middle) the hand ends 1 cm from the wall
    payload_standoff = 0.01

    def reset(self) -> None:
        super().reset()
        t, m = self.env.transport, self.sim.model
        ids = {k: m.body_name2id(o.root_body) for k, o in t.objects.items()}
        toward = [(0.0, -1.0, 0.0), (0.0, 1.0, 0.0)]  # towards robot0 / robot1
        plans = [[Push(ids["lid"], toward[0], self.lid_pull, geom=t.lid.handle_geoms[0]),
                  Push(ids["payload"], (-1.0, 0.0, 0.0), geom=f"{t.payload.name}_handle", offset=self.payload_at,
                       standoff=self.payload_standoff)],
                 [Push(ids["trash"], toward[1])]]
        self.arms = [_ArmPush(self.env, i, plan, rng=self.rng, noise=self.noise) for i, plan in enumerate(plans)]
        for a in self.arms:
            a.reset()
        self.bodies = [b for a in self.arms for b in a.bodies]
        self.heavy = [ids[k] for k in ("start_bin", "target_bin", "trash_bin")]

    def goal_reached(self) -> bool:
        """Every pushed body moved 2 cm and both arms through their plans (each push to its end: a
        replay that lags the source by a few steps still pushes as far)."""
        return all(a.goal_reached() and a.index >= len(a.bodies) for a in self.arms)

    def max_steps(self) -> int:
        return 170 * len(self.bodies) + 60

    def _act(self):
        return np.concatenate([a.act() for a in self.arms])


class _ArmWave(_ArmServo):
    """Robot ``arm`` of a two-arm env moving without contact: it rises :attr:`rise`, then sweeps
    :attr:`sweep` along world x (the arms' shared sagittal plane's normal, so its mirror sweeps
    the other way), gripper open, at its start yaw."""

    rise = 0.10    # m
    sweep = 0.12   # m
    rise_steps = 40

    def reset(self) -> None:
        super().reset()
        self.start, self.yaw = self.eef_pos().copy(), self.eef_yaw()

    def _act(self):
        up = self.start + [0.0, 0.0, self.rise]
        target = up if self.steps < self.rise_steps else up + [self.sweep, 0.0, 0.0]
        return self.servo(target, self.yaw, OPEN, max_pos=0.5)


class TwoArmHandoverPushPolicy(ScriptedPolicy):
    """TwoArmHandover (two Pandas, ``single-arm-opposed``; no solver): robot0 (at y = -0.81, facing
    +y) pushes the hammer, which lies on the table in front of it, 3 cm away from itself along +y
    (:class:`_ArmPush`); robot1, which the hammer is out of reach of, rises and sweeps sideways
    (:class:`_ArmWave`). The goal: the hammer moved 2 cm and robot0 through its push. The action is
    robot0's 7 values, then robot1's."""

    task = "push"

    def reset(self) -> None:
        super().reset()
        hammer = self.sim.model.body_name2id(self.env.hammer.root_body)
        self.pusher = _ArmPush(self.env, 0, [Push(hammer, (0.0, 1.0, 0.0))], rng=self.rng, noise=self.noise)
        self.arms = [self.pusher, _ArmWave(self.env, 1, rng=self.rng, noise=self.noise)]
        for a in self.arms:
            a.reset()
        self.bodies, self.heavy = list(self.pusher.bodies), []

    def goal_reached(self) -> bool:
        return self.pusher.goal_reached() and self.pusher.index >= len(self.pusher.bodies)

    def max_steps(self) -> int:
        return self.pusher.max_steps()

    def _act(self):
        return np.concatenate([a.act() for a in self.arms])


class TwoArmLiftPolicy(ScriptedPolicy):
    """TwoArmLift (two Pandas, ``single-arm-opposed``): robot i grasps handle i's bar (robosuite's
    reward pairs gripper0 with handle0), both close together and lift the pot level by raising
    their grasp points at one shared rate. The action is robot0's 7 values, then robot1's."""

    task = "TwoArmLift"
    approach_height = 0.06
    grasp_steps = 12
    lift_height = 0.17   # m above the grasp (success: pot bottom 10 cm above the table)
    lift_rate = 0.006    # m per step, the same for both arms (the pot stays level)
    xy_tol = 0.005
    z_tol = 0.005
    yaw_tol = 0.05

    def reset(self) -> None:
        super().reset()
        self.arms = [_ArmServo(self.env, i, rng=self.rng, noise=self.noise) for i in (0, 1)]
        m = self.sim.model
        self.pot_id = m.body_name2id(self.env.pot.root_body)
        self.bar_ids = [m.geom_name2id(f"{self.env.pot.important_sites[f'handle{i}']}_c") for i in (0, 1)]

    def grasp_point(self, i: int) -> np.ndarray:
        return np.array(self.sim.data.geom_xpos[self.bar_ids[i]])

    def grasp_yaw(self, i: int) -> float:
        """Fingers closing across handle i's bar (the bar runs along the pot's x axis), of the two
        such yaws the one nearer the hand's."""
        arm = self.arms[i]
        now = arm.eef_yaw()
        return now + wrap(body_yaw(self.body_mat(self.pot_id)) - now, math.pi)

    def _act(self):
        targets = [self.grasp_point(i) for i in (0, 1)]
        yaws = [self.grasp_yaw(i) for i in (0, 1)]
        arms = self.arms
        if self.phase == "approach":
            above = [t + [0.0, 0.0, self.approach_height] for t in targets]
            ready = all(np.linalg.norm(a.eef_pos()[:2] - p[:2]) < 0.01 and a.yaw_error(y) < self.yaw_tol
                        for a, p, y in zip(arms, above, yaws))
            if ready or self.phase_steps > 80:
                self.goto("descend")
            else:
                return np.concatenate([a.servo(p, y, OPEN) for a, p, y in zip(arms, above, yaws)])
        if self.phase == "descend":
            errs = [t - a.eef_pos() for a, t in zip(arms, targets)]
            if all(np.linalg.norm(e[:2]) < self.xy_tol and abs(e[2]) < self.z_tol for e in errs) \
                    or self.phase_steps > 60:
                self.goto("grasp")
                self._held = [(t.copy(), y) for t, y in zip(targets, yaws)]
            else:
                return np.concatenate([a.servo(t, y, OPEN, max_pos=0.6, xy_first=0.004)
                                       for a, t, y in zip(arms, targets, yaws)])
        if self.phase == "grasp":
            if self.phase_steps >= self.grasp_steps:
                self.goto("lift")
            else:
                return np.concatenate([a.servo(t, y, CLOSE, max_pos=0.3) for a, (t, y) in zip(arms, self._held)])
        rise = self.lift_height if self.phase == "idle" else min(self.lift_height, self.lift_rate * (self.phase_steps + 1))
        if self.phase == "lift" and rise >= self.lift_height:
            self.goto("idle")
        return np.concatenate([a.servo(t + [0.0, 0.0, rise], y, CLOSE) for a, (t, y) in zip(arms, self._held)])


class ThreadingPolicy(ScriptedPolicy, _PickMixin):
    """MimicGen's Threading: grasp the needle by its handle, turn it level with its tip
    towards the ring (world -y), line it up with the tripod's ring and push it through.

    The needle (a 1 cm square shaft, 12 cm long, with a 4 cm cube handle at one end) lies
    on the table; the ring's 16 mm square hole faces along world y. The gripper points down
    onto the handle, its grip site 4 mm above the handle's centre (lower, the Jaco's curling
    fingers press on the table). The Jaco closes along the needle's axis: its thumb on the
    handle's end face, its two fingers on the front face either side of the shaft, which
    keeps the handle from sliding sideways in the hand (closed across the axis, where it ends
    up in the hand is decided by rounding). The Panda's parallel fingers close across the
    axis.

    The grasp leaves the needle tilted and off-centre in the hand, so from the lift on the
    policy servos the *needle*, not the gripper: the gripper's rotation turns the needle's
    frame onto the world's (axis along +y, level) and its translation moves the needle's
    centre to the goal, closed loop on the needle's sim pose, wherever it sits in the hand.
    It carries the needle to just in front of the ring, then advances along the ring's axis
    only while the point of the needle's axis in the ring's plane is within 0.5 mm of the
    ring's centre, with lower gains (the needle sits 8 cm from the grip site, and at the
    carry gains the two loops oscillate), until the needle's centre is at the ring's centre,
    and holds it there. The tripod is a free body: a needle that hits the ring shifts it.

    For the Panda only the needle's axis is servoed, its roll about its own axis left free
    (levelling the roll too runs its wrist into its joint-5 limit; the square needle clears
    the ring at a small roll). The Jaco's three-finger grip needs the roll held as well:
    left free, the hand rolls about the needle and drops it. Measured: docs/tasks.md.
    """

    task = "Threading_D0"
    approach_height = 0.08
    #: the Jaco's gripper action moves its fingers' targets by 0.005 per control call: 10
    #: steps leave them half closed, 25 close them (docs/tasks.md, Square_D0 with the Jaco)
    grasp_steps = 30
    grasp_dz = 0.004       # grip site above the handle's centre (m)
    carry_z = 1.05         # needle centre height while lifting (the ring is at ~0.984)
    pre_insert = 0.075     # needle centre this far (+y) from the ring before pushing in (tip 1.5 cm)
    half_length = 0.06     # the needle's shaft: its centre to its tip
    insert_step = 0.002    # m per step along the ring's axis while lined up
    insert_tol = 0.0005    # lateral error (m) of the needle at the ring's plane to advance
    insert_depth = 0.0     # final needle centre relative to the ring's centre along y
    insert_kp_pos = 5.0
    insert_kp_rot = 1.0
    #: gripper yaw minus the needle's yaw at the grasp: 0 closes along the needle's axis (the
    #: Jaco's thumb on the handle's end face, its two fingers either side of the shaft on the
    #: front face), pi/2 across it
    grasp_yaw_offset = 0.0
    grasp_yaw_offset_for = {"PandaGripper": math.pi / 2}
    #: grippers for which the needle's roll about its own axis is left free (see the class doc)
    free_roll_grippers = ("PandaGripper",)

    def reset(self) -> None:
        super().reset()
        m = self.sim.model
        self.needle_gid = m.geom_name2id(self.env.needle.name + "_needle")
        self.handle_gid = m.geom_name2id(self.env.needle.name + "_handle")
        self.ring_gids = [m.geom_name2id(f"{self.env.tripod.name}_ring_{i}")
                          for i in range(self.env.tripod.num_ring_geoms)]
        gripper = type(self.robot.gripper).__name__
        self.free_roll = gripper in self.free_roll_grippers
        self.grasp_yaw_offset = self.grasp_yaw_offset_for.get(gripper, type(self).grasp_yaw_offset)
        self._yaw = None

    def needle(self):
        """The needle shaft's centre and orientation (its local y: from the tip to the handle)."""
        d = self.sim.data
        return np.array(d.geom_xpos[self.needle_gid]), np.array(d.geom_xmat[self.needle_gid]).reshape(3, 3)

    def ring(self) -> np.ndarray:
        """The ring's centre (the mean of its geoms, as the task's success check computes it)."""
        return np.mean([self.sim.data.geom_xpos[g] for g in self.ring_gids], axis=0)

    def holding(self) -> bool:
        """The handle is still in the hand (within 5 cm of the grip site: robosuite's
        ``_check_grasp`` flickers on the Jaco's three-finger grip)."""
        handle = self.sim.data.geom_xpos[self.handle_gid]
        return float(np.linalg.norm(handle - self.eef_pos())) < 0.05

    def servo_needle(self, goal, gripper: float, *, kp_pos: float | None = None,
                     kp_rot: float | None = None) -> np.ndarray:
        """Action moving the needle's centre towards ``goal`` and its frame onto the world's
        (axis along +y, tip towards -y, level; its roll free for :attr:`free_roll_grippers`)."""
        p, R = self.needle()
        dpos = (self.kp_pos if kp_pos is None else kp_pos) * (np.asarray(goal, dtype=float) - p) / POS_SCALE
        norm = np.linalg.norm(dpos)
        if norm > self.max_pos_action:
            dpos *= self.max_pos_action / norm
        if self.free_roll:  # the shortest rotation of the needle's axis onto +y
            c = np.cross(R[:, 1], [0.0, 1.0, 0.0])
            sn = float(np.linalg.norm(c))
            rot_err = c / sn * math.atan2(sn, float(R[1, 1])) if sn > 1e-9 else np.zeros(3)
        else:  # the rotation of the needle's frame onto the world's
            rot_err = axis_angle(R.T)
        drot = np.clip((self.kp_rot if kp_rot is None else kp_rot) * rot_err / ROT_SCALE,
                       -self.max_rot_action, self.max_rot_action)
        action = np.concatenate([dpos, drot, [gripper]])
        if self.noise > 0 and self.rng is not None:
            action[:6] += self.rng.normal(scale=self.noise, size=6)
        action[:6] = np.clip(action[:6], -1.0, 1.0)
        return action

    def _act(self):
        p, R = self.needle()
        ring = self.ring()
        self.check_regrasp(("lift", "carry", "insert"))
        if self.phase == "reopen":
            self._yaw = None
        action = self.reopen_action()
        if action is not None:
            return action
        if self.phase in ("approach", "descend", "grasp"):
            if self._yaw is None:  # chosen once per grasp (see grasp_yaw_offset); across the axis,
                # of the two yaws the one with the smaller turn to the end (needle onto +y)
                self._yaw = wrap(body_yaw(R) + self.grasp_yaw_offset)
            if self.phase != "grasp":
                self._grasp = np.array(self.sim.data.geom_xpos[self.handle_gid]) + [0.0, 0.0, self.grasp_dz]
            action = self.pick_phases(self._grasp, self._yaw)
            if action is not None:
                return action
        if self.phase == "lift":
            if p[2] > self.carry_z - 0.02 or self.phase_steps > 60:
                self.goto("carry")
            else:
                return self.servo_needle([p[0], p[1], self.carry_z], CLOSE)
        if self.phase == "carry":
            goal = ring + [0.0, self.pre_insert, 0.0]
            if np.linalg.norm(p[:2] - goal[:2]) > 0.02:  # stay at the carry height until over it
                goal[2] = max(goal[2], p[2])
            lined_up = (np.linalg.norm(goal - p) < 0.0015
                        and math.acos(float(np.clip(R[1, 1], -1.0, 1.0))) < 0.02)
            if lined_up or self.phase_steps > 150:
                self.goto("insert")
                self._insert_y = p[1]
            else:
                return self.servo_needle(goal, CLOSE)
        if self.phase == "insert":
            # line up the point of the needle's axis in the ring's plane (the tip until it has
            # entered) with the ring's centre; advance along the ring's axis while lined up
            s = float(np.clip((ring[1] - p[1]) / R[1, 1], -self.half_length, self.half_length))
            lateral = (ring - (p + R[:, 1] * s))[[0, 2]]
            if float(np.linalg.norm(lateral)) < self.insert_tol:
                self._insert_y = max(ring[1] + self.insert_depth, self._insert_y - self.insert_step)
            goal = np.array([p[0] + lateral[0], self._insert_y, p[2] + lateral[1]])
            return self.servo_needle(goal, CLOSE, kp_pos=self.insert_kp_pos, kp_rot=self.insert_kp_rot)
        return self.servo_needle(p, CLOSE)


POLICIES = {
    "TwoArmLift": TwoArmLiftPolicy,
    "PickPlaceCan": PickPlaceCanPolicy,
    "PickPlace": PickPlacePolicy,
    "PickPlace_D0": PickPlacePolicy,  # PickPlace with the objects' yaws in [0, 90 deg]
    "Door": DoorHandlePolicy,
    "Lift": LiftPolicy,
    "Stack": StackPolicy,
    "NutAssemblySquare": NutAssemblySquarePolicy,
    "StackThree_D0": StackThreePolicy,
    "StackThree_D1": StackThreePolicy,
    "Stack_D0": StackPolicy,
    "Stack_D1": StackPolicy,
    "Square_D0": NutAssemblySquarePolicy,
    "Square_D1": NutAssemblySquarePolicy,
    "Square_D2": NutAssemblySquarePolicy,
    "NutAssembly_D0": NutAssemblyPolicy,
    "NutAssemblyRound": NutAssemblyRoundPolicy,
    "Threading_D0": ThreadingPolicy,
}


def make_policy(task: str, env, **kwargs) -> ScriptedPolicy:
    """The scripted policy for ``task`` bound to ``env`` (call ``.reset()`` after env.reset)."""
    try:
        cls = POLICIES[task]
    except KeyError:
        from mirrorgen.errors import UsageError
        raise UsageError(f"no scripted policy for task {task!r}",
                         hint=f"scripted tasks: {', '.join(sorted(POLICIES))}") from None
    return cls(env, **kwargs)
