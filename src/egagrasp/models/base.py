"""The contract every grasp network honours: B×C×H×W in, four B×1×H×W maps out."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn


class GraspMaps(NamedTuple):
    """The four pixel-wise outputs; ``q, c, s, w = model(x)`` unpacks them.

    quality: grasp quality (logit-free, trained towards [0, 1]); cos/sin: cos 2θ and sin 2θ;
    width: gripper opening divided by the preprocessing's ``width_scale``.
    """

    quality: torch.Tensor
    cos: torch.Tensor
    sin: torch.Tensor
    width: torch.Tensor


class GraspNet(nn.Module):
    """Base class: input checks and the ``predict`` convenience.

    Subclasses set ``in_channels``, ``size_multiple`` (H and W must be multiples of it) and
    ``min_size``, and implement ``_forward(x) -> GraspMaps``.
    """

    in_channels: int = 4
    size_multiple: int = 1
    min_size: int = 1

    def check_input(self, x: torch.Tensor) -> None:
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"{type(self).__name__} expects a torch.Tensor, got {type(x).__name__}")
        if x.dim() != 4:
            raise ValueError(
                f"{type(self).__name__} expects a B×C×H×W tensor, got shape {tuple(x.shape)}"
            )
        _, c, h, w = x.shape
        if c != self.in_channels:
            raise ValueError(
                f"{type(self).__name__} was built for {self.in_channels} input channels, "
                f"got {c} (shape {tuple(x.shape)}); build it with in_channels={c} or fix the input"
            )
        m = self.size_multiple
        if h % m or w % m or h < self.min_size or w < self.min_size:
            raise ValueError(
                f"{type(self).__name__} cannot take an input of {h}×{w}: height and width must be "
                f"multiples of {m} and at least {self.min_size} (e.g. 224×224)"
            )

    def forward(self, x: torch.Tensor) -> GraspMaps:
        if not (torch.jit.is_tracing() or torch.compiler.is_compiling()):
            self.check_input(x)
        return self._forward(x)

    def _forward(self, x: torch.Tensor) -> GraspMaps:  # pragma: no cover - abstract
        raise NotImplementedError

    def encoder_parameters(self) -> list[nn.Parameter]:
        """The encoder's parameters: every layer registered before the network's first
        upsampling layer (``nn.Upsample``, a transposed convolution, or a module named
        ``up*``/``decoder*``); empty when there is none (never the whole network)."""
        params: list[nn.Parameter] = []
        for name, m in self.named_modules():
            if not name:
                continue
            leaf = name.rsplit(".", 1)[-1]
            if isinstance(m, (nn.Upsample, nn.ConvTranspose2d)) or leaf.startswith(
                    ("up", "decoder")):
                return params
            if not list(m.children()):
                params += list(m.parameters(recurse=False))
        return []

    def freeze_encoder(self, frozen: bool = True) -> None:
        """Keep the :meth:`encoder_parameters` fixed (``frozen``) or train them again."""
        for p in self.encoder_parameters():
            p.requires_grad_(not frozen)

    @torch.inference_mode()
    def predict(self, x: torch.Tensor) -> GraspMaps:
        """Eval-mode, no-grad forward; restores the previous train/eval mode."""
        was_training = self.training
        self.eval()
        try:
            return self(x)
        finally:
            self.train(was_training)
