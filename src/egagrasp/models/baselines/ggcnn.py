"""GG-CNN and GG-CNN2 (Morrison et al.), layer for layer as in dougsm/ggcnn ``models/``.

Parameter names, kernel sizes, strides, paddings and output paddings are those of the reference
``GGCNN`` and ``GGCNN2`` classes, so their published state dicts load with ``strict=True``.
With one (depth) input channel: GG-CNN 62,420 parameters, GG-CNN2 66,676.

GG-CNN2 has two published layouts with the same parameter count (docs/architecture.md):
``upsample="bilinear"`` (the default) is the reference after its commit "Use upsampling instead
of inverse convolutions", the layout of the released Cornell/Jacquard weights: bilinear ×2
upsampling then a 3×3 conv, twice (weights at ``features.15`` and ``features.18``);
``upsample="transpose"`` is the earlier form with two 3×3 stride-2 transposed convs
(``features.14`` and ``features.16``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ..base import GraspMaps, GraspNet
from ..pretrained import PublishedWeights, dim
from ..registry import register

__all__ = ["GGCNN", "GGCNN2", "REFERENCE_PREPROCESSING"]

#: the GG-CNN code's data pipeline (REFERENCE.md §3): widths normalised by 150, depth - mean
#: clipped to ±1, depth only, crops centred on the ground truth
REFERENCE_PREPROCESSING = {"input_size": 224, "crop": "gt", "channels": "d",
                           "width_scale": 150.0}


def _xavier_init(module: nn.Module) -> None:
    # both references initialise conv / transposed-conv weights Xavier-uniform (gain 1)
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.xavier_uniform_(m.weight, gain=1)


class GGCNN(GraspNet):
    """GG-CNN: three strided convs, three transposed convs, four 2×2 heads; ReLU after each of
    the six body layers, no batch norm.

    The layer stack maps H to 12·⌈⌊H/3⌋/4⌉ rows, which is H exactly for multiples of 12 (the
    300×300 input of the GG-CNN paper).  For other multiples of 4 (e.g. 224 → 228) the surplus
    bottom rows / right columns are cropped: padding sits at the top-left, so this keeps the
    reference's pixel alignment.
    """

    size_multiple = 4
    min_size = 24

    def __init__(self, in_channels: int = 1):
        super().__init__()
        self.in_channels = in_channels
        f = (32, 16, 8, 8, 16, 32)
        self.conv1 = nn.Conv2d(in_channels, f[0], 9, stride=3, padding=3)
        self.conv2 = nn.Conv2d(f[0], f[1], 5, stride=2, padding=2)
        self.conv3 = nn.Conv2d(f[1], f[2], 3, stride=2, padding=1)
        self.convt1 = nn.ConvTranspose2d(f[2], f[3], 3, stride=2, padding=1, output_padding=1)
        self.convt2 = nn.ConvTranspose2d(f[3], f[4], 5, stride=2, padding=2, output_padding=1)
        self.convt3 = nn.ConvTranspose2d(f[4], f[5], 9, stride=3, padding=3, output_padding=1)
        self.pos_output = nn.Conv2d(f[5], 1, kernel_size=2)
        self.cos_output = nn.Conv2d(f[5], 1, kernel_size=2)
        self.sin_output = nn.Conv2d(f[5], 1, kernel_size=2)
        self.width_output = nn.Conv2d(f[5], 1, kernel_size=2)
        _xavier_init(self)

    def _forward(self, x: torch.Tensor) -> GraspMaps:
        h, w = x.shape[-2:]
        for layer in (self.conv1, self.conv2, self.conv3, self.convt1, self.convt2, self.convt3):
            x = F.relu(layer(x))
        heads = (self.pos_output, self.cos_output, self.sin_output, self.width_output)
        return GraspMaps(*(head(x)[..., :h, :w] for head in heads))


#: GG-CNN2 decoder layouts: option value → what it is
GGCNN2_UPSAMPLING = {
    "bilinear": "bilinear ×2 upsampling + 3×3 conv, twice (released weights; features.15/18)",
    "transpose": "two 3×3 stride-2 transposed convs (the earlier form; features.14/16)",
}


class GGCNN2(GraspNet):
    """GG-CNN2: 2×(two convs + max-pool), two dilated convs, two ×2 upsampling stages, 1×1 heads.

    All layers live in one ``features`` Sequential, as in the reference.  With
    ``upsample="bilinear"`` the weights sit at indices 0, 2, 5, 7, 10, 12, 15, 18 (bilinear
    upsampling, ``align_corners=True`` as ``nn.UpsamplingBilinear2d``, at 14 and 17); with
    ``"transpose"`` at 0, 2, 5, 7, 10, 12, 14, 16.  Output size = input size for multiples of 4.
    """

    size_multiple = 4
    min_size = 8

    def __init__(self, in_channels: int = 1, filter_sizes: Sequence[int] = (16, 16, 32, 16),
                 l3_k_size: int = 5, dilations: Sequence[int] = (2, 4),
                 upsample: str = "bilinear"):
        super().__init__()
        if upsample not in GGCNN2_UPSAMPLING:
            raise ValueError(f"GG-CNN2 upsample must be one of {sorted(GGCNN2_UPSAMPLING)}, "
                             f"got {upsample!r}")
        self.in_channels = in_channels
        self.upsample = upsample
        f0, f1, f2, f3 = filter_sizes
        d0, d1 = dilations
        k = l3_k_size

        def relu() -> nn.ReLU:
            return nn.ReLU(inplace=True)

        if upsample == "bilinear":
            def up() -> nn.Upsample:
                return nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True)

            decoder = (up(), nn.Conv2d(f2, f3, 3, padding=1), relu(),
                       up(), nn.Conv2d(f3, f3, 3, padding=1), relu())
        else:
            decoder = (nn.ConvTranspose2d(f2, f3, 3, stride=2, padding=1, output_padding=1),
                       relu(),
                       nn.ConvTranspose2d(f3, f3, 3, stride=2, padding=1, output_padding=1),
                       relu())

        self.features = nn.Sequential(
            nn.Conv2d(in_channels, f0, kernel_size=11, padding=5), relu(),
            nn.Conv2d(f0, f0, kernel_size=5, padding=2), relu(),
            nn.MaxPool2d(kernel_size=2, stride=2),
            nn.Conv2d(f0, f1, kernel_size=5, padding=2), relu(),
            nn.Conv2d(f1, f1, kernel_size=5, padding=2), relu(),
            nn.MaxPool2d(kernel_size=2, stride=2),
            nn.Conv2d(f1, f2, kernel_size=k, dilation=d0, padding=k // 2 * d0), relu(),
            nn.Conv2d(f2, f2, kernel_size=k, dilation=d1, padding=k // 2 * d1), relu(),
            *decoder,
        )
        self.pos_output = nn.Conv2d(f3, 1, kernel_size=1)
        self.cos_output = nn.Conv2d(f3, 1, kernel_size=1)
        self.sin_output = nn.Conv2d(f3, 1, kernel_size=1)
        self.width_output = nn.Conv2d(f3, 1, kernel_size=1)
        _xavier_init(self)

    def _forward(self, x: torch.Tensor) -> GraspMaps:
        x = self.features(x)
        heads = (self.pos_output, self.cos_output, self.sin_output, self.width_output)
        return GraspMaps(*(head(x) for head in heads))


@register("ggcnn", published=PublishedWeights("GG-CNN", "conv1.weight",
                                              REFERENCE_PREPROCESSING))
def ggcnn(in_channels: int = 4) -> GGCNN:
    """GG-CNN (Morrison et al. 2018), dougsm/ggcnn layout."""
    return GGCNN(in_channels)


def _infer_ggcnn2_options(sd) -> dict:
    """The decoder layout from its key names (:data:`GGCNN2_UPSAMPLING`), and filter sizes /
    the dilated convs' kernel where they are not the reference's."""
    out = {}
    if "features.14.weight" in sd and "features.16.weight" in sd:
        out["upsample"] = "transpose"
    elif "features.15.weight" in sd and "features.18.weight" in sd:
        out["upsample"] = "bilinear"
    sizes = (dim(sd, "features.0.weight", 0), dim(sd, "features.5.weight", 0),
             dim(sd, "features.10.weight", 0), dim(sd, "pos_output.weight", 1))
    if None not in sizes and sizes != (16, 16, 32, 16):
        out["filter_sizes"] = list(sizes)
    k = dim(sd, "features.10.weight", 3)
    if k is not None and k != 5:
        out["l3_k_size"] = k
    return out


# ``upsample`` is recorded in every checkpoint's config; configs saved before the option existed
# were trained with the transposed-conv form, and rebuild with it.  Both layouts were published
@register("ggcnn2", recorded=("upsample",), legacy={"upsample": "transpose"},
          published=PublishedWeights("GG-CNN2", "features.0.weight", REFERENCE_PREPROCESSING,
                                     infer=_infer_ggcnn2_options,
                                     layouts=({"upsample": "transpose"},)))
def ggcnn2(in_channels: int = 4, filter_sizes: Sequence[int] = (16, 16, 32, 16),
           l3_k_size: int = 5, dilations: Sequence[int] = (2, 4),
           upsample: str = "bilinear") -> GGCNN2:
    """GG-CNN2 (Morrison et al. 2019), dougsm/ggcnn layout (upsample: bilinear | transpose)."""
    return GGCNN2(in_channels, filter_sizes, l3_k_size, dilations, upsample)
