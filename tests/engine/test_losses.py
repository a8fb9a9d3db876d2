"""The training loss against a hand computation of smooth-L1 and the paper's weights."""

from __future__ import annotations

import pytest
import torch

from egagrasp.engine.losses import PAPER_WEIGHTS, grasp_loss
from egagrasp.models import GraspMaps


def _smooth_l1(d: float) -> float:
    d = abs(d)
    return 0.5 * d * d if d < 1 else d - 0.5


def _maps(values):
    return GraspMaps(*(torch.tensor(v, dtype=torch.float32).reshape(1, 1, 1, 2) for v in values))


def test_loss_matches_hand_computation():
    pred = _maps([[0.5, 2.0], [0.0, 0.0], [1.0, -1.0], [0.2, 0.2]])
    tgt = _maps([[0.0, 0.0], [0.5, 3.0], [1.0, 1.0], [0.0, 0.6]])
    target = dict(zip(("quality", "cos", "sin", "width"), tgt, strict=True))
    # per head: mean over the two pixels of smooth-L1(|p - t|), beta = 1
    lq = (_smooth_l1(0.5) + _smooth_l1(2.0)) / 2          # (0.125 + 1.5) / 2
    lc = (_smooth_l1(0.5) + _smooth_l1(3.0)) / 2          # (0.125 + 2.5) / 2
    ls = (_smooth_l1(0.0) + _smooth_l1(2.0)) / 2          # (0 + 1.5) / 2
    lw = (_smooth_l1(0.2) + _smooth_l1(0.4)) / 2          # (0.02 + 0.08) / 2
    assert (lq, lc, ls, lw) == pytest.approx((0.8125, 1.3125, 0.75, 0.05))
    total = 1 * lq + 10 * (lc + ls) + 5 * lw
    out = grasp_loss(pred, target)
    assert out.total.item() == pytest.approx(total, rel=1e-6)
    assert out.as_floats() == pytest.approx(
        {"total": total, "quality": lq, "cos": lc, "sin": ls, "width": lw}, rel=1e-6)
    assert PAPER_WEIGHTS == {"quality": 1.0, "angle": 10.0, "width": 5.0}


