"""The planner on the real tabletop frame (replay) and the exact image → camera → base
round trip through the network crop/resize for tilted cameras."""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics, camera_pose, deproject, grasp_to_pose, pose_to_pixel
from egagrasp.engine.predict import Predictor
from egagrasp.grasp import geometry
from egagrasp.hardware.poses import invert_transform
from egagrasp.hardware.protocols import make_frame
from egagrasp.pipeline.planner import GraspPlanner
from egagrasp.preprocessing import Preprocessing


def test_replay_tabletop_grasp_lies_on_the_table(tabletop, height_predictor, table_calibration):
    frame = tabletop.read()
    assert frame.shape == (720, 1280) and frame.rgb.dtype == np.uint8
    assert 0.05 < np.isnan(frame.depth).mean() < 0.2  # the sensor's holes are NaN
    lo, hi = frame.depth_range()
    mask = tabletop.workspace_mask
    planner = GraspPlanner(height_predictor, tabletop.intrinsics,
                           table_calibration.T_base_camera(), top_k=5, workspace_mask=mask)
    plan = planner.plan(frame)
    assert plan.grasps, plan.dropped
    for g in plan.grasps:
        u, v = g.pose.pixel
        assert mask[int(round(v)), int(round(u))]  # the table region
        assert lo <= g.pose.p_camera[2] <= hi  # within the frame's depth range
        assert -0.01 < g.pose.p_base[2] < 0.3  # on or above the table plane
        d = g.to_dict()
        assert {"pixel", "p_camera", "yaw", "width_m", "p_base"} <= set(d)
        # the camera-frame point deprojects back to its pixel
        k = tabletop.intrinsics
        assert d["pixel"][0] == pytest.approx(k.fx * g.pose.p_camera[0] / g.pose.p_camera[2]
                                              + k.cx, abs=0.02)
    # the best grasp stands out of the table: it is on an object
    assert plan.best.pose.p_base[2] > 0.01
    # uncalibrated: camera frame only
    plan2 = GraspPlanner(height_predictor, workspace_mask=mask).plan(frame)
    d = plan2.best.to_dict()
    assert "p_base" not in d and d["yaw_frame"] == "camera"
    assert np.allclose(d["p_camera"], plan.best.to_dict()["p_camera"], atol=1e-4)


def test_workspace_mask_drops_with_reasons(tabletop, height_predictor):
    frame = tabletop.read()
    nothing = np.zeros(frame.shape, bool)
    plan = GraspPlanner(height_predictor, workspace_mask=nothing).plan(frame)
    assert plan.grasps == [] and plan.dropped
    assert all(d["reason"] == "outside the workspace mask" for d in plan.dropped)
    with pytest.raises(ValueError, match="workspace mask"):
        GraspPlanner(height_predictor, workspace_mask=np.ones((10, 10), bool)).plan(frame)


# -------------------------------------------------------------- exact round trip


class PeakBackend:
    """Maps with one quality peak at an integer network pixel, a fixed angle and opening."""

    def __init__(self, prep, x, y, angle, opening):
        self.preprocessing = prep
        self.x, self.y, self.angle, self.opening = x, y, angle, opening

    def __call__(self, inp):
        s = self.preprocessing.input_size
        yy, xx = np.mgrid[0:s, 0:s]
        q = np.exp(-((xx - self.x) ** 2 + (yy - self.y) ** 2) / (2 * 4.0 ** 2))
        f = np.ones((s, s), np.float32)
        return (q.astype(np.float32), f * np.cos(2 * self.angle), f * np.sin(2 * self.angle),
                f * self.opening / self.preprocessing.width_scale)


def table_frame(k, T_base_camera, hole=None):
    """A frame of the table plane z = 0 seen from T_base_camera (z-depth, m)."""
    v, u = np.mgrid[0:k.height, 0:k.width].astype(np.float64)
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1)
    R, o = T_base_camera[:3, :3], T_base_camera[:3, 3]
    depth = (-o[2] / (rays @ R[2])).astype(np.float32)
    if hole is not None:
        c, r = hole
        depth[r - 1:r + 2, c - 1:c + 2] = 0.0  # a sensor hole at the grasp
    rgb = np.full((k.height, k.width, 3), 120, np.uint8)
    return make_frame(rgb, depth, k)


