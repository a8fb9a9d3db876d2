"""The robot cell's configuration: the loop options (:class:`LoopConfig`), TCP poses given
as numbers (:func:`parse_pose`) and the cell file (:func:`read_cell`: safety limits, loop
options, UR and RealSense options), validated before anything connects to a robot.

Used by the grasp-and-place loop (:mod:`egagrasp.pipeline.loop`), the factories of
:mod:`egagrasp.pipeline.factories` and the ``run``/``calibrate`` commands.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from egagrasp.hardware.calibration import MAX_TRANSLATION_M
from egagrasp.hardware.poses import check_transform, from_pose_vector, to_pose_vector
from egagrasp.hardware.robot import (
    SafetyError,
    SafetyLimits,
    check_number,
    loads_finite_json,
    top_down,
)

__all__ = ["CELL_SECTIONS", "LOOP_RANGES", "LoopConfig", "parse_pose", "read_cell"]


def parse_pose(value: Any, name: str = "pose") -> np.ndarray:
    """A TCP pose from a 4×4 matrix, a UR vector ``[x, y, z, rx, ry, rz]`` or a position
    ``[x, y, z]`` (tool pointing straight down); strings ``"x,y,z[,rx,ry,rz]"`` too."""
    if isinstance(value, str):
        try:
            value = [float(v) for v in value.replace(" ", "").split(",")]
        except ValueError:
            raise ValueError(f"{name}: cannot parse {value!r} as comma-separated numbers") \
                from None
    if isinstance(value, bool) or _has_bool(value):
        raise ValueError(f"{name} must hold numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must hold numbers, got {value!r}") from None
    if arr.shape in ((4, 4), (6,), (3,)) and not np.isfinite(arr).all():
        raise ValueError(f"{name} has non-finite values: {arr.tolist()}")
    xyz = arr[:3, 3] if arr.shape == (4, 4) else arr[:3] if arr.shape in ((6,), (3,)) else None
    if xyz is not None and np.abs(xyz).max() > MAX_TRANSLATION_M:
        raise ValueError(f"{name}: position {[float(f'{v:.4g}') for v in xyz]} m is outside "
                         f"±{MAX_TRANSLATION_M:g} m: no robot cell is that large (mm for m?)")
    try:
        if arr.shape == (4, 4):
            return check_transform(arr, name)
        if arr.shape == (6,):
            return check_transform(from_pose_vector(arr), name)
        if arr.shape == (3,):
            return top_down(*arr)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None
    raise ValueError(f"{name} must be [x, y, z], [x, y, z, rx, ry, rz] or 4×4, got shape "
                     f"{arr.shape}")


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(v) for v in value)
    return False


#: the loop options that are TCP poses
_POSES = ("home", "place", "closed_loop_start")

#: Sanity range of each numeric loop option (low, high, unit); docs/robot.md has the table.
LOOP_RANGES: dict[str, tuple[float, float, str]] = {
    "approach_m": (0.0, 0.5, "m"),
    "grasp_depth_m": (0.0, 0.2, "m"),
    "lift_m": (0.0, 0.5, "m"),
    "width_margin_m": (0.0, 0.05, "m"),
    "min_held_width_m": (0.0, 0.05, "m"),
    "table_tolerance_m": (0.0, 0.05, "m"),
    "tcp_yaw_offset_deg": (-360.0, 360.0, "°"),
    "explore": (0.0, 1.0, ""),
    "closed_loop_hz": (1.0, 125.0, "Hz"),
    "closed_loop_timeout_s": (0.1, 60.0, "s"),
    "closed_loop_lock_m": (0.0, 0.5, "m"),
}


@dataclass
class LoopConfig:
    """How grasps are executed (metres, degrees).

    Every number must be finite and inside its sanity range (:data:`LOOP_RANGES`; speeds
    positive), the flags booleans and the poses finite, or construction raises ValueError
    naming the option.

    Attributes:
        approach_m: pre-grasp distance back along the approach axis.
        grasp_depth_m: how far past the visible surface the TCP goes along the approach
            (the TCP must be the point between the fingertips); limited by the table floor.
        lift_m: straight lift after closing.
        width_margin_m: the gripper opens this much wider than the planned grasp.
        min_held_width_m: a measured opening below this means nothing is held.
        table_tolerance_m: surface points down to this far below the table still count as
            on the table (the grasp stops at the floor); lower ones are refused.
        tcp_yaw_offset_deg: rotation about the approach axis from the grasp frame (x =
            closing direction) to the TCP frame; 90 when the fingers close along TCP y.
        home: TCP pose the robot starts each attempt from (None = where it is at start).
        place: TCP pose above the box (None = put the object back down where it was).
        speed, joint_speed: tool speed (m/s) of linear moves, leading-joint speed (rad/s)
            of joint moves (None = the robot's defaults; both capped by the limits).
        stop_on_error: stop the run at a robot error (recommended on hardware).
        save_frames: write the npz/jpg artefacts of every attempt.
        explore: the probability that an attempt tries the planner's ranked grasps in a
            random order instead of best first (ε-greedy exploration for collecting the
            robot's own training data: the attempts then also test grasps the model ranks
            lower, so their outcomes teach it more than confirming its favourite).  0 = off.
        explore_seed: seed of that choice (a resumed run continues with another stream).
        closed_loop: replace the joint move to the pre-grasp by a closed-loop approach
            (issue 26; docs/robot.md, "Closed loop"): the robot streams setpoints towards
            the pre-grasp (``servo_to``, each step at most ``speed`` × the period and
            checked against the limits) while every period a frame is read, the tool is
            masked out of its depth by the robot's pose, the planner re-plans and the
            grasp nearest the one followed (within 8 cm, passing the same safety checks as
            the first choice) is followed; then the linear approach, close, lift and place
            as in the open loop.  Needs a robot that streams (UR, dry run, simulated).
        closed_loop_hz: its re-detection rate (the servo period is 1 / rate).
        closed_loop_timeout_s: it gives up after this many seconds' worth of periods
            (timeout × rate re-detections) and goes on with the grasp followed last.
        closed_loop_lock_m: within this distance of the pre-grasp the grasp followed is
            kept (no more re-detections): above the object the gripper hides it from a
            fixed camera, and re-detections around its own shadow would make it chase
            grasps back and forth.  0 = re-detect until the pre-grasp is reached.
        closed_loop_start: a TCP pose the robot joint-moves to before the closed-loop
            approach streams in (e.g. at the edge of the camera's view); None = it starts
            where the robot is (the home pose).
    """

    approach_m: float = 0.10
    grasp_depth_m: float = 0.02
    lift_m: float = 0.15
    width_margin_m: float = 0.02
    min_held_width_m: float = 0.003
    table_tolerance_m: float = 0.01
    tcp_yaw_offset_deg: float = 0.0
    home: np.ndarray | None = None
    place: np.ndarray | None = None
    speed: float | None = None
    joint_speed: float | None = None
    stop_on_error: bool = True
    save_frames: bool = True
    explore: float = 0.0
    explore_seed: int = 0
    closed_loop: bool = False
    closed_loop_hz: float = 20.0
    closed_loop_timeout_s: float = 5.0
    closed_loop_lock_m: float = 0.05
    closed_loop_start: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name, (low, high, unit) in LOOP_RANGES.items():
            setattr(self, name, check_number(getattr(self, name), name, low, high, unit))
        for name, unit in (("speed", "m/s"), ("joint_speed", "rad/s")):
            if getattr(self, name) is not None:  # the robot's caps are checked per move
                setattr(self, name, check_number(getattr(self, name), name, 0.0, 3.15, unit, True))
        for name in ("stop_on_error", "save_frames", "closed_loop"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if isinstance(self.explore_seed, bool) or not isinstance(
                self.explore_seed, (int, np.integer)) or self.explore_seed < 0:
            raise ValueError(f"explore_seed must be an integer ≥ 0, got {self.explore_seed!r}")
        self.explore_seed = int(self.explore_seed)
        for name in _POSES:
            if getattr(self, name) is not None:
                setattr(self, name, parse_pose(getattr(self, name), name))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LoopConfig:
        if not isinstance(d, dict):
            raise ValueError(f"the loop options must be an object, got {type(d).__name__}")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown loop option(s) {unknown}; known: {sorted(known)}")
        d = dict(d)
        for k in _POSES:
            if d.get(k) is not None:
                d[k] = parse_pose(d[k], k)
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in _POSES:
            d[k] = None if d[k] is None else to_pose_vector(d[k])
        return d


CELL_SECTIONS = ("safety", "loop", "ur", "realsense")


def read_cell(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a cell file (``--cell``), before anything connects to a robot.

    Refused with a ValueError that names the file and the key: JSON's non-standard
    ``NaN``/``Infinity`` literals (rejected while parsing), unknown sections or keys, a
    ``safety`` limit that is not a finite number inside its range (:class:`SafetyLimits`),
    a loop option out of range (:class:`LoopConfig`), ``loop.home``/``loop.place``/``loop.closed_loop_start`` outside
    the workspace or below the table floor, ``loop.speed``/``loop.joint_speed`` or the ``ur``
    defaults above the caps, a Robotiq stroke narrower than ``max_width_m``.  Returns the
    parsed sections (plain JSON values; an absent section is absent).
    """
    from egagrasp.fileio import read_text_bounded

    path = Path(path)
    try:
        text = read_text_bounded(path, what="cell file")
    except FileNotFoundError:
        raise ValueError(f"cell file {path} not found") from None
    except (OSError, ValueError) as exc:  # FileTooLargeError, undecodable bytes
        raise ValueError(f"cannot read cell file {path}: {exc}") from None
    try:
        data = loads_finite_json(text)
    except ValueError as exc:
        raise ValueError(f"cell file {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"cell file {path} must hold a JSON object")
    unknown = sorted(set(data) - set(CELL_SECTIONS))
    if unknown:
        raise ValueError(f"cell file {path}: unknown section(s) {unknown}; expected "
                         f"{', '.join(CELL_SECTIONS)}")
    for name in CELL_SECTIONS:
        if name in data and not isinstance(data[name], dict):
            raise ValueError(f"cell file {path}: section {name} must be an object")
    try:
        limits = SafetyLimits.from_dict(data.get("safety", {}))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cell file {path}: safety: {exc}") from None
    try:
        loop = LoopConfig.from_dict(data.get("loop", {}))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cell file {path}: loop: {exc}") from None
    try:
        for name in _POSES:
            T = getattr(loop, name)
            if T is not None:
                limits.check_pose(T, f"{name} pose")
        if loop.speed is not None:
            limits.check_motion(loop.speed, limits.max_acceleration)
        if loop.joint_speed is not None:
            limits.check_motion(loop.joint_speed, limits.max_joint_acceleration, joint=True)
    except SafetyError as exc:
        raise ValueError(f"cell file {path}: loop: {exc}") from None
    if "ur" in data:
        from egagrasp.hardware.ur import check_ur_options

        try:
            check_ur_options(data["ur"], limits)
        except ValueError as exc:
            raise ValueError(f"cell file {path}: ur: {exc}") from None
    return data