def test_positive_weight_is_a_weighted_mean_worked_by_hand():
    # pixel 0 unlabelled (q target 0), pixel 1 labelled (q target 1); k = 3 → weights 1 and 4
    pred = _maps([[0.5, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    tgt = _maps([[0.0, 1.0], [1.0, 1.0], [0.0, 0.0], [0.0, 0.5]])
    target = dict(zip(("quality", "cos", "sin", "width"), tgt, strict=True))
    lq = (1 * _smooth_l1(0.5) + 4 * _smooth_l1(1.0)) / 5      # (0.125 + 2) / 5
    lc = (1 * _smooth_l1(1.0) + 4 * _smooth_l1(1.0)) / 5      # 0.5
    lw = (1 * 0.0 + 4 * _smooth_l1(0.5)) / 5                  # 0.5 / 5
    out = grasp_loss(pred, target, quality=1.0, angle=10.0, width=5.0, positive_weight=3.0)
    assert out.as_floats() == pytest.approx(
        {"total": lq + 10 * lc + 5 * lw, "quality": lq, "cos": lc, "sin": 0.0, "width": lw},
        rel=1e-6)
    assert out.quality.item() == pytest.approx(0.425)
    # k = 0 is the paper's plain mean
    plain = grasp_loss(pred, target, positive_weight=0.0)
    assert plain.quality.item() == pytest.approx((0.125 + 0.5) / 2)
    with pytest.raises(ValueError, match="positive_weight"):
        grasp_loss(pred, target, positive_weight=-1.0)


def test_loss_weights_and_mean_over_samples():
    torch.manual_seed(0)
    pred = GraspMaps(*(torch.randn(3, 1, 4, 4) for _ in range(4)))
    target = {k: torch.randn(3, 1, 4, 4) for k in ("quality", "cos", "sin", "width")}
    full = grasp_loss(pred, target, quality=2.0, angle=0.0, width=0.0)
    assert full.total.item() == pytest.approx(2 * full.quality.item())
    # equal-sized items: the batch loss is the mean of the per-sample losses
    per_sample = [grasp_loss(GraspMaps(*(t[i:i + 1] for t in pred)),
                             {k: v[i:i + 1] for k, v in target.items()}).total for i in range(3)]
    assert grasp_loss(pred, target).total.item() == pytest.approx(
        torch.stack(per_sample).mean().item(), rel=1e-6)


def test_loss_is_float32_under_half_precision_and_backprops():
    pred = GraspMaps(*(torch.zeros(1, 1, 2, 2, dtype=torch.bfloat16, requires_grad=True)
                       for _ in range(4)))
    target = {k: torch.ones(1, 1, 2, 2) for k in ("quality", "cos", "sin", "width")}
    out = grasp_loss(pred, target)
    assert out.total.dtype == torch.float32
    out.total.backward()
    assert pred.cos.grad is not None and pred.cos.grad.abs().sum() > 0


def test_loss_shape_mismatch_says_what_differs():
    pred = GraspMaps(*(torch.zeros(1, 1, 4, 4) for _ in range(4)))
    target = {k: torch.zeros(1, 1, 8, 8) for k in ("quality", "cos", "sin", "width")}
    with pytest.raises(ValueError, match="input_size"):
        grasp_loss(pred, target)


def test_known_map_limits_every_term_to_known_pixels_worked_by_hand():
    # two pixels, only pixel 1 known: every term is pixel 1's smooth-L1 alone
    pred = _maps([[0.5, 0.3], [0.0, 0.2], [0.0, 0.0], [0.0, 0.1]])
    tgt = _maps([[0.0, 1.0], [1.0, 1.0], [0.0, 0.0], [0.0, 0.5]])
    target = dict(zip(("quality", "cos", "sin", "width"), tgt, strict=True))
    target["known"] = torch.tensor([0.0, 1.0]).reshape(1, 1, 1, 2)
    out = grasp_loss(pred, target)
    assert out.as_floats() == pytest.approx(
        {"quality": _smooth_l1(0.7), "cos": _smooth_l1(0.8), "sin": 0.0,
         "width": _smooth_l1(0.4), "total": _smooth_l1(0.7) + 10 * _smooth_l1(0.8)
         + 5 * _smooth_l1(0.4)}, rel=1e-6)


def test_negative_map_weights_the_quality_term_at_failed_grasps_only():
    # pixel 0: a failed grasp (neg 1, q target 0, predicted 0.6); pixel 1 unlabelled (0.2)
    pred = _maps([[0.6, 0.2], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    tgt = _maps([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0], [0.0, 0.0]])
    target = dict(zip(("quality", "cos", "sin", "width"), tgt, strict=True))
    target["neg"] = torch.tensor([1.0, 0.0]).reshape(1, 1, 1, 2)
    out = grasp_loss(pred, target, negative=3.0)
    # quality weights 1 + 3 = 4 and 1 → (4·sl1(0.6) + sl1(0.2)) / 5; other heads plain means
    lq = (4 * _smooth_l1(0.6) + _smooth_l1(0.2)) / 5
    assert out.quality.item() == pytest.approx(lq, rel=1e-6)
    assert out.cos.item() == pytest.approx(0.5, rel=1e-6)
    # negative = 0 ignores the map: the plain mean
    assert grasp_loss(pred, target, negative=0.0).quality.item() == pytest.approx(
        (_smooth_l1(0.6) + _smooth_l1(0.2)) / 2, rel=1e-6)
    # a pixel that is also a positive label keeps its positive target and weight
    tgt_pos = dict(target, quality=torch.tensor([1.0, 0.0]).reshape(1, 1, 1, 2))
    assert grasp_loss(pred, tgt_pos, negative=3.0).quality.item() == pytest.approx(
        (_smooth_l1(0.4) + _smooth_l1(0.2)) / 2, rel=1e-6)
    with pytest.raises(ValueError, match="negative"):
        grasp_loss(pred, target, negative=-1.0)
