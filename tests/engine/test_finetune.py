"""Fine-tuning: ``train --init`` starts from the given weights with their preprocessing, the
encoder freeze keeps exactly those layers fixed, and the k-fold report's "before" equals an
independent evaluation of the starting weights."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from egagrasp import models
from egagrasp.cli.main import main as cli_main
from egagrasp.data import open_dataset
from egagrasp.engine.config import ConfigError, TrainConfig
from egagrasp.engine.evaluate import evaluate
from egagrasp.engine.finetune import FEW_SHOT_DEFAULTS, cross_validate, summary_lines
from egagrasp.engine.recipe import init_config
from egagrasp.engine.train import split_indices, train
from egagrasp.grasp.metric import mcnemar_exact
from egagrasp.models.registry import available
from egagrasp.preprocessing import Preprocessing


@pytest.mark.parametrize("name", available())
def test_every_model_has_an_encoder_before_its_first_upsampling(name):
    net = models.build(name, in_channels=1)
    enc = net.encoder_parameters()
    ids = {id(p) for p in enc}
    n_all = sum(1 for _ in net.parameters())
    assert 0 < len(enc) < n_all
    # the parameters registered last (an output head) are never encoder
    assert id(list(net.parameters())[-1]) not in ids
    # the freeze is the model's: exactly the encoder stops learning, and learns again
    net.freeze_encoder(True)
    assert {id(p) for p in net.parameters() if not p.requires_grad} == ids
    net.freeze_encoder(False)
    assert all(p.requires_grad for p in net.parameters())


def test_init_config_takes_the_checkpoints_model_and_preprocessing():
    cfg = init_config(TrainConfig(init="ggcnn2-dr", model="eganet", input_size=224))
    net = models.load("ggcnn2-dr")
    assert cfg.model == "ggcnn2" and cfg.input_size == net.preprocessing.input_size
    prep = Preprocessing(input_size=cfg.input_size, crop=cfg.crop, **cfg.preprocessing)
    assert prep == net.preprocessing
    # the loss weights of the run that trained it, where left at their defaults
    trained = net.meta["config"]
    assert (cfg.loss_quality, cfg.loss_positive_weight) == (
        trained["loss_quality"], trained["loss_positive_weight"]) != (1.0, 0.0)
    assert init_config(TrainConfig(init="ggcnn2-dr", loss_quality=2.0)).loss_quality == 2.0
    with pytest.raises(ConfigError, match="init nope.pt"):
        init_config(TrainConfig(init="nope.pt"))


def _cfg(cornell_root: Path, out: Path, **kw) -> TrainConfig:
    opts = dict(dataset="cornell", root=str(cornell_root), init="ggcnn2-dr", epochs=1,
                batch_size=4, lr=1e-3, num_workers=0, out=str(out), progress=False,
                tensorboard=False, augment=True, val_fraction=0.0, folds=1)
    opts.update(kw)
    return TrainConfig(**opts)


def test_frozen_encoder_stays_the_init_weights_and_the_rest_learns(cornell_root, tmp_path):
    res = train(_cfg(cornell_root, tmp_path / "run", freeze_encoder_epochs=1))
    start = models.load("ggcnn2-dr")
    after = models.load(res.best_checkpoint)
    assert after.preprocessing == start.preprocessing
    enc = {n for n, p in start.named_parameters()
           if id(p) in {id(q) for q in start.encoder_parameters()}}
    sa, sb = dict(start.named_parameters()), dict(after.named_parameters())
    assert enc and all(torch.equal(sa[n], sb[n]) for n in enc)
    assert any(not torch.equal(sa[n], sb[n]) for n in sa if n not in enc)
    # folds = 1: every image trains, none is held out
    train_idx, val, test = split_indices(_cfg(cornell_root, tmp_path), open_dataset(
        "cornell", cornell_root, cache=False))
    assert len(train_idx) == 10 and len(val) == len(test) == 0


def test_cross_validation_scores_every_frame_once_before_and_after(cornell_root, tmp_path):
    cfg = _cfg(cornell_root, tmp_path / "cv")
    report = cross_validate(cfg, 2, log=lambda *_: None)
    assert report["frames"] == 10 and report["before"]["total"] == 10
    held = sorted(i for f in report["folds"] for i in f["images"])
    assert held == list(range(10))
    # "before" = the packaged weights evaluated on all ten frames, computed independently
    net = models.load("ggcnn2-dr")
    ds = open_dataset("cornell", cornell_root, prep=net.preprocessing, cache=False)
    assert report["before"]["correct"] == evaluate(net, ds).correct
    saved = json.loads((tmp_path / "cv" / "cv.json").read_text())
    assert saved["after"] == report["after"]
    # the paired counts: every frame scored by the starting weights and by its fold's
    # fine-tune, independently here
    hit_before = {int(r["index"]): bool(r["correct"]) for r in evaluate(net, ds).items}
    hit_after = {}
    for f in report["folds"]:
        tuned = models.load(Path(f["run"]) / "best.pt")
        for r in evaluate(tuned, ds, f["images"]).items:
            hit_after[int(r["index"])] = bool(r["correct"])
    gained = sorted(i for i in range(10) if hit_after[i] and not hit_before[i])
    lost = sorted(i for i in range(10) if hit_before[i] and not hit_after[i])
    assert sorted(i for f in report["folds"] for i in f["gained"]) == gained
    assert sorted(i for f in report["folds"] for i in f["lost"]) == lost
    assert report["paired"]["gained"] - report["paired"]["lost"] == \
        report["after"]["correct"] - report["before"]["correct"]
    assert report["paired"]["p_mcnemar"] == mcnemar_exact(len(gained), len(lost))
    assert f"{len(gained)} gained, {len(lost)} lost (exact McNemar p =" in \
        summary_lines(report)[3]
    # Cornell's Kinect looks at its table 51–56° from straight down: inside the default's
    # 0–60°, so no frame is counted as outside it
    tilts = [t for f in report["folds"] for t in f["tilt_deg"]]
    assert len(tilts) == 10 and all(45 < t < 60 for t in tilts)
    assert report["views_outside"] == 0
    assert not any("warning" in line for line in summary_lines(report))
    assert "3 of 10 held-out frame(s) are seen from a camera tilted beyond" in \
        summary_lines({**report, "views_outside": 3})[-1]
    # finished folds are not trained again
    best = tmp_path / "cv" / "fold_0" / "best.pt"
    stamp = best.stat().st_mtime_ns
    assert cross_validate(cfg, 2, log=lambda *_: None)["after"] == report["after"]
    assert best.stat().st_mtime_ns == stamp


def test_train_init_cli_uses_few_shot_defaults(cornell_root, tmp_path, capsys):
    import argparse

    from egagrasp.cli.train_cmd import add_parser, config_from_args

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["train", "--dataset", "cornell", "--root", str(cornell_root),
                              "--init", "ggcnn2-dr", "--lr", "0.01", "--out",
                              str(tmp_path / "r")])
    cfg = config_from_args(args)
    assert cfg.lr == 0.01  # given: kept
    assert (cfg.epochs, cfg.freeze_encoder_epochs, cfg.augment, cfg.split) == (
        FEW_SHOT_DEFAULTS["epochs"], FEW_SHOT_DEFAULTS["freeze_encoder_epochs"], True, "iw")
    assert cfg.model == "ggcnn2"
    rc = cli_main(["train", "--dataset", "cornell", "--root", str(cornell_root), "--final",
                   "--out", str(tmp_path / "x")])
    assert rc == 2 and "--cross-validate" in capsys.readouterr().err


def test_bench_finetune_trains_on_exactly_n_frames(tmp_path, tabletop_dir):
    from egagrasp.bench.finetune import bench_finetune
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.data.frames import write_frame
    from egagrasp.engine.predict import read_frame

    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    k = CameraIntrinsics.from_dict(cam)
    for i in range(4):
        f = write_frame(tmp_path / "frames", rgb, depth, k)
        f.write_grasps([[410.0 + i, 300.0, 1.0, 100.0, 30.0]])
    row, md = bench_finetune(tmp_path / "frames", frames=3, epochs=2)
    assert row["frames"] == 3 and row["epochs"] == 2
    assert row["images_per_epoch"] == [3, 3]
    assert "| 3 | 2 |" in md
    with pytest.raises(Exception, match="4 labelled frame"):
        bench_finetune(tmp_path / "frames", frames=5, epochs=1)


def test_few_shot_defaults_cut_half_the_crops_anywhere_and_keep_the_models_preprocessing(
        cornell_root, tmp_path):
    """Issue 23: a fine-tune's crops are cut anywhere in the view half the time (the CLI's
    default, ``--crop-anywhere`` changes it); that augmentation option is the run's
    (``augment_options``, issue 25), and the preprocessing stays the starting model's."""
    import argparse

    from egagrasp.cli.train_cmd import add_parser, config_from_args
    from egagrasp.engine.recipe import FEW_SHOT_AUGMENT

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    base = ["train", "--init", "ggcnn2-dr", "--dataset", "cornell", "--root",
            str(cornell_root), "--out", str(tmp_path / "x")]
    net = models.load("ggcnn2-dr")
    cfg = config_from_args(parser.parse_args(base))
    assert cfg.augment_options == {"crop_anywhere": FEW_SHOT_AUGMENT["crop_anywhere"]}
    prep = Preprocessing(input_size=cfg.input_size, crop=cfg.crop, **cfg.preprocessing)
    assert prep == net.preprocessing
    cfg = config_from_args(parser.parse_args(base + ["--crop-anywhere", "0"]))
    assert cfg.augment_options == {"crop_anywhere": 0.0}
    # a preprocessing option that changes how the model runs is not taken from the options;
    # an augmentation option given the earlier way (in ``extra``) is read as one
    cfg = init_config(TrainConfig(init="ggcnn2-dr", preprocessing={
        "resolution": 0.005, "extra": {"crop_anywhere": 0.25, "unknown_key": 1}}))
    assert cfg.preprocessing["resolution"] == net.preprocessing.resolution
    assert cfg.preprocessing["extra"] == {}
    assert cfg.augment_options == {"crop_anywhere": 0.25}
    with pytest.raises(ConfigError, match="crop-anywhere"):
        config_from_args(parser.parse_args(base + ["--crop-anywhere", "1.5"]))


