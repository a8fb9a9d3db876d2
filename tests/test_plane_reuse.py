"""The kept support plane of a fixed camera (issue 26, :class:`egagrasp.topdown.PlaneCache`):
a frame that passes the cheap check is viewed with the kept plane, one that fails it is
fitted afresh.

Tolerances (against the current implementation, a fresh fit of the same frame):
* the frame the plane was fitted to, viewed again with it kept: identical view (``height``,
  ``rgb``, ``observed``, ``allowed``, plane) and identical grasps;
* a new frame of the same table (1 mm depth noise, an object added): the plane is kept; the
  map's heights are within 3 mm of a fresh fit's at ≥ 95 % of the pixels and their median
  difference ≤ 0.5 mm (the rest: object edges, which move by a fraction of a pixel when the
  plane's axes change); the default model's top-5 grasps each match a fresh-fit grasp within
  1 px (centre, opening, jaw) and 2° (measured: ≤ 0.2 px, < 1°);
* a moved table (the depth shifted by 3 cm or 5 mm, the cloud rotated by 3°): refitted, and the
  view is identical to a fresh fit's.
"""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp import table_plane, topdown
from egagrasp.camera import CameraIntrinsics
from egagrasp.topdown import REUSE_SAMPLE, PlaneCache, Workspace, topdown_view


@pytest.fixture(scope="module")
def frame(tabletop_frame):
    return tabletop_frame


@pytest.fixture(scope="module")
def predictor():
    from egagrasp import models
    from egagrasp.engine.predict import Predictor
    from egagrasp.models.hub import DEFAULT_WEIGHTS

    return Predictor(models.open_model(DEFAULT_WEIGHTS, log=None))


def assert_identical(a, b) -> None:
    assert a.shape == b.shape
    np.testing.assert_array_equal(a.origin, b.origin)
    np.testing.assert_array_equal(a.plane.normal, b.plane.normal)
    assert (a.plane.offset, a.plane.curve, a.plane.inliers) == \
        (b.plane.offset, b.plane.curve, b.plane.inliers)
    np.testing.assert_array_equal(a.height, b.height)
    np.testing.assert_array_equal(a.observed, b.observed)
    np.testing.assert_array_equal(a.allowed, b.allowed)
    if a.rgb is not None or b.rgb is not None:
        np.testing.assert_array_equal(a.rgb, b.rgb)


def new_frame(depth: np.ndarray, seed: int = 1) -> np.ndarray:
    """The same table a moment later: 1 mm noise and a 4-cm object put on it."""
    d = depth + np.random.default_rng(seed).normal(0, 0.001, depth.shape)
    d[520:580, 860:940] -= 0.04
    return d.astype(np.float32)


