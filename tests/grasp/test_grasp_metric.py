"""The rectangle metric: IoU > 0.25 and angle difference < 30° modulo π."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egagrasp.grasp.metric import match_grasps, rectangle_metric, rectangle_metric_batch


def grasp(x=50.0, y=50.0, deg=0.0, opening=40.0, jaw=10.0):
    return np.array([[x, y, math.radians(deg), opening, jaw]])


def test_angle_wraps_at_plus_minus_90_degrees():
    # 89° and −89° are 2° apart modulo 180°: same rectangle up to 2° → success
    assert rectangle_metric(grasp(deg=-89), grasp(deg=89))
    m = match_grasps(grasp(deg=-89), grasp(deg=89))
    assert m.angle_difference_deg == pytest.approx(2.0)
    assert m.success


def test_angle_threshold_is_strict_and_independent_of_iou():
    # 40×10 rectangles about one centre turned by 29° overlap ~0.35 (IoU) → success;
    # by 31° the IoU is still > 0.25 but the angle fails
    assert rectangle_metric(grasp(deg=29), grasp(deg=0))
    assert not rectangle_metric(grasp(deg=31), grasp(deg=0))
    # a square turned 90° is the same region (IoU 1) but the grasp axis is wrong
    sq = grasp(opening=20, jaw=20)
    turned = grasp(deg=90, opening=20, jaw=20)
    m = match_grasps(turned, sq)
    assert m.best_iou == pytest.approx(1.0)
    assert not m.success


def test_iou_threshold():
    # 20×10, shifted along the opening by 10 → IoU 1/3 (pass); by 15 → 50/350 (fail)
    gt = grasp(x=50, opening=20)
    assert rectangle_metric(grasp(x=60, opening=20), gt)
    assert not rectangle_metric(grasp(x=65, opening=20), gt)
    assert rectangle_metric(grasp(x=60, opening=20), gt, iou_threshold=0.33)
    assert not rectangle_metric(grasp(x=60, opening=20), gt, iou_threshold=0.34)
    assert match_grasps(grasp(x=65, opening=20), gt).iou == pytest.approx(1 / 7)


def test_any_prediction_any_ground_truth():
    preds = np.vstack([grasp(x=200), grasp(x=52, deg=10)])
    gts = np.vstack([grasp(x=0, y=0), grasp(x=50, deg=-5), grasp(x=300)])
    m = match_grasps(preds, gts)
    assert m.success and (m.pred_index, m.gt_index) == (1, 1)
    assert m.angle_difference_deg == pytest.approx(15.0)
    assert 0.25 < m.iou <= m.best_iou


def test_reports_best_iou_when_angle_fails_everywhere():
    m = match_grasps(grasp(deg=60), grasp(deg=0))
    assert not m.success
    assert m.angle_difference_deg == pytest.approx(60.0)
    assert m.iou == pytest.approx(m.best_iou)


def test_empty_inputs_are_failures():
    assert not rectangle_metric(np.zeros((0, 5)), grasp())
    assert not rectangle_metric(grasp(), np.zeros((0, 5)))
    m = match_grasps(np.zeros((0, 5)), grasp())
    assert not m.success and m.pred_index == -1 and math.isnan(m.angle_difference_deg)


def test_batch_with_top_k():
    preds = [np.vstack([grasp(x=200), grasp()]), grasp(), np.zeros((0, 5))]
    gts = [grasp(), grasp(x=300), grasp()]
    np.testing.assert_array_equal(rectangle_metric_batch(preds, gts), [True, False, False])
    np.testing.assert_array_equal(rectangle_metric_batch(preds, gts, top_k=1),
                                  [False, False, False])
    with pytest.raises(ValueError):
        rectangle_metric_batch(preds, gts[:2])


def test_mcnemar_exact_against_hand_worked_cases_and_the_binomial_test():
    from scipy.stats import binomtest

    from egagrasp.grasp.metric import mcnemar_exact

    # 7 gained, 0 lost: both tails of 7 coin flips all one way, 2 · (1/2)^7
    assert mcnemar_exact(7, 0) == pytest.approx(2 / 128)
    # 1 gained, 4 lost: 2 · (C(5,0) + C(5,1)) / 2^5 = 12/32
    assert mcnemar_exact(1, 4) == pytest.approx(12 / 32)
    assert mcnemar_exact(3, 3) == 1.0 and mcnemar_exact(0, 0) == 1.0
    for b, c in [(33, 15), (48, 21), (34, 23), (2, 8), (0, 12)]:
        assert mcnemar_exact(b, c) == pytest.approx(binomtest(b, b + c, 0.5).pvalue, rel=1e-9)
    with pytest.raises(ValueError, match="≥ 0"):
        mcnemar_exact(-1, 2)
