"""EGA-Net (Efficient Grasp Aware Network) and its ablations, as one configurable class.

Every design choice, with the sentence of the paper it comes from (or why it was chosen where
the paper is silent), is in ``docs/architecture.md``.  Shapes below are for a 224×224 input and
``base_channels=32`` (C):

=========  ===================================================  ==========
stage      layers                                               output
=========  ===================================================  ==========
stem       conv 9×9 → BN → ReLU                                 224²×C
down1      maxpool 2 → double conv 3×3                           112²×2C  (x1)
down2      maxpool 2 → double conv 3×3                           56²×4C
block2     ECA-ResNet                                            56²×4C
down3      maxpool 2 → double conv 3×3                           28²×8C   (x2)
block3     ECA-ResNet                                            28²×8C
down4      maxpool 2 → double conv 3×3                           14²×16C  (x3)
block4     ECA-ResNet                                            14²×16C  (x4)
up1        upsample(x3 ⊕ x4) → double conv                       28²×8C
up2        upsample → ⊕ block2 output (56²) → double conv        56²×4C
up3        upsample → ⊕ x1 (112²) → double conv                  112²×2C
up4        upsample → ⊕ stem output (224²) → double conv         224²×C
heads      dropout → conv 1×1, four times (q, cos 2θ, sin 2θ, w)  224²×1 each
=========  ===================================================  ==========
"""

from __future__ import annotations

import torch
from torch import nn

from .base import GraspMaps, GraspNet
from .baselines.grconvnet import REFERENCE_PREPROCESSING as GRCONVNET_PREPROCESSING
from .layers import AttentionResBlock, ConvBNReLU, Down, Up
from .pretrained import PublishedWeights, dim
from .registry import register

__all__ = ["EGANet", "HEADS"]

#: Output heads, in :class:`GraspMaps` order.
HEADS = ("quality", "cos", "sin", "width")


class EGANet(GraspNet):
    """EGA-Net: a U-Net whose three deepest encoder stages end in an ECA-ResNet module.

    Args:
        in_channels: input channels (4 = depth + RGB).
        base_channels: width C of the first stage; stages have C, 2C, 4C, 8C, 16C channels.
        attention: ``"eca"`` (EGA-Net), ``"se"`` (SE-U-Net) or ``None`` (U-Net) inside the
            attention-residual blocks.
        residual: add the block input to its output (paper eq. 8); ``False`` for the ablations.
        eca_kernel: fixed ECA kernel size; ``None`` = ECA-Net's adaptive size (3 for 64 channels,
            5 for 128…1024).
        se_reduction: SE reduction ratio r (only for ``attention="se"``).
        upsample: ``"bilinear"`` (align_corners=False), ``"nearest"`` or ``"transpose"``
            (learned 2×2 stride-2 transposed conv).
        dropout: drop probability of the dropout in front of each output head (0 disables).
        stem_kernel: kernel size of the first convolution.
    """

    size_multiple = 16  # four 2×2 max-pools
    min_size = 32

    def __init__(self, in_channels: int = 4, base_channels: int = 32,
                 attention: str | None = "eca", residual: bool = True,
                 eca_kernel: int | None = None, se_reduction: int = 16,
                 upsample: str = "bilinear", dropout: float = 0.1, stem_kernel: int = 9):
        super().__init__()
        if base_channels < 1:
            raise ValueError(f"base_channels must be ≥ 1, got {base_channels}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be a probability in [0, 1), got {dropout}")
        if isinstance(attention, str):
            attention = None if attention.lower() in ("", "none") else attention.lower()
        if attention not in (None, "eca", "se"):
            raise ValueError(f"unknown attention {attention!r}; choose one of None, 'eca', 'se'")
        self.in_channels = in_channels
        self.base_channels = base_channels
        self.attention = attention
        self.residual = residual
        c = base_channels
        if attention == "eca":
            att_kw = {"kernel_size": eca_kernel}
        elif attention == "se":
            att_kw = {"reduction": se_reduction}
        else:
            att_kw = {}

        def block(ch: int) -> AttentionResBlock:
            return AttentionResBlock(ch, attention=attention, residual=residual, **att_kw)

        # feature extraction
        self.stem = ConvBNReLU(in_channels, c, kernel_size=stem_kernel)
        self.down1 = Down(c, 2 * c)
        self.down2 = Down(2 * c, 4 * c)
        self.block2 = block(4 * c)
        self.down3 = Down(4 * c, 8 * c)
        self.block3 = block(8 * c)
        self.down4 = Down(8 * c, 16 * c)
        self.block4 = block(16 * c)
        # feature fusion
        self.up1 = Up(32 * c, 8 * c, upsample, deep_channels=(16 * c, 16 * c))
        self.up2 = Up(8 * c + 4 * c, 4 * c, upsample, deep_channels=(8 * c,))
        self.up3 = Up(4 * c + 2 * c, 2 * c, upsample, deep_channels=(4 * c,))
        self.up4 = Up(2 * c + c, c, upsample, deep_channels=(2 * c,))
        # heads
        self.dropout = nn.ModuleDict({h: nn.Dropout(p=dropout) for h in HEADS})
        self.heads = nn.ModuleDict({h: nn.Conv2d(c, 1, kernel_size=1) for h in HEADS})
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        for h in self.heads.values():
            nn.init.xavier_uniform_(h.weight)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The B×C×H×W map in front of the heads."""
        s = self.stem(x)                       # H      × C
        x1 = self.down1(s)                     # H/2    × 2C
        e2 = self.block2(self.down2(x1))       # H/4    × 4C
        x2 = self.down3(e2)                    # H/8    × 8C
        x3 = self.down4(self.block3(x2))       # H/16   × 16C
        x4 = self.block4(x3)                   # H/16   × 16C
        d = self.up1([x3, x4])                 # H/8    × 8C
        d = self.up2(d, e2)                    # H/4    × 4C
        d = self.up3(d, x1)                    # H/2    × 2C
        return self.up4(d, s)                  # H      × C

    def _forward(self, x: torch.Tensor) -> GraspMaps:
        f = self.features(x)
        return GraspMaps(*(self.heads[h](self.dropout[h](f)) for h in HEADS))


def _infer_options(sd) -> dict:
    """The width C is the stem's output count."""
    c = dim(sd, "stem.conv.weight", 0)
    return {"base_channels": c} if c else {}


