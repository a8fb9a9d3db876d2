"""Training augmentation: random rotation, zoom and crop as ONE affine for images and grasps.

The paper augments Cornell with "random zoom, crop and rotation"; the reference code rotates
by a random multiple of 90° and zooms in [0.5, 1.0].  Here one 2×3 affine (network pixels →
network pixels) is drawn per sample and applied to RGB, depth, mask *and* the ground-truth
grasps (through :func:`egagrasp.grasp.geometry.transform`, in float), so labels move with the
pixels exactly.

Zoom z ∈ ``zoom`` shows a z-sized part of the crop magnified by 1/z; with ``translate`` the
shown part is moved at random but kept inside the crop (shifts up to ±(1 − z)·S/2).  Rotation
``quarter`` = a random multiple of 90° (the reference), ``any`` = uniform in [−180°, 180°),
``none``.  An arbitrary rotation shows the crop's corners' surroundings, so the datasets keep
a margin of √2 around the crop for it (see :mod:`egagrasp.data.cache`).

The camera-aware (top-down) datasets cut their training crops themselves (any rotation, ±15 %
scale) and read three more options of :class:`Augmentation`: ``crop_anywhere``,
``colour_dropout`` and ``colour_jitter``.  They are training options, not preprocessing: a
training config holds them (``TrainConfig.augment_options``) and no checkpoint records them.
Files written before they moved here carry them in ``Preprocessing.extra``;
:func:`split_legacy_extra` takes them out where such files are read.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from egagrasp.grasp import geometry

Rotation = Literal["quarter", "any", "none"]


@dataclass(frozen=True)
class Augmentation:
    """Augmentation options (defaults: the reference's 90° rotations and [0.5, 1] zoom).

    ``rotation``, ``zoom``, ``translate``: the image-space affine (module doc).  The top-down
    datasets' crops instead read ``crop_anywhere`` (the share of crops centred anywhere in the
    view rather than on a label: the network searches whole views at run time),
    ``colour_dropout`` (the probability that the colour is replaced by grey, so an RGB-D
    model also grasps from depth alone) and ``colour_jitter`` (the strength of
    :func:`colour_jitter` applied to every training crop; 0 = off).
    """

    rotation: Rotation = "quarter"
    zoom: tuple[float, float] = (0.5, 1.0)
    translate: bool = True
    crop_anywhere: float = 0.0
    colour_dropout: float = 0.0
    colour_jitter: float = 0.0

    def __post_init__(self) -> None:
        if self.rotation not in ("quarter", "any", "none"):
            raise ValueError(f"rotation must be 'quarter', 'any' or 'none', got {self.rotation!r}")
        lo, hi = self.zoom
        if not 0 < lo <= hi <= 1:
            raise ValueError(f"zoom must satisfy 0 < min <= max <= 1, got {self.zoom}")
        object.__setattr__(self, "zoom", (float(lo), float(hi)))
        for name, high in (("crop_anywhere", 1.0), ("colour_dropout", 1.0),
                           ("colour_jitter", math.inf)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not 0 <= value <= high:
                raise ValueError(f"{name} must be a number in [0, {high:g}], got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def margin(self) -> float:
        """Context the source must offer around the crop, as a factor of the crop side."""
        return math.sqrt(2.0) if self.rotation == "any" else 1.0

    def to_dict(self) -> dict:
        return {"rotation": self.rotation, "zoom": list(self.zoom), "translate": self.translate,
                "crop_anywhere": self.crop_anywhere, "colour_dropout": self.colour_dropout,
                "colour_jitter": self.colour_jitter}


#: the :class:`Augmentation` options that earlier files keep in ``Preprocessing.extra``
LEGACY_EXTRA_KEYS = ("crop_anywhere", "colour_dropout", "colour_jitter")


def split_legacy_extra(extra: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(``extra`` without the augmentation keys, those keys): how a config or checkpoint
    written before the keys moved to :class:`Augmentation` is read."""
    kept = {k: v for k, v in extra.items() if k not in LEGACY_EXTRA_KEYS}
    moved = {k: v for k, v in extra.items() if k in LEGACY_EXTRA_KEYS}
    return kept, moved


def view_affine(size: int, angle: float = 0.0, zoom: float = 1.0,
                shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """2×3 affine (network px → network px) showing the part of side zoom·size centred at
    centre + shift, rotated counter-clockwise on screen by ``angle`` (rad), magnified 1/zoom.
    """
    c = (size - 1) / 2
    k = 1.0 / zoom
    ca, sa = math.cos(angle), math.sin(angle)
    # counter-clockwise on screen with y down: (x, y) → (x cos + y sin, −x sin + y cos)
    r = k * np.array([[ca, sa], [-sa, ca]])
    src_centre = np.array([c + shift[0], c + shift[1]])
    t = np.array([c, c]) - r @ src_centre
    return np.column_stack([r, t])


def random_affine(rng: np.random.Generator, size: int,
                  aug: Augmentation = Augmentation()) -> np.ndarray:
    """Draw one augmentation affine (network px → network px) from ``rng``."""
    if aug.rotation == "quarter":
        angle = float(rng.integers(4)) * (math.pi / 2)
    elif aug.rotation == "any":
        angle = float(rng.uniform(-math.pi, math.pi))
    else:
        angle = 0.0
    zoom = float(rng.uniform(*aug.zoom)) if aug.zoom[0] < aug.zoom[1] else float(aug.zoom[0])
    shift = (0.0, 0.0)
    if aug.translate:
        m = (1.0 - zoom) * size / 2
        shift = (float(rng.uniform(-m, m)), float(rng.uniform(-m, m)))
    return view_affine(size, angle, zoom, shift)


_INTERP = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}


