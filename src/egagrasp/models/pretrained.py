"""What an architecture knows about the weights its authors published, as timm's model files
carry their pretrained configs: each architecture module registers one
:class:`PublishedWeights` next to its code (``@register(..., published=...)``), and
:mod:`egagrasp.models.state_dicts` reads a plain state dict or a pickled whole model with it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch

__all__ = ["PublishedWeights", "dim"]

#: a state dict's tensors → constructor options they tell
Inference = Callable[[Mapping[str, Any]], dict[str, Any]]


@dataclass(frozen=True)
class PublishedWeights:
    """How to read a published state dict of one registered architecture.

    Attributes:
        display: the architecture's name in messages (``"GR-ConvNet"``).
        first_conv: key of the first convolution's weight, (out, in, k, k): its ``in`` is the
            input channel count (1 depth-only, 3 RGB, 4 RGB-D).
        preprocessing: :class:`~egagrasp.preprocessing.Preprocessing` fields of the authors'
            training (REFERENCE.md §3); ``channels`` is then set from the input channels.
        infer: the options beyond ``in_channels`` that the tensors tell (a width, a layout).
        layouts: option sets whose state-dict key names differ from the default build's
            (GG-CNN2's transposed-conv form), so a file in either layout is recognised.
        from_pickle: the options a pickled whole model's plain attributes tell (GR-ConvNet's
            dropout flag and probability).
    """

    display: str
    first_conv: str
    preprocessing: Mapping[str, Any]
    infer: Inference | None = None
    layouts: tuple[Mapping[str, Any], ...] = ()
    from_pickle: Callable[[Mapping[str, Any]], dict[str, Any]] | None = None


def dim(sd: Mapping[str, Any], key: str, axis: int) -> int | None:
    """Size of ``sd[key]`` along ``axis``; None when there is no such tensor or axis."""
    v = sd.get(key)
    return int(v.shape[axis]) if isinstance(v, torch.Tensor) and v.dim() > axis else None
