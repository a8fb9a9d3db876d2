"""The robot loop's closed-loop approach (issue 26): its own-body filter, its tracking rule
and its bounded servo steps.

A fixed camera sees the arm come in while the loop re-detects during the approach
(``LoopConfig.closed_loop``, :meth:`egagrasp.pipeline.loop.GraspLoop._track`).  The
simulator's closed loop removes the gripper's pixels by segmentation; a robot knows where
its tool is, so :func:`mask_tool` removes every depth pixel whose point lies inside a box
around the tool (:class:`ToolBox`, in the TCP frame) at the robot's current pose.  The
grasp followed is updated by :func:`~egagrasp.plan.nearest_grasp` (the rule the simulator
shares: the new plan's grasp nearest the one followed, within
:data:`~egagrasp.plan.TRACK_RADIUS_M`, else the last one is kept), and each servo setpoint
is at most one step of ``speed × dt`` (and of the wrist speed in rotation) from the current
pose (:func:`step_towards`), which :meth:`~egagrasp.hardware.robot.GuardedRobot.servo_to`
checks again against the safety limits.

Layer: :mod:`egagrasp.pipeline` (it imports :mod:`egagrasp.hardware`, :mod:`egagrasp.plan`
and :mod:`egagrasp.camera`, nothing of :mod:`egagrasp.sim`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.grasp.gripper import (
    FINGER_LENGTH,
    FINGER_THICKNESS,
    MAX_OPENING,
    PAD_WIDTH,
    PALM,
    TCP_ABOVE_TIPS,
)
from egagrasp.hardware.poses import make_transform
from egagrasp.hardware.protocols import supports_streaming
from egagrasp.hardware.robot import RobotError
from egagrasp.plan import TRACK_RADIUS_M, nearest_grasp

__all__ = ["ARRIVED_M", "TRACK_RADIUS_M", "ToolBox", "mask_tool", "nearest_grasp",
           "require_streaming", "step_towards"]

#: the closed-loop approach has arrived when the TCP is this close to the pre-grasp (m)
ARRIVED_M = 0.005
#: … and turned to within this angle of its orientation (rad)
ARRIVED_RAD = np.deg2rad(2.0)


@dataclass(frozen=True)
class ToolBox:
    """The box (TCP frame, metres) that holds the gripper: x = closing direction, z =
    approach (the fingertips at ``+TCP_ABOVE_TIPS``, the palm and the wrist at negative z).

    Attributes:
        half_x, half_y: half-widths across the closing direction and across the fingers.
        z_min: the far end behind the TCP (towards the arm: palm, flange, some wrist).
        z_max: the near end, a little past the fingertips.
    """

    half_x: float
    half_y: float
    z_min: float
    z_max: float

    def __post_init__(self) -> None:
        for name in ("half_x", "half_y", "z_min", "z_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not np.isfinite(v):
                raise ValueError(f"ToolBox.{name} must be a finite number (m), got {v!r}")
        if not (self.half_x > 0 and self.half_y > 0 and self.z_min < self.z_max):
            raise ValueError(f"ToolBox needs positive half-widths and z_min < z_max, got {self}")

    @classmethod
    def default(cls, margin_m: float = 0.01, length_m: float = 0.25,
                max_opening_m: float = MAX_OPENING) -> ToolBox:
        """From :mod:`egagrasp.grasp.gripper`'s dimensions (the Robotiq 2F-140): x covers
        the fingers fully open (half the opening + a finger) and the palm, y the pads and
        the palm, z from ``length_m`` behind the TCP to the fingertips; ``margin_m`` on
        every side.  ``length_m`` (default 0.25 m) covers the gripper body and the flange,
        not the arm's links behind them."""
        half_x = max(max_opening_m / 2 + FINGER_THICKNESS, PALM[0]) + margin_m
        half_y = max(PAD_WIDTH / 2, PALM[1]) + margin_m
        body = FINGER_LENGTH - TCP_ABOVE_TIPS + 2 * PALM[2]  # TCP → back of the palm
        return cls(half_x, half_y, -max(length_m, body + margin_m), TCP_ABOVE_TIPS + margin_m)


