"""Jacquard samples and generic Jacquard-format folders."""

from __future__ import annotations

import numpy as np
import pytest

from egagrasp.data import FolderDataset, JacquardDataset, LabelWarning, open_dataset
from egagrasp.errors import DatasetError
from egagrasp.grasp import geometry
from egagrasp.preprocessing import Preprocessing


def test_real_samples_load_with_all_grasps(jacquard_root, tmp_path):
    ds = JacquardDataset(jacquard_root, cache_dir=tmp_path)
    files = sorted(jacquard_root.glob("*/*_grasps.txt"))
    assert len(ds) == len(files) == 5
    for i, f in enumerate(files):
        n_lines = sum(1 for ln in f.read_bytes().split(b"\n") if ln.strip())
        assert len(ds.items[i].grasps) == n_lines, f
        assert ds.object_ids[i] == f.parent.name
        assert ds.item_ids[i] == f"{f.parent.name}/{f.name[:-len('_grasps.txt')]}"
    assert sum(ds.skipped.values()) == 0
    item = ds[0]
    assert item["x"].shape == (4, 224, 224) and item["quality"].sum() > 0
    w = ds.window(0)
    assert (w.x0, w.y0, w.size) == (0, 0, 1024)  # the full image
    g = ds.ground_truth(0)
    raw = ds.items[0].grasps
    np.testing.assert_allclose(g[:, :2], (raw[:, :2] + 0.5) * 224 / 1024 - 0.5)
    np.testing.assert_allclose(g[:, 3], raw[:, 3] * 224 / 1024)
    assert (g[:, :2] >= 0).all() and (g[:, :2] < 224).all()


def test_stereo_depth_holes_are_filled(jacquard_root, tmp_path):
    ds = JacquardDataset(jacquard_root, depth="stereo", cache_dir=tmp_path)
    raw = ds.load_raw(0)
    assert np.isnan(raw.depth).any()  # the −1 holes of the stereo depth
    x = ds[0]["x"].numpy()
    assert np.isfinite(x).all() and -1 <= x[0].min() and x[0].max() <= 1
    assert raw.mask is not None and raw.mask.dtype == bool and raw.mask.any()
    with pytest.raises(ValueError, match="depth"):
        JacquardDataset(jacquard_root, depth="lidar")


def test_folder_dataset_and_bad_lines(tmp_path, write_folder_item):
    g = np.array([[100.0, 120.0, 0.2, 40.0, 15.0], [200.0, 180.0, -0.7, 30.0, 10.0]])
    write_folder_item(tmp_path / "sim" / "mug", "0_mug", g)
    write_folder_item(tmp_path / "sim" / "mug", "1_mug", g[:1])
    write_folder_item(tmp_path / "sim" / "box", "0_box", g[1:])
    bad = tmp_path / "sim" / "box" / "0_box_grasps.txt"
    bad.write_text(bad.read_text() + "1;2;nan;4;5\r\n1;2;3\r\n", newline="")
    write_folder_item(tmp_path / "sim" / "can", "0_can", g)
    (tmp_path / "sim" / "can" / "0_can_grasps.txt").write_text("")
    with pytest.warns(LabelWarning) as rec:
        ds = open_dataset("folder", tmp_path / "sim", cache_dir=tmp_path / "cache")
    assert len(rec) == 2
    assert ds.object_ids == ["box", "mug", "mug"]
    assert ds.item_ids == ["box/0_box", "mug/0_mug", "mug/1_mug"]
    assert dict(ds.skipped) == {"nan_label": 1, "malformed_label": 1, "empty_file": 1,
                                "image_without_grasps": 1}
    np.testing.assert_allclose(ds.items[1].grasps, g, atol=1e-2)  # 2-decimal text
    assert ds.window(0).size == 320  # full short side
    s = ds[1]
    gt = ds.ground_truth(1)
    q = s["quality"][0].numpy()
    assert q[np.round(gt[:, 1]).astype(int), np.round(gt[:, 0]).astype(int)].all()
    # width target = opening / width_scale at the centre
    w = s["width"][0].numpy()[int(round(gt[0, 1])), int(round(gt[0, 0]))]
    assert w == pytest.approx(gt[0, geometry.OPENING] / ds.prep.width_scale, rel=1e-5)


