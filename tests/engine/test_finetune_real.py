"""Fine-tuning on real frames (issue 23): a fine-tune must learn the frames it is tuned on.

The cause found: a camera-aware model searches the whole top-down view of a frame, but the
training crops (112 px = 28 cm) were always cut around a label.  On a real frame the view is
far larger than the labelled object — Cornell's is 1.6 × 1.5 m with a 35 cm board at its far
edge, the tabletop's holds a robot mount — and a fine-tune, never shown those parts, raised
its quality there: on 50 Cornell frames its best grasps moved onto the board (docs/model-card.md).
The few-shot defaults now centre half the crops anywhere in the view (``crop_anywhere``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import pytest

from egagrasp import models
from egagrasp.data import open_dataset
from egagrasp.data.preprocess import affine_invert
from egagrasp.topdown import topdown_view

#: labels written by hand for the real tabletop frame (source px: x, y, angle rad, opening,
#: jaw), one grasp across each of five objects: the banana, the white tube, the blue cup,
#: the soup can, the white bottle (checked by drawing them on color.png)
TABLETOP_LABELS = np.array([
    [515.0, 235.0, np.radians(22.0), 80.0, 30.0],
    [410.0, 300.0, np.radians(55.0), 110.0, 30.0],
    [648.0, 325.0, 0.0, 130.0, 30.0],
    [545.0, 447.0, np.radians(50.0), 115.0, 30.0],
    [688.0, 425.0, np.radians(-5.0), 110.0, 30.0],
])


def _few_shot_config(root: Path, out: Path, *extra: str, dataset: str = "cornell"):
    """The config ``egagrasp train --init ggcnn2-dr`` resolves (the CLI's few-shot defaults)."""
    from egagrasp.cli.train_cmd import add_parser, config_from_args

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["train", "--init", "ggcnn2-dr", "--dataset", dataset,
                              "--root", str(root), "--out", str(out), *extra])
    return config_from_args(args)


def test_a_fine_tunes_training_crops_cover_the_view_its_model_searches(cornell_root, tmp_path):
    """What a fine-tune with the CLI's defaults trains on, on two real Cornell frames: the
    footprints of 300 training crops (each crop's square carried back into the view through
    its own affine) cover ≥ 90 % of the view the prediction path searches (``allowed``).
    Crops cut only around the labels (before issue 23) covered 21 % of the first."""
    from egagrasp.engine.datasets import open_datasets

    cfg = _few_shot_config(cornell_root, tmp_path / "x")
    # the training set the trainer opens for this config (its augmentation options included)
    prep, ds, _ = open_datasets(cfg.replace(cache_dir=str(tmp_path / "cache")))
    s = prep.input_size
    square = np.array([[0, 0], [s - 1, 0], [s - 1, s - 1], [0, s - 1]], np.float64)
    for i in (0, 7):
        raw = ds.load_raw(i)
        view = topdown_view(raw.depth, ds.camera(i), resolution=prep.resolution,
                            depth_is_range=True, rng=np.random.default_rng(0),
                            ground=prep.ground)
        assert view.shape == ds.arrays(i)["depth"].shape
        covered = np.zeros(view.shape, np.uint8)
        for k in range(300):
            m = ds.view(i, np.random.default_rng(k))[3]
            inv = affine_invert(m)
            corners = square @ inv[:, :2].T + inv[:, 2]
            cv2.fillConvexPoly(covered, np.round(corners).astype(np.int32), 1)
        share = (covered.astype(bool) & view.allowed).sum() / view.allowed.sum()
        assert share > 0.9, (ds.item_ids[i], share)


def _mixed_frames(folder: Path, samples: Path) -> Path:
    """One real frame of each source as a frame folder (``egagrasp.data.frames``): Cornell's
    pcd0115 (its range image turned into z-depth with the Kinect intrinsics), the Jacquard
    sample 1d7830c5… and the tabletop with :data:`TABLETOP_LABELS` — the packaged default
    misses all three (its best grasp matches no label)."""
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.data.frames import write_frame
    from egagrasp.engine.predict import read_frame
    from egagrasp.topdown import range_to_z

    c = open_dataset("cornell", samples / "cornell", cache=False)
    i = c.item_ids.index("01/pcd0115")
    raw, k = c.load_raw(i), CameraIntrinsics.from_dict(c.default_camera)
    write_frame(folder, raw.rgb, range_to_z(raw.depth, k), k).write_grasps(raw.grasps)
    j = open_dataset("jacquard", samples / "jacquard", cache=False)
    i = next(n for n, s in enumerate(j.item_ids) if "1d7830c5" in s)
    raw = j.load_raw(i)
    write_frame(folder, raw.rgb, raw.depth, CameraIntrinsics.from_dict(j.default_camera)
                ).write_grasps(raw.grasps)
    t = samples / "scenes" / "tabletop_rgbd"
    rgb, depth, cam = read_frame(t / "color.png", t / "depth.png", t / "camera.json")
    write_frame(folder, rgb, depth, CameraIntrinsics.from_dict(cam)).write_grasps(
        TABLETOP_LABELS)
    return folder


def _top1(weights, ds) -> list[tuple[bool, float]]:
    """Per frame: (the best grasp matches a label, its distance to the nearest label centre
    in openings of that label), through the whole-frame path a user runs."""
    from egagrasp.engine.predict import Predictor
    from egagrasp.grasp.metric import match_grasps

    pred = Predictor(models.load(weights).eval())
    out = []
    for i in range(len(ds)):
        raw = ds.load_raw(i)
        p = pred.predict(raw.rgb, raw.depth, top_k=1, camera=ds.camera(i),
                         depth_is_range=ds.depth_is_range)
        d = np.hypot(*(raw.grasps[:, :2] - p.grasps[0, :2]).T)
        out.append((bool(match_grasps(p.grasps, raw.grasps, 0.25, 30.0).success),
                    float(d.min() / raw.grasps[int(np.argmin(d)), 3])))
    return out


