"""Fine-tuning a shipped model on a few frames of your own camera, evaluated honestly.

With fewer than about 50 labelled frames one held-out split says little, so
:func:`cross_validate` trains one fine-tune per fold (k-fold over frames, each fold a
resumable run ``OUT/fold_K``), scores every held-out frame once with the fine-tuned weights
*and* with the starting weights (the same frames, the same real-camera path as ``egagrasp
evaluate``), and pools the folds: accuracy before and after, each with its 95 % Wilson
interval, and the frames that changed (gained, lost, exact McNemar p).  ``final=True`` then
trains on every frame (``OUT/final/best.pt``: the model to use).  The report is
``OUT/cv.json``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from egagrasp.fileio import atomic_write_bytes

from .config import ConfigError, TrainConfig

__all__ = ["FEW_SHOT_DEFAULTS", "cross_validate", "few_shot_config"]

#: what ``train --init`` changes when the options are not given (docs/training.md):
#: a learning rate 10× below the default's training, augmentation on, an image-wise split
#: and no validation split (too few frames: the last epoch is kept).  Chosen on simulated
#: validation frames (docs/model-card.md): 1e-4 for 30 epochs beat 3e-4 for 60 with the
#: encoder frozen for the first 10, on both sets; freezing stays an option
FEW_SHOT_DEFAULTS: dict[str, Any] = {"lr": 1e-4, "augment": True, "freeze_encoder_epochs": 0,
                                     "val_fraction": 0.0, "epochs": 30, "scheduler": "cosine",
                                     "split": "iw"}


def few_shot_config(cfg: TrainConfig, given: set[str]) -> TrainConfig:
    """``cfg`` with :data:`FEW_SHOT_DEFAULTS` for every option not in ``given``."""
    return cfg.replace(**{k: v for k, v in FEW_SHOT_DEFAULTS.items() if k not in given})


def _pooled(correct: int, total: int) -> dict[str, Any]:
    from egagrasp.grasp.metric import wilson_interval

    lo, hi = wilson_interval(correct, total)
    return {"correct": int(correct), "total": int(total),
            "accuracy": correct / total if total else None, "ci95": [lo, hi]}


def _scored(cfg: TrainConfig, weights: str, test_idx: list[int]) -> dict[str, Any]:
    """``weights`` (the starting ones, or a fold's fine-tune) on the held-out frames of one
    fold: counts, each frame's hit, its fitted tilt."""
    from egagrasp import models
    from egagrasp.data import open_dataset
    from egagrasp.preprocessing import Preprocessing

    from .evaluate import evaluate

    model = models.load(weights)
    prep = Preprocessing(input_size=cfg.input_size, crop=cfg.crop, **cfg.preprocessing)
    opts = dict(cfg.dataset_options)
    if cfg.cache_dir:
        opts["cache_dir"] = cfg.cache_dir
    ds = open_dataset(cfg.dataset, cfg.root, prep=prep, augment=False, **opts)
    res = evaluate(model, ds, test_idx, top_k=cfg.top_k)
    return {"correct": res.correct, "total": res.total,
            "hits": {int(r["index"]): bool(r.get("correct")) for r in res.items},
            "tilt_deg": [r.get("tilt_deg") for r in res.items],
            "views_outside": res.views_outside}


def cross_validate(cfg: TrainConfig, k: int, final: bool = False,
                   log: Any = print) -> dict[str, Any]:
    """k-fold fine-tuning of ``cfg.init`` (module doc); resumable: finished folds are read
    back, an interrupted one continues.  Returns the report (also ``OUT/cv.json``); with a
    fold interrupted, ``{"interrupted": True, ...}``."""
    from .train import init_config, train

    if cfg.init is None:
        raise ConfigError("cross-validation of a fine-tune needs init (the starting weights)")
    if not 2 <= int(k) <= 50:
        raise ConfigError(f"cross_validate: k must be 2..50 folds, got {k}")
    cfg = init_config(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    folds: list[dict[str, Any]] = []
    for fold in range(int(k)):
        run = out / f"fold_{fold}"
        fc = cfg.replace(folds=int(k), fold=fold, out=os.fspath(run),
                         resume=os.fspath(run) if (run / "last.pt").is_file() else None)
        log(f"fold {fold + 1}/{k}: {run}")
        res = train(fc)
        if res.interrupted:
            return {"interrupted": True, "folds_done": fold, "out": os.fspath(out)}
        results = json.loads((run / "results.json").read_text())
        test = results.get("test") or {}
        test_idx = [int(i) for i in test.get("images", [])]
        before = _scored(cfg, cfg.init, test_idx)
        after = _scored(cfg, os.fspath(run / "best.pt"), test_idx)
        row = {"fold": fold, "run": os.fspath(run), "images": test_idx,
               "after": {"correct": int(test.get("correct", 0)),
                         "total": int(test.get("total", 0))},
               "before": {"correct": before["correct"], "total": before["total"]},
               # the frames that changed, for the paired test (the same frames, both weights)
               "gained": [i for i in test_idx
                          if after["hits"].get(i) and before["hits"].get(i) is False],
               "lost": [i for i in test_idx
                        if before["hits"].get(i) and after["hits"].get(i) is False],
               "tilt_deg": before["tilt_deg"], "views_outside": before["views_outside"]}
        folds.append(row)
        log(f"fold {fold + 1}/{k}: before {row['before']['correct']}/{row['before']['total']}, "
            f"after {row['after']['correct']}/{row['after']['total']}")
    a_c = sum(f["after"]["correct"] for f in folds)
    a_n = sum(f["after"]["total"] for f in folds)
    b_c = sum(f["before"]["correct"] for f in folds)
    b_n = sum(f["before"]["total"] for f in folds)
    report: dict[str, Any] = {
        "init": cfg.init, "dataset": cfg.dataset, "root": cfg.root, "k": int(k),
        "frames": a_n, "before": _pooled(b_c, b_n), "after": _pooled(a_c, a_n),
        "gain_points": (100 * (a_c / a_n - b_c / b_n)) if a_n and b_n else None,
        "paired": _paired(folds),
        "folds": folds,
        # held-out frames seen beyond the tilts the starting model was trained on (counted by
        # its evaluation): their rectangle accuracies say little about grasping
        "views_outside": sum(f["views_outside"] for f in folds),
        "config": {key: cfg.to_dict()[key] for key in (
            "epochs", "lr", "batch_size", "freeze_encoder_epochs", "augment", "scheduler",
            "loss_negative", "seed")},
    }
    if final:
        fin = out / "final"
        fc = cfg.replace(folds=1, fold=0, val_fraction=0.0, out=os.fspath(fin),
                         resume=os.fspath(fin) if (fin / "last.pt").is_file() else None)
        log(f"final model on all frames: {fin}")
        res = train(fc)
        if res.interrupted:
            return {"interrupted": True, "folds_done": int(k), "out": os.fspath(out)}
        report["final"] = os.fspath(fin / "best.pt")
    atomic_write_bytes(out / "cv.json", (json.dumps(report, indent=1) + "\n").encode())
    return report


def _paired(folds: list[dict[str, Any]]) -> dict[str, Any]:
    """Frames gained and lost over all folds and their exact McNemar p: with few frames the
    two accuracies' intervals overlap even for a real gain; the paired test counts only the
    frames that changed."""
    from egagrasp.grasp.metric import mcnemar_exact

    gained = sum(len(f["gained"]) for f in folds)
    lost = sum(len(f["lost"]) for f in folds)
    return {"gained": gained, "lost": lost, "p_mcnemar": mcnemar_exact(gained, lost)}


def summary_lines(report: dict[str, Any]) -> list[str]:
    """The report as the lines ``train --cross-validate`` prints."""
    from egagrasp.grasp.metric import accuracy_text

    b, a = report["before"], report["after"]
    lines = [f"{report['k']}-fold cross-validation over {report['frames']} held-out frame(s) "
             f"of {report['root']}",
             f"  before fine-tuning ({report['init']}): {accuracy_text(b['correct'], b['total'])}",
             f"  after fine-tuning:  {accuracy_text(a['correct'], a['total'])}"]
    if report.get("gain_points") is not None:
        pair = report.get("paired")
        lines.append(f"  gain {report['gain_points']:+.1f} points" + (
            "" if not pair else f"; paired over frames: {pair['gained']} gained, "
            f"{pair['lost']} lost (exact McNemar p = {pair['p_mcnemar']:.3g})"))
    if report.get("views_outside"):
        lines.append(f"  warning: {report['views_outside']} of {report['frames']} held-out "
                     f"frame(s) are seen from a camera tilted beyond the range "
                     f"{report['init']} was trained on: their rectangle accuracy says little "
                     "about grasping (docs/model-card.md)")
    if report.get("final"):
        lines.append(f"  final model (all frames): {report['final']}")
    return lines