def test_folder_missing_and_not_found(tmp_path, write_folder_item):
    with pytest.raises(DatasetError, match=r"dataset not found at .*nowhere.*_grasps\.txt"):
        JacquardDataset(tmp_path / "nowhere")
    g = np.array([[100.0, 120.0, 0.2, 40.0, 15.0]])
    write_folder_item(tmp_path / "sim" / "a", "0_a", g)
    (tmp_path / "sim" / "a" / "0_a_perfect_depth.tiff").rename(
        tmp_path / "sim" / "a" / "0_a_depth.tiff")  # plain _depth.tiff is accepted too
    write_folder_item(tmp_path / "sim" / "b", "0_b", g)
    (tmp_path / "sim" / "b" / "0_b_RGB.png").unlink()
    with pytest.warns(LabelWarning, match="0_b_RGB.png"):
        ds = FolderDataset(tmp_path / "sim", cache_dir=tmp_path / "cache")
    assert ds.item_ids == ["a/0_a"] and ds.skipped["image_missing_rgb"] == 1
    d = FolderDataset(tmp_path / "sim", Preprocessing(channels="d"), cache_dir=tmp_path / "c")
    assert len(d) == 2 and d[1]["x"].shape == (1, 224, 224)


def test_folder_dataset_follows_linked_folders_once(tmp_path, write_folder_item):
    """A dataset put together from linked folders (ROOT/a → elsewhere) reads them as one; a
    link back up the tree is not followed round."""
    g = np.array([[100.0, 120.0, 0.2, 40.0, 15.0]])
    write_folder_item(tmp_path / "gen1" / "a", "0_a", g)
    write_folder_item(tmp_path / "gen2" / "b", "0_b", g)
    (tmp_path / "set").mkdir()
    (tmp_path / "set" / "one").symlink_to(tmp_path / "gen1", target_is_directory=True)
    (tmp_path / "set" / "two").symlink_to(tmp_path / "gen2", target_is_directory=True)
    (tmp_path / "gen2" / "b" / "loop").symlink_to(tmp_path / "set", target_is_directory=True)
    ds = FolderDataset(tmp_path / "set", cache_dir=tmp_path / "cache")
    assert ds.item_ids == ["one/a/0_a", "two/b/0_b"]
    assert ds.object_ids == ["a", "b"]


def test_an_item_whose_labels_leave_its_view_trains_without_positives(tmp_path):
    """A generated view (clutter-b scene 45, view 1: a D435 53.6° from vertical, 0.39 m above
    the table) whose one label sits on a stereo-depth artefact 13.7 cm above the support:
    carried into the top-down view its angle and opening are not finite, so it has no label
    there. It trains as a label-free crop of the view's centre, counted and said once,
    instead of stopping the run ("crop='gt' needs at least one ground-truth grasp")."""
    from pathlib import Path

    from egagrasp.data.io import LabelWarning

    root = Path(__file__).parent / "samples" / "label_off_view"
    prep = Preprocessing(view="topdown", depth_norm="height", channels="d", input_size=112,
                         resolution=0.0025, width_scale=64.0, ground="local")
    ds = FolderDataset(root, prep=prep, depth="stereo", augment=True, cache=False)
    assert len(ds) == 1 and len(ds.items[0].grasps) == 1
    assert len(ds.topdown_grasps(0)) == 0
    with pytest.warns(LabelWarning, match="none of its labels maps into"):
        sample = ds[0]
    assert tuple(sample["x"].shape[-2:]) == (112, 112)
    assert float(sample["quality"].sum()) == 0.0  # no positive anywhere in the crop
    ds[0]
    assert ds.skipped["labels_not_in_view"] == 1