def warp(image: np.ndarray, matrix: np.ndarray, size: int, interpolation: str = "linear",
         border: str = "replicate") -> np.ndarray:
    """Warp an H×W(×C) image with a 2×3 affine (source px → output px) to size×size.

    ``border``: ``replicate`` (images, depth) or ``constant`` (0; masks).
    """
    flag = _INTERP[interpolation]
    mode = cv2.BORDER_REPLICATE if border == "replicate" else cv2.BORDER_CONSTANT
    src = np.ascontiguousarray(image)
    if src.dtype == bool:
        src = src.astype(np.uint8)
    out = cv2.warpAffine(src, np.asarray(matrix, np.float64), (size, size), flags=flag,
                         borderMode=mode, borderValue=0)
    if image.ndim == 3 and out.ndim == 2:
        out = out[:, :, None]
    if image.dtype == bool:
        out = out.astype(bool)
    return out


def apply_affine(matrix: np.ndarray, size: int, rgb: np.ndarray | None = None,
                 depth: np.ndarray | None = None, mask: np.ndarray | None = None,
                 grasps: np.ndarray | None = None) -> dict[str, np.ndarray | None]:
    """Apply one affine (input px → output px) to every given part of a sample.

    Returns ``{'rgb', 'depth', 'mask', 'grasps'}`` (None where not given); images come out
    size×size, grasps (N, 5) exactly transformed in float.
    """
    return {
        "rgb": None if rgb is None else warp(rgb, matrix, size, "linear"),
        "depth": None if depth is None else warp(depth, matrix, size, "linear"),
        "mask": None if mask is None else warp(mask, matrix, size, "nearest", "constant"),
        "grasps": None if grasps is None else geometry.transform(grasps, matrix),
    }


def worker_rng(seed: int) -> np.random.Generator:
    """A Generator that differs per DataLoader worker (and per epoch when torch reseeds
    workers), reproducible for a seeded DataLoader; plain ``seed`` in the main process."""
    try:
        from torch.utils.data import get_worker_info

        info = get_worker_info()
    except ImportError:  # pragma: no cover
        info = None
    if info is None:
        return np.random.default_rng(seed)
    return np.random.default_rng([seed, info.id, info.seed % (2**63)])


def colour_jitter(rgb: np.ndarray, rng: np.random.Generator, strength: float = 1.0
                  ) -> np.ndarray:
    """A photometric change of an H×W×3 uint8 image, for colour that transfers: brightness
    ×[1 − 0.4s, 1 + 0.4s], contrast about the mean ×[1 − 0.4s, 1 + 0.4s], saturation
    ×[1 − 0.5s, 1 + 0.5s], a hue turn of up to ±18°·s, a white-balance gain per channel of
    ±10 %·s, and Gaussian pixel noise of up to 4·s grey levels (``s`` = ``strength``;
    0 returns the image unchanged).  One draw per image: a camera's own colour cast."""
    s = float(strength)
    if s <= 0:
        return rgb
    img = rgb.astype(np.float32)
    grey = img @ np.array([0.299, 0.587, 0.114], np.float32)
    sat = float(rng.uniform(1 - 0.5 * s, 1 + 0.5 * s))
    img = grey[..., None] + sat * (img - grey[..., None])
    hue = float(rng.uniform(-np.pi / 10, np.pi / 10)) * s
    if hue:  # rotate the chroma about the grey axis (Rodrigues, axis (1,1,1)/√3)
        k = np.full(3, 1 / np.sqrt(3), np.float32)
        c, sn = np.cos(hue), np.sin(hue)
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], np.float32)
        rot = c * np.eye(3, dtype=np.float32) + sn * kx + (1 - c) * np.outer(k, k)
        img = img @ rot.T
    mean = float(img.mean())
    img = mean + float(rng.uniform(1 - 0.4 * s, 1 + 0.4 * s)) * (img - mean)
    img = img * float(rng.uniform(1 - 0.4 * s, 1 + 0.4 * s))
    img = img * rng.uniform(1 - 0.1 * s, 1 + 0.1 * s, 3).astype(np.float32)
    sigma = float(rng.uniform(0, 4 * s))
    if sigma > 0:
        img = img + rng.normal(0, sigma, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
