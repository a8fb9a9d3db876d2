"""The robot loop's closed-loop approach in the simulated cell (pybullet, issue 26): an
object pushed 4 cm at the start of the approach, the loop re-detects while it servos in and
follows the grasp to where the object went, never stepping faster than the speed limit."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.hardware.calibration import HandEyeCalibration  # noqa: E402
from egagrasp.hardware.simulated import SimCell, SimulatedCamera, SimulatedRobot  # noqa: E402
from egagrasp.pipeline.loop import GraspLoop, LoopConfig  # noqa: E402
from egagrasp.pipeline.planner import GraspPlanner  # noqa: E402


def _run(tmp_path, predictor, closed_loop: bool, seed: int = 3):
    cell = SimCell(layout="isolated", seed=seed, push_m=(0.04, 0.04))
    ticks: list[tuple[np.ndarray, np.ndarray, float]] = []
    try:
        camera, robot = SimulatedCamera(cell), SimulatedRobot(cell)
        servo = robot.servo_to

        def recorded(T, dt, *, speed=None):  # (pose before, setpoint, dt) of every tick
            ticks.append((robot.current_pose(), np.array(T), dt))
            servo(T, dt, speed=speed)

        robot.servo_to = recorded
        cal = HandEyeCalibration("eye_to_hand", cell.T_base_camera, method="simulation")
        planner = GraspPlanner(predictor, camera.intrinsics, cal.T_base_camera())
        cfg = LoopConfig(home=robot.home, place=cell.place_pose, save_frames=False,
                         closed_loop=closed_loop, closed_loop_start=cell.approach_start_pose)
        loop = GraspLoop(camera, planner, robot, tmp_path / f"run{int(closed_loop)}", cal, cfg)
        loop.run(1)
        return loop.rows[0], ticks, robot.limits
    finally:
        cell.close()


def test_the_closed_loop_follows_the_pushed_object(tmp_path, height_predictor):
    row, ticks, limits = _run(tmp_path, height_predictor, closed_loop=True)
    assert row["outcome"] in ("success", "failure"), row
    info, push = row["closed_loop"], row["push"]
    assert push["moved_m"] == pytest.approx(0.04, abs=0.01)
    assert info["frames"] >= 3 and not info["timeout"], info
    assert info["hz"] > 0 and info["ms_redetect"] > 0 and len(ticks) == info["ticks"]
    # the grasp followed moved about as far as the object, towards where it went
    assert info["shift_m"] == pytest.approx(push["moved_m"], abs=0.02), (info, push)
    to = np.asarray(push["to_xy"])
    before = np.linalg.norm(np.asarray(row["grasp"]["p_base"][:2]) - to)
    after = np.linalg.norm(np.asarray(row["grasp_followed"]["p_base"][:2]) - to)
    assert after < before - 0.02, (before, after)
    # every setpoint is at most max_speed × dt from the pose it was sent from, and the
    # gripper itself never moved faster between two ticks (physics included)
    for (here, target, dt), nxt in zip(ticks, ticks[1:] + [None], strict=True):
        assert np.linalg.norm(target[:3, 3] - here[:3, 3]) <= limits.max_speed * dt + 1e-9
        if nxt is not None:
            assert np.linalg.norm(nxt[0][:3, 3] - here[:3, 3]) <= limits.max_speed * dt * 1.05
    assert info["max_step_m"] <= limits.max_speed * ticks[0][2] + 1e-9
    json.dumps(row, default=str)  # the row is logged as it is


def test_the_open_loop_gets_the_same_push_and_no_closed_loop_row(tmp_path, height_predictor):
    row, ticks, _ = _run(tmp_path, height_predictor, closed_loop=False)
    assert "closed_loop" not in row and not ticks
    assert row["push"]["moved_m"] == pytest.approx(0.04, abs=0.01)


def test_run_cli_closed_loop_with_a_push_writes_the_closed_loop_keys(tmp_path, capsys):
    """``egagrasp run --camera sim --robot sim --push 3-5 --closed-loop``: the rows hold the
    push and the closed loop's figures; the options reach run.json's config."""
    import argparse

    from egagrasp.cli import run_cmd

    p = argparse.ArgumentParser()
    run_cmd.add_parser(p.add_subparsers())
    args = p.parse_args(["run", "--camera", "sim", "--robot", "sim", "--push", "3-5",
                         "--closed-loop", "--closed-loop-hz", "20", "--attempts", "1",
                         "--sim-layout", "isolated", "--seed", "3", "--backend", "torch",
                         "--run-dir", str(tmp_path / "run"), "--no-save-frames"])
    assert args.func(args) == 0
    rows = [json.loads(x) for x in (tmp_path / "run" / "attempts.jsonl").read_text()
            .splitlines() if x]
    assert len(rows) == 1
    row = rows[0]
    assert row["outcome"] in ("success", "failure"), row
    assert 0.02 < row["push"]["moved_m"] < 0.07
    assert {"frames", "switches", "shift_m", "ms_redetect", "hz"} <= set(row["closed_loop"])
    assert row["closed_loop"]["frames"] >= 1 and "grasp_followed" in row
    config = json.loads((tmp_path / "run" / "run.json").read_text())["config"]
    assert config["closed_loop"] is True and config["closed_loop_hz"] == 20.0
    assert config["closed_loop_start"] is not None  # the simulated arm reaches in from aside


def test_run_cli_refuses_a_push_without_the_simulated_cell(tmp_path, tabletop_dir):
    import argparse

    from egagrasp.cli import run_cmd

    p = argparse.ArgumentParser()
    run_cmd.add_parser(p.add_subparsers())
    args = p.parse_args(["run", "--camera", f"replay:{tabletop_dir}", "--push", "3-5",
                         "--run-dir", str(tmp_path / "r")])
    with pytest.raises(ValueError, match="--push .*--camera sim"):
        args.func(args)
