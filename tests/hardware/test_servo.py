"""Streaming motion (``servo_to``/``servo_stop``, issue 26): the checks every robot shares,
the dry run's and the UR's commands, and the closed loop's refusal of a robot without it."""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.hardware.poses import to_pose_vector
from egagrasp.hardware.protocols import Robot, supports_streaming
from egagrasp.hardware.robot import (
    DryRunRobot,
    GuardedRobot,
    RobotError,
    SafetyError,
    SafetyLimits,
    top_down,
)
from egagrasp.hardware.ur import URRobot, check_ur_options

LIMITS = SafetyLimits(workspace_min=(-0.5, -0.5, 0.0), workspace_max=(0.5, 0.5, 0.6),
                      max_speed=0.25)


def test_dry_run_servo_records_servol_and_its_pose_follows():
    robot = DryRunRobot(LIMITS, home=top_down(0.0, 0.0, 0.4))
    assert supports_streaming(robot) and isinstance(robot, Robot)
    target = top_down(0.01, 0.0, 0.4)  # 10 mm in 50 ms = 0.2 m/s
    robot.servo_to(target, 0.05)
    robot.servo_to(top_down(0.02, 0.0, 0.4), 0.05, speed=0.2)
    robot.servo_stop()
    assert [a["action"] for a in robot.actions] == ["servoL", "servoL", "servoStop"]
    assert robot.actions[0]["pose"] == [round(v, 4) for v in to_pose_vector(target)]
    assert robot.actions[0]["dt"] == 0.05
    np.testing.assert_allclose(robot.current_pose(), top_down(0.02, 0.0, 0.4))


def test_servo_refuses_a_pose_outside_the_limits_and_a_fast_step():
    robot = DryRunRobot(LIMITS, home=top_down(0.45, 0.0, 0.4))
    with pytest.raises(SafetyError, match="workspace"):
        robot.servo_to(top_down(0.51, 0.0, 0.4), 0.5)
    # 20 mm in 50 ms = 0.4 m/s > max_speed 0.25: a jump of the target never moves fast
    with pytest.raises(SafetyError, match=r"0\.400 m/s.*max_speed 0\.25 m/s"):
        robot.servo_to(top_down(0.43, 0.0, 0.4), 0.05)
    with pytest.raises(SafetyError, match="max_joint_speed"):  # a 90° flick of the wrist
        robot.servo_to(top_down(0.45, 0.0, 0.4, yaw=np.pi / 2), 0.05)
    with pytest.raises(SafetyError, match="dt"):
        robot.servo_to(top_down(0.45, 0.0, 0.4), 0.0)
    with pytest.raises(SafetyError, match="speed"):  # above the cap
        robot.servo_to(top_down(0.45, 0.0, 0.4), 0.05, speed=0.3)
    assert robot.actions == []  # nothing was sent
    robot.servo_to(top_down(0.44, 0.0, 0.4), 0.05)  # 0.2 m/s: fine
    assert robot.actions[-1]["action"] == "servoL"


class _NoStream(GuardedRobot):
    """A robot with blocking moves only."""

    def current_pose(self) -> np.ndarray:
        return top_down(0.0, 0.0, 0.4)


def test_a_robot_without_streaming_fails_at_the_start_of_a_closed_loop_run(tmp_path):
    from egagrasp.pipeline.loop import GraspLoop, LoopConfig

    robot = _NoStream(LIMITS)
    assert not supports_streaming(robot)
    with pytest.raises(RobotError, match="cannot stream"):
        robot.servo_to(top_down(0.0, 0.0, 0.4), 0.05)
    robot.servo_stop()  # a no-op

    class Camera:
        intrinsics = CameraIntrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)

        def read(self):  # pragma: no cover - never reached
            raise AssertionError("the loop must refuse before reading a frame")

    with pytest.raises(RobotError, match=r"closed_loop needs a robot that streams.*_NoStream"):
        GraspLoop(Camera(), object(), robot, tmp_path / "run",
                  config=LoopConfig(closed_loop=True))
    assert not (tmp_path / "run" / "attempts.jsonl").exists()


def test_loop_config_closed_loop_options_are_range_checked():
    from egagrasp.pipeline.cell import LoopConfig

    c = LoopConfig.from_dict({"closed_loop": True, "closed_loop_hz": 10,
                              "closed_loop_start": [0.3, 0.0, 0.4]})
    assert c.closed_loop and c.closed_loop_hz == 10.0
    assert c.to_dict()["closed_loop_start"][:3] == pytest.approx([0.3, 0.0, 0.4])
    for bad, match in (({"closed_loop": 1}, "closed_loop must be true or false"),
                       ({"closed_loop_hz": 0}, "closed_loop_hz"),
                       ({"closed_loop_hz": 500}, "closed_loop_hz"),
                       ({"closed_loop_timeout_s": float("nan")}, "closed_loop_timeout_s")):
        with pytest.raises(ValueError, match=match):
            LoopConfig.from_dict(bad)


class _Control:
    def __init__(self, receive):
        self.calls, self.receive = [], receive

    def isPoseWithinSafetyLimits(self, pose):  # noqa: N802 - ur_rtde's names
        return True

    def servoL(self, pose, speed, acceleration, time, lookahead_time, gain):  # noqa: N802
        self.calls.append(("servoL", list(pose), speed, acceleration, time, lookahead_time,
                           gain))
        self.receive.pose = list(pose)
        return True

    def servoStop(self, a=10.0):  # noqa: N802
        self.calls.append(("servoStop", a))
        return True


class _Receive:
    def __init__(self, pose):
        self.pose = pose

    def getActualTCPPose(self):  # noqa: N802
        return list(self.pose)


def test_ur_servo_sends_servol_with_its_lookahead_and_gain():
    receive = _Receive(to_pose_vector(top_down(0.0, 0.0, 0.4)))
    control = _Control(receive)
    robot = URRobot("192.0.2.1", LIMITS, gripper="none", control=control, receive=receive,
                    servo_lookahead_time=0.05, servo_gain=500)
    robot.servo_to(top_down(0.005, 0.0, 0.4), 0.05)
    robot.servo_to(top_down(0.01, 0.0, 0.4), 0.05)
    robot.servo_stop()
    (name, pose, v, a, t, look, gain), *_ = control.calls
    assert (name, v, a, t, look, gain) == ("servoL", 0.0, 0.0, 0.05, 0.05, 500.0)
    assert pose == pytest.approx(to_pose_vector(top_down(0.005, 0.0, 0.4)))
    assert control.calls[-1] == ("servoStop", LIMITS.max_acceleration)
    with pytest.raises(SafetyError, match="max_speed"):
        robot.servo_to(top_down(0.1, 0.0, 0.4), 0.05)
    with pytest.raises(ValueError, match="servo_gain"):
        check_ur_options({"servo_gain": 50}, LIMITS)
    with pytest.raises(ValueError, match="servo_lookahead_time"):
        check_ur_options({"servo_lookahead_time": 0.5}, LIMITS)
