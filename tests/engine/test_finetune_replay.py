"""Fine-tuning with replayed simulated frames (issue 23): the replayed frames train with the
real ones, never enter validation or test, and are the folder's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.data import open_dataset
from egagrasp.data.frames import write_frame
from egagrasp.engine.config import ConfigError, TrainConfig
from egagrasp.engine.datasets import REPLAY_PER_FRAME, split_indices, with_replay
from egagrasp.engine.recipe import few_shot_lr, init_config
from egagrasp.engine.train import train


@pytest.fixture(scope="module")
def replay_dir(tmp_path_factory, tabletop_dir):
    """Six labelled frames of the tabletop camera (stand-ins for simulated frames)."""
    from egagrasp.data.frames import read_frame

    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    out = tmp_path_factory.mktemp("replay")
    for i in range(6):
        write_frame(out, rgb, depth, CameraIntrinsics.from_dict(cam)).write_grasps(
            [[410.0 + 5 * i, 300.0, 0.3 * i, 90.0, 30.0]])
    return out


def _cfg(cornell_root, out, **kw):
    base = dict(init="ggcnn2-dr", dataset="cornell", root=str(cornell_root), out=str(out),
                folds=2, fold=0, epochs=1, batch_size=4, num_workers=0, progress=False,
                tensorboard=False)
    return TrainConfig(**{**base, **kw})


def test_replayed_frames_are_drawn_from_the_folder_after_the_real_ones(cornell_root,
                                                                       replay_dir, tmp_path):
    cfg = init_config(_cfg(cornell_root, tmp_path / "r", replay=str(replay_dir),
                           replay_frames=4))
    real = open_dataset("cornell", cornell_root, prep=__import__("egagrasp").models.load(
        "ggcnn2-dr").preprocessing, cache=False)
    combined, extra = with_replay(cfg, real, 5)
    assert len(combined) == len(real) + 4
    assert extra.tolist() == list(range(len(real), len(real) + 4))
    folder_ids = set(open_dataset("folder", replay_dir, prep=real.prep, cache=False).item_ids)
    assert set(combined.item_ids[len(real):]) <= folder_ids
    assert combined.item_ids[:len(real)] == real.item_ids
    # a real index reads the real item, a replayed one the folder's
    np.testing.assert_array_equal(combined[0]["x"].numpy(), real[0]["x"].numpy())
    # the default: REPLAY_PER_FRAME per training frame, at most the folder's six
    cfg2 = cfg.replace(replay_frames=None)
    assert len(with_replay(cfg2, real, 1)[1]) == REPLAY_PER_FRAME
    assert len(with_replay(cfg2, real, 5)[1]) == 6


def test_a_fine_tune_with_replay_trains_on_both_and_scores_only_real_frames(
        cornell_root, replay_dir, tmp_path):
    cfg = _cfg(cornell_root, tmp_path / "run", replay=str(replay_dir), replay_frames=3)
    res = train(cfg)
    log = (Path(res.run_dir) / "log.txt").read_text()
    assert "replaying 3 simulated frame(s)" in log
    assert "8 train / 0 val / 5 test images" in log  # 5 real + 3 replayed
    results = json.loads((Path(res.run_dir) / "results.json").read_text())
    plain = open_dataset("cornell", cornell_root, cache=False)
    _, _, test = split_indices(init_config(cfg), plain)
    assert results["test"]["images"] == [int(i) for i in test]  # the split without replay
    saved = TrainConfig.load(Path(res.run_dir) / "config.yaml")
    assert saved.replay == str(replay_dir) and saved.lr == 1e-3  # replay: 1e-3 below 20


def test_the_replay_learning_rate_and_bad_options():
    assert few_shot_lr(10) == 1e-4 and few_shot_lr(10, replay=True) == 1e-3
    assert few_shot_lr(45, replay=True) == 1e-3
    with pytest.raises(ConfigError, match="replay_frames"):
        TrainConfig(replay="x", replay_frames=0)


def test_the_cli_refuses_replay_without_init_or_a_folder(tmp_path, cornell_root):
    import argparse

    from egagrasp.cli.train_cmd import add_parser, config_from_args

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    base = ["train", "--dataset", "cornell", "--root", str(cornell_root), "--out",
            str(tmp_path / "o")]
    with pytest.raises(ConfigError, match="goes with --init"):
        config_from_args(parser.parse_args(base + ["--replay", str(tmp_path)]))
    with pytest.raises(ConfigError, match="not a folder"):
        config_from_args(parser.parse_args(base + ["--init", "ggcnn2-dr", "--replay",
                                                   str(tmp_path / "missing")]))
