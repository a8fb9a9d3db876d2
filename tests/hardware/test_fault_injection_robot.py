"""Fault injection, robot side: corrupted cell files and corrupted grasps, built on the fly.

Every unsafe cell file must be refused by :func:`egagrasp.pipeline.loop.read_cell` — naming
the file and the key — before any robot exists, so neither the dry-run robot nor ``URRobot``
on the fake RTDE interfaces of ``test_ur.py`` records a motion.  Every unsafe grasp must be
refused before any motion of its attempt and the loop must go on to the next-ranked grasp.
A clean cell and clean grasps are run through the same harness as controls: they *do*
move, so the harness sees motion when there is some.
"""

from __future__ import annotations

import argparse
import json
import logging

import numpy as np
import pytest
from test_ur import FakeControl, FakeGripper, FakeReceive

from egagrasp.camera import CameraIntrinsics, GraspPose
from egagrasp.hardware.poses import from_pose_vector
from egagrasp.hardware.protocols import make_frame
from egagrasp.hardware.robot import DryRunRobot, SafetyError, SafetyLimits, top_down
from egagrasp.hardware.ur import URRobot
from egagrasp.pipeline.loop import GraspLoop, LoopConfig, read_cell
from egagrasp.pipeline.planner import Plan, PlannedGrasp
from helpers import set_at, write_mutated_json

pytestmark = pytest.mark.fault

MOTIONS = ("moveL", "moveJ_IK", "moveJ", "setTcp")

# ------------------------------------------------------------------------- cell files

GOOD_CELL = {
    "safety": {"workspace_min": [0.2, -0.4, 0.0], "workspace_max": [0.8, 0.4, 0.6],
               "table_z": 0.0, "floor_margin_m": 0.005, "max_speed": 0.25,
               "max_acceleration": 1.2, "max_joint_speed": 1.05,
               "max_joint_acceleration": 1.4, "min_width_m": 0.0, "max_width_m": 0.14,
               "max_tilt_deg": 30},
    "loop": {"home": [0.5, 0.0, 0.4, 3.14159, 0.0, 0.0], "place": [0.4, -0.3, 0.3],
             "approach_m": 0.1, "grasp_depth_m": 0.02, "lift_m": 0.15, "speed": 0.1,
             "joint_speed": 0.5},
    "ur": {"speed": 0.1, "acceleration": 0.5, "gripper": "robotiq",
           "gripper_options": {"stroke_m": 0.14, "force": 0.4}},
    "realsense": {"visual_preset": 3},
}


def _set(path: str, value):
    """A mutation of GOOD_CELL: ``path`` like ``safety.workspace_min.0`` (``None`` deletes
    nothing: a value of ``...`` removes the key)."""
    return lambda cell: set_at(cell, path, value)


def _literal(path: str, literal: str):
    """A cell file text whose value at ``path`` is the raw JSON token ``literal`` (NaN,
    Infinity, -Infinity, 1e999: what Python's json writes or overflows to)."""
    marker = "__FAULT__"

    def text(cell):
        return json.dumps(_set(path, marker)(cell)).replace(f'"{marker}"', literal)
    return text


