"""The frame-folder layout (capture/label/from-runs): lossless round trips, depth units, the
folder dataset reading it."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.data import frames, io
from egagrasp.data.folder import FolderDataset
from egagrasp.errors import DatasetError

K = CameraIntrinsics(64, 48, 60.0, 61.0, 31.5, 23.5)


def _frame(seed=0):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    depth = rng.uniform(0.4, 0.9, (48, 64)).astype(np.float32)
    depth[3, 4] = np.nan
    depth[5, 6] = 0.0
    depth[7, 8] = 70.0  # beyond a uint16 of mm: a hole, never a clipped false distance
    return rgb, depth


def test_write_read_round_trip_and_numbering(tmp_path):
    rgb, depth = _frame()
    a = frames.write_frame(tmp_path, rgb, depth, K)
    b = frames.write_frame(tmp_path, rgb, depth, K)
    assert (a.prefix, b.prefix) == ("frame_000000", "frame_000001")
    assert [f.prefix for f in frames.find_frames(tmp_path)] == [a.prefix, b.prefix]
    r, d, intr = a.read()
    assert intr == K and (r == rgb).all()
    png = cv2.imread(str(a.depth), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16
    assert png[10, 10] == round(depth[10, 10] * 1000)  # millimetres, rounded
    ok = np.isfinite(depth) & (depth > 0) & (depth < 65)
    assert np.abs(d[ok] - depth[ok]).max() <= 0.0005 + 1e-6
    assert np.isnan(d[3, 4]) and np.isnan(d[5, 6]) and np.isnan(d[7, 8])
    assert json.loads((tmp_path / "camera.json").read_text())["depth_scale"] == 0.001


def test_other_intrinsics_get_their_own_camera_file(tmp_path):
    rgb, depth = _frame()
    frames.write_frame(tmp_path, rgb, depth, K)
    other = CameraIntrinsics(64, 48, 80.0, 80.0, 32.0, 24.0)
    f = frames.write_frame(tmp_path, rgb, depth, other)
    assert f.camera.name == f"{f.prefix}_camera.json"
    assert f.intrinsics()[0] == other
    with pytest.raises(ValueError, match="64×48"):
        frames.write_frame(tmp_path, rgb, depth, CameraIntrinsics(32, 24, 30, 30, 16, 12))


def test_depth_scale_is_applied_and_bad_files_are_named(tmp_path):
    units = np.full((48, 64), 5000, np.uint16)
    units[0, 0] = 0
    cv2.imwrite(str(tmp_path / "x_depth.png"), units)
    d = io.read_depth(tmp_path / "x_depth.png", depth_scale=0.0001)  # 0.1 mm units
    assert d[1, 1] == pytest.approx(0.5) and np.isnan(d[0, 0])
    with pytest.raises(io.FileError, match="depth_scale"):
        io.read_depth(tmp_path / "x_depth.png")
    cv2.imwrite(str(tmp_path / "y_depth.png"), np.zeros((4, 4), np.uint8))
    with pytest.raises(io.FileError, match="16-bit"):
        io.read_depth(tmp_path / "y_depth.png", depth_scale=0.001)
    (tmp_path / "camera.json").write_text(json.dumps({**K.to_dict(), "depth_scale": -1}))
    with pytest.raises(DatasetError, match="camera.json.*depth_scale"):
        frames.read_camera_json(tmp_path / "camera.json")


def test_folder_dataset_reads_a_frame_folder_with_its_depth_scale(tmp_path):
    rgb, depth = _frame()
    f = frames.write_frame(tmp_path, rgb, depth, K, depth_scale=0.0002)
    g = np.array([[20.0, 30.0, 0.4, 18.0, 6.0]])
    f.write_grasps(g)
    assert np.allclose(f.read_grasps(), g, atol=0.01)
    frames.write_frame(tmp_path, rgb, depth, K, depth_scale=0.0002)  # unlabelled: not an item
    ds = FolderDataset(tmp_path, cache=False)
    assert len(ds) == 1 and ds.items[0].depth_scale == 0.0002
    raw = ds.load_raw(0)
    ok = np.isfinite(depth) & (depth > 0) & (depth < 13)
    assert np.abs(raw.depth[ok] - depth[ok]).max() <= 0.0001 + 1e-6
    assert np.allclose(raw.grasps, g, atol=0.01)
