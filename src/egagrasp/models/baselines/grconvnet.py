"""GR-ConvNet (Kumra et al.), layer for layer as ``GenerativeResnet`` in skumra/robotic-grasping
``inference/models/grconvnet3.py``.

Same parameter names (conv1…conv6, bn1…bn5, res1…res5.{conv1,bn1,conv2,bn2}, pos/cos/sin/width
``_output``), kernel sizes, strides, paddings and output paddings, so the authors' state dicts
load with ``strict=True``.  1,900,900 parameters at 4 input channels / ``channels=32``;
479,156 at ``channels=16``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..base import GraspMaps, GraspNet
from ..pretrained import PublishedWeights, dim
from ..registry import register
from ._heads import add_reference_heads, apply_reference_heads

__all__ = ["GRConvNet", "ResidualBlock", "REFERENCE_PREPROCESSING"]

#: the GR-ConvNet code's data pipeline (REFERENCE.md §3), which SE-ResUNet's code shares:
#: widths normalised by output_size / 2, depth - mean clipped to ±1, rgb/255 - mean, depth
#: first, crops centred on the ground truth
REFERENCE_PREPROCESSING = {"input_size": 224, "crop": "gt", "channels": "drgb",
                           "width_scale": 224 / 2}


class ResidualBlock(nn.Module):
    """conv3×3 → BN → ReLU → conv3×3 → BN, plus the input (no ReLU after the add)."""

    def __init__(self, channels: int, kernel_size: int = 3):
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, kernel_size, padding=1)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, kernel_size, padding=1)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        return x + self.bn2(self.conv2(y))


class GRConvNet(GraspNet):
    """GR-ConvNet3: 9×9 conv, two 4×4/stride-2 convs, five residual blocks, two 4×4/stride-2
    transposed convs, a 9×9 transposed conv and four 2×2 heads (with optional dropout).

    The size arithmetic: H → H/2 → H/4 → H/2+1 → H+1 → H+1, and the unpadded 2×2 heads bring it
    back to H; so H and W must be multiples of 4.
    """

    size_multiple = 4
    min_size = 8

    def __init__(self, in_channels: int = 4, channels: int = 32, dropout: bool = True,
                 prob: float = 0.1):
        super().__init__()
        self.in_channels = in_channels
        c = channels
        self.conv1 = nn.Conv2d(in_channels, c, kernel_size=9, stride=1, padding=4)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, 2 * c, kernel_size=4, stride=2, padding=1)
        self.bn2 = nn.BatchNorm2d(2 * c)
        self.conv3 = nn.Conv2d(2 * c, 4 * c, kernel_size=4, stride=2, padding=1)
        self.bn3 = nn.BatchNorm2d(4 * c)
        for i in range(1, 6):
            setattr(self, f"res{i}", ResidualBlock(4 * c))
        self.conv4 = nn.ConvTranspose2d(4 * c, 2 * c, kernel_size=4, stride=2, padding=1,
                                        output_padding=1)
        self.bn4 = nn.BatchNorm2d(2 * c)
        self.conv5 = nn.ConvTranspose2d(2 * c, c, kernel_size=4, stride=2, padding=2,
                                        output_padding=1)
        self.bn5 = nn.BatchNorm2d(c)
        self.conv6 = nn.ConvTranspose2d(c, c, kernel_size=9, stride=1, padding=4)
        add_reference_heads(self, c, kernel_size=2, padding=0, dropout=dropout,
                            prob=prob)
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight, gain=1)

    def _forward(self, x: torch.Tensor) -> GraspMaps:
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        for i in range(1, 6):
            x = getattr(self, f"res{i}")(x)
        x = F.relu(self.bn4(self.conv4(x)))
        x = F.relu(self.bn5(self.conv5(x)))
        x = self.conv6(x)  # no BN / ReLU here in the reference
        return apply_reference_heads(self, x)


def _infer_options(sd) -> dict:
    """The width ``channels`` is the first conv's output count."""
    channels = dim(sd, "conv1.weight", 0)
    return {"channels": channels} if channels else {}


def _options_from_pickle(attributes) -> dict:
    """``GenerativeResnet`` keeps its dropout flag and (in its Dropout layers) probability."""
    out = {}
    if isinstance(attributes.get("dropout"), bool):
        out["dropout"] = attributes["dropout"]
    if isinstance(attributes.get("dropout_p"), float):
        out["prob"] = attributes["dropout_p"]
    return out


@register("grconvnet", published=PublishedWeights(
    "GR-ConvNet", "conv1.weight", REFERENCE_PREPROCESSING, infer=_infer_options,
    from_pickle=_options_from_pickle))
def grconvnet(in_channels: int = 4, channels: int = 32, dropout: bool = True,
              prob: float = 0.1) -> GRConvNet:
    """GR-ConvNet3 (Kumra et al. 2020), skumra/robotic-grasping layout."""
    return GRConvNet(in_channels, channels, dropout, prob)
