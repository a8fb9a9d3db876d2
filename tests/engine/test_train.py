"""Training runs on the real Cornell samples (tiny sizes): loss goes down, resume is exact,
the test split stays unseen until the end, the config round-trips and the CLI runs."""

from __future__ import annotations

import json
import os
import signal
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from train_helpers import assert_same_weights, losses_of
from train_helpers import tiny_train_config as tiny

from egagrasp import models
from egagrasp.cli.main import main as cli_main
from egagrasp.data import open_dataset
from egagrasp.data.base import GraspDataset
from egagrasp.engine.config import ConfigError, TrainConfig
from egagrasp.engine.train import resume_config, split_indices, train
from egagrasp.preprocessing import Preprocessing


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("sample-cache")


# -- a real run ------------------------------------------------------------------------------

def test_training_lowers_loss_and_writes_the_run_folder(cornell_root, tmp_path, cache_dir):
    cfg = tiny(cornell_root, tmp_path / "run", cache_dir, epochs=4,
               model_options={"base_channels": 8}, tensorboard=True)
    result = train(cfg)
    run = result.run_dir
    losses = [r["loss"] for r in result.history]
    assert len(losses) == 4
    assert losses[-1] < losses[0], losses

    assert TrainConfig.load(run / "config.yaml") == cfg
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in records] == [1, 2, 3, 4]
    for key in ("loss_quality", "loss_cos", "loss_sin", "loss_width", "val_accuracy", "lr",
                "time_s", "images_per_s", "data_wait"):
        assert key in records[0], key
    assert records[0]["images"] == 7 and records[0]["val_total"] == 1
    log = (run / "log.txt").read_text()
    assert "epoch 4/4" in log and "test (fold 0" in log
    if (run / "tb").is_dir():
        assert any(p.name.startswith("events.") for p in (run / "tb").iterdir())
    else:
        assert "tensorboard is not installed" in log

    best = models.load(result.best_checkpoint)
    assert best.preprocessing.input_size == 64
    assert best.meta["epoch"] == result.best_epoch and 1 <= result.best_epoch <= 4
    assert best.meta["test_accuracy"] == result.test_accuracy
    last = models.load(result.last_checkpoint)  # last.pt is an egagrasp checkpoint too
    assert last.meta["epoch"] == 4
    results = json.loads((run / "results.json").read_text())
    assert results["test"]["total"] == 2 and results["best_epoch"] == result.best_epoch

    ds = open_dataset("cornell", cornell_root, prep=best.preprocessing, cache_dir=cache_dir)
    train_idx, val_idx, test_idx = split_indices(cfg, ds)
    assert (len(train_idx), len(val_idx), len(test_idx)) == (7, 1, 2)
    assert not set(test_idx) & (set(train_idx) | set(val_idx))
    assert not set(train_idx) & set(val_idx)
    assert sorted(results["test"]["images"]) == sorted(test_idx.tolist())


# -- exact resumption -----------------------------------------------------------------------

def test_resume_after_an_epoch_and_mid_epoch_is_bit_identical(cornell_root, tmp_path,
                                                              cache_dir):
    # uninterrupted: 2 epochs, main-process data loading
    straight = train(tiny(cornell_root, tmp_path / "straight", cache_dir))
    assert not straight.interrupted

    # stopped after epoch 1 (epochs=1), resumed to 2 with data-loader workers this time
    first = train(tiny(cornell_root, tmp_path / "split", cache_dir, epochs=1, num_workers=2))
    assert first.epochs_completed == 1
    resumed = train(resume_config(first.run_dir, epochs=2))
    assert resumed.epochs_completed == 2
    assert_same_weights(straight.last_checkpoint, resumed.last_checkpoint)
    assert_same_weights(straight.best_checkpoint, resumed.best_checkpoint)
    assert losses_of(straight.history) == losses_of(resumed.history)

    # a real SIGINT in the middle of epoch 2 (after its first step): checkpoint, clean return
    def interrupt(epoch: int, step: int) -> None:
        if (epoch, step) == (1, 1):
            os.kill(os.getpid(), signal.SIGINT)

    before = signal.getsignal(signal.SIGINT)  # default; ignored where run in the background
    stopped = train(tiny(cornell_root, tmp_path / "sigint", cache_dir, num_workers=1),
                    on_step=interrupt)
    assert stopped.interrupted and stopped.epochs_completed == 1
    state = torch.load(stopped.last_checkpoint, weights_only=True)["training_state"]
    assert (state["epoch"], state["step_in_epoch"]) == (1, 1)
    assert signal.getsignal(signal.SIGINT) is before  # the trainer's handler removed again
    done = train(resume_config(stopped.run_dir))
    assert not done.interrupted and done.epochs_completed == 2
    assert_same_weights(straight.last_checkpoint, done.last_checkpoint)
    assert losses_of(straight.history) == losses_of(done.history)
    jsonl = (done.run_dir / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in jsonl] == [1, 2]

    # a finished run resumed again returns its results without training
    again = train(resume_config(done.run_dir))
    assert again.test == done.test and again.epochs_completed == 2


