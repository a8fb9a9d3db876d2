"""The two small protocols the pipeline talks to: a :class:`Camera` and a :class:`Robot`.

Each has a real implementation (RealSense, UR over RTDE), a simulated one and an offline one
(replayed frames, a dry-run robot), so the grasp planner and the loop are the same objects on
the bench, in simulation and on the robot: only where depth and poses come from differs.

Frames: poses are 4×4 ``T_base_tcp`` (the tool centre point in the robot base frame, metres);
images follow :mod:`egagrasp.camera` (OpenCV camera frame, z-depth in metres).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from egagrasp.camera import CameraIntrinsics

__all__ = ["Camera", "Frame", "Robot", "make_frame", "supports_streaming"]


@dataclass(frozen=True)
class Frame:
    """One RGB-D observation.

    Attributes:
        rgb: H×W×3 uint8, RGB order (None for a depth-only camera).
        depth: H×W float32 z-depth in metres, NaN where the sensor has no reading.
        intrinsics: the pinhole intrinsics of both images (depth is registered to colour).
        timestamp: seconds (``time.time()`` of the capture, or the recording's).
        meta: free-form: source file, device serial, …
    """

    rgb: np.ndarray | None
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    timestamp: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width)."""
        return tuple(self.depth.shape[:2])  # type: ignore[return-value]

    def depth_range(self) -> tuple[float, float]:
        """(min, max) of the valid depth readings (m)."""
        valid = self.depth[np.isfinite(self.depth)]
        return (float(valid.min()), float(valid.max())) if valid.size else (np.nan, np.nan)


def make_frame(rgb: np.ndarray | None, depth: np.ndarray, intrinsics: CameraIntrinsics,
               timestamp: float | None = None, **meta: Any) -> Frame:
    """A validated :class:`Frame`: rgb H×W×3 uint8, depth H×W float metres (holes — 0,
    negative, non-finite — become NaN), both of the intrinsics' size."""
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2:
        raise ValueError(f"depth must be H×W, got shape {depth.shape}")
    if depth.dtype.kind != "f":
        raise ValueError(f"depth must be float metres, got {depth.dtype} (integer depth is "
                         "in device units: multiply by the depth scale first)")
    depth = np.array(depth, dtype=np.float32, copy=True)
    with np.errstate(invalid="ignore"):
        depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be H×W×3 uint8, got {rgb.dtype} {rgb.shape}")
        if rgb.shape[:2] != depth.shape:
            raise ValueError(f"rgb {rgb.shape[:2]} and depth {depth.shape} differ: align depth "
                             "to colour first")
    if depth.shape != intrinsics.shape:
        raise ValueError(f"the frame is {depth.shape[1]}×{depth.shape[0]} but the intrinsics "
                         f"describe {intrinsics.width}×{intrinsics.height}")
    return Frame(rgb, depth, intrinsics, time.time() if timestamp is None else float(timestamp),
                 dict(meta))


@runtime_checkable
class Camera(Protocol):
    """An RGB-D camera: fixed intrinsics and a blocking :meth:`read`."""

    @property
    def intrinsics(self) -> CameraIntrinsics: ...

    def read(self) -> Frame:
        """The next frame (blocks until one is available)."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class Robot(Protocol):
    """An arm with a parallel gripper.  Every implementation checks its
    :class:`~egagrasp.hardware.robot.SafetyLimits` before any motion.

    Optional capability, streaming (the closed-loop approach, ``LoopConfig.closed_loop``;
    not part of the runtime check, see :func:`supports_streaming`): a ``can_servo = True``
    attribute and

    * ``servo_to(T_base_tcp, dt, *, speed=None)``: a non-blocking setpoint the controller
      moves towards for ``dt`` seconds, after the pose checks of ``move_to`` and a step
      check (the distance from the current pose over ``dt`` at most ``max_speed``);
    * ``servo_stop()``: end the stream (decelerate).

    :class:`~egagrasp.hardware.robot.GuardedRobot` implements both for its subclasses
    (dry run, UR ``servoL``, the simulated gripper).
    """

    def current_pose(self) -> np.ndarray:
        """4×4 ``T_base_tcp``."""
        ...

    def move_to(self, T_base_tcp: np.ndarray, *, speed: float | None = None,
                acceleration: float | None = None, linear: bool = True) -> None:
        """Move the TCP to a pose (linear in tool space, or joint-interpolated)."""
        ...

    def open_gripper(self, width_m: float | None = None) -> float:
        """Open to ``width_m`` (clamped; None = fully open); returns the commanded width."""
        ...

    def close_gripper(self, width_m: float = 0.0, force: float | None = None) -> float | None:
        """Close towards ``width_m`` (stops at contact); returns the measured opening (m), or
        None for a gripper without position feedback."""
        ...

    def close(self) -> None: ...


def supports_streaming(robot: Any) -> bool:
    """Whether ``robot`` streams setpoints (``can_servo`` and ``servo_to``/``servo_stop``:
    the optional capability of :class:`Robot`)."""
    return bool(getattr(robot, "can_servo", False)) and callable(
        getattr(robot, "servo_to", None)) and callable(getattr(robot, "servo_stop", None))
