"""Cornell loading on the real samples, malformed labels, object ids, depth generation."""

from __future__ import annotations

import argparse
import shutil
import warnings

import numpy as np
import pytest
import torch

from egagrasp.data import CornellDataset, LabelWarning, make_input, open_dataset
from egagrasp.data.cornell import CORNELL_CROP_SIZE, generate_cornell_depth
from egagrasp.errors import DatasetError
from egagrasp.preprocessing import Preprocessing


def test_real_samples_load_with_all_rectangles(cornell_root, tmp_path, count_valid_rectangles):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the real samples are clean: no warning at all
        ds = CornellDataset(cornell_root, cache_dir=tmp_path)
    files = sorted((cornell_root / "01").glob("pcd*cpos.txt"))
    assert len(ds) == len(files) == 10
    assert ds.item_ids[0] == "01/pcd0100" and ds.item_ids[-1] == "01/pcd0145"
    for i, f in enumerate(files):
        assert len(ds.items[i].grasps) == count_valid_rectangles(f), f
        assert len(ds.ground_truth(i)) == count_valid_rectangles(f)
    assert sum(ds.skipped.values()) == 0
    assert ds.prep.crop_size == CORNELL_CROP_SIZE["center"] == 360


def test_item_contract(cornell_root, tmp_path):
    ds = CornellDataset(cornell_root, cache_dir=tmp_path)
    item = ds[3]
    assert set(item) == {"x", "quality", "cos", "sin", "width", "index"}
    assert item["x"].shape == (4, 224, 224) and item["x"].dtype == torch.float32
    for k in ("quality", "cos", "sin", "width"):
        assert item[k].shape == (1, 224, 224) and item[k].dtype == torch.float32
    assert item["index"] == 3 and item["quality"].sum() > 0
    assert 0 <= item["width"].min() and item["width"].max() <= 1
    # the un-augmented input is exactly what inference computes from the raw files
    raw = ds.load_raw(3)
    assert raw.rgb.dtype == np.uint8 and raw.rgb.shape == (480, 640, 3)
    assert raw.depth.dtype == np.float32 and raw.depth.shape == (480, 640)
    inp = make_input(raw.rgb, raw.depth, ds.prep)
    x, win = inp.tensor(), inp.window
    np.testing.assert_allclose(item["x"].numpy(), x, atol=1e-6)
    np.testing.assert_allclose(ds.ground_truth(3), win.to_network(raw.grasps), atol=1e-9)
    for kw, c in ((dict(channels="d"), 1), (dict(channels="rgb"), 3), (dict(input_size=96), 4)):
        d = CornellDataset(cornell_root, Preprocessing(**kw), cache_dir=tmp_path)
        s = d.prep.input_size
        assert d[0]["x"].shape == (c, s, s) and d[0]["quality"].shape == (1, s, s)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    assert batch["x"].shape == (4, 4, 224, 224) and batch["index"].tolist() == [0, 1, 2, 3]


@pytest.mark.parametrize("crop", ["center", "gt"])
def test_ground_truth_inside_the_network_image(cornell_root, tmp_path, crop):
    ds = CornellDataset(cornell_root, Preprocessing(crop=crop), cache_dir=tmp_path)
    assert ds.prep.crop_size == CORNELL_CROP_SIZE[crop]
    for i in range(len(ds)):
        g = ds.ground_truth(i)
        assert (g[:, :2] >= 0).all() and (g[:, :2] <= 223).all(), ds.item_ids[i]
        # the target maps mark every rectangle centre
        q = ds[i]["quality"][0].numpy()
        assert q[np.round(g[:, 1]).astype(int), np.round(g[:, 0]).astype(int)].all()
    if crop == "gt":  # the crop is centred on the labels: their mean is the centre ± rounding
        g = ds.ground_truth(0)
        assert np.abs(g[:, :2].mean(axis=0) - 111.5).max() <= 1.0


def test_malformed_labels_warn_once_per_file_and_are_counted(cornell_copy, tmp_path):
    d = cornell_copy / "01"
    good = (d / "pcd0100cpos.txt").read_text()
    (d / "pcd0100cpos.txt").write_text(good + "NaN 300\n301 302\n303 304\n305 306\n")
    (d / "pcd0105cpos.txt").write_text(good + "1 2\n3 4\n5 6\n7\n")  # 7 numbers
    (d / "pcd0110cpos.txt").write_text("")  # empty
    with pytest.warns(LabelWarning) as rec:
        ds = CornellDataset(cornell_copy, cache_dir=tmp_path / "cache")
    messages = [str(r.message) for r in rec]
    assert len(messages) == 3
    for name in ("pcd0100cpos.txt", "pcd0105cpos.txt", "pcd0110cpos.txt"):
        assert sum(name in m for m in messages) == 1
    assert len(ds) == 2 and ds.item_ids == ["01/pcd0100", "01/pcd0105"]
    assert dict(ds.skipped) == {"nan_label": 1, "malformed_label": 1, "empty_file": 1,
                                "image_without_grasps": 1}
    assert len(ds.items[0].grasps) == len(ds.items[1].grasps) == 4
    ds[0], ds[1]  # noqa: B018 - loads fine


