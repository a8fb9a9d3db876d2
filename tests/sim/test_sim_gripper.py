"""The floating gripper: a good grasp on a box succeeds, one 10 cm off misses."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.camera import invert_transform, project, transform_points  # noqa: E402
from egagrasp.sim import Gripper, SimCamera, attempt_grasp  # noqa: E402
from egagrasp.sim.gripper import MAX_OPENING, tcp_target  # noqa: E402


def _box_scene(world):
    box = world.add_box((0.025, 0.04, 0.03), (0.01, -0.02, 0.03), mass=0.1, name="box")
    gripper = Gripper(world)
    world.settle()
    camera = SimCamera()
    frame = camera.capture(world, {box: "opaque"}, np.random.default_rng(0))
    T_cw = invert_transform(frame.T_world_camera)
    u, v = project(transform_points(T_cw, [0.01, -0.02, 0.06]), frame.intrinsics)
    ppm = frame.intrinsics.fx / 0.74
    return box, gripper, frame, float(u), float(v), ppm


def test_good_grasp_succeeds_and_offset_fails(world):
    box, gripper, frame, u, v, ppm = _box_scene(world)
    state = world.save_state()
    # across the 5 cm side (world x = image x): opening 5 cm + 1 cm
    good = np.array([u, v, 0.0, 0.06 * ppm, 10.0])
    res, pose = attempt_grasp(world, gripper, good, frame.depth, frame.intrinsics,
                              frame.T_world_camera, objects=[box])
    assert res.success and res.reason == "success" and res.picked == ["box"], res
    assert pose.width_m == pytest.approx(0.06, rel=0.05)
    assert world.bin.contains(world.position(box))
    world.restore_state(state)
    off = good + np.array([0.10 * ppm, 0, 0, 0, 0])  # 10 cm to the side: only table there
    res, _ = attempt_grasp(world, gripper, off, frame.depth, frame.intrinsics,
                           frame.T_world_camera, objects=[box])
    assert not res.success and res.reason == "missed", res
    world.restore_state(state)
    # along the 8 cm side with a 4 cm opening: the fingers land on the box → collision
    bad = np.array([u, v, np.pi / 2, 0.04 * ppm, 10.0])
    res, _ = attempt_grasp(world, gripper, bad, frame.depth, frame.intrinsics,
                           frame.T_world_camera, objects=[box])
    assert res.reason == "collision_on_approach", res
    # no depth at all → no_grasp
    res, _ = attempt_grasp(world, gripper, good, np.full_like(frame.depth, np.nan),
                           frame.intrinsics, frame.T_world_camera)
    assert res.reason == "no_grasp"


def test_tcp_target_keeps_fingertips_above_table(world):
    box, gripper, frame, u, v, ppm = _box_scene(world)
    from egagrasp.camera import grasp_to_pose
    from egagrasp.sim.gripper import FINGER_THICKNESS, PAD_WIDTH, TCP_ABOVE_TIPS

    prm = gripper.params
    for approach in ("vertical", "camera"):
        # a grasp on the bare table, 10 cm beside the box
        pose = grasp_to_pose([u + 0.1 * ppm, v, 0.3, 0.05 * ppm, 10], frame.perfect_depth,
                             frame.intrinsics, frame.T_world_camera, approach=approach)
        T = tcp_target(pose, 0.07, prm)
        tips = np.array([[sx * (0.035 + FINGER_THICKNESS), sy * PAD_WIDTH / 2, TCP_ABOVE_TIPS]
                         for sx in (-1, 1) for sy in (-1, 1)])
        lowest = (T[:3, 3] + tips @ T[:3, :3].T)[:, 2].min()
        assert lowest == pytest.approx(prm.table_clearance, abs=1e-6)
    # on the box top the TCP goes grasp_depth below the surface
    pose = grasp_to_pose([u, v, 0.0, 0.06 * ppm, 10], frame.perfect_depth, frame.intrinsics,
                         frame.T_world_camera)
    T = tcp_target(pose, 0.08, prm)
    assert T[2, 3] == pytest.approx(0.06 - prm.grasp_depth, abs=2e-3)
    assert 0 < gripper.opening() <= MAX_OPENING + 1e-6  # parked open


def test_the_planners_finger_check_assumes_this_gripper():
    """The simulated gripper and the camera-aware planners' finger check share one set of
    dimensions (egagrasp.grasp.gripper): a change of one is a change of both."""
    import inspect

    from egagrasp.grasp import gripper as dims
    from egagrasp.sim import gripper as sim

    for name in ("MAX_OPENING", "FINGER_LENGTH", "FINGER_THICKNESS", "PAD_WIDTH",
                 "TCP_ABOVE_TIPS", "PALM"):
        assert getattr(sim, name) is getattr(dims, name)
    prm = sim.GripperParams()
    check = inspect.signature(dims.finger_clear).parameters
    assert check["offset"].default == prm.margin / 2  # the pads start 1 cm outside
    assert check["depth"].default == prm.grasp_depth
    assert check["thickness"].default == sim.FINGER_THICKNESS
    assert check["width"].default == sim.PAD_WIDTH