def test_resume_refuses_changed_options_and_existing_runs(cornell_root, tmp_path, cache_dir):
    cfg = tiny(cornell_root, tmp_path / "run", cache_dir, epochs=1)
    train(cfg)
    with pytest.raises(ConfigError, match="already holds a run"):
        train(cfg)
    with pytest.raises(ConfigError, match="lr"):
        train(cfg.replace(resume=cfg.out, lr=0.5))
    with pytest.raises(ConfigError, match="no config.yaml"):
        train(cfg.replace(resume=str(tmp_path / "nothing")))


# -- the test split is never looked at before the end -------------------------------------------

class _Squares(GraspDataset):
    """A bright 6-px square at a per-item position; target = that square, angle 0.

    No ``sample(i, rng)`` method: augmentation (noise) draws from torch's global generator,
    the path SeededItems seeds around each item.  Counts accesses per index.
    """

    def __init__(self, n: int = 12, size: int = 32, augment: bool = False) -> None:
        self.item_ids = [f"square{i}" for i in range(n)]
        self.object_ids = [f"object{i // 2}" for i in range(n)]
        self.size, self.augment = size, augment
        self.prep = Preprocessing(input_size=size)
        self.reads: Counter = Counter()
        self.truths: Counter = Counter()

    def _centre(self, i: int) -> np.ndarray:
        return np.random.default_rng(i).integers(8, self.size - 8, 2)

    def __getitem__(self, i: int) -> dict:
        self.reads[i] += 1
        s = self.size
        cx, cy = self._centre(i)
        x = torch.zeros(4, s, s)
        x[:, cy - 3:cy + 3, cx - 3:cx + 3] = 1.0
        if self.augment:
            x += 0.05 * torch.randn(4, s, s)
        q = torch.zeros(1, s, s)
        q[:, cy - 2:cy + 2, cx - 2:cx + 2] = 1.0
        return {"x": x, "quality": q, "cos": q.clone(), "sin": torch.zeros(1, s, s),
                "width": q * (12 / self.prep.width_scale), "index": i}

    def ground_truth(self, i: int) -> np.ndarray:
        self.truths[i] += 1
        cx, cy = self._centre(i)
        return np.array([[cx, cy, 0.0, 12.0, 6.0]])


def test_test_split_is_read_once_at_the_end_and_never_for_training(tmp_path):
    train_ds, eval_ds = _Squares(augment=True), _Squares()
    cfg = TrainConfig(dataset="squares", model="eganet", model_options={"base_channels": 4},
                      input_size=32, folds=4, epochs=3, batch_size=4, lr=1e-3, num_workers=0,
                      out=str(tmp_path / "run"), progress=False, tensorboard=False)
    _, val_idx, test_idx = split_indices(cfg, eval_ds)
    seen_during_training: list[int] = []
    result = train(cfg, dataset=train_ds, eval_dataset=eval_ds,
                   on_step=lambda e, s: seen_during_training.append(
                       sum(eval_ds.reads[i] + eval_ds.truths[i] for i in test_idx)))
    assert seen_during_training and max(seen_during_training) == 0
    assert not any(train_ds.reads[i] for i in test_idx)            # never trained on
    assert all(eval_ds.reads[i] == 1 and eval_ds.truths[i] == 1 for i in test_idx)
    assert all(eval_ds.truths[i] == 3 for i in val_idx)            # validated every epoch
    assert result.test["total"] == len(test_idx)
    # selection followed validation accuracy (then validation loss), nothing else
    hist = result.history
    best = max(hist, key=lambda r: (r["val_accuracy"], -r["val_loss"]))
    assert result.best_epoch == best["epoch"]


# -- configuration ---------------------------------------------------------------------------

def test_config_file_round_trip_yaml_and_toml(tmp_path):
    (tmp_path / "exp.yaml").write_text(
        "dataset: jacquard\nroot: /data/jacquard\nmodel: grconvnet\n"
        "model_options: {channels: 16}\nsplit: ow\nepochs: 7\nlr: 3.0e-4\nscheduler: cosine\n"
        "augment: null\n")
    (tmp_path / "exp.toml").write_text(
        'dataset = "jacquard"\nroot = "/data/jacquard"\nmodel = "grconvnet"\nsplit = "ow"\n'
        'epochs = 7\nlr = 3e-4\nscheduler = "cosine"\n[model_options]\nchannels = 16\n')
    a = TrainConfig.from_file(tmp_path / "exp.yaml")
    b = TrainConfig.from_file(tmp_path / "exp.toml")
    assert a == b
    assert a.augment_resolved is False  # jacquard: no augmentation, as in the paper
    assert TrainConfig(dataset="cornell").augment_resolved is True
    # overrides win; model_options merge key by key
    c = TrainConfig.from_file(tmp_path / "exp.yaml", epochs=3, model_options={"dropout": 0.2},
                              lr=None)
    assert (c.epochs, c.lr, c.model_options) == (3, 3e-4, {"channels": 16, "dropout": 0.2})
    c.save(tmp_path / "out" / "config.yaml")
    assert TrainConfig.load(tmp_path / "out" / "config.yaml") == c
    with pytest.raises(ConfigError, match="did you mean 'epochs'"):
        TrainConfig.from_dict({"epoch": 3})
    with pytest.raises(ConfigError, match="scheduler must be one of"):
        TrainConfig(scheduler="linear")
    with pytest.raises(ConfigError, match="fold must be in 0..9"):
        TrainConfig(fold=10)


