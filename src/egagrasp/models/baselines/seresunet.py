"""SE-ResUNet (Yu et al., RA-L 2022), layer for layer as ``SEResUNet`` in BIT-robot-group/SE-ResUNet
``inference/models/senetgrasp.py`` (+ ``senet/se_resnet.py``).

Parameter names follow the reference, so its state dicts load with ``strict=True``: conv1…conv3 /
bn1…bn3 (GR-ConvNet stem), seres1…seres4 (``SEBottleneck``: conv1 1×1, conv2 3×3, conv3 1×1,
each with BN, then ``se.fc.0`` / ``se.fc.2``), max_pool1/2 (``maxpool_conv.1.double_conv.*``),
up1…up4 (``conv.double_conv.*``), conv6, and 3×3 heads.  The repository ships ``se_module.py``
only as ``.pyc``; ``se_resnet.py`` is the senet.pytorch one, whose ``SELayer`` is
``fc = [Linear(C, C/16, bias=False), ReLU, Linear(C/16, C, bias=False), Sigmoid]``; with that
layout the total is 16,404,260 parameters (≈ 16.4 M, as reported).

Two quirks of the reference are kept on purpose, since they define the published model:
``seres2`` and ``seres3`` are applied twice (encoder and decoder share their weights), and
``conv6`` is built (its 82,976 parameters are in the count and in the state dict) but never used.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..base import GraspMaps, GraspNet
from ..layers import SE
from ..pretrained import PublishedWeights
from ..registry import register
from ._heads import add_reference_heads, apply_reference_heads
from .grconvnet import REFERENCE_PREPROCESSING

__all__ = ["SEResUNet", "SEBottleneck"]


class SEBottleneck(nn.Module):
    """1×1 → 3×3 → 1×1 convs (no bias, BN each, ReLU after the first two), SE, + input, ReLU."""

    def __init__(self, channels: int, reduction: int = 16):
        super().__init__()
        c = channels
        self.conv1 = nn.Conv2d(c, c, kernel_size=1, bias=False)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, c, kernel_size=3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c)
        self.conv3 = nn.Conv2d(c, c, kernel_size=1, bias=False)
        self.bn3 = nn.BatchNorm2d(c)
        self.relu = nn.ReLU(inplace=True)
        self.se = SE(c, reduction)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        y = self.se(self.bn3(self.conv3(y)))
        return self.relu(y + x)


class _DoubleConv(nn.Module):
    """(conv 3×3 with bias → BN → ReLU) × 2, stored as ``double_conv`` like the reference."""

    def __init__(self, in_channels: int, out_channels: int, mid_channels: int | None = None):
        super().__init__()
        mid = mid_channels or out_channels
        self.double_conv = nn.Sequential(
            nn.Conv2d(in_channels, mid, kernel_size=3, padding=1),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, out_channels, kernel_size=3, padding=1),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.double_conv(x)


class _Down(nn.Module):
    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.maxpool_conv = nn.Sequential(nn.MaxPool2d(2), _DoubleConv(in_channels, out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.maxpool_conv(x)


class _Up(nn.Module):
    """Upsamples BOTH inputs ×2 (bilinear, align_corners=True), concatenates [skip, deep] and
    applies a double conv with ``in_channels // 2`` middle channels."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.up = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True)
        self.conv = _DoubleConv(in_channels, out_channels, in_channels // 2)

    def forward(self, deep: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.conv(torch.cat([self.up(skip), self.up(deep)], dim=1))


class SEResUNet(GraspNet):
    """SE-ResUNet: GR-ConvNet stem, SE bottlenecks around two U-Net downs, four ups, 3×3 heads.

    Shapes for 224²: stem → 112²×64 (x0) → 56²×128 (x1); seres2; down → 28²×256 (x2); seres3;
    down → 14²×512 (x3); seres4; up1 → 28²×256; seres3; up2 → 56²×128; seres2; up3 → 112²×64;
    seres1; up4 → 224²×32; heads.  H and W must be multiples of 16.
    """

    size_multiple = 16
    min_size = 32

    def __init__(self, in_channels: int = 4, dropout: bool = True, prob: float = 0.1):
        super().__init__()
        self.in_channels = in_channels
        c = 32  # the reference hard-codes 64…512 below, so channel_size is fixed at 32
        self.conv1 = nn.Conv2d(in_channels, c, kernel_size=9, stride=1, padding=4)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, 2 * c, kernel_size=4, stride=2, padding=1)
        self.bn2 = nn.BatchNorm2d(2 * c)
        self.conv3 = nn.Conv2d(2 * c, 4 * c, kernel_size=4, stride=2, padding=1)
        self.bn3 = nn.BatchNorm2d(4 * c)
        self.seres1 = SEBottleneck(64)
        self.seres2 = SEBottleneck(128)
        self.seres3 = SEBottleneck(256)
        self.seres4 = SEBottleneck(512)
        self.max_pool1 = _Down(128, 256)
        self.max_pool2 = _Down(256, 512)
        self.up1 = _Up(1024, 256)
        self.up2 = _Up(512, 128)
        self.up3 = _Up(256, 64)
        self.up4 = _Up(128, 32)
        self.conv6 = nn.ConvTranspose2d(c, c, kernel_size=9, stride=1, padding=4)  # unused
        add_reference_heads(self, c, kernel_size=3, padding=1, dropout=dropout,
                            prob=prob)
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.xavier_uniform_(m.weight, gain=1)

    def _forward(self, x: torch.Tensor) -> GraspMaps:
        x0 = F.relu(self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x))))))  # H/2 × 64
        x1 = F.relu(self.bn3(self.conv3(x0)))                               # H/4 × 128
        x2 = self.max_pool1(self.seres2(x1))                                # H/8 × 256
        x3 = self.max_pool2(self.seres3(x2))                                # H/16 × 512
        d = self.up1(self.seres4(x3), x3)                                   # H/8 × 256
        d = self.up2(self.seres3(d), x2)                                    # H/4 × 128
        d = self.up3(self.seres2(d), x1)                                    # H/2 × 64
        d = self.up4(self.seres1(d), x0)                                    # H × 32
        return apply_reference_heads(self, d)


# the reference trains with GR-ConvNet's data pipeline; its width is fixed, nothing to infer
@register("se-resunet", published=PublishedWeights("SE-ResUNet", "conv1.weight",
                                                   REFERENCE_PREPROCESSING))
def se_resunet(in_channels: int = 4, dropout: bool = True, prob: float = 0.1) -> SEResUNet:
    """SE-ResUNet (Yu et al. 2022), BIT-robot-group/SE-ResUNet layout."""
    return SEResUNet(in_channels, dropout, prob)
