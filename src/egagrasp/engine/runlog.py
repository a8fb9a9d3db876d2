"""The logs of a run folder: ``log.txt``, ``metrics.jsonl`` and TensorBoard events."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from egagrasp.preprocessing import Preprocessing

from .losses import GraspLoss

LOSS_NAMES = GraspLoss._fields  # total, quality, cos, sin, width


class RunLog:
    """log.txt + metrics.jsonl (+ TensorBoard when importable); silent on ranks other than 0."""

    def __init__(self, run_dir: Path, enabled: bool, tensorboard: bool) -> None:
        self.enabled = enabled
        self.run_dir = run_dir
        self.tb = None
        if not enabled:
            return
        self.text = open(run_dir / "log.txt", "a", buffering=1)  # noqa: SIM115 - closed in close()
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(log_dir=str(run_dir / "tb"))
            except ImportError:
                self.info("tensorboard is not installed: no TensorBoard logs (pip install "
                          "'egagrasp[tensorboard]'); log.txt and metrics.jsonl are written as usual")

    def info(self, msg: str, echo: bool = True) -> None:
        if not self.enabled:
            return
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        self.text.write(f"{stamp}  {msg}\n")
        if echo:
            print(msg, file=sys.stderr, flush=True)

    def epoch(self, record: dict[str, Any]) -> None:
        if not self.enabled:
            return
        with open(self.run_dir / "metrics.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.tb is not None:
            e = record["epoch"]
            for name in LOSS_NAMES:
                key = "loss" if name == "total" else f"loss_{name}"
                self.tb.add_scalar(f"train/{key}", record[key], e)
            for key in ("val_loss", "val_accuracy"):
                if record.get(key) is not None:
                    self.tb.add_scalar(f"val/{key.removeprefix('val_')}", record[key], e)
            self.tb.add_scalar("lr", record["lr"], e)
            self.tb.add_scalar("speed/images_per_s", record["images_per_s"], e)
            self.tb.add_scalar("speed/data_wait", record["data_wait"], e)
            self.tb.flush()

    def image(self, tag: str, image: np.ndarray, epoch: int) -> None:
        if self.tb is not None:
            self.tb.add_image(tag, image, epoch, dataformats="CHW")

    def close(self) -> None:
        if not self.enabled:
            return
        if self.tb is not None:
            self.tb.close()
        self.text.close()


def truncate_jsonl(path: Path, epochs: int) -> list[dict[str, Any]]:
    """Keep the records of the first ``epochs`` epochs (a crash can leave one more)."""
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:  # a line torn by a crash mid-write
            continue
    records = [r for r in records if r.get("epoch", 0) <= epochs]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in records))
    os.replace(tmp, path)
    return records


def sample_image(module: nn.Module, dataset, index: int, prep: Preprocessing,
                 device: torch.device) -> np.ndarray:
    """1×H×4W image: input depth | target quality | predicted quality | predicted width."""
    item = dataset[index]
    x = item["x"][None].to(device)
    with torch.inference_mode():
        out = module(x)
    ch = prep.channels.index("d") if "d" in prep.channels else 0
    depth = item["x"][ch].float()
    depth = (depth - depth.min()) / (depth.max() - depth.min() + 1e-9)
    panels = [depth, item["quality"][0].float(), out.quality[0, 0].float().cpu().clamp(0, 1),
              out.width[0, 0].float().cpu().clamp(0, 1)]
    return torch.cat(panels, dim=1)[None].numpy()
