"""make_input, CropWindow exactness, hole filling, normalisation and channel order."""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp.data.preprocess import (
    CropWindow,
    crop_window,
    fill_depth_holes,
    gt_centre,
    make_input,
    stack_channels,
)
from egagrasp.grasp import geometry
from egagrasp.preprocessing import Preprocessing


def tensor_and_window(rgb, depth, prep):
    """(network input, crop window) of a frame through :func:`make_input`."""
    inp = make_input(rgb, depth, prep)
    return inp.tensor(), inp.window


def scene(h=480, w=640, seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = (1.0 + 0.1 * rng.random((h, w))).astype(np.float32)
    return rgb, depth


def test_window_inverse_round_trip_is_exact():
    rgb, depth = scene()
    x, win = tensor_and_window(rgb, depth, Preprocessing(crop_size=300))
    assert x.shape == (4, 224, 224) and x.dtype == np.float32
    np.testing.assert_allclose(win.matrix @ np.vstack([win.inverse, [0, 0, 1]]),
                               [[1, 0, 0], [0, 1, 0]], atol=1e-12)
    g = np.array([[10.3, 200.7, 0.4, 30.0, 12.0], [223.0, 0.0, -1.2, 80.5, 20.0]])
    back = win.to_source(win.to_network(g))
    np.testing.assert_allclose(back, g, atol=1e-9)
    # network pixel centres map to the source pixels cv2.resize samples
    src = geometry.transform(g, win.inverse)
    np.testing.assert_allclose(src[:, :2], (g[:, :2] + 0.5) * 300 / 224 - 0.5 + [170, 90],
                               atol=1e-9)


def test_image_content_matches_the_matrix():
    """A bright pixel block in the source lands where the window's matrix says."""
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[300:310, 400:420] = 255
    depth = np.ones((480, 640), np.float32)
    prep = Preprocessing(crop_size=300, channels="rgb", rgb_norm="none")
    x, win = tensor_and_window(rgb, depth, prep)
    img = x[0]
    ys, xs = np.mgrid[0:224, 0:224]
    cx, cy = (img * xs).sum() / img.sum(), (img * ys).sum() / img.sum()
    ex, ey = win.matrix @ [409.5, 304.5, 1.0]
    assert abs(cx - ex) < 0.05 and abs(cy - ey) < 0.05


def test_crop_modes_and_padding():
    prep = Preprocessing(crop_size=300)
    w = crop_window((480, 640), prep)
    assert (w.x0, w.y0, w.size) == (170, 90, 300) and w.centre == (319.5, 239.5)
    gt = Preprocessing(crop="gt", crop_size=224)
    with pytest.raises(ValueError, match="centre"):
        crop_window((480, 640), gt)
    g = np.array([[300.0, 300.0, 0, 20, 10], [320.0, 320.0, 0, 20, 10]])
    w = crop_window((480, 640), gt, gt_centre(g))
    assert w.centre == (310.5, 310.5)
    w = crop_window((480, 640), gt, (630.0, 470.0))  # clamped inside the image
    assert (w.x0, w.y0) == (640 - 224, 480 - 224)
    # a crop larger than the image is padded, not an error
    rgb, depth = scene(100, 120)
    x, w = tensor_and_window(rgb, depth, Preprocessing(crop_size=200, input_size=64))
    assert x.shape == (4, 64, 64) and np.isfinite(x).all()


def test_default_crop_is_short_side():
    rgb, depth = scene(720, 1280)
    _, w = tensor_and_window(rgb, depth, Preprocessing())
    assert (w.size, w.x0, w.y0) == (720, 280, 0)


def test_errors_are_clear():
    rgb, depth = scene()
    p = Preprocessing()
    with pytest.raises(ValueError, match="needs depth"):
        tensor_and_window(rgb, None, p)
    with pytest.raises(ValueError, match="needs rgb"):
        tensor_and_window(None, depth, p)
    with pytest.raises(ValueError, match="no valid pixel"):
        tensor_and_window(rgb, np.full((480, 640), np.nan), p)
    with pytest.raises(ValueError, match=r"\(480, 640\).*\(240, 320\)"):
        tensor_and_window(rgb, depth[:240, :320], p)
    with pytest.raises(ValueError, match="millimetres"):
        tensor_and_window(rgb, (depth * 1000).astype(np.uint16), p)
    # depth-only models need no rgb
    x, _ = tensor_and_window(None, depth, p.replace(channels="d"))
    assert x.shape == (1, 224, 224)


def test_holes_are_filled_from_neighbours():
    d = np.full((200, 300), 1.2, np.float32)
    d[50:60, 100:120] = np.nan
    d[150, 10] = 0.0
    f = fill_depth_holes(d)
    assert np.isfinite(f).all() and np.allclose(f, 1.2, atol=1e-4)
    big = np.tile(np.linspace(0.8, 1.6, 1024, dtype=np.float32), (1024, 1))
    holes = big.copy()
    holes[::7, ::5] = np.nan  # downscaled inpainting path
    f = fill_depth_holes(holes, max_side=256)
    assert np.abs(f - big).max() < 0.01
    assert (f[1::7] == big[1::7]).all()  # valid pixels untouched
    with pytest.raises(ValueError, match="no valid pixel"):
        fill_depth_holes(np.zeros((5, 5)))


def test_scene_with_missing_depth(tabletop_dir):
    import cv2

    rgb = cv2.cvtColor(cv2.imread(str(tabletop_dir / "color.png")), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED) / 1000.0
    assert (depth == 0).mean() > 0.01
    x, w = tensor_and_window(rgb, depth, Preprocessing())
    assert np.isfinite(x).all() and x.shape == (4, 224, 224)
    assert x[0].min() >= -1 and x[0].max() <= 1 and abs(x[1:].mean()) < 1e-5


def test_normalisation_and_channel_orders():
    rgb, depth = scene(64, 64)
    base = Preprocessing(input_size=64, crop_size=64)
    x, _ = tensor_and_window(rgb, depth, base)
    assert abs(x[0].mean()) < 1e-5 and abs(x[1:].mean()) < 1e-5  # depth, then rgb
    np.testing.assert_allclose(x[1], rgb[..., 0] / 255 - (rgb / 255).mean(), atol=1e-5)
    np.testing.assert_allclose(x[0], depth - depth.mean(), atol=1e-5)
    xr, _ = tensor_and_window(rgb, depth, base.replace(channels="rgbd"))
    np.testing.assert_allclose(xr[3], x[0])
    np.testing.assert_allclose(xr[:3], x[1:])
    xn, _ = tensor_and_window(rgb, depth, base.replace(depth_norm="none", rgb_norm="none"))
    np.testing.assert_allclose(xn[0], depth, atol=1e-6)
    far = depth + 5
    xc, _ = tensor_and_window(rgb, np.where(np.arange(64) < 32, far, depth).astype(np.float32), base)
    assert xc[0].max() <= 1 and xc[0].min() >= -1  # clipped
    with pytest.raises(ValueError, match="needs depth"):
        stack_channels(None, np.zeros((4, 4, 3)), base)


def test_window_apply_matches_resize():
    import cv2

    rgb, _ = scene()
    w = CropWindow(170, 90, 300, 224)
    ref = cv2.resize(rgb[90:390, 170:470], (224, 224), interpolation=cv2.INTER_AREA)
    assert (w.apply(rgb) == ref).all()
