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


def test_read_frame_reads_a_written_frame_with_the_checks(tmp_path):
    """``read_frame`` (the reader of predict, replay and capture) and ``FrameFiles.read`` give
    the same frame from the same files: one depth reader (``io.read_depth_array``)."""
    rgb, depth = _frame()
    f = frames.write_frame(tmp_path, rgb, depth, K)
    r, d, cam = frames.read_frame(f.rgb, f.depth, f.camera)
    r2, d2, intr = f.read()
    assert (r == rgb).all() and (r2 == rgb).all() and intr == K
    assert cam["depth_scale"] == 0.001 and cam["fx"] == K.fx
    np.testing.assert_array_equal(d, d2)
    with pytest.raises(DatasetError, match="cannot read RGB image .*missing_RGB.png"):
        frames.read_frame(tmp_path / "missing_RGB.png", f.depth)
    with pytest.raises(DatasetError, match="integer depth must be 16-bit"):
        cv2.imwrite(str(tmp_path / "x_depth.png"), np.full((48, 64), 200, np.uint8))
        frames.read_frame(None, tmp_path / "x_depth.png")


def test_integer_depth_without_a_depth_scale_is_millimetres_for_every_reader(tmp_path):
    """DEFAULT_DEPTH_SCALE (0.001) wherever no camera file gives a depth_scale: a uint16 TIFF
    of a frame folder reads as millimetres in ``FrameFiles.read`` as in ``read_frame``."""
    import tifffile

    units = np.full((48, 64), 600, np.uint16)
    units[0, 0] = 0
    tifffile.imwrite(tmp_path / "a_depth.tiff", units)
    (tmp_path / "camera.json").write_text(json.dumps(K.to_dict()))  # no depth_scale
    (ff,) = frames.find_frames(tmp_path)
    _, d, _ = ff.read()
    _, d2, _ = frames.read_frame(None, ff.depth, tmp_path / "camera.json")
    assert d[1, 1] == pytest.approx(0.6) and np.isnan(d[0, 0])
    np.testing.assert_array_equal(d, d2)


def test_written_names_and_numbering():
    for name in ("camera.json", "frame_000000_RGB.png", "frame_000012_depth.png",
                 "frame_000003_depth.tiff", "frame_000003_depth.npy", "frame_000001_camera.json"):
        assert frames.WRITTEN_NAME.match(name), name
    for name in ("color.png", "frame_000000_grasps.txt", "x_RGB.png", "frame__RGB.png"):
        assert not frames.WRITTEN_NAME.match(name), name
    assert frames.frame_prefix(7) == "frame_000007"


def test_next_index_after_the_highest_frame(tmp_path):
    assert frames.next_index(tmp_path / "none") == 0
    rgb, depth = _frame()
    frames.write_frame(tmp_path, rgb, depth, K, prefix="frame_000004")
    frames.write_frame(tmp_path, rgb, depth, K, prefix="other")
    assert frames.next_index(tmp_path) == 5 and frames.next_prefix(tmp_path) == "frame_000005"
