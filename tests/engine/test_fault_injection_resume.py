"""Fault injection, training: SIGINT and kill -9 at random steps then --resume reach
bit-identical weights and losses; damaged checkpoints give one clear line and fall back to the
previous good one; unreadable images are skipped and counted in log.txt and results.json.

A tiny EGA-Net (4 base channels) at 32 px on the 10 real Cornell samples, batch 2 (4 steps
per epoch), main-process data loading, so the whole file runs in well under a minute.
"""

from __future__ import annotations

import json
import os
import pickle
import random
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from train_helpers import assert_same_weights, losses_of, tiny_train_config

from egagrasp.cli.main import main as cli_main
from egagrasp.engine.config import ConfigError, TrainConfig
from egagrasp.engine.train import resume_config, train

pytestmark = pytest.mark.fault

EPOCHS = 6
STEPS = 4  # 7 train images, batch 2


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("sample-cache")


def tiny(root: Path, out: Path, cache_dir: Path, **kw) -> TrainConfig:
    """The training tests' tiny config at 32 px, batch 2, EPOCHS epochs, seed 3."""
    return tiny_train_config(root, out, cache_dir, **{"input_size": 32, "batch_size": 2,
                                                      "epochs": EPOCHS, "seed": 3, **kw})


@pytest.fixture(scope="module")
def straight(cornell_root, tmp_path_factory, cache_dir):
    return train(tiny(cornell_root, tmp_path_factory.mktemp("straight") / "run", cache_dir))


def test_sigint_at_20_random_steps_then_resume_is_bit_identical(cornell_root, tmp_path,
                                                                cache_dir, straight):
    # one run interrupted by a real SIGINT at 20 random (epoch, step) points, each resumed
    points = sorted(random.Random(12).sample(range(1, EPOCHS * STEPS), 20))
    run = tmp_path / "run"
    seen = []
    result = None
    for k, g in enumerate(points):
        target = divmod(g - 1, STEPS)  # (0-based epoch, 0-based step) of global step g

        def interrupt(epoch: int, step: int, target=target) -> None:
            if (epoch, step - 1) == target:
                os.kill(os.getpid(), signal.SIGINT)

        cfg = tiny(cornell_root, run, cache_dir) if k == 0 else resume_config(run)
        result = train(cfg, on_step=interrupt)
        assert result.interrupted, g
        ts = torch.load(result.last_checkpoint, weights_only=True)["training_state"]
        seen.append((ts["epoch"], ts["step_in_epoch"]))
        assert (ts["epoch"], ts["step_in_epoch"]) == (target[0], target[1] + 1)
    result = train(resume_config(run))
    assert not result.interrupted and result.epochs_completed == EPOCHS
    assert_same_weights(straight.last_checkpoint, result.last_checkpoint, seen)
    assert_same_weights(straight.best_checkpoint, result.best_checkpoint)
    assert losses_of(straight.history) == losses_of(result.history)
    a, b = (json.loads((d / "results.json").read_text())["test"] for d in (run, straight.run_dir))
    assert [a[k] for k in ("correct", "total", "images")] == \
        [b[k] for k in ("correct", "total", "images")]


_KILLER = """
import os, signal, sys
from egagrasp.engine.config import TrainConfig
from egagrasp.engine.train import resume_config, train
run, epoch, step, fresh = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "1"
cfg = TrainConfig.from_dict(__import__("json").loads(sys.argv[5])) if fresh else resume_config(run)
def kill(e, s):
    if (e, s) == (epoch, step):
        os.kill(os.getpid(), signal.SIGKILL)
train(cfg, on_step=kill)
"""


def test_kill9_at_random_steps_then_resume_is_bit_identical(cornell_root, tmp_path,
                                                            cache_dir, straight):
    run = tmp_path / "run"
    cfg = tiny(cornell_root, run, cache_dir)
    # after the first epoch (before it nothing is saved: there is nothing to resume), at
    # random steps, the last step of an epoch included
    rng = random.Random(5)
    points = sorted((rng.randrange(1, EPOCHS), rng.randrange(1, STEPS + 1)) for _ in range(3))
    # the same thread count as the straight run (this process): a different one sums floats
    # in a different order (the resume itself matches the interrupted run's: test below)
    env = {**os.environ, "OMP_NUM_THREADS": str(torch.get_num_threads())}
    for k, (e, s) in enumerate(points):
        p = subprocess.run([sys.executable, "-c", _KILLER, str(run), str(e), str(s),
                            "1" if k == 0 else "0", json.dumps(cfg.to_dict())],
                           env=env, capture_output=True, text=True)
        assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
    result = train(resume_config(run))
    assert result.epochs_completed == EPOCHS
    assert_same_weights(straight.last_checkpoint, result.last_checkpoint)
    assert losses_of(straight.history) == losses_of(result.history)


# -- damaged checkpoints -------------------------------------------------------------------------

