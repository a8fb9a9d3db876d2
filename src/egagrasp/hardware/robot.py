"""Safety limits checked before any motion, the guarded robot base and the dry-run robot.

Every robot of the project (UR, simulated, dry-run) derives from :class:`GuardedRobot`, whose
:meth:`~GuardedRobot.move_to` validates the target against :class:`SafetyLimits` — workspace
box, table-height floor, approach tilt, speed/acceleration caps — *before* the
implementation's ``_move_to`` is called, and whose gripper commands clamp the width.  A
violation raises :class:`SafetyError` with a message saying which limit and by how much; the
robot does not move.

Streamed setpoints (:meth:`GuardedRobot.servo_to`, the closed-loop approach) get the same
pose checks plus a step check: the distance from the current pose over the period must not
exceed ``max_speed`` (the turn ``max_joint_speed``).

Linear moves between two poses inside the (convex) box and above the (planar) floor stay
inside, so checking the target suffices for ``moveL``; joint moves are checked at their target
only (keep the robot's own safety planes configured too, see docs/robot.md).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from egagrasp.errors import EgaGraspError

from .poses import check_transform, make_transform, to_pose_vector

__all__ = ["RANGES", "WORKSPACE_RANGE_M", "DryRunRobot", "GuardedRobot", "RobotError",
           "SafetyError", "SafetyLimits", "check_number", "loads_finite_json", "top_down"]

log = logging.getLogger("egagrasp.robot")


class SafetyError(EgaGraspError, ValueError):
    """A motion or grasp violates the safety limits; nothing was moved."""


class RobotError(EgaGraspError, RuntimeError):
    """The robot could not execute a command (connection lost, protective stop, …)."""


def top_down(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """``T_base_tcp`` at (x, y, z) with the tool z axis pointing straight down (−z base) and
    the tool x axis at ``yaw`` (rad) about the base z axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    return make_transform(R, (x, y, z))


#: Sanity range of every limit: (low, high, unit, low end excluded).  A value outside is a
#: typo or a unit mix-up (mm for m, deg for rad), never a cell this package is meant for; the
#: table is in docs/robot.md#safety-limits.
RANGES: dict[str, tuple[float, float, str, bool]] = {
    "table_z": (-2.0, 2.0, "m", False),
    "floor_margin_m": (0.0, 0.5, "m", False),
    "max_speed": (0.0, 1.0, "m/s", True),
    "max_acceleration": (0.0, 5.0, "m/s²", True),
    "max_joint_speed": (0.0, 3.15, "rad/s", True),
    "max_joint_acceleration": (0.0, 10.0, "rad/s²", True),
    "min_width_m": (0.0, 0.3, "m", False),
    "max_width_m": (0.0, 0.3, "m", True),
    "max_tilt_deg": (0.0, 180.0, "°", True),
}
#: Every workspace corner coordinate lies in this range (m): beyond the reach of any UR.
WORKSPACE_RANGE_M = (-2.0, 2.0)