# (case id, mutation of GOOD_CELL → dict or text, text the refusal must contain)
CELL_CASES = [
    # JSON's non-standard literals and overflow, at every level of the file
    ("table_z NaN", _literal("safety.table_z", "NaN"), "safety.table_z is NaN"),
    ("table_z Infinity", _literal("safety.table_z", "Infinity"), "safety.table_z is Infinity"),
    ("table_z -Infinity", _literal("safety.table_z", "-Infinity"), "safety.table_z"),
    ("max_speed Infinity", _literal("safety.max_speed", "Infinity"), "safety.max_speed"),
    ("max_width_m Infinity", _literal("safety.max_width_m", "Infinity"), "safety.max_width_m"),
    ("floor_margin_m NaN", _literal("safety.floor_margin_m", "NaN"), "safety.floor_margin_m"),
    ("max_acceleration 1e999", _literal("safety.max_acceleration", "1e999"),
     "safety.max_acceleration is 1e999"),
    ("workspace_min NaN", _literal("safety.workspace_min.0", "NaN"),
     "safety.workspace_min[0] is NaN"),
    ("home z NaN", _literal("loop.home.2", "NaN"), "loop.home[2] is NaN"),
    ("width_margin NaN", _literal("loop.width_margin_m", "NaN"), "loop.width_margin_m"),
    ("ur speed Infinity", _literal("ur.acceleration", "Infinity"), "ur.acceleration"),
    ("realsense NaN", _literal("realsense.visual_preset", "NaN"), "realsense.visual_preset"),
    # finite but out of range, wrong types
    ("floor_margin_m -1", _set("safety.floor_margin_m", -1), "floor_margin_m"),
    ("floor_margin_m 0.6", _set("safety.floor_margin_m", 0.6), "floor_margin_m"),
    ("table_z 5", _set("safety.table_z", 5.0), "table_z"),
    ("table_z -3", _set("safety.table_z", -3.0), "table_z"),
    ("table_z string", _set("safety.table_z", "0.0"), "table_z"),
    ("table_z above the box", _set("safety.table_z", 0.7), "floor"),
    ("max_speed 0", _set("safety.max_speed", 0), "max_speed"),
    ("max_speed -0.1", _set("safety.max_speed", -0.1), "max_speed"),
    ("max_speed 2", _set("safety.max_speed", 2.0), "max_speed"),
    ("max_speed true", _set("safety.max_speed", True), "max_speed"),
    ("max_acceleration 100", _set("safety.max_acceleration", 100.0), "max_acceleration"),
    ("max_joint_speed 10", _set("safety.max_joint_speed", 10.0), "max_joint_speed"),
    ("max_joint_acceleration 0", _set("safety.max_joint_acceleration", 0.0),
     "max_joint_acceleration"),
    ("max_width_m 0", _set("safety.max_width_m", 0.0), "max_width_m"),
    ("max_width_m 0.5", _set("safety.max_width_m", 0.5), "max_width_m"),
    ("min_width_m -0.01", _set("safety.min_width_m", -0.01), "min_width_m"),
    ("min_width_m > max", _set("safety.min_width_m", 0.2), "min_width_m"),
    ("max_tilt_deg 0", _set("safety.max_tilt_deg", 0.0), "max_tilt_deg"),
    ("max_tilt_deg 270", _set("safety.max_tilt_deg", 270.0), "max_tilt_deg"),
    ("box inverted", _set("safety.workspace_min.0", 0.9), "workspace_min"),
    ("box z 10 m", _set("safety.workspace_max.2", 10.0), "workspace_max[2]"),
    ("box 2 values", _set("safety.workspace_min", [0.0, 0.0]), "workspace_min"),
    ("box string", _set("safety.workspace_max", "0.8,0.4,0.6"), "workspace_max"),
    ("unknown limit", _set("safety.max_sped", 1.0), "max_sped"),
    ("safety not an object", _set("safety", [1, 2]), "safety"),
    # poses and loop options
    ("home below the table", _set("loop.home", [0.5, 0.0, -0.2]), "home pose"),
    ("home outside the box", _set("loop.home", [1.5, 0.0, 0.4]), "home pose"),
    ("home tilted 90°", _set("loop.home", [0.5, 0.0, 0.4, 0.0, 1.5708, 0.0]), "home pose"),
    ("place below the floor", _set("loop.place", [0.4, -0.3, 0.001]), "place pose"),
    ("home bools", _set("loop.home", [True, False, True]), "home"),
    ("home 4 values", _set("loop.home", [0.5, 0.0, 0.4, 0.0]), "home"),
    ("loop speed above the cap", _set("loop.speed", 0.5), "speed"),
    ("loop speed -1", _set("loop.speed", -1.0), "speed"),
    ("joint speed above the cap", _set("loop.joint_speed", 3.0), "joint_speed"),
    ("approach_m -0.1", _set("loop.approach_m", -0.1), "approach_m"),
    ("grasp_depth_m 5", _set("loop.grasp_depth_m", 5.0), "grasp_depth_m"),
    ("lift_m 9", _set("loop.lift_m", 9.0), "lift_m"),
    ("stop_on_error string", _set("loop.stop_on_error", "no"), "stop_on_error"),
    ("unknown loop option", _set("loop.hom", [0.5, 0.0, 0.4]), "hom"),
    # UR section
    ("ur speed above the cap", _set("ur.speed", 1.0), "ur: speed"),
    ("ur joint_acceleration 0", _set("ur.joint_acceleration", 0.0), "joint_acceleration"),
    ("stroke narrower than max_width", _set("ur.gripper_options.stroke_m", 0.085),
     "stroke_m"),
    ("gripper force 3", _set("ur.gripper_options.force", 3.0), "force"),
    ("tcp_offset 5 m", _set("ur.tcp_offset", [0, 0, 5.0, 0, 0, 0]), "tcp_offset"),
    ("tcp_offset 3 values", _set("ur.tcp_offset", [0, 0, 0.2]), "tcp_offset"),
    ("unknown ur option", _set("ur.sped", 0.1), "sped"),
    # the file itself
    ("unknown section", _set("robot", {}), "robot"),
    ("not an object", lambda cell: "[1, 2, 3]", "JSON object"),
    ("truncated", lambda cell: json.dumps(cell)[:40], "not valid JSON"),
]