def test_missing_root_and_empty_root(tmp_path):
    with pytest.raises(DatasetError, match=r"dataset not found at .*nowhere.*pcd\*cpos\.txt"):
        CornellDataset(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="empty: expected pcd"):
        CornellDataset(tmp_path / "empty")
    with pytest.raises(ValueError, match="unknown dataset kind 'coco'"):
        open_dataset("coco", tmp_path)


def test_files_directly_in_root_and_missing_depth(cornell_copy, tmp_path):
    flat = tmp_path / "flat"
    shutil.copytree(cornell_copy / "01", flat)
    (flat / "pcd0105d.tiff").unlink()
    with pytest.warns(LabelWarning, match="pcd0105d.tiff: missing depth"):
        ds = CornellDataset(flat, cache_dir=tmp_path / "cache")
    assert ds.item_ids == ["pcd0100", "pcd0110"] and ds.skipped["image_missing_depth"] == 1
    rgb_only = CornellDataset(flat, Preprocessing(channels="rgb"), cache_dir=tmp_path / "c2")
    assert len(rgb_only) == 3


def test_object_ids_heuristic_and_z_file(cornell_root, tmp_path):
    ds = CornellDataset(cornell_root, cache_dir=tmp_path)
    assert ds.object_ids[:3] == ["images-0100-0109", "images-0100-0109", "images-0110-0119"]
    assert len(set(ds.object_ids)) == 5
    z = tmp_path / "z.txt"
    z.write_text("".join(f"{n} {n // 15} thing{n // 15} 0 0\n" * 2 for n in range(100, 150)))
    dz = CornellDataset(cornell_root, cache_dir=tmp_path, z_file=z)
    assert dz.object_ids[:4] == ["object-6", "object-7", "object-7", "object-7"]
    assert dz.object_ids[-1] == "object-9"


def test_cornell_depth_from_point_clouds(cornell_copy, tmp_path, monkeypatch, write_pcd):
    from egagrasp.cli import data_cmd

    d = cornell_copy / "01"
    (d / "pcd0110d.tiff").unlink()
    expected = write_pcd(d / "pcd0110.txt")
    # no tiff: the loader reads the point cloud itself
    ds = CornellDataset(cornell_copy, Preprocessing(channels="d"), cache_dir=tmp_path / "c")
    assert ds.items[2].pcd is not None and ds.items[2].depth is None
    raw = ds.load_raw(2).depth
    ok = np.isfinite(expected)
    np.testing.assert_allclose(raw[ok], expected[ok], rtol=1e-5)
    assert ds[2]["x"].shape == (1, 224, 224)
    # the CLI writes tiffs to --out, mirroring sub-folders
    parser = argparse.ArgumentParser()
    data_cmd.add_parser(parser.add_subparsers())
    out = tmp_path / "depth"
    args = parser.parse_args(["data", "cornell-depth", str(cornell_copy), "--out", str(out)])
    assert args.func(args) == 0
    tiff = out / "01" / "pcd0110d.tiff"
    assert tiff.is_file()
    from egagrasp.data.io import read_depth

    made = read_depth(tiff)
    assert np.isfinite(made).all()  # holes inpainted
    np.testing.assert_allclose(made[ok], expected[ok], rtol=1e-5)
    hole = made[1::2, 1::2][100:110, 100:110]  # unobserved pixels ≈ their neighbours
    np.testing.assert_allclose(hole, expected[0::2, 0::2][100:110, 100:110], rtol=0.01)
    ds2 = CornellDataset(cornell_copy, cache_dir=tmp_path / "c", depth_dir=out)
    assert ds2.items[2].depth == tiff
    assert generate_cornell_depth(cornell_copy, out=out) == []  # kept unless overwrite
    # default output next to the source, refused where that folder is not writable
    monkeypatch.setattr("egagrasp.data.cornell._writable", lambda folder: False)
    with pytest.raises(DatasetError, match="--out"):
        generate_cornell_depth(cornell_copy)
    monkeypatch.undo()
    assert generate_cornell_depth(cornell_copy) == [d / "pcd0110d.tiff"]
    with pytest.raises(DatasetError, match="no point clouds"):
        generate_cornell_depth(tmp_path / "depth")


def test_cli_info(cornell_root, capsys):
    from egagrasp.cli import data_cmd

    parser = argparse.ArgumentParser()
    data_cmd.add_parser(parser.add_subparsers())
    args = parser.parse_args(["data", "info", "cornell", str(cornell_root), "--json"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert '"items": 10' in out and '"crop_size": 360' in out