@pytest.mark.slow
def test_a_fine_tune_overfits_a_handful_of_real_frames(samples, tmp_path, monkeypatch):
    """A Cornell, a Jacquard and the tabletop frame (labels written by hand), fine-tuned as
    the CLI does (its few-shot defaults) with enough steps for three frames (lr 1e-3, 50
    epochs): its best grasp on each of them matches a label (the default's: none), within
    half an opening of a label's centre.  (Before issue 23's fix this passed as well: with
    three frames and this many steps the crops around the labels were enough; with pcd0100
    instead of pcd0115, whose view shows more of the board, neither version holds the
    Cornell frame — see the next test and docs/model-card.md.)"""
    from egagrasp.cli.main import main as cli_main

    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path / "cache"))
    root = _mixed_frames(tmp_path / "frames", samples)
    out = tmp_path / "ft"
    assert cli_main(["train", "--init", "ggcnn2-dr", "--dataset", "folder", "--root",
                     str(root), "--folds", "1", "--lr", "1e-3", "--epochs", "50",
                     "--batch-size", "3", "--workers", "0", "--no-progress",
                     "--no-tensorboard", "--out", str(out)]) == 0
    ds = open_dataset("folder", root, prep=models.load("ggcnn2-dr").preprocessing)
    assert [hit for hit, _ in _top1("ggcnn2-dr", ds)] == [False, False, False]
    # the fine-tune runs as the model it came from (the crops it trained on are in its
    # config's augmentation options, not in its preprocessing)
    tuned = models.load(out / "best.pt")
    assert tuned.preprocessing == models.load("ggcnn2-dr").preprocessing
    assert tuned.meta["config"]["augment_options"] == {"crop_anywhere": 0.5}
    assert tuned.meta["config"]["preprocessing"]["extra"] == {}
    after = _top1(out / "best.pt", ds)
    assert all(hit for hit, _ in after), after
    assert all(d < 0.5 for _, d in after), after


@pytest.mark.slow
def test_a_fine_tune_on_the_cornell_samples_keeps_its_best_grasps_on_the_objects(
        cornell_root, tmp_path, monkeypatch):
    """The ten Cornell samples fine-tuned as the CLI does, at the rate it takes from 20
    frames on (lr 1e-3, 30 epochs): the fine-tune's best grasps stay on the labelled
    objects — no more frames with the best grasp farther than 1.5 openings from every label
    than the starting model has (the two flat, thin objects), and no more of the view
    searched above quality 0.5.
    Before issue 23's fix: 5 such frames (3 of them at one spot of the board at the table's
    far edge) and 14.7 % of the view, against 2 and 8.9 % for the starting model."""
    from egagrasp.cli.main import main as cli_main
    from egagrasp.engine.predict import Predictor

    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "ft"
    assert cli_main(["train", "--init", "ggcnn2-dr", "--dataset", "cornell", "--root",
                     str(cornell_root), "--folds", "1", "--lr", "1e-3", "--workers", "0",
                     "--no-progress", "--no-tensorboard", "--out", str(out)]) == 0
    ds = open_dataset("cornell", cornell_root, prep=models.load("ggcnn2-dr").preprocessing)
    far = {w: sum(d > 1.5 for _, d in _top1(w, ds)) for w in ("ggcnn2-dr", out / "best.pt")}
    assert far[out / "best.pt"] <= far["ggcnn2-dr"], far

    def high_share(weights) -> float:
        pred = Predictor(models.load(weights).eval())
        shares = []
        for i in range(len(ds)):
            raw = ds.load_raw(i)
            p = pred.predict(raw.rgb, raw.depth, camera=ds.camera(i), depth_is_range=True)
            shares.append(float((p.quality[p.view.allowed] > 0.5).mean()))
        return float(np.mean(shares))

    assert high_share(out / "best.pt") <= high_share("ggcnn2-dr")


def test_crops_anywhere_are_cut_only_where_the_labels_say_something_everywhere(
        tabletop_dir, tmp_path):
    """A fully labelled frame (every graspable place marked: the rest of the view is "no
    grasp") gets crops without any label with ``crop_anywhere``; a robot's attempt (partial
    labels: only the tried grasp's neighbourhood is known) never does — far from it such a
    crop would carry no loss."""
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.data.frames import write_frame
    from egagrasp.engine.predict import read_frame

    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    k = CameraIntrinsics.from_dict(cam)
    full = write_frame(tmp_path / "full", rgb, depth, k)
    full.write_grasps(TABLETOP_LABELS[:1])
    tried = write_frame(tmp_path / "tried", rgb, depth, k)
    tried.write_grasps(TABLETOP_LABELS[:1])
    tried.write_sidecar({"labels": "partial", "source": "robot"})
    from egagrasp.data.augment import Augmentation

    prep = models.load("ggcnn2-dr").preprocessing
    for name, want_empty in (("full", True), ("tried", False)):
        ds = open_dataset("folder", tmp_path / name, prep=prep,
                          augment=Augmentation(crop_anywhere=1.0), cache_dir=tmp_path / "cache")
        assert ds.items[0].partial is (name == "tried")
        empty = sum(float(ds.sample(0, np.random.default_rng(r))["quality"].sum()) == 0
                    for r in range(20))
        assert (empty >= 10) if want_empty else (empty == 0), (name, empty)
