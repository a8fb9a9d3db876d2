"""Fault injection, ``train`` on a camera-aware folder dataset (issue 24, the readers it
missed): one frame's own camera file is damaged.  Before, ``CameraIntrinsics.from_json``
raised a plain ValueError that training's skip wrapper (:mod:`egagrasp.data.guard`) does not
catch, and the run stopped in the middle of its first epoch; now it is a
:class:`~egagrasp.data.io.FileError` (``unreadable_file``) naming the file: the frame is
skipped with one warning, counted in results.json, and the run finishes.  Real frames (the
shared tabletop frame at a quarter size, written with ``write_frame``), a real tiny run
(ggcnn2, one epoch, CPU); the clean folder is the control."""

from __future__ import annotations

import json
import warnings

import cv2
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.data import io, open_dataset
from egagrasp.data.frames import write_frame
from egagrasp.engine.config import TrainConfig
from egagrasp.engine.predict import read_frame
from egagrasp.engine.train import train

pytestmark = [pytest.mark.fault, pytest.mark.slow]

SIZE = (320, 180)  # a quarter of the camera's 1280×720
VICTIM = "frame_000002"


def _small_frame(tabletop_dir):
    """The shared tabletop frame at a quarter size: (rgb, depth m, intrinsics)."""
    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    return (cv2.resize(rgb, SIZE, interpolation=cv2.INTER_AREA),
            cv2.resize(depth, SIZE, interpolation=cv2.INTER_NEAREST),
            CameraIntrinsics.from_dict(cam).resized(*SIZE))


@pytest.fixture
def frames(tabletop_dir, tmp_path):
    """Four labelled frames; depth as float TIFF in metres (the frame layout's
    ``<prefix>_depth.tiff``), so the camera file is first read by the camera-aware view."""
    rgb, depth, k = _small_frame(tabletop_dir)
    out = tmp_path / "frames"
    for i in range(4):
        ff = write_frame(out, rgb, depth, k)
        ff.write_grasps([[102.5 + 2 * i, 75.0, 1.0, 25.0, 7.5], [60.0, 110.0 - i, 0.3, 20.0,
                                                                  8.0]])
        png = ff.depth
        io.write_depth(png.with_suffix(".tiff"), depth)
        png.unlink()
    return out


def _train(root, tmp_path):
    cfg = TrainConfig(dataset="folder", root=str(root), model="ggcnn2", input_size=32,
                      folds=1, val_fraction=0.0, batch_size=2, epochs=1, lr=1e-3,
                      num_workers=0, out=str(tmp_path / "run"), cache_dir=None,
                      progress=False, tensorboard=False,
                      preprocessing={"view": "topdown", "depth_norm": "height",
                                     "channels": "d"})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = train(cfg)
    results = json.loads((result.run_dir / "results.json").read_text())
    return result, results, [str(w.message) for w in caught]


def test_the_clean_folder_trains_on_every_frame(frames, tmp_path):
    ds = open_dataset("folder", frames, cache=False)
    assert len(ds) == 4
    result, results, _ = _train(frames, tmp_path)
    assert result.epochs_completed == 1 and results["skipped"] == {}, results["skipped"]


@pytest.mark.parametrize("content", [
    '{"width": 320, "height": 180, "fx": 157.9,',  # cut short
    "[157.9, 157.8, 159.6, 91.6]",  # a JSON array
    "[" * 100_000 + "]" * 100_000,  # nested 100 000 levels
], ids=["not JSON", "a JSON array", "nested 100k"])
def test_a_bad_camera_file_skips_its_frame_and_training_finishes(frames, tmp_path, content):
    cam = frames / f"{VICTIM}_camera.json"
    cam.write_text(content)
    result, results, messages = _train(frames, tmp_path)
    assert result.epochs_completed == 1 and (result.run_dir / "best.pt").is_file()
    assert results["skipped"] == {"unreadable_file": 1}, results["skipped"]
    (item,) = results["skipped_items"]
    assert item["reason"] == "unreadable_file" and str(cam) in item["message"], item
    assert item["id"] == VICTIM, item
    assert sum(str(cam) in m and "image skipped" in m for m in messages) == 1, messages


def test_a_bad_camera_file_of_a_png_depth_frame_is_skipped_when_the_folder_is_read(
        tabletop_dir, tmp_path):
    """PNG depth (what write_frame and sim generate write) needs the frame's depth_scale
    when the folder is scanned: a damaged camera file drops that frame there, counted."""
    rgb, depth, k = _small_frame(tabletop_dir)
    out = tmp_path / "frames"
    for i in range(4):
        ff = write_frame(out, rgb, depth, k)
        ff.write_grasps([[102.5 + 2 * i, 75.0, 1.0, 25.0, 7.5]])
    bad = out / f"{VICTIM}_camera.json"
    bad.write_text("[157.9, 157.8, 159.6, 91.6]")
    with pytest.warns(io.LabelWarning, match="frame_000002_camera.json"):
        ds = open_dataset("folder", out, cache=False)
    assert len(ds) == 3 and VICTIM not in " ".join(ds.item_ids)
    assert ds.skipped == {"unreadable_file": 1}
    result, results, _ = _train(out, tmp_path)
    assert result.epochs_completed == 1 and results["skipped"].get("unreadable_file") == 1
