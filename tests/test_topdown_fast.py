"""The fast top-down view (issue 26) against the frozen copy of the old one
(egagrasp.bench.topdown_reference), on the real sample frames and on synthetic scenes.

Tolerances (the new view is built from the same points with reordered float64 arithmetic):
* the map's shape and origin: equal (origin to 1e-12 m);
* ``observed``, ``allowed``: identical; ``rgb``: identical;
* ``height``: max |difference| ≤ 1e-6 m over the whole map (measured: ≤ 1e-11 m — the fill
  uses the same exact Euclidean feature transform, so ties are broken the same way);
* the plane: normals within 1e-9, offsets and bend coefficients within 1e-9;
* ``egagrasp predict`` with the packaged default model: the same top-5 grasps, centres within
  1 px, angles within 1°, openings within 1 px (measured: identical).
Timings are not asserted here: ``egagrasp bench camera`` measures old and new side by side.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from egagrasp import topdown as fast
from egagrasp.bench import topdown_reference as ref
from egagrasp.camera import CameraIntrinsics, camera_pose

H_TOL = 1e-6


def _scene(k: CameraIntrinsics, tilt: float, seed: int = 0) -> np.ndarray:
    """z-depth of a slightly bent table with three boxes, some noise and holes."""
    rng = np.random.default_rng(seed)
    T = camera_pose(0.6, tilt_deg=tilt, azimuth_deg=25.0)
    u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(u.shape)], -1) @ T[:3, :3].T
    o = T[:3, 3]
    z = np.full(u.shape, np.nan)
    boxes = [(0.0, None), (0.04, (-0.06, -0.03, 0.0, 0.02)), (0.09, (0.03, -0.05, 0.07, 0.0)),
             (0.02, (-0.02, 0.04, 0.05, 0.08))]
    for hgt, box in boxes:
        t = (hgt - o[2]) / rays[..., 2]
        p = o + rays * t[..., None]
        ok = t > 0
        if box is not None:
            ok &= (p[..., 0] > box[0]) & (p[..., 0] < box[2]) & (p[..., 1] > box[1]) \
                & (p[..., 1] < box[3])
        else:  # bend the table by a few mm
            t = t * (1 + 0.004 * (p[..., 0] ** 2 + p[..., 1] ** 2))
        z = np.where(ok & ~(z < t), t, z)
    z = z + rng.normal(0, 0.001, z.shape)
    z[rng.random(z.shape) < 0.03] = 0.0  # dropouts
    return z.astype(np.float32)


def assert_same_view(a, b, h_tol: float = H_TOL) -> None:
    assert a.shape == b.shape
    np.testing.assert_allclose(b.origin, a.origin, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.axes, a.axes, rtol=0, atol=1e-9)
    assert abs(a.plane.offset - b.plane.offset) < 1e-9
    np.testing.assert_allclose(b.plane.curve, a.plane.curve, rtol=0, atol=1e-9)
    assert a.plane.inliers == b.plane.inliers
    assert b.height.dtype == np.float32
    np.testing.assert_array_equal(b.observed, a.observed)
    np.testing.assert_array_equal(b.allowed, a.allowed)
    assert float(np.abs(a.height - b.height).max()) <= h_tol
    if a.ground is not None:
        assert float(np.abs(a.ground - b.ground).max()) <= h_tol
    if a.rgb is not None:
        np.testing.assert_array_equal(b.rgb, a.rgb)


def _sample_frames(samples):
    from egagrasp.bench.camera import _frames

    return _frames(samples)


@pytest.mark.parametrize("ground", ["local", "plane"])
def test_the_fast_view_of_the_real_frames_is_the_old_one(samples, ground):
    for label, rgb, depth, k, is_range in _sample_frames(samples):
        for colour in (None, rgb):
            a = ref.topdown_view(depth, k, colour, depth_is_range=is_range, ground=ground)
            b = fast.topdown_view(depth, k, colour, depth_is_range=is_range, ground=ground)
            assert_same_view(a, b), label


@pytest.mark.parametrize("tilt", [0.0, 35.0, 60.0])
@pytest.mark.parametrize("resolution", [0.0025, 0.004, 0.0015])
def test_the_fast_view_of_synthetic_scenes_is_the_old_one(tilt, resolution):
    k = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5)
    depth = _scene(k, tilt)
    rgb = (np.random.default_rng(1).random((480, 640, 3)) * 255).astype(np.uint8)
    a = ref.topdown_view(depth, k, rgb, resolution=resolution, ground="local")
    b = fast.topdown_view(depth, k, rgb, resolution=resolution, ground="local")
    assert_same_view(a, b)


def test_workspaces_and_a_given_plane_give_the_old_view():
    k = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5)
    depth = _scene(k, 30.0, seed=3)
    mask = np.zeros((480, 640), bool)
    mask[100:400, 150:500] = True
    full = ref.topdown_view(depth, k)
    cx, cy = full.origin + np.array(full.shape[::-1]) * full.resolution / 2  # on the table
    for ws in (fast.Workspace(box_px=(100, 80, 560, 420)), fast.Workspace(mask=mask),
               fast.Workspace(box_m=(cx - 0.08, cy - 0.06, cx + 0.08, cy + 0.06))):
        assert_same_view(ref.topdown_view(depth, k, workspace=ws),
                         fast.topdown_view(depth, k, workspace=ws))
    plane = ref.fit_table(depth, k)
    assert_same_view(ref.topdown_view(depth, k, plane=plane),
                     fast.topdown_view(depth, k, plane=plane))


def test_range_images_give_the_old_view():
    k = CameraIntrinsics(640, 480, 585.0, 585.0, 319.5, 239.5)
    z = _scene(k, 20.0, seed=5).astype(np.float64)
    u, v = np.meshgrid((np.arange(640) - k.cx) / k.fx, (np.arange(480) - k.cy) / k.fy)
    r = (z * np.sqrt(u * u + v * v + 1)).astype(np.float32)
    assert_same_view(ref.topdown_view(r, k, depth_is_range=True),
                     fast.topdown_view(r, k, depth_is_range=True))


def test_fit_table_and_fit_plane_give_the_old_plane(samples):
    for _, _, depth, k, is_range in _sample_frames(samples):
        for stride in (4, 2):
            a = ref.fit_table(depth, k, is_range, stride=stride)
            b = fast.fit_table(depth, k, is_range, stride=stride)
            np.testing.assert_allclose(b.normal, a.normal, rtol=0, atol=1e-9)
            assert abs(a.offset - b.offset) < 1e-9 and a.inliers == b.inliers
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.3, 0.3, (30000, 2))
    z = 0.7 + 0.2 * xy[:, 0] + 0.05 * xy[:, 1] ** 2 + rng.normal(0, 0.002, 30000)
    z[:6000] -= rng.uniform(0.02, 0.2, 6000)  # objects above the table
    p = np.column_stack([xy * z[:, None], z])
    for bend in (True, False):
        a, b = ref.fit_plane(p, bend=bend), fast.fit_plane(p, bend=bend)
        np.testing.assert_allclose(b.normal, a.normal, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.curve, a.curve, rtol=0, atol=1e-9)
        assert abs(a.offset - b.offset) < 1e-9 and a.inliers == b.inliers


def test_exact_percentile_and_median_helpers_match_numpy():
    rng = np.random.default_rng(4)
    for i in range(60):
        n = int(rng.integers(1000, 200000))
        v = rng.normal(size=n) * rng.uniform(0.01, 1)
        if i % 3 == 0:
            v = np.round(v, 2)  # many equal values
        for q in (0.2, 99.8):
            assert fast._percentile_exact(v, q) == float(np.percentile(v, q))
    for i in range(30):
        hh, ww = (int(x) for x in rng.integers(50, 700, 2))
        z = rng.uniform(0.2, 2.0, (hh, ww)).astype(np.float32)
        z[rng.random((hh, ww)) < 0.2] = 0
        z[rng.random((hh, ww)) < 0.05] = np.nan
        z[rng.random((hh, ww)) < 0.01] = 30.0
        if i % 2:
            z = np.round(z, 3)
        valid = (z > 0.05) & (z < 10)
        expect = float(np.nanmedian(np.where(valid, z, np.nan)))
        assert fast._median_valid(z, valid, int(valid.sum())) == expect


def test_allowed_mask_is_scipys_iterated_closing():
    rng = np.random.default_rng(5)
    for i in range(12):
        obs = rng.random((120, 170)) < rng.uniform(0.05, 0.9)
        obs[:, :i] = False  # empty borders: scipy's erosion treats outside as 0
        for gap in (2, 3, 5):
            want = ndimage.binary_dilation(ndimage.binary_closing(obs, iterations=gap) | obs,
                                           iterations=2)
            np.testing.assert_array_equal(fast._allowed_mask(obs, gap), want)


def test_fast_percentile_window_and_ground_are_scipys():
    rng = np.random.default_rng(6)
    for shape in ((31, 50), (7, 9), (73, 80)):
        a = rng.random(shape).astype(np.float32)
        for size in (3, 15):
            np.testing.assert_array_equal(
                fast._percentile_window(a, 20, size),
                ndimage.percentile_filter(a, 20, size=size, mode="nearest"))
    h = (rng.random((254, 403)) * 0.05).astype(np.float32)
    np.testing.assert_array_equal(fast._local_ground_fast(h, 0.0025),
                                  fast.local_ground(h, 0.0025))


def test_nearest_fill_is_the_old_fill():
    rng = np.random.default_rng(7)
    for frac in (0.02, 0.3, 0.9):
        known = rng.random((90, 130)) < frac
        values = rng.random((90, 130, 3)).astype(np.float32)
        np.testing.assert_array_equal(fast._nearest_fill(values, known),
                                      ref._nearest_fill(values, known))


def test_predict_gives_the_old_grasps_on_the_shared_frames(samples, monkeypatch):
    from egagrasp import models
    from egagrasp.engine.predict import Predictor
    from egagrasp.grasp import geometry
    from egagrasp.models.hub import DEFAULT_WEIGHTS

    predictor = Predictor(models.open_model(DEFAULT_WEIGHTS, log=None))
    for _, _, depth, k, is_range in _sample_frames(samples):
        new = predictor.predict(None, depth, top_k=5, camera=k, depth_is_range=is_range)
        with monkeypatch.context() as m:
            m.setattr(fast, "topdown_view", ref.topdown_view)
            old = predictor.predict(None, depth, top_k=5, camera=k, depth_is_range=is_range)
        assert len(new.grasps) == len(old.grasps) == 5
        g0, g1 = old.grasps, new.grasps
        assert np.hypot(*(g1[:, :2] - g0[:, :2]).T).max() <= 1.0
        assert np.degrees(np.abs(geometry.wrap_angle(g1[:, 2] - g0[:, 2]))).max() <= 1.0
        assert np.abs(g1[:, 3] - g0[:, 3]).max() <= 1.0
