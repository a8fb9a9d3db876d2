"""Training's top-down build refuses absurd intrinsics with the shared words (issue 24).

A folder dataset of a camera-aware model (``ggcnn2-dr``: view='topdown') builds each item's
top-down view from the frame's camera file.  A camera file with fx = 1e-6 px or cx = -5000
must be refused as every other entry point refuses it (:func:`egagrasp.data.checks.
check_intrinsics`: ``fx = 1e-06 px is implausible``, ``cx = -5000 is outside the image``),
as a DatasetError naming the file, which training's guard skips and counts by reason —
not a 925-PiB allocation (fx) or a view built from a principal point 5000 px off (cx).
Real files in ``tmp_path``: the shared tabletop frame at half size.
"""

from __future__ import annotations

import json

import pytest

from egagrasp import models
from egagrasp.data import open_dataset
from egagrasp.data.guard import SkipUnreadable
from egagrasp.errors import DatasetError

CASES = {
    "fx 1e-6": ({"fx": 1e-6, "fy": 1e-6}, "fx", "fx = 1e-06 px is implausible"),
    "cx -5000": ({"cx": -5000.0}, "cx", "cx = -5000 is outside the image"),
}


@pytest.fixture(scope="module")
def prep():
    return models.load("ggcnn2-dr").preprocessing


@pytest.fixture
def folder(tabletop_dir, tmp_path):
    """One labelled frame (frame folder layout) with its own camera file."""
    from egagrasp.bench.label import make_frames

    out = tmp_path / "frames"
    make_frames(tabletop_dir, out, n=1, size=(640, 360))
    (out / "frame_000000_grasps.txt").write_text("320.0;180.0;0.0;40.0;20.0\n")
    cam = json.loads((out / "camera.json").read_text())
    (out / "frame_000000_camera.json").write_text(json.dumps(cam))
    return out


def _camera(folder, changes):
    path = folder / "frame_000000_camera.json"
    cam = json.loads(path.read_text())
    cam.update(changes)
    path.write_text(json.dumps(cam))
    return path


def test_a_plausible_camera_builds_the_item(folder, prep):
    """Control: the same frame with its real intrinsics builds."""
    assert prep.view == "topdown"
    ds = open_dataset("folder", folder, prep=prep, cache=False)
    sample = ds[0]
    assert tuple(sample["x"].shape[-2:]) == (prep.input_size, prep.input_size)


@pytest.mark.parametrize("case", list(CASES))
def test_absurd_intrinsics_are_refused_naming_the_file(case, folder, prep):
    changes, field, words = CASES[case]
    cam = _camera(folder, changes)
    ds = open_dataset("folder", folder, prep=prep, cache=False)
    with pytest.raises(DatasetError) as err:
        ds[0]
    msg = str(err.value)
    assert words in msg, msg
    assert cam.name in msg, msg  # the camera file at fault is named
    # training's guard skips the item and counts it as every entry point does
    bad = SkipUnreadable(ds)[0]["skipped"]
    assert bad.reason == "intrinsics_implausible" and words in bad.message, bad