def write_cell(tmp_path, make) -> str:
    return write_mutated_json(tmp_path / "cell.json", GOOD_CELL, make)


def start_cell(path: str, make_robot, robots: list) -> None:
    """What ``egagrasp run`` does with a cell file, up to the first grasp: read it, open
    the robot, go home, open the gripper, approach a point just above the table."""
    cell = read_cell(path)
    limits = SafetyLimits.from_dict(cell.get("safety", {}))
    loop = LoopConfig.from_dict(cell.get("loop", {}))
    robot = make_robot(limits, cell.get("ur", {}), loop.home)
    robots.append(robot)
    robot.move_to(loop.home, linear=False, speed=loop.joint_speed)
    robot.open_gripper(0.08)
    robot.move_to(top_down(0.5, 0.0, limits.floor_z + 0.002), speed=loop.speed)


def dry_run(limits, ur, home):
    return DryRunRobot(limits, home=home)


def fake_ur(limits, ur, home):
    control, receive = FakeControl(), FakeReceive()
    control.receive = receive
    opts = {k: v for k, v in ur.items() if k not in ("gripper", "gripper_options")}
    return URRobot("ur.test", limits, gripper=FakeGripper(), control=control,
                   receive=receive, **opts)


def motions(robot) -> list:
    if isinstance(robot, URRobot):
        return [c for c in robot.control.calls if c[0] in MOTIONS] + \
            [c for c in robot.gripper.calls if c[0] in ("move", "grasp")]
    return robot.actions


@pytest.mark.parametrize("make_robot", [dry_run, fake_ur], ids=["dry-run", "fake-ur"])
def test_a_clean_cell_moves(tmp_path, make_robot):
    # the control: the same harness with the uncorrupted file does move
    robots: list = []
    start_cell(write_cell(tmp_path, lambda c: c), make_robot, robots)
    assert len(motions(robots[0])) == 3


@pytest.mark.parametrize("make_robot", [dry_run, fake_ur], ids=["dry-run", "fake-ur"])
@pytest.mark.parametrize("make, key", [c[1:] for c in CELL_CASES],
                         ids=[c[0] for c in CELL_CASES])
def test_unsafe_cell_files_are_refused_before_any_motion(tmp_path, make_robot, make, key):
    path = write_cell(tmp_path, make)
    robots: list = []
    with pytest.raises(ValueError) as err:
        start_cell(path, make_robot, robots)
    msg = str(err.value)
    assert path in msg and key in msg, msg
    assert robots == []  # refused before a robot was even created
    assert "Traceback" not in msg and len(msg.splitlines()) == 1


@pytest.mark.parametrize("make, key", [CELL_CASES[0][1:], CELL_CASES[3][1:],
                                       CELL_CASES[4][1:], CELL_CASES[12][1:],
                                       CELL_CASES[37][1:]],
                         ids=["table_z NaN", "max_speed Infinity", "max_width_m Infinity",
                              "floor_margin_m -1", "home below the table"])
def test_the_run_command_refuses_the_cell_file_first(tmp_path, make, key):
    # the reproduction: egagrasp run --robot dry-run --calibration --cell; nothing
    # (network, camera, robot) is opened before the cell file is checked
    from egagrasp.cli import run_cmd

    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps({"T_base_camera": np.eye(4).tolist()}))
    path = write_cell(tmp_path, make)
    p = argparse.ArgumentParser()
    run_cmd.add_parser(p.add_subparsers())
    args = p.parse_args(["run", "--camera", f"replay:{tmp_path / 'no-such-folder'}",
                         "--robot", "dry-run", "--weights", str(tmp_path / "none.pt"),
                         "--calibration", str(cal), "--cell", path,
                         "--run-dir", str(tmp_path / "run")])
    with pytest.raises(ValueError) as err:
        args.func(args)
    assert path in str(err.value) and key in str(err.value)
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------- grasps

