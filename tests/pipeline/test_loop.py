"""The grasp-and-place loop with the replayed tabletop frame and dry-run / fake robots:
per-attempt logging, safety refusals, success from gripper feedback."""

from __future__ import annotations

import json

import numpy as np
import pytest

from egagrasp.hardware.robot import DryRunRobot, RobotError, SafetyLimits, top_down
from egagrasp.pipeline.loop import GraspLoop, LoopConfig, grasp_tcp_poses, read_rows, summarise
from egagrasp.pipeline.planner import GraspPlanner

LIMITS = SafetyLimits(workspace_min=(-0.4, -0.4, 0.0), workspace_max=(0.4, 0.4, 0.45),
                      table_z=0.0, floor_margin_m=0.005, max_speed=0.25, max_width_m=0.14)
HOME = top_down(0.0, -0.1, 0.35)
PLACE = top_down(0.3, 0.3, 0.25)


class FeedbackRobot(DryRunRobot):
    """A dry-run robot whose gripper reports ``held`` m after closing (0 = nothing)."""

    def __init__(self, held: float, **kw):
        super().__init__(**kw)
        self.held = held

    def _gripper_close(self, width_m, force):
        super()._gripper_close(width_m, force)
        return self.held

    def gripper_width(self):
        return self.held


class BrokenRobot(DryRunRobot):
    def _move_to(self, T, speed, acceleration, linear):
        if len(self.actions) > 2:
            raise RobotError("protective stop (fake)")
        super()._move_to(T, speed, acceleration, linear)


def make_loop(tmp_path, tabletop, predictor, calibration, robot, **cfg):
    planner = GraspPlanner(predictor, tabletop.intrinsics, calibration.T_base_camera(),
                           workspace_mask=tabletop.workspace_mask)
    config = LoopConfig(home=HOME, place=PLACE, **cfg)
    return GraspLoop(tabletop, planner, robot, tmp_path / "run", calibration, config)


def test_dry_run_logs_every_attempt(tmp_path, tabletop, height_predictor, table_calibration):
    robot = DryRunRobot(LIMITS, home=HOME)
    loop = make_loop(tmp_path, tabletop, height_predictor, table_calibration, robot)
    summary = loop.run(2)
    assert summary["attempts"] == 2 and summary["outcomes"]["unknown"] == 2
    run = tmp_path / "run"
    rows = read_rows(run)
    assert len(rows) == 2 and summarise(rows) == summary
    row = rows[0]
    assert row["outcome"] == "unknown" and "no width feedback" in row["message"]
    assert {"pixel", "p_camera", "p_base", "yaw", "width_m"} <= set(row["grasp"])
    assert set(row["tcp_poses"]) == {"pregrasp", "grasp", "lift"}
    assert row["tcp_poses"]["grasp"][2] >= LIMITS.floor_z - 1e-9
    assert (run / row["frame"]).is_file() and (run / row["image"]).is_file()
    with np.load(run / row["frame"]) as z:
        assert z["rgb"].shape == (720, 1280, 3) and z["quality"].shape == (224, 224)
        assert z["depth"].dtype == np.float32 and np.isnan(z["depth"]).any()
        assert np.allclose(z["T_base_camera"], table_calibration.T_base_camera())
    meta = json.loads((run / "run.json").read_text())
    assert meta["limits"]["max_speed"] == 0.25 and meta["calibration"]["mode"] == "eye_to_hand"
    assert json.loads((run / "summary.json").read_text()) == summary
    kinds = [a["action"] for a in robot.actions]
    # home, open, pre-grasp (joint), approach, close, lift, place (joint), open — per attempt
    assert kinds[:8] == ["moveJ", "open_gripper", "moveJ", "moveL", "close_gripper", "moveL",
                         "moveJ", "open_gripper"]
    assert robot.actions[1]["width_m"] == pytest.approx(row["grasp"]["width_m"] + 0.02,
                                                        abs=1e-3)


@pytest.mark.parametrize("held, outcome", [(0.031, "success"), (0.0, "failure")])
def test_outcome_from_gripper_feedback(tmp_path, tabletop, height_predictor,
                                       table_calibration, held, outcome):
    robot = FeedbackRobot(held, limits=LIMITS, home=HOME)
    loop = make_loop(tmp_path, tabletop, height_predictor, table_calibration, robot,
                     save_frames=False)
    summary = loop.run(1)
    assert loop.rows[0]["outcome"] == outcome
    assert summary["success_rate"] == (1.0 if outcome == "success" else 0.0)
    assert "frame" not in loop.rows[0]


def test_unsafe_grasps_are_refused_with_a_message(tmp_path, tabletop, height_predictor,
                                                  table_calibration):
    # the table is 0 m high but the floor says 0.25 m: every grasp lies below it
    limits = SafetyLimits(workspace_min=(-0.4, -0.4, 0.0), workspace_max=(0.4, 0.4, 0.45),
                          table_z=0.25, floor_margin_m=0.005)
    robot = DryRunRobot(limits, home=top_down(0.0, 0.0, 0.4))
    loop = make_loop(tmp_path, tabletop, height_predictor, table_calibration, robot)
    loop.config.home = top_down(0.0, 0.0, 0.4)
    loop._home = loop.config.home
    loop.run(1)
    row = loop.rows[0]
    assert row["outcome"] == "refused"
    assert "below the table floor" in row["message"]
    assert len(row["refused"]) == row["plan"]["n_grasps"]
    assert [a["action"] for a in robot.actions] == ["moveJ"]  # only the move home


