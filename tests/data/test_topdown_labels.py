"""Labels and predictions between a real tilted frame and its top-down map (issue 23).

On the real Cornell samples (range depth, a Kinect ≈ 51° off straight down, the board's bend,
``ground: local``) a label drawn in image pixels is carried into the map, the training targets
are drawn there (cropped, rotated, scaled), and the network's grasps are carried back.  These
tests check each step against a computation of their own: the labels' 3-D finger points
deprojected from the depth image, the image pixels the target pixels come back to, and the
grasps the real prediction path returns for maps that equal the targets.
"""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp import models
from egagrasp.data import open_dataset
from egagrasp.data.preprocess import affine_invert
from egagrasp.grasp import geometry
from egagrasp.grasp.targets import draw_targets
from egagrasp.topdown import range_to_z


@pytest.fixture(scope="module")
def cornell_views(cornell_root, tmp_path_factory):
    """The ten samples as the packaged default's training set sees them: (dataset, raw
    samples, the views the prediction path renders)."""
    from egagrasp.engine.predict import Predictor

    prep = models.load("ggcnn2-dr").preprocessing
    ds = open_dataset("cornell", cornell_root, prep=prep, augment=True,
                      cache_dir=tmp_path_factory.mktemp("cache"))
    raws = [ds.load_raw(i) for i in range(len(ds))]
    # the view exactly as `predict` / `evaluate` build it (an oracle needs no network)
    pred = Predictor(_Oracle(None), preprocessing=prep)
    views = [pred.predict(r.rgb, r.depth, top_k=1, camera=ds.camera(i),
                          depth_is_range=True).view for i, r in enumerate(raws)]
    return ds, raws, views


class _Oracle:
    """A "network" whose four maps are the targets of the labels it is given (map pixels):
    what a perfectly trained model would output on its own training frame."""

    def __init__(self, grasps, width_scale: float = 64.0):
        self.grasps = grasps
        self.width_scale = width_scale

    def __call__(self, x):
        x = np.asarray(x)
        h, w = x.shape[-2:]
        if self.grasps is None:
            z = np.zeros((1, 1, h, w), np.float32)
            return z, z + 1, z, z
        maps = draw_targets(self.grasps, (h, w), width_scale=self.width_scale)
        return tuple(m[None, None] for m in maps)