@pytest.mark.parametrize("tilt, azimuth, yaw", [(0, 0, 0.4), (30, 20, -1.1), (55, -60, 1.4)])
def test_round_trip_through_the_network_crop_for_tilted_cameras(tilt, azimuth, yaw):
    k = CameraIntrinsics(640, 480, 610.0, 605.0, 322.3, 241.7)  # crop 480 → resize 224
    T_base_camera = camera_pose(0.75, tilt, azimuth, target=(0.4, 0.0, 0.0))
    prep = Preprocessing(input_size=224)
    window = Predictor(PeakBackend(prep, 0, 0, 0, 0)).window((480, 640))
    assert window.size == 480 and window.output == 224
    # an integer network pixel (the peak is found exactly there) whose source pixel is an
    # integer too (depth is read at whole pixels): n ≡ 3 (mod 7) for the scale 224/480
    net_xy = (129.0, 94.0)
    src = geometry.transform(np.array([[*net_xy, 0.0, 1.0, 1.0]]), window.inverse)[0]
    assert np.allclose(src[:2], np.round(src[:2]), atol=1e-9)
    # the 3-D grasp on the table under that source pixel, closing at ``yaw``, 6 cm wide
    z = table_frame(k, T_base_camera).depth[0, 0]  # (only to build the ray below)
    ray = deproject(src[0], src[1], 1.0, k)
    R, o = T_base_camera[:3, :3], T_base_camera[:3, 3]
    s = -o[2] / (R[2] @ ray)
    p_true = o + R @ (ray * s)
    assert abs(p_true[2]) < 1e-12 and np.isfinite(z)
    closing = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    R_true = np.column_stack([closing, np.cross([0, 0, -1.0], closing), [0, 0, -1.0]])
    g_src = pose_to_pixel(p_true, R_true, 0.06, k, T_base_camera)
    assert np.allclose(g_src[:2], src[:2], atol=1e-9)
    g_net = window.to_network(g_src[None])[0]
    backend = PeakBackend(prep, *net_xy, g_net[geometry.ANGLE], g_net[geometry.OPENING])
    # an empty table (the geometry is under test): nothing stands on it, so the planner's
    # "no object above the support" check is turned off here
    planner = GraspPlanner(Predictor(backend), k, T_base_camera, top_k=1, require_object=False)
    for hole in (None, (int(round(src[0])), int(round(src[1])))):
        plan = planner.plan(table_frame(k, T_base_camera, hole))
        g = plan.best
        assert np.allclose(g.grasp[:2], g_src[:2], atol=1e-6)  # crop/resize inverted exactly
        tol = 1e-6 if hole is None else 1.5e-3  # a hole: median of the neighbours
        assert np.allclose(g.pose.p_base, p_true, atol=tol)
        # width and yaw: exact up to the perspective asymmetry of the two finger points about
        # the projected centre (pose_to_pixel keeps the centre, grasp_to_pose assumes
        # symmetric ends): < 0.1 mm and < 0.1° here
        assert g.pose.width_m == pytest.approx(0.06, abs=1e-4 if hole is None else 3e-4)
        assert geometry.angle_difference(g.pose.yaw, yaw) < np.deg2rad(0.1 if hole is None
                                                                      else 0.2)
        assert np.allclose(g.pose.approach, [0, 0, -1])
        # and back: the 3-D grasp projects onto the same image grasp
        back = pose_to_pixel(g.pose.p_base, g.pose.R_base_gripper, g.pose.width_m, k,
                             T_base_camera)
        assert np.allclose(back[:4], g_src[:4], atol=0.05 if hole is None else 0.5)
    # base ↔ camera consistency of the planned pose
    p_cam = (invert_transform(T_base_camera) @ np.append(g.pose.p_base, 1))[:3]
    assert np.allclose(p_cam, g.pose.p_camera, atol=1e-9)
    # the same grasp without calibration, approached along the camera ray
    again = grasp_to_pose(g.grasp, plan.prediction.grasps[0][0] * 0 + g.pose.depth, k)
    assert np.allclose(again.p_camera, g.pose.p_camera, atol=1e-9)