def mask_tool(depth: np.ndarray, intrinsics: CameraIntrinsics, T_camera_tcp: np.ndarray,
              box: ToolBox | None = None) -> np.ndarray:
    """A float32 copy of ``depth`` (H×W z-depth, m) with NaN where the deprojected point lies
    inside ``box`` (default :meth:`ToolBox.default`) at the tool pose ``T_camera_tcp`` (the
    TCP in the camera frame: ``inv(T_base_camera) @ T_base_tcp``).  Pixels already NaN stay
    NaN; nothing behind the tool is recovered (the camera never saw it)."""
    box = box or ToolBox.default()
    d = np.asarray(depth, dtype=np.float32)
    if d.shape != intrinsics.shape:
        raise ValueError(f"depth {d.shape} does not match the intrinsics "
                         f"{intrinsics.width}×{intrinsics.height}")
    T = np.asarray(T_camera_tcp, dtype=np.float64)
    k = intrinsics
    # rays of each pixel column / row (z = 1), then the point in the TCP frame:
    # p_tcp = R^T (p_camera − t), evaluated per component without an H×W×3 array
    x = ((np.arange(k.width, dtype=np.float32) - np.float32(k.cx)) / np.float32(k.fx))[None, :]
    y = ((np.arange(k.height, dtype=np.float32) - np.float32(k.cy)) / np.float32(k.fy))[:, None]
    R = T[:3, :3].astype(np.float32)
    t = T[:3, 3].astype(np.float32)
    with np.errstate(invalid="ignore"):
        px, py, pz = x * d - t[0], y * d - t[1], d - t[2]
        inside = np.ones(d.shape, dtype=bool)
        for axis, lo, hi in ((0, -box.half_x, box.half_x), (1, -box.half_y, box.half_y),
                             (2, box.z_min, box.z_max)):
            c = R[0, axis] * px + R[1, axis] * py + R[2, axis] * pz
            inside &= (c >= lo) & (c <= hi)
    out = d.copy()
    out[inside] = np.nan
    return out


def step_towards(current: np.ndarray, goal: np.ndarray, max_step_m: float,
                 max_turn_rad: float) -> np.ndarray:
    """The pose at most ``max_step_m`` (straight line) and ``max_turn_rad`` (about one axis)
    from ``current`` towards ``goal`` (4×4 each); ``goal`` itself when it is that close."""
    cur, goal = np.asarray(current, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    d = goal[:3, 3] - cur[:3, 3]
    dist = float(np.linalg.norm(d))
    p = goal[:3, 3] if dist <= max_step_m else cur[:3, 3] + d * (max_step_m / dist)
    R_rel = cur[:3, :3].T @ goal[:3, :3]
    angle = float(np.arccos(np.clip((np.trace(R_rel) - 1.0) / 2.0, -1.0, 1.0)))
    if angle <= max_turn_rad:
        R = goal[:3, :3]
    else:
        from egagrasp.hardware.poses import _rotation

        rv = _rotation().from_matrix(R_rel).as_rotvec()
        R = cur[:3, :3] @ _rotation().from_rotvec(rv * (max_turn_rad / angle)).as_matrix()
    return make_transform(R, p)


def arrived(current: np.ndarray, goal: np.ndarray, tol_m: float = ARRIVED_M,
            tol_rad: float = ARRIVED_RAD) -> bool:
    """Whether ``current`` is within ``tol_m`` and ``tol_rad`` of ``goal``."""
    cur, goal = np.asarray(current, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    if float(np.linalg.norm(goal[:3, 3] - cur[:3, 3])) > tol_m:
        return False
    c = (np.trace(cur[:3, :3].T @ goal[:3, :3]) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0))) <= tol_rad


def require_streaming(robot: Any) -> None:
    """Raise :class:`~egagrasp.hardware.robot.RobotError` unless ``robot`` streams
    setpoints (:func:`egagrasp.hardware.protocols.supports_streaming`): the closed loop
    checks this before its first attempt, not mid-motion."""
    if robot is not None and not supports_streaming(robot):
        raise RobotError(f"closed_loop needs a robot that streams setpoints (servo_to/"
                         f"servo_stop, e.g. UR servoL); {type(robot).__name__} cannot: run "
                         "without --closed-loop")