LIMITS = SafetyLimits(workspace_min=(0.2, -0.4, 0.0), workspace_max=(0.8, 0.4, 0.6),
                      table_z=0.0, floor_margin_m=0.005, max_speed=0.25, min_width_m=0.002,
                      max_width_m=0.14)
HOME, PLACE = top_down(0.5, 0.0, 0.4), top_down(0.4, -0.3, 0.3)
R_DOWN = top_down(0, 0, 0, yaw=0.4)[:3, :3]
GOOD = {"p_base": np.array([0.45, 0.05, 0.03]), "R_base_gripper": R_DOWN, "width_m": 0.05}
NEXT = {"p_base": np.array([0.6, -0.1, 0.02]), "R_base_gripper": R_DOWN, "width_m": 0.04}


class StillCamera:
    """A depth-only camera that always sees the same flat 64×48 frame."""

    intrinsics = CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)

    def read(self):
        return make_frame(None, np.full((48, 64), 0.8, np.float32), self.intrinsics)

    def close(self):
        pass


class FixedPlanner:
    """Stands in for the network: answers the given ranked grasps for every frame."""

    T_base_camera = np.eye(4)

    def __init__(self, grasps: list[dict]) -> None:
        self.grasps = [PlannedGrasp(rank=i, score=1.0 - 0.1 * i, grasp=np.array(
            [32.0, 24.0, 0.0, 20.0, 10.0]), pose=GraspPose(
                yaw=0.4, p_camera=np.zeros(3), pixel=np.array([32.0, 24.0]), depth=0.8,
                grasp=np.zeros(5), **g), calibrated=True) for i, g in enumerate(grasps)]

    def plan(self, frame, T_base_camera=None):
        return Plan(list(self.grasps), prediction=None, T_base_camera=self.T_base_camera)


def _grasp(**changes) -> dict:
    return {**GOOD, **changes}


def _rot(fn) -> np.ndarray:
    R = R_DOWN.copy()
    fn(R)
    return R


GRASP_CASES = [
    ("width NaN", _grasp(width_m=float("nan")), "width nan is not finite"),
    ("width +inf", _grasp(width_m=float("inf")), "not finite"),
    ("width negative", _grasp(width_m=-0.01), "below the gripper's minimum"),
    ("width 0", _grasp(width_m=0.0), "below the gripper's minimum"),
    ("width below the minimum", _grasp(width_m=0.001), "below the gripper's minimum"),
    ("width above the maximum", _grasp(width_m=0.2), "exceeds the gripper's maximum"),
    ("position NaN", _grasp(p_base=np.array([np.nan, 0.0, 0.03])), "not finite"),
    ("position inf", _grasp(p_base=np.array([0.45, 0.0, np.inf])), "not finite"),
    ("position 2-D", _grasp(p_base=np.array([0.45, 0.0])), "[x, y, z]"),
    ("rotation NaN", _grasp(R_base_gripper=_rot(lambda R: R.__setitem__((0, 0), np.nan))),
     "non-finite"),
    ("rotation scaled", _grasp(R_base_gripper=R_DOWN * 2), "orthonormal"),
    ("rotation sheared", _grasp(R_base_gripper=_rot(lambda R: R.__setitem__((0, 1), 0.3))),
     "orthonormal"),
    ("rotation mirrored", _grasp(R_base_gripper=R_DOWN @ np.diag([1.0, 1.0, -1.0])),
     "orthonormal"),
    ("rotation 2×2", _grasp(R_base_gripper=np.eye(2)), "3×3"),
    ("under the table", _grasp(p_base=np.array([0.45, 0.05, -0.1])), "below the table floor"),
    ("outside the box", _grasp(p_base=np.array([1.5, 0.05, 0.03])), "workspace maximum"),
]


def make_robot(kind: str):
    if kind == "dry-run":
        return DryRunRobot(LIMITS, home=HOME)
    control, receive = FakeControl(), FakeReceive()
    control.receive = receive
    return URRobot("ur.test", LIMITS, gripper=FakeGripper(), control=control, receive=receive)


def run_attempt(tmp_path, kind, grasps):
    robot = make_robot(kind)
    loop = GraspLoop(StillCamera(), FixedPlanner(grasps), robot, tmp_path / "run",
                     config=LoopConfig(home=HOME, place=PLACE, save_frames=False))
    loop.run(1)
    return robot, loop.rows[0]