def _published(display: str) -> PublishedWeights:
    # the paper publishes no code: a plain state dict of the family is read with the data
    # pipeline of the GR-ConvNet code, the reference the paper compares with
    return PublishedWeights(display, "stem.conv.weight", GRCONVNET_PREPROCESSING,
                            infer=_infer_options)


@register("eganet", published=_published("EGA-Net"))
def eganet(in_channels: int = 4, base_channels: int = 32, attention: str | None = "eca",
           residual: bool = True, eca_kernel: int | None = None, se_reduction: int = 16,
           upsample: str = "bilinear", dropout: float = 0.1, stem_kernel: int = 9) -> EGANet:
    """EGA-Net: U-Net + ECA-ResNet modules (ECA attention, residual)."""
    return EGANet(in_channels, base_channels, attention=attention, residual=residual,
                  eca_kernel=eca_kernel, se_reduction=se_reduction, upsample=upsample,
                  dropout=dropout, stem_kernel=stem_kernel)


@register("eganet-nores", published=_published("EGA-Net-without-residual"))
def eganet_nores(in_channels: int = 4, base_channels: int = 32, eca_kernel: int | None = None,
                 upsample: str = "bilinear", dropout: float = 0.1) -> EGANet:
    """Ablation 'EGA-Net without residual': ECA attention, no residual add."""
    return EGANet(in_channels, base_channels, attention="eca", residual=False,
                  eca_kernel=eca_kernel, upsample=upsample, dropout=dropout)


@register("se-unet", published=_published("SE-U-Net"))
def se_unet(in_channels: int = 4, base_channels: int = 32, se_reduction: int = 16,
            upsample: str = "bilinear", dropout: float = 0.1) -> EGANet:
    """Ablation 'SE-U-Net': SE attention (r=16) in place of ECA, no residual add."""
    return EGANet(in_channels, base_channels, attention="se", residual=False,
                  se_reduction=se_reduction, upsample=upsample, dropout=dropout)


@register("unet", published=_published("U-Net"))
def unet(in_channels: int = 4, base_channels: int = 32, upsample: str = "bilinear",
         dropout: float = 0.1) -> EGANet:
    """Ablation 'U-Net': the same network without attention and without residual add."""
    return EGANet(in_channels, base_channels, attention=None, residual=False,
                  upsample=upsample, dropout=dropout)
