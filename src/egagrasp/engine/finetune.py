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
from .datasets import open_datasets, open_eval_dataset, split_indices, training_frames
from .recipe import (
    FEW_SHOT_AUGMENT,
    FEW_SHOT_DEFAULTS,
    FEW_SHOT_SMALL_FRAMES,
    FEW_SHOT_SMALL_LR,
    few_shot_config,
    few_shot_lr,
    init_config,
    recipe_lr,
)

# the few-shot recipe lives in :mod:`egagrasp.engine.recipe`; its names stay importable here
__all__ = ["FEW_SHOT_AUGMENT", "FEW_SHOT_DEFAULTS", "FEW_SHOT_SMALL_FRAMES", "FEW_SHOT_SMALL_LR",
           "cross_validate", "few_shot_config", "few_shot_lr", "summary_lines",
           "training_frames"]


def _pooled(correct: int, total: int) -> dict[str, Any]:
    from egagrasp.grasp.metric import wilson_interval

    lo, hi = wilson_interval(correct, total)
    return {"correct": int(correct), "total": int(total),
            "accuracy": correct / total if total else None, "ci95": [lo, hi]}


def _scored(cfg: TrainConfig, weights: str, test_idx: list[int], dataset: Any = None
            ) -> dict[str, Any]:
    """``weights`` (the starting ones, or a fold's fine-tune) on the held-out frames of one
    fold (of ``dataset``, default ``cfg``'s un-augmented dataset): counts, each frame's hit,
    its fitted tilt."""
    from egagrasp import models

    from .evaluate import evaluate

    model = models.load(weights)
    dataset = open_eval_dataset(cfg) if dataset is None else dataset
    res = evaluate(model, dataset, test_idx, top_k=cfg.top_k)
    return {"correct": res.correct, "total": res.total,
            "hits": {int(r["index"]): bool(r.get("correct")) for r in res.items},
            "tilt_deg": [r.get("tilt_deg") for r in res.items],
            "views_outside": res.views_outside}


def _fold_datasets(cfg: TrainConfig, fold: int, k: int, train_frames: int
                   ) -> tuple[Any, Any, list[int], list[int]]:
    """Fold ``fold``'s split of ``cfg``'s dataset with its training part cut to
    ``train_frames`` items: (train set, its un-augmented twin, the training items' indices
    in the whole dataset, the held-out indices).  The items kept are the first of a
    permutation seeded by (split_seed, fold), so 5 frames are among the 10, the 10 among
    the 25 (learning curves)."""
    import numpy as np

    _, full, plain = open_datasets(cfg)
    fc = cfg.replace(folds=int(k), fold=fold, val_fraction=0.0)
    train_idx, _, test_idx = split_indices(fc, full)
    if train_frames > len(train_idx):
        raise ConfigError(f"train_frames {train_frames}: fold {fold} has only "
                          f"{len(train_idx)} training frame(s)")
    order = np.random.default_rng([cfg.split_seed, fold]).permutation(len(train_idx))
    keep = sorted(int(train_idx[j]) for j in order[:train_frames])
    return full.subset(keep), plain.subset(keep), keep, [int(i) for i in test_idx]


def _training_part(cfg: TrainConfig, fold: int, k: int, ds: Any) -> list[int]:
    """The indices fold ``fold`` of a ``k``-fold run of ``cfg`` trains on (of ``ds``, its
    un-augmented dataset)."""
    train_idx, _, _ = split_indices(cfg.replace(folds=int(k), fold=fold), ds)
    return [int(i) for i in train_idx]