def targets(robot) -> list[np.ndarray]:
    """Positions of every motion command sent, in order."""
    if isinstance(robot, URRobot):
        return [from_pose_vector(c[1])[:3, 3] for c in robot.control.calls
                if c[0] in ("moveL", "moveJ_IK")]
    return [from_pose_vector(a["pose"])[:3, 3] for a in robot.actions
            if a["action"] in ("moveL", "moveJ")]


def widths(robot) -> list[float]:
    if isinstance(robot, URRobot):
        return [c[1] for c in robot.gripper.calls if c[0] in ("move", "grasp")]
    return [a["width_m"] for a in robot.actions if "gripper" in a["action"]]


@pytest.mark.parametrize("kind", ["dry-run", "fake-ur"])
def test_clean_grasps_run_the_first(tmp_path, kind):
    robot, row = run_attempt(tmp_path, kind, [GOOD, NEXT])
    assert row["chosen"] == 0 and row["refused"] == []
    assert np.allclose(targets(robot)[1][:2], GOOD["p_base"][:2])  # pre-grasp above it


@pytest.mark.parametrize("kind", ["dry-run", "fake-ur"])
@pytest.mark.parametrize("bad, reason", [c[1:] for c in GRASP_CASES],
                         ids=[c[0] for c in GRASP_CASES])
def test_unsafe_grasp_is_refused_and_the_next_is_tried(tmp_path, caplog, kind, bad, reason):
    caplog.set_level(logging.INFO, logger="egagrasp")
    robot, row = run_attempt(tmp_path, kind, [bad, NEXT])
    assert row["chosen"] == 1, row.get("message")
    assert len(row["refused"]) == 1 and reason in row["refused"][0], row["refused"]
    assert row["refused"][0].startswith("refused") and row["refused"][0].count("refused") == 1
    # every motion goes home, to the next grasp (pre-grasp, grasp, lift, place), never to
    # the refused one; the gripper opens for the next grasp's width
    moves = targets(robot)
    assert np.allclose(moves[0], HOME[:3, 3])
    assert all(np.allclose(p[:2], NEXT["p_base"][:2]) for p in moves[1:4])
    assert np.allclose(moves[4], PLACE[:3, 3])
    assert widths(robot)[:2] == [pytest.approx(NEXT["width_m"] + 0.02), LIMITS.min_width_m]
    assert "refused: refused" not in caplog.text


@pytest.mark.parametrize("kind", ["dry-run", "fake-ur"])
def test_all_grasps_refused_means_no_motion_but_home(tmp_path, caplog, kind):
    caplog.set_level(logging.INFO, logger="egagrasp")
    bad = [c[1] for c in GRASP_CASES]
    robot, row = run_attempt(tmp_path, kind, bad)
    assert row["outcome"] == "refused" and len(row["refused"]) == len(bad)
    assert [np.round(p, 6).tolist() for p in targets(robot)] == [HOME[:3, 3].tolist()]
    assert widths(robot) == []
    assert "refused: refused" not in row["message"] and "refused: refused" not in caplog.text
    assert row["message"].startswith(f"all {len(bad)} grasp(s) refused: grasp 0:")


@pytest.mark.parametrize("width", [None, "0.05", True, [0.05]])
def test_grasp_widths_that_are_not_numbers_are_refused(width):
    # the planner always gives floats; a grasp from elsewhere (a service client) may not
    bad = LIMITS.grasp_violations(GOOD["p_base"], GOOD["R_base_gripper"], width)
    assert len(bad) == 1 and "must be a number" in bad[0]
    with pytest.raises(SafetyError, match="refused grasp: the width must be a number"):
        LIMITS.check_grasp(GOOD["p_base"], GOOD["R_base_gripper"], width)


@pytest.mark.parametrize("kind", ["dry-run", "fake-ur"])
@pytest.mark.parametrize("width", [-0.01, float("nan"), float("inf"), None, "0.05"])
def test_gripper_commands_refuse_nonsense_widths(kind, width):
    robot = make_robot(kind)
    if width is None:  # None means "fully open": allowed
        assert robot.open_gripper(None) == pytest.approx(LIMITS.max_width_m)
        return
    with pytest.raises(SafetyError):
        robot.open_gripper(width)
    with pytest.raises(SafetyError):
        robot.close_gripper(width)
    assert widths(robot) == []