class _Evil:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _damage(path: Path, how: str, tmp_path: Path) -> Path:
    marker = tmp_path / "pwned"
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif how == "zero bytes":
        path.write_bytes(b"")
    elif how == "text":
        path.write_text("101\n")
    elif how == "malicious pickle":
        evil = _Evil()
        evil.marker = marker
        path.write_bytes(pickle.dumps({"state_dict": evil}))
    return marker


@pytest.mark.parametrize("how", ["truncated", "zero bytes", "text", "malicious pickle"])
def test_damaged_last_pt_falls_back_to_the_previous_one(how, cornell_root, tmp_path,
                                                        cache_dir, straight, capfd):
    run = tmp_path / "run"
    first = train(tiny(cornell_root, run, cache_dir, epochs=3))
    assert (run / "last.prev.pt").is_file()  # epoch 2's state, kept by the epoch-3 save
    marker = _damage(run / "last.pt", how, tmp_path)
    capfd.readouterr()
    done = train(resume_config(run, epochs=EPOCHS))
    err = capfd.readouterr().err
    assert f"cannot resume from {run / 'last.pt'}" in err and "last.prev.pt" in err, err
    assert "weights_only=False" not in err and not marker.exists()
    assert first.epochs_completed == 3 and done.epochs_completed == EPOCHS
    assert_same_weights(straight.last_checkpoint, done.last_checkpoint)  # epoch 3 redone


def test_damaged_checkpoints_without_a_fallback_are_one_clear_line(cornell_root, tmp_path,
                                                                   cache_dir, capsys):
    run = tmp_path / "run"
    train(tiny(cornell_root, run, cache_dir, epochs=1))
    (run / "last.pt").write_bytes(b"")
    with pytest.raises(ConfigError, match=r"last\.pt: empty file \(0 bytes\)"):
        train(resume_config(run))
    capsys.readouterr()
    assert cli_main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "last.pt: empty file (0 bytes)" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err

    # a damaged best.pt whose selected weights exist nowhere else: refused, naming it
    run2 = tmp_path / "run2"
    train(tiny(cornell_root, run2, cache_dir, epochs=1))
    (run2 / "best.pt").write_bytes((run2 / "best.pt").read_bytes()[:100])
    with pytest.raises(ConfigError, match=r"best\.pt: truncated or corrupt"):
        train(resume_config(run2, epochs=2))


# -- unreadable images in a training run ---------------------------------------------------------

def test_train_skips_unreadable_images_and_reports_them(cornell_root, tmp_path, cache_dir):
    root = tmp_path / "cornell"
    shutil.copytree(cornell_root, root, ignore=shutil.ignore_patterns("*cneg.txt"))
    png = root / "01" / "pcd0110r.png"
    png.write_bytes(png.read_bytes()[:5000])                       # truncated: found on load
    (root / "01" / "pcd0115cpos.txt").write_text("1e30 1e30\n" * 8)  # absurd labels: at scan
    with pytest.warns(UserWarning, match="pcd0110r.png"):
        result = train(tiny(root, tmp_path / "run", cache_dir, epochs=2))
    results = json.loads((result.run_dir / "results.json").read_text())
    assert results["skipped"] == {"degenerate_label": 2, "image_without_grasps": 1,
                                  "unreadable_file": 1}, results["skipped"]
    assert [r["reason"] for r in results["skipped_items"]] == ["unreadable_file"]
    assert "pcd0110r.png" in results["skipped_items"][0]["message"]
    log = (result.run_dir / "log.txt").read_text()
    assert "image_without_grasps: 1" in log and "unreadable_file: 1" in log
    # 9 images scanned, 1 unreadable: every number counts only the 8 good ones
    assert results["test"]["total"] + result.history[-1]["val_total"] + \
        result.history[-1]["images"] == 8


def test_resume_in_a_process_with_another_thread_count_is_bit_identical(cornell_root, tmp_path,
                                                                         cache_dir):
    """A run interrupted under OMP_NUM_THREADS=1 and resumed where torch has 2 threads: the
    resume takes the interrupted run's thread count (recorded in last.pt), so it matches a
    1-thread run to the bit — with 2 threads the float sums would differ in the last digits."""
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        straight1 = train(tiny(cornell_root, tmp_path / "straight1" / "run", cache_dir))
        torch.set_num_threads(2)
        run = tmp_path / "run"
        cfg = tiny(cornell_root, run, cache_dir)
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        p = subprocess.run([sys.executable, "-c", _KILLER, str(run), "2", "1", "1",
                            json.dumps(cfg.to_dict())], env=env, capture_output=True, text=True)
        assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
        result = train(resume_config(run))
        assert torch.get_num_threads() == 2  # restored after the run
    finally:
        torch.set_num_threads(before)
    assert_same_weights(straight1.last_checkpoint, result.last_checkpoint)
    assert losses_of(straight1.history) == losses_of(result.history)
