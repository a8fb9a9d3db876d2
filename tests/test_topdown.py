"""The camera-aware top-down view: plane fit, height map, grasp mapping both ways."""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics, camera_pose, deproject
from egagrasp.grasp import geometry
from egagrasp.topdown import Workspace, fit_plane, range_to_z, topdown_view


def render_scene(k: CameraIntrinsics, T_world_camera: np.ndarray,
                 box=(-0.03, -0.02, 0.03, 0.02), box_h: float = 0.05) -> np.ndarray:
    """Analytic z-depth of a table (world z = 0) with a box top at z = box_h over ``box``
    (x0, y0, x1, y1 world metres); the box's sides are not drawn (rays through them hit the
    table or the top)."""
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    rays_c = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(u.shape)], -1)
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    rays_w = rays_c @ R.T
    z = np.full(u.shape, np.nan)
    for height, inside in ((0.0, None), (box_h, box)):
        t = (height - o[2]) / rays_w[..., 2]  # ray parameter = camera z (rays have z_c = 1)
        p = o + rays_w * t[..., None]
        ok = t > 0
        if inside is not None:
            x0, y0, x1, y1 = inside
            ok &= (p[..., 0] > x0) & (p[..., 0] < x1) & (p[..., 1] > y0) & (p[..., 1] < y1)
        z = np.where(ok & ~(z < t), t, z)  # the nearest surface wins
    return z.astype(np.float32)


def test_fit_plane_recovers_a_tilted_table():
    k = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)
    T = camera_pose(0.6, tilt_deg=40.0, azimuth_deg=20.0)
    depth = render_scene(k, T)
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    ok = np.isfinite(depth)
    p = deproject(u[ok], v[ok], depth[ok], k)
    plane = fit_plane(p, bend=False)
    # the table's normal in the camera frame is R^T (0, 0, 1); its distance is the eye height
    n_true = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(abs(plane.normal @ n_true))) < 0.2
    assert plane.distance == pytest.approx(T[2, 3], abs=1e-3)
    assert plane.tilt_deg == pytest.approx(40.0, abs=0.2)


def test_height_map_shows_the_box_at_its_height_and_metric_size():
    k = CameraIntrinsics(400, 300, 380.0, 380.0, 199.5, 149.5)
    T = camera_pose(0.5, tilt_deg=30.0)
    view = topdown_view(render_scene(k, T), k, resolution=0.0025)
    high = view.height > 0.025
    # 6 × 4 cm box at 2.5 mm/px = 24 × 16 px = 384 px² (± the edge pixels) where seen
    assert 300 < (high & view.observed).sum() < 470
    # behind it the table is hidden over 5 cm · tan 30° = 11.5 px; the nearest-pixel fill
    # gives about half of that shadow the box's height: 24 × 6 px more
    assert 384 + 80 < high.sum() < 384 + 220
    assert np.median(view.height[high]) == pytest.approx(0.05, abs=0.003)
    assert np.abs(np.median(view.height[~high])) < 0.002


@pytest.mark.parametrize("tilt", [0.0, 30.0, 55.0])
@pytest.mark.parametrize("size", [(640, 480, 585.0), (1280, 720, 910.0), (224, 224, 448.0)])
def test_grasps_round_trip_between_map_and_source(tilt, size):
    w, h, f = size
    k = CameraIntrinsics(w, h, f, f, (w - 1) / 2, (h - 1) / 2)
    T = camera_pose(0.7, tilt_deg=tilt, azimuth_deg=35.0)
    view = topdown_view(render_scene(k, T), k)
    rng = np.random.default_rng(1)
    hh, ww = view.shape
    g = np.column_stack([rng.uniform(0.3 * ww, 0.7 * ww, 20), rng.uniform(0.3 * hh, 0.7 * hh, 20),
                         rng.uniform(-np.pi / 2, np.pi / 2, 20), rng.uniform(10, 50, 20),
                         rng.uniform(4, 20, 20)])
    heights = rng.uniform(0.0, 0.1, 20)
    src = view.grasps_to_source(g, heights)
    back = view.grasps_from_source(src, heights)
    # centre and jaw are exact; opening/angle carry the perspective's second-order error
    np.testing.assert_allclose(back[:, [0, 1, 4]], g[:, [0, 1, 4]], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back[:, 3], g[:, 3], rtol=0.01)
    assert np.degrees(geometry.angle_difference(back[:, 2], g[:, 2])).max() < 0.5
    if tilt == 0.0:  # a camera straight above: the mapping is a similarity, exact
        np.testing.assert_allclose(back[:, 3:], g[:, 3:], rtol=1e-7)


