"""The EGA-Net training loss: weighted smooth-L1 over the four pixel-wise maps.

``loss = α·l_q + β·(l_cos + l_sin) + γ·l_w`` with each ``l`` the smooth-L1 (Huber, β=1) mean over
all pixels of the batch, which for equal-sized items is the mean over samples of the per-sample
mean; α=1, β=10, γ=5 as in the paper (REFERENCE.md §1).

``positive_weight`` k > 0 (not in the paper; 0 = the paper's loss) weights every pixel by
``1 + k·q_target`` in all four terms, each then the weighted mean ``Σ w·l / Σ w``.  Datasets
whose labels cover a few per cent of the image (simulated, physically verified grasps) make
the plain mean favour "no grasp anywhere"; the weight restores the positives' share of the
gradient (docs/model-card.md).

Two optional target maps (B×1×H×W, present when the dataset has such labels):

* ``known`` (0/1): where the labels say anything.  Robot-labelled frames (``egagrasp data
  from-runs``) know only the neighbourhood of the grasp that was tried; every term is then
  the weighted mean over known pixels alone, so the rest of the frame is not taught "no
  grasp here".
* ``neg`` (0/1): the centre regions of grasps that were tried and failed.  The quality term
  adds ``negative``·``neg`` (where the target is not positive) to its weights, pushing the
  predicted quality at a failed grasp towards 0 — the negative evidence of a failed attempt.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import torch
import torch.nn.functional as F

#: the paper's weights: quality α, angle β (applied to cos and sin each), width γ
PAPER_WEIGHTS = {"quality": 1.0, "angle": 10.0, "width": 5.0}

HEADS = ("quality", "cos", "sin", "width")


class GraspLoss(NamedTuple):
    """Scalar tensors: ``total`` (weighted, what is back-propagated) and the *unweighted*
    per-head smooth-L1 terms (what is logged)."""

    total: torch.Tensor
    quality: torch.Tensor
    cos: torch.Tensor
    sin: torch.Tensor
    width: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        """``{"total": ..., "quality": ..., ...}`` as Python floats (one device sync)."""
        values = torch.stack([t.detach().float() for t in self]).cpu().tolist()
        return dict(zip(self._fields, values, strict=True))


def grasp_loss(pred, target: Mapping[str, torch.Tensor], *, quality: float = 1.0,
               angle: float = 10.0, width: float = 5.0,
               positive_weight: float = 0.0, negative: float = 1.0) -> GraspLoss:
    """Weighted smooth-L1 loss of predicted grasp maps against targets.

    Args:
        pred: a :class:`~egagrasp.models.GraspMaps` (or any object with ``quality``, ``cos``,
            ``sin``, ``width`` attributes), each B×1×H×W.
        target: mapping with the same four keys, each B×1×H×W (a dataset batch works as is).
        quality, angle, width: the weights α, β, γ.
        positive_weight: extra weight k of labelled pixels (``1 + k·q_target``); 0 = off.
        negative: weight of the quality term at failed grasps (``target["neg"]``).

    The terms are computed in float32 even when the network ran under autocast.
    """
    if not positive_weight >= 0:
        raise ValueError(f"positive_weight must be >= 0, got {positive_weight!r}")
    if not negative >= 0:
        raise ValueError(f"negative must be >= 0, got {negative!r}")
    terms = {}
    weight = weight_q = None
    dev = pred.quality.device
    known = target.get("known")
    neg = target.get("neg")
    if positive_weight > 0 or known is not None or (neg is not None and negative > 0):
        q = target["quality"].to(device=dev, dtype=torch.float32)
        weight = 1.0 + float(positive_weight) * q
        if known is not None:
            weight = weight * known.to(device=dev, dtype=torch.float32)
        weight_q = weight
        if neg is not None and negative > 0:
            weight_q = weight + float(negative) * neg.to(device=dev, dtype=torch.float32) \
                * (q <= 0)
        weight = weight / weight.sum().clamp_min(1e-12)
        weight_q = weight_q / weight_q.sum().clamp_min(1e-12)
    for head in HEADS:
        p = getattr(pred, head)
        t = target[head]
        if p.shape != t.shape:
            raise ValueError(
                f"prediction {head} has shape {tuple(p.shape)} but its target has "
                f"{tuple(t.shape)}; model output and dataset input_size must agree"
            )
        t = t.to(device=p.device, dtype=torch.float32)
        if weight is None:
            terms[head] = F.smooth_l1_loss(p.float(), t)
        else:
            w = weight_q if head == "quality" else weight
            terms[head] = (F.smooth_l1_loss(p.float(), t, reduction="none") * w).sum()
    total = quality * terms["quality"] + angle * (terms["cos"] + terms["sin"]) \
        + width * terms["width"]
    return GraspLoss(total=total, **terms)
