"""The optimiser, the learning-rate schedule and mixed precision a :class:`TrainConfig` asks for."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch

from .config import ConfigError, TrainConfig


def build_optimizer(cfg: TrainConfig, params: Iterable[torch.nn.Parameter]
                    ) -> torch.optim.Optimizer:
    """Adam or AdamW at ``cfg.lr`` with ``cfg.weight_decay``."""
    opt_cls = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
    return opt_cls(params, lr=cfg.lr, weight_decay=cfg.weight_decay)


def build_scheduler(cfg: TrainConfig, opt: torch.optim.Optimizer) -> Any | None:
    """The per-epoch schedule: cosine to ``min_lr`` over ``epochs``, step ×``step_gamma``
    every ``step_size`` epochs, or None."""
    if cfg.scheduler == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs,
                                                          eta_min=cfg.min_lr)
    if cfg.scheduler == "step":
        return torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.step_size,
                                               gamma=cfg.step_gamma)
    return None


def restore_scheduler(sched: Any | None, state: dict[str, Any] | None, cfg: TrainConfig) -> None:
    """Load a saved schedule; a cosine one is stretched to ``cfg.epochs`` (a resumed run may
    have been extended)."""
    if sched is None or state is None:
        return
    sched.load_state_dict(state)
    if cfg.scheduler == "cosine":
        sched.T_max = cfg.epochs


def cpu_bf16_native() -> bool:
    """Whether this CPU computes bfloat16 natively (AVX512-BF16 or AMX): where bf16 autocast
    is a speed-up (2.5× an EGA-Net-S training step on an AMD EPYC with AVX512-BF16,
    docs/benchmarks.md) and not an emulation."""
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(torch.cpu, c, lambda: False)()) for c in checks)


def resolve_amp(amp: str, cuda: bool) -> tuple[str, torch.dtype | None]:
    """(``none`` | ``bf16`` | ``fp16``, the autocast dtype or None) for the option ``amp``:
    ``auto`` = bf16 on a CUDA device that supports it, else none; fp16 needs CUDA."""
    if amp == "auto":
        amp = "bf16" if cuda and torch.cuda.is_bf16_supported() else "none"
    if amp == "fp16" and not cuda:
        raise ConfigError("amp fp16 needs CUDA; on CPU use amp none or bf16")
    return amp, {"bf16": torch.bfloat16, "fp16": torch.float16}.get(amp)