def test_hand_worked_scale_of_a_camera_straight_above():
    # f = 500 px at 0.5 m: 1 source px = 1 mm on the table; the map has 2.5 mm pixels, so a
    # 100 px opening (10 cm) is 40 map px and the angle is unchanged (same image axes)
    k = CameraIntrinsics(400, 400, 500.0, 500.0, 199.5, 199.5)
    T = camera_pose(0.5, tilt_deg=0.0)
    view = topdown_view(render_scene(k, T, box=(1, 1, 2, 2)), k, resolution=0.0025)
    g = np.array([[199.5, 199.5, 0.4, 100.0, 20.0]])
    m = view.grasps_from_source(g, np.zeros(1))
    assert m[0, 3] == pytest.approx(40.0, rel=1e-3)
    assert m[0, 4] == pytest.approx(8.0, rel=1e-3)
    assert geometry.angle_difference(m[0, 2], 0.4) < 1e-3
    # the optical axis meets the table at the map pixel of the plane point below the camera
    u, v, hgt = view.to_map(np.array([[0.0, 0.0, 0.5]]))
    assert (m[0, 0], m[0, 1]) == pytest.approx((u[0], v[0]), abs=1e-6)
    assert hgt[0] == pytest.approx(0.0, abs=1e-4)


class _BoxBackend:
    """A deterministic 'network' on top-down inputs: quality 1 on pixels more than 2 cm high,
    angle 0, width 0.5 (= 32 map px)."""

    def __init__(self, prep):
        self.preprocessing = prep

    def __call__(self, x):
        hmap = x[0, 0] / 10.0  # the 'height' normalisation: metres × 10
        q = (hmap > 0.02).astype(np.float32)
        return q, np.ones_like(q), np.zeros_like(q), np.full_like(q, 0.5)


def test_the_same_scene_at_two_resolutions_gives_the_same_metric_grasp():
    from egagrasp.engine.predict import Predictor
    from egagrasp.preprocessing import topdown_preprocessing

    prep = topdown_preprocessing("d")
    predictor = Predictor(_BoxBackend(prep), postprocess={"quality_sigma": 0.0})
    T = camera_pose(0.6, tilt_deg=35.0, azimuth_deg=10.0)
    metric = []
    for w, h, f in ((640, 480, 600.0), (1280, 960, 1200.0)):
        k = CameraIntrinsics(w, h, f, f, (w - 1) / 2, (h - 1) / 2)
        depth = render_scene(k, T, box=(-0.04, -0.01, 0.04, 0.01))
        p = predictor.predict(None, depth, top_k=1, camera=k)
        assert len(p.grasps) == 1
        x, y = p.grasps[0, :2]
        z = depth[int(round(y)), int(round(x))]
        metric.append(deproject(np.array([x]), np.array([y]), np.array([z]), k)[0])
        # the opening is 32 map px = 8 cm whatever the camera: in source px it scales with f
        opening_m = p.grasps[0, 3] * z / f
        assert opening_m == pytest.approx(0.08, rel=0.15)
    assert np.linalg.norm(metric[0] - metric[1]) < 0.004


def test_workspace_box_restricts_the_search():
    from egagrasp.engine.predict import Predictor
    from egagrasp.preprocessing import topdown_preprocessing

    k = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5)
    T = camera_pose(0.6, tilt_deg=0.0)
    depth = render_scene(k, T, box=(-0.04, -0.01, 0.04, 0.01))
    predictor = Predictor(_BoxBackend(topdown_preprocessing("d")))
    # the box projects to the image centre; a pixel box on the left excludes it
    p = predictor.predict(None, depth, top_k=1, camera=k,
                          workspace=Workspace(box_px=(0, 0, 200, 480)))
    assert len(p.grasps) == 0
    p = predictor.predict(None, depth, top_k=1, camera=k,
                          workspace=Workspace(box_px=(200, 150, 440, 330)))
    assert len(p.grasps) == 1 and 200 <= p.grasps[0, 0] <= 440


