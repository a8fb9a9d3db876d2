"""Universal Robots arm over RTDE (``ur-rtde``) and the Robotiq gripper's socket protocol.

>>> robot = URRobot("192.168.1.10", limits=SafetyLimits.from_file("limits.json"))
>>> robot.move_to(T_base_tcp)          # checked against the limits, then moveL
>>> robot.close_gripper()              # Robotiq over port 63352; measured opening in m

``ur_rtde`` is imported only when a :class:`URRobot` is created without injected interfaces
(``pip install 'egagrasp[robot]'``), so this module imports without it.  The RTDE control,
receive and IO interfaces can be injected (``control=``, ``receive=``, ``io=``) — the tests do
that with fakes that record the command sequence.

Gripper options (``gripper=``):

* ``"robotiq"`` — a Robotiq 2F-85/2F-140 (or Hand-E) driven through the socket server that the
  Robotiq URCap runs on the controller, TCP port 63352, a line-based text protocol: ``SET ACT
  1`` (activate), ``SET GTO 1`` (go to), ``SET POS n`` (0 = open … 255 = closed), ``SET SPE n``,
  ``SET FOR n`` (0–255), each answered ``ack``; ``GET POS`` / ``GET STA`` / ``GET OBJ`` /
  ``GET PRE`` / ``GET FLT`` answered ``POS 123`` etc.  ``STA 3`` = activated; ``PRE`` echoes
  the position request once the gripper has taken it; ``OBJ``: 0 moving, 1/2 stopped on an
  object while opening/closing, 3 reached the requested position.
* ``"tool-io"`` — a gripper switched by a tool digital output (``setToolDigitalOut``): open
  and close only, no width, no feedback.
* ``"none"`` or any object with ``move(width_m)`` and ``grasp(width_m, force)`` methods.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from egagrasp.errors import require

from .poses import from_pose_vector, to_pose_vector
from .robot import GuardedRobot, RobotError, SafetyError, SafetyLimits, _number

__all__ = ["RobotiqGripper", "ToolIOGripper", "URPoseReader", "URRobot", "check_ur_options"]

#: Options of :class:`URRobot` a cell file's ``ur`` section may set.
UR_OPTIONS = ("speed", "acceleration", "joint_speed", "joint_acceleration", "gripper",
              "gripper_options", "tcp_offset", "check_reachable", "servo_lookahead_time",
              "servo_gain")

#: ranges ur_rtde accepts for ``servoL``'s ``lookahead_time`` (s) and ``gain``
SERVO_LOOKAHEAD_RANGE = (0.03, 0.2)
SERVO_GAIN_RANGE = (100.0, 2000.0)


def check_ur_options(options: dict[str, Any], limits: SafetyLimits) -> None:
    """Validate :class:`URRobot` options against ``limits`` without connecting (ValueError
    naming the key): known keys only; default speeds/accelerations finite, positive and
    within the caps; Robotiq ``stroke_m`` in (0, 0.3] m and not below ``max_width_m`` (the
    limits must not promise an opening the gripper lacks), speed/force fractions in [0, 1];
    ``tcp_offset`` six finite numbers with the flange → TCP distance ≤ 0.5 m."""
    if not isinstance(options, dict):
        raise ValueError(f"the UR options must be an object, got {type(options).__name__}")
    unknown = sorted(set(options) - set(UR_OPTIONS))
    if unknown:
        raise ValueError(f"unknown UR option(s) {unknown}; known: {list(UR_OPTIONS)}")
    for name, joint in (("speed", False), ("acceleration", False), ("joint_speed", True),
                        ("joint_acceleration", True)):
        if name in options:
            cap = getattr(limits, "max_" + name)
            _number(options[name], name, 0.0, cap, "rad/s" if joint else "m/s", True)
    gripper = options.get("gripper", "robotiq")
    g_opts = options.get("gripper_options") or {}
    if not isinstance(g_opts, dict):
        raise ValueError("gripper_options must be an object")
    if gripper == "robotiq":
        stroke = _number(g_opts.get("stroke_m", 0.14), "gripper_options.stroke_m", 0.0, 0.3,
                         "m", True)
        if limits.max_width_m > stroke + 1e-9:
            raise ValueError(f"safety max_width_m {limits.max_width_m:g} m exceeds the "
                             f"gripper's stroke gripper_options.stroke_m {stroke:g} m")
        for k in ("speed", "force"):
            if k in g_opts:
                _number(g_opts[k], f"gripper_options.{k}", 0.0, 1.0, "fraction")
        if "timeout" in g_opts:
            _number(g_opts["timeout"], "gripper_options.timeout", 0.0, 60.0, "s", True)
    elif gripper == "tool-io":
        if "settle_s" in g_opts:
            _number(g_opts["settle_s"], "gripper_options.settle_s", 0.0, 10.0, "s")
    tcp = options.get("tcp_offset")
    if tcp is not None:
        if isinstance(tcp, (str, bytes)) or not hasattr(tcp, "__len__") or len(tcp) != 6:
            raise ValueError(f"tcp_offset must be [x, y, z, rx, ry, rz], got {tcp!r}")
        xyz = [_number(v, f"tcp_offset[{i}]", -0.5, 0.5, "m") for i, v in enumerate(tcp[:3])]
        for i, v in enumerate(tcp[3:], 3):
            _number(v, f"tcp_offset[{i}]", -2 * np.pi, 2 * np.pi, "rad")
        if float(np.linalg.norm(xyz)) > 0.5:
            raise ValueError(f"tcp_offset puts the TCP {np.linalg.norm(xyz):.3f} m from the "
                             "flange (at most 0.5 m)")
    if options.get("servo_lookahead_time") is not None:
        _number(options["servo_lookahead_time"], "servo_lookahead_time",
                *SERVO_LOOKAHEAD_RANGE, "s")
    if options.get("servo_gain") is not None:
        _number(options["servo_gain"], "servo_gain", *SERVO_GAIN_RANGE, "")
    if "check_reachable" in options and not isinstance(options["check_reachable"], bool):
        raise ValueError(f"check_reachable must be true or false, got "
                         f"{options['check_reachable']!r}")

log = logging.getLogger("egagrasp.robot")


# ---------------------------------------------------------------------------- grippers


class RobotiqGripper:
    """Client of the Robotiq URCap's gripper socket (TCP 63352 on the robot controller).

    Args:
        host: the robot controller's address.
        port: 63352 (the URCap's default).
        stroke_m: opening at position 0 (0.085 for a 2F-85, 0.14 for a 2F-140).
        open_pos, closed_pos: raw positions of fully open / fully closed (see
            :meth:`auto_calibrate`); the width is linear in between.
        speed, force: defaults as fractions in [0, 1] (mapped to 0–255).
        timeout: socket and motion timeout (s).
        connection: an already connected socket-like object (tests).
    """

    PORT = 63352

    def __init__(self, host: str, port: int = PORT, stroke_m: float = 0.14, open_pos: int = 0,
                 closed_pos: int = 255, speed: float = 1.0, force: float = 0.5,
                 timeout: float = 5.0, connection: Any = None) -> None:
        self.host, self.port = host, int(port)
        self.stroke_m, self.open_pos, self.closed_pos = float(stroke_m), int(open_pos), int(closed_pos)
        self.speed, self.force, self.timeout = float(speed), float(force), float(timeout)
        self._sock = connection
        self._buf = b""
        self._lock = threading.Lock()

    # --------------------------------------------------------------------- protocol

    def connect(self) -> RobotiqGripper:
        if self._sock is None:
            try:
                self._sock = socket.create_connection((self.host, self.port), self.timeout)
            except OSError as exc:
                raise RobotError(f"cannot reach the Robotiq gripper socket at {self.host}:"
                                 f"{self.port} ({exc}); is the Robotiq URCap installed and "
                                 "the gripper connected?") from exc
            self._sock.settimeout(self.timeout)
        return self

    def _command(self, line: str) -> str:
        self.connect()
        with self._lock:
            self._sock.sendall((line + "\n").encode("ascii"))
            while b"\n" not in self._buf:
                try:
                    chunk = self._sock.recv(1024)
                except OSError as exc:
                    raise RobotError(f"Robotiq gripper: no answer to {line!r} ({exc})") from exc
                if not chunk:
                    raise RobotError(f"Robotiq gripper closed the connection after {line!r}")
                self._buf += chunk
            reply, self._buf = self._buf.split(b"\n", 1)
        return reply.decode("ascii", "replace").strip()

    def set(self, **values: int) -> None:
        """``SET K1 v1 K2 v2 …`` (keys such as ACT, GTO, POS, SPE, FOR); expects ``ack``."""
        line = "SET " + " ".join(f"{k.upper()} {int(v)}" for k, v in values.items())
        reply = self._command(line)
        if reply != "ack":
            raise RobotError(f"Robotiq gripper refused {line!r}: {reply!r}")

    def get(self, key: str) -> int:
        """``GET KEY`` → its integer value."""
        key = key.upper()
        reply = self._command(f"GET {key}")
        parts = reply.split()
        if len(parts) != 2 or parts[0] != key:
            raise RobotError(f"Robotiq gripper: unexpected answer {reply!r} to 'GET {key}'")
        return int(parts[1])

    # ----------------------------------------------------------------------- actions

    def activate(self, reset: bool = False) -> None:
        """Activate (``SET ACT 1``, ``SET GTO 1``), waiting for ``STA 3``; ``reset`` clears
        a fault first (``SET ACT 0``)."""
        if reset or self.get("STA") != 3:
            if reset:
                self.set(ACT=0)
            self.set(ACT=1)
            self._wait(lambda: self.get("STA") == 3, "activation (STA 3)")
        self.set(GTO=1)

    def auto_calibrate(self) -> tuple[int, int]:
        """Move fully open and fully closed (nothing between the fingers!) and record the
        raw positions reached, so widths map exactly; returns (open_pos, closed_pos)."""
        self._goto_raw(0, 1.0, 0.0)
        self.open_pos = self.get("POS")
        self._goto_raw(255, 1.0, 0.0)
        self.closed_pos = self.get("POS")
        self._goto_raw(0, 1.0, 0.0)
        if self.closed_pos <= self.open_pos:
            raise RobotError(f"Robotiq calibration failed: open {self.open_pos}, closed "
                             f"{self.closed_pos}")
        return self.open_pos, self.closed_pos

    def width_to_pos(self, width_m: float) -> int:
        f = 1.0 - float(np.clip(width_m / self.stroke_m, 0.0, 1.0))
        return int(round(self.open_pos + f * (self.closed_pos - self.open_pos)))

    def pos_to_width(self, pos: int) -> float:
        f = (pos - self.open_pos) / max(self.closed_pos - self.open_pos, 1)
        return float(np.clip(1.0 - f, 0.0, 1.0) * self.stroke_m)

    def width(self) -> float:
        """Current opening (m)."""
        return self.pos_to_width(self.get("POS"))

    def _wait(self, done, what: str) -> None:
        t_end = time.monotonic() + self.timeout
        while not done():
            if time.monotonic() > t_end:
                raise RobotError(f"Robotiq gripper: timed out waiting for {what} "
                                 f"(fault FLT {self.get('FLT')})")
            time.sleep(0.02)

    def _goto_raw(self, pos: int, speed: float, force: float) -> int:
        """Go to raw position; returns the final OBJ status (1/2 = object, 3 = reached)."""
        self.set(POS=pos, SPE=round(255 * np.clip(speed, 0, 1)),
                 FOR=round(255 * np.clip(force, 0, 1)), GTO=1)
        # OBJ still describes the previous move until the gripper has taken the request:
        # wait for the echo of the requested position (PRE) first, then for OBJ ≠ 0
        self._wait(lambda: self.get("PRE") == pos, f"the position request {pos} (PRE)")
        status: list[int] = []
        self._wait(lambda: status.append(self.get("OBJ")) or status[-1] != 0,
                   f"the move to position {pos} (OBJ ≠ 0)")
        return status[-1]

    def move(self, width_m: float, speed: float | None = None,
             force: float | None = None) -> float:
        """Go to an opening (m); returns the opening reached."""
        self._goto_raw(self.width_to_pos(width_m), self.speed if speed is None else speed,
                       self.force if force is None else force)
        return self.width()

    def grasp(self, width_m: float = 0.0, force: float | None = None) -> float:
        """Close towards ``width_m`` until contact; returns the measured opening (m) (about
        ``width_m`` when nothing was caught)."""
        return self.move(width_m, force=force)

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None


class ToolIOGripper:
    """A gripper switched by a tool digital output (``RTDEIOInterface.setToolDigitalOut``).

    Args:
        io: an ``rtde_io.RTDEIOInterface``.
        output: tool output number (0 or 1).
        close_level: the signal level that closes the gripper.
        settle_s: time to wait after switching (s).
    """

    def __init__(self, io: Any, output: int = 0, close_level: bool = True,
                 settle_s: float = 0.5) -> None:
        self.io, self.output, self.close_level, self.settle_s = io, int(output), close_level, settle_s

    def _set(self, level: bool) -> None:
        if not self.io.setToolDigitalOut(self.output, bool(level)):
            raise RobotError(f"setToolDigitalOut({self.output}, {level}) failed")
        time.sleep(self.settle_s)

    def move(self, width_m: float) -> None:
        """Open (the width cannot be set with a binary output)."""
        self._set(not self.close_level)

    def grasp(self, width_m: float = 0.0, force: float | None = None) -> None:
        self._set(self.close_level)
        return None

    def close(self) -> None:
        pass


class _NoGripper:
    def move(self, width_m: float) -> None:
        log.info("no gripper configured: ignoring open to %.3f m", width_m)

    def grasp(self, width_m: float = 0.0, force: float | None = None) -> None:
        log.info("no gripper configured: ignoring close")

    def close(self) -> None:
        pass


# -------------------------------------------------------------------------------- robot


class URRobot(GuardedRobot):
    """A UR arm (UR3/5/10, CB3 or e-Series) over RTDE, with a parallel gripper.

    Args:
        host: the controller's IP address or host name.
        limits: :class:`SafetyLimits` checked before every motion.
        speed, acceleration: default ``moveL`` tool speed (m/s) and acceleration (m/s²).
        joint_speed, joint_acceleration: defaults of ``moveJ`` (rad/s, rad/s²).
        gripper: ``"robotiq"``, ``"tool-io"``, ``"none"`` or a gripper object (module doc).
        gripper_options: keyword arguments of :class:`RobotiqGripper` / :class:`ToolIOGripper`.
        tcp_offset: if given, ``setTcp`` with this pose ``[x, y, z, rx, ry, rz]`` (flange →
            TCP); otherwise the TCP configured on the teach pendant is used.
        check_reachable: also ask the controller (``isPoseWithinSafetyLimits``) before a move
            (and before each streamed setpoint).
        servo_lookahead_time, servo_gain: ``servoL``'s smoothing look-ahead (s, 0.03–0.2)
            and proportional gain (100–2000) of the closed-loop approach's streamed
            setpoints (:meth:`servo_to`); ur_rtde's example values 0.1 s and 300.
        control, receive, io: injected RTDE interfaces (tests); created from ``host`` if None.
    """

    def __init__(self, host: str, limits: SafetyLimits | None = None, *, speed: float = 0.1,
                 acceleration: float = 0.5, joint_speed: float = 0.5,
                 joint_acceleration: float = 0.8, gripper: str | Any = "robotiq",
                 gripper_options: dict[str, Any] | None = None,
                 tcp_offset: Sequence[float] | None = None, check_reachable: bool = True,
                 servo_lookahead_time: float = 0.1, servo_gain: float = 300.0,
                 control: Any = None, receive: Any = None, io: Any = None) -> None:
        limits = limits or SafetyLimits()
        opts = {"speed": speed, "acceleration": acceleration, "joint_speed": joint_speed,
                "joint_acceleration": joint_acceleration, "gripper": gripper,
                "gripper_options": dict(gripper_options or {}), "tcp_offset": tcp_offset,
                "check_reachable": check_reachable,
                "servo_lookahead_time": servo_lookahead_time, "servo_gain": servo_gain}
        try:  # before connecting: a bad configuration never reaches the controller
            check_ur_options({**opts, "gripper": gripper if isinstance(gripper, str)
                              else "object"}, limits)
        except ValueError as exc:
            raise SafetyError(f"refused UR configuration: {exc}") from None
        super().__init__(limits, speed=speed, acceleration=acceleration,
                         joint_speed=joint_speed, joint_acceleration=joint_acceleration)
        self.host = host
        try:
            if control is None:
                control = require("rtde_control", "robot").RTDEControlInterface(host)
            if receive is None:
                receive = require("rtde_receive", "robot").RTDEReceiveInterface(host)
        except RuntimeError as exc:  # ur_rtde raises RuntimeError when it cannot connect
            raise RobotError(f"cannot connect to the UR controller at {host} over RTDE "
                             f"({exc}); is it on, in remote control and reachable?") from exc
        self.control, self.receive = control, receive
        self._io = io
        self.check_reachable = check_reachable
        self.servo_lookahead_time, self.servo_gain = float(servo_lookahead_time), \
            float(servo_gain)
        self._servo_last: float | None = None  # monotonic time of the last setpoint
        if tcp_offset is not None:
            if not self.control.setTcp([float(v) for v in tcp_offset]):
                raise RobotError(f"setTcp({list(tcp_offset)}) failed")
        self.gripper = self._make_gripper(gripper, dict(gripper_options or {}))

    def _make_gripper(self, gripper: str | Any, options: dict[str, Any]) -> Any:
        if not isinstance(gripper, str):
            return gripper
        if gripper == "robotiq":
            g = RobotiqGripper(self.host, **options)
            g.activate()
            return g
        if gripper == "tool-io":
            if self._io is None:
                self._io = require("rtde_io", "robot").RTDEIOInterface(self.host)
            return ToolIOGripper(self._io, **options)
        if gripper == "none":
            return _NoGripper()
        raise ValueError(f"gripper must be 'robotiq', 'tool-io', 'none' or an object, got "
                         f"{gripper!r}")

    # ------------------------------------------------------------------------ state

    def current_pose(self) -> np.ndarray:
        return from_pose_vector(self.receive.getActualTCPPose())

    def joint_positions(self) -> list[float]:
        return [float(q) for q in self.receive.getActualQ()]

    def _check_state(self) -> None:
        for name, what in (("isEmergencyStopped", "emergency stop"),
                           ("isProtectiveStopped", "protective stop")):
            fn = getattr(self.receive, name, None)
            if fn is not None and fn():
                raise RobotError(f"the robot is in {what}: clear it on the teach pendant first")

    # ------------------------------------------------------------------------ motion

    def _move_to(self, T: np.ndarray, speed: float, acceleration: float, linear: bool) -> None:
        self._check_state()
        pose = to_pose_vector(T)
        if self.check_reachable and not self.control.isPoseWithinSafetyLimits(pose):
            raise RobotError(f"the controller reports pose {np.round(pose, 4).tolist()} "
                             "unreachable or outside its own safety limits")
        if linear:
            ok = self.control.moveL(pose, speed, acceleration)
        else:
            ok = self.control.moveJ_IK(pose, speed, acceleration)
        if not ok:
            raise RobotError(f"{'moveL' if linear else 'moveJ_IK'} to "
                             f"{np.round(pose, 4).tolist()} failed (protective stop, "
                             "unreachable pose or lost connection)")

    def move_joints(self, q: Sequence[float], speed: float | None = None,
                    acceleration: float | None = None) -> None:
        """``moveJ`` to joint positions (rad); the forward-kinematics TCP pose is checked."""
        q = [float(v) for v in q]
        if len(q) != 6:
            raise ValueError(f"a UR has 6 joints, got {len(q)} positions")
        T = from_pose_vector(self.control.getForwardKinematics(q))
        _, v, a = self.check_move(T, speed, acceleration, linear=False)
        self._check_state()
        if not self.control.moveJ(q, v, a):
            raise RobotError(f"moveJ to {np.round(q, 4).tolist()} failed")

    def stop(self) -> None:
        """Decelerate to a stop."""
        if self._servo_last is not None:
            self._servo_stop()
        self.control.stopL(self.limits.max_acceleration)

    # --------------------------------------------------------------------- streaming

    can_servo = True

    def _servo_to(self, T: np.ndarray, dt: float) -> None:
        """``servoL(pose, 0, 0, dt, lookahead_time, gain)`` (ur_rtde ignores speed and
        acceleration of servoL: the step check of :meth:`check_servo` bounds the speed).
        Setpoints are sent at most every ``dt`` seconds: a caller faster than ``dt`` waits
        here, so the controller's target is never more than one checked step ahead."""
        self._check_state()
        pose = to_pose_vector(T)
        if self.check_reachable and not self.control.isPoseWithinSafetyLimits(pose):
            raise RobotError(f"the controller reports servo target {np.round(pose, 4).tolist()}"
                             " unreachable or outside its own safety limits")
        if self._servo_last is not None:
            wait = self._servo_last + dt - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        self._servo_last = time.monotonic()
        if not self.control.servoL(pose, 0.0, 0.0, dt, self.servo_lookahead_time,
                                   self.servo_gain):
            raise RobotError(f"servoL to {np.round(pose, 4).tolist()} failed (protective "
                             "stop, unreachable pose or lost connection)")

    def _servo_stop(self) -> None:
        """``servoStop`` decelerating at ``max_acceleration`` (as :meth:`stop`)."""
        self._servo_last = None
        if not self.control.servoStop(self.limits.max_acceleration):
            raise RobotError("servoStop failed")

    # ----------------------------------------------------------------------- gripper

    def _gripper_move(self, width_m: float) -> None:
        self.gripper.move(width_m)

    def _gripper_close(self, width_m: float, force: float | None) -> float | None:
        return self.gripper.grasp(width_m, force)

    def gripper_width(self) -> float | None:
        fn = getattr(self.gripper, "width", None)
        return None if fn is None else fn()

    def close(self) -> None:
        """Stop the RTDE script and disconnect (the gripper socket too)."""
        for fn in (getattr(self.control, "stopScript", None),
                   getattr(self.control, "disconnect", None),
                   getattr(self.receive, "disconnect", None),
                   getattr(self.gripper, "close", None),
                   getattr(self._io, "disconnect", None)):
            if fn is not None:
                try:
                    fn()
                except Exception as exc:  # closing must not mask the error that led here
                    log.warning("UR close: %s", exc)


class URPoseReader:
    """Read-only access to a UR's TCP pose (``RTDEReceiveInterface`` only: it never takes
    control, so the arm can be jogged or put in freedrive on the teach pendant meanwhile)."""

    def __init__(self, host: str, receive: Any = None) -> None:
        if receive is None:
            try:
                receive = require("rtde_receive", "robot").RTDEReceiveInterface(host)
            except RuntimeError as exc:
                raise RobotError(f"cannot connect to the UR controller at {host} over RTDE "
                                 f"({exc})") from exc
        self.host, self.receive = host, receive

    def current_pose(self) -> np.ndarray:
        return from_pose_vector(self.receive.getActualTCPPose())

    def close(self) -> None:
        fn = getattr(self.receive, "disconnect", None)
        if fn is not None:
            fn()