def rotated(depth: np.ndarray, k: CameraIntrinsics, deg: float, axis: int) -> np.ndarray:
    """The frame's points rotated by ``deg`` about the camera x (``axis`` 0) or y (1) axis
    through their median point (the table tilted under a fixed camera), re-rendered
    (nearest point per pixel; pixels no point falls in are holes)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth.astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    p = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], -1)[ok]
    c = np.median(p, axis=0)
    a = np.radians(deg)
    i, j = ((1, 2), (0, 2))[axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = np.cos(a)
    R[i, j], R[j, i] = -np.sin(a), np.sin(a)
    q = (p - c) @ R.T + c
    uu = np.rint(q[:, 0] / q[:, 2] * k.fx + k.cx).astype(int)
    vv = np.rint(q[:, 1] / q[:, 2] * k.fy + k.cy).astype(int)
    inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
    out = np.full((h, w), np.inf)
    np.minimum.at(out, (vv[inside], uu[inside]), q[inside, 2])
    return np.where(np.isfinite(out), out, 0.0).astype(np.float32)


def test_the_kept_plane_on_its_own_frame_gives_the_fresh_view(samples):
    from egagrasp.bench.camera import _frames

    for _, rgb, depth, k, is_range in _frames(samples):  # RealSense, Cornell (range), Jacquard
        table = PlaneCache()
        first = topdown_view(depth, k, rgb, depth_is_range=is_range, table=table)
        assert table.last["plane"] == "fitted" and table.fitted == 1
        assert table._terms is None  # a fitted frame projects as without a cache
        again = topdown_view(depth, k, rgb, depth_is_range=is_range, table=table)
        assert table.last["plane"] == "kept" and table.kept == 1
        assert table.last["share"] == 1.0 and table.last["drift_m"] == 0.0
        fresh = topdown_view(depth, k, rgb, depth_is_range=is_range)
        assert_identical(first, fresh)
        assert_identical(again, fresh)
        # the third frame also reuses the grid factors of the projection the second kept
        assert table._terms is not None
        assert_identical(topdown_view(depth, k, rgb, depth_is_range=is_range, table=table),
                         fresh)


def test_a_new_frame_of_the_same_table_keeps_the_plane_within_tolerance(frame):
    rgb, depth, k = frame
    table = PlaneCache()
    topdown_view(depth, k, rgb, table=table)
    d2 = new_frame(depth)
    kept = topdown_view(d2, k, rgb, table=table)
    assert table.last["plane"] == "kept", table.last
    assert kept.plane is table.plane
    fresh = topdown_view(d2, k, rgb)
    assert kept.shape == fresh.shape
    dh = np.abs(kept.height.astype(np.float64) - fresh.height)
    assert np.median(dh) <= 0.0005
    assert np.mean(dh <= 0.003) >= 0.95
    # the two planes agree on the table to within the drift the check allows
    p = kept.to_camera(*np.meshgrid(np.arange(0, kept.shape[1], 20),
                                    np.arange(0, kept.shape[0], 20)), np.zeros(1))
    assert np.abs(fresh.plane.height(p)).max() <= topdown.REUSE_MAX_DRIFT + 0.001


def match(a: np.ndarray, b: np.ndarray, px: float, deg: float) -> None:
    """Every grasp of ``b`` has one of ``a`` within ``px`` (centre, opening, jaw) and ``deg``."""
    assert len(a) == len(b)
    for g in b:
        i = int(np.argmin(np.hypot(a[:, 0] - g[0], a[:, 1] - g[1])))
        assert np.hypot(*(a[i, :2] - g[:2])) <= px
        d_angle = (a[i, 2] - g[2] + np.pi / 2) % np.pi - np.pi / 2
        assert abs(np.degrees(d_angle)) <= deg
        assert abs(a[i, 3] - g[3]) <= px and abs(a[i, 4] - g[4]) <= px


def test_grasps_with_the_kept_plane_match_a_fresh_fit(frame, predictor):
    rgb, depth, k = frame
    kw = {"top_k": 5, "camera": k, "collision_check": True}
    table = PlaneCache()
    first = predictor.predict(rgb, depth, table=table, **kw)
    again = predictor.predict(rgb, depth, table=table, **kw)
    assert table.last["plane"] == "kept"
    np.testing.assert_array_equal(again.grasps, first.grasps)
    np.testing.assert_array_equal(again.grasps, predictor.predict(rgb, depth, **kw).grasps)
    d2 = new_frame(depth)
    kept = predictor.predict(rgb, d2, table=table, **kw)
    assert table.last["plane"] == "kept"
    fresh = predictor.predict(rgb, d2, **kw)
    assert len(fresh.grasps) == 5
    match(kept.grasps, fresh.grasps, px=1.0, deg=2.0)


@pytest.mark.parametrize("move", ["shift 3 cm", "shift 5 mm", "tilt 3° about x",
                                  "tilt 3° about y"])
def test_a_moved_table_is_refitted_as_a_fresh_fit(frame, move):
    rgb, depth, k = frame
    if move.startswith("shift"):
        moved = depth + (0.03 if "3 cm" in move else 0.005)
    else:
        moved = rotated(depth, k, 3.0, 0 if move.endswith("x") else 1)
    table = PlaneCache()
    topdown_view(depth, k, rgb, table=table)
    old = table.plane
    view = topdown_view(moved, k, rgb, table=table)
    assert table.last["plane"] == "fitted", table.last
    why = table.last["why"]
    assert ("moved by" in why) if move == "shift 5 mm" else ("lie within 15 mm" in why \
                                                              or "moved by" in why)
    assert table.plane is not old and table.fitted == 2 and table.kept == 0
    assert_identical(view, topdown_view(moved, k, rgb))
    # and the new plane is kept for the moved table's next frame
    topdown_view(moved, k, rgb, table=table)
    assert table.last["plane"] == "kept"


def test_a_small_drift_keeps_the_plane_a_larger_one_does_not(frame):
    rgb, depth, k = frame
    table = PlaneCache()
    topdown_view(depth, k, rgb, table=table)
    topdown_view(depth + 0.001, k, rgb, table=table)
    assert table.last["plane"] == "kept" and table.last["drift_m"] < 0.0015
    table.max_drift = 0.0005  # the threshold is the check's, not the frame's
    topdown_view(depth + 0.001, k, rgb, table=table)
    assert table.last["plane"] == "fitted" and "moved by" in table.last["why"]


def test_another_camera_or_workspace_is_refitted(frame):
    rgb, depth, k = frame
    table = PlaneCache()
    topdown_view(depth, k, rgb, table=table)
    k2 = CameraIntrinsics(k.width, k.height, k.fx * 1.01, k.fy * 1.01, k.cx, k.cy)
    assert_identical(topdown_view(depth, k2, rgb, table=table), topdown_view(depth, k2, rgb))
    assert table.last["why"] == "another camera or workspace"
    ws = Workspace(box_px=(200, 100, 1100, 700))
    topdown_view(depth, k2, rgb, workspace=ws, table=table)
    assert table.last["why"] == "another camera or workspace"
    topdown_view(depth, k2, rgb, workspace=ws, table=table)
    assert table.last["plane"] == "kept"
    # a given plane takes precedence and leaves the cache alone
    topdown_view(depth, k, rgb, plane=table.plane, table=table)
    assert table.fitted == 3 and table.kept == 1


def test_holes_where_the_table_was_refit(frame):
    rgb, depth, k = frame
    table = PlaneCache()
    topdown_view(depth, k, rgb, table=table)
    d = depth.copy()
    d[:, : 3 * d.shape[1] // 4] = np.nan  # three quarters of the frame lost
    try:
        topdown_view(d, k, None, table=table)
    except ValueError:
        pass
    assert table.last["plane"] == "fitted" and "have depth" in table.last["why"]


def test_the_check_touches_far_fewer_points_than_a_fit(frame, monkeypatch):
    rgb, depth, k = frame
    scored = []  # (points, hypotheses) of every RANSAC scoring
    ransac = table_plane._ransac_best  # the fit (table_plane._fit_sample) looks it up there

    def counting(sub, n, off, threshold, block=128):
        scored.append((len(sub), len(n)))
        return ransac(sub, n, off, threshold, block)

    monkeypatch.setattr(table_plane, "_ransac_best", counting)
    table = PlaneCache()
    topdown_view(depth, k, rgb, table=table)
    assert len(scored) == 1
    fit_points, hypotheses = scored[0]
    assert fit_points == 4000 and hypotheses > 200
    topdown_view(new_frame(depth), k, rgb, table=table)
    assert table.last["plane"] == "kept"
    assert len(scored) == 1  # no RANSAC for the kept plane
    checked = table.last["points"]  # depth readings the check took: one residual each
    assert checked == REUSE_SAMPLE
    assert checked < fit_points / 3
    assert 100 * checked < fit_points * hypotheses


def test_plane_cache_rejects_bad_thresholds():
    with pytest.raises(ValueError, match="share"):
        PlaneCache(min_share=1.5)
    with pytest.raises(ValueError, match="positive"):
        PlaneCache(max_drift=0)
    with pytest.raises(ValueError, match="sample"):
        PlaneCache(sample=4)


def test_datasets_fit_every_frame(frame):
    """make_input without ``table`` (the datasets' and evaluation's call) never reuses."""
    from egagrasp.data.preprocess import make_input
    from egagrasp.preprocessing import topdown_preprocessing

    rgb, depth, k = frame
    prep = topdown_preprocessing("d")
    a = make_input(None, depth, prep, k).view
    b = make_input(None, depth + 0.03, prep, k).view
    assert a.plane.offset != b.plane.offset
    table = PlaneCache()
    make_input(None, depth, prep, k, table=table)
    make_input(None, depth, prep, k, table=table)
    assert table.kept == 1


def test_a_kept_plane_runs_nothing_of_the_fit(frame, monkeypatch):
    """From the second kept frame on, only the cheap check runs: no sample, no RANSAC, no
    plane axes, no projection factors (all kept with the plane), and the same view."""
    rgb, depth, k = frame
    table = PlaneCache()
    topdown_view(depth, k, None, table=table)  # fits
    topdown_view(depth, k, None, table=table)  # kept: keeps the grid's factors too

    def refuse(*args, **kwargs):
        raise AssertionError("part of the plane fit ran for a kept plane")

    for module, name in ((topdown, "_fit_pixels"), (topdown, "_plane_axes"),
                         (topdown, "_grid_terms"), (table_plane, "_grid_terms"),
                         (table_plane, "_fit_sample"), (table_plane, "_plane_axes")):
        monkeypatch.setattr(module, name, refuse)
    kept = topdown_view(new_frame(depth), k, None, table=table)
    assert table.last["plane"] == "kept" and table.kept == 2
    monkeypatch.undo()
    fresh_plane = topdown_view(new_frame(depth), k, None, plane=table.plane)
    np.testing.assert_array_equal(kept.height, fresh_plane.height)
    np.testing.assert_array_equal(kept.observed, fresh_plane.observed)