def test_a_camera_aware_model_without_intrinsics_says_so():
    from egagrasp.engine.predict import Predictor
    from egagrasp.preprocessing import topdown_preprocessing

    predictor = Predictor(_BoxBackend(topdown_preprocessing("d")))
    with pytest.raises(ValueError, match="camera intrinsics"):
        predictor.predict(None, np.ones((100, 100), np.float32), top_k=1)


def test_range_to_z_inverts_the_euclidean_distance():
    k = CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)
    z = np.full((48, 48 + 16), 0.8, np.float32)
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    p = deproject(u.ravel(), v.ravel(), z.ravel(), k)
    r = np.linalg.norm(p, axis=1).reshape(48, 64)
    np.testing.assert_allclose(range_to_z(r, k), z, rtol=1e-6)


def test_cornell_sample_geometry(samples):
    """REAL-DATA.md: Cornell's rig looks at its table ≈ 50–55° off the optical axis from
    ≈ 0.65–0.7 m; the top-down view of its range images recovers that."""
    from egagrasp.data import io
    from egagrasp.data.cornell import CornellDataset

    d = io.read_depth(samples / "cornell" / "01" / "pcd0100d.tiff")
    k = CameraIntrinsics.from_dict(CornellDataset.default_camera)
    view = topdown_view(d, k, depth_is_range=True)
    assert 48 < view.plane.tilt_deg < 58
    assert 0.6 < view.plane.distance < 0.75


def test_a_camera_aware_model_exports_to_onnx_for_any_view_size(tmp_path):
    pytest.importorskip("onnxruntime")
    import torch

    from egagrasp import models
    from egagrasp.models.export import export_onnx
    from egagrasp.preprocessing import topdown_preprocessing

    net = models.build("ggcnn2", in_channels=1).eval()
    net.preprocessing = topdown_preprocessing("d")
    path = export_onnx(net, tmp_path / "m.onnx")
    ort = models.open_model(path, backend="onnxruntime")
    for h, w in ((96, 160), (128, 96)):
        x = np.random.default_rng(h).random((1, 1, h, w), dtype=np.float32)
        with torch.no_grad():
            ref = net(torch.from_numpy(x))
        for a, b in zip(ort(x), ref, strict=True):
            np.testing.assert_allclose(np.asarray(a).reshape(h, w), b.numpy().reshape(h, w),
                                       atol=1e-4)


def test_local_ground_removes_a_ramp_and_keeps_objects():
    from egagrasp.topdown import local_ground

    res = 0.0025
    h = np.tile(np.linspace(0.0, 0.05, 400, dtype=np.float32), (300, 1))  # 5 cm over 1 m
    h[140:160, 190:230] += 0.03  # a 5 × 10 cm object, 3 cm tall
    local = h - local_ground(h, res)
    away = np.ones(h.shape, bool)
    away[130:170, 180:240] = False
    away[:, :20] = away[:, 380:] = False
    assert np.abs(local[away]).max() < 0.006  # the ramp is gone, to a few mm
    assert np.median(local[145:155, 195:225]) == pytest.approx(0.03, abs=0.005)
    # and a view built with ground='local' maps grasps with heights above the plane
    k = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)
    T = camera_pose(0.5, tilt_deg=20.0)
    view = topdown_view(render_scene(k, T), k, ground="local")
    assert view.ground is not None
    top = view.height > 0.03
    assert np.median(view.height_at(*np.nonzero(top)[::-1])) == pytest.approx(0.05, abs=0.004)


def test_finger_check_refuses_a_finger_on_a_wall_and_keeps_a_free_grasp():
    from egagrasp.grasp.gripper import finger_clear

    k = CameraIntrinsics(400, 400, 500.0, 500.0, 199.5, 199.5)
    T = camera_pose(0.5, tilt_deg=0.0)
    # a 4 cm wide, 5 cm tall bar along y at x = 0; a 10 cm tall wall 7 cm to its right
    depth = render_scene(k, T, box=(-0.02, -0.05, 0.02, 0.05), box_h=0.05)
    wall = render_scene(k, T, box=(0.06, -0.1, 0.09, 0.1), box_h=0.10)
    depth = np.fmin(depth, wall)
    view = topdown_view(depth, k, resolution=0.0025)
    u, v, _ = view.to_map(np.array([[0.0, 0.0, 0.5]]))
    free = [u[0], v[0], 0.0, 0.06 / 0.0025, 8.0]  # 6 cm across the 4 cm bar: fingers on table
    wide = [u[0], v[0], 0.0, 0.13 / 0.0025, 8.0]  # 13 cm: the right finger lands on the wall
    along = [u[0], v[0], np.pi / 2, 0.06 / 0.0025, 8.0]  # along the 10 cm bar: on its top
    assert finger_clear(view, np.array([free, wide, along])).tolist() == [True, False, False]


