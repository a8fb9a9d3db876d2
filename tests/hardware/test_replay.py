"""Replay of recorded frames (the shared real tabletop capture) and the recorder: frame
folders (``egagrasp.data.frames``) and older ``color_NNNNNN.png`` recordings."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.errors import DatasetError
from egagrasp.hardware.poses import from_pose_vector, mean_transform, to_pose_vector
from egagrasp.hardware.protocols import Camera, make_frame
from egagrasp.hardware.replay import ReplayCamera, find_frames, record, save_frame


def test_tabletop_replay(tabletop_dir):
    cam = ReplayCamera(tabletop_dir, loop=False)
    assert isinstance(cam, Camera)
    k = cam.intrinsics
    assert (k.width, k.height) == (1280, 720) and k.fx == pytest.approx(631.54864502)
    f = cam.read()
    assert f.rgb.shape == (720, 1280, 3) and f.rgb.dtype == np.uint8
    assert f.depth.dtype == np.float32 and f.depth.shape == (720, 1280)
    holes = np.isnan(f.depth).mean()
    assert 0.05 < holes < 0.2  # ~10% of the pixels have no reading (0 in the PNG)
    lo, hi = f.depth_range()
    assert 0.2 < lo < hi < 2.0  # metres, not millimetres
    assert cam.workspace_mask.shape == (720, 1280) and 0.3 < cam.workspace_mask.mean() < 0.8
    with pytest.raises(StopIteration):
        cam.read()


def test_record_and_replay_round_trip(tmp_path, tabletop_dir):
    src = ReplayCamera(tabletop_dir)
    out = record(src, tmp_path / "rec", count=2)
    pairs = find_frames(out)  # the one frame layout (egagrasp.data.frames)
    assert [(c.name, d.name) for c, d in pairs] == [
        ("frame_000000_RGB.png", "frame_000000_depth.png"),
        ("frame_000001_RGB.png", "frame_000001_depth.png")]
    again = ReplayCamera(out)
    a, b = src.read(), again.read()
    assert np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(np.isnan(a.depth), np.isnan(b.depth))
    assert np.allclose(a.depth, b.depth, equal_nan=True, atol=5e-4)
    assert again.intrinsics == src.intrinsics
    # the real frame is millimetres already: written back losslessly
    assert np.array_equal(cv2.imread(str(pairs[0][1]), cv2.IMREAD_UNCHANGED),
                          cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED))
    # recording again adds frames after the highest one, never overwrites
    record(src, out, count=1)
    assert [c.name for c, _ in find_frames(out)][-1] == "frame_000002_RGB.png"


def test_an_old_color_nnn_folder_still_reads(tmp_path, tabletop_dir):
    """A replay folder of the older layout (``color_NNNNNN.png`` + ``depth_NNNNNN.png``, what
    ``record`` wrote before the one frame format), read frame by frame as OpenCV reads the
    files themselves (uint16 millimetres × depth_scale, 0 = hole)."""
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(tabletop_dir / "camera.json", old / "camera.json")
    src_rgb = cv2.imread(str(tabletop_dir / "color.png"), cv2.IMREAD_COLOR)
    src_d = cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED)
    bgr = [src_rgb, np.ascontiguousarray(src_rgb[:, ::-1])]  # two different frames
    units = [src_d, np.where(src_d > 0, src_d + 7, 0).astype(np.uint16)]
    for i in range(2):
        cv2.imwrite(str(old / f"color_{i:06d}.png"), bgr[i])
        cv2.imwrite(str(old / f"depth_{i:06d}.png"), units[i])
    scale = json.loads((old / "camera.json").read_text())["depth_scale"]
    assert [(c.name, d.name) for c, d in find_frames(old)] == [
        ("color_000000.png", "depth_000000.png"), ("color_000001.png", "depth_000001.png")]
    cam = ReplayCamera(old, loop=False)
    assert len(cam) == 2
    for i in range(2):
        f = cam.read()
        assert f.meta["source"].endswith(f"color_{i:06d}.png")
        expected_rgb = cv2.cvtColor(cv2.imread(str(old / f"color_{i:06d}.png")),
                                    cv2.COLOR_BGR2RGB)
        raw = cv2.imread(str(old / f"depth_{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(f.rgb, expected_rgb)
        assert np.array_equal(np.isnan(f.depth), raw == 0)
        np.testing.assert_allclose(f.depth[raw > 0], raw[raw > 0] * scale, rtol=1e-6)
    with pytest.raises(StopIteration):
        cam.read()
    # the single-frame layout (color.png + depth.png) too: the shared tabletop folder
    assert [(c.name, d.name) for c, d in find_frames(tabletop_dir)] == [
        ("color.png", "depth.png")]


def test_replay_errors(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        ReplayCamera(tmp_path / "missing")
    with pytest.raises(DatasetError, match="no frames"):
        ReplayCamera(tmp_path)
    k = CameraIntrinsics(4, 3, 5.0, 5.0, 1.5, 1.0)
    save_frame(make_frame(np.zeros((3, 4, 3), np.uint8), np.full((3, 4), 0.5, np.float32), k),
               tmp_path)
    (tmp_path / "camera.json").unlink()
    with pytest.raises(DatasetError, match="camera.json"):
        ReplayCamera(tmp_path)


def test_make_frame_validates():
    k = CameraIntrinsics(4, 3, 5.0, 5.0, 1.5, 1.0)
    rgb = np.zeros((3, 4, 3), np.uint8)
    d = np.array([[0.5, 0.0, -1.0, np.inf]] * 3, np.float32)
    f = make_frame(rgb, d, k)
    assert np.isnan(f.depth[:, 1:]).all() and f.depth[0, 0] == 0.5
    with pytest.raises(ValueError, match="float metres"):
        make_frame(rgb, np.full((3, 4), 500, np.uint16), k)
    with pytest.raises(ValueError, match="uint8"):
        make_frame(rgb.astype(float), d, k)
    with pytest.raises(ValueError, match="intrinsics"):
        make_frame(None, np.ones((4, 4), np.float32), k)


def test_pose_vectors_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = np.concatenate([rng.normal(size=3), rng.normal(size=3)])
        v[3:] *= rng.uniform(0, np.pi) / np.linalg.norm(v[3:])
        assert np.allclose(from_pose_vector(to_pose_vector(from_pose_vector(v))),
                           from_pose_vector(v), atol=1e-12)
    near_pi = np.array([0.1, 0.2, 0.3, 0.0, np.pi - 1e-9, 0.0])
    assert np.allclose(from_pose_vector(to_pose_vector(from_pose_vector(near_pi))),
                       from_pose_vector(near_pi), atol=1e-9)
    T = from_pose_vector([0.1, 0.2, 0.3, 0.2, -0.1, 0.3])
    assert np.allclose(mean_transform([T, T, T]), T)
