"""The same planner and loop in the simulated cell (pybullet): camera, robot, bin."""

from __future__ import annotations

import pytest

pytest.importorskip("pybullet")

from egagrasp.hardware.calibration import HandEyeCalibration  # noqa: E402
from egagrasp.hardware.robot import SafetyError, top_down  # noqa: E402
from egagrasp.hardware.simulated import SimCell, SimulatedCamera, SimulatedRobot  # noqa: E402
from egagrasp.pipeline.loop import GraspLoop, LoopConfig  # noqa: E402
from egagrasp.pipeline.planner import GraspPlanner  # noqa: E402


def test_sim_grasp_and_place(tmp_path, height_predictor):
    cell = SimCell(layout="isolated", seed=0)
    try:
        camera, robot = SimulatedCamera(cell), SimulatedRobot(cell)
        with pytest.raises(SafetyError, match="table floor"):  # the same limits as hardware
            robot.move_to(top_down(0.0, 0.0, 0.005))
        cal = HandEyeCalibration("eye_to_hand", cell.T_base_camera, method="simulation")
        planner = GraspPlanner(height_predictor, camera.intrinsics, cal.T_base_camera())
        loop = GraspLoop(camera, planner, robot, tmp_path / "run", cal,
                         LoopConfig(home=robot.home, place=cell.place_pose, save_frames=False))
        summary = loop.run(3)
    finally:
        cell.close()
    assert summary["attempts"] == 3
    for row in loop.rows:
        assert row["outcome"] in ("success", "failure"), row
        assert row["sim_result"]["success"] == (row["outcome"] == "success")
        assert row["frame_source"].startswith("sim scene")
        assert row["tcp_poses"]["grasp"][2] >= robot.limits.floor_z - 1e-9


def test_sim_cell_scenes_hold_the_asked_number_of_objects():
    """``n_objects`` (``--sim-n-objects``) overrides the layout's count in every new scene's
    plan; without it a non-clutter scene places its 4 (one may fall off and be dropped, so the
    plan is counted, not the bodies left)."""
    for n, want in ((2, 2), (None, 4)):
        cell = SimCell(layout="nonclutter", seed=3, n_objects=n, fresh_scenes=True)
        try:
            counts = [len(cell.scene.plan.objects)]
            cell.new_scene()
            counts.append(len(cell.scene.plan.objects))
        finally:
            cell.close()
        assert counts == [want, want]