def test_learning_curve_folds_train_on_n_of_their_frames_and_score_their_own(
        cornell_root, tmp_path):
    """``--train-frames N``: each fold trains on N frames of its own training part (5 among
    the 10 of a longer curve), its held-out frames unchanged; ``--score-train``: the report's
    counts on each fold's training frames equal an independent evaluation of the starting
    weights and of the fold's fine-tune on exactly those frames."""
    from egagrasp.engine.finetune import _fold_datasets

    cfg = init_config(_cfg(cornell_root, tmp_path / "cv"))
    report = cross_validate(cfg, 2, log=lambda *_: None, train_frames=3, score_train=True)
    net = models.load("ggcnn2-dr")
    ds = open_dataset("cornell", cornell_root, prep=net.preprocessing, cache=False)
    for f in report["folds"]:
        train_part, _, test = split_indices(cfg.replace(folds=2, fold=f["fold"]), ds)
        assert f["images"] == [int(i) for i in test]
        assert len(f["train_images"]) == 3 and set(f["train_images"]) <= set(train_part)
        assert f["own"]["images"] == f["train_images"]
        tuned = models.load(Path(f["run"]) / "best.pt")
        assert f["own"]["after"] == evaluate(tuned, ds, f["train_images"]).correct
        assert f["own"]["before"] == evaluate(net, ds, f["train_images"]).correct
        # the fold's run trained on its three frames only
        assert "3 train / 0 val / 0 test images" in (Path(f["run"]) / "log.txt").read_text()
    assert report["train_frames"] == 3 and report["own"]["total"] == 6
    assert "each fold trained on 3 frame(s)" in summary_lines(report)[0]
    assert any("own training frames" in line for line in summary_lines(report))
    # nested: the 2 frames of a shorter curve are among the 3
    small = _fold_datasets(cfg, 0, 2, 2)[2]
    assert set(small) <= set(report["folds"][0]["train_images"])


