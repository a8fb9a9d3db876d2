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
from egagrasp.engine.train import encoder_parameters, init_config, split_indices, train
from egagrasp.grasp.metric import mcnemar_exact
from egagrasp.models.registry import available
from egagrasp.preprocessing import Preprocessing


@pytest.mark.parametrize("name", available())
def test_every_model_has_an_encoder_before_its_first_upsampling(name):
    net = models.build(name, in_channels=1)
    enc = encoder_parameters(net)
    ids = {id(p) for p in enc}
    n_all = sum(1 for _ in net.parameters())
    assert 0 < len(enc) < n_all
    # the parameters registered last (an output head) are never encoder
    assert id(list(net.parameters())[-1]) not in ids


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
           if id(p) in {id(q) for q in encoder_parameters(start)}}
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
