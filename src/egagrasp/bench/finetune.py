"""How long a few-shot fine-tune takes: ``train --init`` on N frames with the few-shot defaults.

The first N labelled frames of a folder dataset (their whole folders, sorted) are copied into
a temporary folder and fine-tuned from the given weights exactly as ``egagrasp train --init
W --folds 1`` would (:data:`egagrasp.engine.finetune.FEW_SHOT_DEFAULTS`); the figures are
the wall time of the whole run (dataset scan and top-down views included) and per epoch.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from egagrasp.errors import DatasetError


def _copy_frames(root: Path, n: int, dest: Path) -> int:
    labels = sorted(root.rglob("*_grasps.txt"))
    if len(labels) < n:
        raise DatasetError(f"{root} has {len(labels)} labelled frame(s); the benchmark needs "
                           f"{n}")
    for label in labels[:n]:
        prefix = label.name[: -len("_grasps.txt")]
        out = dest / label.parent.relative_to(root)
        out.mkdir(parents=True, exist_ok=True)
        for f in label.parent.iterdir():
            if f.is_file() and (f.name.startswith(prefix + "_") or f.name == "camera.json"):
                shutil.copy2(f, out / f.name)
    return n


def bench_finetune(root: str | Path, frames: int = 30, weights: str = "ggcnn2-dr",
                   epochs: int | None = None, dataset_options: dict | None = None
                   ) -> tuple[dict[str, Any], str]:
    from egagrasp.bench.report import describe_machine
    from egagrasp.engine.config import TrainConfig
    from egagrasp.engine.finetune import FEW_SHOT_DEFAULTS, few_shot_config
    from egagrasp.engine.train import train

    root = Path(root)
    given = {"epochs"} if epochs else set()
    with tempfile.TemporaryDirectory(prefix="egagrasp-bench-ft-") as tmp:
        data = Path(tmp) / "frames"
        _copy_frames(root, int(frames), data)
        cfg = TrainConfig(dataset="folder", root=str(data), init=weights, folds=1,
                          dataset_options=dict(dataset_options or {}),
                          out=str(Path(tmp) / "run"), progress=False, tensorboard=False,
                          cache_dir=str(Path(tmp) / "cache"), epochs=epochs or 1)
        cfg = few_shot_config(cfg, given)
        t0 = time.perf_counter()
        res = train(cfg)
        wall = time.perf_counter() - t0
        history = [r for r in res.history if r.get("train_time_s")]
    per_epoch = sum(r["train_time_s"] for r in history) / max(len(history), 1)
    row = {"frames": int(frames), "weights": weights, "epochs": cfg.epochs,
           "wall_s": wall, "train_s_per_epoch": per_epoch,
           "images_per_epoch": [int(r["images"]) for r in history],
           "images_per_s": sum(r["images"] for r in history) / max(
               sum(r["train_time_s"] for r in history), 1e-9),
           "defaults": FEW_SHOT_DEFAULTS}
    md = "\n".join([
        "## Few-shot fine-tune time (`egagrasp bench finetune`)",
        "",
        f"Machine: {describe_machine()}",
        "",
        f"`train --init {weights}` with the few-shot defaults on {frames} frames of "
        f"`{root}` ({cfg.epochs} epochs, batch {cfg.batch_size}, encoder frozen for "
        f"{cfg.freeze_encoder_epochs}):",
        "",
        "| frames | epochs | wall (s) | train s/epoch | images/s |",
        "|---:|---:|---:|---:|---:|",
        f"| {frames} | {cfg.epochs} | {wall:.0f} | {per_epoch:.2f} | {row['images_per_s']:.1f} |",
    ])
    return row, md