def check_number(value: Any, name: str, low: float, high: float, unit: str,
                 open_low: bool = False) -> float:
    """``value`` as a float in [low, high] (``(low, high]`` with ``open_low``), or ValueError
    naming ``name``: not a number (bools and strings are not), not finite, out of range.

    The range check of every robot and cell option (:class:`SafetyLimits`, the UR options,
    :class:`egagrasp.pipeline.cell.LoopConfig`)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number ({unit}), got {value!r}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range
        raise ValueError(f"{name} must be a finite number in [{low:g}, {high:g}] {unit}, got "
                         f"an integer of {len(str(abs(value)))} digits") from None
    bracket = "(" if open_low else "["
    if not np.isfinite(v) or v < low or v > high or (open_low and v == low):
        raise ValueError(f"{name} must be a finite number in {bracket}{low:g}, {high:g}] "
                         f"{unit}, got {value!r}")
    return v


#: the former private name (``hardware.ur`` still uses it)
_number = check_number


class _NonFinite:
    """Placeholder for a number JSON cannot hold (``NaN``, ``Infinity``, ``1e999``)."""

    def __init__(self, text: str) -> None:
        self.text = text


def _parse_float(text: str) -> float | _NonFinite:
    v = float(text)
    return v if np.isfinite(v) else _NonFinite(text)


def _parse_int(text: str) -> int | _NonFinite:
    """An integer literal; one beyond the float range (309+ digits) is as infinite as
    ``1e999`` for every check that compares it with a float."""
    v = int(text)
    try:
        float(v)
    except OverflowError:
        return _NonFinite(f"an integer of {len(text.lstrip('-'))} digits (beyond any float)")
    return v


def _non_finite_paths(data: Any, path: str = "") -> list[str]:
    if isinstance(data, _NonFinite):
        return [f"{path or 'the document'} is {data.text}"]
    if isinstance(data, dict):
        items = ((f"{path}.{k}" if path else str(k), v) for k, v in data.items())
    elif isinstance(data, list):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(data))
    else:
        return []
    return [bad for key, v in items for bad in _non_finite_paths(v, key)]


def loads_finite_json(text: str | bytes, source: str = "") -> Any:
    """``json.loads`` that refuses the non-standard ``NaN``/``Infinity``/``-Infinity``
    literals and numbers that overflow to infinity (``1e999``), naming where they are::

        ValueError: safety.table_z is NaN: JSON has no NaN or Infinity ...

    Python's ``json`` accepts them by default, and ``z < NaN`` is false: a NaN limit would
    silently turn its check off.  A text nesting deeper than
    :data:`egagrasp.fileio.MAX_JSON_DEPTH` levels is refused too (ValueError), before the
    parser would recurse into a RecursionError.
    """
    from egagrasp.fileio import MAX_JSON_DEPTH, json_depth_error

    where = f"{source}: " if source else ""
    why = json_depth_error(text)
    if why:
        raise ValueError(f"{where}{why}")
    try:
        data = json.loads(text, parse_constant=_NonFinite, parse_float=_parse_float,
                          parse_int=_parse_int)
    except RecursionError:  # only with a caller's stack already deep
        raise ValueError(f"{where}it nests deeper than {MAX_JSON_DEPTH} levels") from None
    bad = _non_finite_paths(data)
    if bad:
        raise ValueError(f"{where}{'; '.join(bad)}: JSON has no NaN or Infinity (RFC 8259): "
                         "give a finite number")
    return data


@dataclass(frozen=True)
class SafetyLimits:
    """Limits every motion is checked against (base frame, metres, seconds, radians).

    Every value must be finite and inside its sanity range (:data:`RANGES`,
    :data:`WORKSPACE_RANGE_M`), or construction raises ValueError naming the field.

    Attributes:
        workspace_min, workspace_max: corners of the box the TCP must stay in.
        table_z: height of the table surface.
        floor_margin_m: the TCP must stay at least this far above ``table_z``.
        max_speed, max_acceleration: caps of the tool speed (m/s) and acceleration (m/s²).
        max_joint_speed, max_joint_acceleration: caps for joint moves (rad/s, rad/s²).
        min_width_m, max_width_m: the gripper opening range: a grasp needs a width inside
            it; gripper commands are clamped to it (a negative width is refused).
        max_tilt_deg: largest angle between the tool's approach axis (TCP z) and straight
            down; 90 allows any approach from above the horizontal.
    """

    workspace_min: tuple[float, float, float] = (-0.6, -0.6, 0.0)
    workspace_max: tuple[float, float, float] = (0.6, 0.6, 0.6)
    table_z: float = 0.0
    floor_margin_m: float = 0.005
    max_speed: float = 0.25
    max_acceleration: float = 1.2
    max_joint_speed: float = 1.05
    max_joint_acceleration: float = 1.4
    min_width_m: float = 0.0
    max_width_m: float = 0.14
    max_tilt_deg: float = 90.0

    def __post_init__(self) -> None:
        for name in ("workspace_min", "workspace_max"):
            v = getattr(self, name)
            if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != 3:
                raise ValueError(f"{name} must be [x, y, z] (m), got {v!r}")
            box = tuple(check_number(x, f"{name}[{i}]", *WORKSPACE_RANGE_M, "m")
                        for i, x in enumerate(v))
            object.__setattr__(self, name, box)
        lo, hi = np.asarray(self.workspace_min), np.asarray(self.workspace_max)
        if not (lo < hi).all():
            raise ValueError(f"workspace_min {lo.tolist()} must be below workspace_max "
                             f"{hi.tolist()} on every axis")
        for name, (low, high, unit, open_low) in RANGES.items():
            value = check_number(getattr(self, name), name, low, high, unit, open_low)
            object.__setattr__(self, name, value)
        if not self.min_width_m < self.max_width_m:
            raise ValueError(f"need min_width_m < max_width_m, got {self.min_width_m}, "
                             f"{self.max_width_m}")
        if self.floor_z >= hi[2]:
            raise ValueError(f"the floor (table_z + floor_margin_m = {self.floor_z:.3f} m) is "
                             f"not below workspace_max z {hi[2]:.3f} m")

    @property
    def floor_z(self) -> float:
        """Lowest allowed TCP height (m)."""
        return float(self.table_z + self.floor_margin_m)

    # ------------------------------------------------------------------- (de)serialising

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["workspace_min"], d["workspace_max"] = list(self.workspace_min), list(self.workspace_max)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SafetyLimits:
        """Limits from a dict (missing keys = defaults); ValueError naming the key."""
        if not isinstance(d, dict):
            raise ValueError(f"the safety limits must be a JSON object, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown safety limit(s) {unknown}; known: {sorted(known)}")
        return cls(**d)

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> SafetyLimits:
        """Read limits from a JSON file (the keys of :meth:`to_dict`; missing = default)."""
        from egagrasp.fileio import read_text_bounded

        path = Path(path)
        try:
            data = loads_finite_json(read_text_bounded(path, what="safety limits file"))
        except (OSError, ValueError) as exc:
            raise SafetyError(f"cannot read safety limits {path}: {exc}") from None
        if isinstance(data, dict) and "safety" in data and isinstance(data["safety"], dict):
            data = data["safety"]
        try:
            return cls.from_dict(data)
        except (TypeError, ValueError) as exc:
            raise SafetyError(f"{path}: {exc}") from exc

    # ------------------------------------------------------------------------- checks

    def violations(self, T_base_tcp: np.ndarray) -> list[str]:
        """What is wrong with a TCP pose (empty list = allowed)."""
        T = np.asarray(T_base_tcp, dtype=np.float64)
        p = T[:3, 3]
        out = []
        for i, axis in enumerate("xyz"):
            lo, hi = self.workspace_min[i], self.workspace_max[i]
            if p[i] < lo:
                out.append(f"{axis} = {p[i]:.3f} m is {1000 * (lo - p[i]):.0f} mm below the "
                           f"workspace minimum {lo:.3f} m")
            elif p[i] > hi:
                out.append(f"{axis} = {p[i]:.3f} m is {1000 * (p[i] - hi):.0f} mm above the "
                           f"workspace maximum {hi:.3f} m")
        if p[2] < self.floor_z:
            out.append(f"z = {p[2]:.3f} m is {1000 * (self.floor_z - p[2]):.0f} mm below the "
                       f"table floor {self.floor_z:.3f} m (table_z {self.table_z:.3f} + margin "
                       f"{self.floor_margin_m:.3f})")
        approach = T[:3, 2]
        tilt = float(np.degrees(np.arccos(np.clip(-approach[2], -1.0, 1.0))))
        if tilt > self.max_tilt_deg + 1e-9:
            out.append(f"the approach axis is tilted {tilt:.1f}° from straight down "
                       f"(limit {self.max_tilt_deg:.1f}°)")
        return out

    def check_pose(self, T_base_tcp: np.ndarray, what: str = "target pose") -> np.ndarray:
        """Raise :class:`SafetyError` unless the pose is allowed; returns it as float64."""
        try:
            T = check_transform(T_base_tcp, what)
        except ValueError as exc:
            raise SafetyError(f"refused: {exc}") from None
        bad = self.violations(T)
        if bad:
            xyz = ", ".join(f"{v:.3f}" for v in T[:3, 3])
            raise SafetyError(f"refused {what} at [{xyz}] m: " + "; ".join(bad)
                              + " (see SafetyLimits / docs/robot.md#safety-limits)")
        return T

    def check_motion(self, speed: float, acceleration: float, joint: bool = False) -> None:
        """Raise :class:`SafetyError` if a speed/acceleration exceeds its cap."""
        unit = "rad/s" if joint else "m/s"
        caps = ((speed, self.max_joint_speed if joint else self.max_speed,
                 "max_joint_speed" if joint else "max_speed", unit),
                (acceleration, self.max_joint_acceleration if joint else self.max_acceleration,
                 "max_joint_acceleration" if joint else "max_acceleration", unit + "²"))
        for value, cap, name, u in caps:
            if not (np.isfinite(value) and value > 0):
                raise SafetyError(f"refused: {name.replace('max_', '')} must be a positive "
                                  f"number, got {value}")
            if value > cap + 1e-12:
                raise SafetyError(f"refused: {name.replace('max_', '')} {value:g} {u} exceeds "
                                  f"the cap {cap:g} {u} (SafetyLimits.{name})")

    def clamp_width(self, width_m: float | None) -> float:
        """Gripper opening for a command (None = fully open): a width beyond the stroke is
        clamped to ``max_width_m`` (open fully), one in [0, ``min_width_m``) to the minimum
        (close fully); a negative or non-finite width is refused."""
        if width_m is None:
            return float(self.max_width_m)
        if isinstance(width_m, bool) or not isinstance(width_m, (int, float, np.integer,
                                                                   np.floating)):
            raise SafetyError(f"refused: gripper width must be a number (m), got {width_m!r}")
        w = float(width_m)
        if not np.isfinite(w):
            raise SafetyError(f"refused: gripper width must be finite, got {width_m}")
        if w < 0:
            raise SafetyError(f"refused: gripper width {w:.4f} m is negative")
        return float(np.clip(w, self.min_width_m, self.max_width_m))

    def grasp_violations(self, p_base: Any, R_base_gripper: Any, width_m: Any) -> list[str]:
        """What is wrong with the numbers of a grasp (empty list = plausible): a finite
        position (3,), a rotation (3, 3) that is orthonormal with det +1, and a finite width in
        [``min_width_m``, ``max_width_m``].  Checked before any motion of an attempt."""
        out = []
        try:
            p = np.asarray(p_base, dtype=np.float64)
            R = np.asarray(R_base_gripper, dtype=np.float64)
        except (TypeError, ValueError):
            return ["position and rotation must be numeric arrays"]
        if p.shape != (3,):
            out.append(f"the position must be [x, y, z], got shape {p.shape}")
        elif not np.isfinite(p).all():
            out.append(f"the position {p.tolist()} is not finite")
        if R.shape != (3, 3):
            out.append(f"the rotation must be 3×3, got shape {R.shape}")
        elif not np.isfinite(R).all():
            out.append("the rotation has non-finite entries")
        elif np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or abs(np.linalg.det(R) - 1) > 1e-4:
            out.append("the rotation is not orthonormal with det +1 (R·Rᵀ ≠ I or det ≠ 1)")
        if isinstance(width_m, bool) or not isinstance(width_m, (int, float, np.integer,
                                                                   np.floating)):
            out.append(f"the width must be a number (m), got {width_m!r}")
        elif not np.isfinite(width_m):
            out.append(f"the width {width_m} is not finite")
        elif width_m < self.min_width_m:
            out.append(f"the width {width_m:.4f} m is below the gripper's minimum "
                       f"{self.min_width_m:.4f} m (SafetyLimits.min_width_m)")
        elif width_m > self.max_width_m:
            out.append(f"the width {width_m:.4f} m exceeds the gripper's maximum opening "
                       f"{self.max_width_m:.4f} m (SafetyLimits.max_width_m)")
        return out

    def check_grasp(self, p_base: Any, R_base_gripper: Any, width_m: Any,
                    what: str = "grasp") -> None:
        """Raise :class:`SafetyError` (one message, every problem) unless the grasp's numbers
        pass :meth:`grasp_violations`."""
        bad = self.grasp_violations(p_base, R_base_gripper, width_m)
        if bad:
            raise SafetyError(f"refused {what}: " + "; ".join(bad))


class GuardedRobot:
    """Base of every robot: safety checks, then the subclass's ``_move_to`` / ``_gripper``.

    Subclasses implement ``current_pose()``, ``_move_to(T, speed, acceleration, linear)``,
    ``_gripper_move(width_m)`` (→ None) and ``_gripper_close(width_m, force)`` (→ measured
    width or None); a robot that streams setpoints (the closed-loop approach) also sets
    ``can_servo = True`` and implements ``_servo_to(T, dt)`` and ``_servo_stop()``.

    Args:
        limits: the safety limits.
        speed, acceleration: default tool speed (m/s) and acceleration (m/s²) of linear moves.
        joint_speed, joint_acceleration: defaults of joint moves (rad/s, rad/s²).
    """

    def __init__(self, limits: SafetyLimits | None = None, speed: float = 0.1,
                 acceleration: float = 0.5, joint_speed: float = 0.5,
                 joint_acceleration: float = 0.8) -> None:
        self.limits = limits or SafetyLimits()
        # defaults are checked once here, so a bad configuration fails before the first move
        self.limits.check_motion(speed, acceleration)
        self.limits.check_motion(joint_speed, joint_acceleration, joint=True)
        self.speed, self.acceleration = float(speed), float(acceleration)
        self.joint_speed, self.joint_acceleration = float(joint_speed), float(joint_acceleration)

    # ---------------------------------------------------------------------- interface

    def current_pose(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def check_move(self, T_base_tcp: np.ndarray, speed: float | None = None,
                   acceleration: float | None = None, linear: bool = True
                   ) -> tuple[np.ndarray, float, float]:
        """The checks of :meth:`move_to` without moving: (pose, speed, acceleration)."""
        if linear:
            v = self.speed if speed is None else float(speed)
            a = self.acceleration if acceleration is None else float(acceleration)
        else:
            v = self.joint_speed if speed is None else float(speed)
            a = self.joint_acceleration if acceleration is None else float(acceleration)
        self.limits.check_motion(v, a, joint=not linear)
        return self.limits.check_pose(T_base_tcp), v, a

    def move_to(self, T_base_tcp: np.ndarray, *, speed: float | None = None,
                acceleration: float | None = None, linear: bool = True) -> None:
        """Move the TCP to ``T_base_tcp`` after the safety checks (raises SafetyError).

        ``speed``/``acceleration`` are tool-space (m/s, m/s²) for linear moves and of the
        leading joint (rad/s, rad/s²) for joint moves; default: the robot's defaults.
        """
        T, v, a = self.check_move(T_base_tcp, speed, acceleration, linear)
        self._move_to(T, v, a, linear)

    # ------------------------------------------------------------------ streaming

    #: whether the robot streams setpoints (:meth:`servo_to`); the closed-loop approach
    #: (``LoopConfig.closed_loop``) refuses a robot without it before anything moves
    can_servo: bool = False

    def check_servo(self, T_base_tcp: np.ndarray, dt: float, speed: float | None = None
                    ) -> np.ndarray:
        """The checks of :meth:`servo_to` without moving: the pose (:meth:`SafetyLimits.
        check_pose`), ``dt`` and ``speed``, and the step from the current pose — its
        distance over ``dt`` must not exceed ``max_speed``, its rotation over ``dt`` not
        ``max_joint_speed`` (the wrist's) — so a jump of the target (a grasp followed that
        moved) never becomes a fast motion.  Returns the checked pose."""
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)) \
                or not np.isfinite(dt) or not 0.0 < float(dt) <= 1.0:
            raise SafetyError(f"refused servo step: dt must be a finite number of seconds in "
                              f"(0, 1], got {dt!r}")
        dt = float(dt)
        v = self.speed if speed is None else float(speed)
        self.limits.check_motion(v, self.acceleration)
        T = self.limits.check_pose(T_base_tcp, "servo target")
        here = self.current_pose()
        step = float(np.linalg.norm(T[:3, 3] - here[:3, 3]))
        if step / dt > self.limits.max_speed * (1 + 1e-9):
            raise SafetyError(
                f"refused servo step: {step * 1000:.1f} mm in {dt * 1000:.0f} ms is "
                f"{step / dt:.3f} m/s, above the speed limit max_speed "
                f"{self.limits.max_speed:g} m/s")
        c = (np.trace(here[:3, :3].T @ T[:3, :3]) - 1.0) / 2.0
        turn = float(np.arccos(np.clip(c, -1.0, 1.0)))
        if turn / dt > self.limits.max_joint_speed * (1 + 1e-9):
            raise SafetyError(
                f"refused servo step: a {np.degrees(turn):.1f}° turn in {dt * 1000:.0f} ms is "
                f"{turn / dt:.3f} rad/s, above max_joint_speed "
                f"{self.limits.max_joint_speed:g} rad/s")
        return T

    def servo_to(self, T_base_tcp: np.ndarray, dt: float, *, speed: float | None = None
                 ) -> None:
        """Stream one setpoint: the controller moves the TCP towards ``T_base_tcp`` for
        ``dt`` seconds and returns without waiting for it (real-time servoing, UR
        ``servoL``).  Checked first (:meth:`check_servo`: the pose's limits, and the step
        from the current pose at most ``max_speed`` × ``dt``); raises SafetyError, nothing
        moves.  End a stream with :meth:`servo_stop`.  A robot without streaming
        (:attr:`can_servo` false) raises RobotError before any check."""
        if not self.can_servo:
            raise RobotError(f"{type(self).__name__} cannot stream setpoints (servo_to): "
                             "the closed-loop approach needs a robot that can")
        T = self.check_servo(T_base_tcp, dt, speed)
        self._servo_to(T, float(dt))

    def servo_stop(self) -> None:
        """End a stream of :meth:`servo_to` setpoints (the controller decelerates)."""
        if self.can_servo:
            self._servo_stop()

    def open_gripper(self, width_m: float | None = None) -> float:
        w = self.limits.clamp_width(width_m)
        self._gripper_move(w)
        return w

    def close_gripper(self, width_m: float = 0.0, force: float | None = None) -> float | None:
        w = self.limits.clamp_width(width_m)
        if force is not None and not 0 <= float(force) <= 1:
            raise SafetyError(f"refused: gripper force is a fraction in [0, 1], got {force}")
        return self._gripper_close(w, force)

    def gripper_width(self) -> float | None:
        """The measured opening (m), or None for a gripper without feedback."""
        return None

    def close(self) -> None:
        pass

    def __enter__(self) -> GuardedRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------- to implement

    def _move_to(self, T: np.ndarray, speed: float, acceleration: float,
                 linear: bool) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _servo_to(self, T: np.ndarray, dt: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _servo_stop(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _gripper_move(self, width_m: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _gripper_close(self, width_m: float,
                       force: float | None) -> float | None:  # pragma: no cover - abstract
        raise NotImplementedError


class DryRunRobot(GuardedRobot):
    """A robot that checks and logs every command and moves nothing.

    Its pose follows the commands (starting at ``home``; a streamed ``servo_to`` setpoint is
    recorded as ``servoL`` and reached at once), so the loop runs end to end; every
    command is appended to :attr:`actions` (dicts) and logged on ``egagrasp.robot``.
    ``close_gripper`` returns None: a dry run cannot tell whether something was grasped.
    """

    def __init__(self, limits: SafetyLimits | None = None, home: np.ndarray | None = None,
                 **motion: float) -> None:
        super().__init__(limits, **motion)
        if home is None:
            lo, hi = np.asarray(self.limits.workspace_min), np.asarray(self.limits.workspace_max)
            c = (lo + hi) / 2
            home = top_down(c[0], c[1], max(self.limits.floor_z, hi[2] - 0.1))
        self._pose = self.limits.check_pose(home, "home pose")
        self.width = self.limits.max_width_m
        self.actions: list[dict[str, Any]] = []

    def current_pose(self) -> np.ndarray:
        return self._pose.copy()

    def _record(self, action: str, **info: Any) -> None:
        self.actions.append({"action": action, **info})
        log.info("dry-run: would %s %s", action,
                 " ".join(f"{k}={v}" for k, v in info.items()))

    def _move_to(self, T: np.ndarray, speed: float, acceleration: float, linear: bool) -> None:
        self._record("moveL" if linear else "moveJ", pose=[round(v, 4) for v in to_pose_vector(T)],
                     speed=speed, acceleration=acceleration)
        self._pose = T.copy()

    can_servo = True

    def _servo_to(self, T: np.ndarray, dt: float) -> None:
        self._record("servoL", pose=[round(v, 4) for v in to_pose_vector(T)], dt=round(dt, 4))
        self._pose = T.copy()

    def _servo_stop(self) -> None:
        self._record("servoStop")

    def _gripper_move(self, width_m: float) -> None:
        self._record("open_gripper", width_m=round(width_m, 4))
        self.width = width_m

    def _gripper_close(self, width_m: float, force: float | None) -> float | None:
        self._record("close_gripper", width_m=round(width_m, 4), force=force)
        self.width = width_m
        return None
