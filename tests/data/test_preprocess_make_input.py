"""make_input, the one path from a camera frame to the network (issue 25): what the Predictor
feeds its network and the grasps it returns, and what the datasets cache, against
computations of their own from the building blocks (the crop, the top-down view, the
normalisation), on the real tabletop frame and the Cornell samples."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.data import open_dataset
from egagrasp.data.frames import read_frame
from egagrasp.data.preprocess import (
    STRIDE,
    CropWindow,
    fill_depth_holes,
    make_input,
    resize_depth,
)
from egagrasp.engine.predict import Predictor
from egagrasp.grasp.gripper import widen_until_clear
from egagrasp.grasp.postprocess import detect_grasps
from egagrasp.preprocessing import Preprocessing, topdown_preprocessing
from egagrasp.topdown import Workspace, topdown_view


@pytest.fixture(scope="module")
def frame(tabletop_dir):
    return read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                      tabletop_dir / "camera.json")


class Recorder:
    """A backend that keeps the input it is given and answers with fixed, structured maps
    (so that grasps are found and their mapping back is exercised)."""

    def __init__(self, prep: Preprocessing):
        self.preprocessing = prep
        self.inputs: list[np.ndarray] = []

    def __call__(self, x):
        self.inputs.append(np.array(x))
        return self.maps(x.shape[-2:])

    @staticmethod
    def maps(shape):
        h, w = shape
        yy, xx = np.mgrid[:h, :w].astype(np.float32)
        q = 0.5 + 0.5 * np.sin(xx / 7.0) * np.cos(yy / 5.0)
        ang = (xx + yy) / 40.0
        return q, np.cos(2 * ang), np.sin(2 * ang), np.full((h, w), 0.3, np.float32)


def _edge_pad(a: np.ndarray) -> np.ndarray:
    h, w = a.shape[:2]
    pad = [(0, (-h) % STRIDE), (0, (-w) % STRIDE)] + [(0, 0)] * (a.ndim - 2)
    return np.pad(a, pad, mode="edge")


def test_crop_input_is_the_centre_crop_resized_filled_and_normalised(frame):
    rgb, depth, _ = frame
    prep = Preprocessing(input_size=64)
    rec = Recorder(prep)
    p = Predictor(rec, postprocess={"threshold": -np.inf}).predict(rgb, depth, top_k=3)
    h, w = depth.shape
    size = min(h, w)
    x0, y0 = (w - size) // 2, (h - size) // 2
    # independent: slice the centre square, resize it (holes given no weight), fill, normalise
    c = cv2.resize(rgb[y0:y0 + size, x0:x0 + size], (64, 64), interpolation=cv2.INTER_AREA)
    d = depth[y0:y0 + size, x0:x0 + size]
    valid = np.isfinite(d) & (d > 0)
    num = cv2.resize(np.where(valid, d, 0).astype(np.float32), (64, 64),
                     interpolation=cv2.INTER_AREA)
    den = cv2.resize(valid.astype(np.float32), (64, 64), interpolation=cv2.INTER_AREA)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(den < 1e-3, np.nan, num / den).astype(np.float32)
    d = fill_depth_holes(d)
    d = np.clip(d - d.mean(), -1, 1)
    c = c / np.float32(255)
    expected = np.concatenate([d[None], np.moveaxis(c - c.mean(), -1, 0)])
    np.testing.assert_allclose(rec.inputs[0][0], expected, atol=1e-5)
    assert len(p.grasps) == 3
    # the grasps come back through the crop's inverse: scale and offset of the square
    s = size / 64
    np.testing.assert_allclose(p.grasps[:, :2], (p.grasps_net[:, :2] + 0.5) * s - 0.5
                               + [x0, y0], atol=1e-9)
    np.testing.assert_allclose(p.grasps[:, 3:], p.grasps_net[:, 3:] * s, atol=1e-9)
    assert p.window == CropWindow(x0, y0, size, 64)


@pytest.mark.parametrize("channels", ["d", "drgb"])
def test_topdown_input_and_grasps_are_the_views(frame, channels):
    """The Predictor's top-down input is the rendered view padded to the stride and
    normalised; its grasps are the detections of the maps, finger-checked and projected."""
    rgb, depth, camera = frame
    prep = topdown_preprocessing(channels)
    rec = Recorder(prep)
    ws = Workspace(box_px=(100, 60, 560, 420))
    p = Predictor(rec).predict(rgb, depth, top_k=4, camera=camera, workspace=ws,
                               collision_check=True)
    k = CameraIntrinsics.from_dict(camera)
    view = topdown_view(depth, k, rgb if channels == "drgb" else None,
                        resolution=prep.resolution, workspace=ws, ground=prep.ground)
    h, w = view.shape
    x = rec.inputs[0][0]
    assert x.shape[1] % STRIDE == 0 and x.shape[2] % STRIDE == 0
    height = np.clip(_edge_pad(view.height), -0.05, 0.35) * np.float32(10)
    np.testing.assert_array_equal(x[0], height.astype(np.float32))
    if channels == "drgb":
        c = _edge_pad(view.rgb) / np.float32(255)
        np.testing.assert_allclose(x[1:], np.moveaxis(c - c.mean(), -1, 0), atol=1e-6)
    q, cos, sin, wd = (m[:h, :w] for m in Recorder.maps(x.shape[1:]))
    q = np.where(view.allowed, q, 0.0).astype(np.float32)
    det = detect_grasps(q, cos, sin, np.clip(wd, 0, 1), width_scale=prep.width_scale,
                        top_k=20, min_distance=8)
    g, clear = widen_until_clear(view, det.grasps, prep.width_scale)
    expected = g[np.flatnonzero(clear)[:4]]
    assert len(p.grasps) == len(expected) > 0
    np.testing.assert_allclose(p.grasps_net, expected, atol=1e-6)
    np.testing.assert_allclose(p.grasps, view.grasps_to_source(expected), atol=1e-6)
    assert p.window == CropWindow(0, 0, max(h, w), max(h, w))


def test_the_datasets_cache_what_make_input_gives(cornell_root):
    """Crop datasets cache make_input's arrays at their (augmentation) context window;
    top-down datasets cache the view the Predictor renders."""
    for augment in (False, True):
        ds = open_dataset("cornell", cornell_root, prep=Preprocessing(input_size=64),
                          augment=augment, cache=False)
        raw = ds.load_raw(1)
        w = ds.context_window(1)
        a = ds.arrays(1)
        d = fill_depth_holes(resize_depth(raw.depth, w))
        np.testing.assert_array_equal(a["depth"], d)
        np.testing.assert_array_equal(a["rgb"], w.apply(raw.rgb, "area"))
    prep = topdown_preprocessing("drgb")
    ds = open_dataset("cornell", cornell_root, prep=prep, cache=False)
    raw = ds.load_raw(2)
    view = topdown_view(raw.depth, ds.camera(2), raw.rgb, resolution=prep.resolution,
                        depth_is_range=True, rng=np.random.default_rng(0), ground=prep.ground)
    a = ds.arrays(2)
    np.testing.assert_array_equal(a["depth"], view.height)
    np.testing.assert_array_equal(a["rgb"], view.rgb)
    inp = make_input(raw.rgb, raw.depth, prep, ds.camera(2), depth_is_range=True)
    np.testing.assert_array_equal(inp.depth, view.height)
    assert inp.shape == view.shape and inp.view is not None


def test_errors_say_what_is_missing():
    prep = topdown_preprocessing("d")
    depth = np.ones((50, 60), np.float32)
    with pytest.raises(ValueError, match="camera intrinsics"):
        make_input(None, depth, prep)
    with pytest.raises(ValueError, match="needs depth"):
        make_input(np.zeros((50, 60, 3), np.uint8), None, prep.replace(channels="rgb"))
