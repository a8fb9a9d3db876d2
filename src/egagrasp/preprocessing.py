"""Preprocessing configuration shared by datasets, checkpoints and every inference path.

A model's checkpoint stores one :class:`Preprocessing`; whatever feeds that model (dataset,
evaluation, simulation, the real camera) builds its input with the same object through the one
function :func:`egagrasp.data.preprocess.make_input`, so training and inference can never
normalise differently (a known defect of the reference code).  This module is only the record
(a leaf: it imports nothing of the project).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

Crop = Literal["center", "gt"]
DepthNorm = Literal["mean_clip", "none", "height"]
View = Literal["crop", "topdown"]
RgbNorm = Literal["mean", "none"]

#: channel orders understood by :func:`egagrasp.data.preprocess.stack_channels`
CHANNEL_ORDERS = ("drgb", "rgbd", "d", "rgb")


@dataclass(frozen=True)
class Preprocessing:
    """How a camera image becomes a network input, and how network width maps to pixels.

    Attributes:
        input_size: side of the square network input (px).
        crop: ``center`` = crop around the image centre (the paper's protocol); ``gt`` = crop
            centred on the mean of the ground-truth rectangles (the reference codebases'
            protocol; it leaks labels and is kept only for comparability).
        crop_size: side of the square crop in *source image* pixels before resizing to
            ``input_size``; ``None`` = the dataset's default.
        depth_norm: ``mean_clip`` = depth - mean(depth), clipped to [-1, 1] (reference);
            ``none`` = metres as they are.
        rgb_norm: ``mean`` = rgb/255 - mean(rgb/255) (reference); ``none`` = rgb/255.
        channels: channel order of the input tensor, one of ``CHANNEL_ORDERS``.
        width_scale: network width output 1.0 corresponds to this many *input* pixels;
            training targets are opening/width_scale clipped to [0, 1].
        fill_holes: inpaint missing (0/NaN) depth before normalising.
        view: ``crop`` = a square crop of the camera image (the paper's protocol);
            ``topdown`` = the camera-aware metric view (:mod:`egagrasp.topdown`): the frame is
            deprojected with its intrinsics and resampled as a height map over the fitted
            support plane at ``resolution`` metres per pixel, the whole frame at once.
        resolution: metres per pixel of the ``topdown`` view.
        ground: heights of the ``topdown`` view above the fitted ``plane`` or above the
            ``local`` support under each pixel (:func:`egagrasp.topdown.local_ground`).
    """

    input_size: int = 224
    crop: Crop = "center"
    crop_size: int | None = None
    depth_norm: DepthNorm = "mean_clip"
    rgb_norm: RgbNorm = "mean"
    channels: str = "drgb"
    width_scale: float = 150.0
    fill_holes: bool = True
    view: View = "crop"
    resolution: float = 0.0025
    ground: str = "plane"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.input_size <= 0:
            raise ValueError(f"input_size must be positive, got {self.input_size}")
        if self.crop not in ("center", "gt"):
            raise ValueError(f"crop must be 'center' or 'gt', got {self.crop!r}")
        if self.depth_norm not in ("mean_clip", "none", "height"):
            raise ValueError("depth_norm must be 'mean_clip', 'none' or 'height', got "
                             f"{self.depth_norm!r}")
        if self.ground not in ("plane", "local"):
            raise ValueError(f"ground must be 'plane' or 'local', got {self.ground!r}")
        if self.view not in ("crop", "topdown"):
            raise ValueError(f"view must be 'crop' or 'topdown', got {self.view!r}")
        if not (isinstance(self.resolution, (int, float)) and 0.0002 <= self.resolution <= 0.02):
            raise ValueError("resolution must be 0.0002–0.02 metres per pixel, got "
                             f"{self.resolution!r}")
        if self.rgb_norm not in ("mean", "none"):
            raise ValueError(f"rgb_norm must be 'mean' or 'none', got {self.rgb_norm!r}")
        if self.channels not in CHANNEL_ORDERS:
            raise ValueError(f"channels must be one of {CHANNEL_ORDERS}, got {self.channels!r}")
        if not self.width_scale > 0:
            raise ValueError(f"width_scale must be positive, got {self.width_scale}")

    @property
    def topdown(self) -> bool:
        return self.view == "topdown"

    @property
    def in_channels(self) -> int:
        return {"drgb": 4, "rgbd": 4, "d": 1, "rgb": 3}[self.channels]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Preprocessing:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown preprocessing keys: {sorted(unknown)}")
        return cls(**d)

    def replace(self, **changes: Any) -> Preprocessing:
        return dataclasses.replace(self, **changes)


#: the preprocessing the reference implementations (GR-ConvNet, GG-CNN) trained with
def reference_preprocessing(model: str, input_size: int = 224) -> Preprocessing:
    """Preprocessing of a published reference state dict (REFERENCE.md §3).

    GR-ConvNet trained widths normalised by output_size/2; GG-CNN/GG-CNN2 by 150.  Both use
    depth - mean clipped to ±1 and rgb/255 - mean, depth first, crops centred on the ground truth.
    """
    if model.startswith("ggcnn"):
        return Preprocessing(input_size=input_size, crop="gt", channels="d", width_scale=150.0)
    return Preprocessing(input_size=input_size, crop="gt", channels="drgb",
                         width_scale=input_size / 2)


#: how the camera-aware default models see a frame: height over the support plane, 2.5 mm/px
def topdown_preprocessing(channels: str = "d", input_size: int = 112,
                          resolution: float = 0.0025) -> Preprocessing:
    """Preprocessing of the camera-aware (``topdown``) models: ``input_size`` = the side of
    the training crops; at run time the whole view is searched.  Width 1.0 = 64 px = 16 cm."""
    return Preprocessing(input_size=input_size, crop="center", depth_norm="height",
                         channels=channels, width_scale=64.0, view="topdown",
                         resolution=resolution)
