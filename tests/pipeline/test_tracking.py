"""The closed-loop approach's pieces (issue 26): the own-body mask, the tracking rule and the
bounded servo step (egagrasp.pipeline.tracking; the rule itself is egagrasp.plan's)."""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.hardware.poses import make_transform
from egagrasp.pipeline.tracking import (
    TRACK_RADIUS_M,
    ToolBox,
    arrived,
    mask_tool,
    nearest_grasp,
    step_towards,
)

K = CameraIntrinsics(160, 120, 150.0, 150.0, 79.5, 59.5)
PLANE_Z = 0.8
#: the "gripper" body: a box in the TCP frame (m)
BODY = ToolBox(half_x=0.05, half_y=0.02, z_min=-0.10, z_max=0.02)


def _rot(axis: str, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _render(T_camera_tcp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth of a fronto-parallel plane at PLANE_Z with the BODY box in front of it (ray–box
    slab intersection per pixel), and the mask of the pixels that see the box."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(np.float64)
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], -1)  # z = 1
    R, t = T_camera_tcp[:3, :3], T_camera_tcp[:3, 3]
    o = R.T @ (-t)  # the camera centre in the TCP frame
    d = rays @ R  # ray directions in the TCP frame (R^T r per pixel)
    lo = np.array([-BODY.half_x, -BODY.half_y, BODY.z_min])
    hi = np.array([BODY.half_x, BODY.half_y, BODY.z_max])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (t_near <= t_far) & (t_near > 0)
    depth = np.where(hit, t_near, PLANE_Z)  # z of the ray at parameter t is t (rays z = 1)
    return depth.astype(np.float32), hit


def test_mask_tool_removes_exactly_the_gripper_pixels():
    T = make_transform(_rot("z", 30) @ _rot("x", 10), [0.02, -0.01, 0.5])
    depth, hit = _render(T)
    depth[3, 4] = np.nan  # a hole of the plane stays a hole
    assert 200 < hit.sum() < 0.5 * hit.size  # the box covers part of the image
    box = ToolBox(BODY.half_x + 0.002, BODY.half_y + 0.002, BODY.z_min - 0.002,
                  BODY.z_max + 0.002)  # the body's surface, with a rounding margin
    out = mask_tool(depth, K, T, box)
    assert out.dtype == np.float32 and out.shape == depth.shape
    holes = np.isnan(out)
    expected = hit.copy()
    expected[3, 4] = True
    assert np.array_equal(holes, expected)
    np.testing.assert_array_equal(out[~holes], depth[~holes])  # the plane is untouched
    assert not np.isnan(depth[hit]).any()  # the input is not changed in place


def test_mask_tool_leaves_a_frame_without_the_tool_in_it():
    depth, hit = _render(make_transform(np.eye(3), [0.0, 0.0, 0.5]))
    far = make_transform(np.eye(3), [2.0, 0.0, 0.5])  # out of view
    out = mask_tool(depth, K, far, ToolBox.default())
    np.testing.assert_array_equal(out, depth)
    with pytest.raises(ValueError, match="intrinsics"):
        mask_tool(depth[:-1], K, far)


def test_the_default_box_holds_the_gripper_of_grasp_gripper():
    from egagrasp.grasp.gripper import MAX_OPENING, PALM, TCP_ABOVE_TIPS

    b = ToolBox.default()
    assert b.half_x >= max(MAX_OPENING / 2, PALM[0]) and b.half_y >= PALM[1]
    assert b.z_max > TCP_ABOVE_TIPS and b.z_min <= -0.2
    with pytest.raises(ValueError):
        ToolBox(0.05, 0.02, 0.1, 0.0)


def test_nearest_grasp_follows_the_nearest_within_the_radius():
    points = [[0.10, 0.0, 0.05], [0.03, 0.04, 0.0], [0.5, 0.5, 0.0]]  # z does not count
    j, d = nearest_grasp(points, [0.0, 0.0, 0.3])
    assert j == 1 and d == pytest.approx(0.05)
    # none within the radius: None (the caller keeps the grasp it follows), the distance
    assert nearest_grasp(points, [0.0, 0.0], radius=0.04) == (None, pytest.approx(0.05))
    assert nearest_grasp([], [0.0, 0.0]) == (None, float("inf"))
    # a tie goes to the first (the better-ranked) grasp; exactly at the radius still counts
    assert nearest_grasp([[0.0, 0.08], [0.08, 0.0]], [0.0, 0.0]) == (0, pytest.approx(0.08))
    assert TRACK_RADIUS_M == 0.08


def test_step_towards_bounds_the_step_and_the_turn():
    cur = make_transform(np.eye(3), [0.0, 0.0, 0.4])
    goal = make_transform(_rot("z", 90), [0.3, 0.4, 0.4])  # 0.5 m away, 90° turned
    T = step_towards(cur, goal, 0.025, np.deg2rad(3))
    assert np.linalg.norm(T[:3, 3] - cur[:3, 3]) == pytest.approx(0.025)
    np.testing.assert_allclose(T[:3, 3], [0.015, 0.02, 0.4])  # on the straight line
    turn = np.degrees(np.arccos((np.trace(cur[:3, :3].T @ T[:3, :3]) - 1) / 2))
    assert turn == pytest.approx(3.0)
    near = make_transform(np.eye(3), [0.001, 0.0, 0.4])
    np.testing.assert_allclose(step_towards(cur, near, 0.025, 0.1), near)
    assert arrived(near, cur) and not arrived(goal, cur)


def test_dry_run_closed_loop_on_the_replayed_frame(tmp_path, tabletop, height_predictor,
                                                   table_calibration):
    """The real tabletop frame, replayed (nothing moves): the dry run servos from home to the
    pre-grasp in checked steps, re-detecting each period, and ends its stream before the
    linear approach; the grasp followed stays where it was."""
    from egagrasp.hardware.robot import DryRunRobot, SafetyLimits, top_down
    from egagrasp.pipeline.loop import GraspLoop, LoopConfig
    from egagrasp.pipeline.planner import GraspPlanner

    limits = SafetyLimits(workspace_min=(-0.4, -0.4, 0.0), workspace_max=(0.4, 0.4, 0.45),
                          max_speed=0.25, max_width_m=0.14)
    home = top_down(0.0, -0.1, 0.35)
    robot = DryRunRobot(limits, home=home, speed=0.2)
    planner = GraspPlanner(height_predictor, tabletop.intrinsics,
                           table_calibration.T_base_camera(),
                           workspace_mask=tabletop.workspace_mask)
    loop = GraspLoop(tabletop, planner, robot, tmp_path / "run", table_calibration,
                     LoopConfig(home=home, place=top_down(0.3, 0.3, 0.25), closed_loop=True,
                                closed_loop_hz=10, save_frames=False))
    loop.run(1)
    row = loop.rows[0]
    assert row["outcome"] == "unknown", row
    info = row["closed_loop"]
    assert info["frames"] >= 3 and not info["timeout"] and info["shift_m"] < 0.01, info
    actions = [a["action"] for a in robot.actions]
    first, last = actions.index("servoL"), len(actions) - 1 - actions[::-1].index("servoL")
    assert actions[last + 1] == "servoStop" and actions[last + 2] == "moveL"  # then approach
    assert "moveJ" not in actions[first:last]  # no joint move to the pre-grasp
    assert all(a["dt"] == 0.1 for a in robot.actions if a["action"] == "servoL")
    assert info["max_step_m"] <= 0.2 * 0.1 + 1e-9  # speed × period
    assert np.allclose(row["tcp_poses_followed"]["pregrasp"], row["tcp_poses"]["pregrasp"],
                       atol=0.01)