def test_the_few_shot_learning_rate_follows_the_frames_a_fine_tune_trains_on(
        cornell_root, tabletop_dir, tmp_path):
    """lr 1e-4 below 20 training frames (1e-3 lost held-out objects there), 1e-3 from 20 on
    — counted after the split (the ten Cornell samples with the CLI's 10 folds train on 9);
    a given --lr is kept; each cross-validation fold takes the rate of its own frames."""
    import argparse

    from egagrasp.camera import CameraIntrinsics
    from egagrasp.cli.train_cmd import add_parser, config_from_args
    from egagrasp.data.frames import write_frame
    from egagrasp.engine.finetune import FEW_SHOT_SMALL_FRAMES, few_shot_lr
    from egagrasp.engine.predict import read_frame

    assert FEW_SHOT_SMALL_FRAMES == 20
    assert (few_shot_lr(19), few_shot_lr(20), few_shot_lr(45)) == (1e-4, 1e-3, 1e-3)
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())

    def cfg_for(*a):
        return config_from_args(parser.parse_args(["train", "--init", "ggcnn2-dr", *a,
                                                   "--out", str(tmp_path / "r")]))

    cornell = ["--dataset", "cornell", "--root", str(cornell_root)]
    assert cfg_for(*cornell).lr == 1e-4  # 9 of 10 frames train
    assert cfg_for(*cornell, "--lr", "0.003").lr == 0.003
    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    for _ in range(21):
        write_frame(tmp_path / "frames", rgb, depth, CameraIntrinsics.from_dict(cam)
                    ).write_grasps([[410.0, 300.0, 1.0, 100.0, 30.0]])
    folder = ["--dataset", "folder", "--root", str(tmp_path / "frames")]
    assert cfg_for(*folder, "--folds", "1").lr == 1e-3   # 21 frames
    assert cfg_for(*folder).lr == 1e-4                   # 10 folds: 18 or 19 train
    # the folds of a cross-validation: 2 × 5 frames of the Cornell samples
    report = cross_validate(_cfg(cornell_root, tmp_path / "cv", lr=1e-3), 2,
                            log=lambda *_: None, lr_by_frames=True)
    assert [f["lr"] for f in report["folds"]] == [1e-4, 1e-4]
    assert TrainConfig.load(tmp_path / "cv" / "fold_0" / "config.yaml").lr == 1e-4