# -- command line -----------------------------------------------------------------------------

def test_cli_trains_and_resumes(cornell_root, tmp_path, cache_dir, capsys):
    run = tmp_path / "cli"
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text(f"folds: 5\nbatch_size: 4\ncache_dir: {cache_dir}\ntensorboard: false\n")
    rc = cli_main(["train", "--dataset", "cornell", "--root", str(cornell_root), "--model",
                   "eganet", "--model-option", "base_channels=4", "--input-size", "64",
                   "--epochs", "1", "--lr", "1e-3", "--device", "cpu", "--seed", "3",
                   "--workers", "0", "--config", str(cfg_file), "--out", str(run),
                   "--no-progress"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "best:" in out and "test accuracy" in out
    saved = TrainConfig.load(run / "config.yaml")
    assert (saved.seed, saved.folds, saved.model_options) == (3, 5, {"base_channels": 4})
    assert cli_main(["train", "--resume", str(run), "--epochs", "2", "--no-progress"]) == 0
    assert models.load(run / "best.pt").meta["config"]["epochs"] == 2
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 2
    assert cli_main(["train", "--dataset", "cornell", "--root", str(cornell_root)]) == 2
    assert "--out RUN_DIR is required" in capsys.readouterr().err


# -- benchmark ----------------------------------------------------------------------------------

def test_bench_train_reports_throughput_and_data_wait(cornell_root, cache_dir):
    from egagrasp.bench.train import bench_train

    from egagrasp.engine.optim import cpu_bf16_native

    rows, md = bench_train(["ggcnn2"], cornell_root, steps=2, batch_size=2, input_size=64,
                           device="cpu", workers=0, cache_dir=cache_dir)
    # the CPU variants: float32, float32 channels-last, bf16 channels-last where native
    want = ["fp32", "fp32 channels-last"] + (["bf16 channels-last"] if cpu_bf16_native() else [])
    assert [r["precision"] for r in rows] == want
    for row in rows:
        assert row["model"] == "ggcnn2" and row["images_per_s"] > 0
        assert 0 <= row["data_wait"] <= 1 and row["data_wait"] > 0  # workers=0: loading blocks
        assert row["channels_last"] == ("channels-last" in row["precision"])
        assert row["amp"] == row["precision"].split()[0]
        assert row["vs_fp32"] == row["images_per_s"] / rows[0]["images_per_s"]
        assert f"| ggcnn2 | cpu | {row['precision']} |" in md


def test_a_run_being_trained_cannot_be_resumed_at_the_same_time(tmp_path):
    """Two `train` processes on one run folder would overwrite each other's checkpoints: the
    second is refused while the first holds the run's lock (here: a lock taken by hand)."""
    import fcntl

    from egagrasp.engine.config import ConfigError, TrainConfig
    from egagrasp.engine.train import train

    run = tmp_path / "run"
    run.mkdir()
    with open(run / ".lock", "a+") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        f.write("egagrasp train, pid 12345\n")
        f.flush()
        with pytest.raises(ConfigError, match="being trained right now.*pid 12345"):
            train(TrainConfig(out=str(run), root=str(tmp_path / "nowhere")))
    # released: the same folder is usable again (fails later, for want of data)
    with pytest.raises(Exception) as exc:
        train(TrainConfig(out=str(run), root=str(tmp_path / "nowhere")))
    assert "being trained" not in str(exc.value)



def test_train_images_takes_nested_subsets_and_keeps_validation_and_test():
    """The data-size curve: 5 ⊂ 12 ⊂ all of the training split, same val/test."""
    class _Items(list):  # what split_indices reads of a dataset: its length and objects
        object_ids = [f"obj{i // 2}" for i in range(40)]

    base = dict(split="ow", folds=5, fold=1, val_fraction=0.2)
    data = _Items(range(40))
    full = split_indices(TrainConfig(**base), data)
    small = split_indices(TrainConfig(**base, train_images=5), data)
    mid = split_indices(TrainConfig(**base, train_images=12), data)
    assert len(small[0]) == 5 and len(mid[0]) == 12
    assert set(small[0]) <= set(mid[0]) <= set(full[0])
    for a, b in ((small, full), (mid, full)):
        assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    everything = split_indices(TrainConfig(**base, train_images=10_000), data)
    assert np.array_equal(everything[0], full[0])
    with pytest.raises(ConfigError, match="train_images"):
        TrainConfig(train_images=0)
