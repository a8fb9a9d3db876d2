"""Training: ``train(TrainConfig) -> RunResult`` (also what ``egagrasp train`` and torchrun run).

Protocol (REFERENCE.md §1): the dataset is split k-fold (image-wise or object-wise); fold
``fold`` is the test split, a validation share is carved out of the *training* part, the model
is selected on validation accuracy (rectangle metric, :func:`egagrasp.engine.evaluate.evaluate`)
and the test split is evaluated once, at the end, with the selected weights.  The test split
never influences training or selection.

This module is the loop; the rest of a run lives beside it: the run folder and its
checkpoints (:mod:`~egagrasp.engine.rundir`), the logs (:mod:`~egagrasp.engine.runlog`),
exact resumption (:mod:`~egagrasp.engine.reproducibility`: a run stopped anywhere and
resumed reaches bit-identical weights on CPU, whatever the number of data-loader workers),
the data (:mod:`~egagrasp.engine.datasets`), the optimiser (:mod:`~egagrasp.engine.optim`),
the loss (:mod:`~egagrasp.engine.losses`), selection and test
(:mod:`~egagrasp.engine.validation`), the fine-tuning recipe (:mod:`~egagrasp.engine.recipe`).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from egagrasp.data.base import EXTRA_TARGETS, TARGET_KEYS
from egagrasp.data.guard import SkipLog, SkipUnreadable, collate
from egagrasp.errors import DatasetError
from egagrasp.grasp.metric import FEW_IMAGES, accuracy_text

from .config import ConfigError, TrainConfig
from .datasets import default_workers, open_datasets, split_indices, with_replay
from .distributed import (
    DistContext,
    EpochSampler,
    derive_seed,
    destroy,
    init_from_env,
    resolve_device,
)
from .losses import grasp_loss
from .optim import build_optimizer, build_scheduler, resolve_amp, restore_scheduler
from .recipe import FEW_SHOT_SMALL_FRAMES, build_model, init_config, recipe_lr
from .reproducibility import (
    SeededItems,
    rng_state,
    seed_step,
    set_rng_state,
    use_deterministic,
    use_threads_of,
    worker_init,
)
from .rundir import STATE_FORMAT, STATE_VERSION, RunFolder
from .runlog import LOSS_NAMES, RunLog, sample_image, truncate_jsonl
from .signals import StopRequest
from .validation import SplitScorer

#: re-exported: the names other modules and scripts import from here
__all__ = ["RunResult", "default_workers", "init_config", "resolve_device", "resume_config",
           "split_indices", "train"]


@dataclass
class RunResult:
    """What a training run produced.  Accuracies are fractions in [0, 1]."""

    run_dir: Path
    best_checkpoint: Path
    last_checkpoint: Path
    epochs_completed: int
    best_epoch: int
    best_val_accuracy: float | None
    test_accuracy: float | None
    test: dict[str, Any] | None
    history: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False
    rank: int = 0  # this process's rank in a distributed run (only rank 0 writes files)


def _plain_state_dict(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}


# -- the trainer ---------------------------------------------------------------------------------

class _Trainer:
    def __init__(self, cfg: TrainConfig, ctx: DistContext,
                 on_step: Callable[[int, int], None] | None,
                 datasets: tuple[Dataset, Dataset] | None = None) -> None:
        self.cfg = cfg
        self.datasets = datasets
        self.ctx = ctx
        self.on_step = on_step
        self.device = ctx.device
        self.cuda = self.device.type == "cuda"
        self.folder = RunFolder(cfg.resume or cfg.out)
        self.run_dir = self.folder.path
        self.stop = StopRequest()

    def _stop_workers(self) -> None:
        """Shut the persistent data workers down now: left to the interpreter's exit after an
        exception (the traceback keeps the loaders alive), they kept a crashed run's process
        alive and its run folder locked."""
        for loader in (getattr(self, "loader", None),
                       getattr(getattr(self, "scorer", None), "loader", None)):
            it = getattr(loader, "_iterator", None)
            if it is not None and hasattr(it, "_shutdown_workers"):
                it._shutdown_workers()
                loader._iterator = None

    # setup -----------------------------------------------------------------------------------------
    def _setup(self) -> None:
        cfg, ctx = self.cfg, self.ctx

        if cfg.batch_size % ctx.world_size:
            raise ConfigError(f"batch_size {cfg.batch_size} (global) is not divisible by the "
                              f"{ctx.world_size} processes; use a multiple of {ctx.world_size}")
        self.batch = cfg.batch_size // ctx.world_size
        self.deterministic = (not self.cuda) if cfg.deterministic is None else cfg.deterministic
        self._det_before = torch.are_deterministic_algorithms_enabled()
        use_deterministic(self.deterministic, self.cuda)
        self.amp, self.amp_dtype = resolve_amp(cfg.amp, self.cuda)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.amp == "fp16")
        self.channels_last = self.cuda if cfg.channels_last is None else cfg.channels_last
        self.memory_format = torch.channels_last if self.channels_last else torch.contiguous_format

        # data
        self.prep, self.train_ds, self.eval_ds = open_datasets(cfg, datasets=self.datasets)
        self.train_idx, self.val_idx, self.test_idx = split_indices(cfg, self.train_ds)
        if cfg.lr is None:  # a fine-tune's few-shot rate follows the frames it trains on
            self.cfg = cfg = cfg.replace(lr=recipe_lr(cfg, len(self.train_idx)))
        if cfg.replay is not None:  # simulated frames train with the real ones (not scored)
            self.train_ds, extra = with_replay(cfg, self.train_ds, len(self.train_idx))
            self.train_idx = np.concatenate([np.asarray(self.train_idx, np.int64), extra])
        self.workers = default_workers() if cfg.num_workers is None else cfg.num_workers

        # model (the preprocessing the checkpoints record: ``model.preprocessing``)
        model = build_model(cfg, self.prep)
        if cfg.freeze_encoder_epochs and not model.encoder_parameters():
            raise ConfigError(f"freeze_encoder_epochs: {cfg.model} has no encoder this can "
                              "find (no upsampling layer)")
        if cfg.freeze_encoder_epochs and ctx.enabled:
            raise ConfigError("freeze_encoder_epochs is not supported in distributed runs")
        model.to(self.device, memory_format=self.memory_format)
        if ctx.enabled and cfg.sync_bn and self.cuda:
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        self.model = model
        if ctx.enabled:
            from torch.nn.parallel import DistributedDataParallel as DDP

            self.net = DDP(model, device_ids=[self.device.index] if self.cuda else None)
        else:
            self.net = model
        self.opt = build_optimizer(cfg, model.parameters())
        self.sched = build_scheduler(cfg, self.opt)

        # loaders
        self.sampler = EpochSampler(self.train_idx, seed=cfg.seed, num_replicas=ctx.world_size,
                                    rank=ctx.rank)
        # an item whose files cannot be used is dropped from its batch and counted (the same
        # items every epoch, so resuming stays exact); see egagrasp.data.guard
        self.loader = DataLoader(
            SkipUnreadable(SeededItems(self.train_ds, cfg.seed)), batch_size=self.batch,
            sampler=self.sampler, collate_fn=collate,
            num_workers=self.workers, pin_memory=self.cuda, persistent_workers=self.workers > 0,
            worker_init_fn=worker_init, prefetch_factor=4 if self.workers else None,
            generator=torch.Generator().manual_seed(derive_seed(cfg.seed, "loader")))
        # progress of the run
        self.epoch = 0            # completed epochs
        self.step_in_epoch = 0    # steps of the current epoch already done (resume mid-epoch)
        self.global_step = 0
        self.best = {"epoch": 0, "val_accuracy": None, "val_loss": None}
        self.best_sd: dict[str, torch.Tensor] | None = None
        self.history: list[dict[str, Any]] = []
        self.partial = None       # running sums of an interrupted epoch
        self.skips = SkipLog(list(getattr(self.train_ds, "item_ids", []) or []) or None)
        self.scorer = SplitScorer(
            ctx, self.eval_ds, self.prep, self.skips, val_idx=self.val_idx,
            test_idx=self.test_idx, batch_size=cfg.eval_batch_size or max(1, self.batch),
            top_k=cfg.top_k, loss_weights=cfg.loss_weights, workers=self.workers,
            device=self.device, memory_format=self.memory_format)

    def _restore(self, ts: dict[str, Any]) -> None:
        cfg = self.cfg
        if ts.get("world_size") != self.ctx.world_size and ts.get("step_in_epoch", 0):
            raise ConfigError(
                f"{self.run_dir} stopped mid-epoch with {ts.get('world_size')} process(es); "
                f"resume it with the same number (now {self.ctx.world_size})")
        if not self.cuda:
            use_threads_of(ts.get("num_threads"), announce=self.ctx.is_main)
        self.model.load_state_dict(ts["state_dict"])
        self.opt.load_state_dict(ts["optimizer"])
        restore_scheduler(self.sched, ts.get("scheduler"), cfg)
        if ts.get("scaler"):
            self.scaler.load_state_dict(ts["scaler"])
        self.epoch = int(ts["epoch"])
        self.step_in_epoch = int(ts["step_in_epoch"])
        self.global_step = int(ts["global_step"])
        self.best = dict(ts["best"])
        self.best_sd = ts.get("best_state_dict")
        self.history = list(ts.get("history", []))
        self.partial = ts.get("partial")
        self.skips.load_state(ts.get("skipped_items", []))
        set_rng_state(ts["rng"])

    # checkpoints -------------------------------------------------------------------------------
    def _meta(self, kind: str) -> dict[str, Any]:
        return {"kind": kind, "epoch": self.epoch, "global_step": self.global_step,
                "best_epoch": self.best["epoch"], "val_accuracy": self.best["val_accuracy"],
                "dataset": self.cfg.dataset, "split": self.cfg.split, "fold": self.cfg.fold,
                "folds": self.cfg.folds, "seed": self.cfg.seed, "config": self.cfg.to_dict()}

    def _save_last(self, partial: dict[str, Any] | None = None) -> None:
        from egagrasp.models.checkpoint import checkpoint_dict

        if not self.ctx.is_main:
            return
        ckpt = checkpoint_dict(self.model, self.model.preprocessing, self._meta("last"))
        ckpt["training_state"] = {
            "format": STATE_FORMAT, "format_version": STATE_VERSION,
            "epoch": self.epoch, "step_in_epoch": self.step_in_epoch,
            "global_step": self.global_step, "world_size": self.ctx.world_size,
            # CPU float reductions are split across threads: a resume with another thread
            # count sums in another order and is no longer bit-identical
            "num_threads": torch.get_num_threads(),
            "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict() if self.sched is not None else None,
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
            "best": dict(self.best), "history": self.history, "partial": partial,
            "sampler": {"seed": self.cfg.seed, "epoch": self.epoch,
                        "start": self.step_in_epoch * self.batch},
            "rng": rng_state(),
            "skipped_items": self.skips.to_state(),
        }
        self.folder.save(ckpt, "last.pt")

    def _save_best(self) -> None:
        from egagrasp.models.checkpoint import checkpoint_dict

        if self.ctx.is_main:
            self.folder.save(checkpoint_dict(self.model, self.model.preprocessing,
                                             self._meta("best")), "best.pt")

    # one epoch ----------------------------------------------------------------------------------
    def _train_epoch(self, log: RunLog) -> dict[str, Any] | None:
        """Train one epoch (or its remainder); None when stopped by a signal."""
        from tqdm import tqdm

        cfg, ctx, e = self.cfg, self.ctx, self.epoch
        self.sampler.set_epoch(e, start=self.step_in_epoch * self.batch)
        weights = cfg.loss_weights
        p = self.partial or {}
        sums = torch.tensor(p.get("sums", [0.0] * len(LOSS_NAMES)), dtype=torch.float64,
                            device=self.device)
        images, wait, elapsed = p.get("images", 0), p.get("wait", 0.0), p.get("time", 0.0)
        self.partial = None
        steps = self.step_in_epoch + len(self.loader)
        show = cfg.progress and ctx.is_main
        bar = tqdm(total=steps, initial=self.step_in_epoch, unit="batch", leave=False,
                   desc=f"epoch {e + 1}/{cfg.epochs}", dynamic_ncols=True,
                   disable=None if show else True)  # None: shown on a terminal only
        self.net.train()
        if cfg.freeze_encoder_epochs:
            self.model.freeze_encoder(e < cfg.freeze_encoder_epochs)
        t0 = time.perf_counter() - elapsed
        last_post = 0.0
        it = iter(self.loader)
        while True:
            tw = time.perf_counter()
            try:
                batch = next(it)
            except StopIteration:
                break
            wait += time.perf_counter() - tw
            self.skips.add(batch.pop("skipped"))
            if "x" not in batch:  # every item of this batch was skipped: no step, same position
                self.step_in_epoch += 1
                bar.update(1)
                continue
            step = self.step_in_epoch
            x = batch["x"].to(self.device, non_blocking=True, memory_format=self.memory_format)
            target = {k: batch[k].to(self.device, non_blocking=True) for k in TARGET_KEYS + EXTRA_TARGETS if k in batch}
            # dropout etc. draw from a generator seeded per step: resumable anywhere
            seed_step(cfg.seed, e, step, ctx.rank, self.cuda)
            with torch.autocast(self.device.type, dtype=self.amp_dtype,
                                enabled=self.amp_dtype is not None):
                out = self.net(x)
            loss = grasp_loss(out, target, **weights)
            self.opt.zero_grad(set_to_none=True)
            self.scaler.scale(loss.total).backward()
            if cfg.grad_clip > 0:
                self.scaler.unscale_(self.opt)
                nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
            self.scaler.step(self.opt)
            self.scaler.update()
            n = x.shape[0]
            sums += torch.stack([t.detach().double() for t in loss]) * n
            images += n
            self.step_in_epoch += 1
            self.global_step += 1
            bar.update(1)
            now = time.perf_counter()
            if now - last_post > 0.5:  # reading the sums syncs a GPU: not every step
                last_post = now
                running = sums[0].item() / images
                if not math.isfinite(running):
                    raise FloatingPointError(f"the loss became {running} in epoch {e + 1} "
                                             f"(by step {step + 1}); lower --lr or check the data")
                bar.set_postfix(loss=f"{running:.4f}",
                                img_s=f"{images * ctx.world_size / (now - t0):.1f}")
            if self.on_step is not None:
                self.on_step(e, self.step_in_epoch)
            if ctx.any(self.stop.requested):
                bar.close()
                return {"stopped": True, "sums": sums.cpu().tolist(), "images": images,
                        "wait": wait, "time": time.perf_counter() - t0}
        bar.close()
        train_time = time.perf_counter() - t0
        tot = ctx.all_reduce_sum([*sums.cpu().tolist(), images, wait, train_time])
        k = len(LOSS_NAMES)
        if tot[k] == 0:
            why = "; ".join(r["message"] for r in self.skips.rows()[:3])
            raise DatasetError(f"no training image of epoch {e + 1} could be read ({why})")
        n_all = max(tot[k], 1.0)
        losses = [v / n_all for v in tot[:k]]
        if not math.isfinite(losses[0]):
            raise FloatingPointError(f"the loss became {losses[0]} in epoch {e + 1}; lower "
                                     "--lr or check the data")
        record = {"epoch": e + 1, "global_step": self.global_step}
        for name, v in zip(LOSS_NAMES, losses, strict=True):
            record["loss" if name == "total" else f"loss_{name}"] = v
        train_time = tot[k + 2] / ctx.world_size
        record.update(images=int(tot[k]), train_time_s=train_time,
                      images_per_s=tot[k] / max(train_time, 1e-9),
                      data_wait=tot[k + 1] / max(tot[k + 2], 1e-9))
        return record

    def skipped_counts(self) -> dict[str, int]:
        """Reason → images skipped: by the dataset scan (labels, missing or unreadable files)
        and while loading (unreadable, implausible depth, size mismatch)."""
        scan = getattr(self.train_ds, "skipped", None) or {}
        return dict(sorted((Counter(scan) + self.skips.counts()).items()))

    # the run ------------------------------------------------------------------------------------
    def run(self) -> RunResult:
        cfg, ctx = self.cfg, self.ctx
        threads_before = torch.get_num_threads()
        try:
            resume_state = self.ctx.on_main(lambda: self.folder.prepare(self.cfg))
            self._setup()
            if resume_state is not None:
                self._restore(resume_state)
        except BaseException:
            self.folder.unlock()
            torch.set_num_threads(threads_before)
            raise
        log = RunLog(self.run_dir, ctx.is_main, cfg.tensorboard)
        try:
            return self._run(log, resumed=resume_state is not None)
        finally:
            self.folder.unlock()
            self._stop_workers()
            torch.set_num_threads(threads_before)  # a resume may have matched the old run's
            log.close()
            self.stop.restore()
            torch.use_deterministic_algorithms(self._det_before)

    def _header(self, log: RunLog, resumed: bool) -> None:
        cfg = self.cfg
        if resumed:
            log.info(f"resuming {self.run_dir} after epoch {self.epoch}"
                     + (f", step {self.step_in_epoch}" if self.step_in_epoch else ""))
        n_params = sum(p.numel() for p in self.model.parameters())
        opts = "".join(f" {k}={v}" for k, v in cfg.model_options.items())
        if cfg.init:
            log.info(f"fine-tuning from {cfg.init}"
                     + (f", encoder frozen for the first {cfg.freeze_encoder_epochs} epoch(s)"
                        if cfg.freeze_encoder_epochs else ""))
        if cfg.init and cfg.replay is None and len(self.train_idx) < FEW_SHOT_SMALL_FRAMES:
            log.info(f"hint: {len(self.train_idx)} training frame(s): a fine-tune on fewer "
                     f"than {FEW_SHOT_SMALL_FRAMES} gains far more with simulated frames "
                     "replayed (--replay DIR; docs/training.md)")
        if cfg.replay is not None:
            n_replay = len(self.train_ds) - self.train_ds.n_real
            log.info(f"replaying {n_replay} simulated frame(s) of {cfg.replay} with the "
                     f"{len(self.train_idx) - n_replay} real training frame(s) (their count "
                     "is in the train figure below)")
        log.info(f"model {cfg.model}{opts} ({n_params:,} parameters); "
                 f"{cfg.dataset} at {cfg.root}: {len(self.train_idx)} train / "
                 f"{len(self.val_idx)} val / {len(self.test_idx)} test images "
                 f"({cfg.split}, fold {cfg.fold} of {cfg.folds}); augment "
                 f"{cfg.augment_resolved}; input {cfg.input_size} ({cfg.crop} crop)")
        few = [f"{n} {name}" for name, n in (("train", len(self.train_idx)),
               ("val", len(self.val_idx)), ("test", len(self.test_idx))) if 0 < n < FEW_IMAGES]
        if few:
            log.info(f"warning: only {' / '.join(few)} images (fewer than {FEW_IMAGES}): an "
                     "accuracy on so few images says little; read its 95 % interval")
        log.info(f"device {self.device} x{self.ctx.world_size} process(es), amp {self.amp}, "
                 f"channels_last {self.channels_last}, deterministic {self.deterministic}, "
                 f"{self.workers} data worker(s)/process, batch {cfg.batch_size} "
                 f"({self.batch}/process), {cfg.optimizer} lr {cfg.lr:g}, scheduler "
                 f"{cfg.scheduler}, seed {cfg.seed}; run folder {self.run_dir}")

    def _run(self, log: RunLog, resumed: bool) -> RunResult:
        cfg, ctx = self.cfg, self.ctx
        if ctx.is_main:
            cfg.replace(resume=None, out=str(self.run_dir)).save(self.run_dir / "config.yaml")
            # resumed: a crash between log and checkpoint can leave an epoch too many; fresh: a
            # run that crashed before its first checkpoint can leave lines of its own
            truncate_jsonl(self.run_dir / "metrics.jsonl", self.epoch)
        self._header(log, resumed)
        scan = getattr(self.train_ds, "skipped", None)
        if scan:
            log.info("dataset scan skipped " + ", ".join(f"{k}: {v}" for k, v in
                                                         sorted(scan.items())))
        if resumed and self.epoch >= cfg.epochs:
            path = self.run_dir / "results.json"
            done = self.ctx.on_main(lambda: json.loads(path.read_text()) if path.is_file() else None)
            if done is not None:
                log.info(f"{self.run_dir} has already completed its {self.epoch} epochs")
                return self._result(done)
        has_val = len(self.val_idx) > 0
        if not has_val:
            log.info("no validation split (val_fraction 0 or too few images): the last "
                     "epoch's weights are kept as best.pt")
        sample = int(self.val_idx[0] if has_val else self.train_idx[0])
        self.stop.install()
        while self.epoch < cfg.epochs:
            lr = self.opt.param_groups[0]["lr"]
            t_epoch = time.perf_counter()
            record = self._train_epoch(log)
            if record is None or record.get("stopped"):
                self._save_last(partial=record)
                ctx.barrier()
                log.info(f"{self.stop.name}: stopped at epoch {self.epoch + 1} step {self.step_in_epoch}; "
                         f"saved {self.run_dir / 'last.pt'}; continue with "
                         f"egagrasp train --resume {self.run_dir}")
                return self._result(None, interrupted=True)
            self.epoch += 1
            self.step_in_epoch = 0
            last_epoch = self.epoch == cfg.epochs
            val = {}
            if has_val and (self.epoch % cfg.val_every == 0 or last_epoch):
                val = self.scorer.validate(self.model)
            improved = False
            if not has_val:
                improved = True
            elif val:
                best = self.best["val_accuracy"]
                # strictly better accuracy wins; an equal accuracy wins on a lower val loss
                improved = best is None or val["val_accuracy"] > best or (
                    val["val_accuracy"] == best and val["val_loss"] < self.best["val_loss"])
            if improved:
                self.best = {"epoch": self.epoch, "val_accuracy": val.get("val_accuracy"),
                             "val_loss": val.get("val_loss")}
                self.best_sd = _plain_state_dict(self.model)
                self._save_best()
            record.update({"val_loss": val.get("val_loss"),
                           "val_accuracy": val.get("val_accuracy"),
                           "val_correct": val.get("val_correct"),
                           "val_total": val.get("val_total"),
                           "best_epoch": self.best["epoch"],
                           "best_val_accuracy": self.best["val_accuracy"],
                           "lr": lr, "time_s": time.perf_counter() - t_epoch})
            if self.sched is not None:
                self.sched.step()
            self.history.append(record)
            self._log_epoch(log, record, sample)
            self._save_last()
            ctx.barrier()
            if ctx.any(self.stop.requested) and not last_epoch:
                log.info(f"stopped after epoch {self.epoch}; saved {self.run_dir / 'last.pt'}; "
                         f"continue with egagrasp train --resume {self.run_dir}")
                return self._result(None, interrupted=True)
        self.stop.restore()
        if len(self.test_idx) and self.best_sd is not None:
            self.model.load_state_dict(self.best_sd)
        test = self.scorer.test(self.model)
        results = {"test": test, "best_epoch": self.best["epoch"],
                   "best_val_accuracy": self.best["val_accuracy"], "epochs": self.epoch,
                   "skipped": self.skipped_counts(), "skipped_items": self.skips.rows(),
                   "config": cfg.to_dict()}
        if ctx.is_main:
            self._finish(log, results)
        ctx.barrier()
        return self._result(results)

    def _log_epoch(self, log: RunLog, r: dict[str, Any], sample: int) -> None:
        if not self.ctx.is_main:
            return
        val = ""
        if r["val_accuracy"] is not None:
            val = (f"  val acc {accuracy_text(r['val_correct'], r['val_total'])} loss "
                   f"{r['val_loss']:.4f}  best "
                   f"{100 * (r['best_val_accuracy'] or 0):.1f}% @{r['best_epoch']}")
        log.info(f"epoch {r['epoch']}/{self.cfg.epochs}  loss {r['loss']:.4f} (q "
                 f"{r['loss_quality']:.4f} cos {r['loss_cos']:.4f} sin {r['loss_sin']:.4f} "
                 f"w {r['loss_width']:.4f}){val}  lr {r['lr']:.2e}  {r['images_per_s']:.1f} "
                 f"img/s  data-wait {100 * r['data_wait']:.0f}%  {r['time_s']:.1f} s")
        log.epoch(r)
        if log.tb is not None:
            log.image("sample/depth|q_target|q_pred|width_pred",
                      sample_image(self.model, self.eval_ds, sample, self.prep, self.device),
                      r["epoch"])
            self.model.train()

    def _finish(self, log: RunLog, results: dict[str, Any]) -> None:
        test = results["test"]
        best = self.run_dir / "best.pt"
        if test is not None:
            log.info(f"test (fold {self.cfg.fold}, {test['total']} images, weights of epoch "
                     f"{results['best_epoch']}): accuracy "
                     f"{accuracy_text(test['correct'], test['total'])}, {test['ms_network']:.1f} ms "
                     f"network + {test['ms_postprocess']:.1f} ms post-processing per image")
        if results.get("skipped"):
            listed = ", ".join(f"{k}: {v}" for k, v in results["skipped"].items())
            log.info(f"skipped ({listed}); the files: results.json skipped_items")
        self.folder.write_results(results)
        log.info(f"done: {best} (selected epoch {results['best_epoch']})")

    def _result(self, results: dict[str, Any] | None, interrupted: bool = False) -> RunResult:
        test = (results or {}).get("test")
        return RunResult(
            run_dir=self.run_dir, best_checkpoint=self.run_dir / "best.pt",
            last_checkpoint=self.run_dir / "last.pt", epochs_completed=self.epoch,
            best_epoch=self.best["epoch"], best_val_accuracy=self.best["val_accuracy"],
            test_accuracy=test["accuracy"] if test else None, test=test,
            history=list(self.history), interrupted=interrupted, rank=self.ctx.rank)


def train(config: TrainConfig, *, dataset: Dataset | None = None,
          eval_dataset: Dataset | None = None,
          on_step: Callable[[int, int], None] | None = None) -> RunResult:
    """Train ``config.model`` as ``config`` says; returns where the results are.

    ``dataset`` replaces the one ``config`` names (``open_dataset(config.dataset, config.root)``)
    with any :class:`~egagrasp.data.base.GraspDataset` whose items match ``input_size``;
    ``eval_dataset`` (default: ``dataset``) is its un-augmented twin for validation and test.
    The split into train/val/test follows ``config`` either way.

    With ``config.init`` (a fine-tune) the model, its options and preprocessing come from
    that checkpoint and the options left unset take the few-shot recipe
    (:func:`~egagrasp.engine.recipe.init_config`; an unset ``lr`` follows the number of
    training frames, :func:`~egagrasp.engine.recipe.few_shot_lr`) — what ``egagrasp train
    --init`` trains.

    Under torchrun (``WORLD_SIZE`` > 1) this process joins the process group and trains its
    shard (see :mod:`egagrasp.engine.distributed`).  ``on_step(epoch, step)`` is called after
    every optimizer step (0-based epoch, 1-based step within it), e.g. for tests.

    Raises :class:`~egagrasp.engine.config.ConfigError` for invalid options and
    ``DatasetError`` for a missing dataset, before any training starts.
    """
    if config.init is not None and config.resume is None:
        config = init_config(config)
    device_type = resolve_device(config.device)
    ctx = init_from_env(device_type)
    datasets = None if dataset is None else (dataset, eval_dataset or dataset)
    result = _Trainer(config, ctx, on_step, datasets).run()
    destroy(ctx)
    return result


def resume_config(run_dir: str | os.PathLike, **overrides: Any) -> TrainConfig:
    """The config of the run in ``run_dir``, set to resume it (``overrides``, e.g. ``epochs``,
    may change only :data:`~egagrasp.engine.config.RESUME_MAY_CHANGE` options)."""
    path = Path(run_dir) / "config.yaml"
    return TrainConfig.from_file(path, **{**overrides, "resume": os.fspath(run_dir)})
