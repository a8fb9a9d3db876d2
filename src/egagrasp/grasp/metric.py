"""The rectangle metric of grasp detection (Jiang et al. 2011, as used by GG-CNN/GR-ConvNet).

A prediction is correct when, for some ground-truth rectangle of the same image, the IoU is
greater than ``iou_threshold`` (0.25) *and* the angles differ by less than
``angle_threshold_deg`` (30°) modulo π.  The comparisons are strict as the EGA-Net paper states
them; the reference code accepts an angle difference of exactly 30°, which differs only for
predictions exactly on the threshold.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .geometry import ANGLE, angle_difference, as_grasps
from .iou import rect_iou


@dataclass(frozen=True)
class GraspMatch:
    """How a set of predictions matches the ground truth of one image.

    Attributes:
        success: whether some (prediction, ground truth) pair passes both thresholds.
        iou: IoU of the reported pair (the best-IoU pair among those within the angle
            threshold; if none is, the best-IoU pair overall), 0 when there is no pair.
        angle_difference_deg: angle difference of that pair (degrees, in [0, 90]); NaN if none.
        pred_index, gt_index: rows of that pair in ``pred`` and ``gts``; -1 when there is none.
        best_iou: best IoU over all pairs, ignoring angles.
    """

    success: bool
    iou: float
    angle_difference_deg: float
    pred_index: int
    gt_index: int
    best_iou: float


def _pair_tables(pred: np.ndarray, gts: np.ndarray):
    p, g = as_grasps(pred, "pred"), as_grasps(gts, "gts")
    iou = rect_iou(p, g)
    dang = np.rad2deg(angle_difference(p[:, None, ANGLE], g[None, :, ANGLE]))
    return iou, dang


def match_grasps(pred: np.ndarray, gts: np.ndarray, iou_threshold: float = 0.25,
                 angle_threshold_deg: float = 30.0) -> GraspMatch:
    """Rectangle-metric details of predictions (K, 5) against ground truths (M, 5)."""
    iou, dang = _pair_tables(pred, gts)
    if iou.size == 0:
        return GraspMatch(False, 0.0, float("nan"), -1, -1, 0.0)
    angle_ok = dang < angle_threshold_deg
    ok = angle_ok & (iou > iou_threshold)
    if angle_ok.any():
        k = int(np.argmax(np.where(angle_ok, iou, -1.0)))
    else:
        k = int(np.argmax(iou))
    i, j = np.unravel_index(k, iou.shape)
    return GraspMatch(
        success=bool(ok.any()),
        iou=float(iou[i, j]),
        angle_difference_deg=float(dang[i, j]),
        pred_index=int(i),
        gt_index=int(j),
        best_iou=float(iou.max()),
    )


def rectangle_metric(pred: np.ndarray, gts: np.ndarray, iou_threshold: float = 0.25,
                     angle_threshold_deg: float = 30.0) -> bool:
    """Whether any prediction (K, 5) is a correct grasp for ground truths (M, 5).

    Correct = IoU > ``iou_threshold`` and angle difference (mod π) < ``angle_threshold_deg``
    with one ground-truth rectangle.  No predictions or no ground truth → False.
    """
    iou, dang = _pair_tables(pred, gts)
    return bool(((iou > iou_threshold) & (dang < angle_threshold_deg)).any())


def rectangle_metric_batch(preds: Sequence[np.ndarray], gts: Sequence[np.ndarray],
                           iou_threshold: float = 0.25, angle_threshold_deg: float = 30.0,
                           top_k: int | None = None) -> np.ndarray:
    """Per-image success (B,) bool for lists of predictions and ground truths.

    ``preds[b]`` is (K_b, 5) ranked best first; ``top_k`` keeps only the first ``top_k`` of
    each (``None`` = all; the usual protocol is top-1).  The success rate is ``.mean()``.
    """
    if len(preds) != len(gts):
        raise ValueError(f"got {len(preds)} prediction sets for {len(gts)} ground-truth sets")
    if top_k is not None and top_k < 1:
        raise ValueError(f"top_k must be ≥ 1 or None, got {top_k}")
    out = np.zeros(len(preds), dtype=bool)
    for b, (p, g) in enumerate(zip(preds, gts, strict=True)):
        p = as_grasps(p, "pred")
        if top_k is not None:
            p = p[:top_k]
        out[b] = rectangle_metric(p, g, iou_threshold, angle_threshold_deg)
    return out


#: below this many images an accuracy is mostly noise (1/1 has a 95 % interval of 21–100 %)
FEW_IMAGES = 20


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion (0, 1 when n = 0)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(gained: int, lost: int) -> float:
    """Two-sided exact McNemar p of a paired before/after comparison: of the
    ``gained + lost`` items that changed, how unlikely a split at least this uneven is when
    either direction is a coin flip (the binomial test at ½; 1.0 when nothing changed)."""
    b, c = int(gained), int(lost)
    if b < 0 or c < 0:
        raise ValueError(f"mcnemar_exact: counts must be ≥ 0, got {gained}, {lost}")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1))
    return min(1.0, 2.0 * tail / 2.0 ** n)


def accuracy_text(correct: int, total: int, digits: int = 1) -> str:
    """``62.5 % (5/8; 95 % CI 30.6–86.3 %)``: an accuracy with its count and Wilson interval,
    the way ``egagrasp train`` and ``egagrasp evaluate`` print it."""
    lo, hi = wilson_interval(correct, total)
    acc = correct / total if total else 0.0
    return (f"{100 * acc:.{digits}f} % ({correct}/{total}; 95 % CI {100 * lo:.{digits}f}–"
            f"{100 * hi:.{digits}f} %)")
