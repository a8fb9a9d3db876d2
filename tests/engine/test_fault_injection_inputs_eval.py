"""Fault injection, ``evaluate``'s frame protocol and ``train``'s final test (issue 24): a
readable depth file with no valid pixel (and the other depth faults) in a copy of the real
samples is skipped and counted by reason, as the crop protocol and training already did —
before, it stopped ``evaluate`` (exit status 2) and the final test of ``train`` (no
results.json).  The camera-aware default ``ggcnn2-dr`` runs the frame protocol; the clean
copy is the control."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import tifffile

from egagrasp import models
from egagrasp.cli.main import main
from egagrasp.data import open_dataset
from egagrasp.engine.config import TrainConfig
from egagrasp.engine.evaluate import evaluate
from egagrasp.engine.train import split_indices, train

pytestmark = pytest.mark.fault

VICTIM = "pcd0110"  # the Cornell image each case damages
OTHERS = ("pcd0100", "pcd0145")  # two clean ones scored next to it


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*cneg.txt"))
    for p in dst.rglob("*"):
        p.chmod(0o644 if p.is_file() else 0o755)
    return dst


def _rewrite(path: Path, f) -> None:
    tifffile.imwrite(path, f(tifffile.imread(path)).astype(np.float32))


#: case → (damage(depth tiff), the reason counted, words of the warning)
CASES = {
    "a readable depth of zeros": (
        lambda p: _rewrite(p, np.zeros_like), "depth_without_pixels", "has no valid pixel"),
    "all-NaN depth": (
        lambda p: _rewrite(p, lambda d: np.full_like(d, np.nan)), "depth_without_pixels",
        "has no valid pixel"),
    "depth in millimetres": (
        lambda p: _rewrite(p, lambda d: d * 1000), "depth_implausible",
        "looks like millimetres"),
    "depth a constant 1e30": (
        lambda p: _rewrite(p, lambda d: np.full_like(d, 1e30)), "depth_implausible",
        "is implausible"),
    "truncated depth TIFF": (
        lambda p: p.write_bytes(p.read_bytes()[:3000]), "unreadable_file", "truncated"),
    "zero-byte depth TIFF": (
        lambda p: p.write_bytes(b""), "unreadable_file", "empty file (0 bytes)"),
}


@pytest.fixture(scope="module")
def default_model():
    model = models.load("ggcnn2-dr")
    assert model.preprocessing.view == "topdown"  # evaluate runs the frame protocol
    return model


def _evaluate(root: Path, model):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = open_dataset("cornell", root, prep=model.preprocessing, augment=False,
                          cache=False)
        # the victim and two clean frames (a file the scan already refuses is not an item)
        idx = [i for i, it in enumerate(ds.item_ids)
               if any(name in str(it) for name in (VICTIM, *OTHERS))]
        res = evaluate(model, ds, idx)
    return res, [str(w.message) for w in caught]


def test_the_clean_frames_are_all_scored(cornell_root, tmp_path, default_model):
    res, _ = _evaluate(_copy(cornell_root, tmp_path / "cornell"), default_model)
    assert res.total == 3 and res.skipped == {} and res.skipped_items == []


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_depth_file_is_skipped_and_counted_by_the_frame_protocol(
        case, cornell_root, tmp_path, default_model):
    damage, reason, words = CASES[case]
    root = _copy(cornell_root, tmp_path / "cornell")
    damage(root / "01" / f"{VICTIM}d.tiff")
    res, messages = _evaluate(root, default_model)
    assert res.total == 2, (case, res.skipped)  # the two clean frames, never 2 of 3
    assert res.skipped == {reason: 1}, (case, res.skipped)
    assert sum(words in m and VICTIM in m for m in messages) == 1, messages
    if res.skipped_items:  # skipped on load (a zero-byte file is refused by the scan)
        (item,) = res.skipped_items
        assert item["reason"] == reason and f"{VICTIM}d.tiff" in item["message"], item


#: a Jacquard item's own ``<prefix>_camera.json`` → (its content, reason, words)
CAMERA_CASES = {
    "cx = -5000": ('{"width": 1024, "height": 1024, "fx": 1890, "fy": 1890, "cx": -5000, '
                   '"cy": 511.5}', "intrinsics_implausible", "cx = -5000 is outside the image"),
    "fx = fy = 1e-6": ('{"width": 1024, "height": 1024, "fx": 1e-6, "fy": 1e-6, "cx": 511.5, '
                       '"cy": 511.5}', "intrinsics_implausible", "fx = 1e-06 px is implausible"),
    "a JSON list": ("[1890, 1890, 511.5, 511.5]", "unreadable_file", "lack"),
    "not JSON": ('{"fx": 1890,', "unreadable_file", "cannot read camera file"),
}


@pytest.mark.parametrize("case", list(CAMERA_CASES))
def test_a_bad_camera_file_is_skipped_and_counted_by_the_frame_protocol(
        case, jacquard_root, tmp_path, default_model):
    content, reason, words = CAMERA_CASES[case]
    root = _copy(jacquard_root, tmp_path / "jacquard")
    folder = sorted(p for p in root.iterdir() if p.is_dir())[0]
    (folder / f"0_{folder.name}_camera.json").write_text(content)
    ds = open_dataset("jacquard", root, prep=default_model.preprocessing, augment=False,
                      cache=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = evaluate(default_model, ds, [0, 1])
    assert res.total == 1 and res.skipped == {reason: 1}, (case, res.skipped)
    (item,) = res.skipped_items
    assert words in item["message"] and folder.name in item["message"], item
    assert sum(words in str(w.message) for w in caught) == 1


def test_the_cli_skips_and_counts_instead_of_stopping(cornell_root, tmp_path, capsys):
    root = _copy(cornell_root, tmp_path / "cornell")
    CASES["a readable depth of zeros"][0](root / "01" / f"{VICTIM}d.tiff")
    with pytest.warns(UserWarning, match=f"{VICTIM}d.tiff has no valid pixel"):
        rc = main(["evaluate", "--dataset", "cornell", "--root", str(root), "--json"])
    c = capsys.readouterr()
    assert rc == 0, c.err
    out = json.loads(c.out)
    assert out["total"] == 9 and out["skipped"] == {"depth_without_pixels": 1}, out
    assert out["skipped_items"][0]["reason"] == "depth_without_pixels"


def test_train_writes_its_results_when_a_test_frame_has_no_valid_depth(cornell_root,
                                                                        tmp_path):
    """A camera-aware model's final test runs the frame protocol: the damaged frame of the
    test split is skipped and counted in results.json (training never read it)."""
    root = _copy(cornell_root, tmp_path / "cornell")
    cfg = TrainConfig(dataset="cornell", root=str(root), model="ggcnn2", input_size=64,
                      folds=5, batch_size=4, epochs=1, lr=1e-3, num_workers=0,
                      out=str(tmp_path / "run"), cache_dir=str(tmp_path / "cache"),
                      progress=False, tensorboard=False,
                      preprocessing={"view": "topdown", "depth_norm": "height",
                                     "channels": "d"})
    ds = open_dataset("cornell", root, cache=False)
    _, _, test = split_indices(cfg, ds)
    victim = Path(ds.items[int(test[0])].depth)
    CASES["a readable depth of zeros"][0](victim)
    with pytest.warns(UserWarning, match=victim.name):
        result = train(cfg)
    results = json.loads((result.run_dir / "results.json").read_text())
    assert results["skipped"] == {"depth_without_pixels": 1}, results["skipped"]
    (item,) = results["skipped_items"]
    assert item["reason"] == "depth_without_pixels" and victim.name in item["message"]
    assert results["test"]["total"] == len(test) - 1
