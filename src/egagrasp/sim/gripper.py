"""A floating parallel-jaw gripper standing in for the Robotiq 2F-140, and the grasp trial.

pybullet_data has no Robotiq model, and its Franka Panda hand opens only 0.08 m, so the
stand-in is built from boxes with ``createMultiBody``: a palm and two prismatic fingers,
opening 0–0.14 m like the 2F-140, 60 mm long fingers with 24 mm wide pads, closing with a
bounded force (default 40 N per finger; the 2F-140 grips with 10–125 N); the dimensions are
:mod:`egagrasp.grasp.gripper`'s, shared with the planners' finger check.  It floats: a fixed
constraint drives its base (no arm, so no reachability or arm collisions are simulated).

Gripper frame (as :mod:`egagrasp.camera`): origin = TCP, between the finger pads 15 mm above
the fingertips; x = closing direction, z = approach (palm → fingertips), y = z × x.  The body's
base frame *is* its centre-of-mass frame, placed at the TCP, so pybullet's base pose (a CoM
pose) is the TCP pose.

Trial (:func:`execute_grasp`): open to the planned width + margin → pre-grasp 10 cm back along
the approach (in collision → ``collision_on_approach``) → straight guarded approach in 5 mm
steps until the TCP is ``grasp_depth`` beyond the observed surface, stopping at the first
contact (a contact before the fingertips are ``min_tip_depth`` below the observed surface →
``collision_on_approach``; later, e.g. a finger on the object's support, the gripper closes
where it stopped) → close with bounded force (nothing between both fingers → ``missed``) → lift 20 cm (nothing
held → ``missed``) → carry over the bin → open.  Success = an
object ends inside the bin; one that was lifted but is not in the bin → ``slipped``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from egagrasp.camera import GraspPose
from egagrasp.grasp.gripper import (  # the dimensions the planners' finger check assumes
    FINGER_LENGTH,
    FINGER_THICKNESS,
    GRASP_DEPTH,
    MAX_OPENING,
    OPEN_MARGIN,
    PAD_WIDTH,
    PALM,
    TCP_ABOVE_TIPS,
)

from .world import TABLE_Z, World, matrix_to_quat

PARK = (3.0, 3.0, 1.0)

REASONS = ("success", "no_grasp", "collision_on_approach", "missed", "slipped")


@dataclass
class GripperParams:
    """Trial parameters (SI units)."""

    force: float = 40.0  # N per finger
    close_speed: float = 0.1  # m/s per finger
    close_time: float = 0.35  # s
    margin: float = 2 * OPEN_MARGIN  # m added to the planned width (1 cm each side)
    min_opening: float = 0.03  # m
    grasp_depth: float = GRASP_DEPTH  # m the TCP goes beyond the observed surface
    min_tip_depth: float = 0.015  # m of finger below the surface for a stopped approach
    table_clearance: float = 0.003  # m the fingertips keep above the table
    pregrasp: float = 0.10  # m
    approach_step: float = 0.005  # m
    lift: float = 0.20  # m
    lift_speed: float = 0.5  # m/s
    carry_speed: float = 1.0  # m/s
    carry_height: float = 0.30  # m (world z)
    constraint_force: float = 500.0  # N


@dataclass
class TrialResult:
    """Outcome of one grasp trial (``reason`` ∈ :data:`REASONS`)."""

    success: bool
    reason: str
    picked: list[str] = field(default_factory=list)
    held: list[str] = field(default_factory=list)
    opening: float = 0.0
    sim_time: float = 0.0
    T_world_tcp: list | None = None

    def to_dict(self) -> dict:
        return {"success": self.success, "reason": self.reason, "picked": self.picked,
                "held": self.held, "opening": self.opening, "sim_time": self.sim_time,
                "T_world_tcp": self.T_world_tcp}


class Gripper:
    """The floating two-finger gripper in a :class:`World` (parked out of view when idle)."""

    def __init__(self, world: World, params: GripperParams | None = None) -> None:
        self.world = world
        self.params = params or GripperParams()
        self._target = (list(PARK), (0.0, 0.0, 0.0, 1.0))  # constraint target
        self._motor = (0.0, self.params.force)  # finger velocity command, force
        self._build()
        # rebuilt with the world (same body id), constraint target and finger command kept
        world.on_restore(self._build, self._get_commands, self._set_commands)

    def _get_commands(self) -> tuple:
        return self._target, self._motor

    def _set_commands(self, value: tuple) -> None:
        (pos, orn), (velocity, force) = value
        self._target, self._motor = (list(pos), tuple(orn)), (velocity, force)
        p, pb = self.world.p, self.world.pb
        p.changeConstraint(self.constraint, list(pos), list(orn),
                           maxForce=self.params.constraint_force)
        for j in self.fingers:
            p.setJointMotorControl2(self.body, j, pb.VELOCITY_CONTROL, targetVelocity=velocity,
                                    force=force)

    def _command_fingers(self, velocity: float, force: float) -> None:
        p, pb = self.world.p, self.world.pb
        self._motor = (float(velocity), float(force))
        for j in self.fingers:
            p.setJointMotorControl2(self.body, j, pb.VELOCITY_CONTROL, targetVelocity=velocity,
                                    force=force)

    def _drive(self, pos, orn) -> None:
        self._target = (list(pos), tuple(orn))
        self.world.p.changeConstraint(self.constraint, list(pos), list(orn),
                                      maxForce=self.params.constraint_force)

    def _build(self) -> None:
        world = self.world
        p, pb = world.p, world.pb
        palm_z = TCP_ABOVE_TIPS - FINGER_LENGTH - PALM[2]  # palm centre (gripper z)
        palm_col = p.createCollisionShape(pb.GEOM_BOX, halfExtents=list(PALM),
                                          collisionFramePosition=[0, 0, palm_z])
        palm_vis = p.createVisualShape(pb.GEOM_BOX, halfExtents=list(PALM),
                                       visualFramePosition=[0, 0, palm_z],
                                       rgbaColor=[0.2, 0.2, 0.2, 1]) if world.visuals else -1
        half = [FINGER_THICKNESS / 2, PAD_WIDTH / 2, FINGER_LENGTH / 2]
        fz = TCP_ABOVE_TIPS - FINGER_LENGTH / 2
        cols, viss = [], []
        for sign in (-1.0, 1.0):  # the finger link frame sits on the pad's inner face
            off = [sign * FINGER_THICKNESS / 2, 0, 0]
            cols.append(p.createCollisionShape(pb.GEOM_BOX, halfExtents=half,
                                               collisionFramePosition=off))
            viss.append(p.createVisualShape(pb.GEOM_BOX, halfExtents=half,
                                            visualFramePosition=off,
                                            rgbaColor=[0.6, 0.6, 0.65, 1])
                        if world.visuals else -1)
        self.body = p.createMultiBody(
            baseMass=0.5, baseCollisionShapeIndex=palm_col, baseVisualShapeIndex=palm_vis,
            basePosition=list(PARK), baseInertialFramePosition=[0, 0, 0],
            linkMasses=[0.05, 0.05], linkCollisionShapeIndices=cols,
            linkVisualShapeIndices=viss, linkPositions=[[0, 0, fz], [0, 0, fz]],
            linkOrientations=[[0, 0, 0, 1]] * 2, linkInertialFramePositions=[[0, 0, 0]] * 2,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2, linkParentIndices=[0, 0],
            linkJointTypes=[pb.JOINT_PRISMATIC] * 2,
            linkJointAxis=[[-1, 0, 0], [1, 0, 0]])
        self.fingers = (0, 1)
        for j in self.fingers:
            p.changeDynamics(self.body, j, lateralFriction=1.0, spinningFriction=1e-3,
                             jointLowerLimit=0.0, jointUpperLimit=MAX_OPENING / 2)
        p.setCollisionFilterPair(self.body, self.body, 0, 1, 0)
        p.changeDynamics(self.body, -1, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING)
        self.constraint = p.createConstraint(self.body, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0],
                                             [0, 0, 0], list(PARK))
        self.park()

    # ------------------------------------------------------------------ low level
    def _set_fingers(self, half: float) -> None:
        for j in self.fingers:
            self.world.p.resetJointState(self.body, j, half, 0.0)
        self._command_fingers(0.0, self.params.force)

    def teleport(self, T_world_tcp: np.ndarray) -> None:
        """Put the gripper at a pose instantly (no physics), constraint following."""
        pos, orn = list(T_world_tcp[:3, 3]), matrix_to_quat(T_world_tcp[:3, :3])
        p = self.world.p
        p.resetBasePositionAndOrientation(self.body, pos, orn)
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        self._drive(pos, orn)

    def park(self) -> None:
        """Out of view (behind the camera), fingers open."""
        T = np.eye(4)
        T[:3, 3] = PARK
        self.teleport(T)
        self._set_fingers(MAX_OPENING / 2)

    def pose(self) -> np.ndarray:
        return self.world.pose(self.body)

    def opening(self) -> float:
        return float(sum(self.world.p.getJointState(self.body, j)[0] for j in self.fingers))

    def in_contact(self) -> bool:
        """Any contact of the gripper with another body (after collision detection)."""
        p = self.world.p
        p.performCollisionDetection()
        return any(c[2] != self.body and c[8] < 5e-4
                   for c in p.getContactPoints(bodyA=self.body))

    def between_fingers(self) -> set[int]:
        """Bodies touched by both fingers."""
        p = self.world.p
        touch = [{c[2] for c in p.getContactPoints(bodyA=self.body, linkIndexA=j)
                  if c[2] != self.body} for j in self.fingers]
        return touch[0] & touch[1]

    def _move(self, T_goal: np.ndarray, speed: float) -> None:
        """Drive the constraint along a straight line to ``T_goal`` (orientation kept)."""
        start = self.pose()[:3, 3]
        goal = T_goal[:3, 3]
        dist = float(np.linalg.norm(goal - start))
        self._drive_line(start, T_goal, max(int(np.ceil(dist / speed / self.world.time_step)),
                                            1))
        self.world.step(12)

    def _drive_line(self, start: np.ndarray, T_goal: np.ndarray, n: int) -> None:
        """``n`` physics steps driving the constraint from ``start`` to ``T_goal``'s
        position in a straight line (its orientation at once)."""
        goal = T_goal[:3, 3]
        orn = matrix_to_quat(T_goal[:3, :3])
        for i in range(1, n + 1):
            self._drive(start + (goal - start) * (i / n), orn)
            self.world.step(1)

    def servo(self, T_goal: np.ndarray, dt: float) -> None:
        """One streamed setpoint: drive towards ``T_goal`` in a straight line for ``dt``
        seconds of physics (no settling after it: the next setpoint follows)."""
        self._drive_line(self.pose()[:3, 3], T_goal,
                         max(int(round(dt / self.world.time_step)), 1))

    def _close(self) -> None:
        p, prm = self.world.p, self.params
        self._command_fingers(-prm.close_speed, prm.force)
        steps = int(prm.close_time / self.world.time_step)
        for i in range(0, steps, 6):
            self.world.step(6)
            if i > 24 and all(abs(p.getJointState(self.body, j)[1]) < 1e-3
                              for j in self.fingers):
                break

    def _open(self) -> None:
        prm = self.params
        self._command_fingers(prm.close_speed * 2, prm.force)
        self.world.step(int(0.25 / self.world.time_step))


    # public names of the motions (the hardware layer's simulated robot drives these)
    def move_to(self, T_world_tcp: np.ndarray, speed: float) -> None:
        """Straight-line motion of the TCP to ``T_world_tcp`` at ``speed`` m/s (physics)."""
        self._move(T_world_tcp, speed)

    def set_opening(self, width_m: float) -> None:
        """Set the finger opening instantly (no physics) and hold it."""
        self._set_fingers(float(np.clip(width_m, 0.0, MAX_OPENING)) / 2)

    def close_fingers(self) -> float:
        """Close with the bounded force until the fingers stop; returns the opening (m)."""
        self._close()
        return self.opening()

    def open_fingers(self) -> None:
        """Open the fingers (physics, 0.25 s)."""
        self._open()


def tcp_target(pose: GraspPose, opening: float, params: GripperParams) -> np.ndarray:
    """``T_world_tcp`` of the grasp: ``grasp_depth`` beyond the observed surface along the
    approach, pulled back so the lowest fingertip stays ``table_clearance`` above the table."""
    R = pose.R_base_gripper
    p = pose.p_base + R[:, 2] * params.grasp_depth
    # the fingertips' outer corners in the gripper frame
    corners = np.array([[sx * (opening / 2 + FINGER_THICKNESS), sy * PAD_WIDTH / 2,
                         TCP_ABOVE_TIPS] for sx in (-1, 1) for sy in (-1, 1)])
    lowest = float((p + corners @ R.T)[:, 2].min())
    floor = TABLE_Z + params.table_clearance
    if lowest < floor:
        az = R[2, 2]  # world z of the approach axis (< 0 when approaching from above)
        if az < -1e-6:
            p = p + R[:, 2] * ((floor - lowest) / az)
        else:
            p = p + np.array([0.0, 0.0, floor - lowest])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _approach(gripper: Gripper, pose: GraspPose, opening: float, T_grasp: np.ndarray) -> bool:
    """The trial's straight guarded approach (kinematic: teleports and contact checks, no
    physics step), fingers open at ``opening``; False = a collision on the way (the trial
    ends there), True = the gripper stands where the approach stopped."""
    prm = gripper.params
    approach = T_grasp[:3, 2]
    gripper._set_fingers(opening / 2)
    n = max(int(np.ceil(prm.pregrasp / prm.approach_step)), 1)
    last = None
    for i in range(n + 1):
        T = T_grasp.copy()
        T[:3, 3] = T_grasp[:3, 3] - approach * prm.pregrasp * (1 - i / n)
        gripper.teleport(T)
        if gripper.in_contact():
            # stopped by a contact: fine when the fingertips already reach far enough below
            # the observed surface (resting on what supports the object), else a collision
            # (a finger or the palm on the object or a neighbour)
            tips = (0.0 if last is None else float((last[:3, 3] - pose.p_base) @ approach)
                    + TCP_ABOVE_TIPS)
            if last is None or tips < prm.min_tip_depth:
                return False
            gripper.teleport(last)
            return True
        last = T
    return True


def approach_clear(world: World, gripper: Gripper, pose: GraspPose | None) -> bool:
    """Would :func:`execute_grasp` get past its approach (no ``collision_on_approach``)?

    The trial's own approach code, run without a physics step, so it needs no restored
    state between candidates: ``sim generate`` asks it of every candidate in the settled
    scene and simulates only those that pass (a False here is exactly the trial's
    ``collision_on_approach``; measured in ``egagrasp bench generate``).  The gripper is
    parked again."""
    if pose is None:
        return False
    prm = gripper.params
    opening = float(np.clip(pose.width_m + prm.margin, prm.min_opening, MAX_OPENING))
    try:
        return _approach(gripper, pose, opening, tcp_target(pose, opening, prm))
    finally:
        gripper.park()


def execute_grasp(world: World, gripper: Gripper, pose: GraspPose | None,
                  objects=None) -> TrialResult:
    """Run one grasp trial (module doc) and return its outcome; the gripper is parked again.

    ``objects``: the bodies that count (default: every object of the world).
    """
    prm = gripper.params
    t0 = world.sim_time
    names = dict(world.objects)
    objects = list(names) if objects is None else list(objects)
    if pose is None:
        return TrialResult(False, "no_grasp")
    opening = float(np.clip(pose.width_m + prm.margin, prm.min_opening, MAX_OPENING))
    T_grasp = tcp_target(pose, opening, prm)
    result = TrialResult(False, "missed", opening=opening, T_world_tcp=T_grasp.tolist())
    try:
        if not _approach(gripper, pose, opening, T_grasp):
            result.reason = "collision_on_approach"
            return result
        gripper._close()
        if gripper.opening() < 1e-3 or not gripper.between_fingers():
            result.reason = "missed"
            return result
        T_up = gripper.pose()
        T_up[:3, 3] += np.array([0.0, 0.0, prm.lift])
        gripper._move(T_up, prm.lift_speed)
        held = [b for b in gripper.between_fingers() if b in objects]
        result.held = [names[b] for b in held]
        if not held:
            result.reason = "missed"
            return result
        T_carry = T_up.copy()
        T_carry[:3, 3] = [T_up[0, 3], T_up[1, 3], prm.carry_height]
        gripper._move(T_carry, prm.carry_speed)
        T_bin = T_carry.copy()
        T_bin[:3, 3] = [world.bin.centre[0], world.bin.centre[1], prm.carry_height]
        gripper._move(T_bin, prm.carry_speed)
        gripper._open()
        world.step(int(0.2 / world.time_step))
        picked = [names[b] for b in objects if world.bin.contains(world.position(b))]
        result.picked = picked
        result.success = bool(picked)
        result.reason = "success" if picked else "slipped"
        return result
    finally:
        gripper.park()
        result.sim_time = world.sim_time - t0


def gripper_pose(T_world_tcp: np.ndarray) -> tuple[np.ndarray, tuple]:
    """(position, quaternion) of a 4×4 TCP pose (convenience for drawing/debugging)."""
    return T_world_tcp[:3, 3].copy(), matrix_to_quat(T_world_tcp[:3, :3])


def attempt_grasp(world: World, gripper: Gripper, grasp, depth, intrinsics,
                  T_world_camera, approach: str = "vertical", objects=None
                  ) -> tuple[TrialResult, GraspPose | None]:
    """Image grasp (5,) in pixels + a depth map → 3-D pose (``egagrasp.camera.grasp_to_pose``)
    → :func:`execute_grasp`.  No grasp, or no valid depth at its pixel → ``no_grasp``."""
    from egagrasp.camera import NoDepthError, grasp_to_pose

    if grasp is None:
        return TrialResult(False, "no_grasp"), None
    try:
        pose = grasp_to_pose(grasp, depth, intrinsics, T_world_camera, approach=approach)
    except NoDepthError:
        return TrialResult(False, "no_grasp"), None
    return execute_grasp(world, gripper, pose, objects), pose


__all__ = ["Gripper", "GripperParams", "TrialResult", "approach_clear", "execute_grasp",
           "attempt_grasp",
           "tcp_target", "gripper_pose", "REASONS", "MAX_OPENING", "PAD_WIDTH"]
