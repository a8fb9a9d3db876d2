"""``train`` and ``evaluate`` print every accuracy with its Wilson 95 % interval and warn when
a split is too small for its accuracy to mean much."""

from __future__ import annotations

import json

import pytest

from egagrasp.cli.main import main
from egagrasp.grasp.metric import FEW_IMAGES, accuracy_text, wilson_interval


def test_accuracy_text_carries_the_wilson_interval():
    assert accuracy_text(1, 1) == "100.0 % (1/1; 95 % CI 20.7–100.0 %)"
    assert accuracy_text(5, 8, digits=2) == "62.50 % (5/8; 95 % CI 30.57–86.32 %)"
    lo, hi = wilson_interval(91, 100)
    assert 0.83 < lo < 0.91 < hi < 0.96


def test_sim_benchmark_uses_the_same_wilson_helper():
    pytest.importorskip("cv2")
    from egagrasp.sim import benchmark

    assert benchmark.wilson_interval is wilson_interval


def test_evaluate_prints_the_interval_and_warns_on_few_images(cornell_root, tiny_weights,
                                                              capsys):
    argv = ["evaluate", "--weights", str(tiny_weights), "--dataset", "cornell", "--root",
            str(cornell_root), "--batch-size", "4"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    line = next(ln for ln in captured.out.splitlines() if ln.startswith("accuracy"))
    assert "; 95 % CI " in line and "%)" in line
    n = int(line.split("/")[1].split(";")[0])
    assert n < FEW_IMAGES  # the sample set has 10 images
    assert f"warning: {n} image(s)" in captured.err
    assert main([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ci95"] == pytest.approx(list(wilson_interval(out["correct"], out["total"])))


def test_train_prints_intervals_and_warns_on_a_tiny_split(cornell_root, tmp_path, capsys):
    rc = main(["train", "--dataset", "cornell", "--root", str(cornell_root), "--model",
               "eganet", "--model-option", "base_channels=4", "--input-size", "64",
               "--epochs", "1", "--batch-size", "4", "--device", "cpu", "--workers", "0",
               "--set", "folds=5", "--set", "tensorboard=false", "--out", str(tmp_path / "run"),
               "--no-progress"])
    assert rc == 0
    captured = capsys.readouterr()
    test_line = next(ln for ln in captured.out.splitlines() if ln.startswith("test accuracy"))
    assert "; 95 % CI " in test_line
    assert "warning: few images" in captured.out and "test 2" in captured.out
    # the trainer's own lines (stderr): the split warning up front, intervals on val and test
    assert "warning: only " in captured.err and "(fewer than 20)" in captured.err
    assert "val acc " in captured.err and captured.err.count("; 95 % CI ") >= 2


def test_evaluate_iou_sweep_and_its_checks(cornell_root, tiny_weights, capsys):
    argv = ["evaluate", "--weights", str(tiny_weights), "--dataset", "cornell", "--root",
            str(cornell_root), "--batch-size", "4"]
    assert main([*argv, "--json", "--iou-threshold", "0.1,0.25,0.05",
                 "--angle-threshold", "45"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["iou_threshold"] == 0.1 and out["angle_threshold_deg"] == 45.0
    assert list(out["by_iou"]) == ["0.1", "0.05", "0.25"]  # the headline first, then sorted
    assert out["by_iou"]["0.1"] == out["correct"]
    assert out["by_iou"]["0.05"] >= out["correct"] >= out["by_iou"]["0.25"]
    assert main([*argv, "--iou-threshold", "0.25,0.5"]) == 0
    text = capsys.readouterr().out
    assert "(IoU > 0.25, angle < 30°)" in text and "  IoU > 0.5 " in text
    for option, value, message in [("--iou-threshold", "1.2", "in [0, 1)"),
                                   ("--iou-threshold", "0.3,x", "expected numbers"),
                                   ("--angle-threshold", "0", "(0, 90]")]:
        with pytest.raises(SystemExit):
            main([*argv, option, value])
        err = capsys.readouterr().err
        assert option in err and message in err