def _deprojected_fingers(raw, view, k):
    """Independent of the view's ray casting: each label's centre deprojected from the
    depth image (median z of the 7×7 px around it), its two finger points where their rays
    meet the plane through that centre tangent to the fitted support (the support is bent:
    its quadratic's gradient, by finite differences), in the plane axes' metres."""
    z = range_to_z(raw.depth, k)
    ax = view.axes
    bend = view.plane.bend
    out = []
    for x, y, a, o, _ in raw.grasps:
        win = z[int(round(y)) - 3:int(round(y)) + 4, int(round(x)) - 3:int(round(x)) + 4]
        zc = float(np.median(win[np.isfinite(win) & (win > 0)]))
        pc = np.array([(x - k.cx) / k.fx * zc, (y - k.cy) / k.fy * zc, zc])
        px, py, e = pc @ ax[0], pc @ ax[1], 1e-4
        gx = (bend(px + e, py) - bend(px - e, py)) / (2 * e)
        gy = (bend(px, py + e) - bend(px, py - e)) / (2 * e)
        n = ax[2] - gx * ax[0] - gy * ax[1]  # the gradient of the height above the surface
        pts = [pc]
        for s in (-1.0, 1.0):
            u, v = x + s * np.cos(a) * o / 2, y - s * np.sin(a) * o / 2
            ray = np.array([(u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0])
            pts.append(ray * (pc @ n) / (ray @ n))  # the ray meets the tangent plane
        out.append(np.array(pts) @ ax[:2].T)  # (3, 2): centre, finger −, finger +
    return np.array(out)


def test_labels_land_in_the_map_where_their_3d_points_are(cornell_views):
    """Each label carried into the map (what the targets are drawn from) sits at its own
    deprojected 3-D centre, opens along its fingers' 3-D axis (the map's angle sign: image
    y down, map v along y_v) by their metric distance, on top of what the depth saw there."""
    ds, raws, views = cornell_views
    res = views[0].resolution
    for i, (raw, view) in enumerate(zip(raws, views, strict=True)):
        k = ds.camera(i)
        g = ds.topdown_grasps(i)
        assert len(g) == len(raw.grasps)
        f = _deprojected_fingers(raw, view, k)
        u = (f[:, 0, 0] - view.origin[0]) / res
        v = (f[:, 0, 1] - view.origin[1]) / res
        # the bend of the support moves a centre by its slope × height: < 1.5 px here
        assert np.abs(g[:, 0] - u).max() < 1.5 and np.abs(g[:, 1] - v).max() < 1.5
        d = f[:, 2] - f[:, 1]
        opening = np.hypot(d[:, 0], d[:, 1]) / res
        np.testing.assert_allclose(g[:, 3], opening, rtol=0.01)
        angle = np.arctan2(-d[:, 1], d[:, 0])  # the project convention in map pixels
        assert np.degrees(geometry.angle_difference(g[:, 2], angle)).max() < 2.0
        # the dataset's cached map is the one the prediction path renders
        np.testing.assert_array_equal(ds.arrays(i)["depth"], view.height)


def test_a_label_carried_to_the_map_and_back_as_a_prediction_is_the_label(cornell_views):
    """Every label of the tilted real frames → map (training) → back as the prediction path
    maps a grasp found there (the map's own heights): the same centre, angle and opening."""
    ds, raws, views = cornell_views
    for i, (raw, view) in enumerate(zip(raws, views, strict=True)):
        back = view.grasps_to_source(ds.topdown_grasps(i))
        src = raw.grasps
        assert np.hypot(*(back[:, :2] - src[:, :2]).T).max() < 1.5, ds.item_ids[i]
        assert np.degrees(geometry.angle_difference(back[:, 2], src[:, 2])).max() < 1.0
        np.testing.assert_allclose(back[:, 3], src[:, 3], rtol=0.02)
        np.testing.assert_allclose(back[:, 4], src[:, 4], rtol=0.02)


def test_maps_equal_to_the_targets_predict_the_labels_through_the_frame_path(cornell_views):
    """The prediction path a user runs (whole frame → view → network → peaks → image),
    given maps that equal the training targets of one label, returns that label in the
    image: its angle and opening, and a centre inside the label's centre region (the
    targets' plateau: the central third of the opening by the whole jaw, where the peak
    finder may pick any pixel) — three labels of every sample."""
    from egagrasp.engine.predict import Predictor

    ds, raws, views = cornell_views
    prep = ds.prep
    for i, raw in enumerate(raws):
        g_map = ds.topdown_grasps(i)
        for j in range(min(3, len(g_map))):
            pred = Predictor(_Oracle(g_map[j:j + 1], prep.width_scale), preprocessing=prep)
            p = pred.predict(raw.rgb, raw.depth, top_k=1, camera=ds.camera(i),
                             depth_is_range=True)
            got, want = p.grasps[0], raw.grasps[j]
            region = want.copy()
            region[3] /= 3  # the centre region the targets fill
            assert _inside_rectangles(got[None, :2], region[None], grow=1.5)[0], \
                (ds.item_ids[i], j)
            # the peak finder reads cos/sin blurred (σ = 2 px): on a small label's centre
            # region the background's "angle 0" leaks in (up to 9° here); a flipped sign or
            # a mirrored map would be off by twice the angle
            assert np.degrees(geometry.angle_difference(got[2], want[2])) < 10.0
            assert got[3] == pytest.approx(want[3], rel=0.05)


def _inside_rectangles(pts: np.ndarray, grasps: np.ndarray, grow: float = 1.0) -> np.ndarray:
    """Which image points (N, 2) lie inside any of the rectangles (grown by ``grow`` px)."""
    inside = np.zeros(len(pts), bool)
    for x, y, a, o, j in grasps:
        d = pts - [x, y]
        along = d[:, 0] * np.cos(a) - d[:, 1] * np.sin(a)
        across = d[:, 0] * np.sin(a) + d[:, 1] * np.cos(a)
        inside |= (np.abs(along) <= o / 2 + grow) & (np.abs(across) <= j / 2 + grow)
    return inside


def test_training_targets_rendered_back_into_the_image_cover_the_labelled_rectangles(
        cornell_views):
    """Augmented training crops (any rotation, ±15 % scale, shifts; the crop's content and
    its targets moved by one affine): every positive target pixel, carried back through the
    crop's affine and the map's heights into the image, lies in a labelled rectangle, the
    back-projected pixels reach every labelled centre region in the crop, and the crop's
    height is the map's at the same place (image and targets moved alike)."""
    ds, raws, views = cornell_views
    for i, (raw, view) in enumerate(zip(raws, views, strict=True)):
        for rep in range(3):
            rng = np.random.default_rng(100 * rep + i)
            _, depth, g_crop, m = ds.view(i, np.random.default_rng(100 * rep + i))
            s = ds.sample(i, rng)
            q = s["quality"][0].numpy() > 0
            rr, cc = np.nonzero(q)
            assert len(rr) > 20
            inv = affine_invert(m)
            mu = inv[0, 0] * cc + inv[0, 1] * rr + inv[0, 2]
            mv = inv[1, 0] * cc + inv[1, 1] * rr + inv[1, 2]
            # the warped crop shows the map at those places (cv2's affine = the grasps')
            hv = view.height[np.clip(np.rint(mv).astype(int), 0, view.shape[0] - 1),
                             np.clip(np.rint(mu).astype(int), 0, view.shape[1] - 1)]
            assert np.median(np.abs(depth[rr, cc] - hv)) < 0.002
            # each target pixel at the height of the nearest label (a label is drawn at
            # its centre's height), its own deprojection from the depth image
            heights = view.label_heights(raw.grasps, range_to_z(raw.depth, view.intrinsics))
            centres = geometry.transform(ds.topdown_grasps(i), m)[:, :2]
            near = np.argmin(np.hypot(cc[:, None] - centres[None, :, 0],
                                      rr[:, None] - centres[None, :, 1]), axis=1)
            x, y = view.map_to_source(mu, mv, heights[near])
            pts = np.column_stack([x, y])
            # a map pixel is ≈ 1.7 source px at this distance: allow one of them (a pixel
            # where labels overlap may take the height of another than its own)
            assert _inside_rectangles(pts, raw.grasps, grow=2.0).mean() > 0.98, \
                (ds.item_ids[i], rep)
            # every label whose centre the crop shows has target pixels at its centre
            for lab, c in zip(raw.grasps, centres, strict=True):
                if 5 <= c[0] < q.shape[1] - 5 and 5 <= c[1] < q.shape[0] - 5:
                    assert np.hypot(x - lab[0], y - lab[1]).min() < 2.0, (ds.item_ids[i], rep)
