"""Model selection and the final test of a training run, sharded over its processes: each
process scores its share of the images and the sums are all-reduced, so every process knows
the score and takes the same selection decision."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Subset

from egagrasp.data.base import EXTRA_TARGETS, TARGET_KEYS
from egagrasp.data.guard import SkipLog, SkipUnreadable, collate
from egagrasp.errors import DatasetError
from egagrasp.preprocessing import Preprocessing

from .distributed import DistContext
from .losses import grasp_loss
from .reproducibility import worker_init


class SplitScorer:
    """Validation (loss + rectangle-metric accuracy) and test of one run on ``dataset``
    (the un-augmented twin of the training set); images found unusable are recorded in
    ``skips`` (shared with the training loop) and left out."""

    def __init__(self, ctx: DistContext, dataset: Any, prep: Preprocessing, skips: SkipLog,
                 *, val_idx: np.ndarray, test_idx: np.ndarray, batch_size: int, top_k: int,
                 loss_weights: dict[str, float], workers: int, device: torch.device,
                 memory_format: torch.memory_format) -> None:
        self.ctx, self.dataset, self.prep, self.skips = ctx, dataset, prep, skips
        self.test_idx = test_idx
        self.val_shard = val_idx[ctx.rank::ctx.world_size]
        self.test_shard = test_idx[ctx.rank::ctx.world_size]
        self.batch_size, self.top_k, self.loss_weights = batch_size, top_k, loss_weights
        self.device, self.memory_format = device, memory_format
        self.loader = None
        if len(self.val_shard):
            self.loader = DataLoader(
                Subset(SkipUnreadable(dataset), self.val_shard.tolist()),
                batch_size=batch_size, collate_fn=collate,
                num_workers=min(workers, 2), pin_memory=device.type == "cuda",
                persistent_workers=workers > 0, worker_init_fn=worker_init)

    def validate(self, module: nn.Module) -> dict[str, Any]:
        """Sharded validation: loss and rectangle-metric accuracy, summed over processes."""
        ctx = self.ctx
        ctx.broadcast_buffers(module)
        module.eval()
        loss_sum, n, correct, total = 0.0, 0, 0, 0
        with torch.inference_mode():
            if self.loader is not None:
                for batch in self.loader:
                    self.skips.add(batch.pop("skipped"))
                    if "x" not in batch:
                        continue
                    x = batch["x"].to(self.device, memory_format=self.memory_format)
                    target = {k: batch[k].to(self.device) for k in TARGET_KEYS + EXTRA_TARGETS
                              if k in batch}
                    out = module(x)
                    loss_sum += grasp_loss(out, target, **self.loss_weights).total.item() \
                        * x.shape[0]
                    n += x.shape[0]
        if len(self.val_shard):
            correct, total, _ = self._evaluate(module, self.val_shard, optimize=False)
        module.train()
        loss_sum, n, correct, total = ctx.all_reduce_sum([loss_sum, n, correct, total])
        return {"val_loss": loss_sum / max(n, 1), "val_accuracy": correct / max(total, 1),
                "val_correct": int(correct), "val_total": int(total)}

    def test(self, module: nn.Module) -> dict[str, Any] | None:
        """Evaluate ``module`` (the selected weights) once on the test split (sharded)."""
        if not len(self.test_idx):
            return None
        correct = total = 0
        ms = [0.0, 0.0]
        if len(self.test_shard):
            correct, total, res = self._evaluate(module, self.test_shard)
            if res is not None:
                ms = [res.ms_network * total, res.ms_postprocess * total]
        correct, total, t_net, t_post = self.ctx.all_reduce_sum([correct, total, *ms])
        return {"accuracy": correct / max(total, 1), "correct": int(correct),
                "total": int(total), "ms_network": t_net / max(total, 1),
                "ms_postprocess": t_post / max(total, 1), "top_k": self.top_k,
                "images": self.test_idx.tolist()}

    def _evaluate(self, module: nn.Module, shard: np.ndarray, optimize: bool = True
                  ) -> tuple[int, int, Any]:
        """(correct, total, EvalResult | None) on ``shard`` without the images already known
        to be unusable; images evaluate skips are counted too (none usable: 0 of 0)."""
        from .evaluate import evaluate

        shard = np.asarray([i for i in shard if int(i) not in self.skips.items], dtype=np.int64)
        if not len(shard):
            return 0, 0, None
        try:
            res = evaluate(module, self.dataset, shard, preprocessing=self.prep,
                           top_k=self.top_k, batch_size=self.batch_size,
                           device=self.device, optimize=optimize)
        except DatasetError:
            if not all(int(i) in self.skips.items for i in shard):
                raise
            return 0, 0, None
        self.skips.merge(res.skipped_items)
        return res.correct, res.total, res
