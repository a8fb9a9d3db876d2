"""evaluate(): counts agree with an independent per-image scoring; an oracle scores 100 %."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn

from egagrasp.data import open_dataset
from egagrasp.engine.evaluate import evaluate
from egagrasp.grasp import detect_grasps, rectangle_metric
from egagrasp.models.base import GraspMaps
from egagrasp.preprocessing import Preprocessing


class Replay(nn.Module):
    """A 'network' that answers each input image with the maps stored for it."""

    def __init__(self, maps: list[dict[str, torch.Tensor]], shift: int = 0):
        super().__init__()
        self.maps, self.shift = maps, shift

    def _lookup(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        for m in self.maps:
            if torch.equal(m["x"], x):
                return m
        raise AssertionError("input is not one of the dataset's images")

    def forward(self, x):
        out = []
        for xi in x:
            m = self._lookup(xi)
            out.append([torch.roll(m[k], self.shift, dims=-1) for k in
                        ("quality", "cos", "sin", "width")])
        return GraspMaps(*(torch.stack([o[j] for o in out]) for j in range(4)))


def _dataset(cornell_root, tmp_path):
    prep = Preprocessing(input_size=128, width_scale=100.0)
    return open_dataset("cornell", cornell_root, prep=prep, augment=False,
                        cache_dir=tmp_path / "cache")


def test_oracle_maps_score_every_image(cornell_root, tmp_path):
    ds = _dataset(cornell_root, tmp_path)
    maps = [ds[i] for i in range(len(ds))]
    res = evaluate(Replay(maps), ds, optimize=False, batch_size=3)
    assert res.total == len(ds) == 10
    assert res.correct == 10 and res.accuracy == 1.0


def test_counts_match_independent_scoring(cornell_root, tmp_path):
    ds = _dataset(cornell_root, tmp_path)
    maps = [ds[i] for i in range(len(ds))]
    shift = 25  # a wrong network: every map moved 25 px sideways
    res = evaluate(Replay(maps, shift), ds, optimize=False, batch_size=4)
    expected = 0
    for i, m in enumerate(maps):
        q, c, s, w = (torch.roll(m[k], shift, dims=-1)[0].numpy()
                      for k in ("quality", "cos", "sin", "width"))
        det = detect_grasps(q, c, s, w, width_scale=100.0, top_k=1)
        expected += bool(len(det.grasps)) and rectangle_metric(det.grasps, ds.ground_truth(i))
    assert res.correct == expected
    assert res.correct < 10  # shifting must cost something, or the test proves nothing
    assert [it["correct"] for it in res.items].count(True) == expected


def test_subset_and_jacquard_output(jacquard_root, tmp_path):
    prep = Preprocessing(input_size=96, width_scale=100.0)
    ds = open_dataset("jacquard", jacquard_root, prep=prep, cache_dir=tmp_path / "c")
    maps = [ds[i] for i in range(len(ds))]
    out = tmp_path / "sgt.txt"
    res = evaluate(Replay([maps[1], maps[3]]), ds, indices=[1, 3], optimize=False,
                   batch_size=1, jacquard_output=out)
    assert res.total == 2
    lines = out.read_text().splitlines()
    assert len(lines) == 4  # name line + grasp line per image
    name, row = lines[0], lines[1]
    assert name.endswith(ds.object_ids[1]) and name.startswith("0_")
    x, y, theta, w, h = map(float, row.split(";"))
    # the line is in source (1024²) pixels: centre must be inside the image and near a gt
    gt_src = ds.load_raw(1).grasps
    d = np.hypot(gt_src[:, 0] - x, gt_src[:, 1] - y).min()
    assert 0 <= x < 1024 and 0 <= y < 1024 and d < 15
    json.dumps(res.to_dict())


def test_score_grasps_hand_worked():
    from egagrasp.engine.evaluate import score_grasps

    gt = np.array([[100.0, 100.0, 0.0, 40.0, 20.0]])
    # the same rectangle 10 px along its opening: overlap 30×20 of a union 2·800 − 600
    shifted = np.array([[110.0, 100.0, 0.0, 40.0, 20.0]])
    ok, iou = score_grasps(shifted, gt, 0.25, 30.0)
    assert ok and iou == pytest.approx(600 / 1000, abs=1e-3)
    assert score_grasps(shifted, gt, 0.6, 30.0)[0] is False  # IoU 0.6 is not > 0.6
    # turned 40°: over the angle limit, so its IoU does not count at any threshold
    turned = np.array([[100.0, 100.0, np.deg2rad(40), 40.0, 20.0]])
    assert score_grasps(turned, gt, 0.25, 30.0) == (False, 0.0)
    assert score_grasps(turned, gt, 0.25, 45.0)[0] is True
    # of two grasps the one within the angle limit gives the IoU
    ok, iou = score_grasps(np.vstack([turned, shifted]), gt, 0.25, 30.0)
    assert ok and iou == pytest.approx(0.6, abs=1e-3)
    assert score_grasps(np.zeros((0, 5)), gt, 0.25, 30.0) == (False, 0.0)


def test_iou_sweep_counts_match_independent_scoring(cornell_root, tmp_path):
    ds = _dataset(cornell_root, tmp_path)
    maps = [ds[i] for i in range(len(ds))]
    shift = 6  # small enough that some images stay correct at 0.25 but not all at 0.5
    sweep = (0.3, 0.5, 0.7)
    res = evaluate(Replay(maps, shift), ds, optimize=False, batch_size=4, iou_sweep=sweep)
    assert list(res.by_iou) == ["0.25", "0.3", "0.5", "0.7"]
    assert res.by_iou["0.25"] == res.correct
    for t in (0.25, *sweep):
        expected = sum(rectangle_metric(np.array(it["grasps"][:1]), ds.ground_truth(it["index"]),
                                        iou_threshold=t) for it in res.items)
        assert res.by_iou[f"{t:g}"] == expected, t
    counts = list(res.by_iou.values())
    assert counts == sorted(counts, reverse=True) and counts[0] > counts[-1]
    # a stricter angle limit is applied to the sweep too
    strict = evaluate(Replay(maps, shift), ds, optimize=False, angle_threshold_deg=5.0,
                      iou_sweep=sweep)
    assert all(strict.by_iou[k] <= res.by_iou[k] for k in res.by_iou)


@pytest.mark.parametrize("kw", [{"iou_threshold": 1.0}, {"iou_sweep": (0.3, -0.1)},
                                {"angle_threshold_deg": 0.0}, {"angle_threshold_deg": 120.0}])
def test_bad_thresholds_are_refused(cornell_root, tmp_path, kw):
    ds = _dataset(cornell_root, tmp_path)
    with pytest.raises(ValueError, match="threshold"):
        evaluate(Replay([]), ds, optimize=False, **kw)


def test_frames_beyond_the_trained_tilts_are_counted_and_warned(tmp_path):
    """Camera-aware evaluation records each frame's fitted tilt; with the packaged default
    (trained at 0–60°) frames of a 70°-tilted camera are counted in ``view_warning``, those
    of a 30° one are not."""
    pytest.importorskip("pybullet")
    from egagrasp import models
    from egagrasp.cli.main import main

    model = models.load("ggcnn2-dr")
    got = {}
    for tilt in (30, 70):
        root = tmp_path / f"t{tilt}"
        assert main(["capture", "--camera", "sim", "--sim-tilt", str(tilt), "--sim-layout",
                     "isolated", "--count", "2", "--out", str(root), "--json"]) == 0
        for k in range(2):  # one hand label per frame: what is scored does not matter here
            (root / f"frame_{k:06d}_grasps.txt").write_text("112.0;112.0;0.0;30.0;10.0\n")
        res = evaluate(model, open_dataset("folder", root, prep=model.preprocessing,
                                           cache=False), preprocessing=model.preprocessing)
        got[tilt] = res
        assert [it["tilt_deg"] for it in res.items] == pytest.approx([tilt, tilt], abs=1.5)
    assert got[30].view_warning is None
    assert got[70].view_warning.startswith("2 of 2 frame(s) are seen from a camera tilted "
                                           "beyond the 0–60°")
