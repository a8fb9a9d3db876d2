"""The few-shot recipe is the library's (issue 25): ``train(TrainConfig(init=...))`` from
Python trains what ``egagrasp train --init`` trains; the augmentation options are the run's,
never a checkpoint's preprocessing, and files that still carry them in
``preprocessing.extra`` are read as before."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch
import yaml

from egagrasp import models
from egagrasp.data import open_dataset
from egagrasp.data.augment import Augmentation
from egagrasp.engine.config import PLAIN_RECIPE, TrainConfig
from egagrasp.engine.datasets import open_datasets, preprocessing
from egagrasp.engine.recipe import (
    FEW_SHOT_AUGMENT,
    FEW_SHOT_DEFAULTS,
    build_model,
    few_shot_lr,
    init_config,
)
from egagrasp.engine.train import train


def _cli_config(*argv: str) -> TrainConfig:
    from egagrasp.cli.train_cmd import add_parser, config_from_args

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    return config_from_args(parser.parse_args(["train", *argv]))


def test_unset_recipe_options_take_the_plain_recipe_or_with_init_the_few_shot_one():
    plain = TrainConfig()
    assert {k: getattr(plain, k) for k in PLAIN_RECIPE} == PLAIN_RECIPE
    assert TrainConfig(lr=3e-4).lr == 3e-4
    tuned = init_config(TrainConfig(init="ggcnn2-dr"))
    assert {k: getattr(tuned, k) for k in FEW_SHOT_DEFAULTS if k != "lr"} == {
        k: v for k, v in FEW_SHOT_DEFAULTS.items() if k != "lr"}
    assert tuned.lr is None  # by the training frames, once the data are split
    assert tuned.augment_options == FEW_SHOT_AUGMENT
    # given options are kept, and a second call changes nothing
    given = init_config(TrainConfig(init="ggcnn2-dr", epochs=50, val_fraction=0.1, lr=1e-4,
                                    scheduler="none", augment_options={"crop_anywhere": 0.0}))
    assert (given.epochs, given.val_fraction, given.lr, given.scheduler) == (50, 0.1, 1e-4,
                                                                            "none")
    assert given.augment_options == {"crop_anywhere": 0.0}
    assert init_config(tuned) == tuned


def test_train_from_python_uses_the_few_shot_recipe_as_the_cli_does(cornell_root, tmp_path):
    """The run ``train(TrainConfig(init=...))`` makes resolves to exactly the config the CLI
    builds for the same options: 30 → here 1 epoch (given), cosine, no validation split,
    augmentation on with half the crops anywhere, lr by the frames it trains on (9 of the 10
    samples with 10 folds: fewer than 20, so 1e-4)."""
    out = tmp_path / "py"
    res = train(TrainConfig(init="ggcnn2-dr", dataset="cornell", root=str(cornell_root),
                            epochs=1, num_workers=0, progress=False, tensorboard=False,
                            out=str(out)))
    saved = TrainConfig.load(out / "config.yaml")
    assert (saved.lr, saved.scheduler, saved.val_fraction, saved.augment, saved.split) == (
        few_shot_lr(9), "cosine", 0.0, True, "iw")
    assert saved.augment_options == FEW_SHOT_AUGMENT and saved.model == "ggcnn2"
    assert "9 train / 0 val / 1 test images" in (out / "log.txt").read_text()
    cli = _cli_config("--init", "ggcnn2-dr", "--dataset", "cornell", "--root",
                      str(cornell_root), "--epochs", "1", "--workers", "0", "--no-progress",
                      "--no-tensorboard", "--out", str(out))
    assert cli.differences(saved) == {}
    # the checkpoint records the starting model's preprocessing, not the crop options
    assert models.load(res.best_checkpoint).preprocessing == \
        models.load("ggcnn2-dr").preprocessing


def _frames(tabletop_dir, folder):
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.data.frames import write_frame
    from egagrasp.engine.predict import read_frame

    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    write_frame(folder, rgb, depth, CameraIntrinsics.from_dict(cam)).write_grasps(
        [[410.0, 300.0, 1.0, 100.0, 30.0]])
    return folder


def test_files_with_augmentation_options_in_extra_load_and_train_as_before(tabletop_dir,
                                                                           tmp_path):
    """A config file and a checkpoint written before issue 25 (the options in
    ``preprocessing.extra``) are read into ``augment_options``: the datasets cut the same
    crops as with the options given the new way, and a fine-tune of such a checkpoint
    records its preprocessing without them."""
    root = _frames(tabletop_dir, tmp_path / "frames")
    prep = models.load("ggcnn2-dr").preprocessing
    old = prep.to_dict()
    old["extra"] = {"crop_anywhere": 1.0, "colour_jitter": 0.5, "kept": 1}
    size, crop = old.pop("input_size"), old.pop("crop")
    path = tmp_path / "old.yaml"
    path.write_text(yaml.safe_dump({"dataset": "folder", "root": str(root), "model": "ggcnn2",
                                    "input_size": size, "crop": crop, "preprocessing": old,
                                    "augment": True, "cache_dir": str(tmp_path / "cache")}))
    cfg = TrainConfig.load(path)
    assert cfg.augment_options == {"crop_anywhere": 1.0, "colour_jitter": 0.5}
    assert cfg.preprocessing["extra"] == {"kept": 1}
    cfg.save(tmp_path / "again.yaml")
    assert TrainConfig.load(tmp_path / "again.yaml") == cfg

    data = open_datasets(cfg)
    assert data.train.augmentation == Augmentation(crop_anywhere=1.0, colour_jitter=0.5)
    new = open_dataset("folder", root, prep=prep, cache_dir=tmp_path / "cache",
                       augment=Augmentation(crop_anywhere=1.0, colour_jitter=0.5))
    plain = open_dataset("folder", root, prep=prep, augment=True, cache_dir=tmp_path / "cache")
    same = [torch.equal(data.train.sample(0, np.random.default_rng(k))["x"],
                        new.sample(0, np.random.default_rng(k))["x"]) for k in range(4)]
    differs = [not torch.equal(new.sample(0, np.random.default_rng(k))["x"],
                               plain.sample(0, np.random.default_rng(k))["x"]) for k in range(4)]
    assert all(same) and any(differs)

    # a checkpoint that carries them: read as augmentation options of the fine-tune
    from egagrasp.models.checkpoint import atomic_torch_save, read
    from egagrasp.models.hub import resolve

    ck = read(resolve("ggcnn2-dr"))
    ck["preprocessing"] = {**ck["preprocessing"], "extra": {"colour_jitter": 0.5}}
    atomic_torch_save(ck, tmp_path / "old.pt")
    tuned = init_config(TrainConfig(init=str(tmp_path / "old.pt")))
    assert tuned.augment_options == {**FEW_SHOT_AUGMENT, "colour_jitter": 0.5}
    assert tuned.preprocessing["extra"] == {}
    assert build_model(tuned, preprocessing(tuned)).preprocessing == prep


def test_bad_augmentation_options_name_the_option():
    from egagrasp.engine.config import ConfigError

    with pytest.raises(ConfigError, match="known options are"):
        TrainConfig(augment_options={"crop_everywhere": 1})
    with pytest.raises(ConfigError, match="crop_anywhere"):
        TrainConfig(augment_options={"crop_anywhere": 2})
