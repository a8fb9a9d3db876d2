"""Objects that move during the approach, and the closed loop that follows them (issue 26).

GG-CNN's closed-loop controller re-detects while the arm moves and steers towards the grasp
nearest the one it follows, so a grasp still lands on an object that was pushed after the
plan.  The simulator's version of that experiment, one trial:

1. the scene is planned from the fixed camera as in every benchmark trial (the gripper
   parked out of view);
2. **the push**: the object nearest the planned grasp slides ``push_m`` (drawn from a range,
   default 3–5 cm) in a random horizontal direction at the start of the approach and
   settles there (:func:`push_object`; set down at its new place with its orientation, a
   few physics steps to rest);
3. **the transit**: the gripper travels in a straight line from its start above the side of
   the table (:data:`START_OFFSET` from the planned grasp) to the pre-grasp pose above the
   grasp, ``transit_s`` seconds (default 0.5 s);
4. **open loop** executes the grasp planned in 1; **closed loop** re-detects at
   ``rate_hz`` during the transit (10 frames at 20 Hz, 0.5 s), each frame rendered with the
   gripper where it is and its pixels removed from the depth (a robot filters its own body
   from the depth by its known pose: here the simulator's segmentation gives the pixels),
   and follows the new plan's grasp nearest the one it follows (within
   :data:`TRACK_RADIUS_M`, by :func:`egagrasp.plan.nearest_grasp`, the rule the robot's
   closed loop shares; farther, or none: the last one is kept — what happens once the
   gripper itself hides the object from a fixed camera);
5. the grasp followed last is executed by :func:`~.gripper.execute_grasp`, as in every trial.

The re-detection rate actually reachable is the planner's time per frame (``ms_redetect``
in the trial rows: render + plan); the simulated motion takes ``transit_s`` whatever it is.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from egagrasp.plan import TRACK_RADIUS_M, nearest_grasp

from .world import World

__all__ = ["START_OFFSET", "TRACK_RADIUS_M", "Followed", "follow", "push_object"]

#: the gripper's start of the transit, from the planned grasp (m, world): to the side and
#: above, as an arm reaching in from its base
START_OFFSET = np.array([0.30, 0.0, 0.35])

# TRACK_RADIUS_M (how far the grasp followed may jump between two frames, 0.08 m) and the
# rule that follows the nearest grasp within it live in egagrasp.plan, shared with the
# robot's closed loop (egagrasp.pipeline.tracking); imported here under their old name


def push_object(world: World, bodies: list[int], near: np.ndarray, rng: np.random.Generator,
                distance_m: tuple[float, float] = (0.03, 0.05)) -> dict[str, Any]:
    """Slide the body of ``bodies`` nearest ``near`` (world xy) by a distance drawn from
    ``distance_m`` in a random horizontal direction; returns what was done (``body``,
    ``from_xy``/``to_xy``: its centre before and once settled, ``moved_m``: the distance
    between them)."""
    if not bodies:
        return {"body": None, "moved_m": 0.0}
    p = world.p
    xy = np.asarray(near, dtype=np.float64)[:2]
    body = min(bodies, key=lambda b: float(np.linalg.norm(world.position(b)[:2] - xy)))
    before = world.position(body).copy()
    d = float(rng.uniform(*distance_m))
    a = float(rng.uniform(-np.pi, np.pi))
    pos, orn = p.getBasePositionAndOrientation(body)
    target = [pos[0] + d * np.cos(a), pos[1] + d * np.sin(a), pos[2] + 0.002]
    p.resetBasePositionAndOrientation(body, target, orn)
    p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])
    world.step(int(0.25 / world.time_step))
    after = world.position(body)
    return {"body": int(body), "push_m": d, "direction_rad": a,
            "from_xy": before[:2].tolist(), "to_xy": after[:2].tolist(),
            "moved_m": float(np.linalg.norm((after - before)[:2]))}


@dataclass
class Followed:
    """What the closed loop did: the pose it ends on and its per-frame record."""

    pose: Any
    frames: int = 0
    switches: int = 0
    #: per frame: the simulated camera's render + the planner (what the simulator pays)
    ms_redetect: list[float] = field(default_factory=list)
    #: per frame: the planner alone (view, network, grasps, poses) — what a robot's loop pays
    #: on top of a camera that delivers frames by itself
    ms_plan: list[float] = field(default_factory=list)
    shift_m: float = 0.0

    def info(self) -> dict[str, Any]:
        ms, mp = self.ms_redetect, self.ms_plan
        return {"frames": self.frames, "switches": self.switches, "shift_m": self.shift_m,
                "ms_redetect": float(np.mean(ms)) if ms else None,
                "hz": 1000.0 / float(np.mean(ms)) if ms else None,
                "ms_plan": float(np.mean(mp)) if mp else None}


def _transit_poses(pose: Any, steps: int, pregrasp: float) -> list[np.ndarray]:
    """TCP poses along the straight transit from the start to the pre-grasp pose above
    ``pose`` (orientation: the grasp's), ``steps`` of them, the last at the pre-grasp."""
    R = pose.R_base_gripper
    goal = pose.p_base - R[:, 2] * pregrasp
    start = pose.p_base + START_OFFSET
    out = []
    for i in range(1, steps + 1):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = start + (goal - start) * (i / steps)
        out.append(T)
    return out


def follow(world: World, gripper: Any, camera: Any, planner: Any, materials: dict,
           pose: Any, rng: np.random.Generator, approach: str = "vertical",
           transit_s: float = 0.5, rate_hz: float = 20.0, closed_loop: bool = True,
           depth: str = "stereo") -> Followed:
    """The transit of one trial (module doc, steps 3–4): the gripper moves to above ``pose``;
    with ``closed_loop`` the planner re-detects at ``rate_hz`` and the grasp followed is
    updated.  The gripper is parked again at the end (the trial's approach starts from
    there, as every trial's)."""
    steps = max(int(round(transit_s * rate_hz)), 1)
    out = Followed(pose=pose)
    if pose is None:
        return out
    start_p = np.asarray(pose.p_base, dtype=np.float64).copy()
    dt_steps = max(int(round(transit_s / steps / world.time_step)), 1)
    for T in _transit_poses(pose, steps, gripper.params.pregrasp):
        gripper.teleport(T)
        world.step(dt_steps)  # the world goes on (what was pushed comes to rest)
        if not closed_loop:
            continue
        t0 = time.perf_counter()
        frame = camera.capture(world, materials, rng)
        seen = frame.perfect_depth if depth == "perfect" else frame.depth
        seen = np.where(frame.seg == gripper.body, np.nan, seen).astype(np.float32)
        t1 = time.perf_counter()
        plan = planner.plan(dataclasses.replace(frame, depth=seen), frame.T_world_camera,
                            approach=approach)
        t2 = time.perf_counter()
        out.ms_redetect.append(1000 * (t2 - t0))
        out.ms_plan.append(1000 * (t2 - t1))
        out.frames += 1
        near = [g for g in plan.grasps if g.pose is not None]
        # the tracking rule the robot's closed loop shares (egagrasp.plan.nearest_grasp)
        j, dist = nearest_grasp([g.pose.p_base for g in near], out.pose.p_base,
                                TRACK_RADIUS_M)
        if j is not None:
            if dist > 1e-4:
                out.switches += 1
            out.pose = near[j].pose
    gripper.park()
    out.shift_m = float(np.linalg.norm(np.asarray(out.pose.p_base)[:2] - start_p[:2]))
    return out
