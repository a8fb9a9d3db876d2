"""The simulated work cell behind the Camera and Robot protocols (``run --camera sim --robot
sim``), wrapping :mod:`egagrasp.sim` (pybullet: table, bin, seeded scenes, a stereo-like
RGB-D camera and a floating parallel-jaw gripper standing in for the Robotiq 2F-140).

The base frame is the simulator's world frame (z up, table top at z = 0); the camera's pose
is known exactly, so :attr:`SimCell.T_base_camera` plays the hand-eye calibration.  The
robot's *home* pose stands for "arm out of the camera's view": commanding it parks the
floating gripper away from the table.  Motions are checked against the same
:class:`~egagrasp.hardware.robot.SafetyLimits` as on hardware; the gripper follows straight
lines at the commanded speed with physics (it pushes what it hits).  Success = an object ends
in the bin; objects in the bin are removed before the next frame, and a new scene is built
when the table is empty.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from egagrasp.camera import CameraIntrinsics

from .protocols import Frame, make_frame
from .robot import GuardedRobot, SafetyLimits, top_down

__all__ = ["SimCell", "SimulatedCamera", "SimulatedRobot", "sim_limits"]


def sim_limits() -> SafetyLimits:
    """Limits of the simulated cell: the table and the bin, TCP ≥ 18 mm above the table (the
    stand-in gripper's TCP is 15 mm above its fingertips)."""
    return SafetyLimits(workspace_min=(-0.35, -0.35, 0.0), workspace_max=(0.65, 0.35, 0.7),
                        table_z=0.0, floor_margin_m=0.018, max_speed=1.0, max_acceleration=3.0,
                        max_joint_speed=1.0, max_joint_acceleration=3.0, max_width_m=0.14)


class SimCell:
    """World + scene + camera + gripper of one simulated cell.

    Args:
        layout: ``isolated`` | ``nonclutter`` | ``clutter`` (see :mod:`egagrasp.sim.scenes`).
        seed, index: scene seeds (scene ``index`` of run ``seed``; the next scene is index+1).
        split: object split (``test`` objects by default: unseen in training).
        intrinsics: camera intrinsics (default: the simulator's 224² camera).
        tilt_deg: camera tilt from straight down.
        distance_m: the camera's distance from the table centre (default 0.8 m).
        n_objects: objects per scene (default: the layout's, 1 / 4 / 5).
        materials: object materials to draw from (``opaque``, ``transparent``, ``specular``).
        kinds: object kinds scenes draw from (:data:`egagrasp.sim.scenes.KINDS`, the
            everyday ones of :mod:`egagrasp.sim.objects`); default the simulator's default.
        fresh_scenes: every frame shows a new scene (independent trials, for measuring a
            success rate with an interval), instead of clearing the table first.
        push_m: (low, high) m, or None: at the start of each approach the object nearest
            the chosen grasp slides a distance drawn from this range in a random horizontal
            direction (:func:`egagrasp.sim.closed_loop.push_object`; ``run --push 3-5``),
            what the closed-loop approach is measured against (issue 26).  The draws have
            their own generator, seeded from ``seed``: the same pushes with and without the
            closed loop.
    """

    def __init__(self, layout: str = "clutter", seed: int = 0, index: int = 0,
                 split: str = "test", intrinsics: CameraIntrinsics | None = None,
                 tilt_deg: float = 0.0, materials: tuple[str, ...] = ("opaque",),
                 kinds: tuple[str, ...] | None = None, fresh_scenes: bool = False,
                 distance_m: float = 0.8, n_objects: int | None = None,
                 push_m: tuple[float, float] | None = None) -> None:
        from egagrasp.sim.camera import SimCamera, check_distance, default_pose
        from egagrasp.sim.gripper import GripperParams
        from egagrasp.sim.world import World

        distance = check_distance(distance_m, "--sim-distance")  # before a World exists
        self.layout, self.seed, self.index, self.split = layout, int(seed), int(index), split
        self.materials = tuple(materials)
        self.kinds = None if kinds is None else tuple(kinds)
        self.fresh_scenes = bool(fresh_scenes)
        self.n_objects = None if n_objects is None else int(n_objects)
        self._frames = 0
        #: the simulated robot's gripper is in view (an approach is going on): frames read
        #: then keep the scene (:class:`SimulatedCamera`)
        self.arm_in_view = False
        self.world = World()
        self.camera = SimCamera(intrinsics, default_pose(distance, tilt_deg))
        self.gripper_params = GripperParams()
        self.gripper: Any = None
        self.scene: Any = None
        self.rng = np.random.default_rng(seed)
        if push_m is not None:
            lo, hi = (float(v) for v in push_m)
            if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi <= 0.3):
                raise ValueError(f"push_m must be (low, high) with 0 ≤ low ≤ high ≤ 0.3 m, got "
                                 f"{push_m!r}")
            push_m = (lo, hi)
        self.push_m = push_m
        #: the pushes' own draws (not the camera's generator): the same pushes whatever
        #: else draws
        self.push_rng = np.random.default_rng([int(seed), 26])
        self.new_scene()

    @property
    def T_base_camera(self) -> np.ndarray:
        return self.camera.T_world_camera.copy()

    @property
    def place_pose(self) -> np.ndarray:
        """TCP pose 0.3 m above the bin centre, pointing down."""
        cx, cy = self.world.bin.centre
        return top_down(cx, cy, 0.30)

    def new_scene(self) -> None:
        from egagrasp.sim.gripper import Gripper
        from egagrasp.sim.scenes import build_scene, plan_scene

        extra = {} if self.kinds is None else {"kinds": self.kinds}
        plan = plan_scene(self.index, self.seed, self.layout, self.split, self.n_objects,
                          materials=self.materials, **extra)
        self.scene = build_scene(self.world, plan)
        # World.reset removes every body: the gripper is rebuilt with each scene
        self.gripper = Gripper(self.world, self.gripper_params)
        self.index += 1

    def objects_on_table(self) -> list[int]:
        return [b for b in self.scene.bodies if b in self.world.objects
                and not self.world.bin.contains(self.world.position(b))]

    def clear_bin(self) -> list[str]:
        """Remove objects that are in the bin; returns their names."""
        done = []
        for b in list(self.scene.bodies):
            if b in self.world.objects and self.world.bin.contains(self.world.position(b)):
                done.append(self.world.objects[b])
                self.world.remove(b)
                self.scene.bodies.remove(b)
        return done

    @property
    def approach_start_pose(self) -> np.ndarray:
        """Where the simulated arm enters the camera's view for a closed-loop approach: TCP
        0.3 m to the side of the table centre (towards the bin) and 0.4 m up, pointing
        down — outside the default camera's view, as a real arm reaching in from its base
        (the simulator's benchmark starts its transit 0.30 m to the side too)."""
        return top_down(0.30, 0.0, 0.40)

    def push_near(self, xy: np.ndarray) -> dict[str, Any] | None:
        """With ``push_m``: push the object on the table nearest ``xy`` (m, base = world);
        returns what was done (:func:`egagrasp.sim.closed_loop.push_object`), else None."""
        if self.push_m is None:
            return None
        from egagrasp.sim.closed_loop import push_object

        return push_object(self.world, self.objects_on_table(), np.asarray(xy, float),
                           self.push_rng, self.push_m)

    def close(self) -> None:
        self.world.close()


