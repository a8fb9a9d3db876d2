"""Fault injection, the shared input checks themselves (:mod:`egagrasp.data.checks`, issue 24):
every corrupted intrinsics, depth and grasp is refused with its reason and a message naming
the field; the dataset readers (:mod:`egagrasp.data.io`) refuse depth and labels through the
same functions, in the same words; the "something stands on the support" threshold is what
the docs say.  Clean values are the controls."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.data import checks, io

pytestmark = pytest.mark.fault

W, H = 640, 480
GOOD = {"fx": 585.0, "fy": 585.0, "cx": 319.5, "cy": 239.5}

#: case → (changes to GOOD, reason, field, words)
INTRINSICS = {
    "cx -5000": ({"cx": -5000.0}, "intrinsics_implausible", "cx", "cx = -5000 is outside"),
    "cx at the width": ({"cx": 640.0}, "intrinsics_implausible", "cx",
                        "must lie in [-0.5, 639.5] for 640×480"),
    "cy 1e12": ({"cy": 1e12}, "intrinsics_implausible", "cy", "outside the image"),
    "fx 1e-6": ({"fx": 1e-6}, "intrinsics_implausible", "fx", "allowed 128–3200 px"),
    "fy 1e6": ({"fy": 1e6}, "intrinsics_implausible", "fy", "implausible"),
    "fx 0": ({"fx": 0}, "intrinsics_implausible", "fx", "implausible"),
    "fx NaN": ({"fx": math.nan}, "intrinsics_implausible", "fx", "must be a number"),
    "fy inf": ({"fy": math.inf}, "intrinsics_implausible", "fy", "must be a number"),
    "cx a string": ({"cx": "319.5"}, "intrinsics_implausible", "cx", "got '319.5'"),
    "cy True": ({"cy": True}, "intrinsics_implausible", "cy", "got True"),
    "fx missing": ({"fx": None}, "intrinsics_implausible", "fx", "got None"),
    "fx a NumPy NaN": ({"fx": np.float64("nan")}, "intrinsics_implausible", "fx", "got nan"),
    "width of another image": ({"width": 1280}, "size_mismatch", "width",
                               "width = 1280 but the image is 640×480"),
    "height True": ({"height": True}, "size_mismatch", "height", "height = True"),
}


def test_good_intrinsics_pass():
    k = checks.check_intrinsics({**GOOD, "width": W, "height": H, "depth_scale": 0.001}, W, H)
    assert k == CameraIntrinsics(W, H, **GOOD)
    assert checks.check_intrinsics(k, W, H) == k


@pytest.mark.parametrize("case", list(INTRINSICS))
def test_bad_intrinsics_are_refused_naming_the_field(case):
    change, reason, field, words = INTRINSICS[case]
    with pytest.raises(checks.InputError) as e:
        checks.check_intrinsics({**GOOD, **change}, W, H, owner="camera file cam.json",
                                key="camera file cam.json: {}", path="cam.json")
    assert e.value.reason == reason and e.value.field == field, e.value
    msg = str(e.value)
    assert msg.startswith(f"camera file cam.json: {field}") and words in msg, msg
    assert e.value.path == Path("cam.json")


@pytest.mark.parametrize("value", [[1, 2, 3, 4], "fx=585", None, 585.0])
def test_intrinsics_that_are_no_object_are_refused(value):
    with pytest.raises(checks.InputError) as e:
        checks.check_intrinsics(value, W, H)
    assert str(e.value) == ("intrinsics must be an object {fx, fy, cx, cy[, width, height]} "
                            f"(pixels), got {type(value).__name__}")


def _depth(v: float = 0.8) -> np.ndarray:
    d = np.full((H, W), v, np.float32)
    d[100:150, 200:260] = v - 0.05
    return d


#: case → (raw array, scale, reason, words)
DEPTH = {
    "uint8 read as millimetres": (np.full((H, W), 27, np.uint8), 0.001, "depth_implausible",
                                  "integer depth must be 16-bit (device units), got uint8"),
    "bool": (np.ones((H, W), bool), None, "depth_implausible", "must be uint16 or float"),
    "uint16 without a scale": (np.full((H, W), 800, np.uint16), None, "depth_implausible",
                               "needs depth.scale"),
    "uint16 scale 0": (np.full((H, W), 800, np.uint16), 0.0, "depth_implausible",
                       "depth.scale must be metres per unit in (0, 1], got 0.0"),
    "uint16 scale True": (np.full((H, W), 800, np.uint16), True, "depth_implausible",
                          "got True"),
    "float with a scale": (_depth(), 0.001, "depth_implausible", "leave depth.scale out"),
    "float millimetres": (_depth() * 1000, None, "depth_implausible",
                          "looks like millimetres (median 800)"),
    "uint16 in micrometres read as mm": (np.full((H, W), 60000, np.uint16), 0.001,
                                         "depth_implausible", "looks like millimetres"),
    "all zero": (np.zeros((H, W), np.uint16), 0.001, "depth_without_pixels",
                 "has no valid pixel (all 0/NaN)"),
    "all NaN": (np.full((H, W), np.nan, np.float32), None, "depth_without_pixels",
                "has no valid pixel"),
    "all -1 (stereo holes)": (np.full((H, W), -1.0, np.float32), None,
                              "depth_without_pixels", "has no valid pixel"),
    "1e30 fill": (np.full((H, W), 1e30, np.float32), None, "depth_implausible",
                  "median 1e+30 m"),
    "one 1e30 pixel": (np.where(np.eye(H, W, dtype=bool), np.float32(1e30), _depth()), None,
                       "depth_implausible", "nothing above 1000 m"),
    "1 cm": (np.full((H, W), 0.01, np.float32), None, "depth_implausible",
             "median 0.01 m"),
}


def test_good_depth_passes_with_holes_as_nan():
    raw = (_depth() * 1000).astype(np.uint16)
    raw[0, :10] = 0
    d = checks.check_depth(checks.depth_to_metres(raw, 0.001))
    assert d.dtype == np.float32 and np.isnan(d[0, :10]).all()
    assert np.allclose(d[1:], _depth()[1:], atol=1e-6)
    d = checks.check_depth(np.where(np.eye(H, W, dtype=bool), np.float32(-1), _depth()))
    assert np.isnan(d[0, 0]) and d[1, 0] == np.float32(0.8)  # negative = a hole


@pytest.mark.parametrize("case", list(DEPTH))
def test_bad_depth_is_refused_naming_the_image(case):
    raw, scale, reason, words = DEPTH[case]
    with pytest.raises(checks.InputError) as e:
        d = checks.depth_to_metres(raw, scale, "depth d.png", path="d.png")
        checks.check_depth(d, "depth d.png", path="d.png")
    assert e.value.reason == reason, e.value
    msg = str(e.value)  # names the image, or the scale field at fault
    assert words in msg and ("d.png" in msg or msg.startswith("depth.scale ")), msg


def test_a_request_may_not_send_negative_depth():
    with pytest.raises(checks.InputError, match="negative values"):
        checks.check_depth(np.full((H, W), -0.8, np.float32), negative="refuse")


def test_the_dataset_reader_refuses_depth_in_the_same_words(tmp_path):
    d = _depth() * 1000
    with pytest.raises(io.FileError) as e:
        io.check_depth(d, tmp_path / "d.tiff", (0.2, 3.0))
    with pytest.raises(checks.InputError) as f:
        checks.check_depth(d, f"depth {tmp_path / 'd.tiff'}", plausible=(0.2, 3.0),
                           fix="divide by 1000")
    assert str(e.value) == str(f.value) and e.value.reason == f.value.reason
    assert isinstance(e.value, checks.InputError)  # FileError is one


def test_a_frame_is_checked_as_a_whole():
    rgb = np.zeros((H, W, 3), np.uint8)
    _, d, k = checks.check_frame(rgb, _depth(), {**GOOD})
    assert k == CameraIntrinsics(W, H, **GOOD) and d.dtype == np.float32
    for args, reason, words in [
        ((rgb[:240], _depth(), GOOD), "size_mismatch", "rgb is 640×240 but depth is 640×480"),
        ((rgb.astype(np.float32), _depth(), GOOD), "unreadable_file", "rgb must be H×W×3 uint8"),
        ((rgb, _depth()[None], GOOD), "unreadable_file", "one channel"),
        ((rgb, _depth().astype(np.uint16), GOOD), "depth_implausible", "float metres"),
        ((rgb, _depth(), {**GOOD, "cx": -5000}), "intrinsics_implausible", "intrinsics.cx"),
        ((None, None, GOOD), "unreadable_file", "needs rgb or depth"),
    ]:
        with pytest.raises(checks.InputError) as e:
            checks.check_frame(*args)
        assert e.value.reason == reason and words in str(e.value), (words, e.value)


#: grasp (x, y, angle, opening, jaw) → its reason in a 640×480 image ("" = good)
GRASPS = [
    ([320, 240, 0.3, 40, 20], ""),
    ([-60, -40, 0.3, 40, 20], ""),  # a little outside: objects at the border
    ([1e30, 1e30, 0.0, 40, 20], "outside_image"),
    ([320, 240, 0.0, 1e6, 20], "oversized_label"),
    ([320, 240, 0.0, 40, 1e30], "oversized_label"),
    ([5320, 240, 0.0, 40, 20], "outside_image"),
    ([320, 240, math.nan, 40, 20], "nan_label"),
    ([320, math.inf, 0.0, 40, 20], "nan_label"),
    ([320, 240, 0.0, 0.0, 20], "degenerate_label"),
    ([320, 240, 0.0, 40, -1], "degenerate_label"),
]


def test_grasp_reasons_in_one_call():
    g = np.array([x for x, _ in GRASPS], dtype=np.float64)
    assert checks.grasp_reasons(g, (H, W)).tolist() == [r for _, r in GRASPS]
    assert checks.grasp_reasons(g).tolist() == [r if r in ("nan_label", "degenerate_label")
                                               else "" for _, r in GRASPS]
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        checks.grasp_reasons(np.zeros((3, 4)))


@pytest.mark.parametrize("grasp, reason", [g for g in GRASPS if g[1]],
                         ids=[r + str(i) for i, (_, r) in enumerate(GRASPS) if r])
def test_a_bad_grasp_is_refused_naming_it(grasp, reason):
    with pytest.raises(checks.InputError) as e:
        checks.check_grasp(grasp, (H, W), "attempt 3's grasp")
    assert e.value.reason == reason
    assert str(e.value).startswith("attempt 3's grasp is not a valid grasp: ")
    assert "(a 640×480 image)" in str(e.value)


def test_the_label_reader_drops_labels_by_the_same_reasons(tmp_path):
    text = "\n".join(";".join(str(v) for v in (x, y, -math.degrees(a) if math.isfinite(a)
                                                else a, o, j))
                     for (x, y, a, o, j), _ in GRASPS)
    grasps, report = io.parse_jacquard_grasps(text, tmp_path / "g.txt", (H, W))
    want = {r: sum(1 for _, q in GRASPS if q == r) for _, r in GRASPS if r}
    assert dict(report.skipped) == want and len(grasps) == 2


def _table(box_cm: float = 0.0, height_m: float = 0.0, noise: float = 0.0) -> np.ndarray:
    """A 2.5-mm height map of a 60×40 cm table with a box of ``box_cm`` × ``box_cm``."""
    h = np.random.default_rng(0).normal(0, noise, (160, 240)).astype(np.float32)
    n = int(round(box_cm / 0.25))
    h[80 - n // 2:80 - n // 2 + n, 120 - n // 2:120 - n // 2 + n] += height_m
    return h


@pytest.mark.parametrize("box_cm, height_m, noise, expected", [
    (0.0, 0.0, 0.0, False),     # an empty table
    (0.0, 0.0, 0.004, False),   # an empty table, 4-mm noise (of every pixel)
    (3.0, 0.012, 0.0, True),    # a 3×3 cm phone 1.2 cm thick: 9 cm²
    (3.0, 0.012, 0.002, True),
    (2.0, 0.05, 0.0, False),    # 4 cm²: below the 5 cm² an object must cover
    (10.0, 0.008, 0.0, False),  # a 10×10 cm sheet 8 mm thick: not above 1 cm
    (25.0, 0.2, 0.0, True),     # a large box
])
def test_something_stands_on_the_support(box_cm, height_m, noise, expected):
    s = checks.object_above_support(_table(box_cm, height_m, noise), 0.0025)
    assert s.object is expected, s
    assert (s.message is None) is expected
    if not expected:
        assert s.message.startswith("no object above the support: ")
        assert "more than 1 cm above the fitted support and 0.0 cm² has no depth " \
            "reading (need ≥ 5 cm² of either)" in s.message
    allowed = np.zeros((160, 240), bool)  # outside the camera's view / the workspace
    assert not checks.object_above_support(_table(box_cm, height_m, noise), 0.0025,
                                           allowed).object


@pytest.mark.parametrize("hole_cm, expected", [(0.0, False), (1.5, False), (3.0, True)])
def test_a_hole_of_the_depth_counts_as_something_on_the_support(hole_cm, expected):
    """Glass shows as a hole, not as height: an empty, flat table whose depth has a
    hole_cm × hole_cm hole inside the seen region (3 cm: 9 cm² ≥ 5 cm²) is not empty; gaps of
    one pixel between sparse samples are no hole."""
    res = 0.0025
    observed = np.ones((160, 240), bool)
    observed[::2, 1::2] = False  # a sampling gap every other pixel: not a hole
    n = int(round(hole_cm / 100 / res))
    observed[80 - n // 2:80 - n // 2 + n, 120 - n // 2:120 - n // 2 + n] = False
    s = checks.object_above_support(_table(0.0, 0.0, 0.0), res, observed=observed)
    assert s.object is expected, s
    assert s.unseen_m2 == pytest.approx((hole_cm / 100) ** 2 if expected else 0.0, abs=2e-4)
    # outside the seen region (not allowed: outside the view) a hole does not count
    allowed = np.zeros((160, 240), bool)
    assert not checks.object_above_support(_table(0.0, 0.0, 0.0), res, allowed,
                                           observed=observed).object


def test_checks_import_only_what_the_data_layer_may():
    """data may use grasp, camera, errors, fileio (and NumPy, SciPy): never engine, pipeline,
    cli or the data modules above it."""
    tree = ast.parse(Path(checks.__file__).read_text())
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names} | \
        {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    ours = {n for n in names if n.startswith("egagrasp")}
    assert ours <= {"egagrasp.camera", "egagrasp.errors"}, ours


def test_the_support_check_is_a_median_filter():
    """What the docs say: ``object_above_support`` counts the pixels whose 1.5-cm median is
    above 1 cm (computed as a box filter of the thresholded map)."""
    from scipy import ndimage

    h = _table(3.0, 0.012, 0.006)
    h[20:28, 30:90] = 0.011  # a thin ridge, half the window wide
    want = (ndimage.median_filter(h, size=7, mode="nearest") > 0.01).sum() * 0.0025 ** 2
    assert checks.object_above_support(h, 0.0025).area_m2 == pytest.approx(want)
