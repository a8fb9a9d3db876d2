"""One grasp drawing (issue 25, part 5): :func:`egagrasp.viz.draw_grasps` draws on figures and
on images; the benchmark's trial images and the loop's attempt images call it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from egagrasp import viz
from egagrasp.camera import CameraIntrinsics, grasp_to_pose
from egagrasp.pipeline import Plan, PlannedGrasp


def test_draw_grasps_on_an_image_draws_jaws_thick_and_in_place():
    img = np.zeros((60, 60, 3), np.uint8)
    g = np.array([[30.0, 30.0, 0.0, 20.0, 10.0]])  # opening along x: jaws at x = 20 and 40
    out = viz.draw_grasps(img, g, (0, 255, 0), linewidth=2.0)
    assert out is img and img[..., 1].any() and not img[..., 0].any()  # BGR colour, in place
    jaw = img[25:36, 19:22, 1].max(axis=1)  # the left jaw, 3 px thick, along y
    assert (jaw > 100).all()
    assert img[30, 30, 1] > 100  # the centre dot
    assert img[30, 25, 1] == 0  # nothing between the centre and a jaw on the axis
    red = viz.draw_grasps(np.zeros((60, 60, 3), np.uint8), g, viz.PRED_COLOR)
    assert red[30, 20, 2] > red[30, 20, 0]  # a matplotlib colour becomes BGR
    twice = viz.draw_grasps(np.zeros((120, 120, 3), np.uint8), g, (0, 255, 0), scale=2)
    assert twice[61, 40:43, 1].max() > 100 and twice[61, 50, 1] == 0  # jaw at 2·20.5−0.5
    with pytest.raises(ValueError, match="BGR uint8"):
        viz.draw_grasps(np.zeros((5, 5), np.float32), g)
    assert viz.draw_grasps(img.copy(), np.zeros((0, 5))) is not None  # nothing to draw


def test_trial_and_attempt_images_use_the_one_drawing(monkeypatch):
    from egagrasp.pipeline.loop import draw_plan
    from egagrasp.sim.benchmark import draw_grasp

    calls = []
    real = viz.draw_grasps

    def spy(target, grasps, *a, **kw):
        calls.append((target.shape, np.asarray(grasps).tolist()))
        return real(target, grasps, *a, **kw)

    monkeypatch.setattr(viz, "draw_grasps", spy)
    rgb = np.full((40, 40, 3), 90, np.uint8)
    g = [20.0, 20.0, 0.3, 16.0, 6.0]
    img = draw_grasp(rgb, g, ok=True)
    assert img.shape == (80, 80, 3) and calls == [((80, 80, 3), [g])]
    assert (img != cv2.resize(rgb[..., ::-1], None, fx=2, fy=2,
                              interpolation=cv2.INTER_NEAREST)).any()
    # the loop's image, for a plan without a network (no crop window to draw)
    k = CameraIntrinsics(40, 40, 50.0, 50.0, 19.5, 19.5)
    pose = grasp_to_pose(g, 0.5, k)
    plan = Plan([PlannedGrasp(0, 0.9, np.array(g), pose, False)], None, None)
    calls.clear()
    img = draw_plan(rgb, np.full((40, 40), 0.5, np.float32), plan, 0)
    assert calls == [((40, 40, 3), [g])] and img.shape == (40, 40, 3)
