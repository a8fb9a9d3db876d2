"""Augmentation moves the labels exactly with the pixels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egagrasp.data import FolderDataset
from egagrasp.data.augment import Augmentation, apply_affine, random_affine, view_affine
from egagrasp.grasp import geometry
from egagrasp.preprocessing import Preprocessing


def blob_centre_and_axis(img: np.ndarray, background: float) -> tuple[float, float, float]:
    """Intensity-weighted centre (x, y) and principal-axis angle (project convention)."""
    w = np.clip(img.astype(np.float64) - background, 0, None)
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    m = w.sum()
    cx, cy = (w * xs).sum() / m, (w * ys).sum() / m
    cxx = (w * (xs - cx) ** 2).sum() / m
    cyy = (w * (ys - cy) ** 2).sum() / m
    cxy = (w * (xs - cx) * (ys - cy)).sum() / m
    axis = 0.5 * math.atan2(2 * cxy, cxx - cyy)  # image coordinates, y down
    return cx, cy, float(geometry.wrap_angle(-axis))


def synthetic(size=200, g=(90.3, 110.6, 0.5, 40.0, 14.0)):
    grasp = np.array([g])
    img = np.full((size, size), 10.0, np.float32)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    d, n = geometry.opening_axis(grasp[:, 2])[0], np.array([math.sin(g[2]), math.cos(g[2])])
    along = (xx - g[0]) * d[0] + (yy - g[1]) * d[1]
    across = (xx - g[0]) * n[0] + (yy - g[1]) * n[1]
    img[(np.abs(along) <= g[3] / 2) & (np.abs(across) <= g[4] / 2)] = 200.0
    return img, grasp


@pytest.mark.parametrize("rotation", ["quarter", "any"])
def test_affine_moves_grasps_with_the_blob(rotation):
    img, grasp = synthetic()
    rng = np.random.default_rng(1)
    aug = Augmentation(rotation=rotation, zoom=(0.7, 1.0))
    for _ in range(8):
        m = random_affine(rng, 200, aug)
        out = apply_affine(m, 200, depth=img, grasps=grasp)
        g = out["grasps"][0]
        corners = geometry.to_polygons(g)[0]
        if corners.min() < 2 or corners.max() > 197:
            continue  # blob left the view
        cx, cy, axis = blob_centre_and_axis(out["depth"], 10.0)
        assert abs(cx - g[0]) < 0.25 and abs(cy - g[1]) < 0.25  # brief: < 1 px
        assert geometry.angle_difference(axis, g[2]) < math.radians(2)
        zoom = 1 / math.hypot(m[0, 0], m[0, 1])
        assert g[3] == pytest.approx(40.0 / zoom) and g[4] == pytest.approx(14.0 / zoom)


def test_view_affine_conventions():
    m = view_affine(101, angle=math.pi / 2)
    # counter-clockwise on screen: a point right of the centre moves up
    assert np.allclose(m @ [60.0, 50.0, 1.0], [50.0, 40.0])
    g = geometry.transform(np.array([[60.0, 50.0, 0.0, 10.0, 4.0]]), m)
    assert geometry.angle_difference(g[0, 2], math.pi / 2) < 1e-9  # turned by 90°
    z = view_affine(101, zoom=0.5, shift=(10.0, 0.0))
    assert np.allclose(z @ [60.0, 50.0, 1.0], [50.0, 50.0])  # shifted centre → centre
    rng = np.random.default_rng(0)
    for _ in range(50):  # quarter rotations + translation keep the view inside the crop
        m = random_affine(rng, 224)
        corners = np.array([[0, 0, 1], [223, 0, 1], [0, 223, 1], [223, 223, 1]], float)
        inv = np.linalg.inv(np.vstack([m, [0, 0, 1]]))[:2]
        src = corners @ inv.T
        assert src.min() > -0.5 - 1e-6 and src.max() < 223.5 + 1e-6


def test_dataset_augmentation_is_exact(tmp_path, write_folder_item):
    """Through the dataset (cache, context margin, window): the bright rectangle of a
    synthetic image stays under its grasp for random rotations/zooms/crops."""
    g = np.array([[170.4, 150.7, 0.3, 48.0, 18.0]])
    write_folder_item(tmp_path / "data" / "obj", "0_obj", g)
    prep = Preprocessing(input_size=128, rgb_norm="none")
    for rotation in ("quarter", "any"):
        ds = FolderDataset(tmp_path / "data", prep, augment=Augmentation(rotation=rotation),
                           cache_dir=tmp_path / "cache")
        checked = 0
        for seed in range(30):
            rgb, depth, grasps, _ = ds.view(0, np.random.default_rng(seed))
            c = geometry.to_polygons(grasps)[0]
            if c.min() < 2 or c.max() > 125:
                continue
            cx, cy, axis = blob_centre_and_axis(rgb[..., 0], 20.0)
            # measured ≤ 0.07 px; < 0.25 catches any half-pixel convention slip (brief: < 1 px)
            assert abs(cx - grasps[0, 0]) < 0.25 and abs(cy - grasps[0, 1]) < 0.25, (rotation, seed)
            assert geometry.angle_difference(axis, grasps[0, 2]) < math.radians(1.5)
            # the depth bump moved identically
            dx, dy, _ = blob_centre_and_axis(1.0 - depth, 0.0)
            assert abs(dx - cx) < 0.25 and abs(dy - cy) < 0.25
            checked += 1
        assert checked >= 5


def test_augmentation_seeding(tmp_path, write_folder_item):
    g = np.array([[160.0, 160.0, 0.3, 48.0, 18.0]])
    write_folder_item(tmp_path / "data" / "obj", "0_obj", g)
    ds = FolderDataset(tmp_path / "data", augment=True, cache_dir=tmp_path / "cache", seed=3)
    a = ds.sample(0, np.random.default_rng(7))["x"]
    b = ds.sample(0, np.random.default_rng(7))["x"]
    assert (a == b).all()
    draws = {ds[0]["quality"].sum().item() for _ in range(6)}
    assert len(draws) > 1  # the dataset's own generator moves on
    ds2 = FolderDataset(tmp_path / "data", augment=True, cache_dir=tmp_path / "cache", seed=3)
    ds3 = FolderDataset(tmp_path / "data", augment=True, cache_dir=tmp_path / "cache", seed=3)
    assert (ds2[0]["x"] == ds3[0]["x"]).all()  # same seed, same first draw
    with pytest.raises(ValueError, match="rotation"):
        Augmentation(rotation="sometimes")
    with pytest.raises(ValueError, match="zoom"):
        Augmentation(zoom=(0.5, 1.5))


def test_workers_draw_different_augmentations(tmp_path, write_folder_item):
    """Each DataLoader worker reseeds (a dataset copied into workers must not repeat the
    same random stream in each of them)."""
    import torch

    g = np.array([[160.0, 160.0, 0.3, 48.0, 18.0]])
    write_folder_item(tmp_path / "data" / "obj", "0_obj", g)
    ds = FolderDataset(tmp_path / "data", Preprocessing(input_size=64), augment=True,
                       cache_dir=tmp_path / "cache")
    ds.warm_cache()
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(ds, [0, 0, 0, 0]),
                                         batch_size=1, num_workers=2,
                                         generator=torch.Generator().manual_seed(0))
    xs = [b["x"] for b in loader]  # worker 0 gives items 0, 2; worker 1 gives 1, 3
    assert not torch.equal(xs[0], xs[1])
    again = [b["x"] for b in torch.utils.data.DataLoader(
        torch.utils.data.Subset(ds, [0, 0, 0, 0]), batch_size=1, num_workers=2,
        generator=torch.Generator().manual_seed(0))]
    assert all(torch.equal(a, b) for a, b in zip(xs, again, strict=True))  # reproducible


def test_colour_jitter_keeps_grey_grey_and_changes_colour_within_its_bounds():
    from egagrasp.data.augment import colour_jitter

    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    assert colour_jitter(img, rng, 0.0) is img  # strength 0: unchanged
    out = [colour_jitter(img, np.random.default_rng(k), 1.0) for k in range(20)]
    assert all(o.shape == img.shape and o.dtype == np.uint8 for o in out)
    assert len({o.tobytes() for o in out}) == 20  # a different draw per seed
    # the same seed, the same image
    assert np.array_equal(colour_jitter(img, np.random.default_rng(3), 1.0), out[3])
    # a mid-grey image stays (nearly) grey: hue and saturation act on chroma only; the
    # channel gains (±10 %) and noise (σ ≤ 4) are all that may pull the channels apart
    grey = np.full((64, 64, 3), 128, np.uint8)
    for k in range(10):
        g = colour_jitter(grey, np.random.default_rng(k), 1.0).astype(float)
        spread = np.abs(g.mean((0, 1)) - g.mean()).max()
        assert spread <= 0.1 * 1.4 * 1.4 * 128 + 2
    # brightness: the mean moves by at most the gains' product (×0.6 … ×1.4, ×1.1)
    m = img.astype(float).mean()
    for o in out:
        assert 0.6 * 0.9 * m - 8 <= o.astype(float).mean() <= min(255, 1.4 * 1.4 * 1.1 * m)


def test_the_training_crop_options_are_augmentation_options_and_checked():
    """``crop_anywhere``, ``colour_dropout`` and ``colour_jitter`` are :class:`Augmentation`
    fields (issue 25: no longer preprocessing); out-of-range values fail with their name."""
    from egagrasp.data.augment import LEGACY_EXTRA_KEYS, split_legacy_extra

    aug = Augmentation(crop_anywhere=1, colour_dropout=0.25, colour_jitter=2)
    assert (aug.crop_anywhere, aug.colour_dropout, aug.colour_jitter) == (1.0, 0.25, 2.0)
    assert {k: aug.to_dict()[k] for k in LEGACY_EXTRA_KEYS} == {
        "crop_anywhere": 1.0, "colour_dropout": 0.25, "colour_jitter": 2.0}
    assert Augmentation() == Augmentation(crop_anywhere=0.0, colour_dropout=0, colour_jitter=0)
    for bad in ({"crop_anywhere": 1.5}, {"colour_dropout": -0.1}, {"colour_jitter": -1},
                {"crop_anywhere": True}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Augmentation(**bad)
    # how files written before the move are read
    kept, moved = split_legacy_extra({"crop_anywhere": 0.5, "colour_jitter": 1.0, "other": 3})
    assert kept == {"other": 3} and moved == {"crop_anywhere": 0.5, "colour_jitter": 1.0}