def test_robot_error_stops_the_run(tmp_path, tabletop, height_predictor, table_calibration):
    robot = BrokenRobot(LIMITS, home=HOME)
    loop = make_loop(tmp_path, tabletop, height_predictor, table_calibration, robot)
    summary = loop.run(3)
    assert summary["attempts"] == 1 and loop.rows[0]["outcome"] == "error"
    assert "protective stop" in loop.rows[0]["message"]


def test_plan_only_and_uncalibrated(tmp_path, tabletop, height_predictor):
    planner = GraspPlanner(height_predictor, workspace_mask=tabletop.workspace_mask)
    loop = GraspLoop(tabletop, planner, None, tmp_path / "plan")
    loop.run(1)
    row = loop.rows[0]
    assert row["outcome"] == "planned" and "p_base" not in row["grasp"]
    # a robot without calibration refuses every grasp instead of guessing
    robot = DryRunRobot(LIMITS, home=HOME)
    loop = GraspLoop(tabletop, planner, robot, tmp_path / "nocal", config=LoopConfig(home=HOME))
    loop.run(1)
    assert loop.rows[0]["outcome"] == "refused"
    assert "calibration" in loop.rows[0]["refused"][0]


def test_tcp_poses_respect_the_floor_and_minimise_wrist_turn(tabletop, height_predictor,
                                                               table_calibration):
    planner = GraspPlanner(height_predictor, tabletop.intrinsics,
                           table_calibration.T_base_camera())
    g = planner.plan(tabletop.read()).best
    cfg = LoopConfig(grasp_depth_m=0.2)  # deepest allowed, past the table: stopped at the floor
    poses = grasp_tcp_poses(g, cfg, floor_z=0.005, current=HOME)
    assert poses["grasp"][2, 3] == pytest.approx(0.005)
    assert np.allclose(poses["pregrasp"][:3, 3] - poses["grasp"][:3, 3],
                       [0, 0, cfg.approach_m], atol=1e-9)  # vertical approach
    assert np.trace(HOME[:3, :3].T @ poses["grasp"][:3, :3]) >= \
        np.trace(HOME[:3, :3].T @ (poses["grasp"][:3, :3] @ np.diag([-1, -1, 1])))


def test_ctrl_c_stops_the_robot_and_keeps_the_log(tmp_path, tabletop, height_predictor,
                                                  table_calibration):
    class Interrupted(DryRunRobot):
        stopped = False

        def _move_to(self, T, speed, acceleration, linear):
            if self.actions:
                raise KeyboardInterrupt
            super()._move_to(T, speed, acceleration, linear)

        def stop(self):
            self.stopped = True

    robot = Interrupted(LIMITS, home=HOME)
    loop = make_loop(tmp_path, tabletop, height_predictor, table_calibration, robot)
    with pytest.raises(KeyboardInterrupt):
        loop.run(2)
    assert robot.stopped and (tmp_path / "run" / "summary.json").is_file()


def test_exploration_tries_lower_ranked_grasps_reproducibly(tmp_path, tabletop, height_predictor,
                                                           table_calibration):
    """``explore=1``: every attempt takes the grasps in a random order, so the chosen one is
    not always the best; the same seed chooses the same ranks, and ``explore=0`` always takes
    the first grasp that passes (here every grasp passes)."""
    def chosen(sub, **cfg):
        robot = FeedbackRobot(0.03, limits=LIMITS, home=HOME)
        loop = make_loop(tmp_path / sub, tabletop, height_predictor, table_calibration,
                         robot, **cfg)
        loop.run(12)
        rows = read_rows(tmp_path / sub / "run")
        assert all(r["plan"]["n_grasps"] > 1 for r in rows)
        return [r["chosen"] for r in rows], [r.get("explored", False) for r in rows]

    greedy, flags = chosen("g")
    assert greedy == [0] * 12 and not any(flags)
    a, flags_a = chosen("a", explore=1.0, explore_seed=3)
    b, _ = chosen("b", explore=1.0, explore_seed=3)
    c, _ = chosen("c", explore=1.0, explore_seed=4)
    assert all(flags_a) and a == b and a != c
    assert sum(i > 0 for i in a) >= 6  # uniform over ≥ 2 ranks: P(≤ 5 of 12 non-best) < 0.2
    half, flags_h = chosen("h", explore=0.5, explore_seed=1)
    assert 0 < sum(flags_h) < 12
    assert all(i == 0 for i, f in zip(half, flags_h, strict=True) if not f)


@pytest.mark.parametrize("cfg, word", [({"explore": 1.5}, "explore"),
                                       ({"explore": float("nan")}, "explore"),
                                       ({"explore_seed": 0.5}, "explore_seed"),
                                       ({"explore_seed": -1}, "explore_seed")])
def test_bad_exploration_options_are_refused(cfg, word):
    with pytest.raises(ValueError, match=word):
        LoopConfig(**cfg)