def cross_validate(cfg: TrainConfig, k: int, final: bool = False,
                   log: Any = print, train_frames: int | None = None,
                   score_train: bool = False, lr_by_frames: bool = False) -> dict[str, Any]:
    """k-fold fine-tuning of ``cfg.init`` (module doc); resumable: finished folds are read
    back, an interrupted one continues.  ``train_frames`` = N trains each fold on N frames
    of its training part only (the held-out frames stay the fold's: a learning curve).
    ``score_train`` also scores each fold's own training frames before and after (``"own"``
    in the report: does the fine-tune at least learn the frames it was tuned on?).
    ``lr_by_frames``: each fold (and the final model) takes :func:`few_shot_lr` of the
    number of frames it trains on, whatever ``cfg.lr`` (an unset ``cfg.lr`` does so anyway:
    the few-shot recipe).
    Returns the report (also ``OUT/cv.json``); with a fold interrupted,
    ``{"interrupted": True, ...}``."""
    from .train import train

    if cfg.init is None:
        raise ConfigError("cross-validation of a fine-tune needs init (the starting weights)")
    if not 2 <= int(k) <= 50:
        raise ConfigError(f"cross_validate: k must be 2..50 folds, got {k}")
    if train_frames is not None and int(train_frames) < 1:
        raise ConfigError(f"train_frames must be >= 1, got {train_frames}")
    cfg = init_config(cfg)
    lr_by_frames = lr_by_frames or cfg.lr is None
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    scored_on = open_eval_dataset(cfg)  # every fold's frames, scored before and after
    folds: list[dict[str, Any]] = []
    for fold in range(int(k)):
        run = out / f"fold_{fold}"
        resume = os.fspath(run) if (run / "last.pt").is_file() else None
        log(f"fold {fold + 1}/{k}: {run}")
        if train_frames is None:
            fc = cfg.replace(folds=int(k), fold=fold, out=os.fspath(run), resume=resume)
            if lr_by_frames:
                fc = fc.replace(lr=recipe_lr(fc, training_frames(fc)))
            res = train(fc)
        else:  # the fold's training frames cut down, every one of them trains
            tr, plain, kept, test_idx = _fold_datasets(cfg, fold, int(k), int(train_frames))
            fc = cfg.replace(folds=1, fold=0, val_fraction=0.0, out=os.fspath(run),
                             resume=resume)
            if lr_by_frames:
                fc = fc.replace(lr=recipe_lr(fc, len(kept)))
            res = train(fc, dataset=tr, eval_dataset=plain)
        if res.interrupted:
            return {"interrupted": True, "folds_done": fold, "out": os.fspath(out)}
        if train_frames is None:
            results = json.loads((run / "results.json").read_text())
            test = results.get("test") or {}
            test_idx = [int(i) for i in test.get("images", [])]
        before = _scored(cfg, cfg.init, test_idx, scored_on)
        after = _scored(cfg, os.fspath(run / "best.pt"), test_idx, scored_on)
        if train_frames is not None:
            test = {"correct": after["correct"], "total": after["total"]}
        row = {"fold": fold, "run": os.fspath(run), "images": test_idx, "lr": fc.lr,
               "after": {"correct": int(test.get("correct", 0)),
                         "total": int(test.get("total", 0))},
               "before": {"correct": before["correct"], "total": before["total"]},
               # the frames that changed, for the paired test (the same frames, both weights)
               "gained": [i for i in test_idx
                          if after["hits"].get(i) and before["hits"].get(i) is False],
               "lost": [i for i in test_idx
                        if before["hits"].get(i) and after["hits"].get(i) is False],
               "tilt_deg": before["tilt_deg"], "views_outside": before["views_outside"]}
        if train_frames is not None:
            row["train_images"] = kept
        if score_train:
            own = kept if train_frames is not None else _training_part(cfg, fold, int(k), scored_on)
            b_own = _scored(cfg, cfg.init, own, scored_on)
            a_own = _scored(cfg, os.fspath(run / "best.pt"), own, scored_on)
            row["own"] = {"images": own, "before": b_own["correct"], "after": a_own["correct"],
                          "total": a_own["total"],
                          "gained": [i for i in own if a_own["hits"].get(i)
                                     and b_own["hits"].get(i) is False],
                          "lost": [i for i in own if b_own["hits"].get(i)
                                   and a_own["hits"].get(i) is False]}
        folds.append(row)
        log(f"fold {fold + 1}/{k}: before {row['before']['correct']}/{row['before']['total']}, "
            f"after {row['after']['correct']}/{row['after']['total']}")
    a_c = sum(f["after"]["correct"] for f in folds)
    a_n = sum(f["after"]["total"] for f in folds)
    b_c = sum(f["before"]["correct"] for f in folds)
    b_n = sum(f["before"]["total"] for f in folds)
    report: dict[str, Any] = {
        "init": cfg.init, "dataset": cfg.dataset, "root": cfg.root, "k": int(k),
        "frames": a_n, "train_frames": train_frames,
        "before": _pooled(b_c, b_n), "after": _pooled(a_c, a_n),
        "gain_points": (100 * (a_c / a_n - b_c / b_n)) if a_n and b_n else None,
        "paired": _paired(folds),
        "folds": folds,
        # held-out frames seen beyond the tilts the starting model was trained on (counted by
        # its evaluation): their rectangle accuracies say little about grasping
        "views_outside": sum(f["views_outside"] for f in folds),
        "config": {key: cfg.to_dict()[key] for key in (
            "epochs", "lr", "batch_size", "freeze_encoder_epochs", "augment", "scheduler",
            "loss_negative", "seed", "split")},
        "extra": dict((cfg.preprocessing or {}).get("extra") or {}),
        "augment_options": dict(cfg.augment_options),
    }
    if score_train:
        from egagrasp.grasp.metric import mcnemar_exact

        g = sum(len(f["own"]["gained"]) for f in folds)
        lo = sum(len(f["own"]["lost"]) for f in folds)
        report["own"] = {"before": sum(f["own"]["before"] for f in folds),
                         "after": sum(f["own"]["after"] for f in folds),
                         "total": sum(f["own"]["total"] for f in folds),
                         "gained": g, "lost": lo, "p_mcnemar": mcnemar_exact(g, lo)}
    if final:
        fin = out / "final"
        fc = cfg.replace(folds=1, fold=0, val_fraction=0.0, out=os.fspath(fin),
                         resume=os.fspath(fin) if (fin / "last.pt").is_file() else None)
        if lr_by_frames:
            fc = fc.replace(lr=recipe_lr(fc, training_frames(fc)))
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
    n = report.get("train_frames")
    lines = [f"{report['k']}-fold cross-validation over {report['frames']} held-out frame(s) "
             f"of {report['root']}" + (f", each fold trained on {n} frame(s)" if n else ""),
             f"  before fine-tuning ({report['init']}): {accuracy_text(b['correct'], b['total'])}",
             f"  after fine-tuning:  {accuracy_text(a['correct'], a['total'])}"]
    if report.get("gain_points") is not None:
        pair = report.get("paired")
        lines.append(f"  gain {report['gain_points']:+.1f} points" + (
            "" if not pair else f"; paired over frames: {pair['gained']} gained, "
            f"{pair['lost']} lost (exact McNemar p = {pair['p_mcnemar']:.3g})"))
    own = report.get("own")
    if own:
        lines.append(f"  on each fold's own training frames: before "
                     f"{accuracy_text(own['before'], own['total'])}, after "
                     f"{accuracy_text(own['after'], own['total'])}; {own['gained']} gained, "
                     f"{own['lost']} lost (exact McNemar p = {own['p_mcnemar']:.3g})")
    if report.get("views_outside"):
        lines.append(f"  warning: {report['views_outside']} of {report['frames']} held-out "
                     f"frame(s) are seen from a camera tilted beyond the range "
                     f"{report['init']} was trained on: their rectangle accuracy says little "
                     "about grasping (docs/model-card.md)")
    if report.get("final"):
        lines.append(f"  final model (all frames): {report['final']}")
    return lines
