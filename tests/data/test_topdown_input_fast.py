"""The top-down input path of issue 26 against the general one it short-cuts: the
depth-only input written straight into its padded array (``_height_input``) equals padding the
view and normalising it (``np.pad`` + ``to_network_input``), bit for bit; a frame's holes are
left for the view to read (no full-frame NaN rewrite) and give the same input as holes
written as NaN; a frame without any valid reading is still refused."""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.data.frames import read_frame
from egagrasp.data.preprocess import STRIDE, _height_input, make_input, to_network_input
from egagrasp.preprocessing import topdown_preprocessing


@pytest.mark.parametrize("shape", [(254, 403), (32, 64), (1, 1), (33, 31)])
def test_the_height_input_is_the_padded_normalised_view(shape):
    prep = topdown_preprocessing("d")
    rng = np.random.default_rng(sum(shape))
    h = rng.uniform(-0.2, 0.6, shape).astype(np.float32)  # beyond both clip bounds
    h[rng.random(shape) < 0.05] = np.nan
    pad = ((0, -(-shape[0] // STRIDE) * STRIDE - shape[0]),
           (0, -(-shape[1] // STRIDE) * STRIDE - shape[1]))
    want = to_network_input(None, np.pad(h, pad, mode="edge"), prep)
    got = _height_input(h, pad)
    assert got.dtype == np.float32 and got.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(got, want)
    assert got.shape[1] % STRIDE == 0 and got.shape[2] % STRIDE == 0


def test_holes_as_zero_or_nan_give_the_same_topdown_input(tabletop_dir):
    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    k = CameraIntrinsics.from_dict(cam)
    prep = topdown_preprocessing("d")
    d0 = depth.copy()
    d0[~(d0 > 0)] = 0.0
    d0[100:140, 600:700] = -1.0  # negative readings are holes too
    dn = np.where(d0 > 0, d0, np.float32(np.nan)).astype(np.float32)
    a, b = make_input(None, d0, prep, k), make_input(None, dn, prep, k)
    np.testing.assert_array_equal(a.tensor(), b.tensor())
    np.testing.assert_array_equal(a.view.allowed, b.view.allowed)
    assert np.count_nonzero(d0 == 0) > 1000  # the frame has holes: the case is exercised


@pytest.mark.parametrize("fill", [0.0, np.nan, -1.0])
def test_a_topdown_frame_without_valid_depth_is_refused(tabletop_dir, fill):
    cam = CameraIntrinsics(64, 48, 60.0, 60.0, 31.5, 23.5)
    with pytest.raises(ValueError, match="no valid pixel"):
        make_input(None, np.full((48, 64), fill, np.float32), topdown_preprocessing("d"), cam)