class SimulatedCamera:
    """The cell's RGB-D camera as a :class:`~egagrasp.hardware.protocols.Camera`."""

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.cell.camera.intrinsics

    def read(self) -> Frame:
        cell = self.cell
        if not cell.arm_in_view:  # a new attempt's frame (not one of an approach)
            cell.clear_bin()
            if not cell.objects_on_table() or (cell.fresh_scenes and cell._frames):
                cell.new_scene()
            cell._frames += 1
        materials = {b: cell.scene.materials.get(b, "opaque") for b in cell.scene.bodies}
        f = cell.camera.capture(cell.world, materials, cell.rng)
        return make_frame(f.rgb, f.depth, f.intrinsics, timestamp=cell.world.sim_time,
                          source=f"sim scene {cell.scene.plan.name}",
                          objects=[cell.world.objects[b] for b in cell.scene.bodies])

    def close(self) -> None:
        pass


class SimulatedRobot(GuardedRobot):
    """The cell's floating gripper as a robot (module doc).

    Args:
        cell: the :class:`SimCell`.
        limits: default :func:`sim_limits`.
        home: the "out of view" pose (default 0.5 m above the table centre).
        speed, acceleration, joint_speed, joint_acceleration: motion defaults (joint moves
            are straight lines too: there is no arm).
    """

    def __init__(self, cell: SimCell, limits: SafetyLimits | None = None,
                 home: np.ndarray | None = None, speed: float = 0.5, acceleration: float = 2.0,
                 joint_speed: float = 0.8, joint_acceleration: float = 2.0) -> None:
        super().__init__(limits or sim_limits(), speed=speed, acceleration=acceleration,
                         joint_speed=joint_speed, joint_acceleration=joint_acceleration)
        self.cell = cell
        self.home = self.limits.check_pose(top_down(0.0, 0.0, 0.5) if home is None else home,
                                           "home pose")
        self._pose = self.home.copy()
        self._parked = True
        self._in_bin_before: set[int] = set()

    @property
    def _parked(self) -> bool:
        return self.__parked

    @_parked.setter
    def _parked(self, value: bool) -> None:
        # the camera frames of an approach (the closed loop's) keep the scene: no new
        # scene, no bin clearing while the gripper is in view
        self.__parked = bool(value)
        self.cell.arm_in_view = not value

    def current_pose(self) -> np.ndarray:
        return self._pose.copy() if self._parked else self.cell.gripper.pose()

    def _move_to(self, T: np.ndarray, speed: float, acceleration: float, linear: bool) -> None:
        g = self.cell.gripper
        if np.allclose(T, self.home, atol=1e-6):
            g.park()  # the arm leaves the camera's view
            self._parked, self._pose = True, T.copy()
            return
        if self._parked:  # coming from out of view: appear at the target (in free space)
            opening = g.opening()
            g.teleport(T)
            g._set_fingers(opening / 2)
            self.cell.world.step(1)
            self._parked = False
            self._in_bin_before = {b for b in self.cell.scene.bodies
                                   if self.cell.world.bin.contains(self.cell.world.position(b))}
            return
        g._move(T, speed)

    # ------------------------------------------------------------------- streaming

    can_servo = True

    def _servo_to(self, T: np.ndarray, dt: float) -> None:
        """The floating gripper driven towards ``T`` in a straight line while the world
        steps ``dt`` seconds (a servo setpoint); from out of view it appears at ``T``
        first, as a move does."""
        if self._parked:
            self._move_to(T, self.speed, self.acceleration, True)  # appear (no physics)
            self.cell.world.step(max(int(round(dt / self.cell.world.time_step)) - 1, 0))
            return
        self.cell.gripper.servo(T, dt)

    def _servo_stop(self) -> None:
        pass  # the floating gripper holds its last setpoint

    def on_approach_start(self, grasp_xy: np.ndarray) -> dict[str, Any] | None:
        """Hook of the loop at the start of each approach: the cell's push
        (:meth:`SimCell.push_near`; None without ``push_m``)."""
        return self.cell.push_near(grasp_xy)

    def _gripper_move(self, width_m: float) -> None:
        g = self.cell.gripper
        if self._parked or not g.between_fingers():
            g._set_fingers(width_m / 2)
        else:
            g._open()

    def _gripper_close(self, width_m: float, force: float | None) -> float | None:
        self.cell.gripper._close()
        return self.cell.gripper.opening()

    def gripper_width(self) -> float | None:
        return None if self._parked else self.cell.gripper.opening()

    def grasp_outcome(self) -> dict[str, Any]:
        """Objects that reached the bin since the gripper came into view."""
        w = self.cell.world
        w.step(int(0.3 / w.time_step))
        now = {b for b in self.cell.scene.bodies if w.bin.contains(w.position(b))}
        picked = sorted(w.objects[b] for b in now - self._in_bin_before)
        return {"success": bool(picked), "picked": picked}