def test_a_grasp_whose_fingers_land_on_the_object_opens_wider_until_they_clear():
    from egagrasp.grasp.gripper import finger_clear, widen_until_clear

    k = CameraIntrinsics(400, 400, 500.0, 500.0, 199.5, 199.5)
    T = camera_pose(0.5, tilt_deg=0.0)
    # a 6 cm wide, 5 cm tall bar along y at x = 0; a 10 cm tall wall 7.5 cm to its right
    depth = render_scene(k, T, box=(-0.03, -0.05, 0.03, 0.05), box_h=0.05)
    wall = render_scene(k, T, box=(0.075, -0.1, 0.1, 0.1), box_h=0.10)
    view = topdown_view(np.fmin(depth, wall), k, resolution=0.0025)
    u, v, _ = view.to_map(np.array([[0.0, 0.0, 0.5]]))
    r = 0.0025
    # fingers start 1 cm outside the opening: a 2 cm opening puts them 2 cm from the centre,
    # on the bar; × 1.5 = 3 cm still (2.5 cm); × 3 = 6 cm clears it (4–5.2 cm, wall at 7.5)
    narrow = [u[0], v[0], 0.0, 0.02 / r, 8.0]
    along = [u[0], v[0], np.pi / 2, 0.02 / r, 8.0]  # along the 10 cm bar: no opening clears
    assert finger_clear(view, np.array([narrow, along])).tolist() == [False, False]
    g, ok = widen_until_clear(view, np.array([narrow, along]), max_opening=0.16 / r,
                              factors=(1.5, 3.0))
    assert ok.tolist() == [True, False]
    assert g[0, 3] == pytest.approx(0.06 / r) and g[1, 3] == pytest.approx(0.02 / r)
    assert np.array_equal(g[:, [0, 1, 2, 4]], np.array([narrow, along])[:, [0, 1, 2, 4]])
    # the first factor that clears is kept, not the widest: 1.5 is not tried once 3 cleared
    g, ok = widen_until_clear(view, np.array([narrow]), max_opening=0.16 / r,
                              factors=(3.0, 4.0))
    assert ok[0] and g[0, 3] == pytest.approx(0.06 / r)
    # capped below what clears: still refused, its opening as predicted
    g, ok = widen_until_clear(view, np.array([narrow]), max_opening=0.03 / r,
                              factors=(1.5, 3.0))
    assert not ok[0] and g[0, 3] == pytest.approx(0.02 / r)


def test_fit_table_finds_a_synthetic_plane_and_refuses_empty_depth():
    """A plane 0.6 m from the camera, its normal 40° from the optical axis (about x): the
    depth of pixel (u, v) is −offset / (n · ray) (hand-worked), and the fit gives both back."""
    from egagrasp.topdown import fit_table

    k = CameraIntrinsics(fx=500.0, fy=500.0, cx=159.5, cy=119.5, width=320, height=240)
    t = np.radians(40.0)
    n = np.array([0.0, np.sin(t), -np.cos(t)])
    v, u = np.mgrid[0:240, 0:320]
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], -1)
    depth = (0.6 / -(rays @ n)).astype(np.float32)  # n·p + 0.6 = 0 with p = z·ray
    plane = fit_table(depth, k)
    assert plane.tilt_deg == pytest.approx(40.0, abs=0.05)
    assert plane.distance == pytest.approx(0.6, abs=1e-3)
    with pytest.raises(ValueError, match="valid pixels"):
        fit_table(np.zeros((240, 320), np.float32), k)
    with pytest.raises(ValueError, match="H×W"):
        fit_table(np.zeros(10, np.float32), k)
